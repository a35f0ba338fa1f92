"""Euclidean projections of the ADMM solver, written once against the array API.

``xp`` is the array namespace (``numpy`` itself for the NumPy backend). The compiled kernels
(:mod:`softmaps.solvers._kernels`) run the same row projection with the row in cache; both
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
    w : (n,) float64 array
        Positive weights.
    t0 : (R,) float64 array
        Radii (ball) or cone heights.
    cone : bool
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
    zero = xp.zeros_like(s1)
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
    tau = xp.where(outside, start, zero)
    active = outside
    for _ in range(maxit):
        if not bool(xp.any(active)):
            break
        m = xp.astype(a > tau[:, None] * w, X.dtype)
        den = m @ ww + extra
        new = (xp.sum(wa * m, axis=1) - t0) / xp.where(den > 0, den, zero + 1.0)
        if warm:
            moved = active & (new != tau)
            tau = xp.where(active, new, tau)
            warm = False
        else:
            moved = active & (new > tau + 1e-15 * xp.abs(tau))
            tau = xp.where(active & (new > tau), new, tau)
        active = moved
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
    total : float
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
    beta : float
        ``>= 0``; 0 gives ``min G``.
    xp : module

    Returns
    -------
    float
    """
    if beta <= 0:
        return float(xp.min(G))
    A = proj_simplex(-G / (2.0 * beta), xp=xp)
    return float(xp.sum(G * A) + beta * xp.sum(A * A))
