"""Benchmark of the soft-map solvers on real mesh pairs (run by hand, not a test).

Usage::

    python benchmarks/bench_solver.py                 # N = 20, 40, 80, 160; fast + reference
    python benchmarks/bench_solver.py --sizes 20 40 80 --no-reference
    python benchmarks/bench_solver.py --with-320      # add N = 320
    python benchmarks/bench_solver.py --sizes 40 80 --no-reference --fixed-scale 0.1
    SOFTMAPS_DATA=/path/to/data python benchmarks/bench_solver.py

Each solve runs in its own subprocess so that the peak resident memory (``ru_maxrss``) is that
solve's alone. The program is the automatic-lambda form with the default beta (1e-3), i.e. the
QP that the reference hands to Clarabel (HiGHS for beta = 0 with ``--beta 0``). OR-tools PDLP
(generic first-order, LP only) runs when ``ortools`` is installed and beta = 0.
``--reference-threads T`` gives Clarabel ``T`` threads (its default is every core).

``--fixed-scale S`` also times the default two-step path of ``soft_map`` (fast solver only): the
automatic program to a gap of 1e-2 for lambda*, then the fixed program at ``S * lambda*`` to
``--tol`` (rows ``fast auto 1e-2`` and ``fast fixed S x lambda*``).

``--option NAME=VALUE`` (repeatable) sets a fast-solver option (a field of
``softmaps.solvers.admm.Settings``, e.g. ``average_window=0``) for every fast row, to compare
settings run for run.

``--numpy`` adds the fast solver without its Numba kernels (``compiled=False``) as its own rows,
run in the same invocation for a side-by-side speed-up.

``--repeats R`` runs each fast solve R times in its process (the same iterations, checked):
the table's seconds are then the range of the R runs and the JSON's ``seconds`` the fastest
(the machine's load, not the solver, moves them on a shared machine).

Seconds are the solve's own: each child process first loads the compiled kernels by two
steps of each form (one-time costs of a process, about a second; reported in ``import_s`` of
``--json``).

Prints a markdown table: pair, N, variables (of the fast solver's split / of the sparse LP),
seconds, iterations, peak memory, certified relative gap, objective, and status, and writes it
with the command line to ``benchmarks/results/bench_solver.md`` (the rows also to
``bench_solver.json``), replacing the previous run's (``--out DIR`` for another folder).
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import pickle
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DATA = Path(os.environ.get("SOFTMAPS_DATA",
                           Path(__file__).resolve().parents[2] / "shared" / "data"))
RESULTS = Path(__file__).resolve().parent / "results"
PAIRS = {
    "FAUST 000-005": ("faust_r5k/meshes/tr_reg_000.off", "faust_r5k/meshes/tr_reg_005.off"),
    "TOSCA cat0-cat1": ("tosca_r5k/meshes/cat0.off", "tosca_r5k/meshes/cat1.off"),
}


def build(pair: str, n: int, beta: float, cache: Path) -> Path:
    import softmaps
    from softmaps.mesh import load_mesh

    out = cache / f"{pair.split()[0]}_{n}_{beta:g}.pkl"
    if not out.exists():
        a, b = PAIRS[pair]
        s = softmaps.preprocess(load_mesh(str(DATA / a)), n)
        t = softmaps.preprocess(load_mesh(str(DATA / b)), n)
        prog = softmaps.build_program(s, t, beta=beta)
        out.write_bytes(pickle.dumps(prog))
    return out


def run_one(path: str, solver: str, tol: float, time_limit: float) -> dict:
    """Solve one pickled program (in this process) and return a result row.

    ``solver = "fixed:S"``: the two-step path (automatic at 1e-2, fixed at ``S * lambda*``);
    the row holds the fixed solve and the automatic one under ``auto``.
    """
    import warnings

    prog = pickle.loads(Path(path).read_bytes())
    N1, N2 = prog.shape
    E1, E2 = prog.source.n_edges, prog.target.n_edges
    lp_vars = N1 * N2 + 2 * (2 * E1 * E2 + E1 * N2 + E2 * N1)
    # One-time costs of a process (imports, loading the compiled kernels) are kept out of
    # the solve time and reported on their own.
    t_imp = time.perf_counter()
    importlib.import_module("ot")   # the exact GEMDs
    from softmaps.solvers.admm import _kernels
    compiled = _kernels.available()
    threads = int(os.environ.get("SOFTMAPS_BENCH_THREADS", "1"))   # set by --threads
    repeats = int(os.environ.get("SOFTMAPS_BENCH_REPEATS", "1"))   # set by --repeats
    options = json.loads(os.environ.get("SOFTMAPS_BENCH_OPTIONS", "{}"))   # set by --option
    if solver in ("fast", "fast-numpy") or solver.startswith("fixed:"):
        # four steps of each form load every compiled kernel the timed solves will use (the
        # thread chooser runs two steps in each mode first)
        from softmaps.solvers.admm import Solver

        warm = Solver(prog, **{**options, "max_iter": 4, "n_threads": threads,
                               "compiled": compiled and solver != "fast-numpy"})
        warm.solve()
        warm.solve(1.0)
    import_s = time.perf_counter() - t_imp
    t0 = time.perf_counter()
    row = dict(solver=solver, N=N1, lp_vars=lp_vars, import_s=import_s, threads=threads)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if solver in ("fast", "fast-numpy"):
                from softmaps.solvers.admm import Solver

                use = compiled and solver == "fast"
                runs = []
                for _ in range(repeats):
                    t1 = time.perf_counter()
                    r = Solver(prog, tol=tol, time_limit=time_limit, compiled=use,
                               n_threads=threads, **options).solve()
                    runs.append((time.perf_counter() - t1, r.iterations))
                _same_iterations(runs)
                row["runs"] = [t for t, _ in runs]
                if solver == "fast":
                    row["solver"] = "fast (Numba kernels)" if use else "fast (NumPy)"
                row.update(vars=r.info["n_variables"], gap=r.gap, objective=r.objective,
                           status=r.status, iterations=r.iterations)
            elif solver.startswith("fixed:"):
                from softmaps.pipeline import map_from_solution
                from softmaps.solvers.admm import Solver

                fs = float(solver.split(":")[1])
                runs = []
                for _ in range(repeats):
                    # one set-up for both solves, as soft_map does
                    solver_obj = Solver(prog, tol=tol, time_limit=time_limit,
                                        n_threads=threads, **options)
                    a = solver_obj.solve(tol=1e-2)
                    _, lam_star, _ = map_from_solution(prog, a, None)
                    r = solver_obj.solve(fs * lam_star,
                                         time_limit=max(time_limit - a.seconds, 1.0))
                    runs.append((a.seconds, r.seconds, (a.iterations, r.iterations)))
                _same_iterations([(t, its) for t, _, its in runs])
                row.update(vars=r.info["n_variables"], gap=r.gap, objective=r.objective,
                           status=r.status, iterations=r.iterations,
                           seconds_fixed=min(t for _, t, _ in runs),
                           runs=[t for _, t, _ in runs],
                           solver=f"fast fixed {fs:g} x lambda*", lambda_star=lam_star,
                           auto=dict(iterations=a.iterations, gap=a.gap,
                                     seconds=min(t for t, _, _ in runs),
                                     runs=[t for t, _, _ in runs]))
            elif solver == "reference":
                from softmaps.solvers import solve

                ref_threads = os.environ.get("SOFTMAPS_BENCH_REF_THREADS", "")
                if ref_threads and prog.beta > 0:   # (set by --reference-threads)
                    r = solve(prog, None, solver="clarabel", time_limit=time_limit,
                              n_threads=int(ref_threads))
                    name = f"{r.solver}, {ref_threads} thread" + ("s" * (ref_threads != "1"))
                else:
                    r = solve(prog, None, solver="highs", time_limit=time_limit)
                    name = r.solver
                row.update(vars=lp_vars, gap=r.gap, objective=r.objective, status=r.status,
                           solver=f"reference ({name})", iterations=r.iterations)
            elif solver == "pdlp":
                row.update(run_pdlp(prog, tol, time_limit), vars=lp_vars)
    except Exception as exc:  # noqa: BLE001 - reported in the table
        row.update(status=f"failed: {type(exc).__name__}: {str(exc)[:60]}")
    row["seconds"] = min(row["runs"]) if "runs" in row else time.perf_counter() - t0
    row["peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return row


def _same_iterations(runs: list) -> None:
    """Repeats of a deterministic solve must take the same iterations."""
    if len({its for _, its in runs}) > 1:
        raise RuntimeError(f"repeated solves took different iterations: {runs}")


def _seconds(best: float, runs: list | None) -> str:
    """A table's seconds: the fastest run, and the range of several."""
    if not runs or len(runs) == 1:
        return f"{best:.1f}"
    return f"{min(runs):.2f}-{max(runs):.2f}"


