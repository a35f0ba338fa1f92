"""Acceleration of the ADMM fixed-point map: residual balancing, Anderson, Halpern.

* Residual balancing [BPCPE11, §3.4.1] multiplies or divides ``rho`` by a factor when the
  relative primal and dual residuals differ by more than a ratio; the interval between
  checks doubles whenever ``rho`` reverses direction (this stops ``rho`` from cycling
  between two values).
* The stall rule (fixed form) doubles ``rho`` when neither bound has moved for a while: in
  the fixed form's tail the exactly feasible upper bound can stay put for thousands of
  iterations, the iterate's edge constraints slightly violated, and a larger penalty pushes
  the iterate to them.
* The bound-balance rule (automatic form) halves ``rho`` when, near the end, the lower bound
  still rises while the upper bound has stopped falling (doubles it in the opposite case),
  and undoes a change after which the gap closes more slowly.
* The check schedule evaluates the bounds at a bound check only when that check can stop
  the solve or completes an average (:class:`CheckSchedule`).
* Anderson acceleration (type II, safeguarded): extrapolate from the last few fixed-point
  residuals; an extrapolated point whose residual grows too much is rejected.
* Halpern anchoring with adaptive restarts (as in r2HPDHG / PDLP):
  ``u <- k/(k+1) T(u) + 1/(k+1) u_anchor``, the anchor restarting when the residual has
  dropped enough, stalls, or after a share of the iterations.

References
----------
.. [BPCPE11] S. Boyd, N. Parikh, E. Chu, B. Peleato, J. Eckstein, "Distributed optimization
   and statistical learning via the alternating direction method of multipliers",
   Foundations and Trends in Machine Learning 3(1), 2011.
.. [WN11] H. F. Walker, P. Ni, "Anderson acceleration for fixed-point iterations", SIAM J.
   Numer. Anal. 49(4), 2011.
.. [LY24] H. Lu, J. Yang, "Restarted Halpern PDHG for linear programming", 2024.
"""
from __future__ import annotations

import collections

import numpy as np

__all__ = ["ResidualBalancer", "StallRule", "BoundBalance", "CheckSchedule", "Anderson",
           "Halpern", "WindowAverage", "ThreadChooser"]


