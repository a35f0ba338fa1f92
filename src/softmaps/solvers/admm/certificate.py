"""The solver's certificate: a lower bound from edge potentials, an exactly feasible upper bound.

*Lower bound.* For any edge potentials ``U1, U2`` (one row per edge), Lagrangian duality
gives ``min_A <Phi + D1^T U1 + U2^T D2, A> + beta ||A||^2 - sum_e N^*(U_e)`` (automatic form)
or the same minimum over the simplex with ``U`` scaled so that ``sum N^*(U_e) <= lambda``
(fixed form). Each candidate ``U`` is tried as it is and after a Laplacian (Sylvester)
correction that moves the reduced cost to its stationary value, which turns a near-optimal
``U`` into a near-tight bound.

*Upper bound.* The current map is made exactly feasible (automatic form: shifted to
``min A = 0`` and scaled by its largest edge GEMD, with the optimal scale for ``beta > 0``;
fixed form: projected on the simplex with ``y`` = its largest GEMD). Edge GEMDs are bounded
by the iterate's own flows (cheap) and, near the end, evaluated exactly (transshipment LPs,
:mod:`softmaps.gemd`) on the edges whose flow bound can attain the maximum (:class:`ExactMax`).

``docs/method.md`` derives both bounds.
"""
from __future__ import annotations

import time

import numpy as np

from .projections import (equal_rows_cone_min, marginal_rows, proj_equal_rows_cone,
                          proj_rows_simplex, proj_simplex, rows_simplex_min, simplex_min)

__all__ = ["ExactMax", "Certificate", "rel_gap", "primal_auto", "primal_fixed",
           "dual_auto", "dual_fixed"]


def rel_gap(upper: float, lower: float, floor: float = 1e-300) -> float:
    """Relative gap ``(upper - lower) / max(|upper|, |lower|, floor)``, clipped at 0.

    Parameters
    ----------
    upper, lower : float
        Upper and lower bound of the optimal value.
    floor : float
        Smallest denominator: an optimal value of zero (e.g. a constant ``Phi``) makes
        both bounds rounding noise around 0, whose ratio says nothing.

    Returns
    -------
    float
        The gap, ``inf`` when a bound is not finite.
    """
    if not np.isfinite(upper) or not np.isfinite(lower):
        return np.inf
    den = max(abs(upper), abs(lower), floor)
    return max(0.0, (upper - lower) / den)


