"""Point clouds against meshes on FAUST and TOSCA pairs (run by hand; not a test).

Each mesh of a pair is turned into a point cloud: its vertices (of the unit-area mesh), with
optional Gaussian jitter of standard deviation ``--jitter`` (units of sqrt(area)) and an
optional random subset of ``--subsample`` of them, both seeded; the ground truth is kept by
vertex id (pairs whose points were left out are dropped; vertices at one position, which the
package refuses as duplicate points, become one point). The clouds are written as ``.npy``
files (and the cloud row of each mesh vertex beside them) to a cache folder outside the repository
(``--cache``, else ``$SOFTMAPS_CACHE/pointclouds``, else ``~/.cache/softmaps/pointclouds``) and
read back through :func:`softmaps.load_mesh`, as a user's files would be.

Every pair is mapped twice at N patches with the package defaults: mesh -> mesh and
cloud -> cloud. Both are scored as ``benchmarks/table1.py`` scores them (its ``metrics``): the
symmetry-aware expected geodesic error, on the target the map was computed on (mesh geodesics
for the mesh map, point-cloud geodesics for the cloud map), and its ratio to the uniform map's.
Per set: the mean ratio of each and cloud / mesh.

Then the preprocessing of a large cloud is timed: ``--timing-points`` points (default 20000)
sampled uniformly on the surface of a FAUST mesh with the seed (trimesh), made into a cloud
(validation and lumped mass) and preprocessed at N patches; medians of ``--repeats``. On
that cloud the package's geodesics are compared with potpourri3d's ``PointCloudHeatSolver``
(time per source and the difference of the distances).

    python benchmarks/study_pointclouds.py [--data DIR] [-n 80] [--pairs 2]
        [--sets faust tosca] [--jitter 0] [--subsample 1] [--seed 0] [--refine K] [--cache DIR]
        [--timing-points 20000] [--repeats 3] [--no-maps] [--no-timing]
        [--out benchmarks/results/study_pointclouds.md]

Writes the tables to ``--out`` and the rows beside it (``.json``), each replaced atomically.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import softmaps  # noqa: E402
from softmaps.evaluate import PointDistances, read_vts, to_mesh_indices  # noqa: E402
from softmaps.pointcloud import make_point_cloud  # noqa: E402
from table1 import FAUST, RESULTS, TOSCA, metrics, select_sets, write_results  # noqa: E402


def cache_folder(arg: str | None) -> Path:
    """The cache of clouds: ``arg``, ``$SOFTMAPS_CACHE/pointclouds`` or
    ``~/.cache/softmaps/pointclouds``; refused inside the repository."""
    if arg:
        path = Path(arg)
    elif os.environ.get("SOFTMAPS_CACHE"):
        path = Path(os.environ["SOFTMAPS_CACHE"]) / "pointclouds"
    else:
        path = Path.home() / ".cache" / "softmaps" / "pointclouds"
    path = path.resolve()
    repo = HERE.parent.resolve()
    if path == repo or repo in path.parents:
        raise SystemExit(f"the cache {path} is inside the repository; give --cache elsewhere")
    path.mkdir(parents=True, exist_ok=True)
    return path


def save_atomic(path: Path, arr: np.ndarray) -> None:
    """``np.save`` through a temporary file in the same folder and a rename."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".npy", dir=path.parent)
    os.close(fd)
    try:
        np.save(tmp, arr)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def make_cloud_file(mesh_file: Path, cache: Path, jitter: float, subsample: float,
                    seed: int) -> tuple[Path, np.ndarray]:
    """The cloud of a mesh's vertices (jittered, subsampled) in the cache, and the row of the
    cloud that holds each mesh vertex (-1: left out); made once per mesh and options.

    Vertices at exactly the same position (a mesh may have a few) become one point, the first:
    the package refuses exact duplicates, and the ground truth of either copy is that point."""
    tag = f"{mesh_file.parent.parent.name}_{mesh_file.stem}_j{jitter:g}_s{subsample:g}_seed{seed}"
    path, rows_path = cache / f"{tag}.npy", cache / f"{tag}.rows.npy"
    if path.exists() and rows_path.exists():
        return path, np.load(rows_path)
    mesh = softmaps.load_mesh(mesh_file)
    if not np.array_equal(mesh.original_index, np.arange(mesh.n_vertices)):
        raise SystemExit(f"{mesh_file}: validation dropped vertices; ids would not match")
    # One stream per shape, so a cloud does not depend on which pairs are run.
    rng = np.random.default_rng([seed, zlib.crc32(mesh_file.stem.encode())])
    P = mesh.V + jitter * rng.standard_normal(mesh.V.shape) if jitter > 0 else mesh.V.copy()
    ids = np.arange(mesh.n_vertices)
    if subsample < 1:
        ids = np.sort(rng.choice(mesh.n_vertices, int(round(subsample * mesh.n_vertices)),
                                 replace=False))
    _, first, inverse = np.unique(P[ids] + 0.0, axis=0, return_index=True,
                                  return_inverse=True)
    keep = np.sort(first)  # first copy of each position, in vertex order
    row_of_kept = np.full(len(ids), -1)
    row_of_kept[keep] = np.arange(len(keep))
    rows = np.full(mesh.n_vertices, -1)
    rows[ids] = row_of_kept[first[inverse.ravel()]]
    if len(keep) < len(ids):
        print(f"  {mesh_file.stem}: {len(ids) - len(keep)} vertices repeat another's position; "
              "one point each", flush=True)
    save_atomic(rows_path, rows)
    save_atomic(path, P[ids[keep]])
    return path, rows


