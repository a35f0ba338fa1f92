"""One over-relaxed ADMM step of the soft-map program, in NumPy or the compiled kernels.

The state is one flat vector ``u = (Z1, W1, Z2, W2[, Z0, W0][, T1, WT1, T2, WT2])``: the split
variables and scaled multipliers of the two edge blocks (rows = edges of one graph, columns
= scaled flows on the other graph's edges, then scaled disposals), of the ``A >= 0`` block
and of the fixed form's per-edge budgets. A step is

1. the exact x-step: the flows eliminate in closed form and ``A`` solves a Sylvester-type
   system diagonal in the eigenbases of the two weighted Laplacians;
2. per edge block: flows, over-relaxation, the row-wise projection on a weighted l1 ball
   (automatic form) or cone (fixed form), and the multiplier update;
3. the ``A >= 0`` block (orthant, or simplex for the fixed form) and the budgets.

With Numba (extra ``softmaps[fast]``) every step runs in compiled kernels
(:mod:`softmaps.solvers.admm._kernels`): the x-step (:func:`~._kernels.x_step`), each edge
block from the x-step's map, in place and fused with the next step's ``Q + P C``
(:func:`~._kernels.edge_block`), and the ``A >= 0`` block. Each kernel works in fixed halves,
run side by side with two threads, so the iterates do not depend on the thread count.
"""
from __future__ import annotations

import numpy as np

from . import _kernels
from .projections import (marginal_rows, proj_equal_rows_cone, proj_l1_rows, proj_rows_simplex,
                          proj_simplex)

__all__ = ["StateLayout", "Iteration", "RESYNC"]

#: With single-precision transforms, every ``RESYNC``-th x-step (and the first after a change
#: of the penalty) is a full one in double precision, the others incremental: the map drifts
#: from the exact x-step by the increments' rounding only since the last full step.
RESYNC = 50


class StateLayout:
    """Names, shapes and offsets of the parts of the flat state vector.

    Block 1 parts (``Z1, W1``) are ``(E1, E2 + N2)``, block 2 parts (``Z2, W2``)
    ``(E2, E1 + N1)``, ``Z0, W0`` ``(N1, N2)``, the budgets ``T1, WT1`` ``(E1,)`` and
    ``T2, WT2`` ``(E2,)``.

    Parameters
    ----------
    S : Structure
        The splitting's structure (sizes of the two edge blocks).
    nonneg_block : bool
        Whether the state holds the ``A >= 0`` block.
    fixed : bool
        Whether it holds the fixed form's budgets.
    """

    def __init__(self, S, nonneg_block: bool, fixed: bool) -> None:
        b1, b2, N1, N2 = S.b1, S.b2, S.N1, S.N2
        shapes = [("Z1", (b1.Er, b1.Ee + N2)), ("W1", (b1.Er, b1.Ee + N2)),
                  ("Z2", (b2.Er, b2.Ee + N1)), ("W2", (b2.Er, b2.Ee + N1))]
        if nonneg_block:
            shapes += [("Z0", (N1, N2)), ("W0", (N1, N2))]
        if fixed:
            shapes += [("T1", (b1.Er,)), ("WT1", (b1.Er,)), ("T2", (b2.Er,)), ("WT2", (b2.Er,))]
        self.offsets = {}
        pos = 0
        for name, shp in shapes:
            size = int(np.prod(shp))
            self.offsets[name] = (pos, pos + size, shp)
            pos += size
        self.size = pos
        self.tail0 = self.offsets["W2"][1]    # entries after the edge blocks
        self.budget0 = self.offsets["T1"][0] if fixed else pos   # the budgets' entries
        self.xp = np

    def __contains__(self, name: str) -> bool:
        return name in self.offsets

    def view(self, u, name: str):
        """The part ``name`` of ``u``, reshaped (a view).

        Parameters
        ----------
        u : (size,) array
            A state vector.
        name : str
            One of the parts, e.g. ``"Z1"`` or ``"W0"``.

        Returns
        -------
        array
            The part, shaped as listed above; writing to it writes to ``u``.
        """
        a, b, shp = self.offsets[name]
        part = u[a:b]
        return part.reshape(shp) if isinstance(part, np.ndarray) else self.xp.reshape(part, shp)

    def initial(self, fixed: bool) -> np.ndarray:
        """The cold-start state: zero, the ``A >= 0`` block at the uniform map (fixed form).

        Parameters
        ----------
        fixed : bool
            Whether the state is of the fixed form.

        Returns
        -------
        (size,) float64 array
        """
        u = np.zeros(self.size)
        if "Z0" in self.offsets:
            a, b, shp = self.offsets["Z0"]
            u[a:b] = 1.0 / (shp[0] * shp[1]) if fixed else 0.0
        return u

    def residual_weights(self, S, rho: float, rho0: float) -> np.ndarray:
        """Square roots of the penalty weights of the state entries (for residual norms).

        Parameters
        ----------
        S : Structure
            The splitting's structure (its row weights ``omega``).
        rho : float
            Penalty of the edge blocks.
        rho0 : float
            Penalty of the ``A >= 0`` block.

        Returns
        -------
        (size,) float64 array
        """
        wts = np.zeros(self.size)
        om1, om2 = S.b1.omega_np[:, None], S.b2.omega_np[:, None]
        for name, om in (("Z1", om1), ("W1", om1), ("Z2", om2), ("W2", om2)):
            a, b_, shp = self.offsets[name]
            wts[a:b_] = np.broadcast_to(om, shp).ravel()
        for name in ("Z0", "W0"):
            if name in self.offsets:
                a, b_, _ = self.offsets[name]
                wts[a:b_] = rho0 / rho if rho > 0 else 1.0
        for name, om in (("T1", S.b1.omega_np), ("WT1", S.b1.omega_np),
                         ("T2", S.b2.omega_np), ("WT2", S.b2.omega_np)):
            if name in self.offsets:
                a, b_, _ = self.offsets[name]
                wts[a:b_] = om
        return np.sqrt(wts)


