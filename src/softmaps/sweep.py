"""The lambda sweep of Figure 4: E_phi and E_cont of the fixed-lambda optimum against lambda.

As lambda grows the optimal map trades descriptor energy for continuity until, at ``lambda*``
(found directly by the automatic program of Appendix A), it turns uniform: ``E_cont`` drops to
zero and ``E_phi`` jumps to ``mean(Phi)``.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ._progress import Progress, ProgressLike
from .errors import ParameterError
from .params import DEFAULT_SOLVER, DEFAULT_TIME_LIMIT
from .pipeline import map_from_solution
from .program import Program
from .solvers import SOLVERS, make_solver
from .validate import check_choice, check_time_limit

DEFAULT_FRACTIONS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99, 1.01, 1.05,
                     1.2, 1.5)


@dataclass(frozen=True, eq=False)
class LambdaSweep:
    """Energies of the fixed-lambda optimum at each lambda.

    Attributes
    ----------
    lambdas : (k,) float64
    E_phi, E_cont, E_s : (k,) float64
        Descriptor energy, continuity (exact max GEMD) and sharpness ``||A||^2`` of each optimum.
    lambda_star : float
        Threshold of the automatic program.
    uniform_E_phi : float
        ``mean(Phi)``, the descriptor energy of the uniform map.
    """

    lambdas: np.ndarray
    E_phi: np.ndarray
    E_cont: np.ndarray
    E_s: np.ndarray
    lambda_star: float
    uniform_E_phi: float

    def plot(self, path):
        """Draw Figure 4 (see :func:`softmaps.viz.figures.plot_lambda_sweep`).

        Parameters
        ----------
        path : path-like
            Output figure, ``.png``, ``.svg`` or ``.pdf``.

        Returns
        -------
        Path
        """
        from .viz.figures import plot_lambda_sweep

        return plot_lambda_sweep(self.lambdas, self.E_phi, self.E_cont, self.lambda_star, path)


def lambda_sweep(
    program: Program,
    lambdas=None,
    *,
    fractions=DEFAULT_FRACTIONS,
    solver: str = DEFAULT_SOLVER,
    time_limit: float = DEFAULT_TIME_LIMIT,
    progress: ProgressLike = False,
) -> LambdaSweep:
    """Solve the fixed-lambda program over a range of lambda (Figure 4).

    Parameters
    ----------
    program : Program
        The soft-map program, ``Phi`` ``(N1, N2)``.
    lambdas : (k,) array_like, optional
        Values to solve at, finite and ``>= 0``; default ``fractions * lambda*``.
    fractions : sequence of float
        Multiples of ``lambda*`` used when ``lambdas`` is None.
    solver : {"fast", "highs", "clarabel"}
        Solver of every solve.
    time_limit : float
        Time limit of each solve in seconds, ``> 0``.
    progress : bool or callable
        Report each solve on stderr (True) or to a callable taking a message.

    Returns
    -------
    LambdaSweep

    Raises
    ------
    ParameterError
        Unknown solver, a bad time limit, or ``lambdas`` not finite and ``>= 0``.

    Warns
    -----
    RuntimeWarning
        Once, when some solves stopped before their tolerance (time or iteration limit).
    """
    check_choice("solver", solver, SOLVERS)
    time_limit = check_time_limit(time_limit)
    report = Progress(progress)
    # one solver object for every solve: the fast solver's set-up is done once
    engine = make_solver(program, solver, time_limit=time_limit)
    report("automatic program for lambda*")
    auto = engine.solve(None)
    stops = [] if auto.status == "optimal" else [f"{auto.status} on the automatic program"]
    _, lam_star, _ = map_from_solution(program, auto, None)
    if lambdas is None:
        lambdas = np.asarray(fractions, dtype=float) * lam_star
    lambdas = np.asarray(lambdas, dtype=float)
    if (lambdas.ndim != 1 or len(lambdas) == 0 or (lambdas < 0).any()
            or not np.isfinite(lambdas).all()):
        raise ParameterError("lambdas must be a non-empty list of finite values >= 0")
    out = np.zeros((len(lambdas), 3))
    for k, lam in enumerate(lambdas):
        report(f"lambda {lam:.4g} ({k + 1}/{len(lambdas)})")
        res = engine.solve(float(lam))
        if res.status != "optimal":
            stops.append(f"{res.status} at lambda {lam:.4g}")
        _, _, e = map_from_solution(program, res, float(lam))
        out[k] = e.E_phi, e.E_cont, e.E_s
    if stops:
        warnings.warn("sweep solves stopped short: " + ", ".join(stops), RuntimeWarning,
                      stacklevel=2)
    return LambdaSweep(lambdas=lambdas, E_phi=out[:, 0], E_cont=out[:, 1], E_s=out[:, 2],
                       lambda_star=float(lam_star), uniform_E_phi=float(program.phi.mean()))
