"""Settings of the ADMM solver and its penalty rule, validated in one place."""
from __future__ import annotations

import numpy as np
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from ...errors import ParameterError
from .backends import BACKENDS
from ...params import DEFAULT_TIME_LIMIT
from ...validate import (check_bool, check_choice, check_float, check_int, check_positive,
                         check_threads, check_time_limit)

__all__ = ["Settings", "TRANSFORMS", "initial_rho", "auto_rho_scale", "partial_auto_rho_scale",
           "partial_fixed_rho_factor", "stall_window"]

#: Penalty per unit of lambda of the fixed form (its edge multipliers' dual norms sum to lambda).
RHO_PER_LAM = 60.0
#: Default penalty of the ``A >= 0`` block relative to ``rho``: (automatic form, fixed form).
#: The automatic form's block only keeps the unnormalised map non-negative, the fixed form's
#: carries the simplex; the values are the best of a scan over six FAUST and TOSCA pairs
#: at 40 and 80 patches (``docs/performance.md``).
NONNEG_WEIGHT = (0.01, 0.3)
#: Default over-relaxation factor: (automatic form, fixed form); 1.9 for both with Halpern.
RELAX = (1.8, 1.9)
#: Default iterations between bound checks and checks per averaging window: (automatic form,
#: fixed form). Both windows span 200 iterations; the fixed form's long tail needs fewer
#: checks (half the certificate's cost, the same iteration counts), while the automatic
#: form's short solve for lambda* stops sooner with the finer checks.
CHECK_EVERY = (20, 40)
AVERAGE_WINDOW = (10, 5)
#: Default horizon of the bound checks (iterations; :class:`~.acceleration.CheckSchedule`).
#: Between two averaged candidates a check evaluates the bounds only when the gap's recent
#: rate puts the tolerance within this many iterations; the other checks only sample the
#: iterate for the averages. A check costs about three iterations, so evaluating every one
#: spent 15-20 % of an automatic solve on bounds that could not stop it.
CHECK_HORIZON = 100
#: Precisions of the x-step's four dense eigenbasis products (:attr:`Settings.transforms`).
TRANSFORMS = ("single", "double")
#: Default stall window of the penalty (iterations; :class:`~.acceleration.StallRule`):
#: (automatic form, fixed form). Off in the automatic form, whose residual balancing moves
#: ``rho`` itself and where raising it on a stall made some solves much longer.
STALL_WINDOW = (0, 400)
#: Above this ``n = sqrt(N1 N2)`` the fixed form's stall window grows as ``n`` (the fixed
#: solves' iterations grow with the size: 1600, 3400 and 5680-6880 at 80, 160 and 320
#: patches, so a fixed window judges a larger solve's slow stretches as stalls: at 320
#: patches the cat pair's fixed solve took 9080 iterations with a window of 400 and 6880
#: with 800 or none, FAUST's 5680 with 400, 800 or none).
STALL_WINDOW_FROM = 160
#: Default window of the bound-balance rule (iterations; :class:`~.acceleration.BoundBalance`):
#: (automatic form, fixed form). In the automatic form residual balancing settles at a
#: penalty under which the lower bound often converges last; halving the penalty once that
#: shows took 28 % fewer iterations to a gap of 1e-4 over six pairs at 160 patches and 6 %
#: at 80 (``docs/performance.md``, "Which bound decides the stop"). Off in the fixed form,
#: where the stall rule raises the penalty and the rule saved nothing in the default map's
#: solves.
BOUND_WINDOW = (400, 0)


def stall_window(window: int, n_eff: float) -> int:
    """The stall window of a program of size ``n_eff`` from the window at
    :data:`STALL_WINDOW_FROM` patches.

    Parameters
    ----------
    window : int
        The window (iterations) up to :data:`STALL_WINDOW_FROM` patches; 0: no stall rule.
    n_eff : float
        ``sqrt(N1 N2)``.

    Returns
    -------
    int
        ``window`` times ``max(1, n_eff / STALL_WINDOW_FROM)``, rounded.
    """
    return int(round(window * max(1.0, float(n_eff) / STALL_WINDOW_FROM)))


