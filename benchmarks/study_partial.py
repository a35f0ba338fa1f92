"""Partial shapes: a cut source mapped to a whole target, with and without the partial program.

For FAUST and TOSCA pairs ``a -> b`` the source ``a`` is cut, either by a plane across its
principal axis (the part beyond a quantile of that axis removed) or by removing a geodesic
ball around the vertex at the other end of the axis, so that about ``--remove`` of its area
goes; the largest remaining component is kept. ``--sets gorilla`` runs a non-isometric pair
instead: a gorilla cut by a plane, mapped to a man. The partial meshes and their old -> new vertex
ids are written to a cache folder outside the repository (``$SOFTMAPS_CACHE/partial`` or
``~/.cache/softmaps/partial``); ground truth follows the kept vertices by id.

Four soft maps per pair, at the package defaults (``--refine K``: K refinement rounds for
every map instead; a whole map's rounds are spectral, a partial map's first round is a
consistency round and its later ones spectral):
the whole source -> target (the reference),
the partial source -> target as if whole (``partial=None``), with ``partial="source"`` (its
area relative to the target read from the two files' units, the default) and with
``partial="source", partial_area="fit"`` (the area estimated from the descriptors). The cut
meshes are written in the source file's units, as a scan would be.
Per map: the symmetry-aware expected geodesic error on the kept part (the ground-truth pairs
whose source vertex survives the cut, evaluated as ``benchmarks/table1.py`` does) and its ratio
to the uniform map's, the share of the map's mass on the target's removed region (target
patches most of whose ground-truth points come from removed source vertices), and the ratio
of the error to the whole-source map's on the same points. Also the descriptor near the cut:
the error of each source patch's best-Phi target patch, for patches on the cut and inside.

    python benchmarks/study_partial.py [--data DIR] [-n 80] [--source-patches scaled|same]
        [--remove 0.3] [--pairs-per-set K] [--sets FAUST TOSCA gorilla]
        [--methods TEXT ...] [--lambda-scale S]
        [--refine K]
        [--out benchmarks/results/study_partial.md]

Writes the table to ``--out`` (markdown) and its rows beside it (``.json``), each replaced
atomically.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import softmaps  # noqa: E402
from softmaps.evaluate import (PointDistances, expected_geodesic_error, read_vts,  # noqa: E402
                               sharpness_ratio, to_mesh_indices)
from softmaps.mesh import load_mesh  # noqa: E402
from softmaps.partial import boundary_vertices  # noqa: E402
from softmaps.patches import GeodesicSolver  # noqa: E402
from table1 import RESULTS, write_atomic, write_results  # noqa: E402

# (set, folder, source, target, cut)
PAIRS = [("FAUST", "faust_r5k", "tr_reg_000", "tr_reg_005", "plane"),
         ("TOSCA", "tosca_r5k", "cat0", "cat1", "plane"),
         ("FAUST", "faust_r5k", "tr_reg_010", "tr_reg_015", "ball"),
         ("TOSCA", "tosca_r5k", "dog0", "dog1", "ball")]
# run only when asked for (``--sets gorilla``): a non-isometric pair
NONISO_PAIRS = [("gorilla", "tosca_r5k", "8_gorilla_01", "8_man_01", "plane")]


def cache_dir() -> Path:
    """``$SOFTMAPS_CACHE/partial``, else ``~/.cache/softmaps/partial``."""
    root = os.environ.get("SOFTMAPS_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "softmaps") / "partial"


def largest_component(F: np.ndarray, n: int, w: np.ndarray) -> np.ndarray:
    """Faces of the largest component (by vertex area ``w``) of a face subset."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]]])
    g = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    used = np.unique(F)
    area = np.bincount(comp[used], weights=w[used], minlength=comp.max() + 1)
    return F[comp[F[:, 0]] == area.argmax()]


