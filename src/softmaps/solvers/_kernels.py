"""Compiled kernels of the fast solver (optional: used when Numba is installed).

The row-wise weighted-l1 projections are the largest cost of an ADMM iteration in NumPy:
each Michelot-Newton step is a handful of full passes over the ``(E, E' + N')`` block, with
temporary arrays and per-call overhead. Compiled, one row at a time, a step is one pass over
that row in cache (measured on the captured blocks of FAUST 000-005 N = 80, see
``benchmarks/bench_kernels.py``).

Both paths compute the same exact projection (the same finite Newton iteration on the
threshold, started from the caller's guess), so they agree to rounding.

Install with ``pip install softmaps[fast]``; ``SOFTMAPS_NO_NUMBA=1`` forces the NumPy path.
"""
from __future__ import annotations

import os

import numpy as np

__all__ = ["available", "edge_update", "proj_l1_rows", "split_sum"]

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
                     edge_update=_numba_kernels.edge_update)
    return _compiled


def proj_l1_rows(X: np.ndarray, w: np.ndarray, t0: np.ndarray, cone: bool,
                 tau0: np.ndarray | None = None, out: np.ndarray | None = None):
    """Compiled :func:`softmaps.solvers.fast._proj_l1_rows` with a warm-start threshold.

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


def split_sum(Z: np.ndarray, W: np.ndarray, CT) -> np.ndarray:
    """``Q + P C`` for ``P, Q`` = the flow and disposal columns of ``Z - W``.

    Parameters
    ----------
    Z, W : (R, Ee + ne) float64
    CT : scipy.sparse.csr_matrix (ne, Ee)
        ``C^T``.

    Returns
    -------
    Y : (R, ne) float64
    """
    Y = np.empty((Z.shape[0], CT.shape[0]))
    _get()["split_sum"](Z, W, CT.indptr, CT.indices, CT.data, Y)
    return Y


def edge_update(Z: np.ndarray, W: np.ndarray, Yp: np.ndarray, R: np.ndarray, C, CT,
                relax: float, w: np.ndarray, t0: np.ndarray, cone: bool,
                tau0: np.ndarray | None, om: np.ndarray, want_ux: bool,
                Zn: np.ndarray, Wn: np.ndarray):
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
    C, CT : scipy.sparse.csr_matrix (Ee, ne), (ne, Ee)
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

    Returns
    -------
    G : (R, Ee) float64
    tau : (R,) float64
    res : float
        ``sum_i om_i ||(Zn, Wn)_i - (Z, W)_i||^2``.
    Ux : (R, ne) float64 or None
    """
    n_rows, n_e = Z.shape[0], C.shape[0]
    G = np.empty((n_rows, n_e))
    Ux = np.empty((n_rows, CT.shape[0])) if want_ux else np.empty((1, 1))
    tau = np.empty(n_rows)
    warm = tau0 is not None
    res = _get()["edge_update"](Z, W, Yp, R, C.indptr, C.indices, C.data, CT.indptr,
                                CT.indices, CT.data, float(relax), w, t0, bool(cone),
                                tau0 if warm else tau, warm, om, bool(want_ux), Zn, Wn, G, Ux,
                                tau)
    return G, tau, float(res), (Ux if want_ux else None)


def _get():
    kernels = _load()
    if kernels is None:
        raise RuntimeError("compiled kernels unavailable (Numba not installed or disabled)")
    return kernels