def child_env(threads: int, options: dict, ref_threads: int | None = None,
              pythonpath: str | None = None, repeats: int = 1) -> dict:
    """The environment of a :func:`run_child` process (the settings :func:`run_one` reads)."""
    env = dict(os.environ, SOFTMAPS_BENCH_THREADS=str(threads),
               SOFTMAPS_BENCH_REPEATS=str(repeats),
               SOFTMAPS_BENCH_OPTIONS=json.dumps(options),
               SOFTMAPS_BENCH_REF_THREADS="" if ref_threads is None else str(ref_threads))
    if pythonpath is not None:
        env["PYTHONPATH"] = pythonpath
    return env


def json_child(argv: list, env: dict) -> tuple[dict | None, str]:
    """``python *argv`` in a fresh process: the JSON row of its last line of output (None if
    it crashed) and its stderr."""
    out = subprocess.run([sys.executable, *map(str, argv)], capture_output=True, text=True,
                         env=env)
    try:
        return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr
    except (IndexError, json.JSONDecodeError):
        return None, out.stderr


def run_child(path: Path, solver: str, tol: float, time_limit: float,
              env: dict) -> tuple[dict | None, str]:
    """:func:`run_one` in a fresh process: its row (None if it crashed) and its stderr."""
    return json_child([Path(__file__).resolve(), "--one", path, solver, tol, time_limit], env)