class ExactMax:
    """Exact largest edge GEMD of a map, evaluating only the edges that can attain it.

    Every edge's GEMD is at most its flow bound, so edges are evaluated exactly in order of
    decreasing bound until the next bound is below the largest exact value found
    (:class:`softmaps.gemd.EdgeGEMDs`): the result is the exact maximum over all edges,
    usually after a fraction of them (the ones whose constraints are nearly active).

    Parameters
    ----------
    prog : Program
        The program whose patch graphs the GEMDs are measured on.
    """

    def __init__(self, prog) -> None:
        from ...gemd import EdgeGEMDs

        self.edges = EdgeGEMDs(prog.source.n, prog.target.n, prog.source.as_tuple(),
                               prog.target.as_tuple())

    @property
    def evaluated(self) -> int:
        """Edge GEMDs evaluated so far."""
        return self.edges.evaluated

    def __call__(self, A: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
        """Largest exact edge GEMD of ``A`` given upper bounds of every edge's GEMD.

        Parameters
        ----------
        A : (N1, N2) float64 array
            The map; negative entries are read as 0.
        b1 : (E1,) float64 array
            Upper bounds of the source edges' GEMDs (e.g. from the flows).
        b2 : (E2,) float64 array
            Upper bounds of the target edges' GEMDs.

        Returns
        -------
        (1,) float64 array
            The largest exact edge GEMD (at least 0).
        """
        rows, cols = self.edges(A, (b1, b2))
        return np.array([max(float(np.nanmax(np.concatenate([rows, cols]))), 0.0)])


def primal_auto(phi0, beta: float, A, e1, e2, xp=np):
    """Feasible automatic-form point from ``A`` (shifted, ``>= 0``) and edge GEMD bounds.

    ``t A`` is feasible for every ``0 <= t <= 1 / max(e1, e2)``; ``t`` minimises
    ``t <phi0, A> + t^2 beta ||A||^2`` on that interval.

    Parameters
    ----------
    phi0 : (N1, N2) array
        ``Phi - mean Phi``.
    beta : float
        Sharpness weight of the automatic form.
    A : (N1, N2) array
        Candidate map, ``>= 0``.
    e1 : (E1,) array
        Upper bounds of the source edges' GEMDs of ``A``.
    e2 : (E2,) array
        Upper bounds of the target edges' GEMDs of ``A``.
    xp : module
        Array namespace of the inputs.

    Returns
    -------
    value : float
        Objective value at ``t A``.
    tA : (N1, N2) array
        The rescaled map.
    t : float
        The scale.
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


def primal_fixed(phi, beta: float, lam: float, P, e1, e2, xp=np):
    """Value of the fixed-form point ``(P, y = max GEMD bound)`` and ``y``.

    Parameters
    ----------
    phi : (N1, N2) array
        ``Phi``.
    beta : float
        Sharpness weight of the fixed form.
    lam : float
        Continuity weight.
    P : (N1, N2) array
        Candidate map on the simplex.
    e1 : (E1,) array
        Upper bounds of the source edges' GEMDs of ``P``.
    e2 : (E2,) array
        Upper bounds of the target edges' GEMDs of ``P``.
    xp : module
        Array namespace of the inputs.

    Returns
    -------
    value : float
        ``<phi, P> + lam y + beta ||P||^2``.
    y : float
        The largest edge GEMD bound.
    """
    y = max(float(xp.max(e1)), float(xp.max(e2)))
    return float(xp.sum(phi * P)) + lam * y + beta * float(xp.sum(P * P)), y


def dual_auto(S, phi0, beta: float, U1, U2, partial: str | None = None) -> float:
    """Lower bound of the automatic form from edge potentials ``U1, U2``.

    Parameters
    ----------
    S : Structure
        The splitting's structure, on the backend of the arrays.
    phi0 : (N1, N2) array
        ``Phi - mean Phi``.
    beta : float
        Sharpness weight of the automatic form.
    U1 : (E1, N2) array
        Potentials of the source edges.
    U2 : (E2, N1) array
        Potentials of the target edges.
    partial : {None, "source", "target"}
        A partial program: the minimum is over the cone of equal row (column) sums
        (:func:`~softmaps.solvers.admm.projections.equal_rows_cone_min`) instead of
        ``A >= 0``.

    Returns
    -------
    float
        The Lagrangian dual value (``-inf`` for ``beta = 0`` when the reduced cost
        ``phi0 + T(U1, U2)`` has a negative entry, or for a partial program a negative sum of
        its row minima).
    """
    xp = S.xp
    G = phi0 + S.T(U1, U2)
    n1, n2 = S.dual_norms(U1, U2)
    pen = float(xp.sum(n1) + xp.sum(n2))
    if partial is not None:
        return equal_rows_cone_min(marginal_rows(G, partial, xp=xp), beta, xp=xp) - pen
    if beta > 0:
        neg = S.bk.relu(-G)
        return -float(xp.sum(neg * neg)) / (4.0 * beta) - pen
    if bool(xp.any(G < -1e-12 * max(1.0, float(xp.max(xp.abs(phi0)))))):
        return -np.inf
    return -pen


def dual_fixed(S, phi, beta: float, lam: float, U1, U2, partial: str | None = None,
               marginal: float = 1.0, compiled: bool = False) -> float:
    """Lower bound of the fixed form from edge potentials (scaled into the budget ``lam``).

    Parameters
    ----------
    S : Structure
        The splitting's structure, on the backend of the arrays.
    phi : (N1, N2) array
        ``Phi``.
    beta : float
        Sharpness weight of the fixed form.
    lam : float
        Continuity weight: the budget of the sum of the potentials' dual norms.
    U1 : (E1, N2) array
        Potentials of the source edges.
    U2 : (E2, N1) array
        Potentials of the target edges.
    partial : {None, "source", "target"}
        A partial program: the minimum is over maps whose rows (columns) each sum to
        ``marginal``.
    marginal : float
        The row (column) sum of a partial program.
    compiled : bool
        Project on the simplex with the compiled kernel.

    Returns
    -------
    float
        ``min`` over the simplex (or the partial program's set) of
        ``<phi + theta T(U1, U2), A> + beta ||A||^2``, ``theta`` the largest scale ``<= 1``
        within the budget.
    """
    xp = S.xp
    n1, n2 = S.dual_norms(U1, U2)
    pen = float(xp.sum(n1) + xp.sum(n2))
    th = 1.0 if pen <= lam else lam / pen
    G = phi + th * S.T(U1, U2)
    if partial is not None:
        return rows_simplex_min(marginal_rows(G, partial, xp=xp), beta, marginal, xp=xp)
    return simplex_min(G, beta, xp=xp, compiled=compiled)


class Certificate:
    """Best bounds of one solve, updated at the bound checks that evaluate them.

    Parameters
    ----------
    program : Program
        The program solved.
    S : Structure
        On the solve's backend.
    exact_max : ExactMax
        Exact largest edge GEMD, shared by the solves of the program.
    phi, phi0 : (N1, N2) arrays
        ``Phi`` and ``Phi - mean Phi`` on the backend.
    beta : float
        Sharpness weight of the form solved.
    lam : float or None
        None for the automatic form.
    nonneg_block : bool
        Whether the state has an ``A >= 0`` block (its ``Z0`` is a second candidate map).
    settings : Settings
        The solve's settings (``tol``, ``exact_check``, ``exact_factor``, ``exact_gap``,
        ``exact_share``).
    compiled : bool
        Project on the simplex with the compiled kernel (NumPy backend).
    """

    def __init__(self, program, S, exact_max, phi, phi0, beta, lam, nonneg_block, settings,
                 compiled: bool = False):
        self.program, self.S, self.exact_max = program, S, exact_max
        self.compiled = compiled
        self.bk, self.xp = S.bk, S.xp
        self.phi, self.phi0, self.beta, self.lam = phi, phi0, beta, lam
        # objective values this small are rounding noise of the problem's own scale
        self.floor = 1e-12 * max(1.0, float(self.xp.max(self.xp.abs(phi))), lam or 0.0)
        self.fixed = lam is not None
        self.nonneg_block = nonneg_block
        self.partial = getattr(program, "partial", None)
        self.marginal = program.marginal if self.partial is not None else 1.0
        self.tol, self.exact_check = settings.tol, settings.exact_check
        self.exact_factor, self.exact_gap = settings.exact_factor, settings.exact_gap
        share = settings.exact_share
        # extra exact evaluations are paced by bound checks, not by the clock: the same
        # input gives the same map whatever the machine's load
        self.exact_period = max(1, int(round(1.0 / share))) if share > 0 else 0
        self.upper, self.lower = np.inf, -np.inf
        self.A = self.y = self.dual = self.bounds = None
        self.exact = False
        self.n_exact = 0
        self.n_near = 0        # bound checks since the gap came within the exact GEMDs' gap
        self.exact_seconds = 0.0

    @property
    def gap(self) -> float:
        """Relative gap of the best bounds so far (:func:`rel_gap`)."""
        return rel_gap(self.upper, self.lower, self.floor)

    def _primal(self, P, e1, e2):
        """Value, feasible map, budget ``y`` (fixed form) and scale of ``P`` whose edge GEMDs
        are bounded by ``e1, e2``."""
        if self.fixed:
            val, yy = primal_fixed(self.phi, self.beta, self.lam, P, e1, e2, self.xp)
            return val, P, yy, 1.0
        val, Pf, ts = primal_auto(self.phi0, self.beta, P, e1, e2, self.xp)
        return val, Pf, None, ts

    def _dual(self, U1, U2):
        if self.partial is not None:
            if self.fixed:
                return dual_fixed(self.S, self.phi, self.beta, self.lam, U1, U2, self.partial,
                                  self.marginal)
            return dual_auto(self.S, self.phi0, self.beta, U1, U2, self.partial)
        if self.fixed:
            return dual_fixed(self.S, self.phi, self.beta, self.lam, U1, U2,
                              compiled=self.compiled)
        return dual_auto(self.S, self.phi0, self.beta, U1, U2)

    def _feasible(self, A):
        """A partial program's feasible point nearest ``A`` (fixed form: rows, or columns, on
        their simplices; automatic form: on the cone of equal sums)."""
        xp = self.xp
        rows = marginal_rows(A, self.partial, xp=xp)
        if self.fixed:
            P = proj_rows_simplex(rows, self.marginal, xp=xp)
        else:
            P, _ = proj_equal_rows_cone(rows, xp=xp)
        return marginal_rows(P, self.partial, xp=xp)

    def _lower(self, A, duals):
        """Best lower bound over the candidate potentials and their corrections."""
        S, xp, beta = self.S, self.xp, self.beta
        N1, N2 = A.shape
        cost = self.phi if self.fixed else self.phi0
        lbs = []
        for cand in duals:
            # (U1, U2, M0) of the current iterate, or (U1, U2, M0, map) of an average
            U1, U2, M0 = cand[:3]
            Aref = cand[3] if len(cand) > 3 else A
            lbs.append((self._dual(U1, U2), U1, U2))
            # corrected potentials: reduced cost moved to its stationary value
            Gc = cost + S.T(U1, U2)
            if not self.fixed and beta == 0 and self.partial is None:
                target = xp.zeros_like(A)
            else:
                target = -2.0 * beta * Aref
                if self.nonneg_block:
                    target = target - M0
            target = target + (xp.sum(Gc) - xp.sum(target)) / (N1 * N2)
            dU1, dU2 = S.correction(target - Gc)
            lbs.append((self._dual(U1 + dU1, U2 + dU2), U1 + dU1, U2 + dU2))
        return max(lbs, key=lambda t_: t_[0])

    def _upper(self, A, G1, G2, Z0=None):
        """Update the best flow-bounded upper bound; the newest candidate's value and data."""
        xp, bk = self.xp, self.bk
        if self.partial is not None:
            # (the A >= 0 block's Z0 is in the set; shifting it keeps equal sums)
            cands = [self._feasible(A)]
            if self.nonneg_block and Z0 is not None:   # (averaged candidates carry no Z0)
                cands.append(Z0 if self.fixed else Z0 - xp.min(Z0))
        elif self.fixed:
            cands = [proj_simplex(A, xp=xp, compiled=self.compiled)]
            if Z0 is not None:
                cands.append(Z0)
        else:
            cands = [A - xp.min(A)]
            if Z0 is not None:
                cands.append(Z0 - xp.min(Z0))
        latest = None
        for P in cands:
            e1, e2 = self.S.flow_gemd_bounds(P, G1, G2)
            val, Pf, yy, ts = self._primal(P, e1, e2)
            if latest is None or val < latest[0]:
                latest = (val, Pf, ts * e1, ts * e2)
            if val < self.upper:
                self.upper, self.A, self.y, self.exact = val, bk.copy(Pf), yy, False
                self.bounds = (ts * e1, ts * e2)
        return latest

    def _exact_best(self) -> None:
        """Exact GEMDs of the best map (tightens its upper bound to the true value)."""
        bk = self.bk
        cur = self.A
        cur_np = bk.to_numpy(cur)
        if self.bounds is not None:
            e1 = bk.asarray(self.exact_max(cur_np, *map(bk.to_numpy, self.bounds)))
            e2, b1, b2 = e1, *self.bounds
        else:
            # every edge, on the solver's own LPs (set up once, warm from their last basis)
            e1, e2 = map(bk.asarray, self.exact_max.edges(cur_np))
            b1, b2 = e1, e2
        self.n_exact += 1
        val, Pf, yy, ts = self._primal(cur, e1, e2)
        self.upper, self.exact = min(val, self.upper), True
        if val <= self.upper:
            # (the bounds follow the map's scale: GEMD is positively homogeneous)
            self.A, self.y, self.bounds = Pf, yy, (ts * b1, ts * b2)

    def _exact_latest(self, latest) -> None:
        """Exact GEMDs of the newest map, whose flow bound is looser than the best's."""
        bk = self.bk
        _, cur, c1, c2 = latest
        em = bk.asarray(self.exact_max(bk.to_numpy(cur), bk.to_numpy(c1), bk.to_numpy(c2)))
        self.n_exact += 1
        val, Pf, yy, ts = self._primal(cur, em, em)
        if val < self.upper:
            self.upper, self.A, self.y, self.exact = val, bk.copy(Pf), yy, True
            self.bounds = (ts * c1, ts * c2)

    def update(self, A, G1, G2, Z0, duals, force_exact: bool = False,
               averaged=None, checks: int = 1) -> float:
        """Update both bounds at the iterate ``(A, G1, G2)``; return the relative gap.

        Parameters
        ----------
        A : (N1, N2) array
            x-iterate map.
        G1 : (E1, E2) array
            Its scaled flows of block 1 (source-edge rows).
        G2 : (E2, E1) array
            Its scaled flows of block 2 (target-edge rows).
        Z0 : (N1, N2) array or None
            The ``A >= 0`` block's split variable (a second candidate map).
        duals : sequence of (U1, U2, M0)
            Candidate edge potentials, ``U1`` ``(E1, N2)`` and ``U2`` ``(E2, N1)``, and the
            ``(N1, N2)`` multiplier of ``A >= 0`` (or None).
        force_exact : bool
            Evaluate exact GEMDs whatever the gap (for the returned map).
        averaged : (A, G1, G2), optional
            An average of iterates (map and its flows, shaped as above): one more
            candidate map, whose exact GEMDs are evaluated near the end whenever its flow
            bound is not the best.
        checks : int
            Bound checks this update stands for (the solver's checks since its last
            update, :class:`~.acceleration.CheckSchedule`): the newest map's exact GEMDs
            are paced by checks.

        Returns
        -------
        float
            The relative gap of the best bounds after the update.
        """
        lower, Ub1, Ub2 = self._lower(A, duals)
        if lower > self.lower:
            self.dual = (Ub1, Ub2)
        latest = self._upper(A, G1, G2, Z0 if self.nonneg_block else None)
        avg = None if averaged is None else self._upper(*averaged)
        self.lower = max(self.lower, lower)
        gap = self.gap
        near = self.exact_check and gap <= min(self.exact_factor * self.tol, self.exact_gap)
        want = self.exact_check and (force_exact or near) and not self.exact
        if want and np.isfinite(self.lower):
            t0 = time.perf_counter()
            self._exact_best()
            self.exact_seconds += time.perf_counter() - t0
        elif near and latest is not None and latest[0] > self.upper and self.exact_period:
            # the newest map's flow bound is looser than the best exact bound, but its
            # exact GEMDs may be tighter: evaluate them every exact_period such checks
            self.n_near += checks
            if self.n_near >= self.exact_period:
                self.n_near = 0
                t0 = time.perf_counter()
                self._exact_latest(latest)
                self.exact_seconds += time.perf_counter() - t0
        if near and avg is not None and avg[0] > self.upper and np.isfinite(self.lower):
            # an average changes slowly and comes every few checks only: always worth its
            # exact GEMDs once near the end
            t0 = time.perf_counter()
            self._exact_latest(avg)
            self.exact_seconds += time.perf_counter() - t0
        return self.gap
