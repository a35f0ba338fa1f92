"""Which bound of the fast solver's certificate decides when the automatic program stops.

For each pair and size, the automatic program is first solved to a much smaller gap
(``--ref-tol``, default 1e-5), which brackets the optimum ``OPT`` between that solve's bounds;
then, with the package defaults and each ``--variant`` (comma-separated fields of
:class:`softmaps.solvers.admm.settings.Settings`, as in ``bench_settings.py``), to ``--tol``
(1e-4). For each solve the table gives how far each best bound still was from ``OPT`` when
the solve stopped (relative to ``|OPT|``, taking ``OPT`` as the middle of the reference
bracket, whose relative width is the column "ref gap") and the first bound check at which
each bound came within ``tol / 2`` of ``OPT`` (``-`` when it did not before the stop). The
bound that arrives last is the one the iterations are spent on.

    python benchmarks/study_bounds.py [--sizes 80 160] [--pairs "FAUST 000-005" ...]
        [--tol 1e-4] [--ref-tol 1e-5] [--variant rho_scale=60 ...]
        [--out benchmarks/results/study_bounds.md]

Every solve runs on one thread. Iteration counts and bounds do not depend on the machine's
load. Writes the table to ``--out`` and its rows beside it (``.json``), each replaced
atomically; the reference brackets are kept in the ``--cache`` folder for the next run.
Needs the meshes of ``$SOFTMAPS_DATA`` (see ``bench_settings.py``).
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_settings import CACHE, PAIRS, RESULTS, parse_variant, program  # noqa: E402
from bench_solver import _write  # noqa: E402


def first_within(history, opt: float, tol: float) -> tuple[int | None, int | None]:
    """The first iteration at which the upper, and the lower, best bound were within
    ``tol / 2`` of ``opt`` (relative to ``|opt|``); None where never.

    Parameters
    ----------
    history : list of (iteration, seconds, upper, lower, gap, rho)
        A solve's bound checks (``info["history"]``).
    opt : float
        The optimum (or an estimate of it).
    tol : float
        The solve's relative gap.

    Returns
    -------
    (int or None, int or None)
    """
    scale = abs(opt) if opt != 0 else 1.0
    up = next((h[0] for h in history if (h[2] - opt) / scale <= tol / 2), None)
    lo = next((h[0] for h in history if (opt - h[3]) / scale <= tol / 2), None)
    return up, lo


def cell(v) -> str:
    """A table cell: ``-`` for None."""
    return "-" if v is None else str(v)


def study(prog, options: dict, tol: float, ref: tuple[float, float]) -> dict:
    """One solve of the automatic program to ``tol`` and where its bounds stood."""
    from softmaps.solvers.admm import Solver

    res = Solver(prog, n_threads=1, **options).solve(None, tol=tol)
    ref_lo, ref_up = ref
    opt = 0.5 * (ref_lo + ref_up)
    scale = abs(opt)
    upper, lower = float(res.info["upper"]), float(res.info["lower"])
    up_at, lo_at = first_within(res.info["history"], opt, tol)
    return dict(iterations=res.iterations, gap=float(res.gap), status=str(res.status),
                upper_lag=(upper - opt) / scale, lower_lag=(opt - lower) / scale,
                upper_within=up_at, lower_within=lo_at, rho=float(res.info["rho"]))


def reference(prog, path: Path, tol: float, max_iter: int) -> dict:
    """The bracket of the reference solve to ``tol`` (lower, upper, gap, iterations), read
    from ``path`` when an earlier run left it there, else solved and written there (the
    reference solves are the long part of a run)."""
    from softmaps.solvers.admm import Solver

    if path.exists():
        return json.loads(path.read_text())
    res = Solver(prog, n_threads=1, max_iter=max_iter).solve(None, tol=tol)
    ref = dict(lower=float(res.info["lower"]), upper=float(res.info["upper"]),
               gap=float(res.gap), iterations=res.iterations)
    _write(path, json.dumps(ref))
    return ref


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[80, 160])
    ap.add_argument("--pairs", nargs="+", choices=sorted(PAIRS),
                    default=["FAUST 000-005", "TOSCA cat0-cat1"])
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--ref-tol", type=float, default=1e-5)
    ap.add_argument("--ref-max-iter", type=int, default=200000)
    ap.add_argument("--variant", action="append", default=[],
                    help="comma-separated Settings fields, e.g. rho_scale=60")
    ap.add_argument("--out", type=Path, default=RESULTS / "study_bounds.md")
    ap.add_argument("--cache", type=Path, default=None,
                    help="folder of the built programs and the reference brackets (default: "
                         "in the temporary folder; delete it after a change of the solver)")
    args = ap.parse_args(argv)
    cache = args.cache or CACHE
    cache.mkdir(parents=True, exist_ok=True)
    variants = [("defaults", {})] + [(v, parse_variant(v)) for v in args.variant]
    rows = []
    lines = ["| pair | N | settings | iterations | gap | upper - OPT | OPT - lower "
             "| upper within tol/2 at | lower within tol/2 at | ref gap | ref iterations |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]

    for n in args.sizes:
        for pair in args.pairs:
            prog = program(pair, n, cache)
            ref_path = cache / f"ref_{pair.replace(' ', '_')}_{n}_{args.ref_tol:g}.json"
            ref = reference(prog, ref_path, args.ref_tol, args.ref_max_iter)
            bracket = (ref["lower"], ref["upper"])
            for name, options in variants:
                r = study(prog, options, args.tol, bracket)
                r.update(pair=pair, N=n, settings=name, ref_gap=ref["gap"],
                         ref_iterations=ref["iterations"])
                rows.append(r)
                lines.append(
                    f"| {pair} | {n} | {name} | {r['iterations']} | {r['gap']:.1e} "
                    f"| {r['upper_lag']:.1e} | {r['lower_lag']:.1e} | {cell(r['upper_within'])} "
                    f"| {cell(r['lower_within'])} | {r['ref_gap']:.1e} | {r['ref_iterations']} |")
                print(lines[-1], flush=True)
    write_report("study_bounds.py", argv, "one thread; OPT is the middle of the reference "
                 "bracket", "\n".join(lines), rows, args.out)
    return 0


def write_report(script: str, argv, note: str, body: str, rows: list, out: Path) -> None:
    """A study's table at ``out`` under the command that made it, its rows beside it
    (``.json``), each written atomically."""
    command = f"python benchmarks/{script} " + shlex.join(
        argv if argv is not None else sys.argv[1:])
    out.parent.mkdir(parents=True, exist_ok=True)
    _write(out, f"# {script}\n\n`{command.strip()}` ({note})\n\n{body}\n")
    _write(out.with_suffix(".json"), json.dumps(rows, indent=1))


if __name__ == "__main__":
    sys.exit(main())
