"""What every solver returns: :class:`SolverResult` and its :class:`Status`."""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

__all__ = ["Status", "SolverResult"]


class Status(str, Enum):
    """How a solve ended.

    A ``str`` enum: ``Status.OPTIMAL == "optimal"``, and it is written to files as its value.
    A solve that returns a result ends ``OPTIMAL`` (the certified gap is within the tolerance,
    or the reference solver proved optimality), ``TIME_LIMIT`` or ``MAX_ITER`` (the best
    feasible answer, with the gap certified so far), or ``INACCURATE`` (the reference solver
    converged to reduced accuracy only, e.g. Clarabel's ``AlmostSolved``). ``INFEASIBLE`` and
    ``NUMERICAL_ERROR`` never come with a map: they are the ``status`` attribute of the
    :class:`~softmaps.errors.SolverError` raised instead.
    """

    OPTIMAL = "optimal"
    TIME_LIMIT = "time_limit"
    MAX_ITER = "max_iter"
    INACCURATE = "inaccurate"
    INFEASIBLE = "infeasible"
    NUMERICAL_ERROR = "numerical_error"

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


def solver_error(message: str, status: Status):
    """A :class:`~softmaps.errors.SolverError` carrying the :class:`Status` it ended with.

    Parameters
    ----------
    message : str
        The error message.
    status : Status
        How the solve ended, set as the error's ``status`` attribute.

    Returns
    -------
    SolverError
        The error, to be raised by the caller.
    """
    from ..errors import SolverError

    err = SolverError(message)
    err.status = status
    return err


@dataclass(frozen=True, eq=False)
class SolverResult:
    """Outcome of one solve of a :class:`~softmaps.program.Program`.

    Attributes
    ----------
    A : (N1, N2) float64
        Optimiser, source patches x target patches (automatic form: unnormalised with
        ``min A = 0``; fixed form: a probability matrix).
    objective : float
        Objective value attained by ``A`` in the form solved (the fast solver: its
        exactly feasible upper bound).
    status : Status
        How the solve ended.
    gap : float or None
        Certified relative optimality gap ``(upper - lower) / max(|upper|, |lower|)``, where
        the solver gives one (0 for a proven optimum, None when unknown).
    seconds : float
        Wall-clock time of the solve.
    iterations : int
        Iterations of the solver (ADMM steps, or simplex / interior-point iterations).
    solver : str
        Name of the solver that produced ``A`` (``"fast"``, ``"highs"``, ``"clarabel"``).
    info : dict
        Solver-specific extras (see each solver).
    edge_bounds : ((E1,), (E2,)) float64 or None
        Upper bounds of the GEMD of every source edge and every target edge of ``A`` (the
        fast solver's flows), which let :meth:`~softmaps.program.Program.energies` evaluate
        only the edges that can attain ``E_cont``; None where the solver gives none.
    """

    A: np.ndarray
    objective: float
    status: Status
    gap: float | None
    seconds: float
    iterations: int
    solver: str
    info: dict = field(default_factory=dict)
    edge_bounds: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def optimal(self) -> bool:
        """True when the solver certified the answer to its tolerance."""
        return self.status is Status.OPTIMAL