def cloud_ground_truth(gt: Path, a: str, b: str, n_a: int, n_b: int, row_a: np.ndarray,
                       row_b: np.ndarray, S, T):
    """Direct and symmetric ground-truth pairs in the clouds' point numbering (pairs whose
    points were left out dropped, the two kept aligned) and the target distances."""
    xs = read_vts(gt / f"{a}.vts", n_a)
    ys, ysym = read_vts(gt / f"{b}.vts", n_b), read_vts(gt / f"{b}.sym.vts", n_b)
    x, y, s = row_a[xs], row_b[ys], row_b[ysym]
    keep = (x >= 0) & (y >= 0) & (s >= 0)
    direct = to_mesh_indices(np.stack([x[keep], y[keep]], 1), S.mesh, T.mesh)
    sym = to_mesh_indices(np.stack([x[keep], s[keep]], 1), S.mesh, T.mesh)
    if len(direct) != len(sym):
        raise SystemExit(f"{a} -> {b}: the cloud dropped points; ground truth misaligned")
    dist = PointDistances(T.mesh, T.patches, np.concatenate([direct[:, 1], sym[:, 1]]))
    return direct, sym, dist


def mesh_ground_truth(gt: Path, a: str, b: str, S, T):
    """Direct and symmetric pairs of two meshes (vertex ids) and the target distances."""
    xs = read_vts(gt / f"{a}.vts", S.mesh.n_vertices)
    direct, sym = (to_mesh_indices(np.stack([xs, read_vts(gt / f"{b}{e}", T.mesh.n_vertices)], 1),
                                   S.mesh, T.mesh) for e in (".vts", ".sym.vts"))
    dist = PointDistances(T.mesh, T.patches, np.concatenate([direct[:, 1], sym[:, 1]]))
    return direct, sym, dist


def run_maps(args, data: Path, cache: Path) -> tuple[list, list]:
    sets = select_sets([("FAUST humans", "faust_r5k", FAUST),
                        ("TOSCA within class", "tosca_r5k", TOSCA)], args.sets)
    shapes: dict = {}

    def shape(kind: str, folder: str, name: str):
        key = (kind, folder, name)
        if key not in shapes:
            f = data / folder / "meshes" / f"{name}.off"
            t = time.perf_counter()
            if kind == "mesh":
                S, rows = softmaps.preprocess(f, args.patches), None
            else:
                path, rows = make_cloud_file(f, cache, args.jitter, args.subsample, args.seed)
                S = softmaps.preprocess(softmaps.load_mesh(path), args.patches)
            print(f"  {kind:5s} {name}: {S.mesh.n_vertices} points, preprocessed in "
                  f"{time.perf_counter() - t:.1f} s", flush=True)
            n_file = softmaps.load_mesh(f).n_vertices if kind == "cloud" else None
            shapes[key] = (S, rows, n_file)
        return shapes[key]

    rows, summary = [], []
    for set_name, folder, pairs in sets:
        gt = data / folder / "gt"
        ratios = {"mesh": [], "cloud": []}
        for a, b in pairs[:args.pairs]:
            for kind in ("mesh", "cloud"):
                (S, rows_a, n_a), (T, rows_b, n_b) = (shape(kind, folder, a),
                                                      shape(kind, folder, b))
                if kind == "mesh":
                    direct, sym, dist = mesh_ground_truth(gt, a, b, S, T)
                else:
                    direct, sym, dist = cloud_ground_truth(gt, a, b, n_a, n_b, rows_a, rows_b,
                                                           S, T)
                t = time.perf_counter()
                sm = softmaps.soft_map(S, T, progress=False, refine=args.refine)
                secs = time.perf_counter() - t
                r = metrics(sm.A, S, T, direct, sym, dist)
                r.update(set=set_name, pair=f"{a} -> {b}", input=kind, n=args.patches,
                         seconds=secs, n_pairs=int(len(direct)), status=sm.status,
                         jitter=args.jitter, subsample=args.subsample, seed=args.seed)
                rows.append(r)
                ratios[kind].append(r["ratio"])
                print(f"{set_name:20s} {a:>10s} -> {b:<10s} {kind:5s} err {r['err']:.4f} "
                      f"ratio {r['ratio']:.3f} sharp {r['sharp']:.2f} point {r['point_err']:.3f} "
                      f"({len(direct)} gt pairs, map {secs:.1f} s, {sm.status})", flush=True)
        m, c = float(np.mean(ratios["mesh"])), float(np.mean(ratios["cloud"]))
        summary.append(dict(set=set_name, pairs=len(ratios["mesh"]), mesh=m, cloud=c,
                            factor=c / m))
    return rows, summary


