"""Wall time of the ``softmaps map`` command end to end (run by hand; not a test).

Usage::

    python benchmarks/bench_cli.py                      # FAUST 000-005 and cat0-cat1, 3 repeats
    python benchmarks/bench_cli.py --repeats 5 --load 2 # beside two busy-loop processes
    python benchmarks/bench_cli.py --refine 0           # also the unrefined map
    python benchmarks/bench_cli.py --no-helper          # also without the helper process

Each run is a fresh process of the installed ``softmaps`` executable (the one beside this
Python, as a virtual environment has it, so no shell shim is timed), with the package's
defaults and ``-q``, writing its map to a temporary folder. The variants of one repeat run
one after another and the repeats alternate, so every variant sees the same machine:

- ``softmaps map``: the command as installed (its exit skips the interpreter's teardown,
  ``softmaps.cli.main.console``);
- ``main() + teardown`` (with ``--teardown``): the same command through
  ``sys.exit(softmaps.cli.main.main())``, which finalises every module at exit as a plain
  Python program does;
- ``--refine 0`` (with ``--refine 0``): the unrefined map;
- ``--no-helper`` (with ``--no-helper``): the map without its helper process
  (:mod:`softmaps.helper`), all of its work in the one process;
- ``at REV`` (with ``--base REV``): the command with the code of commit ``REV`` (checked out
  in a temporary git worktree and put first on ``PYTHONPATH``), to compare a change
  side by side. The command of the working tree then runs the same way (``python -c`` of
  ``softmaps.cli.main.console``, the working tree's ``src`` first on the path), each tree
  first runs one untimed map (its compiled kernels are cached per source tree), and the
  order of the variants alternates from repeat to repeat.

Before every run ``python -m timeit "sum(range(10**6))"``'s best loop is taken as a probe of
the machine's single-thread speed (its range goes in the table: a quiet 2-core machine reads
10-12 ms). ``--load K`` starts ``K`` processes of ``while True: pass`` for the whole series;
``--quiet-below MS`` waits before each run until the probe reads below ``MS`` (at most
``--quiet-wait`` seconds), for a series taken in a shared machine's quiet moments.
Per variant: every wall time, their minimum and median, the map's own ``solve`` seconds (its
summary's ``times`` line), the seconds from the command's last output (stdout, flushed before
any teardown) to its exit, the largest peak resident memory of the command's process
(``wait4``'s ``ru_maxrss``) and of all its processes together (the sum of their resident
memory in ``/proc``, sampled every 20 ms: a helper process counts too);
then the medians of the map's own timings (preprocessing of each shape, Phi, the refinement
round with its solves, every solve) for the command as installed. Writes the table with the
command line to ``benchmarks/results/bench_cli.md`` and the runs to ``bench_cli.json``
(``--out STEM`` for another name), replaced atomically.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_solver import DATA, PAIRS  # noqa: E402  (the same two pairs)
from table1 import RESULTS, write_results  # noqa: E402
from bench_ab import REPO, checkout, remove_checkout  # noqa: E402

_TEARDOWN = "import sys; from softmaps.cli.main import main; sys.exit(main())"
# the installed script's body, for a tree put on PYTHONPATH
_CONSOLE = ("import sys; from softmaps.cli.main import console; sys.argv[0] = 'softmaps'; "
            "console()")


def executable() -> str:
    """The ``softmaps`` script installed beside this Python."""
    path = Path(sysconfig.get_path("scripts")) / "softmaps"
    if not path.exists():
        raise SystemExit(f"bench_cli: no softmaps executable at {path} (pip install -e .)")
    return str(path)


def probe() -> float:
    """Best loop of ``timeit "sum(range(10**6))"``, in ms."""
    out = subprocess.run([sys.executable, "-m", "timeit", "sum(range(10**6))"],
                         capture_output=True, text=True, check=True).stdout
    value, unit = re.search(r"best of \d+: ([\d.]+) (\w+)", out).groups()
    return float(value) * {"msec": 1.0, "usec": 1e-3, "sec": 1e3}[unit]


def _tree_rss_mb(pid: int) -> float:
    """Resident MB of process ``pid`` and its descendants now (Linux ``/proc``; 0 where
    there is none)."""
    total, todo, page = 0.0, [pid], os.sysconf("SC_PAGE_SIZE")
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/statm") as f:
                total += int(f.read().split()[1]) * page / 2**20
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    todo += [int(c) for c in f.read().split()]
        except (OSError, ValueError):
            pass
    return total


def run(cmd: list[str], env: dict | None = None) -> dict:
    """One command (in environment ``env``, default this one's): wall seconds, seconds from
    its last output to its exit (the flush of stdout comes before any teardown), peak
    resident MB (the child's own, ``os.wait4``) and the map's solve seconds."""
    with tempfile.TemporaryFile() as ferr:
        t = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=ferr, env=env)
        # the whole process tree's resident memory (a helper process's too), sampled
        tree, stop = [0.0], threading.Event()

        def sample():
            while not stop.wait(0.02):
                tree[0] = max(tree[0], _tree_rss_mb(proc.pid))

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        out, last = b"", t
        for chunk in iter(lambda: proc.stdout.read1(1 << 16), b""):
            out, last = out + chunk, time.perf_counter()
        stop.set()
        sampler.join()
        _, status, usage = os.wait4(proc.pid, 0)
        end = time.perf_counter()
        proc.stdout.close()
        proc.returncode = os.waitstatus_to_exitcode(status)
        ferr.seek(0)
        err = ferr.read().decode(errors="replace")
    if proc.returncode != 0:
        raise SystemExit(f"bench_cli: {' '.join(cmd)} failed ({proc.returncode}): "
                         f"{err.strip()[-500:]}")
    line = re.search(r"^times +(.*)$", out.decode(errors="replace"), re.M)
    found = re.findall(r"(\w+) ([\d.]+) s", line.group(1)) if line else []
    times = {k: float(v) for k, v in found}
    # ru_maxrss is in kilobytes on Linux
    return dict(wall=end - t, exit=end - last, peak_mb=usage.ru_maxrss / 1024.0,
                tree_peak_mb=tree[0],
                solve=times.get("solve"), times=times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", nargs="+", default=list(PAIRS), choices=list(PAIRS))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--load", type=int, default=0,
                    help="busy-loop processes beside the series (default 0)")
    ap.add_argument("--teardown", action="store_true",
                    help="also run the command through main() with the usual teardown")
    ap.add_argument("--refine", type=int, choices=[0], default=None,
                    help="--refine 0: also time the unrefined map")
    ap.add_argument("--no-helper", action="store_true",
                    help="also time the command with --no-helper")
    ap.add_argument("--quiet-below", type=float, default=None, metavar="MS",
                    help="before each run, wait (up to --quiet-wait seconds) until the timeit "
                         "probe reads below MS ms: runs in the machine's quiet moments only")
    ap.add_argument("--quiet-wait", type=float, default=900.0, metavar="S",
                    help="longest wait for a quiet moment before a run (default 900 s; the "
                         "run then goes ahead and its probe shows it)")
    ap.add_argument("--base", default=None, metavar="REV",
                    help="also time the command with the code of commit REV, side by side")
    ap.add_argument("--out", type=Path, default=RESULTS / "bench_cli")
    args = ap.parse_args(argv)
    if not DATA.exists():
        print(f"bench_cli: no data at {DATA} (set SOFTMAPS_DATA)", file=sys.stderr)
        return 2
    tmp_base = Path(tempfile.mkdtemp(prefix="softmaps_cli_")) if args.base else None
    try:
        return _series(args, argv, tmp_base)
    finally:
        if tmp_base is not None:
            remove_checkout(tmp_base / "base")
            shutil.rmtree(tmp_base, ignore_errors=True)


def _series(args, argv, tmp_base: Path | None) -> int:
    """The runs, the table and the files of :func:`main`."""
    exe = executable()
    head, env = [exe], None
    if args.base:
        head = [sys.executable, "-c", _CONSOLE]
        env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    # each variant: its name, the command's words before and after "map SRC TGT -o OUT"
    # and its environment
    variants = [("softmaps map", head, [], env)]
    if args.base:
        base_src = checkout(args.base, tmp_base / "base") / "src"
        variants.append((f"at {args.base}", [sys.executable, "-c", _CONSOLE], [],
                         dict(os.environ, PYTHONPATH=str(base_src))))
    if args.teardown:
        variants.append(("main() + teardown", [sys.executable, "-c", _TEARDOWN], [], env))
    if args.refine == 0:
        variants.append(("--refine 0", head, ["--refine", "0"], env))
    if args.no_helper:
        variants.append(("--no-helper", head, ["--no-helper"], env))
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
            for _ in range(args.load)]
    rows = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            if args.base:
                # (a tree's first map compiles its kernels)
                a, b = (str(DATA / p) for p in PAIRS[args.pairs[0]])
                for _, head_, tail, env_ in variants[:2]:
                    run(head_ + ["map", a, b, "-o", str(Path(tmp) / "warm.npz"), "-q"]
                        + tail, env_)
            for rep in range(args.repeats):
                for pair in args.pairs:
                    a, b = (str(DATA / p) for p in PAIRS[pair])
                    order = variants[::-1] if args.base and rep % 2 else variants
                    for name, head_, tail, env_ in order:
                        ms = probe()
                        if args.quiet_below is not None:
                            until = time.perf_counter() + args.quiet_wait
                            while ms >= args.quiet_below and time.perf_counter() < until:
                                time.sleep(5.0)
                                ms = probe()
                        out = str(Path(tmp) / "map.npz")
                        r = run(head_ + ["map", a, b, "-o", out, "-q"] + tail, env_)
                        rows.append(dict(pair=pair, variant=name, repeat=rep, **r,
                                         timeit_ms=ms, load=args.load))
                        print(f"{pair:16s} {name:18s} {r['wall']:6.2f} s  exit {r['exit']:.2f} s"
                              f"  solve {r['solve']} s  {r['peak_mb']:.0f} MB (all processes "
                              f"{r['tree_peak_mb']:.0f})  (timeit {ms:.1f} ms)", flush=True)
    finally:
        for p in busy:
            p.kill()
            p.wait()
    lines = ["| pair | command | wall, each run (s) | min | median | of which solving, "
             "median (s) | last output to exit, median (s) | peak MB | peak MB, all "
             "processes | timeit (ms) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for pair in args.pairs:
        for name, *_ in variants:
            rs = [r for r in rows if r["pair"] == pair and r["variant"] == name]
            walls = [r["wall"] for r in rs]
            solves = [r["solve"] for r in rs if r["solve"] is not None]
            ms = [r["timeit_ms"] for r in rs]
            lines.append(
                f"| {pair} | {name} | {', '.join(f'{w:.2f}' for w in walls)} | "
                f"{min(walls):.2f} | {statistics.median(walls):.2f} | "
                f"{statistics.median(solves):.2f} | "
                f"{statistics.median(r['exit'] for r in rs):.2f} | "
                f"{max(r['peak_mb'] for r in rs):.0f} | "
                f"{max(r['tree_peak_mb'] for r in rs):.0f} | "
                f"{min(ms):.1f}-{max(ms):.1f} |")
    # the map's own timings of the first variant (the command as installed), medians
    name = variants[0][0]
    keys = [k for k in ("preprocess_source", "preprocess_target", "phi", "refine", "solve")
            if any(k in r["times"] for r in rows)]
    lines += ["", f"`{name}`, the map's own `times` (medians, s):", "",
              "| pair | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
    for pair in args.pairs:
        rs = [r["times"] for r in rows if r["pair"] == pair and r["variant"] == name]
        lines.append(f"| {pair} | " + " | ".join(
            f"{statistics.median(t[k] for t in rs if k in t):.2f}" for k in keys) + " |")
    table = "\n".join(lines)
    print(table)
    command = "python benchmarks/bench_cli.py " + " ".join(sys.argv[1:] if argv is None
                                                           else argv)
    write_results(args.out, rows, f"`{command.strip()}` ({args.load} busy-loop processes "
                                  f"beside it)\n\n{table}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
