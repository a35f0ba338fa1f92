"""``softmaps map SOURCE TARGET``: compute a soft map and save it as ``.npz``."""
from __future__ import annotations

import argparse

from ._common import add_preprocess_args, add_program_args, add_threads_arg, map_params


def add_parser(sub) -> None:
    """Register the ``map`` subcommand.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of the ``softmaps`` parser.
    """
    p = sub.add_parser("map", help="compute the soft map between two meshes",
                       description="Compute the soft map from SOURCE to TARGET (rows = source "
                                   "patches) and save it as a .npz file.")
    p.add_argument("source", help="source mesh (OFF, OBJ, PLY or STL)")
    p.add_argument("target", help="target mesh")
    p.add_argument("-o", "--output", default="softmap.npz", help="output .npz (softmap.npz)")
    p.add_argument("--html", default=None, metavar="FILE", help="also write the interactive viewer")
    p.add_argument("--png", default=None, metavar="FILE",
                   help="also write the Figure-1 panel (.png/.svg/.pdf)")
    add_preprocess_args(p)
    add_program_args(p)
    add_threads_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Compute the map, save it, and write the viewer and panel asked for.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    int
        Exit code: 0 (errors are raised as SoftmapsError).
    """
    from .._io import check_writable
    from ..mesh import load_mesh
    from ..pipeline import soft_map

    # Check every output before the long computation.
    if args.html:
        check_writable(args.html)
    if args.png:
        from ..viz.figures import check_figure_path

        check_figure_path(args.png)
    params = map_params(args)
    src = load_mesh(args.source, keep_largest=params.keep_largest)
    tgt = load_mesh(args.target, keep_largest=params.keep_largest)
    m = soft_map(src, tgt, params=params, progress=not args.quiet, output=args.output)
    print(m.summary())
    print(f"wrote {args.output}")
    if args.html:
        from ..viz import write_view_html

        write_view_html(m, src, tgt, args.html)
        print(f"wrote {args.html}")
    if args.png:
        from ..viz import plot_panel

        plot_panel(m, src, tgt, args.png)
        print(f"wrote {args.png}")
    return 0
