"""``softmaps example --out DIR``: write the built-in procedural pair as OFF files."""
from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> None:
    """Register the ``example`` subcommand.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of the ``softmaps`` parser.
    """
    p = sub.add_parser("example", help="write the built-in example pair as OFF files",
                       description="Write the procedural figure in its two poses "
                                   "(figure_a.off, figure_b.off) into DIR.")
    p.add_argument("--out", default=".", help="output folder (current folder)")
    p.set_defaults(func=run)


def write_off(path: Path, V, F) -> None:
    """Write a triangle mesh as an OFF file, atomically.

    Parameters
    ----------
    path : Path
        Output file.
    V : (n, 3) float
        Vertex positions (written with 9 significant digits).
    F : (m, 3) int
        Triangles, 0-based.
    """
    from .._io import atomic_path

    with atomic_path(path) as tmp:
        with open(tmp, "w") as fh:
            fh.write(f"OFF\n{len(V)} {len(F)} 0\n")
            for v in V:
                fh.write(f"{v[0]:.9g} {v[1]:.9g} {v[2]:.9g}\n")
            for f in F:
                fh.write(f"3 {f[0]} {f[1]} {f[2]}\n")


def run(args: argparse.Namespace) -> int:
    """Write the two example meshes.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    int
        Exit code: 0.
    """
    from ..errors import OutputError
    from ..examples import example_pair

    out = Path(args.out)
    if not out.is_dir():
        raise OutputError(f"output folder does not exist: {out}")
    for m in example_pair():
        path = out / f"{m.name}.off"
        write_off(path, m.V, m.F)
        print(f"wrote {path} ({m.n_vertices} vertices)")
    return 0
