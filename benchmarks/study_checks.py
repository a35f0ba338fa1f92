"""What the fast solver's bound checks cost, with and without the check schedule.

For each pair and size the automatic program (or, with ``--fixed S``, the fixed program at
``S`` times a ``lambda*`` solved to 1e-2) is solved to ``--tol`` with the package defaults
and with ``check_horizon=0`` (every check evaluates the bounds), the two alternating in one
process ``--repeats`` times (on a shared machine two runs minutes apart do not compare),
after a short warm-up solve that loads the compiled kernels. The table gives each solve's
iterations, seconds, the checks that evaluated the bounds and those that only sampled the
iterate, the seconds spent in checks and penalty rules (``info["check_seconds"]``), and the
certified objective.

    python benchmarks/study_checks.py [--sizes 80] [--pairs "FAUST 000-005" ...]
        [--fixed 0.2] [--threads 2] [--repeats 2] [--out benchmarks/results/study_checks.md]

Iteration and check counts do not depend on the machine's load; the seconds do. Writes the
table to ``--out`` and its rows beside it (``.json``), each replaced atomically. Needs the
meshes of ``$SOFTMAPS_DATA`` (see ``bench_settings.py``); the programs are kept in
``--cache``.
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_settings import add_study_arguments, program  # noqa: E402
from bench_solver import _write  # noqa: E402

VARIANTS = (("defaults", {}), ("check_horizon=0", {"check_horizon": 0}))


def solve(prog, options: dict, threads: int, tol: float, scale: float | None) -> dict:
    """One solve with ``options``; its counts and seconds."""
    from softmaps.pipeline import map_from_solution
    from softmaps.solvers.admm import Solver

    solver = Solver(prog, n_threads=threads, **options)
    lam = None
    if scale is not None:
        # lambda* as the default map finds it (its solve is not timed)
        _, lam_star, _ = map_from_solution(prog, solver.solve(None, tol=1e-2), None)
        lam = scale * lam_star
    res = solver.solve(lam, tol=tol)
    info = res.info
    return dict(iterations=res.iterations, seconds=float(res.seconds),
                evaluated=len(info["history"]), skipped=int(info["checks_skipped"]),
                check_seconds=float(info["check_seconds"]), gap=float(res.gap),
                objective=float(res.objective), status=str(res.status))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_study_arguments(ap, "study_checks.md")
    ap.add_argument("--fixed", type=float, default=None, metavar="S",
                    help="the fixed program at S x lambda* instead of the automatic one")
    args = ap.parse_args(argv)
    from softmaps.solvers.admm import Solver

    args.cache.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in args.sizes:
        for pair in args.pairs:
            prog = program(pair, n, args.cache)
            Solver(prog, n_threads=args.threads, max_iter=8).solve(None)   # warm-up
            for rep in range(args.repeats):
                order = VARIANTS if rep % 2 == 0 else VARIANTS[::-1]
                for name, options in order:
                    row = dict(pair=pair, n=n, variant=name, repeat=rep,
                               **solve(prog, options, args.threads, args.tol, args.fixed))
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    form = "automatic" if args.fixed is None else f"fixed {args.fixed:g} x lambda*"
    cmd = "python benchmarks/study_checks.py " + shlex.join(sys.argv[1:] if argv is None
                                                            else argv)
    lines = ["# study_checks.py", "", f"`{cmd}` ({form} program to {args.tol:g}, "
             f"{args.threads} thread(s), the variants alternating in one process)", "",
             "| pair | N | settings | iterations | seconds | checks evaluated / sampled only "
             "| check seconds | gap | objective |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['pair']} | {r['n']} | {r['variant']} | {r['iterations']} | "
                     f"{r['seconds']:.2f} | {r['evaluated']} / {r['skipped']} | "
                     f"{r['check_seconds']:.2f} | {r['gap']:.1e} | {r['objective']:.8g} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    _write(args.out, "\n".join(lines) + "\n")
    _write(args.out.with_suffix(".json"), json.dumps(rows, indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
