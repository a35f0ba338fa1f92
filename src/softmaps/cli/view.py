"""``softmaps view MAP.npz SOURCE TARGET -o view.html``: the interactive viewer of a soft map."""
from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    """Register the ``view`` subcommand.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of the ``softmaps`` parser.
    """
    p = sub.add_parser(
        "view", help="write an interactive HTML viewer (and optionally a PNG panel) of a map",
        description="Write one self-contained HTML file (opens offline in any browser) showing "
                    "SOURCE and TARGET side by side: click a patch on one surface to see its "
                    "soft map on the other, or superpose several patches (Figure 1). The map "
                    "must have been computed on these two meshes, source first.")
    p.add_argument("map", help="soft-map file (.npz) written by 'softmaps map'")
    p.add_argument("source", help="source mesh the map was computed on")
    p.add_argument("target", help="target mesh")
    p.add_argument("-o", "--output", default="view.html", help="output HTML file (view.html)")
    p.add_argument("--png", default=None, metavar="FILE",
                   help="also write the Figure-1 style panel (.png, .svg or .pdf)")
    p.add_argument("--show", type=int, nargs="+", default=None, metavar="PATCH",
                   help="source patches of the panel (default: 4 spread over the surface)")
    p.add_argument("--keep-largest", action="store_true",
                   help="keep the largest component of each mesh (as 'softmaps map' did)")
    p.add_argument("--title", default=None, help="page title")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the viewer (and the panel asked for) of a saved map.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    int
        Exit code: 0.
    """
    from .._io import check_writable
    from ..errors import ParameterError
    from ..mesh import load_mesh
    from ..softmap import SoftMap
    from ..viz._common import check_map_matches, check_patches_arg

    out = check_writable(args.output)
    if out.suffix.lower() not in (".html", ".htm"):
        raise ParameterError(f"the viewer is an .html file, got {out.name}")
    png = None
    if args.png is not None:
        from ..viz.figures import check_figure_path

        png = check_figure_path(args.png)
    sm = SoftMap.load(args.map)
    source = load_mesh(args.source, keep_largest=args.keep_largest)
    target = load_mesh(args.target, keep_largest=args.keep_largest)
    check_map_matches(sm, source, target, args.source, args.target)
    if args.show is not None:
        check_patches_arg(args.show, sm.A.shape[0])
    # Every check is done: now write (each file atomically).
    from ..viz.html import write_view_html

    written = [write_view_html(sm, source, target, out, title=args.title)]
    if png is not None:
        from ..viz.figures import plot_panel

        written.append(plot_panel(sm, source, target, png, patches=args.show))
    for path in written:
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    print(f"open {written[0]} in a web browser (no network needed) and click a patch")
    return 0
