"""Accuracy of the intrinsic self-symmetry against the data's left-right ground truth.

For every shape of ``table1.py``'s pairs (and the built-in figure, whose symmetry is
the reflection x -> -x), the self-map of :func:`softmaps.fmap.self_symmetry` and, beside it,
ZoomOut from the signs of the descriptor-projection test alone
(:func:`softmaps.fmap.symmetry_signs`). For each: how many of the first ``K_START`` signs
differ from the ground truth's (the sign of the correlation of each eigenfunction with itself
composed with the ground-truth symmetry), and the geodesic distance, in units of
sqrt(area), from the image of every ``--every``-th ground-truth point to its symmetric twin;
also whether the shape's vertices are exactly mirror-symmetric, so that its patches come in
mirror pairs (:func:`softmaps.patches.mirror_symmetry`).
Needs ``$SOFTMAPS_DATA``.

    python benchmarks/study_symmetry.py [-n 80] [--every 50] [--data DIR]
        [--out benchmarks/results/study_symmetry.md]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import softmaps  # noqa: E402
from softmaps.evaluate.groundtruth import read_vts, to_mesh_indices  # noqa: E402
from softmaps.fmap import K_START, self_symmetry, symmetry_signs, zoomout  # noqa: E402
from softmaps.patches import GeodesicSolver, mirror_symmetry  # noqa: E402
from table1 import FAUST, NONISO, RESULTS, TOSCA, write_results  # noqa: E402


def shapes_of(data: Path):
    """(set, name, mesh or path, ground-truth folder or None) of every shape of the pairs."""
    yield "figure", "example a", softmaps.example_shape("a"), None
    for label, folder, pairs in (("FAUST", "faust_r5k", FAUST), ("TOSCA", "tosca_r5k", TOSCA),
                                 ("gorilla/man/woman", "tosca_r5k", NONISO)):
        for name in dict.fromkeys(s for pair in pairs for s in pair):
            yield label, name, data / folder / "meshes" / f"{name}.off", data / folder / "gt"


def symmetric_pairs(S, gt: Path | None, name: str) -> np.ndarray:
    """(m, 2) vertex ids: a point and its left-right twin on the same surface."""
    V = S.mesh.V
    if gt is None:   # the figure: nearest vertex to the mirrored position
        twin = cKDTree(V).query(V * [-1.0, 1.0, 1.0])[1]
        return np.stack([np.arange(len(V)), twin], 1)
    n = S.mesh.n_vertices
    return to_mesh_indices(np.stack([read_vts(gt / f"{name}.vts", n),
                                     read_vts(gt / f"{name}.sym.vts", n)], 1), S.mesh, S.mesh)


def main() -> int:
    here = Path(__file__).resolve().parents[1]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.environ.get("SOFTMAPS_DATA",
                                                     here.parent / "shared" / "data"))
    ap.add_argument("-n", "--patches", type=int, default=80)
    ap.add_argument("--every", type=int, default=50, help="score every K-th ground-truth point")
    ap.add_argument("--out", default=RESULTS / "study_symmetry.md")
    args = ap.parse_args()
    data = Path(args.data)
    if not (data / "faust_r5k" / "meshes").is_dir():
        print(f"no development data under {data} (set $SOFTMAPS_DATA)", file=sys.stderr)
        return 2
    rows = []
    for label, name, src, gt in shapes_of(data):
        S = softmaps.preprocess(src, args.patches)
        pairs = symmetric_pairs(S, gt, name)
        E = S.spectrum.evecs[:, :K_START]
        x, y = pairs[:, 0], pairs[:, 1]
        corr = np.einsum("ij,ij->j", E[x], E[y])
        truth = np.where(corr > 0, 1.0, -1.0)
        t0 = time.perf_counter()
        sigma = self_symmetry(S.spectrum, S.descriptor, S.patches.centers, S.center_distances)
        seconds = time.perf_counter() - t0
        signs = symmetry_signs(S.spectrum, S.descriptor)
        plain = zoomout(np.diag(signs), S.spectrum, S.spectrum).backward
        # the signs self_symmetry ended at, read off its map as the truth's are
        found = np.where(np.einsum("ij,ij->j", E[x], E[sigma[x]]) > 0, 1.0, -1.0)
        solver = GeodesicSolver(S.mesh)
        scale = np.sqrt(S.mesh.vertex_areas().sum())
        sub = pairs[::args.every]
        dist = np.stack([solver.distance(int(t)) for t in sub[:, 1]]) / scale
        rows_ = np.arange(len(sub))
        err = dist[rows_, sigma[sub[:, 0]]]
        err_plain = dist[rows_, plain[sub[:, 0]]]
        row = dict(set=label, shape=name, n=args.patches, points=len(sub),
                   wrong_plain=int((signs != truth).sum()), wrong=int((found != truth).sum()),
                   err_plain=float(err_plain.mean()), q90_plain=float(np.quantile(err_plain, 0.9)),
                   err=float(err.mean()), q90=float(np.quantile(err, 0.9)), seconds=seconds,
                   mirror_pairs=mirror_symmetry(S.mesh) is not None)
        rows.append(row)
        print(f"{label:18s} {name:14s} signs wrong {row['wrong_plain']:2d} -> {row['wrong']:2d}  "
              f"error {row['err_plain']:.4f} -> {row['err']:.4f} (q90 {row['q90_plain']:.4f} -> "
              f"{row['q90']:.4f})  {seconds:.2f} s", flush=True)
    lines = [f"N = {args.patches} patches (the centres judge the candidates); error: geodesic "
             "distance from the image of a ground-truth point to its left-right twin, "
             "sqrt(area) units, every {}-th point".format(args.every), "",
             "| set | shape | signs wrong: projection test | signs wrong: self_symmetry | "
             "mean error: projection test | mean error: self_symmetry | 90 % quantile: "
             "projection test | 90 % quantile: self_symmetry | seconds | "
             "mirror-pair patches |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['set']} | {r['shape']} | {r['wrong_plain']} | {r['wrong']} | "
                     f"{r['err_plain']:.4f} | {r['err']:.4f} | {r['q90_plain']:.4f} | "
                     f"{r['q90']:.4f} | {r['seconds']:.2f} | "
                     f"{'yes' if r['mirror_pairs'] else 'no'} |")
    for p in write_results(Path(args.out).with_suffix(""), rows, "\n".join(lines)):
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