class ResidualBalancer:
    """Decides when and by how much ``rho`` changes.

    Parameters
    ----------
    every : int
        Iterations between checks (0: never).
    ratio, factor : float
        Change ``rho`` by ``factor`` when the relative residuals differ by more than ``ratio``.
    """

    def __init__(self, every: int, ratio: float, factor: float) -> None:
        self.every, self.ratio, self.factor = every, ratio, factor
        self.next, self.last_it, self.stretch, self.last_fac = every, 0, 1, None
        self.z_last = self.swz = None

    def due(self, it: int) -> bool:
        """Whether a balancing check is due at iteration ``it``.

        Parameters
        ----------
        it : int
            Iteration count.

        Returns
        -------
        bool
        """
        return bool(self.every) and it >= self.next

    def stop(self) -> None:
        """No more checks in this solve."""
        self.every = 0

    def factor_for(self, it: int, S, A, G1, G2, Z1, W1, Z2, W2) -> float | None:
        """The factor to multiply ``rho`` by at iteration ``it`` (None: keep it).

        The dual residual is measured from the change of ``Z`` since the previous check, so
        the first check (and the first after a change) only records ``Z``.

        Parameters
        ----------
        it : int
            Iteration count.
        S : Structure
            The splitting's structure.
        A : (N1, N2) array
            Map of the x-iterate.
        G1 : (E1, E2) array
            Scaled flows of the x-iterate, block 1 (source-edge rows).
        G2 : (E2, E1) array
            Scaled flows of the x-iterate, block 2 (target-edge rows).
        Z1, W1 : (E1, E2 + N2) arrays
            Split variable and scaled multiplier of block 1 (plain iterate).
        Z2, W2 : (E2, E1 + N1) arrays
            The same of block 2.

        Returns
        -------
        float or None
            ``factor`` (primal residual too large), ``1 / factor`` (dual residual too
            large) or None.
        """
        xp, bk = S.xp, S.bk
        b1, b2 = S.b1, S.b2
        om1, om2 = b1.omega[:, None], b2.omega[:, None]
        Kz1 = xp.concat([G1, b1.kappa * S.R1(A) - b1.right(G1)], axis=1)
        Kz2 = xp.concat([G2, b2.kappa * S.R2(A) - b2.right(G2)], axis=1)
        rp = float(xp.sqrt(xp.sum(om1 * (Kz1 - Z1) ** 2) + xp.sum(om2 * (Kz2 - Z2) ** 2)))
        nz = float(xp.sqrt(xp.sum(om1 * Z1**2) + xp.sum(om2 * Z2**2))) + 1e-300
        nw = float(xp.sqrt(xp.sum(om1 * W1**2) + xp.sum(om2 * W2**2))) + 1e-300
        zcat = xp.concat([xp.reshape(Z1, (-1,)), xp.reshape(Z2, (-1,))])
        # dual residual ~ rho * change of Z between plain steps
        rd = None
        if self.z_last is not None:
            dz = (zcat - self.z_last) * self.swz
            rd = (np.linalg.norm(dz) if bk.is_numpy
                  else float(xp.linalg.vector_norm(dz))) / nz
        self.z_last = zcat
        span, self.last_it = it - self.last_it, it
        self.next = it + self.every * self.stretch
        self.swz = xp.concat(
            [xp.reshape(xp.broadcast_to(xp.sqrt(om1), Z1.shape), (-1,)),
             xp.reshape(xp.broadcast_to(xp.sqrt(om2), Z2.shape), (-1,))])
        if rd is None:
            return None
        rp_rel = rp / nz
        rd_rel = rd * nz / nw / span
        fac = None
        if rp_rel > self.ratio * rd_rel:
            fac = self.factor
        elif rd_rel > self.ratio * rp_rel:
            fac = 1.0 / self.factor
        if fac is not None:
            if self.last_fac is not None and (fac > 1) != (self.last_fac > 1):
                self.stretch *= 2     # rho went back: balance half as often
                self.next = it + self.every * self.stretch
            self.last_fac = fac
            self.z_last = None        # the scaled state starts a new comparison
        return fac


class _Window:
    """The bound checks of the last ``window`` iterations: :meth:`push` records one and
    returns the latest earlier check at least ``window`` iterations old (None while there is
    none since the last :meth:`restart`)."""

    def __init__(self, window: int) -> None:
        self.window = window
        self.seen: collections.deque = collections.deque()

    def push(self, it: int, *values: float) -> tuple | None:
        seen = self.seen
        seen.append((it,) + values)
        while len(seen) > 1 and seen[1][0] <= it - self.window:
            seen.popleft()
        return seen[0] if seen[0][0] <= it - self.window else None

    def restart(self, it: int, *values: float) -> None:
        self.seen.clear()
        self.seen.append((it,) + values)