def run_timing(args, data: Path) -> dict:
    """Median seconds of making and preprocessing a cloud sampled on a FAUST mesh surface."""
    import trimesh

    f = data / "faust_r5k" / "meshes" / "tr_reg_000.off"
    mesh = softmaps.load_mesh(f)
    tm = trimesh.Trimesh(mesh.V, mesh.F, process=False)
    P, _ = trimesh.sample.sample_surface(tm, args.timing_points, seed=args.seed)
    P = np.array(P, dtype=np.float64)
    softmaps.preprocess(mesh, args.patches)  # warm-up (imports, BLAS threads)
    make, prep, parts, mesh_prep = [], [], [], []
    for _ in range(args.repeats):
        t = time.perf_counter()
        cloud = make_point_cloud(P, name="sampled")
        make.append(time.perf_counter() - t)
        t = time.perf_counter()
        S = softmaps.preprocess(cloud, args.patches)
        prep.append(time.perf_counter() - t)
        parts.append(S.timings)
        t = time.perf_counter()
        softmaps.preprocess(mesh, args.patches)
        mesh_prep.append(time.perf_counter() - t)
    med = {k: float(np.median([p[k] for p in parts])) for k in parts[0]}
    return dict(points=args.timing_points, mesh=f.name, n=args.patches, repeats=args.repeats,
                make=float(np.median(make)), preprocess=float(np.median(prep)),
                total=float(np.median(np.add(make, prep))), parts=med,
                mesh_vertices=mesh.n_vertices, mesh_preprocess=float(np.median(mesh_prep)),
                geodesics=compare_geodesics(cloud))


def compare_geodesics(cloud, n_sources: int = 20) -> dict:
    """The package's point-cloud geodesics against potpourri3d's PointCloudHeatSolver.

    Setup seconds of each, seconds per source (means over ``n_sources`` evenly spaced source
    points), and the mean absolute difference of the distances over their mean.
    """
    import potpourri3d as pp3d

    from softmaps.patches import GeodesicSolver

    sources = np.linspace(0, cloud.n_vertices - 1, n_sources).astype(int)
    t = time.perf_counter()
    ours = GeodesicSolver(cloud)
    setup = time.perf_counter() - t
    t = time.perf_counter()
    d1 = np.array([ours.distance(i) for i in sources])
    per = (time.perf_counter() - t) / n_sources
    t = time.perf_counter()
    ref = pp3d.PointCloudHeatSolver(np.ascontiguousarray(cloud.V))
    ref_setup = time.perf_counter() - t
    t = time.perf_counter()
    d2 = np.maximum(np.array([ref.compute_distance(int(i)) for i in sources]), 0.0)
    ref_per = (time.perf_counter() - t) / n_sources
    return dict(sources=n_sources, fans=bool(ours.robust), setup=setup, per_source=per,
                ref_setup=ref_setup, ref_per_source=ref_per,
                rel_diff=float(np.abs(d1 - d2).mean() / d2.mean()))


