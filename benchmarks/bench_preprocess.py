"""Preprocessing benchmark on FAUST meshes (run by hand; not a test).

For each mesh, interleaved over repeats: the eigen-decomposition alone (Laplacian + 100
eigenpairs, as `softmaps.spectral.spectrum`), the whole preprocessing (spectrum, WKS, patches,
graph) at N patches, and Phi between consecutive meshes. Prints medians and the ratio
whole / eigen-decomposition, and the peak resident memory of this process, and writes the table
to ``--out`` (default ``benchmarks/results/bench_preprocess.md``) and the numbers beside it
(``.json``), each replaced atomically.

    python benchmarks/bench_preprocess.py [--data DIR] [--meshes 4] [--repeats 5] [-n 80]
        [--out FILE.md]
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import softmaps  # noqa: E402
from softmaps.preprocess import descriptor_distances, preprocess  # noqa: E402
from softmaps.spectral import eigenpairs, laplacian  # noqa: E402
from table1 import RESULTS, write_results  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.environ.get("SOFTMAPS_DATA", HERE.parents[1] / "shared" / "data"),
                    help="folder with faust_r5k/meshes/ (default: $SOFTMAPS_DATA)")
    ap.add_argument("--meshes", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("-n", "--patches", type=int, default=80)
    ap.add_argument("--out", default=RESULTS / "bench_preprocess.md",
                    help="markdown table (default benchmarks/results/bench_preprocess.md); the "
                         "numbers go to the same name with .json")
    args = ap.parse_args()
    out = Path(args.out)
    if out.suffix != ".md":
        raise SystemExit(f"--out names the markdown table (.md), got {out}")
    folder = Path(args.data) / "faust_r5k" / "meshes"
    if not folder.is_dir():
        print(f"no FAUST meshes under {folder}; set --data or SOFTMAPS_DATA", file=sys.stderr)
        return 1
    files = sorted(folder.glob("*.off"))[: args.meshes]
    meshes = [softmaps.load_mesh(f) for f in files]
    preprocess(meshes[0], args.patches)  # warm-up (imports, BLAS threads)

    rows = []
    for mesh in meshes:
        t_lap, t_eig, t_all, parts = [], [], [], []
        for _ in range(args.repeats):
            t = time.perf_counter()
            L, M = laplacian(mesh.V, mesh.F)
            t1 = time.perf_counter()
            eigenpairs(L, M, 100)
            t2 = time.perf_counter()
            t_lap.append(t1 - t)
            t_eig.append(t2 - t)
            t = time.perf_counter()
            s = preprocess(mesh, args.patches)
            t_all.append(time.perf_counter() - t)
            parts.append([s.timings["spectrum"], s.timings["descriptor"], s.timings["patches"]])
        med = np.median(parts, axis=0)
        rows.append((mesh.name, mesh.n_vertices, np.median(t_lap), np.median(t_eig),
                     np.median(t_all), *med))

    shapes = [preprocess(m, args.patches) for m in meshes]
    t_phi = []
    for _ in range(args.repeats):
        for a, b in zip(shapes[:-1], shapes[1:]):
            t = time.perf_counter()
            descriptor_distances(a, b)
            t_phi.append(time.perf_counter() - t)

    lines = [f"N = {args.patches} patches, 100 eigenpairs, WKS 100 energies; medians of "
             f"{args.repeats} repeats (seconds)", "",
             "| mesh | vertices | Laplacian | eigen-decomposition (Laplacian + eigsh) | "
             "whole preprocessing | ratio | WKS | patches + graph |",
             "|---|---|---|---|---|---|---|---|"]
    for name, n, lap, eig, whole, spec, desc, pat in rows:
        lines.append(f"| {name} | {n} | {lap:.3f} | {eig:.3f} | {whole:.3f} | "
                     f"{whole / eig:.2f} | {desc:.3f} | {pat:.3f} |")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    lines += ["", f"Phi ({args.patches} x {args.patches}, exact): median {np.median(t_phi):.3f} s, "
              f"max {np.max(t_phi):.3f} s over {len(t_phi)} pairs",
              f"peak resident memory of this process: {peak:.0f} MB"]
    text = "\n".join(lines)
    print(text)
    keys = ("mesh", "vertices", "laplacian", "eigen", "whole", "spectrum", "descriptor", "patches")
    numbers = dict(n_patches=args.patches, repeats=args.repeats,
                   meshes=[dict(zip(keys, (r[0], int(r[1]), *map(float, r[2:])))) for r in rows],
                   phi_seconds=[float(t) for t in t_phi], peak_mb=float(peak))
    for path in write_results(out, numbers, text):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
