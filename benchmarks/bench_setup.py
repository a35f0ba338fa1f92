"""Two set-up costs of a map, each against its alternative in one process (run by hand).

Usage::

    python benchmarks/bench_setup.py            # FAUST tr_reg_000 -> tr_reg_005, 80 patches
    python benchmarks/bench_setup.py --source tosca_r5k/meshes/cat0.off --target tosca_r5k/meshes/cat1.off

1. **Phi** (``softmaps.descriptors.patch_distance_matrix``, the mean L1 WKS difference of every
   pair of patches): the compiled merged sweep (Numba) against the NumPy path
   (``SOFTMAPS_NO_NUMBA=1``), after one warm-up call of each, and their largest relative
   difference.
2. **The eigen-decomposition** (``softmaps.spectral.eigenpairs``, 100 eigenpairs by ARPACK):
   under one BLAS thread, as the package runs it, against OpenBLAS's default thread count
   (``threadpoolctl``), and the largest difference of the eigenvalues.

The runs alternate, so that both sides see the same machine load; medians of ``--repeats``.
Prints a markdown table and writes it with the command line to
``benchmarks/results/bench_setup.md`` (``--out DIR`` for another folder).
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

DATA = Path(os.environ.get("SOFTMAPS_DATA",
                           Path(__file__).resolve().parents[2] / "shared" / "data"))
RESULTS = Path(__file__).resolve().parent / "results"


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", default="faust_r5k/meshes/tr_reg_000.off")
    ap.add_argument("--target", default="faust_r5k/meshes/tr_reg_005.off")
    ap.add_argument("-n", "--patches", type=int, default=80)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    if not DATA.exists():
        print(f"bench_setup: no data at {DATA} (set SOFTMAPS_DATA)", file=sys.stderr)
        return 2

    import softmaps
    from threadpoolctl import threadpool_info, threadpool_limits

    from softmaps import descriptors, spectral
    from softmaps.mesh import load_mesh

    m1, m2 = load_mesh(str(DATA / args.source)), load_mesh(str(DATA / args.target))
    s1, s2 = softmaps.preprocess(m1, args.patches), softmaps.preprocess(m2, args.patches)
    d1, d2 = s1.descriptor, s2.descriptor
    l1, l2 = s1.patches.labels, s2.patches.labels

    def phi(compiled: bool):
        old = os.environ.get("SOFTMAPS_NO_NUMBA")
        if compiled:
            os.environ.pop("SOFTMAPS_NO_NUMBA", None)
        else:
            os.environ["SOFTMAPS_NO_NUMBA"] = "1"
        try:
            return descriptors.patch_distance_matrix(d1, l1, d2, l2)
        finally:
            if old is None:
                os.environ.pop("SOFTMAPS_NO_NUMBA", None)
            else:
                os.environ["SOFTMAPS_NO_NUMBA"] = old

    L, M = spectral.laplacian(m1.V, m1.F)

    def eig(one_thread: bool):
        if one_thread:
            return spectral.eigenpairs(L, M, 100)
        # eigenpairs itself holds BLAS at one thread: undo that for the comparison
        with threadpool_limits(limits=None):
            import scipy.sparse.linalg as sla

            v0 = np.ones(L.shape[0]) / np.sqrt(L.shape[0])
            return sla.eigsh(L.tocsc(), k=100, M=M.tocsc(), sigma=-1e-6, which="LM", v0=v0)

    phi(True), phi(False)   # warm-up: the compiled kernel's first call loads it
    times = {k: [] for k in ("phi_compiled", "phi_numpy", "eig_1", "eig_default")}
    for _ in range(args.repeats):
        a, t = timed(lambda: phi(True))
        times["phi_compiled"].append(t)
        b, t = timed(lambda: phi(False))
        times["phi_numpy"].append(t)
        e1, t = timed(lambda: eig(True))
        times["eig_1"].append(t)
        e2, t = timed(lambda: eig(False))
        times["eig_default"].append(t)
    rel = float(np.abs(a - b).max() / np.abs(b).max())
    d_eval = float(np.abs(np.sort(e1.evals) - np.sort(np.maximum(e2[0], 0.0))).max())
    blas = ", ".join(f"{i['internal_api']} {i['num_threads']}" for i in threadpool_info()
                     if i.get("user_api") == "blas")
    med = {k: statistics.median(v) for k, v in times.items()}
    lines = [
        "| step | package's way (s) | alternative (s) | ratio | difference |",
        "|---|---|---|---|---|",
        f"| Phi, {args.patches} x {args.patches} patches | {med['phi_compiled']:.3f} (compiled) | "
        f"{med['phi_numpy']:.3f} (NumPy) | {med['phi_numpy'] / med['phi_compiled']:.1f} | "
        f"{rel:.1e} relative |",
        f"| 100 eigenpairs, {m1.n_vertices} vertices | {med['eig_1']:.3f} (1 BLAS thread) | "
        f"{med['eig_default']:.3f} (default: {blas}) | "
        f"{med['eig_default'] / med['eig_1']:.2f} | {d_eval:.1e} in the eigenvalues |",
    ]
    print("\n".join(lines))
    command = "python benchmarks/bench_setup.py " + " ".join(argv if argv is not None
                                                             else sys.argv[1:])
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    text = (f"`{command.strip()}` (medians of {args.repeats}; load average {load:.1f} at the "
            f"end)\n\n" + "\n".join(lines) + "\n")
    args.out.mkdir(parents=True, exist_ok=True)
    tmp = args.out / "bench_setup.md.tmp"
    tmp.write_text(text)
    os.replace(tmp, args.out / "bench_setup.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
