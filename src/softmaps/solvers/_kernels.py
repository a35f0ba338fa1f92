"""Compiled kernels of the fast solver (optional: used when Numba is installed).

In NumPy, most of an ADMM iteration is spent on the two edge blocks ``(E, E' + N')``: the
flows of the x-step (a product with the scaled incidence ``C``), the over-relaxed point, the
row-wise weighted-l1 projections (each Michelot-Newton step a handful of full passes with
temporaries) and the multiplier update. :func:`edge_update` does all of it row by row with
the row in cache, and :func:`split_sum` the ``Q + P C`` of the next x-step; each edge's two
endpoints replace the sparse matrix, and the rows run in parallel chunks. Measured on one
ADMM call of FAUST 000-005 N = 80 (the 199 x 281 block, iteration 2000): NumPy projection
1.3 ms, compiled 0.11 ms; fused block update 0.26 ms (the README has whole solves).

Both paths compute the same exact projection (the same finite Newton iteration on the
threshold, started from the caller's guess), so they agree to rounding.

Install with ``pip install softmaps[fast]``; ``SOFTMAPS_NO_NUMBA=1`` forces the NumPy path
(as does ``solve_fast(..., compiled=False)``). The first use compiles the kernels (a few
seconds) and caches them on disk.
"""
from __future__ import annotations

import os

import numpy as np

__all__ = ["available", "edge_ends", "edge_step", "edge_update", "n_threads", "proj_l1_rows", "split_sum",
           "threads"]

_compiled = None
_failed = False


def available() -> bool:
    """True when the compiled kernels can be used (Numba importable, not disabled)."""
    return _load() is not None


def _load():
    global _compiled, _failed
    if _compiled is not None or _failed:
        return _compiled
    if os.environ.get("SOFTMAPS_NO_NUMBA", "") not in ("", "0"):
        _failed = True
        return None
    try:
        from . import _numba_kernels
    except ImportError:
        _failed = True
        return None
    _compiled = dict(proj_rows=_numba_kernels.proj_rows, split_sum=_numba_kernels.split_sum,
                     edge_update=_numba_kernels.edge_update,
                     edge_step=_numba_kernels.edge_step)
    return _compiled


def proj_l1_rows(X: np.ndarray, w: np.ndarray, t0: np.ndarray, cone: bool,
                 tau0: np.ndarray | None = None, out: np.ndarray | None = None):
    """Compiled :func:`softmaps.solvers.fast._proj_l1_rows` with a warm-start threshold.

    The solver runs the same row projection inside :func:`edge_update`; this entry point
    checks it on its own against the NumPy one (tests).

    Parameters
    ----------
    X : (R, n) float64
    w : (n,) float64, positive weights
    t0 : (R,) float64, radii (ball) or cone heights
    cone : bool
    tau0 : (R,) float64, optional
        Thresholds of a nearby problem (the previous iteration): a guess only, the result is
        exact whatever it is.
    out : (R, n) float64, optional
        Array to write the projection into (may be a view).

    Returns
    -------
    Z : (R, n) float64
    tau : (R,) float64
    """
    kernels = _get()
    Z = np.empty_like(X) if out is None else out
    tau = np.empty(X.shape[0])
    warm = tau0 is not None
    kernels["proj_rows"](X, w, t0, bool(cone), tau0 if warm else tau, warm, Z, tau)
    return Z, tau