def run_pdlp(prog, tol: float, time_limit: float) -> dict:
    """OR-tools PDLP on the sparse LP (beta = 0 only)."""
    import numpy as np
    from ortools.pdlp import solve_log_pb2, solvers_pb2  # noqa: F401
    from ortools.pdlp.python import pdlp

    from softmaps.program import linear_form

    if prog.beta > 0:
        return dict(status="skipped (QP)")
    f = linear_form(prog, None)
    qp = pdlp.QuadraticProgram()
    qp.objective_vector = f.c
    qp.constraint_matrix = f.M.tocsc()
    qp.constraint_lower_bounds = f.row_lower
    qp.constraint_upper_bounds = f.row_upper
    qp.variable_lower_bounds = f.col_lower
    qp.variable_upper_bounds = f.col_upper
    params = solvers_pb2.PrimalDualHybridGradientParams()
    crit = params.termination_criteria
    crit.simple_optimality_criteria.eps_optimal_relative = tol
    crit.simple_optimality_criteria.eps_optimal_absolute = 0.0
    crit.time_sec_limit = time_limit
    res = pdlp.primal_dual_hybrid_gradient(qp, params)
    st = res.solve_log.termination_reason
    obj = float(np.dot(f.c, res.primal_solution))
    return dict(objective=obj, gap=None,
                status=solve_log_pb2.TerminationReason.Name(st),
                iterations=int(res.solve_log.iteration_count))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 40, 80, 160])
    ap.add_argument("--with-320", action="store_true", help="add N = 320")
    ap.add_argument("--pairs", nargs="+", default=list(PAIRS), choices=list(PAIRS))
    ap.add_argument("--beta", type=float, default=1e-3)
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--time-limit", type=float, default=600.0)
    ap.add_argument("--no-reference", action="store_true", help="skip HiGHS/Clarabel")
    ap.add_argument("--reference-max-n", type=int, default=40,
                    help="largest N given to the reference (it needs minutes at 40)")
    ap.add_argument("--reference-threads", type=int, default=None, metavar="T",
                    help="Clarabel's threads (beta > 0; default: Clarabel's own, every core)")
    ap.add_argument("--fixed-scale", type=float, default=None, metavar="S",
                    help="also time auto (tol 1e-2) + fixed at S x lambda* (fast solver)")
    ap.add_argument("--threads", type=int, default=1,
                    help="n_threads of the fast solver (default 1; 2 runs its two edge "
                         "blocks side by side)")
    ap.add_argument("--repeats", type=int, default=1, metavar="R",
                    help="run each fast solve R times in its process (same iterations); "
                         "seconds: the fastest, or the range of the R runs")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows here")
    ap.add_argument("--out", type=Path, default=RESULTS,
                    help="folder of bench_solver.md / .json (default: benchmarks/results)")
    ap.add_argument("--numpy", action="store_true",
                    help="also time the fast solver without the Numba kernels (side by side)")
    ap.add_argument("--option", action="append", default=[], metavar="NAME=VALUE",
                    help="a fast-solver option for every fast row (repeatable), e.g. "
                         "average_window=0")
    ap.add_argument("--one", nargs=4, metavar=("PATH", "SOLVER", "TOL", "TLIM"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(run_one(args.one[0], args.one[1], float(args.one[2]),
                                 float(args.one[3]))))
        return
    if not DATA.is_dir():
        sys.exit(f"data folder {DATA} not found (set SOFTMAPS_DATA)")
    sizes = sorted(set(args.sizes + ([320] if args.with_320 else [])))
    solvers = ["fast"] + (["fast-numpy"] if args.numpy else [])
    if args.fixed_scale is not None:
        solvers.append(f"fixed:{args.fixed_scale:g}")
    if not args.no_reference:
        solvers.append("reference")
    try:
        import ortools  # noqa: F401
        if args.beta == 0:
            solvers.append("pdlp")
    except ImportError:
        print("(ortools not installed: PDLP column skipped)", file=sys.stderr)
    options = {}
    for item in args.option:
        name, sep, value = item.partition("=")
        if not sep:
            sys.exit(f"--option wants NAME=VALUE, got {item!r}")
        try:
            options[name] = json.loads(value)
        except json.JSONDecodeError:
            options[name] = value      # a plain string, e.g. a backend name
    if args.repeats < 1:
        sys.exit("--repeats must be >= 1")
    cache = Path(tempfile.mkdtemp(prefix="softmaps_bench_"))
    env = child_env(args.threads, options, args.reference_threads, repeats=args.repeats)
    rows, lines = [], []

    def emit(line):
        print(line, flush=True)
        lines.append(line)

    emit("| pair | N | solver | variables | seconds | iterations | peak MB | gap | objective "
         "| status |")
    emit("|---|---|---|---|---|---|---|---|---|---|")
    try:
        _rows(args, sizes, solvers, cache, env, rows, emit)
    finally:
        shutil.rmtree(cache, ignore_errors=True)   # the built programs (100s of MB at 320)
    command = "python benchmarks/bench_solver.py " + " ".join(argv if argv is not None
                                                               else sys.argv[1:])
    text = (f"# bench_solver.py\n\n`{command.strip()}` ({os.cpu_count()} cores, one solve "
            "at a time)\n\n" + "\n".join(lines) + "\n")
    args.out.mkdir(parents=True, exist_ok=True)
    _write(args.out / "bench_solver.md", text)
    _write(args.out / "bench_solver.json", json.dumps(rows, indent=1))
    if args.json is not None:
        _write(args.json, json.dumps(rows, indent=1))


def _rows(args, sizes, solvers, cache: Path, env: dict, rows: list, emit) -> None:
    """Build each program into ``cache`` and run its solves, appending to ``rows``."""
    for pair in args.pairs:
        for n in sizes:
            path = build(pair, n, args.beta, cache)
            for solver in solvers:
                if solver in ("reference", "pdlp") and n > args.reference_max_n:
                    continue
                row, err = run_child(path, solver, args.tol, args.time_limit, env)
                if row is None:
                    row = dict(solver=solver, N=n, status="crashed: " + err[-80:])
                rows.append(row)
                if "auto" in row:
                    a = row["auto"]
                    emit(f"| {pair} | {n} | fast auto 1e-2 | - | "
                         f"{_seconds(a['seconds'], a.get('runs'))} | "
                         f"{a['iterations']} | - | {a['gap']:.1e} | - | lambda* = "
                         f"{row.get('lambda_star', float('nan')):.6g} |")
                gap = row.get("gap")
                gap_s = "-" if gap is None else f"{gap:.1e}"
                seconds = row.get("seconds_fixed", row.get("seconds", float("nan")))
                obj = row.get("objective")
                emit(f"| {pair} | {n} | {row.get('solver')} | {row.get('vars', '-')} | "
                     f"{_seconds(seconds, row.get('runs'))} | "
                     f"{row.get('iterations', '-')} | "
                     f"{row.get('peak_mb', float('nan')):.0f} | {gap_s} | "
                     f"{'-' if obj is None else f'{obj:.6g}'} | {row.get('status')} |")


def _write(path: Path, text: str) -> None:
    """Replace ``path`` atomically (a killed run leaves the previous file)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


if __name__ == "__main__":
    main()
