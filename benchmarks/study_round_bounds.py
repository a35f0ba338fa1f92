"""Which bound stops the default map's last solve, and what the upper bound's excess is made of.

The package's default map ends with the fixed program of its refinement round, solved to a
gap of 1e-4; it takes most of the map's iterations. For each pair and size this study runs
``soft_map`` with the defaults, keeps that last program and its lambda (by wrapping the
pipeline's solve step, ``softmaps.pipeline._solve``: the round's program is not public),
solves it to ``--ref-tol`` (default 2e-6) for the optimum ``OPT`` (the middle of that solve's
bounds) and ``y*`` (the largest exact edge GEMD of its map), then

- solves it as the map does (the defaults) and reports how far each best bound was from
  ``OPT`` when it stopped, at which check each came within ``tol / 2`` of it, and at which
  the lower bound came within ``tol`` (where an upper bound at ``OPT`` would have stopped
  the solve);
- for each ``--at K``, stops a solve after ``K`` iterations and splits the excess of its last
  x-iterate (projected on the simplex, every edge GEMD exact) over ``OPT`` into the smooth
  part (``<Phi, P> + beta ||P||^2`` over the optimum's) and ``lam (y_max - y*)``, with the
  number of edges whose GEMD exceeds ``y*`` and the largest, 10th and 50th largest edge
  GEMD over ``y*``. The best bounds of that solve are given beside it.

    python benchmarks/study_round_bounds.py [--sizes 80] [--pairs "FAUST 000-005" ...]
        [--at 400 600 ...] [--ref-tol 2e-6] [--out benchmarks/results/study_round_bounds.md]

Every solve runs on one thread; iteration counts and bounds do not depend on the machine's
load. Writes the tables to ``--out`` and the rows beside it (``.json``), atomically. Needs
the meshes of ``$SOFTMAPS_DATA`` (see ``bench_settings.py``).
"""
from __future__ import annotations

import argparse
import pickle
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_settings import CACHE, DATA, PAIRS, RESULTS  # noqa: E402
from study_bounds import cell, first_within, write_report  # noqa: E402


def last_program(pair: str, n: int, cache: Path):
    """The default map's last program (its refinement round's) and that solve's lambda."""
    import softmaps
    import softmaps.pipeline as pipeline
    from softmaps.mesh import load_mesh

    path = cache / f"round_{pair.replace(' ', '_')}_{n}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    a, b = PAIRS[pair]
    s = softmaps.preprocess(load_mesh(str(DATA / a)), n)
    t = softmaps.preprocess(load_mesh(str(DATA / b)), n)
    seen = []
    solve = pipeline._solve

    def keep(program, params, report, fixed_tol=None):
        sol = solve(program, params, report, fixed_tol)
        seen.append((program, float(sol.lam)))
        return sol

    pipeline._solve = keep
    try:
        softmaps.soft_map(s, t)
    finally:
        pipeline._solve = solve
    path.write_bytes(pickle.dumps(seen[-1]))
    return seen[-1]


def excess_at(solver, lam: float, k: int, opt: float, smooth_opt: float,
              y_opt: float) -> dict:
    """The split of the excess of the ``k``-th x-iterate's projected map over ``OPT``
    (``solver``: a solver of the program, for its exact GEMDs and ``Phi``)."""
    from softmaps.solvers.admm import Solver
    from softmaps.solvers.admm.projections import proj_simplex

    prog = solver.program
    res = Solver(prog, n_threads=1, max_iter=k, tol=1e-12).solve(lam)
    P = proj_simplex(res.info["last_x"]["A"])
    g = np.concatenate(solver.exact_max.edges(P))
    smooth = float(np.sum(solver.phi * P)) + prog.beta_fixed * float(np.sum(P * P))
    top = np.sort(g)[::-1]
    scale = abs(opt)
    return dict(K=k, best_upper=(float(res.objective) - opt) / scale,
                best_lower=(opt - float(res.info["lower"])) / scale,
                iterate=(smooth + lam * float(top[0]) - opt) / scale,
                smooth=(smooth - smooth_opt) / scale,
                continuity=lam * (float(top[0]) - y_opt) / scale,
                over=int(np.sum(g > y_opt)), edges=int(g.size),
                top1=float(top[0]) / y_opt, top10=float(top[min(9, g.size - 1)]) / y_opt,
                top50=float(top[min(49, g.size - 1)]) / y_opt)


