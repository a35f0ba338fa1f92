"""Throughput of ``compute_collection`` on the FAUST shapes (run by hand).

Reports pairs per minute and how the time divides between preprocessing and the pair tasks
(descriptor distances + solve + energies), for each patch count, on a fresh store each time::

    python benchmarks/bench_collection.py                      # 20 shapes, N = 40 and 80
    python benchmarks/bench_collection.py --shapes 5 -n 40     # a subset: 5 shapes, 20 pairs
    python benchmarks/bench_collection.py --solver highs -n 20 --shapes 5

The solver defaults to "fast" when it is available (``softmaps.solvers.SOLVERS``), else the
reference "highs" (practical only up to about 30 patches). Data: ``$SOFTMAPS_DATA`` or
``../shared/data`` beside the checkout (``faust_r5k/meshes``), read in place.

Timings: ``wall`` is the whole run (cluster start included); ``pre`` and ``pair`` are the summed
task seconds on the workers; ``solve`` sums the solver's own time inside the pair tasks.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path


REPO = Path(__file__).resolve().parents[1]


def data_dir() -> Path | None:
    env = os.environ.get("SOFTMAPS_DATA")
    path = Path(env) if env else REPO.parent / "shared" / "data"
    path = path / "faust_r5k" / "meshes"
    return path if path.is_dir() else None


def main(argv=None) -> int:
    from softmaps.collection import compute_collection
    from softmaps.solvers import SOLVERS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=20, help="first K FAUST shapes (20)")
    ap.add_argument("--max-pairs", type=int, default=None,
                    help="stop after this many ordered pairs (default: all K(K-1))")
    ap.add_argument("-n", "--patches", type=int, nargs="+", default=[40, 80])
    ap.add_argument("--solver", default="fast" if "fast" in SOLVERS else "highs")
    ap.add_argument("--workers", type=int, default=None, help="local workers (one per CPU)")
    ap.add_argument("--scheduler", default=None, help="existing Dask scheduler instead")
    ap.add_argument("--eigs", type=int, default=100)
    ap.add_argument("--time-limit", type=float, default=600.0)
    ap.add_argument("--store", default=None,
                    help="store folder prefix (default: a temporary folder, removed)")
    ap.add_argument("--json", default=None, help="also write the results as JSON here")
    args = ap.parse_args(argv)

    meshes = data_dir()
    if meshes is None:
        print("FAUST data not found ($SOFTMAPS_DATA or ../shared/data/faust_r5k); skipped")
        return 0
    files = sorted(meshes.glob("*.off"))[: args.shapes]
    names = [f.stem for f in files]
    pairs = [(s, t) for s in names for t in names if s != t][: args.max_pairs]
    tmp = None
    if args.store is None:
        tmp = tempfile.mkdtemp(prefix="bench-collection-")
    print(f"{len(files)} shapes, {len(pairs)} ordered pairs, solver {args.solver}, "
          f"{args.workers or os.cpu_count()} local workers" if args.scheduler is None else
          f"scheduler {args.scheduler}", flush=True)
    results = []
    try:
        for N in args.patches:
            store = Path(args.store or tmp) / f"N{N}"
            if store.exists() and args.store is None:
                shutil.rmtree(store)
            t = time.perf_counter()
            res = compute_collection(files, store, N, pairs=pairs, solver=args.solver,
                                     n_eigs=args.eigs, n_workers=args.workers,
                                     scheduler=args.scheduler, time_limit=args.time_limit,
                                     progress=True)
            wall = time.perf_counter() - t
            from softmaps.collection import load_collection_maps

            maps = load_collection_maps(store)[0]
            solve = sum(float(m.timings.get("solve", 0.0)) for m in maps.values())
            status = {}
            for m in maps.values():
                status[m.status] = status.get(m.status, 0) + 1
            n = len(res.computed)
            work = wall - res.timings["startup"]
            row = dict(N=N, shapes=len(files), pairs=n, wall_s=wall,
                       startup_s=res.timings["startup"],
                       pairs_per_min=n / wall * 60 if wall > 0 else float("nan"),
                       pairs_per_min_after_startup=n / work * 60 if work > 0 else float("nan"),
                       preprocess_task_s=res.timings["preprocess"],
                       pair_task_s=res.timings["solve"], solve_s=solve,
                       solver=args.solver, status=status,
                       failed=len(res.failed_pairs) + len(res.failed_shapes))
            results.append(row)
            total = row["preprocess_task_s"] + row["pair_task_s"]
            print(f"\nN = {N}: {n} pairs in {wall:.1f} s = {row['pairs_per_min']:.1f} pairs/min "
                  f"({row['pairs_per_min_after_startup']:.1f} after the {row['startup_s']:.1f} s "
                  f"cluster start)\n  task time: preprocessing {row['preprocess_task_s']:.1f} s "
                  f"({100 * row['preprocess_task_s'] / max(total, 1e-9):.0f} %), pairs "
                  f"{row['pair_task_s']:.1f} s ({100 * row['pair_task_s'] / max(total, 1e-9):.0f}"
                  f" %; solver alone {solve:.1f} s); per pair {row['pair_task_s'] / max(n, 1):.2f}"
                  f" s, per shape {row['preprocess_task_s'] / len(files):.2f} s; status "
                  f"{status}\n", flush=True)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    print(f"{'N':>4} {'shapes':>6} {'pairs':>5} {'wall s':>8} {'pairs/min':>9} "
          f"{'pre s':>7} {'pair s':>8} {'solve s':>8}")
    for r in results:
        print(f"{r['N']:>4} {r['shapes']:>6} {r['pairs']:>5} {r['wall_s']:>8.1f} "
              f"{r['pairs_per_min']:>9.1f} {r['preprocess_task_s']:>7.1f} "
              f"{r['pair_task_s']:>8.1f} {r['solve_s']:>8.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