class CheckSchedule:
    """Which bound checks evaluate the bounds.

    The bounds cost a few iterations' work, and most checks of a long solve cannot stop it:
    the gap closes at a steady log-rate, far from the tolerance. A check evaluates them
    when :meth:`due` says so: while the last evaluated check has no earlier one at least
    :attr:`RATE_WINDOW` iterations before it (the start of a solve, where the short
    ``lambda*`` solves end), or when the log-rate of the gap between those two checks puts
    the tolerance within ``horizon`` iterations of this check,

    ``log(gap / tol) / rate <= (it - it_last) + horizon``, ``rate = log(gap_ref / gap) /
    (it_last - it_ref)``.

    A gap that has not moved over the window predicts nothing: the check waits. The caller
    also evaluates the checks that complete an average (their candidates need the bounds)
    and the last one of a solve, so a gap that closes by a jump is seen at the next average.
    Only iteration counts and gaps decide, never the clock.

    Parameters
    ----------
    horizon : int
        Iterations of look-ahead (0: every check is due).
    """

    #: Iterations over which the gap's rate is measured.
    RATE_WINDOW = 200

    def __init__(self, horizon: int) -> None:
        self.horizon = horizon
        self.evaluated = _Window(self.RATE_WINDOW)
        self.last: tuple | None = None
        self.ref: tuple | None = None
        self.skipped = 0
        self.waiting = 0   # checks skipped since the last evaluated one

    def record(self, it: int, gap: float) -> None:
        """Note the gap of an evaluated check at iteration ``it``."""
        self.last = (it, gap)
        self.ref = self.evaluated.push(it, gap)
        self.waiting = 0

    def due(self, it: int, tol: float) -> bool:
        """Whether the check at iteration ``it`` should evaluate the bounds (counted in
        :attr:`skipped` when not).

        Parameters
        ----------
        it : int
            Iteration count.
        tol : float
            The gap at which the solve stops.

        Returns
        -------
        bool
        """
        if self.horizon <= 0 or self.last is None or self.ref is None:
            return True
        (it1, g1), (it0, g0) = self.last, self.ref[:2]
        if not (np.isfinite(g0) and np.isfinite(g1)) or g1 <= tol or it1 <= it0:
            return True
        rate = np.log(g0 / g1) / (it1 - it0) if g1 > 0 else np.inf
        if rate > 0 and np.log(g1 / tol) / rate <= (it - it1) + self.horizon:
            return True
        self.skipped += 1
        self.waiting += 1
        return False


class StallRule:
    """Doubles ``rho`` when both bounds stall.

    At a bound check, when neither best bound has moved by ``fraction`` of the current gap
    ``upper - lower`` since the check ``window`` iterations ago (counted since the last
    change), ``rho`` is doubled (the scaled multipliers halved), at most ``limit`` times in a
    solve. A lower bound still moving means the dual side is the one behind, where a larger
    penalty would slow it. Only the iteration counts and the bounds decide, never the clock.

    Parameters
    ----------
    window : int
        Iterations without progress of either bound before ``rho`` is raised (0: off).
    fraction : float
        Progress below this fraction of the gap is no progress.
    limit : int
        Most raises in one solve.
    """

    FACTOR = 2.0

    def __init__(self, window: int, fraction: float, limit: int) -> None:
        self.window, self.fraction, self.limit = window, fraction, limit
        self.raises = 0
        self.checks = _Window(window)   # (iteration, upper, lower) since the last change

    def factor_for(self, it: int, upper: float, lower: float) -> float | None:
        """The factor to multiply ``rho`` by at the bound check of iteration ``it``.

        Parameters
        ----------
        it : int
            Iteration count.
        upper, lower : float
            The best bounds after the check.

        Returns
        -------
        float or None
            :attr:`FACTOR`, or None to keep ``rho``.
        """
        if not self.window or self.raises >= self.limit or not np.isfinite(upper - lower):
            return None
        old = self.checks.push(it, upper, lower)
        if old is None:
            return None
        _, upper0, lower0 = old
        least = self.fraction * (upper - lower)
        if upper0 - upper >= least or lower - lower0 >= least:
            return None
        self.raises += 1
        self.checks.restart(it, upper, lower)
        return self.FACTOR