def main(argv=None) -> int:
    from softmaps.solvers.admm import Solver

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[80])
    ap.add_argument("--pairs", nargs="+", choices=sorted(PAIRS),
                    default=["FAUST 000-005", "TOSCA cat0-cat1"])
    ap.add_argument("--at", type=int, nargs="*", default=[400, 600, 800])
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--ref-tol", type=float, default=2e-6)
    ap.add_argument("--ref-max-iter", type=int, default=100000)
    ap.add_argument("--out", type=Path, default=RESULTS / "study_round_bounds.md")
    ap.add_argument("--cache", type=Path, default=None,
                    help="folder of the kept programs (default: in the temporary folder; delete "
                         "it after a change of the package: the round's program follows the map)")
    args = ap.parse_args(argv)
    cache = args.cache or CACHE
    cache.mkdir(parents=True, exist_ok=True)
    stops = ["| pair | N | iterations | gap | upper - OPT | OPT - lower | upper within tol/2 at "
             "| lower within tol/2 at | lower within tol at | ref gap | ref iterations |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    splits = ["| pair | N | K | OPT - best lower | best upper - OPT | iterate - OPT | smooth part "
              "| lam (y_max - y*) | edges over y* | y_max / y* | 10th / y* | 50th / y* |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    rows = []
    for n in args.sizes:
        for pair in args.pairs:
            prog, lam = last_program(pair, n, cache)
            solver = Solver(prog, n_threads=1)
            ref = Solver(prog, n_threads=1, max_iter=args.ref_max_iter).solve(lam,
                                                                              tol=args.ref_tol)
            opt = 0.5 * (float(ref.info["upper"]) + float(ref.info["lower"]))
            y_opt = float(max(g.max() for g in solver.exact_max.edges(ref.A)))
            smooth_opt = float(ref.objective) - lam * y_opt
            res = solver.solve(lam, tol=args.tol)
            up_at, lo_at = first_within(res.info["history"], opt, args.tol)
            lo_tol = first_within(res.info["history"], opt, 2 * args.tol)[1]
            scale = abs(opt)
            stop = dict(pair=pair, N=n, iterations=res.iterations, gap=float(res.gap),
                        upper_lag=(float(res.info["upper"]) - opt) / scale,
                        lower_lag=(opt - float(res.info["lower"])) / scale,
                        upper_within=up_at, lower_within=lo_at, lower_within_tol=lo_tol,
                        ref_gap=float(ref.gap), ref_iterations=ref.iterations, lam=lam)
            rows.append(stop)
            stops.append(f"| {pair} | {n} | {res.iterations} | {res.gap:.1e} "
                         f"| {stop['upper_lag']:.1e} | {stop['lower_lag']:.1e} "
                         f"| {cell(up_at)} | {cell(lo_at)} | {cell(lo_tol)} "
                         f"| {ref.gap:.1e} | {ref.iterations} |")
            print(stops[-1], flush=True)
            for k in args.at:
                r = excess_at(solver, lam, k, opt, smooth_opt, y_opt)
                r.update(pair=pair, N=n)
                rows.append(r)
                splits.append(f"| {pair} | {n} | {k} | {r['best_lower']:.2e} "
                              f"| {r['best_upper']:.2e} | {r['iterate']:.2e} "
                              f"| {r['smooth']:.2e} | {r['continuity']:.2e} "
                              f"| {r['over']} of {r['edges']} | {r['top1']:.5f} "
                              f"| {r['top10']:.5f} | {r['top50']:.5f} |")
                print(splits[-1], flush=True)
    write_report("study_round_bounds.py", argv, "one thread; OPT is the middle of the reference "
                 "bracket; lags relative to |OPT|", "\n".join(stops) + "\n\n" + "\n".join(splits),
                 rows, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
