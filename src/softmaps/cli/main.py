"""Entry point of the ``softmaps`` command.

Each subcommand lives in its own module of this package, exposing ``add_parser(subparsers)``
(which sets ``func`` on its parser) and a ``run(args) -> int``. Errors of the package are printed
on one line and exit with code 2; nothing is written on failure.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import warnings
from typing import Sequence

from .. import __version__
from ..errors import SoftmapsError

#: Subcommand modules, in the order ``--help`` lists them.
COMMANDS = ("map", "preprocess", "example", "sweep", "evaluate", "view", "demo",
            "collection", "collection_report")


def build_parser() -> argparse.ArgumentParser:
    """The ``softmaps`` parser with every subcommand.

    Returns
    -------
    argparse.ArgumentParser
    """
    parser = argparse.ArgumentParser(
        prog="softmaps",
        description="Soft maps between surfaces (Solomon et al., SGP 2012).",
    )
    parser.add_argument("--version", action="version", version=f"softmaps {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        # module collection_report registers "collection-report"
        importlib.import_module(f".{name}", __package__).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments after the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit code: 0 success, 1 partial failure (reported), 2 bad input or failure, 130
        interrupted.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    warnings.simplefilter("default")
    # Library warnings become one clean line each instead of file:line noise.
    warnings.showwarning = lambda msg, cat, *a, **k: print(f"warning: {msg}", file=sys.stderr)
    try:
        return int(args.func(args) or 0)
    except SoftmapsError as exc:
        print(f"softmaps: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("softmaps: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