class BoundBalance:
    """Halves or doubles ``rho`` once one bound has stopped moving while the other goes on,
    and takes the change back when the gap then closes more slowly.

    Residual balancing equalises the primal and dual residuals, not the two bounds'
    distances to the optimum: near the end of a solve one best bound can sit at the
    optimum while the other creeps towards it for thousands of iterations. The bound that
    still moves is usually the one behind, so once the gap is within ``start`` times the
    solve's tolerance, at a bound check where the lower bound has risen by more than
    ``ratio`` times what the upper bound has fallen since the check ``window`` iterations
    ago, ``rho`` is halved (the multipliers, hence the lower bound, move faster under a
    smaller penalty), and in the opposite case doubled. Each change is a trial: at the
    first check ``window`` iterations after it, the gap's rate of decrease since the change
    (of ``log gap`` per iteration) is compared with its rate over the window before; when it
    is below ``keep`` times that rate the change is undone and the rule stops for the
    solve, otherwise the rule goes on, at most ``limit`` changes in a solve. (The rates
    fluctuate from window to window with the upper bound's jumps, hence ``keep < 1``.)
    The first change ends residual balancing for the solve (it would bring the penalty
    back). Only iteration counts and bounds decide.

    Parameters
    ----------
    window : int
        Iterations over which the bounds' progress is compared (0: off).
    ratio : float
        One bound's progress must exceed ``ratio`` times the other's.
    start : float
        Changes only once the gap is at most ``start * tol``.
    limit : int
        Most changes in one solve (a change undone counts).
    keep : float
        A change is kept when the gap closes at least ``keep`` times as fast after it as
        before it.
    """

    FACTOR = 2.0

    def __init__(self, window: int, ratio: float, start: float, limit: int,
                 keep: float = 0.75) -> None:
        self.window, self.ratio, self.start, self.limit = window, ratio, start, limit
        self.keep = keep
        self.changes = self.undone = 0
        self.checks = _Window(window)   # (iteration, upper, lower, gap) since the last change
        # the change on trial: (iteration, gap, rate of the window before, factor)
        self.trial: tuple | None = None

    def factor_for(self, it: int, upper: float, lower: float, gap: float,
                   tol: float) -> float | None:
        """The factor to multiply ``rho`` by at the bound check of iteration ``it``.

        Parameters
        ----------
        it : int
            Iteration count.
        upper, lower : float
            The best bounds after the check.
        gap : float
            Their relative gap.
        tol : float
            The solve's tolerance.

        Returns
        -------
        float or None
            ``1 / FACTOR`` (the lower bound behind, or a doubling undone), :attr:`FACTOR`
            (the upper bound behind, or a halving undone) or None to keep ``rho``.
        """
        if not self.window or not np.isfinite(upper - lower) or not gap > 0:
            return None
        old = self.checks.push(it, upper, lower, gap)
        if self.trial is not None:
            it_c, gap_c, before, fac = self.trial
            if it - it_c < self.window:
                return None
            self.trial = None
            if np.log(gap_c / gap) / (it - it_c) < self.keep * before:
                self.undone += 1
                self.changes = self.limit
                self.checks.restart(it, upper, lower, gap)
                return 1.0 / fac
        if self.changes >= self.limit or gap > self.start * tol or old is None:
            return None
        i0, upper0, lower0, gap0 = old
        fell, rose = upper0 - upper, lower - lower0
        if rose > self.ratio * fell:
            fac = 1.0 / self.FACTOR
        elif fell > self.ratio * rose:
            fac = self.FACTOR
        else:
            return None
        self.changes += 1
        self.trial = (it, gap, np.log(gap0 / gap) / (it - i0), fac)
        self.checks.restart(it, upper, lower, gap)
        return fac


