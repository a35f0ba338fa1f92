"""How soft-map quality depends on lambda / lambda*, Phi, the descriptor, beta and N.

For the pairs of ``table1.py`` (FAUST humans, TOSCA within-class pairs, gorilla/man/woman),
solves the automatic program (lambda*) and the fixed-lambda program at fractions of lambda*,
for each Phi variant, and records Eq. (5) E_av, sharpness relative to uniform, the
symmetry-aware expected geodesic error and its ratio to the uniform map's, beside the softmax of
-Phi tuned to the same sharpness (the baseline to beat). Writes one JSON row per map to
``--out`` (default ``benchmarks/results/study_quality.json``, rewritten atomically after each
pair), the summary table beside it (``.md``) and, with ``--plot``, error and sharpness against
lambda / lambda* per set (``.png``).

    python benchmarks/study_quality.py [-n 40] [--fractions 1 0.5 0.2 0.1] [--phi wks:mean wks:energy]
        [--beta 1e-3] [--quick] [--cache DIR] [--out benchmarks/results/study_quality.json] [--plot]
    python benchmarks/study_quality.py --from-json run1.json run2.json --plot    # merge runs

Phi variants are ``DESCRIPTOR:MODE[:rowcol]`` with DESCRIPTOR one of wks, hks, wks+hks (the two
descriptors' Phi matrices, each divided by its standard deviation, summed), MODE ``mean``
(the paper's) or ``energy``, and ``rowcol`` to subtract half of each row's and each column's
minimum (a normalisation that gives every patch a zero-cost partner).
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import softmaps  # noqa: E402
from softmaps.descriptors import (energy_distance_matrix, hks, patch_distance_matrix,  # noqa: E402
                                  patch_self_distances)
from softmaps.program import Program, make_graph  # noqa: E402
from softmaps.pipeline import map_from_solution  # noqa: E402
from softmaps.solvers import solve  # noqa: E402
from table1 import (FAUST, NONISO, RESULTS, TOSCA, ground_truth, metrics,  # noqa: E402
                    select_sets, softmax_matched, write_results)

SETS = [("FAUST humans", "faust_r5k", FAUST), ("TOSCA within class", "tosca_r5k", TOSCA),
        ("gorilla/man/woman", "tosca_r5k", NONISO)]


def descriptor_phi(S, T, descriptor: str, mode: str) -> np.ndarray:
    """Phi ``(N1, N2)`` for one descriptor (wks, hks) or their normalised sum (wks+hks)."""
    parts = []
    for name in descriptor.split("+"):
        if name == "wks":
            x, y = S.descriptor, T.descriptor
        elif name == "hks":
            x, y = hks(S.spectrum, 100), hks(T.spectrum, 100)
        else:
            raise SystemExit(f"unknown descriptor {name}")
        sl, tl = S.patches.labels, T.patches.labels
        phi = patch_distance_matrix(x, sl, y, tl)
        if mode == "energy":
            phi = energy_distance_matrix(phi, patch_self_distances(x, sl), patch_self_distances(y, tl))
        parts.append(phi if len(descriptor.split("+")) == 1 else phi / phi.std())
    return np.sum(parts, axis=0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.environ.get("SOFTMAPS_DATA", HERE.parents[1] / "shared" / "data"),
                    help="folder with faust_r5k/ and tosca_r5k/ (default: $SOFTMAPS_DATA)")
    ap.add_argument("-n", "--patches", type=int, default=40)
    ap.add_argument("--fractions", type=float, nargs="+", default=[1.0, 0.5, 0.3, 0.2, 0.1, 0.05],
                    help="lambda / lambda* (1 = the automatic program's map)")
    ap.add_argument("--phi", nargs="+", default=["wks:mean", "wks:energy"])
    ap.add_argument("--beta", type=float, default=softmaps.program.DEFAULT_BETA)
    ap.add_argument("--solver", default="fast")
    ap.add_argument("--quick", action="store_true", help="one pair per set")
    ap.add_argument("--sets", nargs="+", default=None, help="keep only sets whose name or folder contains one of these words")
    ap.add_argument("--cache", default=None, help="folder for preprocessed shapes (pickles)")
    ap.add_argument("--out", default=RESULTS / "study_quality.json",
                    help="JSON rows (default benchmarks/results/study_quality.json); the summary "
                         "goes to the same name with .md, the plot with .png")
    ap.add_argument("--plot", action="store_true")
    ap.add_argument("--from-json", nargs="+", default=None, metavar="FILE",
                    help="only merge the rows of other runs into --out, summarise them and, "
                         "with --plot, plot them")
    args = ap.parse_args()
    if args.from_json:
        rows = [r for f in args.from_json for r in json.loads(Path(f).read_text())]
        finish(rows, Path(args.out), args.plot)
        return 0
    data = Path(args.data)
    if not (data / "faust_r5k").is_dir():
        print(f"no data under {data}; set --data or SOFTMAPS_DATA", file=sys.stderr)
        return 1
    n = args.patches

    def shape(folder, name):
        path = None if args.cache is None else Path(args.cache) / f"{name}_{n}.pkl"
        if path is not None and path.exists():
            return pickle.loads(path.read_bytes())
        s = softmaps.preprocess(data / folder / "meshes" / f"{name}.off", n)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(pickle.dumps(s))
        return s

    rows = []
    out = Path(args.out)
    if out.suffix != ".json":
        raise SystemExit(f"--out names the JSON rows (.json), got {out}")
    for set_name, folder, pairs in select_sets(SETS, args.sets):
        for a, b in pairs[:1] if args.quick else pairs:
            S, T = shape(folder, a), shape(folder, b)
            direct, sym, dist = ground_truth(data / folder / "gt", a, b, S, T)
            g1 = make_graph(S.patches.n_patches, S.patches.edges, S.patches.lengths)
            g2 = make_graph(T.patches.n_patches, T.patches.edges, T.patches.lengths)
            for variant in args.phi:
                desc, mode, *norm = variant.split(":")
                phi = descriptor_phi(S, T, desc, mode)
                if norm == ["rowcol"]:
                    phi = phi - 0.5 * (phi.min(axis=1, keepdims=True) + phi.min(axis=0, keepdims=True))
                elif norm:
                    raise SystemExit(f"unknown Phi normalisation {norm}")
                prog = Program(phi, g1, g2, args.beta)
                t = time.perf_counter()
                auto = solve(prog, None, solver=args.solver)
                A_auto, lam_star, _ = map_from_solution(prog, auto, None)
                t_auto = time.perf_counter() - t
                for frac in args.fractions:
                    if frac == 1.0:
                        A, secs = A_auto, t_auto
                    else:
                        t = time.perf_counter()
                        res = solve(prog, frac * lam_star, solver=args.solver)
                        A, _, _ = map_from_solution(prog, res, frac * lam_star)
                        secs = time.perf_counter() - t
                    for method, M in (("soft map", A),
                                      ("softmax(-Phi), same sharpness",
                                       softmax_matched(prog.phi, softmaps.evaluate.sharpness_ratio(A)))):
                        r = metrics(M, S, T, direct, sym, dist)
                        r.update(set=set_name, pair=f"{a} -> {b}", phi=variant, fraction=frac,
                                 lambda_star=lam_star, beta=args.beta, n=n, method=method,
                                 seconds=secs if method == "soft map" else None)
                        rows.append(r)
                    sm, sx = rows[-2], rows[-1]
                    print(f"{set_name:18s} {a:>12s}->{b:<12s} {variant:11s} l/l* {frac:4.2f} "
                          f"sharp {sm['sharp']:6.2f} E_av {sm['E_av']:.3f} ratio {sm['ratio']:.3f} "
                          f"(softmax {sx['ratio']:.3f}, E_av {sx['E_av']:.3f}) {secs:5.1f} s",
                          flush=True)
            write_results(out, rows)   # after each pair: a stopped run keeps what it did
    finish(rows, out, args.plot)
    return 0


def finish(rows: list, out: Path, with_plot: bool) -> None:
    """Write the rows and their summary table beside ``out`` (and the plot)."""
    text = summary(rows)
    print("\n" + text)
    for path in write_results(out, rows, text):
        print(f"wrote {path}")
    if with_plot:
        plot(rows, out.with_suffix(".png"))
        print(f"wrote {out.with_suffix('.png')}")


def summary(rows: list) -> str:
    """Means over the pairs of each set, per Phi variant, beta and lambda fraction (markdown)."""
    keys = sorted({(r["set"], r["phi"], r["beta"], r["fraction"], r["method"]) for r in rows},
                  key=lambda k: (k[0], k[1], k[2], -k[3], k[4]))
    n = sorted({r["n"] for r in rows})
    lines = [f"N = {', '.join(map(str, n))} patches; means over the pairs of each set; ratio = "
             "symmetry-aware expected geodesic error / the uniform map's (lower is better)", "",
             "| set | Phi | beta | lambda/lambda* | method | pairs | sharpness | E_av | "
             "ratio to uniform |",
             "|---|---|---|---|---|---|---|---|---|"]
    for key in keys:
        sel = [r for r in rows if (r["set"], r["phi"], r["beta"], r["fraction"], r["method"]) == key]
        lines.append(f"| {key[0]} | {key[1]} | {key[2]:g} | {key[3]:g} | {key[4]} | {len(sel)} | "
                     f"{np.mean([r['sharp'] for r in sel]):.2f} | "
                     f"{np.mean([r['E_av'] for r in sel]):.3f} | "
                     f"{np.mean([r['ratio'] for r in sel]):.3f} |")
    return "\n".join(lines)


def plot(rows: list, path: Path) -> None:
    """Error ratio and sharpness against lambda / lambda*, one column per set."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sets = list(dict.fromkeys(r["set"] for r in rows))
    fig, axes = plt.subplots(2, len(sets), figsize=(4.2 * len(sets), 6.5), squeeze=False)
    for c, s in enumerate(sets):
        for variant in dict.fromkeys(r["phi"] for r in rows):
            for method, style in (("soft map", "-o"), ("softmax(-Phi), same sharpness", ":x")):
                sel = [r for r in rows if r["set"] == s and r["phi"] == variant and r["method"] == method]
                fr = sorted({r["fraction"] for r in sel})
                if not fr:
                    continue
                mean = lambda k: [np.mean([r[k] for r in sel if r["fraction"] == f]) for f in fr]  # noqa: E731
                axes[0, c].plot(fr, mean("ratio"), style, label=f"{variant} {method}")
                if method == "soft map":
                    axes[1, c].plot(fr, mean("sharp"), style, label=variant)
        axes[0, c].set_title(s)
        axes[0, c].set_ylabel("sym. expected error / uniform")
        axes[1, c].set_ylabel("sharpness / uniform")
        for ax in axes[:, c]:
            ax.set_xscale("log")
            ax.set_xlabel("lambda / lambda*")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