def auto_rho_scale(n_eff: float) -> float:
    """Initial penalty of the automatic form per unit of ``max |Phi - mean Phi|``.

    The penalty that residual balancing settles at grows with the size of the program; the
    rule follows the best values found by scanning it on six FAUST and TOSCA pairs
    (``docs/performance.md``, "Penalty rule"): with ``n = sqrt(N1 N2)``,
    ``max(2, 30 (n / 80)^2)`` up to 80 patches, ``30 (n / 80)^3`` up to 160 and
    ``240 (n / 160)^2`` above (continuous at both joins). Residual balancing moves a penalty
    that is too large only slowly: the automatic program to a gap of 1e-4 took 1.6 times
    the iterations at 30-40 patches from the value 30.

    Parameters
    ----------
    n_eff : float
        ``sqrt(N1 N2)``.

    Returns
    -------
    float
    """
    if n_eff <= 80:
        return max(2.0, 30.0 * (n_eff / 80.0) ** 2)
    if n_eff <= 160:
        return 30.0 * (n_eff / 80.0) ** 3
    return 240.0 * (n_eff / 160.0) ** 2


def partial_auto_rho_scale(n_eff: float) -> float:
    """Initial penalty of a partial program's automatic form per unit of
    ``max |Phi - mean Phi|``: ``n / 50`` (``n = sqrt(N1 N2)``).

    A partial program (:mod:`softmaps.partial`) settles at a much smaller penalty than a whole
    one of the same size, and residual balancing brings a penalty down only slowly: from the
    whole program's rule its solve for ``lambda*`` took 1.4-5.5 times the iterations on three
    cut pairs at 20-160 patches (``docs/performance.md``, "Penalty of partial programs").

    Parameters
    ----------
    n_eff : float
        ``sqrt(N1 N2)``.

    Returns
    -------
    float
    """
    return n_eff / 50.0


def partial_fixed_rho_factor(n_eff: float) -> float:
    """A partial program's fixed-form penalty relative to a whole program's rule:
    ``(n / 134)^2`` (``n = sqrt(N1 N2)``) clipped to ``[1/16, 1/4]`` (``docs/performance.md``,
    "Penalty of partial programs").

    Parameters
    ----------
    n_eff : float
        ``sqrt(N1 N2)``.

    Returns
    -------
    float
    """
    return min(0.25, max(0.0625, (n_eff / 134.0) ** 2))


def initial_rho(scale: float, n_eff: float, lam: float | None = None,
                rho_scale: float | None = None, partial: bool = False) -> float:
    """Initial ADMM penalty ``rho`` (residual balancing adapts it afterwards).

    Automatic form (``lam`` None), or any form with ``rho_scale`` given:
    ``rho = rho_scale * scale`` with :func:`auto_rho_scale` (a partial program:
    :func:`partial_auto_rho_scale`) as the default scale. Fixed form:
    ``rho = max(60 lam, 20 scale) * 3^max(0, log2(n / 80))``: its edge multipliers have dual
    norms summing to ``lam`` while the map sums to one, so the penalty follows ``lam``, and it
    grows with the size as in the automatic form; a partial program's is that times
    :func:`partial_fixed_rho_factor`.

    Parameters
    ----------
    scale : float
        ``max |Phi - mean Phi|`` (1 when that is zero).
    n_eff : float
        ``sqrt(N1 N2)``.
    lam : float, optional
        Continuity weight of the fixed form; None for the automatic form.
    rho_scale : float, optional
        Explicit penalty per unit of ``scale``.
    partial : bool
        The program is a partial one (:attr:`softmaps.program.Program.partial`).

    Returns
    -------
    float
    """
    if lam is not None and rho_scale is None:
        rho = max(RHO_PER_LAM * lam, 20.0 * scale) * 3.0 ** max(0.0, np.log2(n_eff / 80.0))
        return rho * partial_fixed_rho_factor(n_eff) if partial else rho
    if rho_scale is None:
        rho_scale = partial_auto_rho_scale(n_eff) if partial else auto_rho_scale(n_eff)
    return rho_scale * scale


