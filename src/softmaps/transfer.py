"""Transfer of functions and segmentations through a soft map, by expectation (paper §7).

``direction="forward"`` pushes data from the source surface to the target: the value on target
patch ``V_j`` is the expectation over the backward soft map of ``V_j`` (column ``j`` of ``A``,
normalised), i.e. over the source patches that correspond to it. ``"backward"`` pushes target
data to the source through the rows of ``A``.
"""
from __future__ import annotations

import numpy as np

from .errors import ParameterError

DIRECTIONS = ("forward", "backward")


def _conditional(sm, direction: str) -> np.ndarray:
    """``(N_out, N_in)`` row-stochastic matrix taking input-side patch values to output patches."""
    if direction == "forward":
        return sm.backward  # (N2, N1): row j = distribution of V_j over source patches
    if direction == "backward":
        return sm.forward  # (N1, N2): row i = distribution of U_i over target patches
    raise ParameterError(f"direction must be one of {DIRECTIONS}, got {direction!r}")


def _sides(sm, direction):
    if direction == "forward":
        return sm.source_patches, sm.target_patches
    return sm.target_patches, sm.source_patches


def transfer_patch_function(sm, values: np.ndarray, direction: str = "forward") -> np.ndarray:
    """Expected value of a per-patch function ``(N_in,)`` or ``(N_in, c)`` on the other side."""
    C = _conditional(sm, direction)
    values = np.asarray(values, dtype=np.float64)
    if values.shape[0] != C.shape[1]:
        raise ParameterError(f"expected {C.shape[1]} patch values, got {values.shape[0]}")
    return C @ values


def patch_means(values: np.ndarray, labels: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """(Weighted) mean of a per-vertex function ``(n,)`` or ``(n, c)`` over each patch."""
    values = np.asarray(values, dtype=np.float64)
    labels = np.asarray(labels)
    if values.shape[0] != len(labels):
        raise ParameterError(f"expected {len(labels)} vertex values, got {values.shape[0]}")
    w = np.ones(len(labels)) if weights is None else np.asarray(weights, dtype=np.float64)
    N = int(labels.max()) + 1
    num = np.zeros((N,) + values.shape[1:])
    np.add.at(num, labels, values * w.reshape((-1,) + (1,) * (values.ndim - 1)))
    den = np.bincount(labels, weights=w, minlength=N)
    return num / den.reshape((-1,) + (1,) * (values.ndim - 1))


def transfer_vertex_function(sm, values: np.ndarray, direction: str = "forward",
                             weights: np.ndarray | None = None) -> np.ndarray:
    """Per-vertex function to per-vertex function on the other surface.

    The input is averaged over each patch (weighted by ``weights``, e.g. vertex areas), pushed
    through the soft map, and read back per vertex (constant on each output patch).
    """
    src, dst = _sides(sm, direction)
    pm = patch_means(values, src.labels, weights)
    return transfer_patch_function(sm, pm, direction)[dst.labels]


def transfer_segmentation(sm, labels: np.ndarray, direction: str = "forward",
                          weights: np.ndarray | None = None, n_labels: int | None = None):
    """Segmentation (one integer label per vertex) to the other surface.

    Each patch's label distribution (weighted share of its vertices per label) is pushed
    through the map; each output vertex takes the label of highest expected indicator.

    Returns
    -------
    labels : (n_out,) int64
    probabilities : (n_out, L) float64
        Expected indicator of every label at every output vertex (rows sum to 1).
    """
    labels = np.asarray(labels)
    if labels.ndim != 1 or not np.issubdtype(labels.dtype, np.integer) or labels.min() < 0:
        raise ParameterError("segmentation labels must be non-negative integers, one per vertex")
    L = int(labels.max()) + 1 if n_labels is None else int(n_labels)
    onehot = np.zeros((len(labels), L))
    onehot[np.arange(len(labels)), labels] = 1.0
    prob = transfer_vertex_function(sm, onehot, direction, weights)
    return np.argmax(prob, axis=1).astype(np.int64), prob
