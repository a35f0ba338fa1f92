"""GPU benchmark of the fast solver: agreement with the CPU, and speed (run by hand).

Usage::

    python benchmarks/bench_gpu.py                          # torch on CUDA, N = 80, 160, 320
    python benchmarks/bench_gpu.py --backends torch cupy    # CuPy too, where installed
    python benchmarks/bench_gpu.py --backends array_api_strict --sizes 40
        # a dry run of the script itself on a machine without a GPU (not a GPU result)

For each pair and size the script builds the program once (preprocessing on the CPU), then

1. **agreement**: runs the same fixed number of ADMM iterations (``--iters``, no early stop)
   on the CPU (NumPy with the compiled kernels when Numba is installed) and on each array
   backend. The algorithm is the same, so the iterates may differ by rounding only: the table
   gives the largest difference of the maps and of the two bounds, relative to their size;
2. **speed**: the seconds per iteration of each, from the same runs;
3. **whole solve**: the default-tolerance automatic program on each backend (the CPU too
   at N <= ``--cpu-max``, so that the comparison is side by side in one run), each within
   ``--time-limit`` seconds: status, certified gap, iterations, seconds, and the GPU's peak
   memory (PyTorch: ``torch.cuda.max_memory_allocated``).

Everything runs in this one process, so that CPU and GPU numbers come from the same machine
and the same moment. With the defaults it takes about 3-5 minutes on a recent GPU machine.
The table and the command line are written to ``benchmarks/results/bench_gpu.md`` (the rows to
``bench_gpu.json``), replacing the previous run's (``--out DIR`` for another folder).
Exits with code 2, writing nothing, when no requested backend can run on the device.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

# the same pairs, data folder and results folder as the CPU solver benchmark
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_solver import DATA, PAIRS, RESULTS  # noqa: E402


def usable(backend: str, device: str) -> str | None:
    """Why ``backend`` cannot run on ``device`` (None when it can)."""
    try:
        if backend == "torch":
            import torch

            if device.startswith("cuda") and not torch.cuda.is_available():
                return "torch is installed but sees no CUDA device"
        elif backend == "cupy":
            import cupy

            cupy.cuda.runtime.getDeviceCount()
        elif backend == "array_api_strict":
            import array_api_strict  # noqa: F401
        import array_api_compat  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - reported as the reason
        return f"{type(exc).__name__}: {exc}"
    return None


def synchronize(backend: str) -> None:
    """Wait for queued device work, so that wall times are complete."""
    if backend == "torch":
        import torch

        if torch.cuda.is_available():
            torch.cuda.synchronize()
    elif backend == "cupy":
        import cupy

        cupy.cuda.Device().synchronize()


def peak_mb(backend: str) -> float | None:
    """The device's peak allocated memory since the last reset, in MB (None if unknown)."""
    if backend == "torch":
        import torch

        if torch.cuda.is_available():
            return torch.cuda.max_memory_allocated() / 2**20
    if backend == "cupy":
        import cupy

        return cupy.get_default_memory_pool().total_bytes() / 2**20
    return None


def reset_peak(backend: str) -> None:
    if backend == "torch":
        import torch

        if torch.cuda.is_available():
            torch.cuda.reset_peak_memory_stats()


def build_program(pair: str, n: int):
    import softmaps
    from softmaps.mesh import load_mesh

    a, b = PAIRS[pair]
    s = softmaps.preprocess(load_mesh(str(DATA / a)), n)
    t = softmaps.preprocess(load_mesh(str(DATA / b)), n)
    return softmaps.build_program(s, t)


def timed_solve(prog, backend: str, device: str | None, **settings):
    """One solve on ``backend``; the result, its wall seconds and the device's peak MB."""
    from softmaps.solvers.admm import Solver

    if backend == "numpy":
        opts = {}
    else:   # array_api_strict has its own device objects: its default one
        opts = dict(backend=backend, device=None if backend == "array_api_strict" else device)
    reset_peak(backend)
    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        solver = Solver(prog, **opts, **settings)
        res = solver.solve()
    synchronize(backend)
    return res, time.perf_counter() - t, peak_mb(backend)


