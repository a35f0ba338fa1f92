"""The files of a collection store: the one write helper, defensive JSON reads, links.

Every file a store writes goes through :func:`write_file`: it is written under a temporary
name in its folder and renamed into place, so a reader sees the old file or the new one, never
a part; a symbolic link at the file's place is replaced by the file (the link's target is left
untouched). Folders and lock files that are symbolic links are refused instead
(:func:`links_in`): writing into a linked folder would write outside the store, and a lock
replaced while another run holds it would no longer exclude that run.

Testing hook: when the environment variable :data:`ABORT_AFTER_WRITES` holds a positive
integer ``k``, the process ends with ``os._exit(ABORT_EXIT_CODE)`` right after the ``k``-th
file :func:`write_file` completed, as a kill at that point would. It exists to test that a
store survives a kill at every write; nothing else reads it.
"""
from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Callable

from .._io import atomic_path
from ..errors import StoreError

__all__ = ["ABORT_AFTER_WRITES", "ABORT_EXIT_CODE", "write_file", "write_json", "read_json",
           "read_json_file", "file_signature", "links_in", "first_line"]

#: Environment variable of the testing hook (see the module notes).
ABORT_AFTER_WRITES = "SOFTMAPS_TEST_ABORT_AFTER_WRITES"
#: Exit status of a process ended by the testing hook.
ABORT_EXIT_CODE = 86
#: Largest JSON file of a store that is read (a manifest of 100,000 maps is about 40 MB).
MAX_JSON_BYTES = 256 * 2 ** 20

_writes = 0  # completed writes of this process, for the testing hook


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message, or its type's name when it has none.

    Parameters
    ----------
    exc : BaseException

    Returns
    -------
    str
    """
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__


def _after_write() -> None:
    """Count a completed write; end the process at the ``k``-th under the testing hook."""
    global _writes
    value = os.environ.get(ABORT_AFTER_WRITES, "")
    if not value.isdigit() or int(value) < 1:
        return
    _writes += 1
    if _writes >= int(value):
        os._exit(ABORT_EXIT_CODE)


def write_file(path: Path, write: Callable[[Path], object]) -> Path:
    """Write one file of a store through ``write``, which must write ``path`` atomically.

    Parameters
    ----------
    path : Path
        The file; its folder is created. A symbolic link there is replaced, never followed
        (the atomic writers rename a complete temporary file onto the path).
    write : callable
        Called with ``path``; writes the whole file under a temporary name and renames it
        (:func:`softmaps.npz.write_npz`, :meth:`softmaps.softmap.SoftMap.save`).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    StoreError
        Its folder cannot be created (a file stands in its place).
    OutputError
        The file cannot be written.
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"cannot create the folder {path.parent} of the store: "
                         f"{exc.strerror or first_line(exc)}") from None
    write(path)
    _after_write()
    return path


def _dump_json(path: Path, obj) -> None:
    with atomic_path(path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(obj, indent=1, sort_keys=True, default=str) + "\n")


def write_json(path: Path, obj) -> None:
    """Write JSON atomically through :func:`write_file`.

    Parameters
    ----------
    path : Path
    obj : object
        Written indented, keys sorted (``str`` for values JSON does not know).
    """
    write_file(path, lambda p: _dump_json(p, obj))


def read_json_file(path: Path) -> tuple[object, str | None]:
    """A store's JSON file, or why it cannot be used.

    Parameters
    ----------
    path : Path

    Returns
    -------
    obj : object or None
        The parsed JSON; None when absent or unusable.
    problem : str or None
        None when the file is absent or was read; else why it is unusable (a symbolic link,
        not a regular file, too large, unreadable, not UTF-8 JSON, nested too deeply).
    """
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None, None
    except OSError as exc:
        return None, f"cannot be read ({exc.strerror or first_line(exc)})"
    if stat.S_ISLNK(st.st_mode):
        return None, "is a symbolic link"
    if not stat.S_ISREG(st.st_mode):
        return None, "is not a regular file"
    if st.st_size > MAX_JSON_BYTES:
        return None, f"is too large ({st.st_size} bytes)"
    try:
        with open(path, "rb") as fh:
            return json.loads(fh.read().decode("utf-8")), None
    except OSError as exc:
        return None, f"cannot be read ({exc.strerror or first_line(exc)})"
    except RecursionError:
        return None, "is nested too deeply"
    except ValueError:  # bad JSON or bad UTF-8
        return None, "is not valid JSON"


def read_json(path: Path):
    """A JSON file's contents, None when absent or unusable.

    Parameters
    ----------
    path : Path

    Returns
    -------
    object or None
        See :func:`read_json_file`.
    """
    return read_json_file(path)[0]


def file_signature(path: Path) -> list[int] | None:
    """What identifies one version of a file: ``[size, mtime in ns]``.

    A file rewritten by :func:`write_file` gets a new modification time; a copy that keeps
    the time (``cp -a``, ``rsync -a``) keeps the signature, and its contents.

    Parameters
    ----------
    path : Path

    Returns
    -------
    list of int or None
        None when the path is absent or is not a regular file (a link included).
    """
    try:
        st = os.lstat(path)
    except OSError:
        return None
    if not stat.S_ISREG(st.st_mode):
        return None
    return [st.st_size, st.st_mtime_ns]


def links_in(root: Path, folders: tuple[str, ...]) -> tuple[list[Path], list[Path]]:
    """The symbolic links inside a store's folders.

    Parameters
    ----------
    root : Path
        The store folder.
    folders : tuple of str
        Its sub-folders to scan (recursively, links not followed); the files directly in
        ``root`` are scanned too.

    Returns
    -------
    refused : list of Path
        Linked folders, lock files and anything not named as a data file: a run refuses to
        write there.
    replaced : list of Path
        Linked data files (``*.npz``, ``*.json``): they are never read, and are replaced by
        the file when it is written.
    """
    refused, replaced = [], []

    def visit(entry: os.DirEntry) -> None:
        if not entry.is_symlink():
            return
        p = Path(entry.path)
        # is_dir() follows the link: a link to a folder is a linked folder; a link with no
        # data file's name stands where a folder or a lock is expected
        data = p.suffix in (".npz", ".json") and not entry.is_dir()
        (replaced if data else refused).append(p)

    with os.scandir(root) as it:
        for entry in it:
            visit(entry)
    for sub in folders:
        top = root / sub
        if top.is_symlink() or not top.is_dir():
            continue  # a linked top folder was reported by the scan of root
        for dirpath, dirnames, filenames in os.walk(top, followlinks=False):
            with os.scandir(dirpath) as it:
                for entry in it:
                    visit(entry)
    return refused, replaced
