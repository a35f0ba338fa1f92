"""``softmaps map SOURCE TARGET``: compute a soft map and save it as ``.npz``."""
from __future__ import annotations

import argparse
import os

import numpy as np

from ..errors import ParameterError
from ._early import use_helper
from ._common import (add_point_cloud_args, add_preprocess_args, add_program_args,
                      add_refine_args, add_threads_arg, check_distinct_paths, load_input,
                      map_params, options_named)

#: Ways of reading a point map off the soft map (see :meth:`softmaps.SoftMap.point_map`).
POINT_MAP_METHODS = ("argmax", "frechet")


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
    p.add_argument("source", help="source mesh (OFF, OBJ, PLY or STL) or point cloud (XYZ, "
                                  "NPY, or a PLY/OBJ/OFF file without faces)")
    p.add_argument("target", help="target mesh")
    p.add_argument("-o", "--output", default="softmap.npz", help="output .npz (softmap.npz)")
    p.add_argument("--html", default=None, metavar="FILE", help="also write the interactive viewer")
    p.add_argument("--png", default=None, metavar="FILE",
                   help="also write the Figure-1 panel (.png/.svg/.pdf)")
    p.add_argument("--point-map", default=None, metavar="FILE",
                   help="also write a point map: for every source vertex, in order, the "
                        "0-based id of its target vertex, one per line")
    p.add_argument("--point-map-method", choices=POINT_MAP_METHODS, default="argmax",
                   help="argmax: the centre of the most probable target patch; frechet: the "
                        "target vertex nearest (geodesically) to the patch centres under the "
                        "map's distribution (default argmax)")
    add_preprocess_args(p)
    add_point_cloud_args(p)
    add_program_args(p)
    add_threads_arg(p)
    p.add_argument("--helper", action=argparse.BooleanOptionalAction, default=None,
                   help="preprocess the target, and find a spectral refinement round's "
                        "descriptor point maps, in a second process beside the main one "
                        "(the same map, sooner; default: on when at least two cores are "
                        "usable and --threads is not 1)")
    add_refine_args(p)
    p.add_argument("--partial", default=None, metavar="source|target",
                   help="SOURCE (or TARGET) is a partial shape, e.g. a scan of one side: its "
                        "patches keep their area as mass and the other shape's regions may "
                        "receive none (default: both whole)")
    p.add_argument("--partial-area", default=None, metavar="A|fit",
                   help="with --partial: the partial shape's area as a fraction of the whole "
                        "one's, in (0, 1.5], or 'fit' to estimate it from the descriptors "
                        "(default: the ratio of the two inputs' areas, which assumes they "
                        "share their units)")
    p.set_defaults(func=run)


def write_point_map(path: str | os.PathLike, ids: np.ndarray) -> None:
    """Write a point map as text, atomically: one 0-based vertex id per line.

    Parameters
    ----------
    path : path-like
        Output file.
    ids : (n,) int
        Target vertex of each source vertex.
    """
    from .._io import atomic_path

    with atomic_path(path) as tmp:
        np.savetxt(tmp, np.asarray(ids, dtype=np.int64), fmt="%d")


def run(args: argparse.Namespace) -> int:
    """Compute the map, save it, and write the viewer, panel and point map asked for.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    int
        Exit code: 0 (errors are raised as SoftmapsError).
    """
    from ..helper import Helper
    from .._io import check_writable
    from . import _early
    from ..pipeline import soft_map
    from ..program import check_partial

    from ..partial import check_partial_area

    with options_named():
        partial = check_partial(getattr(args, "partial", None))
        area = check_partial_area(getattr(args, "partial_area", None))
        if area is not None and partial is None:
            raise ParameterError("--partial-area needs --partial")

    # Check every output before the long computation: none may overwrite another or an input.
    check_distinct_paths(
        {"-o/--output": args.output, "--html": args.html, "--png": args.png,
         "--point-map": args.point_map},
        {"SOURCE": args.source, "TARGET": args.target})
    params = map_params(args)
    for path in (args.html, args.point_map):
        if path:
            check_writable(path)
    if args.png:
        from ..viz.figures import check_figure_path

        check_figure_path(args.png)
    # started before the parser (softmaps.cli._early) or now: the helper imports the
    # package while the inputs are read
    helper = (_early.take() or Helper()) if use_helper(args) else None
    _early.close()
    try:
        src = load_input(args.source, args, keep_largest=params.keep_largest)
        tgt = load_input(args.target, args, keep_largest=params.keep_largest)
        m = soft_map(src, tgt, params=params, progress=not args.quiet, output=args.output,
                     partial=partial, partial_area=area, helper=helper or False)
    finally:
        if helper is not None:
            helper.close()
    print(m.summary())
    print(f"wrote {args.output}")
    if args.point_map:
        ids = m.point_map("forward", method=args.point_map_method, mesh=tgt)
        write_point_map(args.point_map, ids)
        print(f"wrote {args.point_map} ({len(ids)} source vertices, {args.point_map_method})")
    if args.html:
        from ..viz import write_view_html

        write_view_html(m, src, tgt, args.html)
        print(f"wrote {args.html}")
    if args.png:
        from ..viz import plot_panel

        plot_panel(m, src, tgt, args.png)
        print(f"wrote {args.png}")
    return 0
