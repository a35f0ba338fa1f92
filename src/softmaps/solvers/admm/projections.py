"""Euclidean projections of the ADMM solver, written once against the array API.

``xp`` is the array namespace (``numpy`` itself for the NumPy backend). The compiled kernels
(:mod:`softmaps.solvers.admm._kernels`) run the same row projection with the row in cache; both
compute the exact projection, so they agree to rounding.

References
----------
.. [Mic86] C. Michelot, "A finite algorithm for finding the projection of a point onto the
   canonical simplex of R^n", JOTA 50(1), 1986.
"""
from __future__ import annotations

import numpy as np

from . import _kernels

__all__ = ["proj_l1_rows", "proj_simplex", "simplex_min", "marginal_rows", "proj_rows_simplex",
           "proj_equal_rows_cone", "rows_simplex_min", "equal_rows_cone_min"]


def proj_l1_rows(X, w, t0, cone: bool, tau0=None, *, xp=np, maxit: int = 200):
    """Project each row of ``X`` on a weighted l1 ball or cone.

    ``cone=False``: row ``i`` goes to ``{z : sum_j w_j |z_j| <= t0_i}``. ``cone=True``: the
    pair ``(X_i, t0_i)`` goes to ``{(z, t) : ||z||_w <= t}``; the returned threshold ``tau``
    then gives ``t = t0 + tau``. Rows already inside are unchanged; rows in the polar cone
    become zero (``tau = -t0``).

    The threshold solves ``g(tau) = sum_j w_j max(|x_j| - tau w_j, 0) - r(tau) = 0``, ``g``
    convex and decreasing: Newton steps (Michelot's iteration [Mic86]) from the left increase
    to the root and reach it exactly once the active set stops changing. ``tau0`` (the
    thresholds of a nearby problem, e.g. the previous ADMM iteration) only changes where the
    iteration starts: the first step may move either way, the result is the same.

    Parameters
    ----------
    X : (R, n) float64 array
        Rows to project.
    w : (n,) float64 array
        Positive weights.
    t0 : (R,) float64 array
        Radii (ball) or cone heights.
    cone : bool
        Project on the cone ``{(z, t) : ||z||_w <= t}`` instead of the balls.
    tau0 : (R,) float64 array, optional
        Starting thresholds.
    xp : module
        Array namespace of the inputs.
    maxit : int
        Newton step cap (the iteration is finite; the cap only guards against rounding
        cycles).

    Returns
    -------
    Z : (R, n) float64 array
        The projection of each row.
    tau : (R,) float64 array
        The thresholds (``Z = sign(X) max(|X| - tau w, 0)``).
    """
    a = xp.abs(X)
    wa = a * w
    ww = w * w
    extra = 1.0 if cone else 0.0
    s1 = xp.sum(wa, axis=1)
    outside = s1 > t0
    # largest threshold ratio: for the polar test and to keep a warm start below it
    qmax = xp.max(a / w, axis=1) if (cone or tau0 is not None) else None
    if cone:
        polar = qmax <= -t0
        outside = outside & ~polar
    start = (s1 - t0) / (xp.sum(ww) + extra)
    warm = tau0 is not None
    if warm:
        start = xp.where(tau0 < qmax, tau0, start)   # some entry stays active
    # Newton steps on the rows still moving only (boolean row masks, in the standard); the
    # thresholds of finished rows are collected with their row numbers and put back in order
    # at the end (the standard has no scatter)
    idx = xp.arange(X.shape[0])
    done_rows, done_tau = [], []
    tr, a_r, wa_r, t0_r = start, a, wa, t0
    if not bool(xp.all(outside)):
        done_rows.append(idx[~outside])
        done_tau.append(xp.zeros_like(s1[~outside]))
        idx, tr, a_r, wa_r, t0_r = idx[outside], tr[outside], a[outside], wa[outside], t0[outside]
    for _ in range(maxit):
        if idx.shape[0] == 0:
            break
        m = xp.astype(a_r > tr[:, None] * w, X.dtype)
        den = m @ ww + extra
        new = (xp.sum(wa_r * m, axis=1) - t0_r) / xp.where(den > 0, den, xp.ones_like(den))
        if warm:
            moved = new != tr
            tr = new
            warm = False
        else:
            moved = new > tr + 1e-15 * xp.abs(tr)
            tr = xp.where(new > tr, new, tr)
        if not bool(xp.all(moved)):
            done_rows.append(idx[~moved])
            done_tau.append(tr[~moved])
            idx, tr, a_r, wa_r, t0_r = idx[moved], tr[moved], a_r[moved], wa_r[moved], t0_r[moved]
    done_rows.append(idx)
    done_tau.append(tr)
    tau = xp.take(xp.concat(done_tau), xp.argsort(xp.concat(done_rows)))
    Z = xp.sign(X) * xp.clip(a - tau[:, None] * w, min=0.0)
    if cone:
        tau = xp.where(polar, -t0, tau)
        Z = xp.where(polar[:, None], xp.zeros_like(Z), Z)
    return Z, tau


