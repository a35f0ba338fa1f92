"""The ADMM solver object: set up once per program, solve either form, certify the answer.

``Solver(program).solve(lam)`` solves the automatic-lambda program (``lam=None``, the
paper's Appendix A) or the fixed-lambda program (4) to a certified relative gap: ADMM on the
splitting of :mod:`.iteration` [BPCPE11], with a bound check every ``check_every``
iterations that evaluates the bounds of :mod:`.certificate` when it can matter
(:class:`~.acceleration.CheckSchedule`). The structure (eigendecompositions of the two weighted
Laplacians, exact-GEMD ground distances) is built once and serves every solve; ``docs/method.md``
gives the mathematics.
"""
from __future__ import annotations

import copy
import time
from dataclasses import replace
from typing import Callable, NamedTuple

import numpy as np

from ..._threads import usable_cores
from ...errors import ParameterError, SolverError
from ...program import Program, check_lambda
from . import _kernels
from .backends import get_backend
from .blas import blas_threads
from ..result import SolverResult, Status
from .acceleration import (Anderson, BoundBalance, CheckSchedule, Halpern, ResidualBalancer,
                           StallRule, ThreadChooser, WindowAverage)
from .certificate import Certificate, ExactMax
from .iteration import Iteration, StateLayout
from .settings import Settings, initial_rho
from .structure import Structure

__all__ = ["Check", "Run", "Solver", "usable_cores"]

_W_PARTS = ("W1", "W2", "W0", "WT1", "WT2")


class Check(NamedTuple):
    """One bound check of a running solve, as given to ``Solver.solve(callback=)``.

    Attributes
    ----------
    iteration : int
        ADMM iterations so far.
    seconds : float
        Seconds since the solve started.
    upper, lower : float
        The exactly feasible upper bound and the dual lower bound on the optimum.
    gap : float
        Their certified relative gap (the solve stops when it reaches ``tol``).
    fixed : bool
        True for the fixed-lambda program, False for the automatic one.
    """

    iteration: int
    seconds: float
    upper: float
    lower: float
    gap: float
    fixed: bool