def cut_mesh(mesh, kind: str, remove: float) -> tuple[np.ndarray, np.ndarray]:
    """The faces kept after removing about ``remove`` of the area, and the kept vertex ids.

    ``plane``: vertices beyond the ``1 - remove`` quantile (by area) of the principal axis go;
    ``ball``: vertices within the geodesic radius holding ``remove`` of the area around the
    vertex at the low end of the axis go. Faces with a removed corner go; the largest
    component stays.
    """
    V, F = mesh.V, mesh.F
    w = mesh.vertex_areas()
    X = V - (w[:, None] * V).sum(0)
    axis = np.linalg.eigh((X * w[:, None]).T @ X)[1][:, -1]
    s = X @ axis
    if kind == "plane":
        key = s
    elif kind == "ball":
        key = -GeodesicSolver(mesh).distance(int(np.argmin(s)))
    else:
        raise ValueError(kind)
    order = np.argsort(key)
    cum = np.cumsum(w[order]) / w.sum()
    thr = key[order][np.searchsorted(cum, 1.0 - remove)]
    keep_v = key < thr
    Fk = largest_component(F[keep_v[F].all(1)], len(V), w)
    return Fk, np.unique(Fk)


def partial_mesh(data: Path, folder: str, name: str, kind: str, remove: float):
    """Write (once) and load the cut mesh; its old -> new vertex ids (-1: removed)."""
    full = load_mesh(data / folder / "meshes" / f"{name}.off")
    out = cache_dir() / folder
    # in the input file's units, as a scan would be (the package reads the size from them)
    path = out / f"{name}.{kind}{round(100 * remove)}.units.off"
    ids = path.with_suffix(".ids.npy")
    if not (path.exists() and ids.exists()):
        out.mkdir(parents=True, exist_ok=True)
        Fk, kept = cut_mesh(full, kind, remove)
        old2new = np.full(full.n_vertices, -1, dtype=np.int64)
        old2new[kept] = np.arange(len(kept))
        lines = [f"OFF\n{len(kept)} {len(Fk)} 0\n"]
        lines += [f"{x:.17g} {y:.17g} {z:.17g}\n"
                  for x, y, z in full.V[kept] / full.scale + full.center]
        lines += [f"3 {a} {b} {c}\n" for a, b, c in old2new[Fk]]
        write_atomic(path, "".join(lines))
        tmp = ids.with_name(f".{ids.name}.tmp.npy")
        np.save(tmp, old2new)
        os.replace(tmp, ids)
    old2new = np.load(ids)
    # the cut mesh is read back as it was written: its vertex ids are the file's
    mesh = load_mesh(path)
    assert mesh.n_vertices == int((old2new >= 0).sum())
    removed = 1.0 - full.vertex_areas()[old2new >= 0].sum() / full.vertex_areas().sum()
    return mesh, old2new, float(removed)


def metrics(A, S, T, pairs, sym, dist, removed_patches):
    rep = expected_geodesic_error(A, S.patches.labels, T.mesh, T.patches, pairs,
                                  symmetric_targets=sym[:, 1], distances=dist)
    return dict(err=rep.error, ratio=rep.ratio, uniform_err=rep.uniform_error,
                removed_mass=float(A[:, removed_patches].sum() / A.sum()),
                sharp=sharpness_ratio(A))


def descriptor_errors(phi, S, pairs, sym, dist, cut_patches):
    """Error of the best-Phi target patch of each ground-truth point's source patch, for
    points in cut patches and in the others (symmetry-aware, as the maps)."""
    k = S.patches.labels[pairs[:, 0]]
    best = np.argmin(phi, axis=1)[k]
    d = np.minimum(dist.patch_mean[dist.rows(pairs[:, 1]), best],
                   dist.patch_mean[dist.rows(sym[:, 1]), best])
    on = np.isin(k, cut_patches)
    return (float(d[on].mean()) if on.any() else float("nan"),
            float(d[~on].mean()) if (~on).any() else float("nan"))


