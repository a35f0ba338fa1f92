"""Structured first-order solver of the soft-map program (ADMM with exact Laplacian solves).

The solver works on the matrix form of ``DESIGN.md`` without ever assembling the sparse LP.

Problem
-------
With ``D1`` ``(E1, N1)``, ``D2`` ``(E2, N2)`` the signed incidences of the two patch graphs,
``B_k = D_k^T``, lengths ``l_k`` and garbage costs ``d_k``, the garbage variables of the GEMD
transshipment problem eliminate exactly, so the GEMD of a difference vector ``r`` on graph ``k``
is the norm

.. math::

    \\mathcal N_k(r) = \\min_f \\; l_k^T |f| + d_k \\, \\| r - B_k f \\|_1 ,
    \\qquad
    \\mathcal N_k^*(u) = \\max\\big(\\|u\\|_\\infty / d_k,\\;
                                   \\max_{e} |(B_k^T u)_e| / l_{k,e}\\big)

(its dual norm is the Kantorovich-Rubinstein potential norm with the garbage bound). The
automatic-lambda program (Appendix A of the paper) is

.. math::

    \\min_{A \\ge 0} \\langle \\Phi - \\bar\\Phi, A\\rangle + \\beta_a \\|A\\|_F^2
    \\quad\\text{s.t.}\\quad \\mathcal N_2((D_1 A)_e) \\le 1,\\;
    \\mathcal N_1((D_2 A^T)_{e'}) \\le 1 ,

and the fixed-lambda program (4) is
:math:`\\min_{A \\in \\Delta} \\langle\\Phi, A\\rangle + \\lambda y + \\beta_f \\|A\\|_F^2`
with every edge norm ``<= y`` (``Delta`` the probability simplex). Both are the programs of
:func:`softmaps.program.linear_form`, with the same optimal values.

Algorithm
---------
Split ``x = (A, G_1, G_2)`` (``G_k`` the scaled flows, one row per edge of the other graph) from
``z`` = the per-edge blocks ``(f', h')`` of scaled flow and disposal, ``f' = sigma f``,
``h' = kappa (R - f B^T)`` with ``R = D_1 A`` (or ``D_2 A^T``), each row in a weighted l1 ball
(automatic form) or in the l1 cone ``||z||_w <= y`` (fixed form), plus ``Z_0 = A`` in the
non-negative orthant or the simplex. ADMM [BPCPE11] with a per-row penalty ``rho * omega_e``
alternates:

* an exact least-squares solve in ``x``: the flows eliminate in closed form
  (``(I + C^T C)^{-1} = (I + kappa^2 L_w)^{-1}``, ``L_w`` a weighted graph Laplacian) and the
  remaining equation for ``A`` is the Sylvester-type system
  ``(2 beta + rho_0) A + rho kappa_2^2 L_{w,1} A M_2 + rho kappa_1^2 M_1 A L_{w,2} = RHS``,
  diagonal in the eigenbases of the two weighted Laplacians (eigendecomposed once; choosing
  ``omega = c / sigma^2`` makes every factor commute);
* row-wise projections onto weighted l1 balls / cones (vectorised Michelot-Newton iterations,
  exact in finitely many steps) and onto the orthant / simplex;
* a scaled multiplier step, with over-relaxation and residual balancing of ``rho``
  (refactorisation is free: only the diagonal changes);
* optionally (``halpern=True``), Halpern anchoring of the whole fixed-point map with adaptive
  restarts (r2HPDHG-style; the anchor restarts when the fixed-point residual has dropped
  enough, or stalls).

Performance note: the fixed-point residual norm is computed without BLAS; a threaded OpenBLAS
``ddot`` on a state of ~10k entries cost 4 ms per call on busy cores (8x the rest of the
iteration at N = 20).

Compiled kernels
----------------
With Numba installed (extra ``softmaps[fast]``), the NumPy backend runs the edge-block half
of each step (flows, over-relaxation, projections warm-started at the previous thresholds,
multiplier update, residual, and the next step's ``Q + P C``) in the kernels of
:mod:`softmaps.solvers._kernels`, in place, one pass over each block per step. With
``n_threads=2`` the two blocks (their dense products and kernels), the two halves of the
right-hand side and the eigenbasis transforms (by halves of the rows) run in two threads.
Same iterates as the NumPy code up to rounding; the README's solver table has the speed-ups.
Residual balancing halves its frequency whenever ``rho`` reverses direction: on a small
fixed-form QP at 0.1% of lambda* it cycled ``rho`` between two values for ever.

Array backends
--------------
The ADMM loop (eigenbasis transforms, projections, residuals, the cheap bounds) is written
against the array API: ``backend="torch"`` / ``"cupy"`` (optional extra ``softmaps[gpu]``,
``array-api-compat`` imported lazily; :mod:`softmaps.solvers._xp`) runs it in that library,
on ``device`` (e.g. a GPU), with dense incidence matrices. The setup (Laplacian
eigendecompositions) and the exact GEMDs (POT) stay on NumPy and are converted at those
boundaries. The default ``"numpy"`` keeps the NumPy/SciPy code (SciPy sparse incidences, the
original projections): bit-identical results.

Certificate
-----------
Every few iterations:

* *upper bound*: the current ``A`` is made exactly feasible (automatic form: shifted to
  ``min A = 0`` and scaled by the largest edge GEMD, with the optimal scale for ``beta > 0``;
  fixed form: projected on the simplex, ``y`` = largest GEMD). Edge GEMDs are bounded above
  by the iterate's own flows (cheap) and, near the end, evaluated exactly with POT, only on
  the edges whose flow bound is at least the largest exact value found so far (the exact
  maximum, from a few dozen edges instead of all; :class:`_ExactMax`);
* *lower bound*: the multipliers of the disposal blocks are the edge potentials ``U_1, U_2``;
  Lagrangian duality gives, for **any** ``U``,
  ``min_A <Phi + D_1^T U_1 + U_2^T D_2, A> + beta ||A||^2 - sum_e N^*(U_e)`` (automatic form)
  or the same minimum over the simplex with ``U`` scaled so that ``sum N^*(U_e) <= lambda``
  (fixed form). Before evaluation ``U`` is corrected by a Laplacian (Sylvester) solve so that
  the reduced cost matches the stationarity condition (for ``beta = 0`` exactly zero /
  constant), which turns a near-optimal ``U`` into a near-tight bound. Two ``U`` are tried:
  the multipliers of the state (exactly in the dual cones of the edge blocks, but stationary in
  the flows only at convergence, so ``N^*(U_e)``, which recomputes the flow part as
  ``B^T U_e``, exceeds the state's own budget) and those of the x-step,
  ``rho (K x - Z + W)`` (exactly stationary in ``A`` and the flows). In the fixed form the
  first kind loses ``(sum N^*(U_e) - lambda) y`` to the rescaling of ``U``, the second does
  not: at the same iterate the bound is 10-30x tighter (TOSCA cat0-cat1 N = 40, iteration
  3000: 1.8e-4 -> 1e-5 below the optimum), which cut the fixed solve at 0.1 lambda* from
  4750 to 1990 iterations there (FAUST 000-005 N = 80 was limited by the upper bound).

The solver stops when ``(upper - lower) / max(|upper|, |lower|) <= tol`` (status
``"optimal"``) or at the time limit (status ``"time_limit"``, best feasible map, its gap and a
:class:`RuntimeWarning`). Non-finite iterates raise :class:`softmaps.errors.SolverError`.

References
----------
.. [SNBBG12] J. Solomon, A. Nguyen, A. Butscher, M. Ben-Chen, L. Guibas, "Soft maps between
   surfaces", Computer Graphics Forum (SGP) 31(5), 2012.
.. [BPCPE11] S. Boyd, N. Parikh, E. Chu, B. Peleato, J. Eckstein, "Distributed optimization and
   statistical learning via the alternating direction method of multipliers", Foundations and
   Trends in Machine Learning 3(1), 2011.
.. [Mic86] C. Michelot, "A finite algorithm for finding the projection of a point onto the
   canonical simplex of R^n", JOTA 50(1), 1986.
"""
from __future__ import annotations

import os
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack

import numpy as np
import scipy.sparse as sp

from ..errors import ParameterError, SolverError
from ..gemd import incidence
from ..preprocess import check_int
from ..program import Program, check_lambda
from . import SolverResult, _kernels
from ._xp import Backend, get_backend
from .fast_blas import blas_threads

__all__ = ["solve_fast"]