class Solver:
    """Structured first-order solver of one soft-map program, set up once.

    Parameters
    ----------
    program : Program
        The instance: ``phi`` ``(N1, N2)``, the two patch graphs, ``beta``.
    settings : Settings, optional
        All options (default: :class:`Settings` ``()``).
    **options
        Individual :class:`Settings` fields, replacing those of ``settings``.

    Raises
    ------
    ParameterError
        Not a Program, an unknown option or a bad value.
    SolverError
        ``Phi`` has NaN or infinite entries.

    Examples
    --------
    >>> import softmaps
    >>> from softmaps.solvers.admm import Solver
    >>> S, T = (softmaps.preprocess(m, 10) for m in softmaps.example_pair())
    >>> solver = Solver(softmaps.build_program(S, T))
    >>> auto = solver.solve()                      # lambda* program
    >>> fixed = solver.solve(0.2 * 1000.0)         # fixed lambda, same set-up
    >>> bool(abs(fixed.A.sum() - 1) < 1e-9)
    True
    """

    def __init__(self, program: Program, settings: Settings | None = None, **options) -> None:
        if not isinstance(program, Program):
            raise ParameterError("the fast solver needs a softmaps.program.Program, got "
                                 f"{type(program).__name__}")
        s = self.settings = Settings.from_options(settings, **options)
        self.program = program
        bk = self.backend = get_backend(s.backend, s.device)
        if s.compiled and not (bk.is_numpy and _kernels.available()):
            raise ParameterError("compiled=True needs the NumPy backend and Numba "
                                 "(pip install softmaps[fast])")
        self.compiled = (bk.is_numpy and _kernels.available()) if s.compiled is None \
            else s.compiled
        phi = np.asarray(program.phi, dtype=np.float64)
        if not np.all(np.isfinite(phi)):
            raise SolverError("Phi has NaN or infinite entries")
        t0 = time.perf_counter()
        with blas_threads(s.n_blas_threads), bk.cpu_threads(s.n_blas_threads):
            self.structure = Structure(program, s.flow_power, s.kappa_factor, s.block_weight)
            self.structure.to_backend(bk)
            if self.compiled:
                self.structure.use_compiled()
        self.exact_max = ExactMax(program)
        phi0 = phi - phi.mean()
        scale = float(np.abs(phi0).max())
        # Phi's scale sets the penalty's (a data-free default for rho)
        self.scale = scale if scale > 0 and np.isfinite(scale) else 1.0
        self.phi, self.phi0 = bk.asarray(phi), bk.asarray(phi0)
        N1, N2 = program.shape
        self.n_eff = np.sqrt(N1 * N2)
        self.setup_seconds = time.perf_counter() - t0
        # one thread or two, measured as the solves go (the results do not depend on it)
        self._chooser = ThreadChooser(self._threads() == 2)

    def _threads(self) -> int:
        """Threads of the compiled path for this program (1 or 2)."""
        n = self.settings.n_threads
        if not self.compiled:
            return 1
        return 2 if (usable_cores() if n is None else n) >= 2 else 1

    def solve(self, lam: float | None = None, *, warm_start: dict | None = None,
              tol: float | None = None, time_limit: float | None = None,
              callback: Callable[[Check], None] | None = None) -> SolverResult:
        """Solve the automatic (``lam=None``) or fixed-lambda program.

        Parameters
        ----------
        lam : float, optional
            Continuity weight of program (4); None for the automatic-lambda program.
        warm_start : dict, optional
            ``result.info["state"]`` of an earlier solve of the same form of this program.
        tol, time_limit : float, optional
            This solve's gap and time limit, in place of the settings' (e.g. a coarse
            ``lambda*`` before a fixed solve).
        callback : callable, optional
            Called with a :class:`Check` (iteration, seconds, best bounds so far, gap) at
            every bound check (every ``check_every`` iterations; a check that does not
            evaluate the bounds passes them as they stand); for progress displays. It must
            not raise: an exception it raises ends the solve and propagates.

        Returns
        -------
        SolverResult
            ``A`` ``(N1, N2)`` (automatic form: unnormalised, ``min A = 0``; fixed form: a
            probability matrix), ``objective`` = the exactly feasible upper bound attained by
            ``A``, ``gap`` = the certified relative gap, ``status`` ``optimal``,
            ``time_limit`` or ``max_iter``; ``info`` with ``lower``, ``upper``, ``y`` (fixed
            form: the largest edge GEMD), ``stop``, ``history`` (iteration, seconds, upper,
            lower, gap, rho at each bound check that evaluated the bounds), ``state`` (for a
            warm start), ``check_seconds`` (spent in bound checks and penalty rules),
            ``checks_skipped`` (checks that only sampled the iterate) and counts.
            Never warns: the caller decides what a non-optimal stop means.

        Raises
        ------
        SolverError
            Non-finite iterates (divergence).
        ParameterError
            A bad ``lam`` or a warm start of another program or form.
        """
        return self.start(lam, warm_start=warm_start).solve(tol=tol, time_limit=time_limit,
                                                            callback=callback)

    def start(self, lam: float | None = None, *, warm_start: dict | None = None) -> "Run":
        """A solve of one form that can stop at a loose tolerance and go on later.

        ``run = solver.start(lam)``, then ``run.solve(tol=1e-3)`` and, when that map turns
        out to be wanted at full precision, ``run.solve()``: the second call continues the
        first one's iterates, penalty and certificate (its best bounds) instead of starting
        again.

        Parameters
        ----------
        lam : float, optional
            Continuity weight of program (4); None for the automatic-lambda program.
        warm_start : dict, optional
            ``result.info["state"]`` of an earlier solve of the same form of this program.

        Returns
        -------
        Run

        Raises
        ------
        ParameterError
            A bad ``lam`` or a warm start of another program or form.
        """
        if lam is not None:
            lam = check_lambda(lam)
        s, bk = self.settings, self.backend
        with blas_threads(s.n_blas_threads), bk.cpu_threads(s.n_blas_threads):
            return Run(self, s, lam, warm_start)