def run_pair(data, set_name, folder, a, b, kind, n, source_patches, remove, methods=None,
             lambda_scale=None, refine=None):
    gt = data / folder / "gt"
    mesh_p, old2new, removed = partial_mesh(data, folder, a, kind, remove)
    n_p = n if source_patches == "same" else max(4, int(round(n * (1.0 - removed))))
    t = time.perf_counter()
    S = softmaps.preprocess(data / folder / "meshes" / f"{a}.off", n)
    T = softmaps.preprocess(data / folder / "meshes" / f"{b}.off", n)
    P = softmaps.preprocess(mesh_p, n_p)
    prep = time.perf_counter() - t
    xs = read_vts(gt / f"{a}.vts", S.mesh.n_vertices)
    direct, sym = (to_mesh_indices(np.stack([xs, read_vts(gt / f"{b}{ext}", T.mesh.n_vertices)],
                                            1), S.mesh, T.mesh) for ext in (".vts", ".sym.vts"))
    alive = old2new[direct[:, 0]] >= 0
    # the target region of the removed part: patches most of whose points come from it
    lab = T.patches.labels[direct[:, 1]]
    tot = np.bincount(lab, minlength=T.patches.n_patches)
    gone = np.bincount(lab, weights=~alive, minlength=T.patches.n_patches)
    removed_patches = np.flatnonzero((tot > 0) & (gone > 0.5 * np.maximum(tot, 1)))
    dist = PointDistances(T.mesh, T.patches, np.concatenate([direct[:, 1], sym[:, 1]]))
    kept_full = (direct[alive], sym[alive])
    kept_part = tuple(np.stack([old2new[p[alive, 0]], p[alive, 1]], 1) for p in (direct, sym))
    bnd = boundary_vertices(P.mesh.F, P.mesh.n_vertices)
    cut_patches = np.unique(P.patches.labels[bnd])
    rows = []
    base = dict(set=set_name, pair=f"{a} -> {b}", cut=kind, removed_area=removed, n=n,
                n_source=n_p, removed_patches=int(len(removed_patches)),
                cut_patches=int(len(cut_patches)), preprocess_seconds=prep)
    full_err = None
    for method, src, part, area, gtp in (
            ("whole source", S, None, None, kept_full),
            ("partial source, partial=None", P, None, None, kept_part),
            ("partial source, partial='source'", P, "source", None, kept_part),
            ("partial source, partial='source', area fit", P, "source", "fit", kept_part)):
        if methods and method != "whole source" and not any(method.endswith(x) for x in methods):
            continue
        t = time.perf_counter()
        extra = {} if lambda_scale is None or part is None else dict(lambda_scale=lambda_scale)
        m = softmaps.soft_map(src, T, partial=part, partial_area=area, refine=refine, **extra)
        sec = time.perf_counter() - t
        r = dict(base, method=method, seconds=sec, status=m.status,
                 area=m.metadata.get("partial", {}).get("area"),
                 **metrics(m.A, src, T, gtp[0], gtp[1], dist, removed_patches))
        on, off = descriptor_errors(m.phi, src, gtp[0], gtp[1], dist,
                                    cut_patches if src is P else np.array([], dtype=np.int64))
        r.update(phi_err_cut=on, phi_err_inside=off)
        # the spectral rounds' distortion checks (None: not a spectral round)
        ref = m.metadata.get("refine") or {}
        r["distortions"] = [rec.get("distortion") for rec in ref.get("rounds", [])[1:]
                            + ref.get("skipped", [])]
        if full_err is None:
            full_err = r["err"] if method == "whole source" else float("nan")
        r["err_vs_whole"] = r["err"] / full_err
        rows.append(r)
        print(f"{set_name} {a}->{b} {kind} removed {removed:.2f} N_src {n_p}: {method:34s} "
              f"err {r['err']:.4f} ratio {r['ratio']:.3f} removed mass {r['removed_mass']:.3f} "
              f"vs whole {r['err_vs_whole']:.3f} phi err cut/inside {on:.3f}/{off:.3f} "
              f"{sec:.1f} s {m.status} distortions {r['distortions']}", flush=True)
    return rows


