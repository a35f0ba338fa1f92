"""Entry point of the ``softmaps`` command.

Each subcommand lives in its own module of this package, exposing ``add_parser(subparsers)``
(which sets ``func`` on its parser) and a ``run(args) -> int``. Whatever goes wrong ends in one
line on stderr: an error of the package (bad input, failed computation) exits with code 2, any
other exception (a defect) with code 1 and a hint to rerun with ``-v`` for the traceback;
nothing is written on failure.
"""
from __future__ import annotations

import argparse
import atexit
import importlib
import os
import sys
import threading
import traceback
import warnings
from typing import Sequence

from .. import __version__
from ..errors import SoftmapsError
from . import _early

#: Subcommand modules, in the order ``--help`` lists them.
COMMANDS = ("map", "preprocess", "example", "sweep", "evaluate", "view", "demo",
            "collection", "collection_report")
#: Exit codes of :func:`main`.
EXIT_OK, EXIT_INTERNAL, EXIT_ERROR, EXIT_INTERRUPTED = 0, 1, 2, 130
#: Longest message of an internal error (a defect's message may embed whole arrays).
_MAX_INTERNAL = 300


def build_parser() -> argparse.ArgumentParser:
    """The ``softmaps`` parser with every subcommand.

    ``-v/--verbose`` is accepted before the subcommand and after it.

    Returns
    -------
    argparse.ArgumentParser
    """
    parser = argparse.ArgumentParser(
        prog="softmaps",
        description="Soft maps between surfaces (Solomon et al., SGP 2012).",
    )
    parser.add_argument("--version", action="version", version=f"softmaps {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="on failure, also print the traceback")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        # module collection_report registers "collection-report"
        importlib.import_module(f".{name}", __package__).add_parser(sub)
    for p in sub.choices.values():
        # SUPPRESS: the subcommand's default must not reset a -v given before it
        p.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                       help="on failure, also print the traceback")
    return parser


def _one_line(text: str, limit: int | None = None) -> str:
    """``text`` on one line: its non-blank lines joined by ``" / "``, cut at ``limit``."""
    line = " / ".join(s.strip() for s in text.splitlines() if s.strip())
    if limit is not None and len(line) > limit:
        line = line[:limit - 3] + "..."
    return line


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Print a library warning as one ``warning:`` line instead of file:line noise."""
    print(f"warning: {_one_line(str(message))}", file=sys.stderr)


def _fail(line: str, verbose: bool) -> None:
    """Print the failure's line on stderr, after the traceback when ``verbose``."""
    if verbose:
        traceback.print_exc(file=sys.stderr)
    print(f"softmaps: {line}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments after the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit code: 0 success; 1 an internal error (a defect: one line naming the exception,
        the traceback with ``-v``), or a partial failure reported by the subcommand
        (``collection``); 2 bad input or a failed computation (a
        :class:`~softmaps.errors.SoftmapsError`, one line), and usage errors (argparse's
        message); 130 interrupted.
    """
    # (the helper of a map starts before the parser, whose imports it then overlaps)
    _early.start(sys.argv[1:] if argv is None else argv)
    try:
        return _run(argv)
    finally:
        _early.close()


def _run(argv: Sequence[str] | None) -> int:
    """:func:`main` once the early helper, if any, is started."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_ERROR
    verbose = bool(getattr(args, "verbose", False))
    with warnings.catch_warnings():  # restored on return: main() may run in-process
        warnings.simplefilter("default")
        warnings.showwarning = _show_warning
        try:
            return int(args.func(args) or EXIT_OK)
        except SoftmapsError as exc:
            _fail(f"error: {_one_line(str(exc)) or type(exc).__name__}", verbose)
            return EXIT_ERROR
        except KeyboardInterrupt:
            _fail("interrupted", verbose)
            return EXIT_INTERRUPTED
        except Exception as exc:  # a defect: still one line, the traceback on request
            what = type(exc).__name__
            text = _one_line(str(exc), _MAX_INTERNAL)
            hint = "" if verbose else " (rerun with -v for the traceback)"
            _fail(f"internal error: {what}{': ' + text if text else ''}{hint}", verbose)
            return EXIT_INTERNAL


def console() -> None:
    """The ``softmaps`` executable: :func:`main`, then an exit that skips the interpreter's
    teardown.

    Finalising the modules a map loads (SciPy, Numba, HiGHS) takes about half a second once
    the work is done and every output written and closed. The exit handlers registered with
    :mod:`atexit` still run and stdout and stderr are flushed first (exit code 120, as
    Python's own, when stdout cannot be flushed); a command that leaves a non-daemon thread
    running exits the usual way, which waits for it.
    """
    code = main()
    if any(t is not threading.main_thread() and not t.daemon and t.is_alive()
           for t in threading.enumerate()):
        sys.exit(code)
    atexit._run_exitfuncs()
    try:
        sys.stdout.flush()
    except (OSError, ValueError):
        code = code or 120
    try:
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    console()
