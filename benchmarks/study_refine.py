"""Which refinement round settings help: accuracy on FAUST/TOSCA pairs, symmetry on a mirror.

For the first ``--pairs-per-set`` pairs of the FAUST and TOSCA within-class sets of
``table1.py``, the soft map at the package defaults and, for each variant, the map after one
refinement round (``soft_map(refine=1)``, :mod:`softmaps.refine`), scored as ``table1.py``
scores maps (E_av, sharpness relative to uniform, symmetry-aware expected geodesic error ratio
to uniform, argmax point error). A variant ``B/F/W`` sets the round's smallest sharpness weight
(``softmaps.refine.REFINE_BETA`` = B), its lambda factor (``REFINE_LAMBDA_FACTOR`` = F) and the
consistency weight (``refine_weight`` = W); the module constants are set for the run of the
variant and restored after. With ``--mirror``, also the built-in figure mapped onto its mirror
image (as ``study_descriptors.py --mirror``): the mean and minimum share of a limb patch's mass
on its lesser side of the symmetry plane.

    python benchmarks/study_refine.py [-n 40] [--pairs-per-set 2] [--mirror]
        [--variants 1e-2/0.5/1 1e-3/1/1] [--out benchmarks/results/study_refine.md]

Writes the table to ``--out`` and its rows beside it (``.json``), each replaced atomically.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import softmaps  # noqa: E402
import softmaps.refine as refine  # noqa: E402
from table1 import FAUST, RESULTS, TOSCA, ground_truth, metrics, write_results  # noqa: E402


def parse_variant(text: str) -> tuple[float, float, float]:
    """``B/F/W`` -> (round beta, lambda factor, weight)."""
    b, f, w = (float(x) for x in text.split("/"))
    return b, f, w


def refined(S, T, variant: tuple[float, float, float]):
    """One refinement round of the default map of ``S -> T`` under ``variant``."""
    saved = refine.REFINE_BETA, refine.REFINE_LAMBDA_FACTOR
    refine.REFINE_BETA, refine.REFINE_LAMBDA_FACTOR = variant[0], variant[1]
    try:
        return softmaps.soft_map(S, T, refine=1, refine_method="consistency",
                                 refine_weight=variant[2])
    finally:
        refine.REFINE_BETA, refine.REFINE_LAMBDA_FACTOR = saved


def mirror_shares(A: np.ndarray, xs: np.ndarray, xt: np.ndarray, limb: np.ndarray):
    """Mean and minimum share of each limb patch's mass on its lesser side."""
    R = A / A.sum(axis=1, keepdims=True)
    same = (R * (np.sign(xt)[None, :] == np.sign(xs)[:, None])).sum(axis=1)
    lesser = np.minimum(same, 1.0 - same)[limb]
    return float(lesser.mean()), float(lesser.min())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.environ.get("SOFTMAPS_DATA",
                                                     HERE.parents[1] / "shared" / "data"))
    ap.add_argument("-n", "--patches", type=int, default=40)
    ap.add_argument("--pairs-per-set", type=int, default=2)
    ap.add_argument("--variants", nargs="+", default=["1e-2/0.5/1", "1e-3/1/1"])
    ap.add_argument("--mirror", action="store_true")
    ap.add_argument("--out", default=RESULTS / "study_refine.md")
    args = ap.parse_args()
    out = Path(args.out)
    if out.suffix != ".md":
        raise SystemExit(f"--out names the markdown table (.md), got {out}")
    variants = [(v, parse_variant(v)) for v in args.variants]
    data, n, rows = Path(args.data), args.patches, []
    warnings.simplefilter("ignore", RuntimeWarning)
    if args.mirror:
        S = softmaps.preprocess(softmaps.example_shape("a"), n)
        m = softmaps.example_shape("a")
        T = softmaps.preprocess(softmaps.make_mesh(m.V * [-1.0, 1.0, 1.0], m.F[:, ::-1],
                                                   name="mirrored a"), n)
        xs, xt = S.mesh.V[S.patches.centers, 0], T.mesh.V[T.patches.centers, 0]
        limb = np.abs(xs) > 0.1
        maps = {"unrefined": softmaps.soft_map(S, T, refine=0)}
        maps.update((v, refined(S, T, p)) for v, p in variants)
        for v, sm in maps.items():
            mean, low = mirror_shares(sm.A, xs, xt, limb)
            rows.append(dict(set="mirror image of pose a", pair="a -> mirrored a", variant=v,
                             n=n, sharp=float(sm.sharpness_ratio), mirror_mean=mean,
                             mirror_min=low))
            print(rows[-1], flush=True)
        write_results(out, rows)
    if (data / "faust_r5k").is_dir():
        for set_name, folder, pairs in (("FAUST humans", "faust_r5k", FAUST),
                                        ("TOSCA within class", "tosca_r5k", TOSCA)):
            for a, b in pairs[:args.pairs_per_set]:
                S, T = (softmaps.preprocess(data / folder / "meshes" / f"{x}.off", n)
                        for x in (a, b))
                direct, sym, dist = ground_truth(data / folder / "gt", a, b, S, T)
                t = time.perf_counter()
                maps = {"unrefined": (softmaps.soft_map(S, T, refine=0), time.perf_counter() - t)}
                for v, p in variants:
                    t = time.perf_counter()
                    maps[v] = (refined(S, T, p), time.perf_counter() - t)
                for v, (sm, sec) in maps.items():
                    r = metrics(sm.A, S, T, direct, sym, dist)
                    r.update(set=set_name, pair=f"{a} -> {b}", variant=v, n=n, seconds=sec)
                    rows.append(r)
                    print(f"{set_name:20s} {a}->{b} {v:12s} sharp {r['sharp']:6.2f} "
                          f"E_av {r['E_av']:.3f} ratio {r['ratio']:.3f} "
                          f"point {r['point_err']:.3f} {sec:.0f} s", flush=True)
                write_results(out, rows)  # after each pair: a stopped run keeps what it did
    else:
        print(f"no data under {data}; only the mirror rows", file=sys.stderr)
    write_table(rows, out)
    return 0


def write_table(rows: list, out: Path) -> None:
    """Means per set and variant (markdown at ``out``, the rows beside it)."""
    lines = [f"N = {', '.join(str(v) for v in sorted({r['n'] for r in rows}))} patches; one "
             "refinement round per variant B/F/W (round sharpness weight at least B, lambda "
             "factor F, consistency weight W); means over pairs", "",
             "| set | variant | pairs | sharpness / uniform | E_av | ratio to uniform | "
             "argmax point error | seconds | mirror: lesser side, mean | min |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for s in dict.fromkeys(r["set"] for r in rows):
        for v in dict.fromkeys(r["variant"] for r in rows if r["set"] == s):
            sel = [r for r in rows if r["set"] == s and r["variant"] == v]

            def mean(key, fmt):
                vals = [r[key] for r in sel if r.get(key) is not None]
                return format(np.mean(vals), fmt) if vals else "-"
            lines.append(f"| {s} | {v} | {len(sel)} | {mean('sharp', '.2f')} | "
                         f"{mean('E_av', '.3f')} | {mean('ratio', '.3f')} | "
                         f"{mean('point_err', '.3f')} | {mean('seconds', '.0f')} | "
                         f"{mean('mirror_mean', '.3f')} | {mean('mirror_min', '.3f')} |")
    text = "\n".join(lines)
    print("\n" + text)
    for path in write_results(out, rows, text):
        print(f"wrote {path}")


if __name__ == "__main__":
    sys.exit(main())
