"""``softmaps collection SHAPES... --store DIR``: soft maps of all pairs of a collection on Dask."""
from __future__ import annotations

import argparse

from ._common import (OPTIONS, add_preprocess_args, add_program_args, add_refine_args,
                      map_params, options_named)


def add_parser(sub) -> None:
    """Register the ``collection`` subcommand.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of the ``softmaps`` parser.
    """
    p = sub.add_parser(
        "collection", help="soft maps between all pairs of a shape collection (on Dask)",
        description="Preprocess every shape once, compute the soft map of every requested "
                    "ordered pair on a Dask cluster (a local one by default), and the "
                    "collection bases (paper §5.2), into a resumable store: rerunning the "
                    "same command computes only what is missing; results are checked against "
                    "the input files' hashes and the parameters.")
    p.add_argument("shapes", nargs="+", metavar="SHAPE",
                   help="mesh files (OFF, OBJ, PLY or STL) or folders of them; each shape is "
                        "named by its file stem")
    p.add_argument("--store", required=True, metavar="DIR", help="store folder (created)")
    p.add_argument("--pairs", default="all", metavar="all|FILE",
                   help="'all' ordered pairs of distinct shapes (default), or a file of "
                        "'source target' lines (file stems)")
    p.add_argument("--self", dest="include_self", action="store_true",
                   help="with --pairs all, also compute the self maps")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running Dask scheduler (tcp://host:port), or 'serial' "
                        "to run every task in this process without Dask; default: a local "
                        "cluster on this machine")
    p.add_argument("--workers", "--n-workers", dest="n_workers", type=int, default=None,
                   metavar="K", help="worker processes of the local cluster (default: one per "
                                     "CPU)")
    p.add_argument("--connect-timeout", type=float, default=5.0, metavar="S",
                   help="seconds to wait for the scheduler and its first worker (5)")
    p.add_argument("--recompute", action="store_true",
                   help="accept a store made with other parameters or format: recompute its "
                        "results with the ones given")
    p.add_argument("--no-bases", dest="bases", action="store_false",
                   help="skip the collection bases at the end")
    p.add_argument("--dry-run", action="store_true",
                   help="only report what is current and what would be computed")
    add_preprocess_args(p)
    add_program_args(p)
    add_refine_args(p, partial=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run a collection and print its summary.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    int
        0 when every requested pair is in the store (and for a dry run), 1 when some shapes
        or pairs failed (listed in the summary).
    """
    from ..collection import compute_collection

    params = map_params(args)
    with options_named(dict(OPTIONS, n_workers="--workers",
                            connect_timeout="--connect-timeout")):
        res = compute_collection(
            args.shapes, args.store, params=params, pairs=args.pairs,
            include_self=args.include_self, scheduler=args.scheduler,
            n_workers=args.n_workers, recompute=args.recompute,
            connect_timeout=args.connect_timeout, bases=args.bases, dry_run=args.dry_run,
            progress=not args.quiet, verbose=bool(getattr(args, "verbose", False)))
    print(res.summary())
    return 0 if args.dry_run or res.complete else 1
