"""Numba-compiled sweep behind :func:`softmaps.descriptors.patch_distance_matrix` (imported
only when Numba is installed; see :mod:`softmaps._phi_kernel`)."""
import numba
import numpy as np


@numba.njit(cache=True, nogil=True, error_model="numpy")
def l1_patch_sums(a_sorted, a_labels, b_sorted, b_labels, size2, total2,
                  out):  # pragma: no cover - compiled
    """Add ``sum_{x in U_i, y in V_j} |a_x - b_y|`` of one descriptor dimension to ``out``.

    One merged sweep over the two sorted value lists: the running count ``cnt_j`` and sum
    ``S_j`` of the target values ``<= a`` give ``sum_{y in V_j} |a - b_y| = a (2 cnt_j -
    |V_j|) - 2 S_j + T_j`` for each source value ``a`` in turn.

    Parameters
    ----------
    a_sorted, a_labels : (n1,) float64, int64
        Source values in ascending order and their patches.
    b_sorted, b_labels : (n2,) float64, int64
        Target values in ascending order and their patches.
    size2, total2 : (N2,) float64
        Vertex count ``|V_j|`` and value total ``T_j`` of each target patch.
    out : (N1, N2) float64
        Accumulator.
    """
    N2 = size2.shape[0]
    cnt = np.zeros(N2)
    S = np.zeros(N2)
    n2 = b_sorted.shape[0]
    q = 0
    for p in range(a_sorted.shape[0]):
        a = a_sorted[p]
        while q < n2 and b_sorted[q] <= a:
            lab = b_labels[q]
            cnt[lab] += 1.0
            S[lab] += b_sorted[q]
            q += 1
        row = out[a_labels[p]]
        for j in range(N2):
            row[j] += a * (2.0 * cnt[j] - size2[j]) - 2.0 * S[j] + total2[j]


def patch_l1_distances(desc1, labels1, desc2, labels2, N1: int, N2: int):
    """``Phi`` of :func:`softmaps.descriptors.patch_distance_matrix` by the compiled sweep.

    Parameters
    ----------
    desc1 : (n1, K) float64
    labels1 : (n1,) int in ``[0, N1)``
    desc2 : (n2, K) float64
    labels2 : (n2,) int in ``[0, N2)``
    N1, N2 : int
        Patch counts.

    Returns
    -------
    (N1, N2) float64
        The mean L1 differences; equal to the NumPy path's up to rounding.
    """
    labels1 = np.asarray(labels1, dtype=np.int64)
    labels2 = np.asarray(labels2, dtype=np.int64)
    size1 = np.bincount(labels1, minlength=N1).astype(np.float64)
    size2 = np.bincount(labels2, minlength=N2).astype(np.float64)
    order1 = np.argsort(desc1, axis=0, kind="stable")
    order2 = np.argsort(desc2, axis=0, kind="stable")
    out = np.zeros((N1, N2))
    for k in range(desc1.shape[1]):
        o1, o2 = order1[:, k], order2[:, k]
        total2 = np.bincount(labels2, weights=desc2[:, k], minlength=N2)
        l1_patch_sums(np.ascontiguousarray(desc1[o1, k]), labels1[o1],
                      np.ascontiguousarray(desc2[o2, k]), labels2[o2], size2, total2, out)
    return out / (size1[:, None] * size2[None, :])