def markdown(args, rows: list, summary: list, timing: dict | None) -> str:
    rounds = "" if args.refine is None else f", refine {args.refine}"
    opts = (f"N = {args.patches} patches, package defaults{rounds}; clouds: the vertices, jitter "
            f"{args.jitter:g} sqrt(area), subsample {args.subsample:g}, seed {args.seed}")
    lines = []
    if summary:
        lines += [f"{opts}; symmetry-aware expected geodesic error / uniform (as table1.py), "
                  "means over pairs", "",
                  "| set | pairs | mesh -> mesh | cloud -> cloud | cloud / mesh |",
                  "|---|---|---|---|---|"]
        lines += [f"| {s['set']} | {s['pairs']} | {s['mesh']:.3f} | {s['cloud']:.3f} | "
                  f"{s['factor']:.2f} |" for s in summary]
        lines += ["", "| set | pair | input | sym. expected geodesic error | ratio to uniform | "
                      "sharpness / uniform | argmax point error | map seconds |",
                  "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {r['set']} | {r['pair']} | {r['input']} | {r['err']:.4f} | "
                  f"{r['ratio']:.3f} | {r['sharp']:.2f} | {r['point_err']:.3f} | "
                  f"{r['seconds']:.1f} |" for r in rows]
    if timing:
        p = timing["parts"]
        lines += ["", f"Preprocessing a {timing['points']}-point cloud sampled on "
                      f"{timing['mesh']} (N = {timing['n']}), medians of {timing['repeats']} "
                      "(seconds)", "",
                  "| make_point_cloud (checks + mass) | preprocess | of which spectrum | "
                  "patches + graph | descriptor | total | mesh preprocess "
                  f"({timing['mesh_vertices']} vertices) |",
                  "|---|---|---|---|---|---|---|",
                  f"| {timing['make']:.2f} | {timing['preprocess']:.2f} | {p['spectrum']:.2f} | "
                  f"{p['patches']:.2f} | {p['descriptor']:.2f} | {timing['total']:.2f} | "
                  f"{timing['mesh_preprocess']:.2f} |"]
        g = timing["geodesics"]
        lines += ["", f"Geodesics on that cloud, {g['sources']} sources (seconds; mean "
                      "|difference| / mean distance against PointCloudHeatSolver: "
                      f"{g['rel_diff']:.4f})", "",
                  "| solver | setup | per source |", "|---|---|---|",
                  f"| package ({'union of local triangulations' if g['fans'] else 'fallback'}) "
                  f"| {g['setup']:.2f} | {g['per_source']:.4f} |",
                  f"| potpourri3d PointCloudHeatSolver | {g['ref_setup']:.2f} | "
                  f"{g['ref_per_source']:.4f} |"]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.environ.get("SOFTMAPS_DATA",
                                                     HERE.parents[1] / "shared" / "data"),
                    help="folder with faust_r5k/ and tosca_r5k/ (default: $SOFTMAPS_DATA)")
    ap.add_argument("-n", "--patches", type=int, default=80)
    ap.add_argument("--pairs", type=int, default=2, metavar="K",
                    help="the first K pairs of each set of table1.py (default 2)")
    ap.add_argument("--sets", nargs="+", default=None,
                    help="keep only sets whose name or folder contains one of these words")
    ap.add_argument("--jitter", type=float, default=0.0, metavar="SIGMA",
                    help="Gaussian jitter of the points, units of sqrt(area) (default 0)")
    ap.add_argument("--subsample", type=float, default=1.0, metavar="F",
                    help="keep a random fraction F of the vertices, 0 < F <= 1 (default 1)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--refine", type=int, default=None, metavar="K",
                    help="refinement rounds of every map (default: the package's)")
    ap.add_argument("--cache", default=None, help="folder of the clouds (outside the repo)")
    ap.add_argument("--timing-points", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-maps", action="store_true", help="only the timing")
    ap.add_argument("--no-timing", action="store_true", help="only the maps")
    ap.add_argument("--out", default=RESULTS / "study_pointclouds.md",
                    help="markdown tables (default benchmarks/results/study_pointclouds.md); "
                         "the rows go to the same name with .json")
    args = ap.parse_args()
    out = Path(args.out)
    if out.suffix != ".md":
        raise SystemExit(f"--out names the markdown table (.md), got {out}")
    if not (0 < args.subsample <= 1) or args.jitter < 0:
        raise SystemExit("--subsample is in (0, 1] and --jitter >= 0")
    data = Path(args.data)
    if not (data / "faust_r5k").is_dir():
        print(f"no data under {data}; set --data or SOFTMAPS_DATA", file=sys.stderr)
        return 1
    rows, summary = ([], []) if args.no_maps else run_maps(args, data, cache_folder(args.cache))
    timing = None if args.no_timing else run_timing(args, data)
    text = markdown(args, rows, summary, timing)
    print("\n" + text)
    record = rows + ([dict(timing=timing)] if timing else []) + [dict(summary=summary)]
    for path in write_results(out, record, text):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
