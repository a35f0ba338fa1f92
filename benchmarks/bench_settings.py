"""Iteration counts of the fast solver under alternative settings (run by hand, not a test).

Usage::

    python benchmarks/bench_settings.py                      # the defaults only
    python benchmarks/bench_settings.py --variant nonneg_weight=0.1,relax=1.8
    python benchmarks/bench_settings.py --sizes 40 80 --variant kappa_factor=0.8 \
        --variant check_every=20,average_window=10
    python benchmarks/bench_settings.py --partial --sizes 40 80 160 --variant rule=whole
    python benchmarks/bench_settings.py --automatic --sizes 30 40 60 --variant rho_scale=30

For every pair and patch count, the unrefined default map's two solves: the automatic
program to a gap of 1e-2 (lambda*), then the fixed program at ``0.2 lambda*`` to 1e-4, first
with the package defaults, then with each ``--variant`` (comma-separated fields of
``softmaps.solvers.admm.Settings``, applied to both solves). Iteration counts do not depend
on the machine or its load, which is why this compares counts and not seconds; the seconds
of a solve are about proportional to its iterations (``bench_solver.py`` times them).

``--partial`` solves partial programs instead (``softmaps.partial``): the source of each of
``PARTIAL_PAIRS`` with 30 % of its area cut away as in ``study_partial.py`` (the cut mesh is
cached there), ``round(0.7 N)`` patches on it and ``N`` on the whole target, the fixed program
at ``PARTIAL_LAMBDA_FACTOR * 0.2 lambda*`` (a partial map's default). The variant
``rule=whole`` starts both solves from the penalty rule of whole programs
(``softmaps.solvers.admm.settings.initial_rho`` with ``partial=False``) instead of the
partial one. The variant ``auto_rho_scale=R`` starts the automatic solve alone from
``rho_scale=R`` (``rho_scale`` itself sets both solves' penalty), and
``fixed_rho_factor=C`` the fixed solve alone from ``C`` times its rule.

``--automatic`` solves the automatic program alone to a gap of 1e-4 instead (the paper's
map, ``lambda = lambda*``) and also gives the iteration at which its gap first reached 1e-2
(where the default map's solve for ``lambda*`` stops, up to that solve's closing check).

Writes a markdown table (pair, N, variant, iterations of each solve and their sum, lambda*,
the fixed objective) with the command line to ``benchmarks/results/bench_settings.md`` and
the rows to ``bench_settings.json`` (``--out DIR`` for another folder; ``--partial``:
``bench_settings_partial.*``; ``--automatic``: ``bench_settings_automatic.*``).
"""
from __future__ import annotations

import argparse
import ast
import json
import os
import pickle
import sys
import tempfile
import time
from pathlib import Path

DATA = Path(os.environ.get("SOFTMAPS_DATA",
                           Path(__file__).resolve().parents[2] / "shared" / "data"))
RESULTS = Path(__file__).resolve().parent / "results"
PAIRS = {
    "FAUST 000-005": ("faust_r5k/meshes/tr_reg_000.off", "faust_r5k/meshes/tr_reg_005.off"),
    "FAUST 010-015": ("faust_r5k/meshes/tr_reg_010.off", "faust_r5k/meshes/tr_reg_015.off"),
    "TOSCA cat0-cat1": ("tosca_r5k/meshes/cat0.off", "tosca_r5k/meshes/cat1.off"),
    "TOSCA dog0-dog2": ("tosca_r5k/meshes/dog0.off", "tosca_r5k/meshes/dog2.off"),
    "TOSCA horse0-horse5": ("tosca_r5k/meshes/horse0.off", "tosca_r5k/meshes/horse5.off"),
    "TOSCA gorilla-man": ("tosca_r5k/meshes/8_gorilla_01.off", "tosca_r5k/meshes/8_man_01.off"),
}
#: Pairs of ``--partial``: (folder, source, target, cut of the source).
PARTIAL_PAIRS = {
    "FAUST 000-005 plane": ("faust_r5k", "tr_reg_000", "tr_reg_005", "plane"),
    "TOSCA cat0-cat1 plane": ("tosca_r5k", "cat0", "cat1", "plane"),
    "TOSCA dog0-dog1 ball": ("tosca_r5k", "dog0", "dog1", "ball"),
}
#: Area removed from a partial pair's source.
PARTIAL_REMOVE = 0.3