class Run:
    """One solve of one form of a program (:meth:`Solver.start`), run in stages.

    Each :meth:`solve` goes on from where the previous one stopped: the iterates, the
    penalty, the averaging windows and the certificate's best bounds carry over, so the
    iterates are those of one uninterrupted solve. The certificate evaluates exact GEMDs
    once the gap is within ``exact_factor`` times the tolerance of the stage running (at most
    ``exact_gap``), so a loose first stage can start them sooner, and the stop of a later stage can differ from the
    uninterrupted solve's by a few bound checks either way. Which checks evaluate the bounds
    also follows the stage's tolerance (:class:`~.acceleration.CheckSchedule`), and the
    stall and bound-balance rules act at those checks only: where they change the penalty,
    the iterates of the stages can differ from the uninterrupted solve's as well
    (``check_horizon=0`` evaluates every check).
    """

    def __init__(self, solver: Solver, settings: Settings, lam, warm_start) -> None:
        self.fixed = fixed = lam is not None
        s = self.settings = self.base_settings = settings.for_form(fixed, solver.n_eff)
        self.solver, self.lam = solver, lam
        self.t_start, self.seconds_before, self.callback = time.perf_counter(), 0.0, None
        S, bk, program = solver.structure, solver.backend, solver.program
        self.S, self.bk, self.xp = S, bk, bk.xp
        beta = self.beta = program.beta_fixed if fixed else program.beta_auto
        nonneg = self.nonneg_block = (fixed or beta > 0) if s.nonneg_block is None \
            else s.nonneg_block
        if program.partial is not None:
            nonneg = self.nonneg_block = True   # it carries the fixed marginal
        layout = self.layout = StateLayout(S, nonneg, fixed)
        layout.xp = bk.xp
        u = layout.initial(fixed)
        rho = s.rho if s.rho is not None else initial_rho(
            solver.scale, solver.n_eff, lam, s.rho_scale, partial=program.partial is not None)
        rho0 = s.nonneg_weight * rho if nonneg else 0.0
        if warm_start is not None:
            if warm_start.get("n_state") != layout.size:
                raise ParameterError("warm start state does not match this program/form")
            u = np.array(warm_start["u"], dtype=np.float64)
            rho, rho0 = float(warm_start["rho"]), float(warm_start["rho0"])
        self.rho, self.rho0 = rho, rho0
        self.sw = bk.asarray(layout.residual_weights(S, rho, rho0))
        self.u = bk.asarray(u)
        self.it_ = Iteration(S, layout, solver.phi0, beta, lam, nonneg, s.relax,
                             solver.compiled, in_place=s.anderson == 0 and not s.halpern,
                             kernel_residual=s.anderson == 0,
                             partial=program.partial,
                             marginal=program.marginal if program.partial else 1.0,
                             transforms=s.transforms)
        self.it_.sw = self.sw
        self.it_.set_penalty(rho, rho0)
        self.cert = Certificate(program, S, solver.exact_max, solver.phi, solver.phi0, beta,
                                lam, nonneg, s, compiled=solver.compiled)
        self.anderson = Anderson(s.anderson, s.safeguard, bk)
        self.halpern = Halpern(s.restart_beta, bk) if s.halpern else None
        self.balancer = ResidualBalancer(s.balance_every, s.balance_ratio, s.balance_factor)
        # (a partial program's residual balancing undoes the rule's raises, and holding them
        # made its solves several times longer)
        self.stall = StallRule(0 if program.partial is not None else s.stall_window,
                               s.stall_fraction, s.stall_limit)
        self.bounds = BoundBalance(0 if program.partial is not None else s.bound_window,
                                   s.bound_ratio, s.bound_start, s.bound_limit,
                                   s.bound_keep)
        self.average = WindowAverage(s.average_window)
        self.schedule = CheckSchedule(s.check_horizon)
        self.check_seconds = 0.0
        self.threads = solver._chooser
        self.threads.start()
        self.exact_start = solver.exact_max.evaluated
        self.history: list = []
        # where the loop stands between stages; ``pending``: the last stage stopped at a
        # bound check before that check's penalty update
        self.u_plain, self.res_plain, self.it, self.pending = None, np.inf, 0, False
        self.resume_cert = None

    @property
    def iterations(self) -> int:
        """ADMM iterations of every stage so far."""
        return self.it

    def solve(self, *, tol: float | None = None, time_limit: float | None = None,
              callback: Callable[[Check], None] | None = None) -> SolverResult:
        """Run until the certified gap is within ``tol`` (or a limit), from where the last
        call stopped.

        Parameters
        ----------
        tol, time_limit : float, optional
            This stage's gap and time limit (seconds of this call), in place of the
            solver's settings.
        callback : callable, optional
            As for :meth:`Solver.solve`.

        Returns
        -------
        SolverResult
            As for :meth:`Solver.solve`; ``iterations``, ``seconds`` and ``info["history"]``
            count every stage so far.

        Raises
        ------
        SolverError
            Non-finite iterates (divergence).
        ParameterError
            A bad ``tol`` or ``time_limit``.
        """
        changes = {k: v for k, v in (("tol", tol), ("time_limit", time_limit)) if v is not None}
        s = self.settings = replace(self.base_settings, **changes)   # validated again
        self.callback = callback
        with blas_threads(s.n_blas_threads), self.bk.cpu_threads(s.n_blas_threads):
            self.t_start = time.perf_counter()
            try:
                return self.loop()
            finally:
                self.seconds_before += time.perf_counter() - self.t_start

    def _elapsed(self) -> float:
        return time.perf_counter() - self.t_start

    def _seconds(self) -> float:
        """Seconds of every stage so far."""
        return self.seconds_before + self._elapsed()

    def _own_duals(self, u):
        """The edge potentials held by the state ``u`` (and the ``A >= 0`` multiplier)."""
        view, b1, b2, rho = self.layout.view, self.S.b1, self.S.b2, self.rho
        W1, W2 = view(u, "W1"), view(u, "W2")
        return (b1.kappa * rho * b1.omega[:, None] * W1[:, b1.Ee:],
                b2.kappa * rho * b2.omega[:, None] * W2[:, b2.Ee:],
                self.rho0 * view(u, "W0") if self.nonneg_block else None)

    def _certify(self, u, extra=(), force_exact=False, averaged=None, checks=1) -> float:
        x = self.it_.x
        Z0 = self.layout.view(u, "Z0") if self.nonneg_block else None
        return self.cert.update(x["A"], x["G1"], x["G2"], Z0,
                                (self._own_duals(u),) + tuple(extra), force_exact, averaged,
                                checks=checks)

    def _residual(self, u, gu):
        """The fixed-point residual ``(g(u) - u)`` (weighted) and its norm."""
        if self.solver.compiled and self.settings.anderson == 0:
            x = self.it_.x   # the kernels summed the edge blocks' part; the rest is small
            return None, float(np.sqrt(x["res_edges"] + x["res_tail"]))
        f = (gu - u) * self.sw
        return f, self.bk.norm(f)   # no BLAS here: a threaded ddot stalls on busy cores

    def _accelerate(self, u_plain, f, fn, it):
        if self.halpern is not None:
            u = self.halpern(u_plain, fn, it)
        if self.settings.anderson > 0:
            self.anderson.push(f, u_plain)
        if self.halpern is None:
            u = (self.anderson.extrapolate(f, u_plain) if self.settings.anderson > 0
                 else u_plain)
        return u

    def _after_check(self, it, u, u_plain, evaluated: bool = True) -> None:
        """The penalty updates of a bound check that did not stop the solve: residual
        balancing when due, then, when the check evaluated the bounds, the stall rule and
        the bound-balance rule (whose first change ends residual balancing, which would
        undo it)."""
        if self.balancer.due(it):
            view, x = self.layout.view, self.it_.x
            fac = self.balancer.factor_for(
                it, self.S, x["A"], x["G1"], x["G2"],
                *(view(u_plain, k) for k in ("Z1", "W1", "Z2", "W2")))
            if fac is not None:
                self._scale_rho(fac, u, u_plain)
        if not evaluated:
            return
        cert = self.cert
        fac = self.stall.factor_for(it, cert.upper, cert.lower)
        if fac is not None:
            self._scale_rho(fac, u, u_plain)
        fac = self.bounds.factor_for(it, cert.upper, cert.lower, cert.gap, self.settings.tol)
        if fac is not None:
            self.balancer.stop()
            self._scale_rho(fac, u, u_plain)

    def _scale_rho(self, fac, u, u_plain) -> None:
        """Multiply ``rho`` (and ``rho0``) by ``fac``, the scaled multipliers following."""
        view = self.layout.view
        self.rho *= fac
        self.rho0 *= fac
        # the scaled multipliers follow rho (u and u_plain are often the same array)
        for arr in {id(u): u, id(u_plain): u_plain}.values():
            for k in _W_PARTS:
                if k in self.layout:
                    view(arr, k)[...] /= fac
        self.it_.set_penalty(self.rho, self.rho0)
        self.anderson.reset()
        if self.halpern is not None:
            self.halpern.reset()

    def _notify(self, it: int, seconds: float) -> None:
        """The callback, if any, with the certificate's best bounds."""
        if self.callback is not None:
            cert = self.cert
            self.callback(Check(it, seconds, float(cert.upper), float(cert.lower),
                                float(cert.gap), self.fixed))

    def _check(self, it, u, gu, fn) -> tuple[str | None, bool]:
        """Bound check at iteration ``it``: the stop reason (None to go on), and whether the
        check evaluated the bounds (:class:`~.acceleration.CheckSchedule`)."""
        s, xp, x = self.settings, self.xp, self.it_.x
        extra = [(x["Ux1"], x["Ux2"], x.get("M0x"))]
        parts = dict(A=x["A"], G1=x["G1"], G2=x["G2"], U1=x["Ux1"], U2=x["Ux2"])
        if self.nonneg_block:
            parts["M0"] = x["M0x"]
        avg = self.average.push(parts)
        last = self._elapsed() >= s.time_limit or it >= s.max_iter
        if avg is None and not last and not self.schedule.due(it, s.tol):
            self._notify(it, self._seconds())   # the best bounds so far, as they stand
            return None, False
        # (every step's residual is checked; the iterate itself at evaluated checks)
        if not (bool(xp.all(xp.isfinite(x["A"]))) and bool(xp.all(xp.isfinite(u)))):
            raise SolverError(f"fast solver diverged (non-finite iterate at iteration {it})")
        averaged = None
        if avg is not None:
            extra.append((avg["U1"], avg["U2"], avg.get("M0"), avg["A"]))
            averaged = (avg["A"], avg["G1"], avg["G2"])
        gap = self._certify(gu, extra=extra, averaged=averaged,
                            checks=self.schedule.waiting + 1)
        self.schedule.record(it, gap)
        elapsed, seconds = self._elapsed(), self._seconds()
        cert = self.cert
        self.history.append((it, seconds, cert.upper, cert.lower, gap, self.rho))
        self._notify(it, seconds)
        if s.verbose:
            print(f"[fast] it {it:6d} t {seconds:7.2f}s  up {cert.upper:.8e} "
                  f"lo {cert.lower:.8e} gap {gap:.2e} rho {self.rho:.3e} res {fn:.2e} "
                  f"aa {self.anderson.steps} rej {self.anderson.rejected}", flush=True)
        if gap <= s.tol:
            return "tolerance", True
        if elapsed >= s.time_limit:
            return "time_limit", True
        if it >= s.max_iter:
            return "max_iter", True
        return None, True

    def loop(self) -> SolverResult:
        """Iterate from the stored state until a stop; store the state again."""
        s = self.settings
        u, u_plain, res_plain, it, stop = self.u, self.u_plain, self.res_plain, self.it, None
        if self.resume_cert is not None:
            # the certificate as the loop left it (see below), with the counts of every stage
            closed, self.cert, self.resume_cert = self.cert, self.resume_cert, None
            self.cert.n_exact, self.cert.exact_seconds = closed.n_exact, closed.exact_seconds
        self.cert.tol = s.tol
        if self.pending:
            self._after_check(it, u, u_plain)   # (as the uninterrupted loop would have)
        self.pending = False
        while True:
            # flows and x-step multipliers at bound checks, and for the last step before a
            # time-limit stop (the final bounds then use flows of the same iterate)
            want_ux = ((it + 1) % s.check_every == 0 or it + 1 >= s.max_iter
                       or self._elapsed() >= s.time_limit)
            two = self.threads.mode(it + 1)
            t_step = time.perf_counter()
            gu = self.it_.step(u, want_ux, two)
            self.threads.record(time.perf_counter() - t_step)
            it += 1
            f, fn = self._residual(u, gu)
            if not np.isfinite(fn):
                raise SolverError(f"fast solver diverged (non-finite iterate at iteration {it})")
            if u_plain is not None and self.anderson.rejects(fn, res_plain):
                u = u_plain      # the accelerated point made things worse: back to plain
                continue
            res_plain, u_plain = fn, gu
            u = self._accelerate(gu, f, fn, it)
            if it % s.check_every == 0 or it >= s.max_iter:
                t_check = time.perf_counter()
                stop, evaluated = self._check(it, u, gu, fn)
                if stop is None:
                    self._after_check(it, u, u_plain, evaluated)
                self.check_seconds += time.perf_counter() - t_check
                if stop is not None:
                    self.pending = True
                    break
            elif self._elapsed() >= s.time_limit and self.cert.A is not None and want_ux:
                stop = "time_limit"   # (the step that formed the flows, see above)
                break
        self.u, self.u_plain, self.res_plain, self.it = u, u_plain, res_plain, it
        if not self.cert.exact:
            # A later stage goes on from the certificate as the loop left it: an exact best
            # bound hides newer maps behind their looser flow bounds, so this closing exact
            # evaluation would change where that stage stops.
            self.resume_cert = copy.copy(self.cert)
            self._certify(u_plain, force_exact=s.exact_check)
        return self._result(it, stop, u_plain)

    def _result(self, it, stop, u_plain) -> SolverResult:
        s, bk, cert, solver = self.settings, self.bk, self.cert, self.solver
        gap = cert.gap
        if gap <= s.tol:
            status = Status.OPTIMAL
        else:
            status = Status.MAX_ITER if stop == "max_iter" else Status.TIME_LIMIT
        Aout = np.array(bk.to_numpy(cert.A), dtype=np.float64)
        if self.fixed:
            Aout = np.maximum(Aout, 0.0)
            Aout /= Aout.sum()
        else:
            Aout = Aout - Aout.min()
        b1, b2 = self.S.b1, self.S.b2
        N1, N2 = solver.program.shape
        x = self.it_.x
        info = dict(
            lower=cert.lower, upper=cert.upper, stop=stop, exact_bound=cert.exact,
            rho=self.rho, n_exact=cert.n_exact, exact_seconds=cert.exact_seconds,
            exact_edges=solver.exact_max.evaluated - self.exact_start,
            history=list(self.history),
            n_variables=int(N1 * N2 + b1.Er * b1.Ee + b2.Er * b2.Ee + (1 if self.fixed else 0)),
            anderson_steps=self.anderson.steps, anderson_rejected=self.anderson.rejected,
            two_threads=bool(self.threads.parallel), thread_switches=self.threads.switches,
            restarts=0 if self.halpern is None else self.halpern.restarts,
            stall_raises=self.stall.raises, bound_changes=self.bounds.changes,
            bound_undone=self.bounds.undone, checks_skipped=self.schedule.skipped,
            check_seconds=self.check_seconds, y=cert.y, backend=bk.name,
            setup_seconds=solver.setup_seconds,
            dual=None if cert.dual is None else tuple(bk.to_numpy(d) for d in cert.dual),
            state=dict(u=bk.to_numpy(u_plain), rho=self.rho, rho0=self.rho0,
                       n_state=self.layout.size),
            last_x={k: bk.to_numpy(x[k]) for k in ("A", "G1", "G2")})
        return SolverResult(A=Aout, objective=float(cert.upper), status=status,
                            gap=float(gap), seconds=self._seconds(), iterations=it,
                            solver="fast", info=info, edge_bounds=self._edge_bounds())

    def _edge_bounds(self):
        """The best map's edge GEMD bounds in the scale of the returned map, or None: for a
        partial program (its energies evaluate every edge) and where the returned map is
        not the best one scaled (a fixed-form map with negative entries is clipped)."""
        cert, bk = self.cert, self.bk
        if cert.bounds is None or cert.partial is not None:
            return None
        A = bk.to_numpy(cert.A)
        low, total = float(np.min(A)), float(np.sum(A))
        if self.fixed:
            if low < 0 or total <= 0:
                return None
            scale = 1.0 / total
        elif low != 0.0:
            return None
        else:
            scale = 1.0
        # a relative margin for the rounding of the rescaled map
        scale *= 1.0 + 1e-9
        return tuple(scale * np.asarray(bk.to_numpy(b), dtype=np.float64).reshape(-1)
                     for b in cert.bounds)