def proj_simplex(v, total: float = 1.0, *, xp=np, compiled: bool = False):
    """Euclidean projection of an array (any shape) on ``{x >= 0, sum x = total}``.

    Michelot's finite iteration: the threshold starts at the mean excess and rises to the
    root, stopping once the active set no longer changes.

    Parameters
    ----------
    v : array
        Point to project (all entries are one vector).
    total : float
        Sum of the simplex.
    xp : module
        Array namespace of ``v``.
    compiled : bool
        Run the same iteration in the compiled kernel (NumPy arrays, Numba installed).

    Returns
    -------
    array, shaped like ``v``
    """
    if compiled:
        return _kernels.proj_simplex(v, total)
    x = xp.reshape(v, (-1,))
    tau = (float(xp.sum(x)) - total) / x.shape[0]
    for _ in range(500):
        m = x > tau
        # (boolean indexing: in the array API standard, with a data-dependent shape)
        new = (float(xp.sum(x[m])) - total) / float(xp.sum(xp.astype(m, x.dtype)))
        if new <= tau + 1e-15 * abs(tau):
            tau = max(new, tau)
            break
        tau = new
    return xp.clip(v - tau, min=0.0)


def simplex_min(G, beta: float, *, xp=np, compiled: bool = False) -> float:
    """``min_{A in simplex} <G, A> + beta ||A||_F^2``.

    Parameters
    ----------
    G : (N1, N2) array
        Linear cost.
    beta : float
        ``>= 0``; 0 gives ``min G``.
    xp : module
        Array namespace of ``G``.
    compiled : bool
        Project with the compiled kernel (see :func:`proj_simplex`).

    Returns
    -------
    float
    """
    if beta <= 0:
        return float(xp.min(G))
    A = proj_simplex(-G / (2.0 * beta), xp=xp, compiled=compiled)
    return float(xp.sum(G * A) + beta * xp.sum(A * A))


# --------------------------------------------------------------------------- partial shapes
# The program of a partial shape (``Program.partial``) holds the partial side's marginal
# fixed: every row (``partial="source"``) or column (``"target"``) of the solved map has the
# same sum. The functions below act on rows; :func:`marginal_rows` turns columns into rows.


def marginal_rows(X, partial: str | None, *, xp=np):
    """``X`` with the lines of the fixed marginal as rows: ``X`` itself or its transpose.

    Parameters
    ----------
    X : (N1, N2) array
    partial : {"source", "target"}
        The partial side (``"source"``: rows, ``"target"``: columns).
    xp : module
        Array namespace of ``X``.

    Returns
    -------
    (N1, N2) or (N2, N1) array
        A view; applying it twice gives ``X`` back.
    """
    return X if partial == "source" else xp.permute_dims(X, (1, 0)) if xp is not np else X.T


def _row_thresholds(V, radius, *, xp=np, maxit: int = 500):
    """Thresholds ``tau`` (R,) and active counts (R,) of the projections of the rows of ``V``
    (R, n) on the simplices ``{x >= 0, sum x = radius}`` (``radius`` > 0, one per row or one
    for all): Michelot's iteration [Mic86] from the left, all rows at once."""
    n = V.shape[1]
    tau = (xp.sum(V, axis=1) - radius) / n
    for _ in range(maxit):
        m = xp.astype(V > tau[:, None], V.dtype)
        k = xp.sum(m, axis=1)
        new = (xp.sum(V * m, axis=1) - radius) / k
        if not bool(xp.any(new > tau + 1e-15 * xp.abs(tau))):
            tau = xp.where(new > tau, new, tau)
            return tau, k
        tau = xp.where(new > tau, new, tau)
    return tau, k


def proj_rows_simplex(V, radius: float, *, xp=np):
    """Project every row of ``V`` on the simplex ``{x >= 0, sum x = radius}``.

    The projection on ``{A >= 0, A 1 = radius 1}`` is separable by rows: row ``i`` becomes
    ``max(V_i - tau_i, 0)`` with its own threshold.

    Parameters
    ----------
    V : (R, n) array
    radius : float
        Sum of every row, ``> 0``.
    xp : module
        Array namespace of ``V``.

    Returns
    -------
    (R, n) array
    """
    tau, _ = _row_thresholds(V, radius, xp=xp)
    return xp.clip(V - tau[:, None], min=0.0)


