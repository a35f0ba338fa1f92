"""Distortion of the spectral refinement's first point map, per development pair.

For each pair of ``table1.py``'s sets, the unrefined default soft map at N patches and the
relative distortion ``delta`` (:func:`softmaps.refine.point_map_distortion`) of the point maps
of both starts of the first spectral round, ZoomOut from the map's functional map and from the
descriptor-preserving one: the round takes the smaller and compares it with
``softmaps.refine.SPECTRAL_DISTORTION_LIMIT`` before it is solved. Needs ``$SOFTMAPS_DATA``.

    python benchmarks/study_distortion.py [-n 80] [--sets faust tosca gorilla] [--data DIR]
        [--out benchmarks/results/study_distortion.md]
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
from softmaps.refine import (SPECTRAL_DISTORTION_LIMIT, descriptor_point_maps,  # noqa: E402
                             spectral_distances)
from table1 import FAUST, NONISO, RESULTS, TOSCA, select_sets, write_results  # noqa: E402

SETS = [("FAUST humans", "faust_r5k", FAUST), ("TOSCA within class", "tosca_r5k", TOSCA),
        ("gorilla/man/woman", "tosca_r5k", NONISO)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", "--patches", type=int, default=80)
    ap.add_argument("--sets", nargs="*", default=[], help="set names or folders to run")
    ap.add_argument("--out", type=Path, default=RESULTS / "study_distortion.md")
    ap.add_argument("--data", default=os.environ.get("SOFTMAPS_DATA", HERE.parents[1] / "shared"
                                                     / "data"),
                    help="folder with faust_r5k/ and tosca_r5k/ (default: $SOFTMAPS_DATA)")
    args = ap.parse_args()
    root = Path(args.data)
    if not (root / "faust_r5k").is_dir():
        print(f"no data under {root}; set --data or SOFTMAPS_DATA", file=sys.stderr)
        return 2
    rows = []
    for set_name, folder, pairs in select_sets(SETS, args.sets):
        for a, b in pairs:
            S, T = (softmaps.preprocess(root / folder / "meshes" / f"{m}.off", args.patches)
                    for m in (a, b))
            A = softmaps.soft_map(S, T, refine=0).A
            tau = 0.25 * (float(np.mean(S.patches.lengths)) + float(np.mean(T.patches.lengths)))
            sd = spectral_distances(A, S, T, None, tau, descriptor_point_maps(S, T))
            rows.append(dict(set=set_name, pair=f"{a} -> {b}", n=args.patches,
                             distortion=sd.distortion, start=sd.start,
                             soft_map=sd.distortions["soft map"],
                             descriptors=sd.distortions["descriptors"]))
            print(f"{set_name:20s} {a:>12s} -> {b:<12s} distortion {sd.distortion:.3f} "
                  f"({sd.start}; soft map {sd.distortions['soft map']:.3f}, descriptors "
                  f"{sd.distortions['descriptors']:.3f})", flush=True)
    lines = [f"N = {args.patches} patches; relative distortion of the first spectral round's "
             f"point maps from each start, and the start taken (limit "
             f"{SPECTRAL_DISTORTION_LIMIT:g})", "",
             "| set | pair | from the soft map | from the descriptors | taken |",
             "|---|---|---|---|---|"]
    lines += [f"| {r['set']} | {r['pair']} | {r['soft_map']:.3f} | {r['descriptors']:.3f} | "
              f"{r['distortion']:.3f} ({r['start']}) |" for r in rows]
    for path in write_results(args.out.with_suffix(""), rows, "\n".join(lines) + "\n"):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