@dataclass(frozen=True)
class Settings:
    """Every option of the ADMM solver, with its default; checked on construction.

    Attributes
    ----------
    tol : float
        Relative optimality gap ``(upper - lower) / max(|upper|, |lower|)`` to stop at.
    time_limit : float
        Seconds of iterations; on expiry the best feasible map is returned with status
        ``time_limit`` and its certified gap.
    max_iter : int
        Iteration cap (status ``max_iter``).
    verbose : bool
        Print iteration, bounds, gap and penalty at every bound check.
    rho : float, optional
        Initial penalty; default :func:`initial_rho`.
    rho_scale : float, optional
        Penalty per unit of ``max |Phi - mean Phi|`` (see :func:`initial_rho`).
    relax : float, optional
        Over-relaxation factor in ``(0, 2)``; default :data:`RELAX` of the form (1.9 with
        ``halpern``).
    check_every : int, optional
        Iterations between bound checks; default :data:`CHECK_EVERY` of the form. Every
        check samples the iterate for the averages (``average_window``); it evaluates the
        bounds (a few iterations' work) in the first 200 iterations, when it completes an
        average, when the gap's recent rate puts the tolerance within ``check_horizon``
        iterations, and for the last iterate of a solve.
    check_horizon : int
        See ``check_every`` (:class:`~.acceleration.CheckSchedule`); 0: the bounds at every
        check.
    flow_power, kappa_factor : float
        Metric of the splitting: flows scaled by ``l^flow_power``, disposal by
        ``kappa_factor * d``.
    block_weight : float
        Penalty of the source-edge block relative to the target-edge block.
    nonneg_block : bool, optional
        Split ``A >= 0`` off as its own block (always for ``beta > 0`` and the fixed form;
        for the automatic LP the constraint is redundant and dropped by default).
    nonneg_weight : float, optional
        Penalty of the ``A >= 0`` block relative to ``rho`` (kept through balancing); default
        :data:`NONNEG_WEIGHT` of the form.
    exact_check : bool
        Evaluate exact edge GEMDs (:mod:`softmaps.gemd`) for the upper bound once the cheap
        bound is within ``min(exact_factor * tol, exact_gap)``, and for the returned map.
    exact_factor : float
        Gap, in units of ``tol``, below which exact GEMDs are evaluated...
    exact_gap : float
        ... but never above this relative gap: a loose stage (``tol = 1e-2``) would
        otherwise evaluate them at nearly every check from its start, where they cost up to
        a third of its time and rarely bring its stop nearer.
    exact_share : float
        Near the end, the newest map's exact GEMDs are also evaluated at every
        ``round(1 / exact_share)``-th bound check when its flow bound is not the best (0:
        never). Paced by checks, not by time, so that the result does not depend on load.
    anderson : int
        Memory of Anderson acceleration of the fixed-point map (0: off).
    safeguard : float
        Anderson: reject an accelerated point whose residual exceeds ``safeguard`` times
        the last plain residual, and restart from the plain iterate.
    halpern : bool
        Halpern (anchored) iterations with adaptive restarts (replaces Anderson when on).
    restart_beta : (float, float, float)
        Sufficient, necessary and artificial restart factors of ``halpern``.
    average_window : int, optional
        Bound checks per window of averaged iterates (map, flows, x-step potentials), tried
        as further candidates of both bounds about every ``average_window / 2`` checks (0:
        none); default :data:`AVERAGE_WINDOW` of the form.
    balance_every : int
        Iterations between residual-balancing checks of ``rho`` (0: never balance); the
        interval doubles whenever ``rho`` reverses direction.
    balance_ratio, balance_factor : float
        ``rho`` is multiplied / divided by ``balance_factor`` when the relative primal and
        dual residuals differ by more than ``balance_ratio``.
    stall_window : int, optional
        Double ``rho`` when neither bound has moved by ``stall_fraction`` of the gap in this
        many iterations (:class:`~.acceleration.StallRule`; 0: never); default
        :data:`STALL_WINDOW` of the form, longer above :data:`STALL_WINDOW_FROM` patches
        (:func:`stall_window`). Never for a partial program.
    stall_fraction : float
        See ``stall_window``.
    stall_limit : int
        Most doublings of ``rho`` by the stall rule in one solve.
    bound_window : int, optional
        Halve (double) ``rho`` when, over this many iterations, the lower (upper) bound has
        moved more than ``bound_ratio`` times the other, once the gap is within
        ``bound_start * tol`` (:class:`~.acceleration.BoundBalance`; 0: never); the first
        change ends residual balancing, and a change after which the gap closes more slowly
        is undone (``bound_keep``). Default :data:`BOUND_WINDOW` of the form. Never for
        a partial program.
    bound_ratio, bound_start : float
        See ``bound_window``.
    bound_limit : int
        Most changes of ``rho`` by the bound-balance rule in one solve.
    bound_keep : float
        A change of the bound-balance rule is undone (and the rule stops) when the gap then
        closes at less than ``bound_keep`` times its rate before the change.
    n_blas_threads : int or None
        BLAS threads (and PyTorch CPU threads) during the solve, restored afterwards; None:
        leave the setting alone. The dense products are small: threaded BLAS costs more in
        synchronisation than it saves, most of all on a busy machine.
    n_threads : int or None
        Threads of the compiled path: at most two are used, running the fixed halves of
        each kernel (the x-step's products, each edge block's rows) side by side in Numba's
        threads, and only while measured faster than one (see
        :class:`~softmaps.solvers.admm.acceleration.ThreadChooser`). The result does not
        depend on it. None: two when the process may use two cores or more.
    compiled : bool, optional
        Use the compiled Numba kernels for the edge blocks (NumPy backend only); None: when
        Numba is installed. Same iterates as the NumPy code up to rounding.
    backend : {"numpy", "torch", "cupy", "array_api_strict"}
        Array library of the iterations (the setup and the exact GEMDs stay on NumPy).
    device : str, optional
        Device of a non-NumPy backend (e.g. ``"cuda"``).
    transforms : {"single", "double"}
        Precision of the x-step's four dense products with the eigenbases (``2 N1 N2 (N1 +
        N2)`` multiply-adds, the iteration's dense work) on the NumPy backend. ``"single"``
        (default): the products act on the change of the right-hand side since the last
        x-step, in single precision (the x-step in 0.6-0.8 of its double-precision time at
        80-320 patches), with a full double-precision x-step every
        :data:`~.iteration.RESYNC` steps and after every change of the penalty; the
        right-hand side is summed, and the map, the edge blocks and both bounds are
        computed, in double precision, so the certificate is as exact as with ``"double"``
        and only the iterates' path changes (by rounding of 1e-7 of each change, accumulated
        over at most ``RESYNC - 1`` steps). Other backends always use double.

    Raises
    ------
    ParameterError
        A value out of its range or of the wrong type, or an unknown backend.
    """

    tol: float = 1e-4
    time_limit: float = DEFAULT_TIME_LIMIT
    max_iter: int = 1_000_000
    verbose: bool = False
    rho: float | None = None
    rho_scale: float | None = None
    relax: float | None = None
    check_every: int | None = None
    check_horizon: int = CHECK_HORIZON
    flow_power: float = 0.0
    kappa_factor: float = 1.0
    block_weight: float = 1.0
    nonneg_block: bool | None = None
    nonneg_weight: float | None = None
    exact_check: bool = True
    exact_factor: float = 20.0
    exact_gap: float = 2e-2
    exact_share: float = 0.2
    anderson: int = 0
    safeguard: float = 2.0
    halpern: bool = False
    restart_beta: tuple = (0.2, 0.8, 0.36)
    average_window: int | None = None
    balance_every: int = 50
    balance_ratio: float = 10.0
    balance_factor: float = 2.0
    stall_window: int | None = None
    stall_fraction: float = 0.05
    stall_limit: int = 4
    bound_window: int | None = None
    bound_ratio: float = 10.0
    bound_start: float = 20.0
    bound_limit: int = 3
    bound_keep: float = 0.75
    n_blas_threads: int | None = 1
    n_threads: int | None = 1
    compiled: bool | None = None
    backend: str = "numpy"
    device: Any = None
    transforms: str = "single"

    def __post_init__(self) -> None:
        check = object.__setattr__
        check(self, "tol", check_positive("tol", self.tol))
        check(self, "time_limit", check_time_limit(self.time_limit))
        check(self, "max_iter", check_int("max_iter", self.max_iter, 1))
        check(self, "verbose", check_bool("verbose", self.verbose))
        for name in ("rho", "rho_scale"):
            if getattr(self, name) is not None:
                check(self, name, check_positive(name, getattr(self, name)))
        if self.relax is not None:
            check(self, "relax", check_float("relax", self.relax, low=0.0, high=2.0,
                                             low_open=True, high_open=True))
        if self.check_every is not None:
            check(self, "check_every", check_int("check_every", self.check_every, 1))
        check(self, "check_horizon", check_int("check_horizon", self.check_horizon, 0))
        check(self, "flow_power", check_float("flow_power", self.flow_power))
        for name in ("kappa_factor", "block_weight", "exact_factor", "exact_gap", "safeguard",
                     "balance_ratio"):
            check(self, name, check_positive(name, getattr(self, name)))
        if self.nonneg_weight is not None:
            check(self, "nonneg_weight", check_positive("nonneg_weight", self.nonneg_weight))
        check(self, "balance_factor", check_float("balance_factor", self.balance_factor,
                                                  low=1.0, low_open=True))
        check(self, "exact_share", check_float("exact_share", self.exact_share, low=0.0,
                                               high=1.0))
        for name in ("exact_check", "halpern"):
            check(self, name, check_bool(name, getattr(self, name)))
        for name in ("nonneg_block", "compiled"):
            if getattr(self, name) is not None:
                check(self, name, check_bool(name, getattr(self, name)))
        check(self, "anderson", check_int("anderson", self.anderson, 0))
        check(self, "balance_every", check_int("balance_every", self.balance_every, 0))
        if self.average_window is not None:
            check(self, "average_window", check_int("average_window", self.average_window, 0))
        if self.stall_window is not None:
            check(self, "stall_window", check_int("stall_window", self.stall_window, 0))
        check(self, "stall_fraction", check_positive("stall_fraction", self.stall_fraction))
        check(self, "stall_limit", check_int("stall_limit", self.stall_limit, 0))
        if self.bound_window is not None:
            check(self, "bound_window", check_int("bound_window", self.bound_window, 0))
        for name in ("bound_ratio", "bound_start"):
            check(self, name, check_positive(name, getattr(self, name)))
        check(self, "bound_limit", check_int("bound_limit", self.bound_limit, 0))
        check(self, "bound_keep", check_float("bound_keep", self.bound_keep, low=0.0))
        rb = tuple(self.restart_beta)
        if len(rb) != 3:
            raise ParameterError(f"restart_beta must be three numbers, got {self.restart_beta!r}")
        check(self, "restart_beta", tuple(check_positive("restart_beta", b) for b in rb))
        if self.n_blas_threads is not None:
            check(self, "n_blas_threads", check_int("n_blas_threads", self.n_blas_threads, 1))
        check(self, "n_threads", check_threads(self.n_threads))
        check_choice("transforms", self.transforms, TRANSFORMS)
        check_choice("array backend", self.backend, BACKENDS)

    @classmethod
    def from_options(cls, settings: "Settings | None" = None, **options: Any) -> "Settings":
        """``settings`` (default: the defaults) with ``options`` replaced.

        Parameters
        ----------
        settings : Settings, optional
            The base settings; None: the defaults.
        **options
            Fields to replace, by name.

        Returns
        -------
        Settings
            A new, validated instance (``settings`` itself when no option is given).

        Raises
        ------
        ParameterError
            An unknown option name, or a bad value.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ParameterError(f"unknown fast-solver option(s) {', '.join(unknown)}; "
                                 f"known: {', '.join(sorted(known))}")
        base = settings if settings is not None else cls()
        if not isinstance(base, cls):
            raise ParameterError(f"settings must be a {cls.__name__}, got {type(base).__name__}")
        return replace(base, **options) if options else base

    def for_form(self, fixed: bool, n_eff: float | None = None) -> "Settings":
        """These settings with the defaults of one form filled in (``relax``,
        ``nonneg_weight``, ``check_every``, ``average_window``, ``stall_window``,
        ``bound_window``: the fields left None).

        Parameters
        ----------
        fixed : bool
            The fixed-lambda form (else the automatic one).
        n_eff : float, optional
            ``sqrt(N1 N2)`` of the program: the default stall window grows with it above
            :data:`STALL_WINDOW_FROM` (:func:`stall_window`); None: the window as it is.

        Returns
        -------
        Settings
        """
        f = bool(fixed)
        given = dict(relax=self.relax, nonneg_weight=self.nonneg_weight,
                     check_every=self.check_every, average_window=self.average_window,
                     stall_window=self.stall_window, bound_window=self.bound_window)
        default = dict(relax=1.9 if self.halpern else RELAX[f],
                       nonneg_weight=NONNEG_WEIGHT[f], check_every=CHECK_EVERY[f],
                       average_window=AVERAGE_WINDOW[f],
                       stall_window=(STALL_WINDOW[f] if n_eff is None
                                     else stall_window(STALL_WINDOW[f], n_eff)),
                       bound_window=BOUND_WINDOW[f])
        return replace(self, **{k: default[k] if v is None else v for k, v in given.items()})

    def as_dict(self) -> dict:
        """The settings as a plain dict.

        Returns
        -------
        dict
            Field name -> value.
        """
        return asdict(self)
