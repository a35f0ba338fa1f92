"""Solver backends of the soft-map program, one interface.

``solve(program, lam=None, solver="highs", ...)`` returns a :class:`SolverResult` holding the
raw optimiser ``A`` of :func:`softmaps.program.linear_form`'s form (``lam=None``: automatic
lambda, unnormalised; else a probability matrix).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ParameterError


@dataclass(frozen=True, eq=False)
class SolverResult:
    """Outcome of one solve.

    Attributes
    ----------
    A : (N1, N2) float64
        Optimiser (automatic form: unnormalised, min entry 0; fixed form: sums to 1).
    objective : float
        Optimal value of the form solved.
    status : str
        ``"optimal"``, or ``"time_limit"`` for a feasible but unproven answer.
    gap : float or None
        Relative optimality gap where the solver certifies one.
    seconds : float
    iterations : int
    solver : str
    info : dict
        Solver-specific extras.
    """

    A: np.ndarray
    objective: float
    status: str
    gap: float | None
    seconds: float
    iterations: int
    solver: str
    info: dict = field(default_factory=dict)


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
        from .fast import solve_fast

        return solve_fast(program, lam, **options)
    raise ParameterError(f"unknown solver {solver!r}; choose from {', '.join(SOLVERS)}")
