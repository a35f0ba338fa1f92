"""Arguments shared by several subcommands."""
from __future__ import annotations

import argparse

from ..gemd import DEFAULT_GARBAGE_FACTOR
from ..program import DEFAULT_BETA
from ..softmap import DEFAULT_LAMBDA_SCALE, DEFAULT_PHI_MODE, PAPER_RECIPE
from ..solvers import SOLVERS


def add_preprocess_args(p: argparse.ArgumentParser, *, patches: bool = True) -> None:
    if patches:
        p.add_argument("-n", "--patches", type=int, default=None, metavar="N",
                       help="patches per surface (default: 80 with the fast solver, 30 with "
                            "the reference solvers)")
    p.add_argument("--seed", type=int, default=0, help="seed of the farthest-point sampling")
    p.add_argument("--eigs", type=int, default=100, help="Laplace-Beltrami eigenpairs (100)")
    p.add_argument("--descriptor", choices=("wks", "hks"), default=None,
                   help="point descriptor (default wks)")
    p.add_argument("--phi", dest="phi_mode", choices=("mean", "energy"), default=None,
                   help="descriptor distance: the paper's mean L1 difference (mean) or the "
                        f"energy distance (energy); default {DEFAULT_PHI_MODE}")
    p.add_argument("--keep-largest", action="store_true",
                   help="keep the largest connected component of a multi-component mesh")


def add_program_args(p: argparse.ArgumentParser, *, choose_lambda: bool = True) -> None:
    if choose_lambda:
        g = p.add_mutually_exclusive_group()
        g.add_argument("--lambda", dest="lam", type=float, default=None, metavar="L",
                       help="fixed continuity weight")
        g.add_argument("--auto", action="store_true",
                       help="lambda from lambda* of the automatic program (Appendix A): "
                            "--lambda-scale x lambda* (the default)")
        p.add_argument("--lambda-scale", type=float, default=None, metavar="S",
                       help=f"without --lambda: solve at S x lambda*, 0 < S <= 1 (default "
                            f"{DEFAULT_LAMBDA_SCALE:g}; 1 = the automatic program's map)")
        p.add_argument("--paper", action="store_true",
                       help="the paper's recipe: lambda = lambda*, Phi = mean L1 WKS "
                            "difference (--lambda-scale 1 --phi mean --descriptor wks)")
    p.add_argument("--beta", type=float, default=DEFAULT_BETA,
                   help=f"relative sharpness tie-breaker (default {DEFAULT_BETA:g})")
    p.add_argument("--garbage-factor", type=float, default=DEFAULT_GARBAGE_FACTOR,
                   help="garbage cost as a multiple of the longest patch edge (10)")
    p.add_argument("--solver", default="fast", metavar="NAME",
                   help=f"solver backend: {', '.join(SOLVERS)} (default fast; highs is the "
                        "exact reference)")
    p.add_argument("--time-limit", type=float, default=600.0, metavar="S",
                   help="solver time limit in seconds (600)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress display")


def recipe_args(args) -> dict:
    """``lambda_scale``, ``phi_mode`` and ``descriptor`` from the options (``--paper`` applied);
    an explicit option that contradicts ``--paper`` is a :class:`ParameterError`."""
    from ..errors import ParameterError

    out = dict(lambda_scale=getattr(args, "lambda_scale", None), phi_mode=args.phi_mode,
               descriptor=args.descriptor)
    if getattr(args, "lam", None) is not None and (out["lambda_scale"] is not None
                                                   or getattr(args, "paper", False)):
        raise ParameterError("--lambda fixes lambda; it cannot be combined with "
                             "--lambda-scale or --paper")
    if getattr(args, "paper", False):
        for k, v in PAPER_RECIPE.items():
            if out[k] is not None and out[k] != v:
                raise ParameterError(f"--paper uses {k.replace('_', '-')} {v}, not {out[k]}")
            out[k] = v
    out["lambda_scale"] = DEFAULT_LAMBDA_SCALE if out["lambda_scale"] is None else out["lambda_scale"]
    out["phi_mode"] = DEFAULT_PHI_MODE if out["phi_mode"] is None else out["phi_mode"]
    out["descriptor"] = "wks" if out["descriptor"] is None else out["descriptor"]
    return out
