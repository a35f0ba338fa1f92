"""``softmaps demo [--out DIR]``: compute a soft map of the built-in pair and show it."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

#: Patches per surface of the demo: few enough for the whole demo to take seconds.
DEMO_PATCHES = 25
FILES = ("softmap.npz", "view.html", "panel.png")


def add_parser(sub) -> None:
    """Register the ``demo`` subcommand.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of the ``softmaps`` parser.
    """
    p = sub.add_parser(
        "demo", help="soft map of the built-in example pair, with viewer and figure",
        description="Compute the soft map between the built-in procedural figure in two poses "
                    "(default settings, a small patch count so that it takes seconds) and "
                    "write softmap.npz, view.html (interactive, opens offline) and panel.png "
                    "(Figure-1 style) into DIR.")
    p.add_argument("--out", default="softmaps-demo", metavar="DIR",
                   help="output folder, created if missing (softmaps-demo)")
    p.add_argument("-n", "--patches", dest="n_patches", type=int, default=DEMO_PATCHES,
                   metavar="N",
                   help=f"patches per surface ({DEMO_PATCHES})")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=run)


def _prepare(out: Path) -> bool:
    """Check (and create) the output folder; True when it was created here."""
    import os

    from .._io import check_writable
    from ..errors import OutputError

    if out.exists() and not out.is_dir():
        raise OutputError(f"output folder is not a folder: {out}")
    created = False
    if not out.exists():
        parent = out.parent if str(out.parent) else Path(".")
        if not parent.is_dir():
            raise OutputError(f"cannot create {out}: {parent} does not exist")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise OutputError(f"cannot create {out}: {parent} is not writable")
        try:
            out.mkdir()
        except OSError as exc:
            raise OutputError(f"cannot create {out}: {exc.strerror or exc}") from None
        created = True
    for name in FILES:
        check_writable(out / name)
    return created


def run(args: argparse.Namespace) -> int:
    """Compute the demo map and write its three files.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    int
        Exit code: 0.
    """
    from ..examples import example_pair
    from ..params import MapParams
    from ..pipeline import soft_map
    from ..viz.figures import plot_panel
    from ..viz.html import write_view_html

    from ._common import options_named

    with options_named():
        params = MapParams(n_patches=args.n_patches, n_threads=None)
    out = Path(args.out)
    created = _prepare(out)
    try:
        t0 = time.perf_counter()
        source, target = example_pair()
        sm = soft_map(source, target, params=params, progress=not args.quiet)
        paths = [out / name for name in FILES]
        sm.save(paths[0])
        write_view_html(sm, source, target, paths[1],
                        title=f"softmaps demo: {source.name} \u2192 {target.name}")
        plot_panel(sm, source, target, paths[2])
    except BaseException:
        if created:  # leave nothing behind in a folder made for this run
            for name in FILES:
                (out / name).unlink(missing_ok=True)
            try:
                out.rmdir()
            except OSError:
                pass
        raise
    print(sm.summary())
    print(f"demo done in {time.perf_counter() - t0:.1f} s; wrote into {out}/:")
    for p in paths:
        print(f"  {p.name:<12} {p.stat().st_size / 1e6:6.2f} MB")
    print(f"open {paths[1]} in a web browser (works offline): click a patch on either figure "
          f"to see its soft map, tick 'superpose' for Figure 1; {paths[2]} is the static panel.")
    return 0