class Anderson:
    """Safeguarded Anderson acceleration of ``u -> g(u)`` with memory ``m`` (0: off).

    Parameters
    ----------
    memory : int
        Number of residual differences kept (0: no acceleration).
    safeguard : float
        Reject an extrapolated point whose residual exceeds ``safeguard`` times the last
        plain residual.
    bk : Backend
        Array backend of the state vectors.
    """

    def __init__(self, memory: int, safeguard: float, bk) -> None:
        self.memory, self.safeguard, self.bk = memory, safeguard, bk
        self.dF: list = []
        self.dG: list = []
        self.f_prev = self.g_prev = None
        self.last = False      # the current iterate was extrapolated
        self.steps = self.rejected = 0

    def reset(self) -> None:
        """Forget the memory (after a rejection or a change of ``rho``)."""
        self.dF.clear()
        self.dG.clear()
        self.f_prev = self.g_prev = None
        self.last = False

    def rejects(self, res: float, res_plain: float) -> bool:
        """Whether the extrapolated iterate is refused; a refusal is counted and resets.

        Parameters
        ----------
        res : float
            Fixed-point residual at the current iterate.
        res_plain : float
            Residual of the last plain (not extrapolated) iterate.

        Returns
        -------
        bool
            True when the current iterate was extrapolated and
            ``res > safeguard * res_plain``.
        """
        if self.last and res > self.safeguard * res_plain:
            self.rejected += 1
            self.reset()
            return True
        return False

    def push(self, f, gu) -> None:
        """Record the residual ``f`` and image ``gu`` of the newest plain step.

        Parameters
        ----------
        f : (n_state,) array
            Weighted fixed-point residual ``(g(u) - u) * weights``.
        gu : (n_state,) array
            The step's image ``g(u)``.
        """
        if self.f_prev is not None:
            self.dF.append(f - self.f_prev)
            self.dG.append(gu - self.g_prev)
            if len(self.dF) > self.memory:
                self.dF.pop(0)
                self.dG.pop(0)
        self.f_prev, self.g_prev = f, gu

    def extrapolate(self, f, gu):
        """The accelerated iterate, or ``gu`` when the memory is short or the fit fails.

        Parameters
        ----------
        f : (n_state,) array
            Weighted fixed-point residual of the newest step.
        gu : (n_state,) array
            The newest step's image ``g(u)``.

        Returns
        -------
        (n_state,) array
            ``gu - dG gamma`` with ``gamma`` the regularised least-squares fit of ``f`` by
            the residual differences, or ``gu`` itself.
        """
        self.last = False
        if len(self.dF) < 2:
            return gu
        bk = self.bk
        if bk.is_numpy:
            dF = np.array(self.dF)
            gram, rhs = dF @ dF.T, dF @ f
        else:   # small Gram system solved on the CPU
            dF = bk.xp.stack(self.dF)
            gram, rhs = bk.to_numpy(dF @ dF.T), bk.to_numpy(dF @ f)
        reg = 1e-10 * np.trace(gram) + 1e-300
        try:
            gam = np.linalg.solve(gram + reg * np.eye(len(gram)), rhs)
        except np.linalg.LinAlgError:
            return gu
        if not (np.all(np.isfinite(gam)) and np.abs(gam).max() < 1e4):
            return gu
        self.steps += 1
        self.last = True
        if bk.is_numpy:
            return gu - np.array(self.dG).T @ gam
        return gu - bk.xp.stack(self.dG).T @ bk.asarray(gam)


class Halpern:
    """Halpern anchoring with adaptive restarts.

    Parameters
    ----------
    restart_beta : (float, float, float)
        Restart when the residual drops below ``restart_beta[0]`` times its value at the last
        restart, below ``restart_beta[1]`` times it while rising, or after ``restart_beta[2]``
        times the total iteration count.
    bk : Backend
        Array backend of the state vectors.
    """

    def __init__(self, restart_beta, bk) -> None:
        self.suff, self.nec, self.art = restart_beta
        self.bk = bk
        self.anchor = None
        self.k = self.restarts = 0
        self.r_restart = self.r_prev = np.inf

    def reset(self) -> None:
        """Drop the anchor (the next step restarts)."""
        self.anchor = None

    def __call__(self, gu, res: float, it: int):
        """The anchored iterate after the plain step ``gu`` with residual ``res``.

        Parameters
        ----------
        gu : (n_state,) array
            The plain step's image ``g(u)``.
        res : float
            Its fixed-point residual.
        it : int
            Iteration count (for the artificial restart).

        Returns
        -------
        (n_state,) array
            ``gu`` at a restart (which becomes the anchor), else
            ``k/(k+1) gu + 1/(k+1) anchor``.
        """
        self.k += 1
        if self.anchor is None:
            self.r_restart = self.r_prev = res
        if (self.anchor is None or res <= self.suff * self.r_restart
                or (res <= self.nec * self.r_restart and res > self.r_prev)
                or self.k >= self.art * it):
            self.anchor = self.bk.copy(gu)
            self.k = 0
            self.r_restart = res
            self.restarts += 1
            u = gu
        else:
            u = (self.k / (self.k + 1.0)) * gu + (1.0 / (self.k + 1.0)) * self.anchor
        self.r_prev = res
        return u


