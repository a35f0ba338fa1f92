"""Throughput of ``compute_collection`` on the FAUST shapes (run by hand).

Reports pairs per minute and how the time divides between preprocessing and the pair tasks
(descriptor distances + solve + energies), for each patch count, on a fresh store each time::

    python benchmarks/bench_collection.py                      # 20 shapes, N = 40 and 80
    python benchmarks/bench_collection.py --shapes 5 -n 40     # a subset: 5 shapes, 20 pairs
    python benchmarks/bench_collection.py --solver highs -n 20 --shapes 5
    python benchmarks/bench_collection.py --shapes 4 -n 40 --refine 0 1   # unrefined, one round

The solver defaults to "fast" when it is available (``softmaps.solvers.SOLVERS``), else the
reference "highs" (practical only up to about 30 patches). Data: ``$SOFTMAPS_DATA`` or
the development data folder (``$SOFTMAPS_DATA``, with ``faust_r5k/meshes``), read in place.

Timings: ``wall`` is the whole run (cluster start included); ``pre`` and ``pair`` are the summed
task seconds on the workers; ``solve`` sums the solver's own time inside the pair tasks.

The numbers (with the command that produced them) replace
``benchmarks/results/bench_collection.json`` (``--out`` to write elsewhere).
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from table1 import RESULTS, write_results  # noqa: E402


def data_dir() -> Path | None:
    env = os.environ.get("SOFTMAPS_DATA")
    path = Path(env) if env else HERE.parents[1] / "shared" / "data"
    path = path / "faust_r5k" / "meshes"
    return path if path.is_dir() else None


def parse_args(argv):
    from softmaps.solvers import SOLVERS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=20, help="first K FAUST shapes (20)")
    ap.add_argument("--max-pairs", type=int, default=None,
                    help="stop after this many ordered pairs (default: all K(K-1))")
    ap.add_argument("-n", "--patches", type=int, nargs="+", default=[40, 80])
    ap.add_argument("--solver", default="fast" if "fast" in SOLVERS else "highs")
    ap.add_argument("--workers", type=int, default=None, help="local workers (one per CPU)")
    ap.add_argument("--scheduler", default=None, help="existing Dask scheduler instead")
    ap.add_argument("--n-eigs", "--eigs", dest="n_eigs", type=int, default=100)
    ap.add_argument("--time-limit", type=float, default=600.0)
    ap.add_argument("--refine", type=int, nargs="+", default=[None], metavar="K",
                    help="refinement rounds of the maps, one run per value (default: the "
                         "package's)")
    ap.add_argument("--store", default=None,
                    help="store folder prefix (default: a temporary folder, removed)")
    ap.add_argument("--out", default=RESULTS / "bench_collection.json",
                    help="result file (default benchmarks/results/bench_collection.json)")
    return ap.parse_args(argv)


def run_one(files, pairs, N: int, store: Path, args, refine=None) -> dict:
    """One collection on a fresh store; its row of the table."""
    from softmaps.collection import compute_collection, load_collection_maps
    from softmaps.params import MapParams

    t = time.perf_counter()
    params = MapParams(n_patches=N, solver=args.solver, n_eigs=args.n_eigs,
                       time_limit=args.time_limit, refine=refine)
    res = compute_collection(files, store, params=params, pairs=pairs, n_workers=args.workers,
                             scheduler=args.scheduler, progress=True)
    wall = time.perf_counter() - t
    maps = load_collection_maps(store)[0]
    solve = sum(float(m.timings.get("solve", 0.0)) for m in maps.values())
    n = len(res.computed)
    work = wall - res.timings["startup"]
    rounds = sorted({int(m.metadata["params"].get("refine") or 0)
                     for m in maps.values()})
    return dict(N=N, refine=rounds, shapes=len(files), pairs=n, wall_s=wall,
                startup_s=res.timings["startup"],
                pairs_per_min=n / wall * 60 if wall > 0 else float("nan"),
                pairs_per_min_after_startup=n / work * 60 if work > 0 else float("nan"),
                preprocess_task_s=res.timings["preprocess"], pair_task_s=res.timings["solve"],
                solve_s=solve, solver=args.solver, cluster=res.cluster,
                status=dict(Counter(m.status for m in maps.values())),
                failed=len(res.failed_pairs) + len(res.failed_shapes))


def describe(row: dict) -> str:
    """The paragraph printed after each run."""
    n, total = row["pairs"], row["preprocess_task_s"] + row["pair_task_s"]
    share = (lambda x: 100 * x / max(total, 1e-9))
    return (f"\nN = {row['N']}, refine {row.get('refine')}: {n} pairs in {row['wall_s']:.1f} s = "
            f"{row['pairs_per_min']:.1f} pairs/min ({row['pairs_per_min_after_startup']:.1f} "
            f"after the {row['startup_s']:.1f} s cluster start)\n  task time: preprocessing "
            f"{row['preprocess_task_s']:.1f} s ({share(row['preprocess_task_s']):.0f} %), pairs "
            f"{row['pair_task_s']:.1f} s ({share(row['pair_task_s']):.0f} %; solver alone "
            f"{row['solve_s']:.1f} s); per pair {row['pair_task_s'] / max(n, 1):.2f} s, per "
            f"shape {row['preprocess_task_s'] / row['shapes']:.2f} s; status {row['status']}\n")


def table(rows: list) -> str:
    lines = ["| N | refine | shapes | pairs | wall s | pairs/min | pre s | pair s | solve s |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['N']} | {','.join(map(str, r.get('refine', [])))} | {r['shapes']} | "
              f"{r['pairs']} | {r['wall_s']:.1f} | "
              f"{r['pairs_per_min']:.1f} | {r['preprocess_task_s']:.1f} | "
              f"{r['pair_task_s']:.1f} | {r['solve_s']:.1f} |" for r in rows]
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = Path(args.out)
    if out.suffix != ".json":
        print(f"--out must end in .json, got {out}", file=sys.stderr)
        return 2
    meshes = data_dir()
    if meshes is None:
        print("FAUST data not found (set SOFTMAPS_DATA to the folder holding faust_r5k/); skipped")
        return 0
    files = sorted(meshes.glob("*.off"))[: args.shapes]
    names = [f.stem for f in files]
    pairs = [(s, t) for s in names for t in names if s != t][: args.max_pairs]
    print(f"{len(files)} shapes, {len(pairs)} ordered pairs, solver {args.solver}, "
          + (f"{args.workers or os.cpu_count()} local workers" if args.scheduler is None
             else f"scheduler {args.scheduler}"), flush=True)
    tmp = tempfile.mkdtemp(prefix="bench-collection-") if args.store is None else None
    rows = []
    try:
        for N in args.patches:
            for refine in args.refine:
                store = Path(args.store or tmp) / f"N{N}-refine{refine}"
                if store.exists() and args.store is None:
                    shutil.rmtree(store)
                rows.append(run_one(files, pairs, N, store, args, refine))
                print(describe(rows[-1]), flush=True)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    text = table(rows)
    print(text)
    command = "python benchmarks/bench_collection.py " + " ".join(sys.argv[1:] if argv is None
                                                                  else argv)
    numbers = dict(command=command.strip(), n_eigs=args.n_eigs, time_limit=args.time_limit,
                   cpus=os.cpu_count(), rows=rows)
    for path in write_results(out, numbers):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
