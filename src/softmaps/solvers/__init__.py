"""Solver backends of the soft-map program, one interface.

``solve(program, lam=None, solver="highs", ...)`` returns a :class:`SolverResult` holding the
raw optimiser ``A`` of :func:`softmaps.program.linear_form`'s form (``lam=None``: automatic
lambda, unnormalised; else a probability matrix).
"""
from __future__ import annotations

from ..errors import ParameterError
from .result import SolverResult, Status


SOLVERS = ("highs", "clarabel", "fast")


def solve(program, lam=None, solver: str = "highs", **options) -> SolverResult:
    """Solve ``program`` with the named backend (``lam=None``: automatic lambda)."""
    if solver == "highs":
        from .highs import solve_highs

        return solve_highs(program, lam, **options)
    if solver == "clarabel":
        from .clarabel import solve_clarabel

        return solve_clarabel(program, lam, **options)
    if solver == "fast":
        from .admm import solve_fast

        return solve_fast(program, lam, **options)
    raise ParameterError(f"unknown solver {solver!r}; choose from {', '.join(SOLVERS)}")