#: Default folder of the built programs, shared by the scripts that build them.
CACHE = Path(tempfile.gettempdir()) / "softmaps_bench_settings"


def add_study_arguments(ap: argparse.ArgumentParser, out_name: str) -> None:
    """The options of the side-by-side studies (``study_checks.py``, ``study_transforms.py``):
    sizes, pairs, tolerance, threads, repeats, output and program cache."""
    ap.add_argument("--sizes", type=int, nargs="+", default=[80])
    ap.add_argument("--pairs", nargs="+", default=["FAUST 000-005", "TOSCA cat0-cat1"],
                    choices=sorted(PAIRS))
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", type=Path, default=RESULTS / out_name)
    add_cache_argument(ap)


def add_cache_argument(ap: argparse.ArgumentParser) -> None:
    """``--cache``: the folder of the built programs (default :data:`CACHE`)."""
    ap.add_argument("--cache", type=Path, default=CACHE,
                    help="folder of the built programs (default: in the temporary folder)")


def parse_variant(text: str) -> dict:
    """``"a=1,b=x"`` -> ``{"a": 1, "b": "x"}`` (values as Python literals when they parse)."""
    out = {}
    for item in filter(None, text.split(",")):
        name, _, value = item.partition("=")
        try:
            out[name.strip()] = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError):
            out[name.strip()] = value.strip()
    return out


def program(pair: str, n: int, cache: Path):
    import softmaps
    from softmaps.mesh import load_mesh

    path = cache / f"{pair.replace(' ', '_')}_{n}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    a, b = PAIRS[pair]
    prog = softmaps.build_program(softmaps.preprocess(load_mesh(str(DATA / a)), n),
                                  softmaps.preprocess(load_mesh(str(DATA / b)), n))
    path.write_bytes(pickle.dumps(prog))
    return prog


def partial_program(pair: str, n: int, cache: Path):
    import softmaps
    from softmaps.partial import build_partial_program
    from study_partial import partial_mesh

    path = cache / f"partial_{pair.replace(' ', '_')}_{n}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    folder, a, b, kind = PARTIAL_PAIRS[pair]
    mesh, _, removed = partial_mesh(DATA, folder, a, kind, PARTIAL_REMOVE)
    part = softmaps.preprocess(mesh, max(4, int(round(n * (1.0 - removed)))))
    whole = softmaps.preprocess(DATA / folder / "meshes" / f"{b}.off", n)
    prog = build_partial_program(part, whole, "source").program
    path.write_bytes(pickle.dumps(prog))
    return prog


def run(prog, options: dict, scale: float) -> dict:
    from softmaps.pipeline import map_from_solution
    from softmaps.solvers.admm import Solver
    from softmaps.solvers.admm.settings import initial_rho

    options = dict(options)
    whole_rule = options.pop("rule", None) == "whole"
    auto_scale = options.pop("auto_rho_scale", None)
    fixed_factor = options.pop("fixed_rho_factor", None)
    solver = Solver(prog, **options)
    partial = prog.partial is not None and not whole_rule

    def start(lam):
        """The penalty a variant starts the solve of form ``lam`` from (None: the rule)."""
        if lam is None and auto_scale is not None:
            return auto_scale * solver.scale
        if lam is not None and fixed_factor is not None:
            return fixed_factor * initial_rho(solver.scale, solver.n_eff, lam, partial=partial)
        return initial_rho(solver.scale, solver.n_eff, lam, partial=False) if whole_rule else None

    def solve(lam, **kw):
        # rho is a solver setting: a solver of its own for a solve that starts elsewhere
        rho = start(lam)
        if rho is None:
            return solver.solve(lam, **kw)
        return Solver(prog, **options, rho=rho).solve(lam, **kw)

    auto = solve(None, tol=1e-2)
    _, lam_star, _ = map_from_solution(prog, auto, None)
    fixed = solve(scale * lam_star)
    return dict(auto=auto.iterations, fixed=fixed.iterations,
                total=auto.iterations + fixed.iterations, lambda_star=float(lam_star),
                objective=float(fixed.objective), gap=float(fixed.gap),
                status=str(fixed.status), seconds=auto.seconds + fixed.seconds)


