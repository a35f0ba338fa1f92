"""Solvers of the soft-map program, one interface.

* ``"fast"`` (default): the structured ADMM solver of :mod:`softmaps.solvers.admm`, with a
  certified relative gap (timings in ``docs/performance.md``).
* ``"highs"``: the sparse LP of :func:`softmaps.program.linear_form` solved exactly by HiGHS
  (a QP, ``beta > 0``, goes to Clarabel, and the result says so); the tests' oracle.
* ``"clarabel"``: the same sparse program on Clarabel's interior point.

:func:`make_solver` builds a solver object once per program (``.solve(lam)`` for either
form); :func:`solve` is the one-call form. Both return :class:`SolverResult`: the raw
optimiser ``A`` of the form solved (``lam=None``: automatic lambda, unnormalised with
``min A = 0``; else a probability matrix).
"""
from __future__ import annotations

from ..errors import ParameterError
from .result import SolverResult, Status

__all__ = ["SOLVERS", "DEFAULT_SOLVER", "SolverResult", "Status", "make_solver", "solve"]

SOLVERS = ("highs", "clarabel", "fast")
#: The solver of every entry point (soft_map, the CLI, collections, sweeps).
DEFAULT_SOLVER = "fast"


class _Reference:
    """A reference solver (HiGHS or Clarabel) behind the solver-object interface.

    Parameters
    ----------
    program : Program
        The instance solved.
    name : {"highs", "clarabel"}
        The reference solver.
    **options
        Keyword options of :func:`~softmaps.solvers.highs.solve_highs` or
        :func:`~softmaps.solvers.clarabel.solve_clarabel`.
    """

    def __init__(self, program, name: str, **options) -> None:
        self.program, self.name, self.options = program, name, options

    def solve(self, lam: float | None = None, *, warm_start=None,
              time_limit: float | None = None, callback=None) -> SolverResult:
        """Solve either form (``time_limit``: this solve's, in place of the options').

        Parameters
        ----------
        lam : float, optional
            Continuity weight; None for the automatic-lambda program.
        warm_start : None
            Not supported: anything else raises.
        time_limit : float, optional
            This solve's time limit in seconds.
        callback : callable, optional
            Accepted for the common interface and never called: the reference solvers
            report no intermediate bounds.

        Returns
        -------
        SolverResult

        Raises
        ------
        ParameterError
            A warm start, or a bad option.
        SolverError
            The reference solver did not reach optimality.
        """
        if warm_start is not None:
            raise ParameterError(f"the {self.name} solver takes no warm start")
        options = dict(self.options)
        if time_limit is not None:
            options["time_limit"] = time_limit
        if self.name == "highs":
            from .highs import solve_highs

            return solve_highs(self.program, lam, **options)
        from .clarabel import solve_clarabel

        return solve_clarabel(self.program, lam, **options)


def make_solver(program, solver: str = DEFAULT_SOLVER, **options):
    """A solver object for ``program``: ``.solve(lam=None, *, warm_start=None)``.

    The fast solver does its set-up (eigendecompositions, ground distances) here, once for
    every later solve; the reference solvers build their sparse model per solve.

    Parameters
    ----------
    program : Program
        The instance: ``phi`` ``(N1, N2)``, the two patch graphs, ``beta``.
    solver : {"fast", "highs", "clarabel"}
        Which solver.
    **options
        Options of that solver (:class:`softmaps.solvers.admm.Settings` fields for
        ``"fast"``; ``time_limit``, ``method``, ``verbose`` for HiGHS; ``time_limit``,
        ``tol``, ``verbose``, ``n_threads`` for Clarabel).

    Returns
    -------
    object with ``solve(lam=None, *, warm_start=None) -> SolverResult``

    Raises
    ------
    ParameterError
        Unknown solver name, or (fast solver) an unknown option or bad value.
    SolverError
        Fast solver: ``Phi`` has non-finite entries.
    """
    if solver == "fast":
        from .admm import Solver

        return Solver(program, **options)
    if solver in ("highs", "clarabel"):
        return _Reference(program, solver, **options)
    raise ParameterError(f"unknown solver {solver!r}; choose from {', '.join(SOLVERS)}")


def solve(program, lam: float | None = None, solver: str = DEFAULT_SOLVER,
          **options) -> SolverResult:
    """Solve ``program`` with the named solver (``lam=None``: automatic lambda).

    Parameters
    ----------
    program : Program
        The instance: ``phi`` ``(N1, N2)``, the two patch graphs, ``beta``.
    lam : float, optional
        Continuity weight of program (4); None for the automatic-lambda program.
    solver : {"fast", "highs", "clarabel"}
    **options
        See :func:`make_solver`.

    Returns
    -------
    SolverResult

    Raises
    ------
    ParameterError
        Unknown solver name or option, or a bad value.
    SolverError
        The solver failed (reference solvers: no proven optimum; fast solver: divergence).

    Warns
    -----
    RuntimeWarning
        The fast solver stopped before its tolerance (see
        :func:`softmaps.solvers.admm.solve_fast`).
    """
    if solver == "fast":
        from .admm import solve_fast

        return solve_fast(program, lam, **options)
    return make_solver(program, solver, **options).solve(lam)