def edge_ends(C) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The two entries of each row of a scaled incidence ``C`` ``(Ee, ne)``: columns
    ``ia, ib`` and values ``ca, cb`` (the kernels' form of ``C``)."""
    C = C.tocsr(copy=True)
    C.sum_duplicates()
    C.sort_indices()
    if not np.all(np.diff(C.indptr) == 2):
        # make_graph rejects self-loops, so this is an internal invariant
        raise ValueError("every edge needs two distinct endpoints")
    idx = C.indices.astype(np.int64)
    return idx[0::2].copy(), idx[1::2].copy(), C.data[0::2].copy(), C.data[1::2].copy()


def split_sum(Z: np.ndarray, W: np.ndarray, ends, n_v: int, n_chunks: int = 1) -> np.ndarray:
    """``Q + P C`` for ``P, Q`` = the flow and disposal columns of ``Z - W``.

    Parameters
    ----------
    Z, W : (R, Ee + ne) float64
    ends : tuple
        :func:`edge_ends` of ``C`` ``(Ee, ne)``.
    n_v : int
        ``ne``.
    n_chunks : int
        Row chunks run in parallel (Numba threads); the result does not depend on it.

    Returns
    -------
    Y : (R, ne) float64
    """
    Y = np.empty((Z.shape[0], n_v))
    _get()["split_sum"](Z, W, *ends, Y, int(n_chunks))
    return Y


def edge_update(Z: np.ndarray, W: np.ndarray, Yp: np.ndarray, R: np.ndarray, ends,
                relax: float, w: np.ndarray, t0: np.ndarray, cone: bool,
                tau0: np.ndarray | None, om: np.ndarray, want_ux: bool,
                Zn: np.ndarray, Wn: np.ndarray, n_chunks: int = 1):
    """Flows, over-relaxation, row projections and multiplier update of one edge block, fused.

    ``G = P + Yp C^T`` with ``P = (Z - W)[:, :Ee]``, ``K = [G, R - G C]``,
    ``V = relax K + (1 - relax) Z + W``; each row of ``V`` projected (as
    :func:`proj_l1_rows`, warm-started at ``tau0``) into ``Zn`` and ``Wn = V - Zn``.

    Parameters
    ----------
    Z, W : (R, Ee + ne) float64
        Split variable and scaled multiplier of the previous iterate.
    Yp : (R, ne) float64
        ``(R - Y) M`` of the x-step.
    R : (R, ne) float64
        Scaled differences ``kappa D A`` of the x-step.
    ends : tuple
        :func:`edge_ends` of ``C`` ``(Ee, ne)``.
    relax : float
    w, t0, cone, tau0
        As in :func:`proj_l1_rows`.
    om : (R,) float64
        Row weights of the residual norm.
    want_ux : bool
        Also return ``(R - G C) - Z_h + W_h`` (the disposal multipliers of the x-step up to
        the factor ``kappa rho omega``).
    Zn, Wn : (R, Ee + ne) float64
        Outputs (may be views).
    n_chunks : int
        Row chunks run in parallel (Numba threads); the result does not depend on it.

    Returns
    -------
    G : (R, Ee) float64
    tau : (R,) float64
    res : float
        ``sum_i om_i ||(Zn, Wn)_i - (Z, W)_i||^2``.
    Ux : (R, ne) float64 or None
    """
    n_rows, n_e, n_v = Z.shape[0], len(ends[0]), R.shape[1]
    G = np.empty((n_rows, n_e))
    Ux = np.empty((n_rows, n_v)) if want_ux else np.empty((1, 1))
    tau = np.empty(n_rows)
    res = np.empty(n_rows)
    warm = tau0 is not None
    _get()["edge_update"](Z, W, Yp, R, *ends, float(relax), w, t0, bool(cone),
                          tau0 if warm else tau, warm, om, bool(want_ux), Zn, Wn, G, Ux, tau,
                          res, int(n_chunks))
    return G, tau, float(res.sum()), (Ux if want_ux else None)


def edge_step(Z: np.ndarray, W: np.ndarray, Yp: np.ndarray, R: np.ndarray, ends,
              relax: float, w: np.ndarray, t0: np.ndarray, cone: bool,
              tau0: np.ndarray | None, om: np.ndarray, want_x: bool, n_chunks: int = 1):
    """:func:`edge_update` in place, fused with the :func:`split_sum` of the next step.

    ``(Z, W)`` are overwritten by the new iterate ``(Zn, Wn)``. Same arithmetic as
    :func:`edge_update` then :func:`split_sum` on the new iterate, with a third of the
    memory traffic (the blocks are read and written once).

    Parameters
    ----------
    Z, W : (R, Ee + ne) float64, C-contiguous
        Split variable and scaled multiplier; updated in place.
    Yp, R, ends, relax, w, t0, cone, tau0, om, n_chunks
        As in :func:`edge_update`.
    want_x : bool
        Also return the flows ``G`` and ``Ux`` (for the bounds; skipped otherwise).

    Returns
    -------
    G : (R, Ee) float64 or None
    tau : (R,) float64
    res : float
    Ux : (R, ne) float64 or None
    Ynext : (R, ne) float64
        ``Q + P C`` of the new iterate.
    """
    n_rows, n_e, n_v = Z.shape[0], len(ends[0]), R.shape[1]
    G = np.empty((n_rows, n_e)) if want_x else np.empty((1, 1))
    Ux = np.empty((n_rows, n_v)) if want_x else np.empty((1, 1))
    tau = np.empty(n_rows)
    res = np.empty(n_rows)
    Ynext = np.empty((n_rows, n_v))
    warm = tau0 is not None
    _get()["edge_step"](Z, W, Yp, R, *ends, float(relax), w, t0, bool(cone),
                        tau0 if warm else tau, warm, om, bool(want_x), G, Ux, tau, res, Ynext,
                        int(n_chunks))
    return (G if want_x else None), tau, float(res.sum()), (Ux if want_x else None), Ynext


def _get():
    kernels = _load()
    if kernels is None:
        raise RuntimeError("compiled kernels unavailable (Numba not installed or disabled)")
    return kernels


class threads:
    """Context manager: Numba's thread count set to ``n`` (None: unchanged) while it runs."""

    def __init__(self, n: int | None):
        self.n = n
        self.old = None

    def __enter__(self):
        if self.n is not None:
            import numba
            self.old = numba.get_num_threads()
            numba.set_num_threads(max(1, min(int(self.n), numba.config.NUMBA_NUM_THREADS)))
        return self

    def __exit__(self, *exc):
        if self.old is not None:
            import numba
            numba.set_num_threads(self.old)
        return False


def n_threads() -> int:
    """Numba's current thread count (1 when the kernels are unavailable)."""
    if _load() is None:
        return 1
    import numba
    return int(numba.get_num_threads())