def table(rows, head) -> str:
    lines = [head, "",
             "| set | pair | cut | area removed | source patches | method | area used | sym. expected "
             "geodesic error (kept part) | ratio to uniform | mass on removed region | error / "
             "whole-source map's | best-Phi error: cut patches / inside | seconds | status |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        n_src = r["n"] if r["method"] == "whole source" else r["n_source"]
        lines.append(f"| {r['set']} | {r['pair']} | {r['cut']} | {r['removed_area']:.2f} | "
                     f"{n_src} | {r['method']} | "
                     f"{'-' if r.get('area') is None else format(r['area'], '.3f')} | "
                     f"{r['err']:.4f} | {r['ratio']:.3f} | "
                     f"{r['removed_mass']:.3f} | {r['err_vs_whole']:.3f} | "
                     f"{r['phi_err_cut']:.3f} / {r['phi_err_inside']:.3f} | {r['seconds']:.1f} | "
                     f"{r['status']} |")
    lines += ["", "Means over pairs:", "",
              "| method | pairs | ratio to uniform | mass on removed region | error / whole |",
              "|---|---|---|---|---|"]
    for m in dict.fromkeys(r["method"] for r in rows):
        sel = [r for r in rows if r["method"] == m]
        lines.append(f"| {m} | {len(sel)} | {np.mean([r['ratio'] for r in sel]):.3f} | "
                     f"{np.mean([r['removed_mass'] for r in sel]):.3f} | "
                     f"{np.mean([r['err_vs_whole'] for r in sel]):.3f} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    here = Path(__file__).resolve().parents[1]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.environ.get("SOFTMAPS_DATA", here.parent / "shared" / "data"))
    ap.add_argument("-n", "--patches", type=int, default=80)
    ap.add_argument("--source-patches", choices=["scaled", "same"], default="scaled",
                    help="patches of the partial source: round(N x kept area) or N")
    ap.add_argument("--remove", type=float, default=0.3, help="area share to remove (0.3)")
    ap.add_argument("--pairs-per-set", type=int, default=None, metavar="K")
    ap.add_argument("--sets", nargs="+", default=None,
                    help="FAUST and/or TOSCA (default both), or gorilla: a gorilla cut by a "
                         "plane mapped to a man (non-isometric)")
    ap.add_argument("--cuts", nargs="+", default=None, choices=["plane", "ball"],
                    help="only the pairs cut this way")
    ap.add_argument("--methods", nargs="+", default=None, metavar="TEXT",
                    help="only the methods whose name ends with one of these (the whole-source "
                         "reference always runs)")
    ap.add_argument("--refine", type=int, default=None, metavar="K",
                    help="refinement rounds of every map (default: the package's)")
    ap.add_argument("--lambda-scale", type=float, default=None, metavar="S",
                    help="lambda_scale of the partial='source' maps (default: the package's)")
    ap.add_argument("--out", default=RESULTS / "study_partial.md")
    ap.add_argument("--from-json", default=None, metavar="FILE",
                    help="only rewrite the table at --out from the rows of an earlier run")
    args = ap.parse_args()
    if args.from_json:
        rows = json.loads(Path(args.from_json).read_text())
        r0 = rows[0]
        n_pairs = len({(r["pair"], r["cut"]) for r in rows})
        head = (f"N = {r0['n']} patches (whole shapes), partial source with the patch counts "
                f"listed, {n_pairs} pairs; package defaults otherwise.")
        write_results(Path(args.out), rows, table(rows, head))
        return 0
    data = Path(args.data)
    if not (data / "faust_r5k").is_dir():
        print(f"no data under {data}; set --data or SOFTMAPS_DATA", file=sys.stderr)
        return 1
    pairs = [p for p in PAIRS + NONISO_PAIRS
             if (p[0] in args.sets if args.sets else p in PAIRS)
             and (not args.cuts or p[4] in args.cuts)]
    if args.pairs_per_set:
        pairs = [p for i, p in enumerate(pairs)
                 if sum(q[0] == p[0] for q in pairs[:i]) < args.pairs_per_set]
    rows = []
    head = (f"N = {args.patches} patches (whole shapes), partial source with "
            f"{'round(N x kept area)' if args.source_patches == 'scaled' else 'N'} patches, "
            f"about {args.remove:g} of the source area removed; "
            + ("" if args.refine is None else f"refine {args.refine}; ")
            + ("" if args.lambda_scale is None else
               f"lambda_scale {args.lambda_scale:g} for partial='source'; ")
            + "package defaults otherwise.")
    for i, p in enumerate(pairs):
        rows += run_pair(data, *p, args.patches, args.source_patches, args.remove, args.methods,
                         args.lambda_scale, args.refine)
        # the pairs done so far, in case a long run is stopped
        done = "" if i + 1 == len(pairs) else f" ({i + 1} of {len(pairs)} pairs done)"
        write_results(Path(args.out), rows, table(rows, head + done))
    return 0


if __name__ == "__main__":
    sys.exit(main())
