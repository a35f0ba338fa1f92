"""Structured first-order (ADMM) solver of the soft-map program, with a certified gap.

The solver works on the matrix form of the program without assembling the sparse LP:

* :mod:`.settings` - every option (:class:`Settings`) and the penalty rule;
* :mod:`.structure` - incidences, scalings and the eigenbases of the two weighted
  Laplacians (built once per program);
* :mod:`.projections` - the weighted l1 ball / cone and simplex projections (array API);
* :mod:`.iteration` - one over-relaxed ADMM step (NumPy or the compiled kernels);
* :mod:`.acceleration` - residual balancing, Anderson, Halpern;
* :mod:`.certificate` - the dual lower bound and the exactly feasible upper bound;
* :mod:`.solver` - :class:`Solver`, set up once, ``solve(lam)`` for either form
  (:meth:`Solver.start` for a :class:`Run` in stages);
* :mod:`._kernels` / :mod:`._numba_kernels` - the compiled edge-block kernels (Numba,
  optional extra ``softmaps[fast]``);
* :mod:`.backends` - the array backends (NumPy; PyTorch, CuPy through the array API);
* :mod:`.blas` - the BLAS thread limit during a solve.

``docs/method.md`` derives the splitting, the x-step and the certificate.
"""
from __future__ import annotations

import warnings

from ..result import SolverResult, Status
from .settings import Settings, auto_rho_scale, initial_rho
from .solver import Check, Run, Solver

__all__ = ["Check", "Run", "Solver", "Settings", "SolverResult", "Status", "solve_fast",
           "initial_rho", "auto_rho_scale"]


def solve_fast(program, lam: float | None = None, *, warm_start: dict | None = None,
               **options) -> SolverResult:
    """Solve one soft-map program with the ADMM solver: ``Solver(program, **options).solve(lam)``.

    Parameters
    ----------
    program : Program
        The instance: ``phi`` ``(N1, N2)``, the two patch graphs, ``beta``.
    lam : float, optional
        Continuity weight of program (4); None for the automatic-lambda program (Appendix A).
    warm_start : dict, optional
        ``result.info["state"]`` of an earlier solve of the same form of ``program``.
    **options
        Fields of :class:`Settings` (``tol``, ``time_limit``, ``n_threads``, ``backend``...).

    Returns
    -------
    SolverResult
        See :meth:`Solver.solve`.

    Raises
    ------
    ParameterError
        Not a Program, an unknown option, a bad value or a mismatched warm start.
    SolverError
        ``Phi`` has non-finite entries, or the iterates diverged.

    Warns
    -----
    RuntimeWarning
        The solve stopped (time or iteration limit) before the certified gap reached ``tol``;
        the best feasible map is returned with its gap.
    """
    solver = Solver(program, **options)
    result = solver.solve(lam, warm_start=warm_start)
    if result.status is not Status.OPTIMAL:
        warnings.warn(f"fast solver stopped ({result.info['stop']}) at relative gap "
                      f"{result.gap:.2e} > tol {solver.settings.tol:g}; returning the best "
                      "feasible map", RuntimeWarning, stacklevel=2)
    return result
