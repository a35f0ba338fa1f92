"""Arguments shared by several subcommands."""
from __future__ import annotations

import argparse

from ..gemd import DEFAULT_GARBAGE_FACTOR
from ..program import DEFAULT_BETA
from ..solvers import SOLVERS


def add_preprocess_args(p: argparse.ArgumentParser, *, patches: bool = True) -> None:
    if patches:
        p.add_argument("-n", "--patches", type=int, default=None, metavar="N",
                       help="patches per surface (default: 80 with the fast solver, 30 with "
                            "the reference solvers)")
    p.add_argument("--seed", type=int, default=0, help="seed of the farthest-point sampling")
    p.add_argument("--eigs", type=int, default=100, help="Laplace-Beltrami eigenpairs (100)")
    p.add_argument("--descriptor", choices=("wks", "hks"), default="wks",
                   help="point descriptor (wks)")
    p.add_argument("--phi", dest="phi_mode", choices=("mean", "energy"), default="mean",
                   help="descriptor distance: the paper's mean L1 difference (mean) or the "
                        "energy distance (energy)")
    p.add_argument("--keep-largest", action="store_true",
                   help="keep the largest connected component of a multi-component mesh")


def add_program_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--lambda", dest="lam", type=float, default=None, metavar="L",
                   help="fixed continuity weight")
    g.add_argument("--auto", action="store_true",
                   help="choose lambda* automatically (Appendix A; the default)")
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
