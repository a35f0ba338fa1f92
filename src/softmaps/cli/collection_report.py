"""``softmaps collection-report --store DIR``: table, scores and figures of a collection store."""
from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    """Register the ``collection-report`` subcommand.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of the ``softmaps`` parser.
    """
    p = sub.add_parser(
        "collection-report", help="summarise a collection store (table, Figures 13 and 9d)",
        description="Per-pair table (lambda*, sharpness, times), validation scores against "
                    "ground truth, box plots of scores and sharpness for the maps and their "
                    "collection-basis projections (Figure 13), and the projection-error "
                    "matrix (Figure 9d), written as CSV and PNG files.")
    p.add_argument("--store", required=True, metavar="DIR", help="collection store folder")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default: DIR/report)")
    p.add_argument("--gt-dir", default=None, metavar="DIR",
                   help="ground truth: <shape>.vts files (1-based vertex ids, line-aligned "
                        "across shapes), optionally <shape>.sym.vts for the symmetric one")
    p.add_argument("-k", type=int, default=20,
                   help="collection-basis vectors of the error matrix (20, as in Fig. 9d)")
    p.add_argument("--ks", default="5,10,20", metavar="K,K,...",
                   help="basis sizes of the projected maps in the box plots (5,10,20)")
    p.add_argument("--no-figures", dest="figures", action="store_false",
                   help="tables only, no PNG")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the report of a store and print its summary and files.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    int
        0 (errors raise).
    """
    from ..collection import collection_report
    from ..errors import ParameterError

    try:
        ks = [int(x) for x in args.ks.split(",") if x.strip()]
    except ValueError:
        raise ParameterError(f"--ks takes comma-separated integers, got {args.ks!r}") from None
    rep = collection_report(args.store, args.out, gt_dir=args.gt_dir, k=args.k, ks=ks,
                            figures=args.figures)
    print(rep.text)
    for f in rep.files:
        print(f"wrote {f}")
    return 0
