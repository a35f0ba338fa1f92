"""Reading input files defensively: regular files only, text decoded without guessing.

Every input file the package reads by hand (meshes, ground-truth lists) goes through
:func:`read_regular_file`, so that a folder, a FIFO, a device, a missing or unreadable path
becomes one package error naming the file instead of a traceback or a read that never ends.
"""
from __future__ import annotations

import errno
import os
import stat
from typing import BinaryIO

from .errors import SoftmapsError

__all__ = ["show_path", "open_regular", "read_regular_file", "decode_text"]


def show_path(path: str | os.PathLike) -> str:
    """A path as it can be printed on one line.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    str
        ``str(path)``, or its backslash-escaped form when it holds characters that cannot be
        printed (a newline, a tab, undecodable bytes).
    """
    text = str(path)
    if text.isprintable():
        return text
    return text.encode("unicode_escape", "backslashreplace").decode("ascii")


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def open_regular(path: str | os.PathLike, *, what: str,
                 error: type[SoftmapsError]) -> BinaryIO:
    """``path`` opened for binary reading, or ``error`` with one line naming the file.

    Parameters
    ----------
    path : str or os.PathLike
        The file; symbolic links are followed.
    what : str
        What the file is, for messages (``"mesh file"``).
    error : type
        The :class:`~softmaps.errors.SoftmapsError` subclass raised on failure.

    Returns
    -------
    BinaryIO
        The open file (the caller closes it).

    Raises
    ------
    error
        Missing path, a path that cannot be reached (permissions, a name too long, an embedded
        NUL), a folder, FIFO, device or socket.

    Notes
    -----
    The file is opened without blocking and checked with ``fstat`` on the open descriptor, so
    that neither a FIFO nor a device (or one swapped in after a first look) can make the read
    wait or run forever.
    """
    shown = show_path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise error(f"{what} not found: {shown}") from None
    except IsADirectoryError:
        raise error(f"{what} {shown} is a folder, not a regular file") from None
    except OSError as exc:
        reason = "file name too long" if exc.errno == errno.ENAMETOOLONG else exc.strerror
        raise error(f"cannot read {what} {shown}: {reason or type(exc).__name__}") from None
    except (ValueError, TypeError) as exc:  # an embedded NUL, or not a path at all
        raise error(f"cannot read {what} {shown}: {exc}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise error(f"{what} {shown} is {_kind(mode)}, not a regular file")
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular_file(path: str | os.PathLike, *, what: str,
                      error: type[SoftmapsError]) -> bytes:
    """The bytes of a regular file, or ``error`` with one line naming the file.

    Parameters
    ----------
    path : str or os.PathLike
        The file; symbolic links are followed.
    what : str
        What the file is, for messages (``"mesh file"``).
    error : type
        The :class:`~softmaps.errors.SoftmapsError` subclass raised on failure.

    Returns
    -------
    bytes
        The whole file.

    Raises
    ------
    error
        Any refusal of :func:`open_regular`, or a read error.
    """
    with open_regular(path, what=what, error=error) as fh:
        try:
            return fh.read()
        except OSError as exc:
            raise error(f"cannot read {what} {show_path(path)}: "
                        f"{exc.strerror or type(exc).__name__}") from None


def decode_text(data: bytes) -> str:
    """Decode a text file: UTF-8 (with or without a byte-order mark), else Latin-1.

    Parameters
    ----------
    data : bytes

    Returns
    -------
    str
        Latin-1 maps every byte to a character, so decoding never fails; the numbers and
        keywords of the formats read are ASCII either way.
    """
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return data.decode("latin-1")