class Iteration:
    """The step map ``u -> g(u)`` of one form of one program, with its penalty.

    ``x`` holds the x-iterate of the last step: ``A``, the flows ``G1, G2`` (formed at bound
    checks on the compiled path) and, when asked for, the x-step's multipliers ``Ux1, Ux2,
    M0x`` (exactly stationary in ``A`` and the flows: the tighter dual candidates).

    Parameters
    ----------
    S : Structure
        On the solve's backend.
    layout : StateLayout
        Parts of the state vector.
    phi0 : (N1, N2) array
        ``Phi - mean Phi`` on the backend.
    beta : float
        Sharpness weight of the form solved.
    lam : float or None
        Continuity weight of the fixed form; None for the automatic form.
    nonneg_block : bool
        Whether the state holds the ``A >= 0`` block.
    relax : float
        Over-relaxation factor in ``(0, 2)``.
    compiled : bool
        Run the edge blocks in the compiled kernels (:mod:`softmaps.solvers.admm._kernels`).
    in_place : bool
        The caller needs no old iterate (no Anderson, no Halpern): the kernels overwrite it.
    kernel_residual : bool
        The compiled path also forms the fixed-point residual (without Anderson, which
        forms it itself).
    partial : {None, "source", "target"}
        A partial program's fixed marginal (:attr:`softmaps.program.Program.partial`): the
        ``A >= 0`` block then projects on equal row (column) sums, ``marginal`` each in the
        fixed form and a common free sum in the automatic form.
    marginal : float
        The fixed form's row (column) sum of a partial program.
    transforms : {"single", "double"}
        Precision of the x-step's products with the eigenbases on the NumPy backend
        (:attr:`~.settings.Settings.transforms`; other backends: double).
    """

    def __init__(self, S, layout, phi0, beta, lam, nonneg_block, relax, compiled, in_place,
                 kernel_residual, partial=None, marginal=1.0, transforms="double") -> None:
        self.partial, self.marginal = partial, marginal
        self.S, self.layout, self.phi0, self.beta, self.lam = S, layout, phi0, beta, lam
        self.fixed = lam is not None
        self.nonneg_block, self.relax, self.compiled = nonneg_block, relax, compiled
        self.in_place, self.kernel_residual = in_place, kernel_residual
        self.xp, self.bk = S.xp, S.bk
        b1, b2 = S.b1, S.b2
        self.om1, self.om2 = b1.omega[:, None], b2.omega[:, None]
        self.omsum = float(b1.omega_np.sum() + b2.omega_np.sum())
        self.ones1 = self.bk.asarray(np.ones(b1.Er))
        self.ones2 = self.bk.asarray(np.ones(b2.Er))
        # incremental x-steps in single precision (the dense products in about half the time)
        self.single = transforms == "single" and self.bk.is_numpy
        if self.single:
            self.V32 = tuple(np.ascontiguousarray(a, dtype=np.float32)
                             for a in (S.V1, S.V1T, S.V2, S.V2T))
        self.since_full = RESYNC   # x-steps since the last one in double precision
        self.last = None      # NumPy path: the last x-step's right-hand side and map
        if compiled:
            self.ends1, self.ends2 = _kernels.edge_ends(b1.C), _kernels.edge_ends(b2.C)
            self.d_ends1, self.d_ends2 = _kernels.edge_ends(S.D1), _kernels.edge_ends(S.D2)
            # products with (I + kappa^2 L_w)^{-1} by sparse solves (a few percent of the
            # dense product's work), factored once per structure
            self.K1, self.K2 = S.factors
            # the x-step kernel's operands, C-contiguous
            self.V = tuple(np.ascontiguousarray(a) for a in (S.V1, S.V1T, S.V2, S.V2T))
            # buffers reused by every step (a step's Python work is a sizeable share of it
            # at 40-80 patches)
            self.work1 = _kernels.EdgeWork(b1.Er, S.N2)
            self.work2 = _kernels.EdgeWork(b2.Er, S.N1)
            self.xwork = _kernels.XWork(S.N1, S.N2, self.single)
            self.base = np.empty((S.N1, S.N2))
            if self.fixed:
                self.bud = tuple(np.empty(b.Er) for b in (b1, b2) for _ in range(2))
        self._parts = ((None, None), (None, None))   # state arrays and their named views
        self.tau_prev: dict = {}   # thresholds of the previous projections: warm starts
        self.x: dict = {}
        self.rho = self.rho0 = None
        self.dg, self.dg_finite = None, True
        self.dg32 = None
        self.sw = None

    def set_penalty(self, rho: float, rho0: float) -> None:
        """Set ``rho`` (edge blocks) and ``rho0`` (``A >= 0`` block); refactor (diagonal).

        Parameters
        ----------
        rho : float
            Penalty of the edge blocks.
        rho0 : float
            Penalty of the ``A >= 0`` block (0 without it).
        """
        self.rho, self.rho0 = rho, rho0
        dg = 2.0 * self.beta + rho0 + rho * self.S.grid_np
        if dg[0, 0] <= 0:
            dg = dg.copy()
            dg[0, 0] = np.inf   # shift mode of the automatic LP: keep A's mean at 0
        self.dg, self.dg_finite = self.bk.asarray(dg), bool(np.isfinite(dg[0, 0]))
        if self.single:
            self.dg32 = dg.astype(np.float32)
            # (an incremental step needs the last one's dg: the next step is a full one)
            self.since_full = RESYNC
        self.x.pop("Ynext", None)   # the cached Q + P C was formed with the old multipliers

    def parts(self, u) -> dict:
        """The named parts of the state ``u`` (views, as :meth:`StateLayout.view`).

        Kept for the last two arrays asked about: the compiled path steps one state array
        in place, so its views are made once.

        Parameters
        ----------
        u : (size,) array
            A state vector.

        Returns
        -------
        dict
            Part name -> view of ``u``.
        """
        for arr, views in self._parts:
            if arr is u:
                return views
        views = {k: self.layout.view(u, k) for k in self.layout.offsets}
        # the last two arrays: a step that is not in place reads one and writes another
        self._parts = (self._parts[-1], (u, views))
        return views

    # ------------------------------------------------------------------ x-step
    def _edge_sums(self, u):
        """``Y = Q + P C`` of both edge blocks (and ``P``, on the NumPy path)."""
        S, view = self.S, self.layout.view
        b1, b2 = S.b1, S.b2
        if self.compiled:
            cached = self.x.get("Ynext")
            if cached is not None and cached[0] is u:
                # formed by the previous step's kernels while its rows were in cache
                return cached[1], cached[2], None, None
            p = self.parts(u)
            Y1 = _kernels.split_sum(p["Z1"], p["W1"], self.ends1, S.N2)
            Y2 = _kernels.split_sum(p["Z2"], p["W2"], self.ends2, S.N1)
            return Y1, Y2, None, None
        Z1, W1, Z2, W2 = (view(u, k) for k in ("Z1", "W1", "Z2", "W2"))
        P1 = Z1[:, : b1.Ee] - W1[:, : b1.Ee]
        Q1 = Z1[:, b1.Ee:] - W1[:, b1.Ee:]
        P2 = Z2[:, : b2.Ee] - W2[:, : b2.Ee]
        Q2 = Z2[:, b2.Ee:] - W2[:, b2.Ee:]
        return Q1 + b1.right(P1), Q2 + b2.right(P2), P1, P2

    def _solve_A(self, u, Y1, Y2, parallel=False):
        """The map of the x-step from the edge sums (the Sylvester solve in eigenbases)."""
        S, rho, view = self.S, self.rho, self.layout.view
        b1, b2 = S.b1, S.b2
        inc = self.single and self.since_full < RESYNC
        self.since_full = self.since_full + 1 if inc else 1
        if self.compiled:
            # base = -Phi0 + rho0 (Z0 - W0), in place (the same floating-point operations)
            base = self.base
            if self.nonneg_block:
                p = self.parts(u)
                np.subtract(p["Z0"], p["W0"], out=base)
                base *= self.rho0
                base -= self.phi0
            else:
                np.negative(self.phi0, out=base)
            return _kernels.x_step(Y1, Y2, self.d_ends1, self.d_ends2, b1.omega, b2.omega,
                                   self.K1, self.K2, rho * b1.kappa, rho * b2.kappa,
                                   base, *(self.V32 if inc else self.V),
                                   self.dg32 if inc else self.dg, not self.dg_finite, parallel,
                                   work=self.xwork, incremental=inc)
        rhs1 = (S.D1T @ (self.om1 * Y1)) @ b1.M
        rhs2 = (S.D2T @ (self.om2 * Y2)) @ b2.M
        rhs = -(self.phi0)
        rhs = rhs + rho * b1.kappa * rhs1
        rhs = rhs + rho * b2.kappa * rhs2.T
        if self.nonneg_block:
            rhs = rhs + self.rho0 * (view(u, "Z0") - view(u, "W0"))
        if inc:
            V1, V1T, V2, V2T = self.V32
            H = (V1T @ (rhs - self.last[0]).astype(np.float32) @ V2) / self.dg32
        else:
            H = S.to_eig(rhs) / self.dg
        if not self.dg_finite:
            H[0, 0] = 0.0
        A = self.last[1] + (V1 @ H @ V2T).astype(np.float64) if inc else S.from_eig(H)
        if self.single:
            self.last = (rhs, A.copy())
        return A

    def _budgets(self, u):
        """Ball radii (automatic form) or over-relaxed cone heights (fixed form)."""
        if not self.fixed:
            return self.ones1, self.ones2
        xp, view, b1, b2, relax = self.xp, self.layout.view, self.S.b1, self.S.b2, self.relax
        if self.compiled:
            return self._budgets_in_place(u)
        T1, WT1, T2, WT2 = (view(u, k) for k in ("T1", "WT1", "T2", "WT2"))
        y = (float(xp.sum(b1.omega * (T1 - WT1)) + xp.sum(b2.omega * (T2 - WT2)))
             - self.lam / self.rho) / self.omsum
        self.x["y"] = y
        return relax * y + (1 - relax) * T1 + WT1, relax * y + (1 - relax) * T2 + WT2

    def _budgets_in_place(self, u):
        """:meth:`_budgets` of the compiled path, in reused buffers (the same operations)."""
        p, b1, b2, relax = self.parts(u), self.S.b1, self.S.b2, self.relax
        d1, t1, d2, t2 = self.bud
        sums = []
        for b, T, WT, d in ((b1, p["T1"], p["WT1"], d1), (b2, p["T2"], p["WT2"], d2)):
            np.subtract(T, WT, out=d)
            d *= b.omega
            sums.append(d.sum())
        y = (float(sums[0]) + sums[1] - self.lam / self.rho) / self.omsum
        self.x["y"] = y
        for T, WT, t in ((p["T1"], p["WT1"], t1), (p["T2"], p["WT2"], t2)):
            np.multiply(T, 1 - relax, out=t)
            t += relax * y
            t += WT
        return t1, t2

    # ------------------------------------------------------------------ edge blocks
    def _project(self, X, w, t0, out, key):
        out[...], tau = proj_l1_rows(X, w, t0, self.fixed, tau0=self.tau_prev.get(key),
                                     xp=self.xp)
        self.tau_prev[key] = tau
        return tau

    def _edges_numpy(self, u, un, A, Y1, Y2, P1, P2, t01, t02, want_ux):
        """Flows, over-relaxation, projections and multipliers of both blocks (array API)."""
        S, view, rho, relax = self.S, self.layout.view, self.rho, self.relax
        b1, b2 = S.b1, S.b2
        Z1, W1, Z2, W2 = (view(u, k) for k in ("Z1", "W1", "Z2", "W2"))
        Z1n, W1n, Z2n, W2n = (view(un, k) for k in ("Z1", "W1", "Z2", "W2"))
        R1 = b1.kappa * S.R1(A)
        R2 = b2.kappa * S.R2(A)
        G1 = P1 + b1.rightT((R1 - Y1) @ b1.M)
        G2 = P2 + b2.rightT((R2 - Y2) @ b2.M)
        # V = relax * Kx + (1 - relax) * Z + W, written into W-slots first
        W1n[:, : b1.Ee] = G1
        W1n[:, b1.Ee:] = R1 - b1.right(G1)
        W2n[:, : b2.Ee] = G2
        W2n[:, b2.Ee:] = R2 - b2.right(G2)
        if want_ux:
            self.x["Ux1"] = b1.kappa * rho * self.om1 * (W1n[:, b1.Ee:] - Z1[:, b1.Ee:]
                                                         + W1[:, b1.Ee:])
            self.x["Ux2"] = b2.kappa * rho * self.om2 * (W2n[:, b2.Ee:] - Z2[:, b2.Ee:]
                                                         + W2[:, b2.Ee:])
        for Wn, Z, W in ((W1n, Z1, W1), (W2n, Z2, W2)):
            Wn *= relax
            Wn += (1.0 - relax) * Z
            Wn += W
        tau1 = self._project(W1n, b1.w, t01, Z1n, 1)
        tau2 = self._project(W2n, b2.w, t02, Z2n, 2)
        W1n -= Z1n
        W2n -= Z2n
        self.x.update(G1=G1, G2=G2)
        return tau1, tau2

    def _edges_compiled(self, u, un, A, Y1, Y2, t01, t02, want_ux, parallel):
        """The same in the fused kernels, in place in ``un``; the residual of the blocks."""
        S, rho = self.S, self.rho
        b1, b2 = S.b1, S.b2
        p = self.parts(un)

        def half(b, Zn_, Wn_, Amap, d_ends, fac, Y_, ends_, t0_, key, work):
            return _kernels.edge_block(Zn_, Wn_, Amap, d_ends, b.kappa, Y_, fac, ends_,
                                       self.relax, b.w, t0_, self.fixed,
                                       self.tau_prev.get(key), b.omega, want_ux, parallel,
                                       work=work)

        AT = np.ascontiguousarray(A.T)    # block 2's rows are differences of A's columns
        G1, tau1, res1, K1, Yn1 = half(b1, p["Z1"], p["W1"], A, self.d_ends1, self.K1, Y1,
                                       self.ends1, t01, 1, self.work1)
        G2, tau2, res2, K2, Yn2 = half(b2, p["Z2"], p["W2"], AT, self.d_ends2, self.K2, Y2,
                                       self.ends2, t02, 2, self.work2)
        self.tau_prev[1], self.tau_prev[2] = tau1, tau2
        self.x["res_edges"] = res1 + res2
        self.x["Ynext"] = (un, Yn1, Yn2)
        if want_ux:
            self.x["Ux1"] = b1.kappa * rho * self.om1 * K1
            self.x["Ux2"] = b2.kappa * rho * self.om2 * K2
            self.x.update(G1=G1, G2=G2)
        return tau1, tau2

    def _marginal_set(self, V0):
        """Projection on a partial program's set: equal row (column) sums, ``A >= 0``."""
        xp = self.xp
        rows = marginal_rows(V0, self.partial, xp=xp)
        if self.fixed:
            out = proj_rows_simplex(rows, self.marginal, xp=xp)
        else:
            # warm start from the previous step's row sum (the result does not depend on it)
            out, t = proj_equal_rows_cone(rows, self.tau_prev.get("cone"), xp=xp)
            self.tau_prev["cone"] = t
        return marginal_rows(out, self.partial, xp=xp)

    # ------------------------------------------------------------------ the step
    def step(self, u, want_ux: bool, parallel: bool = False):
        """One step ``u -> g(u)``; the x-iterate goes to :attr:`x`.

        Parameters
        ----------
        u : (size,) array
            The state; overwritten on the compiled path when ``in_place``.
        want_ux : bool
            Also form the flows and the x-step multipliers (for a bound check).
        parallel : bool
            Compiled path: run the fixed halves of the kernels side by side in Numba's threads
            (the new state does not depend on it).

        Returns
        -------
        (size,) array
            The new state ``g(u)`` (``u`` itself when updated in place).
        """
        xp, relax = self.xp, self.relax
        tail0 = self.layout.tail0
        Y1, Y2, P1, P2 = self._edge_sums(u)
        A = self._solve_A(u, Y1, Y2, parallel)
        # the compiled A >= 0 block forms its own part of the residual
        fused0 = self.compiled and self.nonneg_block and self.partial is None
        if fused0:
            tail0 = self.layout.budget0
        if self.compiled:
            # the kernels update the edge blocks in place (on a copy when the accelerated
            # variants still need the old iterate)
            un = u if self.in_place else u.copy()
            tail_old = u[tail0:].copy() if self.kernel_residual else None
        else:
            un = xp.empty_like(u)
            tail_old = None
        t01, t02 = self._budgets(u)
        if self.compiled:
            tau1, tau2 = self._edges_compiled(u, un, A, Y1, Y2, t01, t02, want_ux, parallel)
        else:
            tau1, tau2 = self._edges_numpy(u, un, A, Y1, Y2, P1, P2, t01, t02, want_ux)
        self.x["A"] = A
        pu, pn = self.parts(u), self.parts(un)
        if want_ux and self.nonneg_block:
            self.x["M0x"] = self.rho0 * (A - pu["Z0"] + pu["W0"])
        if self.fixed:
            pn["T1"][...] = t01 + tau1
            pn["T2"][...] = t02 + tau2
            pn["WT1"][...] = -tau1
            pn["WT2"][...] = -tau2
        res0 = 0.0
        if fused0:
            res0 = _kernels.nonneg_step(A, pu["Z0"], pu["W0"], relax, self.fixed, pn["Z0"],
                                        pn["W0"])
            res0 *= self.rho0 / self.rho     # the block's squared residual weight
        elif self.nonneg_block:
            Z0, W0 = pu["Z0"], pu["W0"]
            V0 = relax * A + (1 - relax) * Z0 + W0
            if self.partial is not None:
                Z0n = self._marginal_set(V0)
            else:
                Z0n = proj_simplex(V0, xp=xp) if self.fixed else self.bk.relu(V0)
            pn["Z0"][...] = Z0n
            pn["W0"][...] = V0 - Z0n
        if tail_old is not None:   # (Anderson forms the whole residual itself)
            self.x["res_tail"] = res0 + (
                float(self.bk.norm((un[tail0:] - tail_old) * self.sw[tail0:]) ** 2)
                if tail_old.shape[0] else 0.0)
        return un
