"""What single-precision eigenbasis transforms save in the fast solver's x-step.

For each pair and size: the x-step alone (``Iteration._solve_A`` on one iterate, one thread,
the best of five rounds) as a full double-precision step and as an incremental
single-precision one (``transforms="single"``, see ``docs/method.md``); then the automatic
program solved to ``--tol`` (or stopped after ``--max-iter`` iterations, a fixed amount of
work) with ``transforms="double"`` and ``"single"``, the two alternating in one process
``--repeats`` times after a warm-up (on a shared machine two runs minutes apart do not
compare). The table gives each solve's iterations, seconds, milliseconds per iteration,
gap and certified objective, and the median ratio single / double of the seconds per
iteration.

    python benchmarks/study_transforms.py [--sizes 80 160] [--pairs "FAUST 000-005" ...]
        [--threads 2] [--repeats 2] [--max-iter K] [--out benchmarks/results/study_transforms.md]

Iteration counts do not depend on the machine's load; the seconds do. Writes the table to
``--out`` and its rows beside it (``.json``), each replaced atomically. Needs the meshes of
``$SOFTMAPS_DATA`` (see ``bench_settings.py``); the programs are kept in ``--cache``.
"""
from __future__ import annotations

import argparse
import json
import shlex
import statistics
import sys
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_settings import add_study_arguments, program  # noqa: E402
from bench_solver import _write  # noqa: E402

TRANSFORMS = ("double", "single")


def x_step_ms(prog, transforms: str, calls: int) -> float:
    """Milliseconds of one x-step of the automatic form's first iterate (one thread)."""
    from softmaps.solvers.admm import Solver

    run = Solver(prog, n_threads=1, transforms=transforms).start(None)
    it, u = run.it_, run.u
    Y1, Y2, _, _ = it._edge_sums(u)
    it._solve_A(u, Y1, Y2)     # (a full step first: the next ones may be incremental)
    best = float("inf")
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(calls):
            it._solve_A(u, Y1, Y2)
        best = min(best, (time.perf_counter() - t) / calls)
    return 1e3 * best


def solve(prog, transforms: str, threads: int, tol: float, max_iter: int | None) -> dict:
    """One automatic-program solve; its counts and seconds."""
    from softmaps.solvers.admm import Solver

    options = {} if max_iter is None else {"max_iter": max_iter}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)    # (a max_iter stop warns)
        res = Solver(prog, n_threads=threads, transforms=transforms, tol=tol,
                     **options).solve(None)
    return dict(iterations=res.iterations, seconds=float(res.seconds),
                ms_per_iteration=1e3 * float(res.seconds) / res.iterations,
                gap=float(res.gap), objective=float(res.objective), status=str(res.status))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_study_arguments(ap, "study_transforms.md")
    ap.add_argument("--max-iter", type=int, default=None, metavar="K",
                    help="stop each solve after K iterations")
    args = ap.parse_args(argv)
    from softmaps.solvers.admm import Solver

    args.cache.mkdir(parents=True, exist_ok=True)
    rows, kernels = [], []
    for n in args.sizes:
        for pair in args.pairs:
            prog = program(pair, n, args.cache)
            calls = max(20, int(200 * (80 / n) ** 3))
            kernels.append(dict(pair=pair, n=n, **{t: x_step_ms(prog, t, calls)
                                                   for t in TRANSFORMS}))
            print(json.dumps(kernels[-1]), flush=True)
            for t in TRANSFORMS:   # warm-up: the kernels of both precisions
                Solver(prog, n_threads=args.threads, transforms=t, max_iter=60).solve(None)
            for rep in range(args.repeats):
                for t in (TRANSFORMS if rep % 2 == 0 else TRANSFORMS[::-1]):
                    row = dict(pair=pair, n=n, transforms=t, repeat=rep,
                               **solve(prog, t, args.threads, args.tol, args.max_iter))
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    cmd = "python benchmarks/study_transforms.py " + shlex.join(sys.argv[1:] if argv is None
                                                                else argv)
    stop = (f"to a gap of {args.tol:g}" if args.max_iter is None
            else f"stopped after {args.max_iter} iterations")
    lines = ["# study_transforms.py", "", f"`{cmd}`", "",
             "The x-step alone (one thread, milliseconds per call):", "",
             "| pair | N | full, double | incremental, single | single / double |",
             "|---|---|---|---|---|"]
    for k in kernels:
        lines.append(f"| {k['pair']} | {k['n']} | {k['double']:.3f} | {k['single']:.3f} | "
                     f"{k['single'] / k['double']:.2f} |")
    lines += ["", f"The automatic program {stop}, {args.threads} thread(s), the two "
              "alternating in one process:", "",
              "| pair | N | transforms | iterations | seconds | ms / iteration | gap | "
              "objective |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['pair']} | {r['n']} | {r['transforms']} | {r['iterations']} | "
                     f"{r['seconds']:.2f} | {r['ms_per_iteration']:.3f} | {r['gap']:.1e} | "
                     f"{r['objective']:.10g} |")
    lines.append("")
    for n in args.sizes:
        for pair in args.pairs:
            per = {t: [r["ms_per_iteration"] for r in rows
                       if (r["pair"], r["n"], r["transforms"]) == (pair, n, t)]
                   for t in TRANSFORMS}
            ratio = statistics.median(s / d for s, d in zip(per["single"], per["double"]))
            lines.append(f"- {pair}, {n} patches: single / double seconds per iteration, "
                         f"median {ratio:.3f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    _write(args.out, "\n".join(lines) + "\n")
    _write(args.out.with_suffix(".json"), json.dumps(dict(x_step=kernels, solves=rows),
                                                     indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
