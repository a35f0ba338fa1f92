"""The lambda sweep of Figure 4: E_phi and E_cont of the fixed-lambda optimum against lambda.

As lambda grows the optimal map trades descriptor energy for continuity until, at ``lambda*``
(found directly by the automatic program of Appendix A), it turns uniform: ``E_cont`` drops to
zero and ``E_phi`` jumps to ``mean(Phi)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._progress import Progress, ProgressLike
from .errors import ParameterError
from .program import Program
from .softmap import map_from_solution
from .solvers import solve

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

    def plot(self, path=None):
        """Draw Figure 4 with matplotlib; save to ``path`` if given. Returns the figure."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax1 = plt.subplots(figsize=(6, 3.6))
        ax1.plot(self.lambdas, self.E_phi, "o-", color="tab:blue", label=r"$E_\phi$")
        ax1.set_xlabel(r"$\lambda$")
        ax1.set_ylabel(r"$E_\phi$", color="tab:blue")
        ax2 = ax1.twinx()
        ax2.plot(self.lambdas, self.E_cont, "s-", color="tab:red", label=r"$E_{cont}$")
        ax2.set_ylabel(r"$E_{cont}$", color="tab:red")
        ax1.axvline(self.lambda_star, color="gray", ls="--", lw=1)
        ax1.text(self.lambda_star, ax1.get_ylim()[1], r" $\lambda^*$", va="top", color="gray")
        ax1.set_title("Energies of the optimal soft map against the continuity weight")
        fig.tight_layout()
        if path is not None:
            from ._io import atomic_path

            with atomic_path(path, suffix=f".{str(path).rsplit('.', 1)[-1]}") as tmp:
                fig.savefig(tmp, dpi=150, format=str(path).rsplit(".", 1)[-1])
        return fig


def lambda_sweep(
    program: Program,
    lambdas=None,
    *,
    fractions=DEFAULT_FRACTIONS,
    solver: str = "highs",
    time_limit: float = 600.0,
    progress: ProgressLike = False,
) -> LambdaSweep:
    """Solve the fixed-lambda program over a range of lambda (Figure 4).

    Parameters
    ----------
    program : Program
    lambdas : array_like, optional
        Values to solve at; default ``fractions * lambda*``.
    fractions : sequence of float
        Multiples of ``lambda*`` used when ``lambdas`` is None.
    solver : str
    """
    report = Progress(progress)
    report("automatic program for lambda*")
    auto = solve(program, None, solver=solver, time_limit=time_limit)
    _, lam_star, _ = map_from_solution(program, auto, None)
    if lambdas is None:
        lambdas = np.asarray(fractions, dtype=float) * lam_star
    lambdas = np.asarray(lambdas, dtype=float)
    if lambdas.ndim != 1 or len(lambdas) == 0 or (lambdas < 0).any() or not np.isfinite(lambdas).all():
        raise ParameterError("lambdas must be a non-empty list of finite values >= 0")
    out = np.zeros((len(lambdas), 3))
    for k, lam in enumerate(lambdas):
        report(f"lambda {lam:.4g} ({k + 1}/{len(lambdas)})")
        res = solve(program, float(lam), solver=solver, time_limit=time_limit)
        _, _, e = map_from_solution(program, res, float(lam))
        out[k] = e["E_phi"], e["E_cont"], e["E_s"]
    return LambdaSweep(lambdas=lambdas, E_phi=out[:, 0], E_cont=out[:, 1], E_s=out[:, 2],
                       lambda_star=float(lam_star), uniform_E_phi=float(program.phi.mean()))
