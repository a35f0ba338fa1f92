"""Which descriptor and Phi carry the most correspondence information.

Two studies. ``--maps``: soft maps with the package defaults (lambda = 0.2 x lambda*, the fast
solver, beta 1e-3) for each Phi given by ``--phi`` (a ``phi_mode`` of
:func:`softmaps.preprocess.descriptor_distances`, optionally ``@W`` for its ``geodesic_weight``),
on the pairs of ``table1.py``, scored as ``table1.py`` scores them (E_av, sharpness, the
symmetry-aware expected geodesic error and its ratio to the uniform map's, the argmax point
error); one JSON row per map, the table of means per set and Phi beside it.

    python benchmarks/study_descriptors.py --maps [-n 40] [--phi mean geodesic mean+geodesic@0.5]
        [--sets faust tosca gorilla] [--pairs-per-set K]
        [--out benchmarks/results/study_geodesic.md]
    python benchmarks/study_descriptors.py --maps --from-json run1.json run2.json --out FILE.md

``--mirror``: the built-in figure (pose "a", left-right symmetric) mapped at the package
defaults onto the mirror image of itself and of pose "b", per ``--phi``: for each source patch
whose centre lies farther than 0.1 from the symmetry plane (a limb patch), the share of its
row's mass on the side of the plane opposite to the larger share; the minimum and the mean over
the limb patches (0.5: an even split between a limb and its mirror twin). With ``--refine K
...`` also the maps with K refinement rounds (``soft_map(refine=K)``, :mod:`softmaps.refine`;
``--refine-method`` picks the method; ``--layout plain``: ordinary farthest-point patches
instead of the package's mirror pairs).

    python benchmarks/study_descriptors.py --mirror [-n 80] [--phi mean mean+geodesic]
        [--refine 1 2] [--refine-method spectral] [--layout package|plain]
        [--out benchmarks/results/study_geodesic_mirror.md]

Without ``--maps``, a cheap proxy: no program is solved; for each descriptor setting (WKS
with 50/100/200 eigenpairs and band variance 3/6/12, HKS with 100/200 eigenpairs) and each Phi
mode (the paper's mean L1 difference, the energy distance), the softmax of -Phi tuned to a
fixed sharpness (10 x uniform, about what the soft maps of the default lambda reach at N = 40)
is scored by the symmetry-aware expected geodesic error relative to the uniform map's. Means
over the pairs of each set of ``table1.py`` (FAUST: first 2, TOSCA within class: 5,
gorilla/man/woman: first 2). Writes the table to ``--out`` (default
``benchmarks/results/study_descriptors.md``) and its rows, with the ratio of every pair, beside
it (``.json``), each replaced atomically.

    python benchmarks/study_descriptors.py [-n 40] [--sharpness 10] [--data DIR] [--out FILE.md]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import softmaps  # noqa: E402
from softmaps.descriptors import (energy_distance_matrix, hks, patch_distance_matrix,  # noqa: E402
                                  patch_self_distances, wks)
from softmaps.evaluate import expected_geodesic_error, sharpness_ratio  # noqa: E402
from softmaps.params import MapParams  # noqa: E402
from softmaps.pipeline import LAMBDA_STAR_TOL, build_program, map_from_solution  # noqa: E402
from softmaps.preprocess import descriptor_distances  # noqa: E402
from softmaps.program import Program  # noqa: E402
from softmaps.solvers import make_solver  # noqa: E402
from softmaps.spectral import spectrum  # noqa: E402
from table1 import (FAUST, NONISO, RESULTS, TOSCA, ground_truth, metrics,  # noqa: E402
                    select_sets, softmax_matched, write_results)

SETTINGS = [("wks", 50, 6.0), ("wks", 100, 3.0), ("wks", 100, 6.0), ("wks", 100, 12.0),
            ("wks", 200, 6.0), ("hks", 100, None), ("hks", 200, None)]


MAP_SETS = [("FAUST humans", "faust_r5k", FAUST), ("TOSCA within class", "tosca_r5k", TOSCA),
            ("gorilla/man/woman", "tosca_r5k", NONISO)]
MAP_KEYS = ("E_av", "E_max", "sharp", "err", "ratio", "mass01", "point_err", "seconds",
            "cpu_seconds")


def default_map(program: Program, params: MapParams) -> np.ndarray:
    """The package's default map of a program (as :func:`softmaps.soft_map` makes it):
    lambda* from the automatic program to a gap of ``LAMBDA_STAR_TOL``, then the fixed
    program at ``lambda_scale x lambda*``, by one solver object."""
    solver = make_solver(program, params.solver, time_limit=params.time_limit,
                         n_threads=params.n_threads)
    auto = solver.solve(None, tol=LAMBDA_STAR_TOL)
    A, lam_star, _ = map_from_solution(program, auto, None)
    if lam_star <= 0:
        return A
    lam = params.lambda_scale * lam_star
    return map_from_solution(program, solver.solve(lam), lam)[0]


def parse_phi(variant: str) -> tuple[str, dict]:
    """``MODE`` or ``MODE@W`` -> (phi_mode, keywords of descriptor_distances)."""
    mode, _, weight = variant.partition("@")
    return mode, ({} if not weight else {"geodesic_weight": float(weight)})


def map_study(args, data: Path, out: Path) -> int:
    """Soft maps at the package defaults for each Phi variant; rows and table at ``out``."""
    if args.from_json:
        rows = [r for f in args.from_json for r in json.loads(Path(f).read_text())]
        k = len(args.from_json)
        return write_map_table(rows, out, f"merged from {k} run{'s' if k > 1 else ''}, "
                                          + _condition(rows))
    params = MapParams()
    rows = []
    k = args.pairs_per_set
    for set_name, folder, pairs in select_sets(MAP_SETS, args.sets):
        for a, b in pairs[:k]:
            S, T = (softmaps.preprocess(data / folder / "meshes" / f"{m}.off", args.patches)
                    for m in (a, b))
            direct, sym, dist = ground_truth(data / folder / "gt", a, b, S, T)
            base = build_program(S, T, beta=params.beta, garbage_factor=params.garbage_factor)
            for variant in args.phi:
                mode, kw = parse_phi(variant)
                t, cpu = time.perf_counter(), time.process_time()
                phi = descriptor_distances(S, T, mode, **kw)
                prog = Program(phi, base.source, base.target, base.beta)
                A = default_map(prog, params)
                r = metrics(A, S, T, direct, sym, dist)
                sx = metrics(softmax_matched(phi, sharpness_ratio(A)), S, T, direct, sym, dist)
                r.update(set=set_name, pair=f"{a} -> {b}", phi=variant, n=args.patches,
                         seconds=time.perf_counter() - t, cpu_seconds=time.process_time() - cpu,
                         softmax_ratio=sx["ratio"])
                rows.append(r)
                print(f"{set_name:20s} {a:>12s} -> {b:<12s} {variant:22s} "
                      f"sharp {r['sharp']:6.2f} E_av {r['E_av']:.3f} ratio {r['ratio']:.3f} "
                      f"point {r['point_err']:.3f} (softmax {sx['ratio']:.3f}) "
                      f"{r['cpu_seconds']:5.1f} s CPU", flush=True)
            write_results(out, rows)  # after each pair: a stopped run keeps what it did
    return write_map_table(rows, out, _condition(rows))


def _condition(rows: list) -> str:
    """``N = ... patches`` of the rows (each value listed once)."""
    return "N = " + ", ".join(str(v) for v in sorted({r["n"] for r in rows})) + " patches"


def plain_layout(shape):
    """``shape`` with ordinary farthest-point patches (no mirror pairs), same seed."""
    from dataclasses import replace

    from softmaps.patches import GeodesicSolver, farthest_point_sampling, patches_from_samples

    centers, dists = farthest_point_sampling(GeodesicSolver(shape.mesh),
                                             shape.patches.n_patches, seed=shape.params["seed"])
    return replace(shape, patches=patches_from_samples(shape.mesh, centers, dists),
                   center_distances=dists, distance_quantiles=None)


def mirror_study(args, out: Path) -> int:
    """Mass on both sides of the symmetry plane, per Phi variant; table at ``out``."""
    params = MapParams()
    layout = plain_layout if args.layout == "plain" else (lambda shape: shape)
    source = layout(softmaps.preprocess(softmaps.example_shape("a"), args.patches))
    xs = source.mesh.V[source.patches.centers, 0]
    limb = np.abs(xs) > 0.1
    rows = []
    for pose in ("a", "b"):
        m = softmaps.example_shape(pose)
        target = layout(softmaps.preprocess(
            softmaps.make_mesh(m.V * [-1.0, 1.0, 1.0], m.F[:, ::-1], name=f"mirrored {pose}"),
            args.patches))
        xt = target.mesh.V[target.patches.centers, 0]
        base = build_program(source, target, beta=params.beta,
                             garbage_factor=params.garbage_factor)
        for variant in args.phi:
            mode, kw = parse_phi(variant)
            phi = descriptor_distances(source, target, mode, **kw)
            maps = {0: default_map(Program(phi, base.source, base.target, base.beta), params)}
            for K in args.refine:
                maps[K] = softmaps.soft_map(source, target, phi_mode=mode, refine=K,
                                            refine_method=args.refine_method, **kw).A
            for K, A in maps.items():
                R = A / A.sum(axis=1, keepdims=True)
                same = (R * (np.sign(xt)[None, :] == np.sign(xs)[:, None])).sum(axis=1)
                lesser = np.minimum(same, 1.0 - same)[limb]
                rows.append(dict(target=f"mirror image of pose {pose}", phi=variant,
                                 refine=K, refine_method=args.refine_method if K else None,
                                 n=args.patches, limb_patches=int(limb.sum()),
                                 min_share=float(lesser.min()),
                                 mean_share=float(lesser.mean()),
                                 sharp=float(sharpness_ratio(A))))
                print(rows[-1], flush=True)
    lines = [f"N = {args.patches} patches"
             + ("" if args.layout == "package" else " (ordinary farthest-point layouts)")
             + "; source: the figure in pose a; soft maps at the "
             "package defaults; share of a limb patch's mass on its lesser side of the "
             "symmetry plane", "",
             "| target | Phi | refinement rounds | limb patches | sharpness / uniform | "
             "lesser side, min | lesser side, mean |", "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['target']} | {r['phi']} | {r.get('refine', 0)}"
              f"{' ' + r['refine_method'] if r.get('refine_method') else ''} | {r['limb_patches']} | "
              f"{r['sharp']:.2f} | {r['min_share']:.3f} | {r['mean_share']:.3f} |"
              for r in rows]
    text = "\n".join(lines)
    print("\n" + text)
    for path in write_results(out, rows, text):
        print(f"wrote {path}")
    return 0


def write_map_table(rows: list, out: Path, head: str) -> int:
    """Means per set and Phi variant (markdown at ``out``, the rows beside it)."""
    lines = [f"{head}; soft maps at the package defaults; means over pairs", "",
             "| set | Phi | pairs | E_av | E_max | sharpness / uniform | sym. expected "
             "geodesic error | ratio to uniform | softmax(-Phi) ratio, same sharpness | "
             "mass within 0.1 | argmax point error | CPU seconds (Phi + solves) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for set_name in dict.fromkeys(r["set"] for r in rows):
        for phi in dict.fromkeys(r["phi"] for r in rows if r["set"] == set_name):
            sel = [r for r in rows if r["set"] == set_name and r["phi"] == phi]
            m = {k: np.mean([r.get(k, np.nan) for r in sel])
                 for k in MAP_KEYS + ("softmax_ratio",)}
            lines.append(f"| {set_name} | {phi} | {len(sel)} | {m['E_av']:.3f} | "
                         f"{m['E_max']:.3f} | {m['sharp']:.2f} | {m['err']:.3f} | "
                         f"{m['ratio']:.3f} | {m['softmax_ratio']:.3f} | {m['mass01']:.3f} | "
                         f"{m['point_err']:.3f} | "
                         + ("-" if np.isnan(m["cpu_seconds"]) else f"{m['cpu_seconds']:.1f}")
                         + " |")
    text = "\n".join(lines)
    print("\n" + text)
    for path in write_results(out, rows, text):
        print(f"wrote {path}")
    return 0


def proxy_study(args, data: Path, out: Path) -> int:
    """softmax(-Phi) at a fixed sharpness per descriptor setting and Phi mode; table at ``out``."""
    sets = [("FAUST", "faust_r5k", FAUST[:2]), ("TOSCA", "tosca_r5k", TOSCA),
            ("gorilla/man/woman", "tosca_r5k", NONISO[:2])]
    ratios: dict = {}
    for set_name, folder, pairs in sets:
        for a, b in pairs:
            S, T = (softmaps.preprocess(data / folder / "meshes" / f"{m}.off", args.patches)
                    for m in (a, b))
            direct, sym, dist = ground_truth(data / folder / "gt", a, b, S, T)
            sl, tl = S.patches.labels, T.patches.labels
            specs = {k: (S.spectrum, T.spectrum) if k == 100 else
                     (spectrum(S.mesh.V, S.mesh.F, k), spectrum(T.mesh.V, T.mesh.F, k))
                     for k in sorted({s[1] for s in SETTINGS})}
            for kind, k, var in SETTINGS:
                sa, sb = specs[k]
                if kind == "wks":
                    x, y = wks(sa, 100, var), wks(sb, 100, var)
                else:
                    x, y = hks(sa, 100), hks(sb, 100)
                mean = patch_distance_matrix(x, sl, y, tl)
                energy = energy_distance_matrix(mean, patch_self_distances(x, sl),
                                                patch_self_distances(y, tl))
                for mode, phi in (("mean", mean), ("energy", energy)):
                    P = softmax_matched(phi, args.sharpness)
                    r = expected_geodesic_error(P, sl, T.mesh, T.patches, direct,
                                                symmetric_targets=sym[:, 1], distances=dist)
                    name = f"{kind.upper()} {k} eigenpairs" + (
                        "" if var is None else f", variance {var:g}")
                    ratios.setdefault((name, mode), {}).setdefault(set_name, []).append(r.ratio)
            print(f"done {a} -> {b}", file=sys.stderr, flush=True)
    lines = [f"N = {args.patches}; softmax(-Phi) at sharpness {args.sharpness:g} x uniform; "
             "symmetry-aware expected geodesic error / uniform map's (lower is better)", "",
             "| descriptor | Phi | " + " | ".join(s[0] for s in sets) + " |",
             "|---|---|" + "---|" * len(sets)]
    rows = []
    for (name, mode), per in ratios.items():
        lines.append(f"| {name} | {mode} | "
                     + " | ".join(f"{np.mean(per[s[0]]):.3f}" for s in sets) + " |")
        rows.append(dict(descriptor=name, phi=mode, n=args.patches, sharpness=args.sharpness,
                         mean_ratio={s[0]: float(np.mean(per[s[0]])) for s in sets},
                         ratios={s[0]: [float(r) for r in per[s[0]]] for s in sets}))
    text = "\n".join(lines)
    print(text)
    for path in write_results(out, rows, text):
        print(f"wrote {path}")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data",
                    default=os.environ.get("SOFTMAPS_DATA", HERE.parents[1] / "shared" / "data"),
                    help="folder with faust_r5k/ and tosca_r5k/ (default: $SOFTMAPS_DATA)")
    ap.add_argument("-n", "--patches", type=int, default=40)
    ap.add_argument("--sharpness", type=float, default=10.0,
                    help="proxy study: sharpness of the softmax (x uniform)")
    ap.add_argument("--maps", action="store_true",
                    help="solve soft maps at the package defaults for each --phi")
    ap.add_argument("--layout", choices=["package", "plain"], default="package",
                    help="with --mirror: the package's patches (mirror pairs on the exactly "
                         "symmetric figure) or ordinary farthest-point samples")
    ap.add_argument("--mirror", action="store_true",
                    help="mass on both sides of the symmetry plane of the built-in figure")
    ap.add_argument("--phi", nargs="+", default=["mean", "geodesic", "mean+geodesic"],
                    help="with --maps or --mirror: phi_mode values, each optionally @W "
                         "(geodesic_weight)")
    ap.add_argument("--refine", nargs="+", type=int, default=[], metavar="K",
                    help="with --mirror: also the maps with K refinement rounds, for each K")
    ap.add_argument("--refine-method", default=softmaps.params.DEFAULT_REFINE_METHOD,
                    choices=softmaps.params.REFINE_METHODS,
                    help="with --refine: the refinement method (default: %(default)s)")
    ap.add_argument("--sets", nargs="+", default=None,
                    help="with --maps: keep only sets whose name or folder contains one of these")
    ap.add_argument("--pairs-per-set", type=int, default=None, metavar="K",
                    help="with --maps: only the first K pairs of each set")
    ap.add_argument("--from-json", nargs="+", default=None, metavar="FILE",
                    help="with --maps: only merge the rows of other runs into the table at --out")
    ap.add_argument("--out", default=None,
                    help="markdown table (default benchmarks/results/study_descriptors.md, with "
                         "--maps study_geodesic.md, with --mirror study_geodesic_mirror.md); "
                         "the rows go to the same name with .json")
    args = ap.parse_args()
    default = ("study_geodesic_mirror.md" if args.mirror else
               "study_geodesic.md" if args.maps else "study_descriptors.md")
    out = Path(args.out or RESULTS / default)
    if out.suffix != ".md":
        raise SystemExit(f"--out names the markdown table (.md), got {out}")
    if args.mirror:
        return mirror_study(args, out)
    data = Path(args.data)
    if args.maps and args.from_json:
        return map_study(args, data, out)
    if not (data / "faust_r5k").is_dir():
        print(f"no data under {data}; set --data or SOFTMAPS_DATA", file=sys.stderr)
        return 1
    return (map_study if args.maps else proxy_study)(args, data, out)


if __name__ == "__main__":
    sys.exit(main())