class WindowAverage:
    """Averages of the iterates at the bound checks over windows of ``window`` checks.

    Two sums run staggered by half a window, so a fresh average of the last ``window``
    checks is ready about every ``window / 2`` checks while only two sums are held. The averages
    are candidates of the certificate: ADMM's averaged (ergodic) iterates converge in
    objective and feasibility at rate ``O(1/k)`` [HY12], and where the last iterate
    oscillates around the optimum, as it does in the tail of these programs, the average
    of a window is far closer to it.

    Parameters
    ----------
    window : int
        Checks per window (0: no averages).

    References
    ----------
    .. [HY12] B. He, X. Yuan, "On the O(1/n) convergence rate of the Douglas-Rachford
       alternating direction method", SIAM J. Numer. Anal. 50(2), 2012.
    """

    def __init__(self, window: int) -> None:
        self.window = window
        self.sums: list = [None, None]
        self.counts = [0, 0]
        self.pushed = 0

    def push(self, parts: dict) -> dict | None:
        """Add one check's iterate; the average of the window completed by it, if any.

        Parameters
        ----------
        parts : dict
            Name -> array of this check (e.g. the map ``(N1, N2)``, the flows, the
            x-step's potentials); the same names at every check.

        Returns
        -------
        dict or None
            Name -> mean over the last ``window`` checks when a window ends here.
        """
        if self.window <= 0:
            return None
        half = max(1, self.window // 2)
        done = None
        for k in (0, 1):
            # the second sum starts half a window after the first
            if k == 1 and self.pushed < half:
                continue
            if self.sums[k] is None:
                self.sums[k] = {n: a * 1.0 for n, a in parts.items()}
            else:
                s = self.sums[k]
                for n, a in parts.items():
                    s[n] = s[n] + a
            self.counts[k] += 1
            if self.counts[k] == self.window:
                done = {n: a / self.window for n, a in self.sums[k].items()}
                self.sums[k], self.counts[k] = None, 0
        self.pushed += 1
        return done


#: The mode and probe interval of the process's last :class:`ThreadChooser` decision, where a
#: new chooser starts (a machine busy for one solve is most likely busy for the next), and
#: whether both modes' kernels have run. Timing state only: a step's iterate is the same in
#: either mode.
_LAST_MODE: dict = {}
#: Largest probe interval a chooser starts with: a map's next program often starts as other
#: work of the map ends (its helper process's, say), and a probe costs a few steps.
NEW_EVERY = 64


class ThreadChooser:
    """Runs the steps on one thread or two, whichever is faster now.

    The kernels split their work in fixed halves, so a step gives the same iterate on one
    thread or two; only its duration differs. Two threads are faster on cores that are free
    and far slower on busy ones (a parallel kernel waits for a thread that the system has not
    scheduled yet, now and then for tens of milliseconds), so the mode is measured rather
    than assumed. The first chooser of a process starts on one thread (on free cores its
    first probe moves it to two a few steps later; on busy ones it never pays for steps on
    two), a later one in the mode (and at the probe interval, up to :data:`NEW_EVERY`) the
    last one was in. At step ``probe_every``, then at doubling intervals up to ``max_every``
    (``after_switch`` steps after a switch), and whenever the current mode's mean step time
    over the last ``window`` steps exceeds the other mode's last measured mean by a quarter,
    it runs ``probe`` steps in the other mode and switches when their mean is below the
    current mode's by two fifths (from two threads to one) or a tenth (from one to two). A
    probe ends after a step that took more than ``abort`` times the current mode's mean: on
    busy cores one step on two threads can cost as much as tens on one. Means, not
    medians: the rare long waits are what make two threads slow. The first four steps of a
    solve, which may load the kernels and start the threads, are not timed; in the first
    solve of a process the last two of them run in the other mode, so that both modes'
    kernels are loaded before any step is timed. One chooser serves the solves of a
    :class:`~softmaps.solvers.admm.Solver`, so a solve starts in the mode the previous one
    ended in.

    Parameters
    ----------
    allowed : bool
        Whether two threads may be used at all (else every step runs on one).
    probe, probe_every, max_every, window, after_switch : int
        Steps per probe; steps before the first probe and most steps between two; steps of
        the current mode averaged; steps from a switch to the next probe.
    abort : float
        A probe step slower than this many times the current mode's mean ends the probe.
    """

    def __init__(self, allowed: bool, probe: int = 4, probe_every: int = 8,
                 max_every: int = 4096, window: int = 8, after_switch: int = 64,
                 abort: float = 2.0) -> None:
        last = _LAST_MODE if allowed else {}
        self.allowed = allowed
        self.parallel = allowed and last.get("parallel", False)
        self.probe, self.max_every, self.window = probe, max_every, window
        # (a later chooser probes within NEW_EVERY steps, should the load have changed)
        self.every = min(max(last.get("every", probe_every), probe_every), NEW_EVERY, max_every)
        self.after_switch, self.abort = after_switch, abort
        self.warm_up = 4
        self.next = self.every
        self.recent: list = []        # durations of the current mode's last steps
        self.known = {True: None, False: None}   # last measured mean step time per mode
        self.trial: list | None = None
        self.step = 0
        self.switches = 0

    def start(self) -> None:
        """Begin another solve (steps counted from 1 again), keeping what was measured."""
        self.trial = None
        self.step = 0
        self.next = self.every

    def _current_mean(self) -> float | None:
        # (asked at every step: a plain sum of a few floats, not NumPy's per-call overhead)
        n = len(self.recent)
        return sum(self.recent) / n if n >= self.window else None

    def mode(self, step: int) -> bool:
        """Whether step ``step`` (counted from 1) runs on two threads.

        Parameters
        ----------
        step : int

        Returns
        -------
        bool
        """
        if not self.allowed:
            return False
        self.step = step
        if step <= self.warm_up:
            # (in a process's first solve the last two load the other mode's kernels)
            if step > self.warm_up // 2 and not _LAST_MODE.get("loaded", False):
                if step == self.warm_up:
                    _LAST_MODE["loaded"] = True
                return not self.parallel
            return self.parallel
        if self.trial is None:
            cur, other = self._current_mean(), self.known[not self.parallel]
            if cur is not None and (step >= self.next
                                    or (other is not None and cur > 1.25 * other)):
                self.trial = []
        return (not self.parallel) if self.trial is not None else self.parallel

    def record(self, seconds: float) -> None:
        """Record the duration of the step just run in the mode :meth:`mode` gave.

        Parameters
        ----------
        seconds : float
        """
        if not self.allowed or self.step <= self.warm_up:
            return      # (the first steps load the kernels and start the threads)
        if self.trial is None:
            self.recent = (self.recent + [seconds])[-self.window:]
            return
        self.trial.append(seconds)
        current = self._current_mean()
        if len(self.trial) < self.probe and not seconds > self.abort * current:
            return
        other = sum(self.trial) / len(self.trial)
        self.known[not self.parallel] = other
        self.known[self.parallel] = current
        self.trial = None
        # two threads are left only for a clearly faster one: on busy cores they are many
        # times slower, while a noisy probe should not undo their gain on free ones
        if other < (0.6 if self.parallel else 0.9) * current:
            self.parallel = not self.parallel
            self.recent = []
            self.switches += 1
            self.every = self.after_switch     # confirm the new mode soon
        else:
            self.every = min(2 * self.every, self.max_every)
        self.next = self.step + self.every
        _LAST_MODE.update(parallel=self.parallel, every=self.every)