_RHO_PER_LAM = 60.0
# below this many patches (sqrt(N1 N2)) the hand-offs between two threads cost more than
# they save (automatic form to 1e-4, FAUST 000-005, one / two threads: N = 40 1.0 / 1.9 s,
# N = 80 3.5 / 3.8 s; TOSCA cat0-cat1 N = 160, 1500 iterations: 11.1 / 7.5 s)
_MIN_PATCHES_THREADS = 120


# ----------------------------------------------------------------------------- projections

def _proj_l1_rows(X: np.ndarray, w: np.ndarray, t0: np.ndarray, cone: bool,
                  maxit: int = 200, tau0: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Project each row of ``X`` on ``{z : sum_i w_i |z_i| <= r}``.

    ``cone=False``: ball of radius ``r = t0`` (per row). ``cone=True``: the pair
    ``(x_row, t0_row)`` is projected on the cone ``{(z, t) : ||z||_w <= t}``; the returned
    threshold ``tau`` then gives ``t = t0 + tau``. Rows already inside are returned unchanged;
    rows in the polar cone become zero (``tau = -t0``).

    Michelot-type Newton iterations on the threshold: ``g(tau) = sum_i w_i max(|x_i| - tau
    w_i, 0) - r(tau)`` is convex and decreasing, so a Newton step from any start lands at or
    left of the root and the steps from the left increase to it, exactly after finitely many
    steps (the active set stops changing). ``tau0`` (the thresholds of a nearby problem, e.g.
    the previous ADMM iteration) only changes the start: about half the steps.
    """
    a = np.abs(X)
    wa = a * w
    ww = w * w
    extra = 1.0 if cone else 0.0
    s1 = wa.sum(axis=1)
    tau = np.zeros(len(X))
    outside = s1 > t0
    # largest threshold ratio: for the polar test and to keep a warm start below it
    qmax = (a / w).max(axis=1) if (cone or tau0 is not None) else None
    if cone:
        # Polar cone: max_i |x_i| / w_i <= -t0  ->  projection is the origin.
        polar = qmax <= -t0
        outside &= ~polar
    rows = np.flatnonzero(outside)
    cold = (s1[rows] - t0[rows]) / (ww.sum() + extra)
    first = tau0 is not None
    if first:
        tr = tau0[rows]
        tr = np.where(tr < qmax[rows], tr, cold)   # some entry stays active
    else:
        tr = cold
    tau[rows] = tr
    if len(rows) < len(X):
        a_r, wa_r, t0_r = a[rows], wa[rows], t0[rows]
    else:
        a_r, wa_r, t0_r = a, wa, t0
    for _ in range(maxit):
        if len(rows) == 0:
            break
        m = a_r > tr[:, None] * w
        new = (np.einsum("ij,ij->i", wa_r, m) - t0_r) / (m @ ww + extra)
        if first:
            moved = new != tr
            tr = new
            first = False
        else:
            moved = new > tr + 1e-15 * np.abs(tr)
            tr = np.maximum(new, tr)
        tau[rows] = tr
        keep = np.flatnonzero(moved)
        if len(keep) < len(rows):
            rows, tr = rows[keep], tr[keep]
            a_r, wa_r, t0_r = a_r[keep], wa_r[keep], t0_r[keep]
    Z = np.sign(X) * np.maximum(a - tau[:, None] * w, 0.0)
    if cone:
        tau = np.where(polar, -t0, tau)
        Z[polar] = 0.0
    return Z, tau


def _proj_simplex(v: np.ndarray, total: float = 1.0) -> np.ndarray:
    """Euclidean projection of a vector (any shape) on ``{x >= 0, sum x = total}``."""
    x = v.ravel()
    tau = (x.sum() - total) / x.size
    for _ in range(500):
        m = x > tau
        new = (x[m].sum() - total) / m.sum()
        if new <= tau + 1e-15 * abs(tau):
            tau = max(new, tau) if new > tau else tau
            break
        tau = new
    return np.maximum(v - tau, 0.0)


def _proj_l1_rows_xp(xp, X, w, t0, cone: bool, maxit: int = 200):
    """:func:`_proj_l1_rows` in the array namespace ``xp`` (masks instead of row subsets,
    no integer-array assignment: array API only)."""
    a = xp.abs(X)
    wa = a * w
    ww = w * w
    extra = 1.0 if cone else 0.0
    s1 = xp.sum(wa, axis=1)
    outside = s1 > t0
    if cone:
        qmax = xp.max(a / w, axis=1)
        polar = qmax <= -t0
        outside = outside & ~polar
    zero = xp.zeros_like(s1)
    tau = xp.where(outside, (s1 - t0) / (xp.sum(ww) + extra), zero)
    active = outside
    for _ in range(maxit):
        if not bool(xp.any(active)):
            break
        m = xp.astype(a > tau[:, None] * w, X.dtype)
        num = xp.sum(wa * m, axis=1) - t0
        den = xp.sum(m * ww, axis=1) + extra
        new = xp.where(active, num / xp.where(den > 0, den, zero + 1.0), tau)
        active = active & (new > tau + 1e-15 * xp.abs(tau))
        tau = xp.where(new > tau, new, tau)
    Z = xp.sign(X) * xp.clip(a - tau[:, None] * w, min=0.0)
    if cone:
        tau = xp.where(polar, -t0, tau)
        Z = xp.where(polar[:, None], xp.zeros_like(Z), Z)
    return Z, tau


def _proj_simplex_xp(xp, v, total: float = 1.0):
    """:func:`_proj_simplex` in the array namespace ``xp``."""
    x = xp.reshape(v, (-1,))
    tau = (float(xp.sum(x)) - total) / x.shape[0]
    for _ in range(500):
        m = x > tau
        new = (float(xp.sum(xp.where(m, x, xp.zeros_like(x)))) - total) / float(
            xp.sum(xp.astype(m, x.dtype)))
        if new <= tau + 1e-15 * abs(tau):
            tau = max(new, tau)
            break
        tau = new
    return xp.clip(v - tau, min=0.0)


# ----------------------------------------------------------------------------- structure

class _Block:
    """One family of constraints: rows = edges of graph ``r``, entries on graph ``e``.

    Block 1: rows are source edges, ``R = D1 A`` ``(E1, N2)``, flows on target edges.
    Block 2: rows are target edges, ``R = D2 A^T`` ``(E2, N1)``, flows on source edges.
    """

    def __init__(self, Drow, omega, Be, le, de, sigma_e, kappa, Me):
        self.Drow = Drow                      # (Er, nr) sparse
        self.DrowT = Drow.T.tocsr()
        self.omega = omega                    # (Er,) row penalty weights
        self.kappa = float(kappa)
        self.sigma = sigma_e                  # (Ee,) flow scaling
        self.Be = Be                          # (ne, Ee) sparse
        self.le, self.de = le, float(de)
        # C = kappa diag(1/sigma) Be^T  (Ee, ne)
        self.C = sp.diags(self.kappa / sigma_e) @ Be.T.tocsr()
        self.C = sp.csr_matrix(self.C)
        self.CT = self.C.T.tocsr()
        self.M = Me                           # (ne, ne) = (I + kappa^2 L_w,e)^{-1}
        self.wf = le / sigma_e                # ball weights of f'
        self.wh = np.full(Be.shape[0], de / self.kappa)  # ball weights of h'
        self.w = np.concatenate([self.wf, self.wh])
        self.Ee = Be.shape[1]
        self.Er = Drow.shape[0]

    _ARRAYS = ("Drow", "DrowT", "omega", "sigma", "Be", "le", "C", "CT", "M", "wf", "wh", "w")

    def to_backend(self, bk: Backend):
        """Move the arrays to ``bk`` (sparse matrices become dense there)."""
        for name in self._ARRAYS:
            setattr(self, name, bk.asarray(getattr(self, name)))

    def right(self, G):
        """``G @ C`` for dense ``G`` ``(Er, Ee)``."""
        return (self.CT @ G.T).T

    def rightT(self, Y):
        """``Y @ C^T`` for dense ``Y`` ``(Er, ne)``."""
        return (self.C @ Y.T).T


def _laplacian(n, edges, weights):
    D = incidence(n, edges)
    return (D.T @ sp.diags(weights) @ D).toarray(), D


class _Structure:
    def __init__(self, prog: Program, flow_power: float, kappa_factor: float,
                 block_weight: float = 1.0):
        N1, N2 = prog.shape
        g1, g2 = prog.source, prog.target
        l1, l2 = g1.lengths, g2.lengths
        self.N1, self.N2 = N1, N2
        # Flow scaling sigma = l^p (normalised), row weights omega = c / sigma^2 (commuting).
        s1 = (l1 / l1.mean()) ** flow_power
        s2 = (l2 / l2.mean()) ** flow_power
        s1 = s1 * l1.mean()
        s2 = s2 * l2.mean()
        # block_weight: relative penalty of block 1 (source edges) over block 2
        gw1, gw2 = np.sqrt(block_weight), 1.0 / np.sqrt(block_weight)
        om1 = gw1 * (l1.mean() / s1) ** 2
        om2 = gw2 * (l2.mean() / s2) ** 2
        c1 = gw1 * l1.mean() ** 2
        c2 = gw2 * l2.mean() ** 2
        Lw1, D1 = _laplacian(N1, g1.edges, 1.0 / s1**2)
        Lw2, D2 = _laplacian(N2, g2.edges, 1.0 / s2**2)
        lam1, V1 = np.linalg.eigh(Lw1)
        lam2, V2 = np.linalg.eigh(Lw2)
        lam1 = np.maximum(lam1, 0.0)
        lam2 = np.maximum(lam2, 0.0)
        lam1[0] = lam2[0] = 0.0
        self.V1, self.V2, self.lam1, self.lam2 = V1, V2, lam1, lam2
        # row-major transposes for the compiled path's transforms by row halves
        self.V1T, self.V2T = np.ascontiguousarray(V1.T), np.ascontiguousarray(V2.T)
        # kappa: scaling of the disposal part; default balances it with the flows.
        k1 = kappa_factor * g1.garbage
        k2 = kappa_factor * g2.garbage
        M1 = (V1 / (1.0 + k1**2 * lam1)) @ V1.T
        M2 = (V2 / (1.0 + k2**2 * lam2)) @ V2.T
        self.b1 = _Block(D1, om1, D2.T.tocsr(), l2, g2.garbage, s2, k2, M2)
        self.b2 = _Block(D2, om2, D1.T.tocsr(), l1, g1.garbage, s1, k1, M1)
        # Eigenvalue grid of the A-system (without rho and the diagonal part).
        self.grid = (k2**2 * c1 * lam1[:, None] / (1.0 + k2**2 * lam2[None, :])
                     + k1**2 * c2 * lam2[None, :] / (1.0 + k1**2 * lam1[:, None]))
        # Unweighted-or-weighted Laplacian pair for dual corrections: D^T Omega D = c Lw.
        self.corr_grid = c1 * lam1[:, None] + c2 * lam2[None, :]
        self.c1, self.c2 = c1, c2
        self.D1, self.D2 = D1, D2
        self.D1T, self.D2T = D1.T.tocsr(), D2.T.tocsr()
        self.B1, self.B2 = D1.T.tocsr(), D2.T.tocsr()
        self.l1, self.l2 = l1, l2
        self.d1, self.d2 = g1.garbage, g2.garbage
        self.grid_np = self.grid
        self.xp = np
        self.bk = get_backend("numpy")

    _ARRAYS = ("V1", "V2", "grid", "corr_grid", "D1", "D2", "D1T", "D2T", "B1", "B2",
               "l1", "l2")

    def to_backend(self, bk: Backend):
        """Move the arrays of the ADMM loop to ``bk`` (no-op for NumPy)."""
        if bk.is_numpy:
            return
        for name in self._ARRAYS:
            setattr(self, name, bk.asarray(getattr(self, name)))
        self.b1.to_backend(bk)
        self.b2.to_backend(bk)
        self.xp, self.bk = bk.xp, bk

    # --- eigenbasis transforms
    def to_eig(self, X):
        return self.V1.T @ X @ self.V2

    def from_eig(self, X):
        return self.V1 @ X @ self.V2.T

    # --- operator pieces
    def R1(self, A):
        return self.D1 @ A

    def R2(self, A):
        return self.D2 @ A.T

    def T(self, U1, U2):
        """``D1^T U1 + U2^T D2`` (N1, N2)."""
        return self.D1T @ U1 + (self.D2T @ U2).T

    def dual_norms(self, U1, U2):
        """``N_2^*`` of the rows of ``U1`` and ``N_1^*`` of the rows of ``U2``."""
        xp = self.xp
        n1 = xp.maximum(xp.max(xp.abs(U1), axis=1) / self.d2,
                        xp.max(xp.abs((self.D2 @ U1.T).T / self.l2), axis=1))
        n2 = xp.maximum(xp.max(xp.abs(U2), axis=1) / self.d1,
                        xp.max(xp.abs((self.D1 @ U2.T).T / self.l1), axis=1))
        return n1, n2

    def correction(self, Delta):
        """``(dU1, dU2)`` with ``T(dU1, dU2) = Delta`` (``Delta`` must sum to zero).

        ``dU1 = Omega1 D1 X``, ``dU2 = Omega2 D2 X^T`` with
        ``c1 Lw1 X + X c2 Lw2 = Delta`` solved in the eigenbases.
        """
        H = self.to_eig(Delta)
        g = self.bk.copy(self.corr_grid)
        g[0, 0] = 1.0
        H = H / g
        H[0, 0] = 0.0
        X = self.from_eig(H)
        dU1 = self.b1.omega[:, None] * (self.D1 @ X) * 1.0
        dU2 = self.b2.omega[:, None] * (self.D2 @ X.T)
        # omega = c / sigma^2 and Lw = D^T diag(1/sigma^2) D: T(dU) = c1 Lw1 X + X c2 Lw2.
        return dU1, dU2

    def flow_gemd_bounds(self, A, G1, G2):
        """Upper bounds of every edge GEMD of ``A`` from the flows ``G`` (scaled)."""
        out = []
        for b, R, G in ((self.b1, self.R1(A), G1), (self.b2, self.R2(A), G2)):
            f = G / b.sigma
            h = R - (b.Be @ f.T).T
            out.append(self.xp.abs(f) @ b.le + b.de * self.xp.sum(self.xp.abs(h), axis=1))
        return out


# ----------------------------------------------------------------------------- bounds

def _exact_gemds(prog, A):
    from ..gemd import continuity_energies

    return continuity_energies(np.maximum(A, 0.0), prog.source.as_tuple(),
                               prog.target.as_tuple())


class _ExactMax:
    """Exact largest edge GEMD of a map, evaluating only the edges that can attain it.

    Every edge's GEMD is at most its flow bound, so edges are evaluated (POT, exact) in order
    of decreasing bound until the next bound is below the largest exact value found: the
    result is the exact maximum over all edges, usually after a fraction of the edges (the
    ones whose constraints are nearly active).
    """

    def __init__(self, prog):
        from ..gemd import GEMD

        self.src_edges, self.tgt_edges = prog.source.edges, prog.target.edges
        self.g_tgt = GEMD(prog.target.n, *prog.target.as_tuple())   # rows of A
        self.g_src = GEMD(prog.source.n, *prog.source.as_tuple())   # columns of A
        self.evaluated = 0

    def __call__(self, A, b1, b2):
        A = np.maximum(A, 0.0)
        AT = A.T
        E1 = len(b1)
        bounds = np.concatenate([b1, b2])
        order = np.argsort(-bounds, kind="stable")
        best = -np.inf
        for k in order:
            # exact <= bound; stop with a margin for rounding in the bound itself
            if bounds[k] <= best * (1.0 - 1e-12) and best > 0:
                break
            if k < E1:
                p, q = self.src_edges[k]
                val = self.g_tgt(A[p], A[q])
            else:
                p, q = self.tgt_edges[k - E1]
                val = self.g_src(AT[p], AT[q])
            self.evaluated += 1
            best = max(best, val)
        return np.array([max(best, 0.0)])


def _primal_auto(phi0, beta, A, e1, e2, xp=np):
    """Feasible auto-form point from ``A`` (already shifted, >= 0) and edge GEMD bounds.

    Returns the objective value, the rescaled map ``t A`` and the scale ``t``.
    """
    s = max(float(xp.max(e1)), float(xp.max(e2)))
    lin = float(xp.sum(phi0 * A))
    quad = beta * float(xp.sum(A * A))
    if s <= 0:
        return 0.0, xp.zeros_like(A), 0.0
    tmax = 1.0 / s
    if quad > 0:
        t = min(tmax, max(0.0, -lin / (2.0 * quad)))
    else:
        t = tmax if lin < 0 else 0.0
    return t * lin + t * t * quad, t * A, t


def _primal_fixed(phi, beta, lam, P, e1, e2, xp=np):
    y = max(float(xp.max(e1)), float(xp.max(e2)))
    return float(xp.sum(phi * P)) + lam * y + beta * float(xp.sum(P * P)), y


def _dual_auto(S, phi0, beta, U1, U2):
    xp = S.xp
    G = phi0 + S.T(U1, U2)
    n1, n2 = S.dual_norms(U1, U2)
    pen = float(xp.sum(n1) + xp.sum(n2))
    if beta > 0:
        neg = S.bk.relu(-G)
        return -float(xp.sum(neg * neg)) / (4.0 * beta) - pen
    if bool(xp.any(G < -1e-12 * max(1.0, float(xp.max(xp.abs(phi0)))))):
        return -np.inf
    return -pen


def _simplex_min(G, beta, bk: Backend | None = None):
    """``min_{A in simplex} <G, A> + beta ||A||^2``."""
    if bk is None or bk.is_numpy:
        xp, proj = np, _proj_simplex
    else:
        xp = bk.xp

        def proj(v):
            return _proj_simplex_xp(xp, v)
    if beta <= 0:
        return float(xp.min(G))
    A = proj(-G / (2.0 * beta))
    return float(xp.sum(G * A) + beta * xp.sum(A * A))


def _dual_fixed(S, phi, beta, lam, U1, U2):
    xp = S.xp
    n1, n2 = S.dual_norms(U1, U2)
    pen = float(xp.sum(n1) + xp.sum(n2))
    th = 1.0 if pen <= lam else lam / pen
    G = phi + th * S.T(U1, U2)
    return _simplex_min(G, beta, S.bk)


# ----------------------------------------------------------------------------- solver

def solve_fast(
    program: Program,
    lam: float | None = None,
    *,
    tol: float = 1e-4,
    time_limit: float = 600.0,
    verbose: bool = False,
    max_iter: int = 1_000_000,
    rho: float | None = None,
    relax: float | None = None,
    check_every: int = 20,
    flow_power: float = 0.0,
    kappa_factor: float = 1.0,
    nonneg_block: bool | None = None,
    exact_check: bool = True,
    exact_factor: float = 20.0,
    exact_share: float = 0.2,
    anderson: int = 0,
    safeguard: float = 2.0,
    balance_every: int = 50,
    warm_start: dict | None = None,
    halpern: bool = False,
    block_weight: float = 1.0,
    restart_beta: tuple = (0.2, 0.8, 0.36),
    n_blas_threads: int | None = 1,
    balance_ratio: float = 10.0,
    balance_factor: float = 2.0,
    rho_scale: float | None = None,
    nonneg_weight: float = 0.1,
    backend: str = "numpy",
    device=None,
    compiled: bool | None = None,
    n_threads: int | None = 1,
) -> SolverResult:
    """Solve the automatic (``lam=None``) or fixed-lambda soft-map program to a certified gap.

    Parameters
    ----------
    program : Program
        The instance (``phi`` source patches x target patches, two patch graphs, ``beta``).
    lam : float or None
        Continuity weight of program (4); None for the automatic-lambda program (Appendix A).
    tol : float
        Relative optimality gap ``(upper - lower) / max(|upper|, |lower|)`` to stop at.
    time_limit : float
        Seconds. On expiry the best feasible map is returned with status ``"time_limit"``,
        its certified gap and a :class:`RuntimeWarning`.
    verbose : bool
        Print progress (iteration, bounds, gap, penalty).
    max_iter : int
        Iteration cap (treated like the time limit).
    rho : float, optional
        Initial ADMM penalty (default from the data scale; adapted by residual balancing).
    relax : float, optional
        Over-relaxation factor in ``(0, 2)`` (default 1.9 with ``halpern``, else 1.8).
        Iterations 1.6 -> 1.8, fixed form at 0.1 lambda*: FAUST 000-005 N = 40: 2650 -> 2430,
        N = 80: 2470 -> 2200; TOSCA cat0-cat1 N = 40: 920 -> 820, N = 80: 3790 -> 3380
        (1.9: 2570, 2110, 830, 3190); automatic form to 1e-2: FAUST N = 40: 220 -> 220,
        N = 80: 280 -> 230, cat N = 40: 460 -> 420, N = 80: 750 -> 690; to 1e-4: FAUST
        N = 40: 2110 -> 2020, cat N = 40: 4930 -> 4440.
    check_every : int
        Iterations between bound evaluations (about 7% of an iteration's cost each time).
        Default 20 (was 10; N = 80, FAUST 000-005: 2680 -> 2720 iterations, 3.9 -> 3.4 s;
        TOSCA cat0-cat1: 5180 -> 5180, 8.5 -> 7.6 s).
    flow_power, kappa_factor : float
        Metric of the splitting: flows scaled by ``l^flow_power``, disposal by
        ``kappa_factor * d``.
    nonneg_block : bool, optional
        Split ``A >= 0`` off as its own block (always for ``beta > 0`` and the fixed form;
        for the automatic LP the constraint is redundant and is dropped by default).
    exact_check : bool
        Evaluate the exact edge GEMDs (POT) for the primal bound once the cheap bound is
        within a few times ``tol`` and for the returned map.
    halpern : bool
        Halpern (anchored) iterations on the over-relaxed ADMM map with adaptive restarts as
        in r2HPDHG/PDLP: ``u <- k/(k+1) T(u) + 1/(k+1) u_anchor``; the anchor restarts at
        ``T(u)`` when the fixed-point residual drops below ``restart_beta[0]`` times its value
        at the last restart, below ``restart_beta[1]`` times it while rising, or after
        ``restart_beta[2]`` times the total iteration count (and whenever ``rho`` changes).
        Replaces Anderson acceleration when on. Measured (to the same certified gap): about
        1.2-1.5x fewer iterations on the TOSCA cat pair (N = 20, 40) and on the small QP of the
        tests, neutral on FAUST; off by default because the map it stops at is farther from
        the QP's unique optimiser (L1 4e-3 instead of 4e-4 at gap 1e-5 on the test QP: the
        small beta term pins ``A`` much more loosely than the objective).
    restart_beta : (float, float, float)
        Sufficient, necessary and artificial restart factors of ``halpern``.
    block_weight : float
        Penalty of the source-edge block relative to the target-edge block (experimental).
    balance_ratio, balance_factor : float
        Residual balancing: ``rho`` is multiplied / divided by ``balance_factor`` when the
        relative primal and dual residuals differ by more than ``balance_ratio``.
    rho_scale : float, optional
        Automatic form (and the fixed form when given): initial
        ``rho`` = ``rho_scale * max |Phi - mean Phi|``. The fixed form's default is
        ``rho = max(60 lam, 20 max |Phi - mean Phi|)``, times 3 per doubling of
        ``n = sqrt(N1 N2)`` above 80 (measured at 0.2 lambda*, N = 160, factor 1/3 / 1 / 3:
        FAUST 000-005 17720 / 14960 / 5290 iterations, TOSCA cat0-cat1 - / 7030 / 4900): its edge multipliers have dual norms
        summing to ``lam`` while the map sums to 1, and the penalty that residual balancing
        settles at grows with ``lam``, not with ``Phi`` (best rho / lam 40-85 on the four
        instances below). Measured iterations of the fixed form at 0.1 lambda* (tol 1e-4),
        old default 20 max|Phi - mean Phi| -> 60 lam: FAUST 000-005 N = 40: 3590 -> 2650,
        TOSCA cat0-cat1 N = 40: 1990 -> 920 (at 0.03 / 0.3 / 1 lambda*: 1660 -> 730,
        2670 -> 1690, 4110 -> 2640), FAUST N = 80: 8970 -> 2470, cat N = 80: 4350 -> 3790.
        Automatic form: default 2 below ``n = sqrt(N1 N2) = 30``, ``30 max(1, n / 80)^3``
        up to 160 (N = 160: 240) and ``240 (n / 160)^2`` above (N = 320: 960). Measured
        iterations to 1e-4 (FAUST 000-005 / TOSCA cat0-cat1, with residual balancing):
        N = 40, 20 / 30: 1930 / 2430, 4480 / 3440; N = 80, 20 / 30 / 40 / 60 / 80: FAUST
        3420 / 2680 / 2630 / 3550 / 4200, cat 6570 / 5180 / 6580 / 4900 / 5070; N = 160,
        160 / 240 / 320 / 640: FAUST 6980 / 6000 / - / -, cat 13380 / 11770 / 11440 / 17230;
        N = 320, cat, 1920 / 1000: not converged at 600 s (gap 2.3e-4, 26534 iterations) /
        21660 iterations (495.8 s); gap after 6000 iterations 6.7e-3 / 3.8e-3. Below 30
        patches (2 -> 20): FAUST N = 20: 1810 ->
        2950, TOSCA N = 20: 3290 -> 4030 (the optimal penalty grows with the size of the
        objective; residual balancing alone gets there slowly).
    nonneg_weight : float
        Penalty of the ``A >= 0`` block relative to ``rho`` (kept through balancing).
        Default 0.1: measured iterations to gap 1e-4 (beta = 1e-3), weight 1 -> 0.1:
        TOSCA cat0-cat1 N = 20: 15020 -> 3290, N = 40: 36830 -> 6200; FAUST 000-005
        N = 40: 3350 -> 3110, N = 80: 6710 -> 8900 (0.01 behaves like 0.1, 10 is 7x worse).
    n_blas_threads : int or None
        OpenBLAS threads (and PyTorch's CPU threads with ``backend="torch"``) during the
        solve (restored afterwards; process-wide while it runs).
        Default 1: the dense products are small and threaded BLAS synchronisation cost up to
        100x their work on a busy machine (:mod:`softmaps.solvers.fast_blas`). None: leave
        the setting alone.
    exact_share : float
        Near the end (gap within ``exact_factor * tol``) the newest map's exact GEMDs are
        evaluated even when its flow bound is not the best, at every ``round(1 /
        exact_share)``-th bound check (0: never). Paced by checks rather than by time so that
        results do not depend on the machine's load.
    warm_start : dict, optional
        ``result.info["state"]`` of an earlier solve of the same program (for a lambda sweep).
    backend : {"numpy", "torch", "cupy", "array_api_strict"}
        Array library of the ADMM loop (eigenbasis transforms, projections, residuals, the
        cheap bounds). ``"numpy"`` (default) is the original NumPy/SciPy code. The others go
        through the array API (optional extra ``softmaps[gpu]``: ``array-api-compat`` plus
        the library, imported only when requested) with dense incidence matrices, in
        float64; the exact GEMDs (POT), the eigendecompositions and the setup stay on the CPU
        and are converted at those boundaries. ``"array_api_strict"`` is for testing that
        the loop uses the standard only. The iterates agree with NumPy's up to rounding, so
        the iteration count may differ by a bound check or so.
    device : str, optional
        Device of the arrays for a non-NumPy backend (e.g. ``"cuda"``, ``"cuda:1"``);
        None: the library's default (the CPU for torch, the current GPU for cupy).
        Every iteration syncs a few scalars (residual norm, projection activity) to the host.
    compiled : bool, optional
        Run the edge-block half of each step (flows, over-relaxation, row projections,
        multiplier update, residual) in the compiled kernels of
        :mod:`softmaps.solvers._kernels` (Numba, optional extra ``softmaps[fast]``; NumPy
        backend only; True without Numba is a ParameterError). None (default): when Numba is
        installed. Same iterates as the NumPy code up to rounding (1.8-2.7x faster at N = 40-80,
        measured in the README). Both start each projection from the previous iteration's
        thresholds.
    n_threads : int or None
        Threads of the compiled path: with 2 or more, and from ``sqrt(N1 N2) = 120``
        patches on, the two edge blocks (their dense products and kernels), the two halves of
        the x-step's right-hand side and the eigenbasis transforms run side by side in two
        threads (more are not used; below 120 patches the hand-offs cost more than they save:
        FAUST 000-005 N = 40, one / two threads: 1.0 / 1.9 s, N = 80: 3.5 / 3.8 s; TOSCA
        cat0-cat1 N = 160, 1500 iterations: 11.1 / 7.5 s). The result does not depend on it
        (the same operations run in another thread). Default 1: processes that each use
        several threads (a collection's workers) slow each other down. None: two when the
        process may use two cores or more. Keep ``n_blas_threads=1`` with it (two threads
        each calling multi-threaded BLAS oversubscribe the cores).

    Returns
    -------
    SolverResult
        ``A`` source x target patches (automatic form: unnormalised with ``min A = 0``; fixed
        form: a probability matrix), ``objective`` = the upper bound attained by ``A``
        (exactly feasible), ``gap`` = certified relative gap, ``info`` with ``lower``,
        ``upper``, ``y`` (fixed form), ``row_gemd`` / ``col_gemd`` and ``stop``.

    Raises
    ------
    SolverError
        Non-finite iterates (NaN input or divergence).
    """
    bk = get_backend(backend, device)
    with blas_threads(n_blas_threads), bk.cpu_threads(n_blas_threads), ExitStack() as stack:
        t_start = time.perf_counter()
        xp = bk.xp
        if compiled and not (bk.is_numpy and _kernels.available()):
            raise ParameterError("compiled=True needs the NumPy backend and Numba "
                                 "(pip install softmaps[fast])")
        if compiled is None:
            compiled = bk.is_numpy and _kernels.available()
        if n_threads is not None:
            n_threads = check_int("n_threads", n_threads, 1)
        pool = None     # set below, once the program's size is known

        def both(f1, f2):
            """``(f1(), f2())``, the second in the pool's thread when there is one."""
            if pool is None:
                return f1(), f2()
            fut = pool.submit(f2)
            try:
                r1 = f1()
            except BaseException:
                fut.exception()     # wait for the other half; the caller's error wins
                raise
            return r1, fut.result()
        # thresholds of the previous projection of each block: the next one starts there
        tau_prev: dict = {}
        # (the compiled path projects inside _kernels.edge_step)
        if bk.is_numpy:
            def proj_l1(X_, w_, t_, cone_, out, key):
                out[...], tau_ = _proj_l1_rows(X_, w_, t_, cone_, tau0=tau_prev.get(key))
                tau_prev[key] = tau_
                return tau_
        else:
            def proj_l1(X_, w_, t_, cone_, out, key):
                out[...], tau_ = _proj_l1_rows_xp(xp, X_, w_, t_, cone_)
                return tau_
        if bk.is_numpy:
            proj_simplex = _proj_simplex
        else:

            def proj_simplex(v_):
                return _proj_simplex_xp(xp, v_)
        if not isinstance(program, Program):
            raise ParameterError("solve_fast needs a softmaps.program.Program")
        fixed = lam is not None
        if fixed:
            lam = check_lambda(lam)
        if not (time_limit > 0):
            raise ParameterError(f"time limit must be positive, got {time_limit}")
        if not (tol > 0):
            raise ParameterError(f"tolerance must be positive, got {tol}")
        if relax is None:
            relax = 1.9 if halpern else 1.8
        if not (0 < relax < 2):
            raise ParameterError(f"relaxation must be in (0, 2), got {relax}")
        phi = np.asarray(program.phi, dtype=np.float64)
        if not np.all(np.isfinite(phi)):
            raise SolverError("Phi has NaN or infinite entries")
        N1, N2 = program.shape
        phi0 = phi - phi.mean()
        beta = program.beta_fixed if fixed else program.beta_auto
        if nonneg_block is None:
            nonneg_block = fixed or beta > 0
        S = _Structure(program, flow_power, kappa_factor, block_weight)
        b1, b2 = S.b1, S.b2
        n_eff = np.sqrt(N1 * N2)
        if compiled:
            ends1, ends2 = _kernels.edge_ends(b1.C), _kernels.edge_ends(b2.C)
            h1 = N1 // 2
            if ((_usable_cores() if n_threads is None else n_threads) >= 2
                    and n_eff >= _MIN_PATCHES_THREADS):
                # the two edge blocks are independent: their dense products (BLAS, one
                # thread each with the default n_blas_threads) and kernels (GIL released)
                # run side by side
                pool = stack.enter_context(
                    ThreadPoolExecutor(1, thread_name_prefix="softmaps"))

        # --- scale: work with phi normalised to unit std so that rho's default is data-free.
        scale = float(np.abs(phi0).max())
        if scale <= 0 or not np.isfinite(scale):
            scale = 1.0

        # --- state: one flat vector u = (Z1, W1, Z2, W2[, Z0, W0][, T1, WT1, T2, WT2])
        shapes = [("Z1", (b1.Er, b1.Ee + N2)), ("W1", (b1.Er, b1.Ee + N2)),
                  ("Z2", (b2.Er, b2.Ee + N1)), ("W2", (b2.Er, b2.Ee + N1))]
        if nonneg_block:
            shapes += [("Z0", (N1, N2)), ("W0", (N1, N2))]
        if fixed:
            shapes += [("T1", (b1.Er,)), ("WT1", (b1.Er,)), ("T2", (b2.Er,)), ("WT2", (b2.Er,))]
        offsets = {}
        pos = 0
        for name, shp in shapes:
            size = int(np.prod(shp))
            offsets[name] = (pos, pos + size, shp)
            pos += size
        n_state = pos
        tail0 = offsets["W2"][1]    # state entries after the edge blocks

        def view(u, name):
            a, b, shp = offsets[name]
            part = u[a:b]
            return part.reshape(shp) if isinstance(part, np.ndarray) else xp.reshape(part, shp)

        u = np.zeros(n_state)
        if nonneg_block:
            view(u, "Z0")[:] = 1.0 / (N1 * N2) if fixed else 0.0
        if rho is None:
            if fixed and rho_scale is None:
                # the multipliers scale with lam (sum of edge dual norms = lam), the map is a
                # probability matrix: rho ~ lam; and the best penalty grows with the size,
                # 3x per doubling above 80 patches (measured: see the docstring)
                rho = (max(_RHO_PER_LAM * lam, 20.0 * scale)
                       * 3.0 ** max(0.0, np.log2(n_eff / 80.0)))
            else:
                if rho_scale is None:
                    # the best penalty grows with the size (see the docstring)
                    if n_eff < 30:
                        rho_scale = 2.0
                    elif n_eff <= 160:
                        rho_scale = 30.0 * max(1.0, n_eff / 80.0) ** 3
                    else:   # slower growth above 160 (measured at 320, see the docstring)
                        rho_scale = 240.0 * (n_eff / 160.0) ** 2
                rho = rho_scale * scale
        rho0 = nonneg_weight * rho if nonneg_block else 0.0
        if warm_start is not None:
            if warm_start.get("n_state") != n_state:
                raise ParameterError("warm start state does not match this program/form")
            u = np.array(warm_start["u"], dtype=np.float64)
            rho, rho0 = float(warm_start["rho"]), float(warm_start["rho0"])

        om1 = b1.omega[:, None]
        om2 = b2.omega[:, None]
        omsum = float(b1.omega.sum() + b2.omega.sum())
        # penalty weights of the state entries (for residual norms), W-parts only
        wts = np.zeros(n_state)
        for name, om in (("Z1", om1), ("W1", om1), ("Z2", om2), ("W2", om2)):
            a, b_, shp = offsets[name]
            wts[a:b_] = np.broadcast_to(om, shp).ravel()
        for name in ("Z0", "W0"):
            if name in offsets:
                a, b_, _ = offsets[name]
                wts[a:b_] = rho0 / rho if rho > 0 else 1.0
        for name, om in (("T1", b1.omega), ("WT1", b1.omega), ("T2", b2.omega), ("WT2", b2.omega)):
            if name in offsets:
                a, b_, _ = offsets[name]
                wts[a:b_] = om
        sw = np.sqrt(wts)
        # --- from here on the loop's arrays live on the backend (no-op for NumPy)
        S.to_backend(bk)
        om1 = b1.omega[:, None]
        om2 = b2.omega[:, None]
        sw = bk.asarray(sw)
        u = bk.asarray(u)
        phi = bk.asarray(phi)
        phi0 = bk.asarray(phi0)

        def diag_of(rho, rho0):
            dg = 2.0 * beta + rho0 + rho * S.grid_np
            if dg[0, 0] <= 0:
                dg = dg.copy()
                dg[0, 0] = np.inf   # shift mode of the automatic LP: keep A's mean at 0
            return bk.asarray(dg), bool(np.isfinite(dg[0, 0]))

        dg, dg_finite = diag_of(rho, rho0)
        X = {}
        # the plain iteration needs no old iterate: the kernels overwrite it
        in_place = anderson == 0 and not halpern

        def numpy_edge_update(Z1, W1, Z2, W2, P1, P2, Y1, Y2, R1, R2, t01, t02, want_ux,
                              Z1n, W1n, Z2n, W2n):
            """NumPy form of :func:`softmaps.solvers._kernels.edge_step` for both blocks."""
            G1 = P1 + b1.rightT((R1 - Y1) @ b1.M)
            G2 = P2 + b2.rightT((R2 - Y2) @ b2.M)
            # V = relax * Kx + (1 - relax) * Z + W, written into W-slots first
            W1n[:, : b1.Ee] = G1
            W1n[:, b1.Ee:] = R1 - b1.right(G1)
            W2n[:, : b2.Ee] = G2
            W2n[:, b2.Ee:] = R2 - b2.right(G2)
            if want_ux:
                # multipliers consistent with the x-step (exact stationarity in A and G)
                X["Ux1"] = b1.kappa * rho * om1 * (W1n[:, b1.Ee:] - Z1[:, b1.Ee:]
                                                   + W1[:, b1.Ee:])
                X["Ux2"] = b2.kappa * rho * om2 * (W2n[:, b2.Ee:] - Z2[:, b2.Ee:]
                                                   + W2[:, b2.Ee:])
            for Wn, Z, W in ((W1n, Z1, W1), (W2n, Z2, W2)):
                Wn *= relax
                Wn += (1.0 - relax) * Z
                Wn += W
            tau1 = proj_l1(W1n, b1.w, t01, fixed, Z1n, 1)
            tau2 = proj_l1(W2n, b2.w, t02, fixed, Z2n, 2)
            W1n -= Z1n
            W2n -= Z2n
            return G1, G2, tau1, tau2

        def step(u):
            """One over-relaxed ADMM step ``u -> g(u)``; the x-iterate goes to ``X``."""
            Z1, W1, Z2, W2 = (view(u, k) for k in ("Z1", "W1", "Z2", "W2"))
            P1 = P2 = None
            if compiled:
                cached = X.get("Ynext")
                if cached is not None and cached[0] is u:
                    # formed by the previous step's kernels while its rows were in cache
                    Y1, Y2 = cached[1], cached[2]
                else:
                    Y1, Y2 = both(lambda: _kernels.split_sum(Z1, W1, ends1, N2),
                                  lambda: _kernels.split_sum(Z2, W2, ends2, N1))
            else:
                P1 = Z1[:, : b1.Ee] - W1[:, : b1.Ee]
                Q1 = Z1[:, b1.Ee:] - W1[:, b1.Ee:]
                P2 = Z2[:, : b2.Ee] - W2[:, : b2.Ee]
                Q2 = Z2[:, b2.Ee:] - W2[:, b2.Ee:]
                Y1 = Q1 + b1.right(P1)          # (E1, N2)
                Y2 = Q2 + b2.right(P2)          # (E2, N1)
            rhs1, rhs2 = both(lambda: (S.D1T @ (om1 * Y1)) @ b1.M,
                              lambda: (S.D2T @ (om2 * Y2)) @ b2.M)
            rhs = -(phi0)
            rhs = rhs + rho * b1.kappa * rhs1
            rhs = rhs + rho * b2.kappa * rhs2.T
            if nonneg_block:
                Z0, W0 = view(u, "Z0"), view(u, "W0")
                rhs = rhs + rho0 * (Z0 - W0)
            if compiled:
                # the eigenbasis transforms by halves of the rows: the same products whatever
                # the thread count, the halves side by side when there are two threads
                H = np.empty_like(rhs)
                both(lambda: np.matmul(S.V1T[:h1] @ rhs, S.V2, out=H[:h1]),
                     lambda: np.matmul(S.V1T[h1:] @ rhs, S.V2, out=H[h1:]))
                H /= dg
                if not dg_finite:
                    H[0, 0] = 0.0
                A = np.empty_like(H)
                both(lambda: np.matmul(S.V1[:h1] @ H, S.V2T, out=A[:h1]),
                     lambda: np.matmul(S.V1[h1:] @ H, S.V2T, out=A[h1:]))
                # the kernels update the edge blocks in place (on a copy when the
                # accelerated variants still need the old iterate)
                un = u if in_place else u.copy()
                tail_old = u[tail0:].copy() if anderson == 0 else None
            else:
                H = S.to_eig(rhs) / dg
                if not dg_finite:
                    H[0, 0] = 0.0
                A = S.from_eig(H)
                R1 = b1.kappa * S.R1(A)
                R2 = b2.kappa * S.R2(A)
                un = xp.empty_like(u)
                tail_old = None
            Z1n, W1n, Z2n, W2n = (view(un, k) for k in ("Z1", "W1", "Z2", "W2"))
            if fixed:
                T1, WT1, T2, WT2 = (view(u, k) for k in ("T1", "WT1", "T2", "WT2"))
                y = (float(xp.sum(b1.omega * (T1 - WT1)) + xp.sum(b2.omega * (T2 - WT2)))
                     - lam / rho) / omsum
                X["y"] = y
                t01 = relax * y + (1 - relax) * T1 + WT1
                t02 = relax * y + (1 - relax) * T2 + WT2
            else:
                t01, t02 = ones1, ones2
            want_ux = bool(X.get("want_ux"))
            if compiled:
                def half(b, Zn_, Wn_, R_, Y_, ends_, t0_, key):
                    return _kernels.edge_step(Zn_, Wn_, (R_ - Y_) @ b.M, R_, ends_, relax, b.w,
                                              t0_, fixed, tau_prev.get(key), b.omega, want_ux)

                (G1, tau1, res1, K1, Yn1), (G2, tau2, res2, K2, Yn2) = both(
                    lambda: half(b1, Z1n, W1n, b1.kappa * S.R1(A), Y1, ends1, t01, 1),
                    lambda: half(b2, Z2n, W2n, b2.kappa * S.R2(A), Y2, ends2, t02, 2))
                tau_prev[1], tau_prev[2] = tau1, tau2
                X["res_edges"] = res1 + res2
                X["Ynext"] = (un, Yn1, Yn2)
                if want_ux:
                    # multipliers consistent with the x-step (exact stationarity in A and G)
                    X["Ux1"] = b1.kappa * rho * om1 * K1
                    X["Ux2"] = b2.kappa * rho * om2 * K2
            else:
                G1, G2, tau1, tau2 = numpy_edge_update(
                    Z1, W1, Z2, W2, P1, P2, Y1, Y2, R1, R2, t01, t02, want_ux, Z1n, W1n,
                    Z2n, W2n)
            X["A"] = A
            if G1 is not None:   # (the compiled path forms the flows for the bounds only)
                X.update(G1=G1, G2=G2)
            if want_ux and nonneg_block:
                X["M0x"] = rho0 * (A - view(u, "Z0") + view(u, "W0"))
            if fixed:
                view(un, "T1")[...] = t01 + tau1
                view(un, "T2")[...] = t02 + tau2
                view(un, "WT1")[...] = -tau1
                view(un, "WT2")[...] = -tau2
            if nonneg_block:
                V0 = relax * A + (1 - relax) * Z0 + W0
                Z0n = proj_simplex(V0) if fixed else bk.relu(V0)
                view(un, "Z0")[...] = Z0n
                view(un, "W0")[...] = V0 - Z0n
            if tail_old is not None:   # (Anderson forms the whole residual itself)
                X["res_tail"] = float(bk.norm((un[tail0:] - tail_old) * sw[tail0:]) ** 2)
            return un

        ones1 = bk.asarray(np.ones(b1.Er))
        ones2 = bk.asarray(np.ones(b2.Er))

        best = dict(upper=np.inf, lower=-np.inf, A=None, y=None, exact=False)
        exact_max = _ExactMax(program)
        history = []
        n_exact = 0
        t_exact = 0.0
        n_near = 0  # bound checks within exact_factor * tol of the target gap
        # Extra exact evaluations are paced by bound checks, not by the clock, so that the
        # result does not depend on the machine's load (the same input gives the same map).
        exact_period = max(1, int(round(1.0 / exact_share))) if exact_share > 0 else 0

        def primal(P, e1, e2):
            """Value, feasible map, budget y (fixed form) and scale of map P whose edge GEMDs
            are bounded by e1, e2."""
            if fixed:
                val, yy = _primal_fixed(phi, beta, lam, P, e1, e2, xp)
                return val, P, yy, 1.0
            val, Pf, ts = _primal_auto(phi0, beta, P, e1, e2, xp)
            return val, Pf, None, ts

        def certify(u, force_exact=False, duals=()):
            """Update the bounds; ``duals``: extra ``(U1, U2, M0)`` potentials to try."""
            nonlocal n_exact, t_exact, n_near
            A, G1, G2 = X["A"], X["G1"], X["G2"]
            W1, W2 = view(u, "W1"), view(u, "W2")
            # ---- lower bound from the disposal multipliers (valid for any U). Besides those
            # of ``u`` (exact in the dual cones, G-stationary only at convergence), the
            # multipliers of the x-step (exactly stationary in A and the flows) are tried:
            # their dual norms carry no flow-stationarity excess, a much tighter bound.
            cost = phi if fixed else phi0
            dual = ((lambda V1, V2: _dual_fixed(S, phi, beta, lam, V1, V2)) if fixed else
                    (lambda V1, V2: _dual_auto(S, phi0, beta, V1, V2)))
            lbs = []
            own = (b1.kappa * rho * om1 * W1[:, b1.Ee:], b2.kappa * rho * om2 * W2[:, b2.Ee:],
                   rho0 * view(u, "W0") if nonneg_block else None)
            for U1, U2, M0 in (own,) + tuple(duals):
                lbs.append((dual(U1, U2), U1, U2))
                # corrected potentials: reduced cost moved to its stationary value
                Gc = cost + S.T(U1, U2)
                if not fixed and beta == 0:
                    target = xp.zeros_like(A)
                else:
                    target = -2.0 * beta * A
                    if nonneg_block:
                        target = target - M0
                target = target + (xp.sum(Gc) - xp.sum(target)) / (N1 * N2)
                dU1, dU2 = S.correction(target - Gc)
                lbs.append((dual(U1 + dU1, U2 + dU2), U1 + dU1, U2 + dU2))
            lower, Ub1, Ub2 = max(lbs, key=lambda t_: t_[0])
            if lower > best["lower"]:
                best["dual"] = (Ub1, Ub2)
            # ---- upper bound from the current map (flows bound the GEMDs)
            if fixed:
                cands = [proj_simplex(A)]
                if nonneg_block:
                    cands.append(view(u, "Z0"))
            else:
                cands = [A - xp.min(A)]
                if nonneg_block:
                    Z0 = view(u, "Z0")
                    cands.append(Z0 - xp.min(Z0))
            latest = None
            for P in cands:
                e1, e2 = S.flow_gemd_bounds(P, G1, G2)
                val, Pf, yy, ts = primal(P, e1, e2)
                if latest is None or val < latest[0]:
                    latest = (val, Pf, ts * e1, ts * e2)
                if val < best["upper"]:
                    best.update(upper=val, A=bk.copy(Pf), y=yy, exact=False,
                                bounds=(ts * e1, ts * e2))
            best["lower"] = max(best["lower"], lower)
            gap = _rel_gap(best["upper"], best["lower"])
            want = exact_check and (force_exact or gap <= exact_factor * tol) and not best["exact"]
            if want and np.isfinite(best["lower"]):
                t0 = time.perf_counter()
                cur = best["A"]
                # exact GEMDs (POT) on the CPU
                cur_np = bk.to_numpy(cur)
                if "bounds" in best:
                    e1 = bk.asarray(exact_max(cur_np, *map(bk.to_numpy, best["bounds"])))
                    e2 = e1
                else:
                    e1, e2 = map(bk.asarray, _exact_gemds(program, cur_np))
                n_exact += 1
                val, Pf, yy, _ = primal(cur, e1, e2)
                best.update(upper=min(val, best["upper"]), exact=True)
                if val <= best["upper"]:
                    best.update(A=Pf, y=yy)
                t_exact += time.perf_counter() - t0
                gap = _rel_gap(best["upper"], best["lower"])
            elif (exact_check and gap <= exact_factor * tol and latest is not None
                  and latest[0] > best["upper"] and exact_period
                  and (n_near := n_near + 1) % exact_period == 0):
                # The flow bound of the newest map is looser than the best exact bound, but
                # its exact GEMDs may be tighter: evaluate them (every exact_period checks).
                t0 = time.perf_counter()
                _, cur, c1, c2 = latest
                em = bk.asarray(exact_max(bk.to_numpy(cur), bk.to_numpy(c1), bk.to_numpy(c2)))
                n_exact += 1
                val, Pf, yy, _ = primal(cur, em, em)
                if val < best["upper"]:
                    best.update(upper=val, A=bk.copy(Pf), y=yy, exact=True)
                t_exact += time.perf_counter() - t0
                gap = _rel_gap(best["upper"], best["lower"])
            return gap

        # ---------------- main loop: ADMM with safeguarded Anderson acceleration
        it = 0
        stop = None
        gap = np.inf
        mem_dF, mem_dG = [], []
        f_prev = g_prev = None
        n_aa = n_rej = 0
        res_plain = np.inf
        u_plain = None
        last_aa = False
        anchor = None
        kh = n_restart = 0
        r_restart = r_prev = np.inf
        next_balance, it_balance, balance_stretch, last_fac = balance_every, 0, 1, None
        while True:
            # flows and x-step multipliers at bound checks, and for the last step before a
            # time-limit stop (the final bounds then use flows of the same iterate)
            X["want_ux"] = ((it + 1) % check_every == 0
                            or time.perf_counter() - t_start >= time_limit)
            gu = step(u)
            it += 1
            if compiled and anderson == 0:
                # the kernels summed the edge blocks' part; the rest is small
                f = None
                fn = float(np.sqrt(X["res_edges"] + X["res_tail"]))
            else:
                f = (gu - u) * sw
                # no BLAS here: a threaded ddot stalls on busy cores
                fn = bk.norm(f)
            if not np.isfinite(fn):
                raise SolverError(f"fast solver diverged (non-finite iterate at iteration {it})")
            if last_aa and fn > safeguard * res_plain and u_plain is not None:
                # reject the accelerated point: restart from the last plain iterate
                n_rej += 1
                u = u_plain
                mem_dF.clear()
                mem_dG.clear()
                f_prev = g_prev = None
                last_aa = False
                continue
            res_plain = fn
            u_plain = gu
            if halpern:
                kh += 1
                if anchor is None:
                    r_restart = r_prev = fn
                b_suff, b_nec, b_art = restart_beta
                if (anchor is None or fn <= b_suff * r_restart
                        or (fn <= b_nec * r_restart and fn > r_prev) or kh >= b_art * it):
                    anchor = bk.copy(gu)
                    kh = 0
                    r_restart = fn
                    n_restart += 1
                    u = gu
                else:
                    u = (kh / (kh + 1.0)) * gu + (1.0 / (kh + 1.0)) * anchor
                r_prev = fn
            if anderson > 0:
                if f_prev is not None:
                    mem_dF.append(f - f_prev)
                    mem_dG.append(gu - g_prev)
                    if len(mem_dF) > anderson:
                        mem_dF.pop(0)
                        mem_dG.pop(0)
                f_prev, g_prev = f, gu
            if halpern:
                pass
            elif anderson > 0 and len(mem_dF) >= 2:
                if bk.is_numpy:
                    dF = np.array(mem_dF)
                    gram, rhs_aa = dF @ dF.T, dF @ f
                else:   # small Gram system solved on the CPU
                    dF = xp.stack(mem_dF)
                    gram, rhs_aa = bk.to_numpy(dF @ dF.T), bk.to_numpy(dF @ f)
                reg = 1e-10 * np.trace(gram) + 1e-300
                try:
                    gam = np.linalg.solve(gram + reg * np.eye(len(gram)), rhs_aa)
                except np.linalg.LinAlgError:
                    gam = None
                if gam is not None and np.all(np.isfinite(gam)) and np.abs(gam).max() < 1e4:
                    if bk.is_numpy:
                        u = gu - np.array(mem_dG).T @ gam
                    else:
                        u = gu - xp.stack(mem_dG).T @ bk.asarray(gam)
                    n_aa += 1
                    last_aa = True
                else:
                    u = gu
                    last_aa = False
            else:
                u = gu
                last_aa = False
            if it % check_every == 0:
                if not (bool(xp.all(xp.isfinite(X["A"]))) and bool(xp.all(xp.isfinite(u)))):
                    raise SolverError(
                        f"fast solver diverged (non-finite iterate at iteration {it})")
                gap = certify(gu, duals=[(X["Ux1"], X["Ux2"], X.get("M0x"))])
                elapsed = time.perf_counter() - t_start
                history.append((it, elapsed, best["upper"], best["lower"], gap, rho))
                if verbose:
                    print(f"[fast] it {it:6d} t {elapsed:7.2f}s  up {best['upper']:.8e} "
                          f"lo {best['lower']:.8e} gap {gap:.2e} rho {rho:.3e} res {fn:.2e} "
                          f"aa {n_aa} rej {n_rej}", flush=True)
                if gap <= tol:
                    stop = "tolerance"
                    break
                if elapsed >= time_limit:
                    stop = "time_limit"
                    break
                if it >= max_iter:
                    stop = "max_iter"
                    break
                # residual balancing of rho (primal vs dual residual of the plain step)
                if balance_every and it >= next_balance:
                    Z1o, Z2o = view(u_plain, "Z1"), view(u_plain, "Z2")
                    W1o, W2o = view(u_plain, "W1"), view(u_plain, "W2")
                    Kz1 = xp.concat([X["G1"], b1.kappa * S.R1(X["A"]) - b1.right(X["G1"])],
                                    axis=1)
                    Kz2 = xp.concat([X["G2"], b2.kappa * S.R2(X["A"]) - b2.right(X["G2"])],
                                    axis=1)
                    rp = float(xp.sqrt(xp.sum(om1 * (Kz1 - Z1o) ** 2)
                                       + xp.sum(om2 * (Kz2 - Z2o) ** 2)))
                    nz = float(xp.sqrt(xp.sum(om1 * Z1o**2) + xp.sum(om2 * Z2o**2))) + 1e-300
                    nw = float(xp.sqrt(xp.sum(om1 * W1o**2) + xp.sum(om2 * W2o**2))) + 1e-300
                    zcat = xp.concat([xp.reshape(Z1o, (-1,)), xp.reshape(Z2o, (-1,))])
                    # dual residual ~ rho * change of Z between plain steps
                    if "Zlast" in X:
                        dz = (zcat - X["Zlast"]) * X["swz"]
                        rd = (np.linalg.norm(dz) if bk.is_numpy
                              else float(xp.linalg.vector_norm(dz))) / nz
                    else:
                        rd = None
                    X["Zlast"] = zcat
                    span, it_balance = it - it_balance, it
                    next_balance = it + balance_every * balance_stretch
                    X["swz"] = xp.concat(
                        [xp.reshape(xp.broadcast_to(xp.sqrt(om1), Z1o.shape), (-1,)),
                         xp.reshape(xp.broadcast_to(xp.sqrt(om2), Z2o.shape), (-1,))])
                    if rd is not None:
                        rp_rel = rp / nz
                        rd_rel = rd * nz / nw / span
                        fac = None
                        if rp_rel > balance_ratio * rd_rel:
                            fac = balance_factor
                        elif rd_rel > balance_ratio * rp_rel:
                            fac = 1.0 / balance_factor
                        if fac is not None:
                            if last_fac is not None and (fac > 1) != (last_fac > 1):
                                # rho went back: balance half as often (limit cycles of
                                # rho were seen on small fixed-form QPs)
                                balance_stretch *= 2
                                next_balance = it + balance_every * balance_stretch
                            last_fac = fac
                            rho *= fac
                            rho0 *= fac
                            # (u and u_plain are often the same array: scale it once)
                            for arr in {id(u): u, id(u_plain): u_plain}.values():
                                for k in ("W1", "W2", "W0", "WT1", "WT2"):
                                    if k in offsets:
                                        view(arr, k)[...] /= fac
                            X.pop("Ynext", None)
                            dg, dg_finite = diag_of(rho, rho0)
                            mem_dF.clear()
                            mem_dG.clear()
                            f_prev = g_prev = None
                            last_aa = False
                            anchor = None
                            X.pop("Zlast")
            elif (time.perf_counter() - t_start >= time_limit and best["A"] is not None
                  and X["want_ux"]):   # (the step that formed the flows, see above)
                stop = "time_limit"
                break

        if not best["exact"]:
            gap = certify(u_plain, force_exact=exact_check)
        gap = _rel_gap(best["upper"], best["lower"])
        status = "optimal" if gap <= tol else "time_limit"
        Aout = np.array(bk.to_numpy(best["A"]), dtype=np.float64)
        if fixed:
            Aout = np.maximum(Aout, 0.0)
            Aout /= Aout.sum()
        else:
            Aout = Aout - Aout.min()
        if status != "optimal":
            warnings.warn(f"fast solver stopped ({stop}) at relative gap {gap:.2e} > tol {tol:g}; "
                          "returning the best feasible map", RuntimeWarning, stacklevel=2)
        seconds = time.perf_counter() - t_start
        info = dict(lower=best["lower"], upper=best["upper"], stop=stop, exact_bound=best["exact"],
                    rho=rho, n_exact=n_exact, exact_seconds=t_exact,
                        exact_edges=exact_max.evaluated, history=history,
                    n_variables=int(N1 * N2 + b1.Er * b1.Ee + b2.Er * b2.Ee + (1 if fixed else 0)),
                    anderson_steps=n_aa, anderson_rejected=n_rej, restarts=n_restart,
                    y=best["y"], backend=bk.name,
                    dual=(None if best.get("dual") is None
                          else tuple(bk.to_numpy(d) for d in best["dual"])))
        info["state"] = dict(u=bk.to_numpy(u_plain), rho=rho, rho0=rho0, n_state=n_state)
        info["last_x"] = {k: bk.to_numpy(X[k]) for k in ("A", "G1", "G2")}
        return SolverResult(A=Aout, objective=float(best["upper"]), status=status, gap=float(gap),
                            seconds=seconds, iterations=it, solver="fast", info=info)


def _usable_cores() -> int:
    """Cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _rel_gap(upper, lower):
    if not np.isfinite(upper) or not np.isfinite(lower):
        return np.inf
    den = max(abs(upper), abs(lower), 1e-300)
    return max(0.0, (upper - lower) / den)
