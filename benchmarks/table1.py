"""Table 1 of the paper on FAUST and TOSCA pairs, with baselines (run by hand; not a test).

For pairs of FAUST humans, TOSCA within-class pairs and the non-isometric gorilla/man/woman
group, computes soft maps with the package defaults and reports, for each method:
Eq. (5) E_av / E_max (direct and left-right symmetric ground truth), scaled sharpness E_S
(permutation = 1), sharpness relative to uniform, symmetry-aware expected geodesic error and its
ratio to the uniform map's, and the mean geodesic error of the argmax point map.

Methods: this project's soft map with the package defaults (lambda = DEFAULT_LAMBDA_SCALE x lambda*) and with
the paper's recipe (lambda = lambda*, ``--recipes`` picks); the uniform map; softmax(-Phi / tau) with tau chosen to match
the soft map's sharpness; POT's entropic Gromov-Wasserstein coupling on the same patches
(geodesic distances between patch centres, patch-area marginals); Blended Intrinsic Maps point
maps shipped with the data (gorilla/man/woman only) and functional maps refined by ZoomOut
(pyfmaps, optional: `pip install pyfmaps`), both converted to soft maps by counting. With
``--refine K ...``, the soft map (defaults) with K refinement rounds (``soft_map(refine=K)``,
:mod:`softmaps.refine`). The *oracle floor* (reporting only, from the ground truth) sends each
source patch wholly to the target patch that minimises the symmetry-aware expected geodesic
error of its ground-truth points: no map on these patches has a lower expected error.

    python benchmarks/table1.py [--data DIR] [-n 80] [--solver fast] [--quick]
        [--sets faust tosca gorilla] [--recipes defaults paper] [--refine 0 1 2]
        [--out benchmarks/results/table1.md]
    python benchmarks/table1.py --from-json run1.json run2.json    # merge runs into one table

The data folder (``--data``, else ``$SOFTMAPS_DATA``) holds ``faust_r5k`` and ``tosca_r5k``, each
with ``meshes/*.off`` and ``gt/*.vts``. Writes the table to ``--out`` (markdown, default
``benchmarks/results/table1.md``) and its rows beside it (``.json``), each replaced atomically.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import softmaps
from softmaps.evaluate import (PointDistances, argmax_point_map, expected_geodesic_error,
                               point_map_errors, pointmap_to_softmap, read_map, read_vts,
                               scaled_sharpness, sharpness_ratio, to_mesh_indices,
                               validation_scores)
from softmaps.params import DEFAULT_LAMBDA_SCALE, DEFAULT_PATCHES, PAPER_RECIPE
from softmaps.solvers import SOLVERS

FAUST = [("tr_reg_000", "tr_reg_005"), ("tr_reg_010", "tr_reg_015"), ("tr_reg_000", "tr_reg_020"),
         ("tr_reg_030", "tr_reg_045")]
TOSCA = [("cat0", "cat1"), ("dog0", "dog1"), ("horse0", "horse5"), ("wolf0", "wolf1"),
         ("centaur0", "centaur1")]
# Pairs with a shipped BIM map (gorilla vs. humans is the non-isometric case).
NONISO = [("8_gorilla_01", "8_man_01"), ("8_woman_01", "8_gorilla_01"), ("8_gorilla_01", "8_woman_02"),
          ("8_woman_01", "8_woman_02")]


RESULTS = Path(__file__).resolve().parent / "results"


def write_atomic(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename, so
    that an interrupted run never leaves a half-written result file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_results(stem: Path, rows, markdown: str | None = None) -> list[Path]:
    """``stem.json`` (the rows) and, given a table, ``stem.md``, both replaced atomically
    (a ``.md`` or ``.json`` ending of ``stem`` is dropped first; other dots stay:
    ``x0.4`` gives ``x0.4.md``)."""
    stem = Path(stem)
    if stem.suffix in (".md", ".json"):
        stem = stem.with_suffix("")
    out = [write_atomic(stem.with_name(stem.name + ".json"), json.dumps(rows, indent=1) + "\n")]
    if markdown is not None:
        out.append(write_atomic(stem.with_name(stem.name + ".md"),
                                markdown.rstrip("\n") + "\n"))
    return out


def ground_truth(gt: Path, a: str, b: str, S, T):
    """Direct and left-right symmetric ground-truth pairs of ``a -> b`` (mesh vertex ids of the
    preprocessed shapes ``S``, ``T``) and the target distances both need."""
    xs = read_vts(gt / f"{a}.vts", S.mesh.n_vertices)
    direct, sym = (to_mesh_indices(np.stack([xs, read_vts(gt / f"{b}{ext}", T.mesh.n_vertices)], 1),
                                   S.mesh, T.mesh) for ext in (".vts", ".sym.vts"))
    dist = PointDistances(T.mesh, T.patches, np.concatenate([direct[:, 1], sym[:, 1]]))
    return direct, sym, dist


def select_sets(sets: list, words) -> list:
    """The sets whose name or folder contains one of ``words`` (all when ``words`` is empty)."""
    if not words:
        return sets
    return [s for s in sets if any(w.lower() in f"{s[0]} {s[1]}".lower() for w in words)]


def softmax_matched(phi: np.ndarray, target_ratio: float) -> np.ndarray:
    """softmax(-Phi / tau) over all entries with tau bisected to the given sharpness ratio."""
    z = (phi - phi.min()) / (phi.std() + 1e-300)
    lo, hi = 1e-4, 1e4
    for _ in range(200):
        tau = np.sqrt(lo * hi)
        P = np.exp(-z / tau)
        P /= P.sum()
        if sharpness_ratio(P) > target_ratio:
            lo = tau
        else:
            hi = tau
    return P


def entropic_gw(S, T, eps: float) -> np.ndarray:
    import ot

    C1 = S.center_distances[:, S.patches.centers]
    C2 = T.center_distances[:, T.patches.centers]
    C1 = 0.5 * (C1 + C1.T)
    C2 = 0.5 * (C2 + C2.T)
    p, q = S.patches.areas / S.patches.areas.sum(), T.patches.areas / T.patches.areas.sum()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        G = ot.gromov.entropic_gromov_wasserstein(C1, C2, p, q, "square_loss", epsilon=eps,
                                                  max_iter=2000)
    return G / G.sum()


def zoomout_softmap(S, T):
    """pyFM functional map (WKS, orientation term) refined by ZoomOut, counted into a soft map.

    pyFM's point map goes from target vertices to source vertices, so it is counted as the
    backward map. Returns None when pyfmaps is not installed.
    """
    try:
        from pyFM.functional import FunctionalMapping
        from pyFM.mesh import TriMesh
    except ImportError:
        return None
    model = FunctionalMapping(TriMesh(S.mesh.V, S.mesh.F), TriMesh(T.mesh.V, T.mesh.F))
    model.preprocess(n_descr=100, descr_type="WKS", subsample_step=5, k_process=200)
    model.fit(K=(35, 35), w_descr=1e0, w_lap=1e-2, w_dcomm=1e-1, w_orient=1e-1)
    FM = model.zoomout_refine(nit=15, step=5)
    p21 = np.asarray(model.get_p2p(FM=FM))
    return pointmap_to_softmap(S.patches.labels, T.patches.labels, backward=p21)


def oracle_floor(S, T, pairs, sym_pairs, dist) -> np.ndarray:
    """Each source patch sent wholly to the target patch with the least symmetry-aware expected
    geodesic error over its ground-truth points (patch-area rows; rows without ground truth
    uniform): the floor of that error over all soft maps on these patches."""
    D = np.minimum(dist.patch_mean[dist.rows(pairs[:, 1])],
                   dist.patch_mean[dist.rows(sym_pairs[:, 1])])
    N1, N2 = S.patches.n_patches, T.patches.n_patches
    cost = np.zeros((N1, N2))
    np.add.at(cost, S.patches.labels[pairs[:, 0]], D)
    seen = np.zeros(N1, bool)
    seen[S.patches.labels[pairs[:, 0]]] = True
    A = np.full((N1, N2), 1.0 / N2)
    A[seen] = 0.0
    A[np.flatnonzero(seen), cost[seen].argmin(axis=1)] = 1.0
    A *= (S.patches.areas / S.patches.areas.sum())[:, None]
    return A / A.sum()


def metrics(A, S, T, pairs, sym_pairs, dist, dist_sym=None) -> dict:
    sl = S.patches.labels
    v = validation_scores(A, sl, T.patches.labels, [pairs, sym_pairs])
    rep = expected_geodesic_error(A, sl, T.mesh, T.patches, pairs,
                                  symmetric_targets=sym_pairs[:, 1], distances=dist)
    pm = argmax_point_map(A, sl, T.patches.centers)
    pe = point_map_errors(pm, pairs, T.mesh, symmetric_targets=sym_pairs[:, 1])
    return dict(E_av=v.E_av, E_max=v.E_max, E_S=scaled_sharpness(A),
                sharp=sharpness_ratio(A), err=rep.error, ratio=rep.ratio,
                mass01=rep.mass_within[0.1], point_err=float(pe.mean()))


def main() -> int:
    here = Path(__file__).resolve().parents[1]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.environ.get("SOFTMAPS_DATA", here.parent / "shared" / "data"),
                    help="folder with faust_r5k/ and tosca_r5k/ (default: $SOFTMAPS_DATA)")
    ap.add_argument("-n", "--patches", type=int, default=None)
    ap.add_argument("--solver", default="fast", choices=SOLVERS,
                    help="solver of the soft maps (default fast, the package default)")
    ap.add_argument("--gw-eps", type=float, default=2e-3)
    ap.add_argument("--beta", type=float, default=softmaps.program.DEFAULT_BETA,
                    help="beta of the soft maps (default: the package default)")
    ap.add_argument("--quick", action="store_true", help="one pair per set")
    ap.add_argument("--pairs-per-set", type=int, default=None, metavar="K",
                    help="only the first K pairs of each set")
    ap.add_argument("--first-pair", type=int, default=0, metavar="I",
                    help="skip the first I pairs of each set")
    ap.add_argument("--from-json", nargs="+", default=None, metavar="FILE",
                    help="only merge the JSON rows of other runs into one table at --out")
    ap.add_argument("--sets", nargs="+", default=None,
                    help="keep only sets whose name or folder contains one of these words")
    ap.add_argument("--no-zoomout", action="store_true", help="skip the pyFM + ZoomOut baseline")
    ap.add_argument("--recipes", nargs="+", default=["defaults", "paper"],
                    choices=["defaults", "paper"],
                    help="soft maps to compute: package defaults and/or the paper's recipe")
    ap.add_argument("--refine", nargs="+", type=int, default=[], metavar="K",
                    help="also the soft map (defaults) with K refinement rounds, for each K")
    ap.add_argument("--refine-method", default=softmaps.params.DEFAULT_REFINE_METHOD,
                    choices=softmaps.params.REFINE_METHODS,
                    help="refinement method of the --refine rows (default: %(default)s)")
    ap.add_argument("--distortion-limit", type=float, default=None, metavar="D",
                    help="for the study of the spectral rounds: solve a round only below this "
                         "distortion (default softmaps.refine.SPECTRAL_DISTORTION_LIMIT; inf: "
                         "every round)")
    ap.add_argument("--no-oracle", action="store_true", help="skip the oracle floor row")
    ap.add_argument("--out", default=RESULTS / "table1.md",
                    help="markdown table (default benchmarks/results/table1.md); the rows go "
                         "to the same name with .json")
    args = ap.parse_args()
    if args.from_json:
        rows = [r for f in args.from_json for r in json.loads(Path(f).read_text())]
        if args.patches:   # rows of runs that did not record their N and solver
            for r in rows:
                r.setdefault("n", args.patches)
                r.setdefault("solver", args.solver)
        sets = [(r["set"],) for r in rows]
        n = args.patches or _common(rows, "n")
        solver = _common(rows, "solver") or (args.solver if args.patches else None)
        k = len(args.from_json)
        head = f"merged from {k} run{'s' if k > 1 else ''}" + (
            f", N = {n} patches, solver {solver}" if n and solver else "")
        write_table(rows, sets, head, Path(args.out))
        return 0
    if args.distortion_limit is not None:
        from softmaps import refine as refine_module

        refine_module.SPECTRAL_DISTORTION_LIMIT = args.distortion_limit
    data = Path(args.data)
    if not (data / "faust_r5k").is_dir():
        print(f"no data under {data}; set --data or SOFTMAPS_DATA", file=sys.stderr)
        return 1
    n = args.patches or DEFAULT_PATCHES.get(args.solver, 80)
    sets = [("FAUST humans", "faust_r5k", FAUST), ("TOSCA within class", "tosca_r5k", TOSCA),
            ("gorilla/man/woman", "tosca_r5k", NONISO)]
    cache: dict = {}

    def shape(folder, name):
        key = (folder, name)
        if key not in cache:
            cache[key] = softmaps.preprocess(data / folder / "meshes" / f"{name}.off", n)
        return cache[key]

    rows = []
    sets = select_sets(sets, args.sets)
    k = 1 if args.quick else args.pairs_per_set
    for set_name, folder, pairs in sets:
        for a, b in pairs[args.first_pair:None if k is None else args.first_pair + k]:
            S, T = shape(folder, a), shape(folder, b)
            direct, sym, dist = ground_truth(data / folder / "gt", a, b, S, T)
            methods, seconds = {}, {}
            for recipe in args.recipes:
                kw = PAPER_RECIPE if recipe == "paper" else {}
                kw = {k: v for k, v in kw.items() if k != "descriptor"}  # shapes carry it
                t = time.perf_counter()
                sm = softmaps.soft_map(S, T, solver=args.solver, beta=args.beta, **kw)
                name = f"soft map ({'paper recipe' if recipe == 'paper' else 'defaults'})"
                seconds[name] = time.perf_counter() - t
                methods[name] = sm.A
                if recipe == args.recipes[0]:
                    methods["uniform"] = np.full(sm.A.shape, 1.0 / sm.A.size)
                    methods[f"softmax(-Phi), sharpness of {name}"] = softmax_matched(
                        sm.phi, sm.sharpness_ratio)
            for K in args.refine:
                t = time.perf_counter()
                sm = softmaps.soft_map(S, T, solver=args.solver, beta=args.beta, refine=K,
                                       refine_method=args.refine_method)
                name = f"soft map (defaults, {args.refine_method} refine {K})"
                seconds[name] = time.perf_counter() - t
                methods[name] = sm.A
                rounds = sm.metadata.get("refine", {}).get("rounds", [])
                skipped = sm.metadata.get("refine", {}).get("skipped", [])
                print(f"  refine {K}: " + "; ".join(
                    f"round {r['round']} {r['seconds']:.1f} s sharp {r['sharpness']:.2f} "
                    f"cycle {r['cycle_error']:.4f}{' (worse)' if r['worse'] else ''}"
                    + (f" distortion {r['distortion']:.3f}" if "distortion" in r else "")
                    for r in rounds) + "".join(
                    f"; round {r['round']} not solved (distortion {r['distortion']:.3f})"
                    for r in skipped), flush=True)
            if not args.no_oracle:
                methods["oracle floor (ground truth)"] = oracle_floor(S, T, direct, sym, dist)
            try:
                methods["entropic GW (POT)"] = entropic_gw(S, T, args.gw_eps)
            except Exception as exc:  # report, do not hide
                print(f"GW failed on {a}-{b}: {exc}", file=sys.stderr)
            if not args.no_zoomout:
                zo = zoomout_softmap(S, T)
                if zo is not None:
                    methods["pyFM + ZoomOut, counted"] = zo
            bim = data / folder / "reference_maps" / "BIM"
            if (bim / f"{a}_{b}.map").exists():
                fwd = read_map(bim / f"{a}_{b}.map", S.mesh.n_vertices, T.mesh.n_vertices)
                bwd = read_map(bim / f"{b}_{a}.map", T.mesh.n_vertices, S.mesh.n_vertices) \
                    if (bim / f"{b}_{a}.map").exists() else None
                methods["BIM [KLF11], counted"] = pointmap_to_softmap(
                    S.patches.labels, T.patches.labels, forward=fwd, backward=bwd)
            for m, A in methods.items():
                r = metrics(A, S, T, direct, sym, dist)
                r.update(set=set_name, pair=f"{a} -> {b}", method=m, seconds=seconds.get(m),
                         n=n, solver=args.solver)
                rows.append(r)
                print(f"{set_name:20s} {a:>12s} -> {b:<12s} {m:32s} E_av {r['E_av']:.3f} "
                      f"E_max {r['E_max']:.3f} E_S {r['E_S']:.3f} sharp {r['sharp']:.2f} "
                      f"err {r['err']:.3f} ratio {r['ratio']:.3f} point {r['point_err']:.3f}",
                      flush=True)

    write_table(rows, sets, f"N = {n} patches, solver {args.solver}", Path(args.out))
    return 0


def _common(rows: list, key: str):
    """The value of ``key`` shared by every row, else None."""
    values = {r.get(key) for r in rows}
    return values.pop() if len(values) == 1 else None


def write_table(rows: list, sets: list, head: str, out: Path) -> None:
    """Means over pairs per set and method, as markdown (``out``) and JSON rows (``out.json``)."""
    lines = [f"{head}; means over pairs. Soft map (defaults): lambda = "
             f"{DEFAULT_LAMBDA_SCALE:g} x lambda*; (paper recipe): lambda = "
             "lambda* (Appendix A).", "",
             "| set | method | pairs | E_av | E_max | E_S (perm. = 1) | sharpness / uniform | "
             "sym. expected geodesic error | ratio to uniform | mass within 0.1 | "
             "argmax point error | seconds |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for set_name in dict.fromkeys(s[0] for s in sets):
        for m in dict.fromkeys(r["method"] for r in rows if r["set"] == set_name):
            sel = [r for r in rows if r["set"] == set_name and r["method"] == m]
            mean = {k: np.mean([r[k] for r in sel]) for k in
                    ("E_av", "E_max", "E_S", "sharp", "err", "ratio", "mass01", "point_err")}
            secs = [r["seconds"] for r in sel if r.get("seconds") is not None]
            sec = f"{np.mean(secs):.1f}" if len(secs) == len(sel) else "-"
            lines.append(f"| {set_name} | {m} | {len(sel)} | {mean['E_av']:.3f} | "
                         f"{mean['E_max']:.3f} | {mean['E_S']:.3f} | {mean['sharp']:.2f} | "
                         f"{mean['err']:.3f} | {mean['ratio']:.3f} | {mean['mass01']:.3f} | "
                         f"{mean['point_err']:.3f} | {sec} |")
    text = "\n".join(lines)
    print("\n" + text)
    if out.suffix != ".md":
        raise SystemExit(f"--out names the markdown table (.md), got {out}")
    for path in write_results(out, rows, text):
        print(f"wrote {path}")


if __name__ == "__main__":
    sys.exit(main())
