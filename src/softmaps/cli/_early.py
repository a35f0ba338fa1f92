"""The ``map`` command's helper process, started before the command line is parsed.

Building the parser imports NumPy and SciPy (the subcommands' options name the package's
parameters), about half a second in which a helper started afterwards would still be
starting. :func:`start` reads just enough of the arguments for :func:`use_helper`, the
decision ``softmaps map`` makes on its parsed arguments, and starts a helper at once, so
that its interpreter and imports run beside the parser's; :func:`take` hands it to the
command, and :func:`close` ends one nobody took. A guess that is wrong either way costs
time only: the command starts its own helper, or ends this one. This module imports
nothing heavy.
"""
from __future__ import annotations

import argparse
from typing import Sequence

_started = None


def wanted(argv: Sequence[str]) -> bool:
    """Whether ``argv`` looks like a ``map`` command that will run with a helper.

    Parameters
    ----------
    argv : sequence of str
        The arguments after the program name.

    Returns
    -------
    bool
    """
    argv = list(argv)
    rest = [a for a in argv if a not in ("-v", "--verbose")]
    if not rest or rest[0] != "map" or "-h" in argv or "--help" in argv:
        return False
    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--helper", action=argparse.BooleanOptionalAction, default=None)
    pre.add_argument("--threads", "--n-threads", dest="n_threads", default=None)
    try:
        known, _ = pre.parse_known_args(rest[1:])
    except SystemExit:      # (a malformed option: the real parser reports it)
        return False
    if known.helper is None:
        try:
            known.n_threads = None if known.n_threads is None else int(known.n_threads)
        except ValueError:
            return False
    return use_helper(known)


def use_helper(args: argparse.Namespace) -> bool:
    """Whether the map runs with a helper process: ``--helper``/``--no-helper``, else when
    two cores are usable and ``--threads`` allows more than one.

    Parameters
    ----------
    args : argparse.Namespace

    Returns
    -------
    bool
    """
    from .._threads import usable_cores

    choice = getattr(args, "helper", None)
    if choice is not None:
        return bool(choice)
    n = getattr(args, "n_threads", None)
    return usable_cores() >= 2 and (n is None or n >= 2)


def start(argv: Sequence[str]) -> None:
    """Start a helper now if ``argv`` is a ``map`` command that will want one.

    Parameters
    ----------
    argv : sequence of str
    """
    global _started
    close()
    if wanted(argv):
        from ..helper import Helper

        _started = Helper()


def take():
    """The helper :func:`start` started, now the caller's (None if there is none).

    Returns
    -------
    softmaps.helper.Helper or None
    """
    global _started
    helper, _started = _started, None
    return helper


def close() -> None:
    """End a helper that was started and not taken."""
    helper = take()
    if helper is not None:
        helper.close()