def run_automatic(prog, options: dict) -> dict:
    from softmaps.solvers.admm import Solver

    auto = Solver(prog, **options).solve(None, tol=1e-4)
    coarse = next((h[0] for h in auto.info["history"] if h[4] <= 1e-2), None)
    return dict(auto=auto.iterations, coarse=coarse, objective=float(auto.objective),
                gap=float(auto.gap), status=str(auto.status), seconds=auto.seconds)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[40, 80])
    ap.add_argument("--pairs", nargs="+", default=list(PAIRS), choices=list(PAIRS))
    ap.add_argument("--variant", action="append", default=[],
                    help="comma-separated Settings fields, e.g. nonneg_weight=0.1,relax=1.8")
    ap.add_argument("--scale", type=float, default=None,
                    help="lambda / lambda* (0.2; partial programs 0.2 PARTIAL_LAMBDA_FACTOR)")
    ap.add_argument("--partial", action="store_true",
                    help="partial programs of PARTIAL_PAIRS instead of whole ones")
    ap.add_argument("--automatic", action="store_true",
                    help="the automatic program alone, to a gap of 1e-4")
    ap.add_argument("--out", type=Path, default=RESULTS)
    add_cache_argument(ap)
    args = ap.parse_args(argv)
    if args.automatic and args.partial:
        ap.error("--automatic and --partial exclude each other")
    if not DATA.is_dir():
        print(f"data folder {DATA} not found (set SOFTMAPS_DATA)", file=sys.stderr)
        return 2
    os.environ.setdefault("POT_BACKEND_DISABLE_PYTORCH", "1")
    variants = [("defaults", {})] + [(v, parse_variant(v)) for v in args.variant]
    if args.scale is None:
        from softmaps.partial import PARTIAL_LAMBDA_FACTOR

        args.scale = 0.2 * (PARTIAL_LAMBDA_FACTOR if args.partial else 1.0)
    pairs = list(PARTIAL_PAIRS) if args.partial else args.pairs
    build = partial_program if args.partial else program
    cache = args.cache
    cache.mkdir(parents=True, exist_ok=True)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    if args.automatic:
        header = ("| pair | N | settings | automatic 1e-4 | of which to 1e-2 | gap | "
                  "objective |\n|---|---|---|---|---|---|---|")

        def line(r):
            return (f"| {r['pair']} | {r['n']} | {r['settings']} | {r['auto']} | "
                    f"{r['coarse']} | {r['gap']:.1e} | {r['objective']:.6g} |")
        count = "auto"
    else:
        header = ("| pair | N | settings | automatic 1e-2 | fixed 1e-4 | total | lambda* | "
                  "fixed objective |\n|---|---|---|---|---|---|---|---|")

        def line(r):
            return (f"| {r['pair']} | {r['n']} | {r['settings']} | {r['auto']} | "
                    f"{r['fixed']} | {r['total']} | {r['lambda_star']:.6g} | "
                    f"{r['objective']:.6g} |")
        count = "total"
    print(header)
    t0 = time.perf_counter()
    for pair in pairs:
        for n in args.sizes:
            prog = build(pair, n, cache)
            for name, options in variants:
                res = (run_automatic(prog, options) if args.automatic
                       else run(prog, options, args.scale))
                r = dict(pair=pair, n=n, settings=name, **res)
                rows.append(r)
                print(line(r), flush=True)
    sums = {name: sum(r[count] for r in rows if r["settings"] == name) for name, _ in variants}
    summary = "\n".join(f"- {name}: {total} iterations in all" for name, total in sums.items())
    print(summary)
    command = "python benchmarks/bench_settings.py " + " ".join(
        a if " " not in a else repr(a) for a in (argv if argv is not None else sys.argv[1:]))
    lines = [header] + [line(r) for r in rows]
    text = (f"# bench_settings.py\n\n`{command.strip()}`\n\n" + "\n".join(lines) + "\n\n"
            + summary + f"\n\n({time.perf_counter() - t0:.0f} s in all)\n")
    stem = ("bench_settings_partial" if args.partial
            else "bench_settings_automatic" if args.automatic else "bench_settings")
    for path, content in ((args.out / f"{stem}.md", text),
                          (args.out / f"{stem}.json", json.dumps(rows, indent=1))):
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(content)
        tmp.replace(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
