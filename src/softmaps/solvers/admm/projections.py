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

__all__ = ["proj_l1_rows", "proj_simplex", "simplex_min"]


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


def proj_simplex(v, total: float = 1.0, *, xp=np):
    """Euclidean projection of an array (any shape) on ``{x >= 0, sum x = total}``.

    Parameters
    ----------
    v : array
        Point to project (all entries are one vector).
    total : float
        Sum of the simplex.
    xp : module
        Array namespace of ``v``.

    Returns
    -------
    array, shaped like ``v``
    """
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


def simplex_min(G, beta: float, *, xp=np) -> float:
    """``min_{A in simplex} <G, A> + beta ||A||_F^2``.

    Parameters
    ----------
    G : (N1, N2) array
        Linear cost.
    beta : float
        ``>= 0``; 0 gives ``min G``.
    xp : module
        Array namespace of ``G``.

    Returns
    -------
    float
    """
    if beta <= 0:
        return float(xp.min(G))
    A = proj_simplex(-G / (2.0 * beta), xp=xp)
    return float(xp.sum(G * A) + beta * xp.sum(A * A))
