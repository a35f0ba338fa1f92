"""Reading input files defensively: regular files only, text decoded without guessing.

Every input file the package reads by hand (meshes, ground-truth lists) goes through
:func:`read_regular_file`, so that a folder, a FIFO, a device, a missing or unreadable path
becomes one package error naming the file instead of a traceback or a read that never ends.
"""
from __future__ import annotations

import errno
import os
import stat

from .errors import SoftmapsError

__all__ = ["show_path", "read_regular_file", "decode_text"]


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
        Missing path, a path that cannot be reached (permissions, a name too long, an embedded
        NUL), a folder, FIFO, device or socket, or a read error.

    Notes
    -----
    The file is opened without blocking and checked with ``fstat`` on the open descriptor, so
    that a FIFO swapped in after the first check cannot make the read wait forever.
    """
    shown = show_path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{what} not found: {shown}") from None
    except OSError as exc:
        reason = "file name too long" if exc.errno == errno.ENAMETOOLONG else exc.strerror
        raise error(f"cannot read {what} {shown}: {reason or type(exc).__name__}") from None
    except (ValueError, TypeError) as exc:  # embedded NUL, or not a path at all
        raise error(f"cannot read {what} {shown}: {exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{what} {shown} is {_kind(st.st_mode)}, not a regular file")
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        raise error(f"cannot read {what} {shown}: {exc.strerror or type(exc).__name__}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{what} {shown} is {_kind(st.st_mode)}, not a regular file")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            return fh.read()
    except OSError as exc:
        raise error(f"cannot read {what} {shown}: {exc.strerror or type(exc).__name__}") from None
    finally:
        os.close(fd)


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

