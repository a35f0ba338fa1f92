"""``softmaps view MAP.npz SOURCE TARGET -o view.html``: the interactive viewer of a soft map."""
from __future__ import annotations

import argparse
import contextlib

from ._common import add_point_cloud_args

#: Help of ``--allow-other-mesh`` (view and evaluate): what the override risks.
ALLOW_OTHER_MESH_HELP = (
    "use meshes whose content differs from the meshes the map was computed on (its recorded "
    "digests), as long as vertex and face counts agree; the map's patches and probabilities "
    "are then read on another surface by vertex id only, so what comes out may be meaningless")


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
    p.add_argument("--allow-other-mesh", action="store_true", help=ALLOW_OTHER_MESH_HELP)
    add_point_cloud_args(p)
    p.add_argument("--title", default=None, help="page title")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the viewer (and the panel asked for) of a saved map.

    Every input is read and checked before anything is written, and the outputs are renamed
    into place together at the end, so that a failure leaves no file behind.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    int
        Exit code: 0.

    Raises
    ------
    ParameterError
        An output of the wrong kind, or patch ids out of range.
    OutputError
        An output cannot be written, or is the same file as an input or the other output.
    MapFileError
        The map cannot be read, or was not computed on these meshes.
    MeshError
        A mesh cannot be read.
    """
    import dataclasses

    from .._io import atomic_path, check_writable
    from .._mapfile import DIGEST_KEYS
    from ..errors import ParameterError
    from ..softmap import SoftMap
    from ..viz._common import check_map_matches, check_patches_arg
    from ._common import check_distinct_paths, load_input

    out = check_writable(args.output)
    if out.suffix.lower() not in (".html", ".htm"):
        raise ParameterError(f"the viewer is an .html file, got {out.name}")
    png = None
    if args.png is not None:
        from ..viz.figures import check_figure_path

        png = check_figure_path(args.png)
    check_distinct_paths({"-o/--output": args.output, "--png": args.png},
                         {"MAP": args.map, "SOURCE": args.source, "TARGET": args.target})
    sm = SoftMap.load(args.map)
    source = load_input(args.source, args, keep_largest=args.keep_largest)
    target = load_input(args.target, args, keep_largest=args.keep_largest)
    check_map_matches(sm, source, target, args.source, args.target,
                      allow_other_mesh=args.allow_other_mesh)
    if args.allow_other_mesh:
        # The override is given: the writers below check the counts only.
        sm = dataclasses.replace(sm, metadata={k: v for k, v in sm.metadata.items()
                                               if k not in DIGEST_KEYS})
    if args.show is not None:
        check_patches_arg(args.show, sm.A.shape[0])
    # Every check is done: write each file under a temporary name, rename them at the end.
    from ..viz.html import write_view_html

    written = [out] + ([png] if png is not None else [])
    with contextlib.ExitStack() as stack:
        tmp_html = stack.enter_context(atomic_path(out, suffix=out.suffix))
        write_view_html(sm, source, target, tmp_html, title=args.title)
        if png is not None:
            from ..viz.figures import plot_panel

            tmp_png = stack.enter_context(atomic_path(png, suffix=png.suffix))
            plot_panel(sm, source, target, tmp_png, patches=args.show)
    for path in written:
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    print(f"open {written[0]} in a web browser (no network needed) and click a patch")
    return 0
