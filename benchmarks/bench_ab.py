"""Side-by-side timing of the fast solver at two commits (run by hand, not a test).

Usage::

    python benchmarks/bench_ab.py --base HEAD~1                 # FAUST and cat, 80 patches
    python benchmarks/bench_ab.py --base v0.1 --sizes 320 --max-iter 400 --repeats 2
    python benchmarks/bench_ab.py --base HEAD~3 --solve unrefined --threads 1
    python benchmarks/bench_ab.py --base HEAD~1 --solve default --sizes 160

On a shared machine the speed drifts by tens of percent within minutes, so two tables taken
at different times do not say whether a change made the solver faster. This script checks
out ``--base`` into a temporary git worktree and times the same solves with its code and
with the working tree's, alternating the order (base, work, then work, base, ...), each solve
in its own process exactly as ``bench_solver.py`` runs it (the same warm-up, the solve's own
seconds). It reports every run's seconds, the median of the per-repeat ratios work / base,
and the iteration counts of both (equal when the change keeps the iterates).

``--solve automatic`` is the automatic program to ``--tol`` (``bench_solver.py``'s fast
row), ``--solve unrefined`` the default map's two solves (lambda* to 1e-2, then the fixed
program at 0.2 lambda*; the seconds are both solves'), ``--solve default`` the package's
default map (``soft_map`` on the preprocessed shapes, its refinement round included; the
seconds are all its solves', the iterations each solve's, and its last round's objective
tells whether the two commits give the same map). ``--max-iter K`` stops each solve
after K iterations (a fixed amount of work at large sizes; not with ``default``). The
programs and shapes are built once, with the working tree's code. Writes ``bench_ab.md``
into ``--out`` (default ``benchmarks/results``).
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_solver import (DATA, PAIRS, RESULTS, _write, build, child_env,  # noqa: E402
                          json_child, run_child)

REPO = HERE.parent


def _child(tree_src: Path, path: Path, solver: str, tol: float, threads: int,
           options: dict) -> dict:
    """One solve in a fresh process with the code under ``tree_src``."""
    row, err = run_child(path, solver, tol, 600.0,
                         child_env(threads, options, pythonpath=str(tree_src)))
    if row is None:
        sys.exit(f"a solve with {tree_src} failed:\n{err[-2000:]}")
    if str(row.get("status", "")).startswith("failed"):
        sys.exit(f"a solve with {tree_src} failed: {row['status']}")
    if "auto" in row:      # the unrefined map: both solves
        row["seconds"] = row["auto"]["seconds"] + row["seconds_fixed"]
        row["iterations"] = f"{row['auto']['iterations']} + {row['iterations']}"
    return row


def _shapes(pair: str, n: int, cache: Path) -> Path:
    """The preprocessed shapes of a pair, pickled for the children of ``--solve default``."""
    import softmaps
    from softmaps.mesh import load_mesh

    out = cache / f"{pair.split()[0]}_{n}_shapes.pkl"
    if not out.exists():
        out.write_bytes(pickle.dumps(tuple(softmaps.preprocess(load_mesh(str(DATA / m)), n)
                                           for m in PAIRS[pair])))
    return out


def map_one(path: str, threads: int) -> dict:
    """The default map of one pickled pair of shapes (in this process): a result row."""
    import softmaps

    s, t = pickle.loads(Path(path).read_bytes())
    m = softmaps.soft_map(s, t, n_threads=threads)
    rounds = (m.metadata.get("refine") or {}).get("rounds") or [{}]
    return dict(seconds=m.timings["solve"],
                iterations=" + ".join(str(x["iterations"]) for x in m.metadata["solves"]),
                objective=rounds[-1].get("objective"))


def _map_child(tree_src: Path, path: Path, threads: int) -> dict:
    """:func:`map_one` in a fresh process with the code under ``tree_src``."""
    row, err = json_child([Path(__file__).resolve(), "--one-map", path, threads],
                          dict(os.environ, PYTHONPATH=str(tree_src)))
    if row is None:
        sys.exit(f"a map with {tree_src} failed:\n{err[-2000:]}")
    return row


def _g(x) -> str:
    return "-" if x is None else f"{x:.9g}"


def checkout(rev: str, where: Path) -> Path:
    """A detached git worktree of commit ``rev`` at ``where`` (exits if it cannot be made);
    end it with :func:`remove_checkout`."""
    made = subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach",
                           str(where), rev], capture_output=True, text=True)
    if made.returncode != 0:
        sys.exit(f"cannot check out {rev!r}: {made.stderr.strip()}")
    return where


def remove_checkout(where: Path) -> None:
    """Remove the worktree :func:`checkout` made."""
    subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(where)],
                   capture_output=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", required=True, help="the commit to compare against")
    ap.add_argument("--sizes", type=int, nargs="+", default=[80])
    ap.add_argument("--pairs", nargs="+", default=list(PAIRS), choices=list(PAIRS))
    ap.add_argument("--solve", choices=("automatic", "unrefined", "default"),
                    default="automatic")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--max-iter", type=int, default=None, metavar="K")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    if not DATA.is_dir():
        sys.exit(f"data folder {DATA} not found (set SOFTMAPS_DATA)")
    if args.repeats < 1:
        sys.exit("--repeats must be at least 1")
    if args.solve == "default" and args.max_iter is not None:
        sys.exit("--max-iter does not apply to --solve default")
    solver = "fast" if args.solve == "automatic" else "fixed:0.2"
    options = {} if args.max_iter is None else {"max_iter": args.max_iter}
    tmp = Path(tempfile.mkdtemp(prefix="softmaps_ab_"))
    worktree = checkout(args.base, tmp / "base")
    trees = {"base": worktree / "src", "work": REPO / "src"}
    default = args.solve == "default"
    lines = ["| pair | N | solve | base seconds | work seconds | work / base (median) "
             "| iterations (base / work) |" + (" last round's objective (base / work) |"
                                              if default else ""),
             "|---|---|---|---|---|---|---|" + ("---|" if default else "")]
    try:
        cache = tmp / "programs"
        cache.mkdir()
        for pair in args.pairs:
            for n in args.sizes:
                path = build(pair, n, 1e-3, cache)
                shapes = _shapes(pair, n, cache) if default else None
                # (first use of each tree's kernels compiles them: not timed; a map also
                # compiles the descriptor and GEMD kernels, so its warm-up is a whole map)
                for src in trees.values():
                    if default:
                        _map_child(src, shapes, args.threads)
                    else:
                        _child(src, path, "fast", args.tol, args.threads, {"max_iter": 8})
                secs = {"base": [], "work": []}
                its, objs = {}, {}
                for r in range(args.repeats):
                    for name in (("base", "work") if r % 2 == 0 else ("work", "base")):
                        if default:
                            row = _map_child(trees[name], shapes, args.threads)
                        else:
                            row = _child(trees[name], path, solver, args.tol, args.threads,
                                         options)
                        secs[name].append(row["seconds"])
                        its[name], objs[name] = row["iterations"], row.get("objective")
                        print(f"{pair} {n} {name}: {row['seconds']:.3f} s, "
                              f"{row['iterations']} iterations", flush=True)
                ratio = statistics.median(w / b for w, b in zip(secs["work"], secs["base"]))
                lines.append(
                    f"| {pair} | {n} | {args.solve} | "
                    f"{', '.join(f'{s:.2f}' for s in secs['base'])} | "
                    f"{', '.join(f'{s:.2f}' for s in secs['work'])} | {ratio:.3f} | "
                    f"{its['base']} / {its['work']} |"
                    + (f" {_g(objs['base'])} / {_g(objs['work'])} |" if default else ""))
    finally:
        remove_checkout(worktree)
        shutil.rmtree(tmp, ignore_errors=True)   # the built programs
    command = "python benchmarks/bench_ab.py " + shlex.join(argv if argv is not None
                                                             else sys.argv[1:])
    text = (f"# bench_ab.py\n\n`{command.strip()}` (base: {args.base}; work: the working "
            f"tree; {args.threads} thread(s), each solve in its own process, alternating)\n\n"
            + "\n".join(lines) + "\n")
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    _write(args.out / "bench_ab.md", text)


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--one-map":
        print(json.dumps(map_one(sys.argv[2], int(sys.argv[3]))))
    else:
        main()