def agreement(ref, res) -> dict:
    """Largest relative differences of two runs of the same iterations."""
    scale = float(np.abs(ref.A).max()) or 1.0
    lo, up = ref.info["lower"], ref.info["upper"]
    return dict(dA=float(np.abs(ref.A - res.A).max() / scale),
                d_lower=abs(lo - res.info["lower"]) / max(abs(lo), 1e-300),
                d_upper=abs(up - res.info["upper"]) / max(abs(up), 1e-300))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[80, 160, 320])
    ap.add_argument("--pairs", nargs="+", default=list(PAIRS), choices=list(PAIRS))
    ap.add_argument("--backends", nargs="+", default=["torch"],
                    choices=["torch", "cupy", "array_api_strict"])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--iters", type=int, default=200,
                    help="iterations of the agreement and speed runs (default 200)")
    ap.add_argument("--time-limit", type=float, default=60.0,
                    help="seconds per whole solve (default 60)")
    ap.add_argument("--cpu-max", type=int, default=160,
                    help="largest N of the CPU's whole solve (default 160)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)

    runnable = []
    for b in args.backends:
        why = usable(b, args.device)
        if why is None:
            runnable.append(b)
        else:
            print(f"skipping {b} on {args.device}: {why}", file=sys.stderr)
    if not runnable:
        print("bench_gpu: no requested backend can run; nothing written", file=sys.stderr)
        return 2
    if not DATA.exists():
        print(f"bench_gpu: no data at {DATA} (set SOFTMAPS_DATA)", file=sys.stderr)
        return 2

    rows = []
    header = ("| pair | N | backend | s / iteration | agreement dA / d_lower / d_upper | "
              "whole solve: status, gap, iterations, s | device peak MB |")
    lines = [header, "|" + "---|" * 7]
    print(header, flush=True)
    for pair in args.pairs:
        for n in args.sizes:
            t = time.perf_counter()
            prog = build_program(pair, n)
            print(f"# {pair} N = {n}: program built in {time.perf_counter() - t:.1f} s",
                  file=sys.stderr, flush=True)
            fixed_iters = dict(max_iter=args.iters, tol=1e-30, time_limit=1e9)
            # a first short run on each backend compiles / warms up what it needs
            for b in ["numpy"] + runnable:
                timed_solve(prog, b, args.device, max_iter=20, tol=1e-30, time_limit=1e9)
            ref, ref_s, _ = timed_solve(prog, "numpy", None, **fixed_iters)
            for b in ["numpy"] + runnable:
                if b == "numpy":
                    res, secs, peak = ref, ref_s, None
                    agree = dict(dA=0.0, d_lower=0.0, d_upper=0.0)
                else:
                    res, secs, peak = timed_solve(prog, b, args.device, **fixed_iters)
                    agree = agreement(ref, res)
                whole = None
                if b != "numpy" or n <= args.cpu_max:
                    w, w_s, w_peak = timed_solve(prog, b, args.device,
                                                 time_limit=args.time_limit)
                    whole = dict(status=str(w.status), gap=w.gap, iterations=w.iterations,
                                 seconds=w_s)
                    peak = w_peak if w_peak is not None else peak
                row = dict(pair=pair, N=n, backend="numpy (CPU)" if b == "numpy" else b,
                           s_per_iter=secs / res.iterations, **agree, whole=whole,
                           peak_mb=peak)
                rows.append(row)
                w_txt = ("not run" if whole is None else
                         f"{whole['status']}, {whole['gap']:.1e}, {whole['iterations']}, "
                         f"{whole['seconds']:.1f}")
                line = (f"| {pair} | {n} | {row['backend']} | {row['s_per_iter'] * 1e3:.2f} ms"
                        f" | {agree['dA']:.1e} / {agree['d_lower']:.1e} / "
                        f"{agree['d_upper']:.1e} | {w_txt} | "
                        f"{'' if peak is None else f'{peak:.0f}'} |")
                lines.append(line)
                print(line, flush=True)

    args.out.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/bench_gpu.py " + " ".join(argv if argv is not None
                                                           else sys.argv[1:])
    text = (f"`{command.strip()}` (device {args.device}; {args.iters} iterations for the "
            "agreement and speed columns)\n\n" + "\n".join(lines) + "\n")
    _write(args.out / "bench_gpu.md", text)
    _write(args.out / "bench_gpu.json", json.dumps(dict(command=command, rows=rows), indent=1))
    return 0


def _write(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


if __name__ == "__main__":
    sys.exit(main())