def proj_equal_rows_cone(V, t0: float | None = None, *, xp=np, maxit: int = 200):
    """Project ``V`` on the cone ``{A >= 0, A 1 = t 1, t >= 0}`` (all row sums equal).

    For a common row sum ``t`` the projection is :func:`proj_rows_simplex` with radius ``t``;
    ``t`` minimises the sum of the squared distances, whose derivative is ``-sum_i tau_i(t)``
    (``tau_i`` the threshold of row ``i``). ``h(t) = sum_i tau_i(t)`` is convex, decreasing
    and piecewise linear (slope ``-sum_i 1 / k_i``, ``k_i`` the active count of row ``i``),
    so Newton steps from ``t = 0`` increase to its root and reach it once the active sets stop
    changing. ``h(0) = sum_i max_j V_ij <= 0`` gives ``t = 0``, the zero matrix. A start
    ``t0`` right of the root is fine too: by convexity its first Newton step lands left of it.

    Parameters
    ----------
    V : (R, n) array
    t0 : float, optional
        Starting row sum (e.g. the previous ADMM iteration's), ``> 0``; None starts at 0.
    xp : module
        Array namespace of ``V``.
    maxit : int
        Newton step cap (the iteration is finite; the cap guards against rounding cycles).

    Returns
    -------
    A : (R, n) array
        The projection.
    t : float
        Its common row sum.
    """
    vmax = xp.max(V, axis=1)
    h0 = float(xp.sum(vmax))
    if h0 <= 0:
        return xp.zeros_like(V), 0.0
    if t0 is not None and t0 > 0:
        t = float(t0)
        tau, k = _row_thresholds(V, t, xp=xp)
        h = float(xp.sum(tau))
        if h < 0:
            # right of the root: one Newton step lands left of it (h convex)
            t = max(t + h / float(xp.sum(1.0 / k)), 0.0)
            if t == 0.0:
                t, h = 0.0, h0
                k = xp.sum(xp.astype(V >= vmax[:, None], V.dtype), axis=1)
            else:
                tau, k = _row_thresholds(V, t, xp=xp)
                h = float(xp.sum(tau))
    else:
        t, h = 0.0, h0
        k = xp.sum(xp.astype(V >= vmax[:, None], V.dtype), axis=1)   # active counts at 0+
    for _ in range(maxit):
        if h <= 0:
            break
        new = t + h / float(xp.sum(1.0 / k))
        if not new > t * (1.0 + 1e-15):
            break
        t = new
        tau, k = _row_thresholds(V, t, xp=xp)
        h = float(xp.sum(tau))
    tau, _ = _row_thresholds(V, t, xp=xp)
    return xp.clip(V - tau[:, None], min=0.0), t


def rows_simplex_min(G, beta: float, radius: float, *, xp=np) -> float:
    """``min <G, A> + beta ||A||_F^2`` over ``{A >= 0, A 1 = radius 1}`` (rows of ``G``).

    Parameters
    ----------
    G : (R, n) array
        Linear cost.
    beta : float
        ``>= 0``; 0 gives ``radius * sum_i min_j G_ij``.
    radius : float
        Sum of every row, ``> 0``.
    xp : module
        Array namespace of ``G``.

    Returns
    -------
    float
    """
    if beta <= 0:
        return radius * float(xp.sum(xp.min(G, axis=1)))
    A = proj_rows_simplex(-G / (2.0 * beta), radius, xp=xp)
    return float(xp.sum(G * A) + beta * xp.sum(A * A))


def equal_rows_cone_min(G, beta: float, *, xp=np, tol: float = 1e-12) -> float:
    """``min <G, A> + beta ||A||_F^2`` over the cone ``{A >= 0, A 1 = t 1, t >= 0}``.

    Parameters
    ----------
    G : (R, n) array
        Linear cost.
    beta : float
        ``>= 0``. For 0 the minimum is 0 when ``sum_i min_j G_ij >= 0`` (every ray of the
        cone has a non-negative cost) and ``-inf`` otherwise.
    xp : module
        Array namespace of ``G``.
    tol : float
        Relative tolerance of the sign test for ``beta = 0`` (rounding of ``G``).

    Returns
    -------
    float
    """
    if beta <= 0:
        s = float(xp.sum(xp.min(G, axis=1)))
        scale = max(1.0, float(xp.max(xp.abs(G)))) * G.shape[0]
        return 0.0 if s >= -tol * scale else -np.inf
    A, _ = proj_equal_rows_cone(-G / (2.0 * beta), xp=xp)
    return float(xp.sum(G * A) + beta * xp.sum(A * A))
