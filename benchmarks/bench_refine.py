"""Cost of the default refinement round (run by hand; not a test).

For FAUST tr_reg_000 -> tr_reg_005 and TOSCA cat0 -> cat1 at N patches, preprocessed once,
interleaved over repeats: ``soft_map(refine=0)`` (the unrefined map) and ``soft_map()`` (the
package default, one spectral round where the map allows it). Per run: wall time, the map's
own ``timings`` (``solve``: every solve of the map, the round's included; ``refine``: the
round, its solves included), the rounds run and the ADMM iterations of each solve (from
``metadata["solves"]``, which do not depend on the machine). Writes the table to ``--out`` (default
``benchmarks/results/bench_refine.md``) and the numbers beside it (``.json``), each replaced
atomically.

    python benchmarks/bench_refine.py [--data DIR] [-n 80] [--repeats 2] [--threads 1] [--out FILE.md]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import softmaps  # noqa: E402
from table1 import RESULTS, write_results  # noqa: E402

PAIRS = [("FAUST 000-005", "faust_r5k", "tr_reg_000", "tr_reg_005"),
         ("TOSCA cat0-cat1", "tosca_r5k", "cat0", "cat1")]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.environ.get("SOFTMAPS_DATA",
                                                     HERE.parents[1] / "shared" / "data"),
                    help="folder with faust_r5k/ and tosca_r5k/ (default: $SOFTMAPS_DATA)")
    ap.add_argument("-n", "--patches", type=int, default=80)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1,
                    help="soft_map's n_threads (default 1, its own default; the command "
                         "line's is the machine's cores)")
    ap.add_argument("--out", default=RESULTS / "bench_refine.md",
                    help="markdown table (default benchmarks/results/bench_refine.md); the "
                         "numbers go to the same name with .json")
    args = ap.parse_args()
    root = Path(args.data)
    if not (root / "faust_r5k").is_dir():
        print(f"no data under {root}; set --data or SOFTMAPS_DATA", file=sys.stderr)
        return 1
    rows = []
    for name, folder, a, b in PAIRS:
        S, T = (softmaps.preprocess(root / folder / "meshes" / f"{m}.off", args.patches)
                for m in (a, b))
        for rep in range(args.repeats):
            for label, refine in (("unrefined (refine=0)", 0), ("default", None)):
                t = time.perf_counter()
                m = softmaps.soft_map(S, T, refine=refine, progress=False,
                                      n_threads=args.threads)
                wall = time.perf_counter() - t
                rows.append(dict(pair=name, map=label, repeat=rep, n=args.patches,
                                 threads=args.threads,
                                 seconds=wall, solve=m.timings.get("solve", 0.0),
                                 refine_seconds=m.timings.get("refine", 0.0),
                                 rounds=m.metadata["params"].get("refine", 0),
                                 iterations=[int(x["iterations"])
                                             for x in m.metadata["solves"]]))
                print(f"{name:16s} {label:22s} {wall:6.1f} s  solve {rows[-1]['solve']:.1f} s  "
                      f"round {rows[-1]['refine_seconds']:.1f} s  rounds {rows[-1]['rounds']}",
                      flush=True)
    lines = [f"N = {args.patches} patches, preprocessed shapes, `soft_map` wall time per run "
             f"({args.repeats} runs, interleaved; n_threads={args.threads})", "",
             "| pair | map | rounds | wall seconds | all solves | the round (its solves included) "
             "| iterations of the solves |",
             "|---|---|---|---|---|---|---|"]
    for name, *_ in PAIRS:
        for label in ("unrefined (refine=0)", "default"):
            sel = [r for r in rows if r["pair"] == name and r["map"] == label]
            fmt = lambda key: ", ".join(f"{r[key]:.1f}" for r in sel)  # noqa: E731
            its = " + ".join(str(i) for i in sel[0]["iterations"])
            lines.append(f"| {name} | {label} | {sel[0]['rounds']} | {fmt('seconds')} | "
                         f"{fmt('solve')} | {fmt('refine_seconds') if sel[0]['rounds'] else '-'} "
                         f"| {its} = {sum(sel[0]['iterations'])} |")
    text = "\n".join(lines) + "\n"
    print("\n" + text)
    for path in write_results(Path(args.out).with_suffix(""), rows, text):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
