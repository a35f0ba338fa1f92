"""``softmaps sweep SOURCE TARGET``: the lambda sweep of Figure 4, as a table and a plot."""
from __future__ import annotations

import argparse

from ._common import add_preprocess_args, add_program_args, check_distinct_paths, map_params


def add_parser(sub) -> None:
    """Register the ``sweep`` subcommand.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of the ``softmaps`` parser.
    """
    p = sub.add_parser("sweep", help="energies against lambda (paper Figure 4)",
                       description="Solve the fixed-lambda program at multiples of lambda* and "
                                   "print E_phi and E_cont; optionally plot them.")
    p.add_argument("source")
    p.add_argument("target")
    p.add_argument("--png", default=None, help="write the plot to this file (.png/.svg/.pdf)")
    p.add_argument("--csv", default=None, help="write the table to this CSV file")
    add_preprocess_args(p)
    add_program_args(p, choose_lambda=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Solve the sweep, print its table, and write the CSV and plot asked for.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    int
        Exit code: 0.
    """
    import numpy as np

    from .._io import atomic_path, check_writable
    from ..pipeline import build_program
    from ..preprocess import preprocess
    from ..sweep import lambda_sweep

    check_distinct_paths({"--png": args.png, "--csv": args.csv},
                         {"SOURCE": args.source, "TARGET": args.target})
    params = map_params(args)
    for path in (args.png, args.csv):
        if path:
            check_writable(path)
    shapes = [preprocess(m, params.resolved_patches(), **params.preprocess_options())
              for m in (args.source, args.target)]
    prog = build_program(*shapes, beta=params.beta, garbage_factor=params.garbage_factor,
                         phi_mode=params.phi_mode)
    sw = lambda_sweep(prog, solver=params.solver, time_limit=params.time_limit,
                      progress=not args.quiet)
    print(f"lambda* = {sw.lambda_star:.6g}   mean(Phi) = {sw.uniform_E_phi:.6g}")
    print(f"{'lambda':>12} {'lambda/l*':>9} {'E_phi':>12} {'E_cont':>12} {'sharpness':>10}")
    N = prog.shape[0] * prog.shape[1]
    for lam, ep, ec, es in zip(sw.lambdas, sw.E_phi, sw.E_cont, sw.E_s):
        print(f"{lam:12.6g} {lam / sw.lambda_star:9.3f} {ep:12.6g} {ec:12.6g} {es * N:10.3f}")
    if args.csv:
        with atomic_path(args.csv) as tmp:
            np.savetxt(tmp, np.column_stack([sw.lambdas, sw.E_phi, sw.E_cont, sw.E_s]),
                       delimiter=",", header="lambda,E_phi,E_cont,E_s", comments="")
        print(f"wrote {args.csv}")
    if args.png:
        sw.plot(args.png)
        print(f"wrote {args.png}")
    return 0
