"""Which descriptor and Phi carry the most correspondence information (a cheap proxy).

No program is solved: for each descriptor setting (WKS with 50/100/200 eigenpairs and band
variance 3/6/12, HKS with 100/200 eigenpairs) and each Phi mode (the paper's mean L1 difference,
the energy distance), the softmax of -Phi tuned to a fixed sharpness (10 x uniform, about what
the soft maps of the default lambda reach at N = 40) is scored by the symmetry-aware expected
geodesic error relative to the uniform map's. Means over the pairs of each set of ``table1.py``
(FAUST: first 2, TOSCA within class: 5, gorilla/man/woman: first 2). Writes the table to
``--out`` (default ``benchmarks/results/study_descriptors.md``) and its rows, with the ratio of
every pair, beside it (``.json``), each replaced atomically.

    python benchmarks/study_descriptors.py [-n 40] [--sharpness 10] [--data DIR] [--out FILE.md]
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import softmaps  # noqa: E402
from softmaps.descriptors import (energy_distance_matrix, hks, patch_distance_matrix,  # noqa: E402
                                  patch_self_distances, wks)
from softmaps.evaluate import expected_geodesic_error  # noqa: E402
from softmaps.spectral import spectrum  # noqa: E402
from table1 import (FAUST, NONISO, RESULTS, TOSCA, ground_truth, softmax_matched,  # noqa: E402
                    write_results)

SETTINGS = [("wks", 50, 6.0), ("wks", 100, 3.0), ("wks", 100, 6.0), ("wks", 100, 12.0),
            ("wks", 200, 6.0), ("hks", 100, None), ("hks", 200, None)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.environ.get("SOFTMAPS_DATA", HERE.parents[1] / "shared" / "data"),
                    help="folder with faust_r5k/ and tosca_r5k/ (default: $SOFTMAPS_DATA)")
    ap.add_argument("-n", "--patches", type=int, default=40)
    ap.add_argument("--sharpness", type=float, default=10.0)
    ap.add_argument("--out", default=RESULTS / "study_descriptors.md",
                    help="markdown table (default benchmarks/results/study_descriptors.md); the "
                         "rows go to the same name with .json")
    args = ap.parse_args()
    out = Path(args.out)
    if out.suffix != ".md":
        raise SystemExit(f"--out names the markdown table (.md), got {out}")
    data = Path(args.data)
    if not (data / "faust_r5k").is_dir():
        print(f"no data under {data}; set --data or SOFTMAPS_DATA", file=sys.stderr)
        return 1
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
                x, y = (wks(sa, 100, var), wks(sb, 100, var)) if kind == "wks" else (hks(sa, 100), hks(sb, 100))
                mean = patch_distance_matrix(x, sl, y, tl)
                energy = energy_distance_matrix(mean, patch_self_distances(x, sl), patch_self_distances(y, tl))
                for mode, phi in (("mean", mean), ("energy", energy)):
                    P = softmax_matched(phi, args.sharpness)
                    r = expected_geodesic_error(P, sl, T.mesh, T.patches, direct,
                                                symmetric_targets=sym[:, 1], distances=dist)
                    name = f"{kind.upper()} {k} eigenpairs" + ("" if var is None else f", variance {var:g}")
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


if __name__ == "__main__":
    sys.exit(main())
