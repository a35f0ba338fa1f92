"""The package's ``.npz`` files: plain arrays plus one JSON metadata entry.

Every file the package writes as ``.npz`` (soft maps, cached shapes of a collection store...)
goes through :func:`write_npz` and is read back through :func:`read_npz`. A file holds named
NumPy arrays readable by ``numpy.load(path, allow_pickle=False)`` without this package, and an
entry ``"metadata"``: a 0-d string array holding a JSON object whose ``"format"`` names the
layout (for example ``"softmaps.softmap/1"``).

Reading never unpickles and never lets a damaged or foreign file surface as anything but the
caller's error type with a one-line message.
"""
from __future__ import annotations

import json
import os
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ._io import atomic_path
from .errors import MapFileError, ParameterError, SoftmapsError

__all__ = ["write_npz", "read_npz", "METADATA"]

#: Name of the JSON metadata entry.
METADATA = "metadata"
#: Deepest nesting of lists/objects accepted in the metadata (far above what the package
#: writes; bounds the recursion of the JSON parser on a hostile file).
MAX_DEPTH = 32


def write_npz(path: str | os.PathLike, arrays: Mapping[str, np.ndarray], metadata: Mapping,
              *, format: str) -> Path:
    """Write ``arrays`` and ``metadata`` to one compressed ``.npz`` file, atomically.

    The file is written under a temporary name in the target folder and renamed onto
    ``path`` once complete, so a reader sees the old file or the new one, never a part.

    Parameters
    ----------
    path : path-like
        Output file; must end in ``.npz``.
    arrays : mapping of str to array_like
        Entries of the file (any name except ``"metadata"``), stored in this order.
    metadata : mapping
        JSON-serialisable metadata; stored with ``format`` set.
    format : str
        Name and version of the layout, for example ``"softmaps.softmap/1"``.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ParameterError
        Suffix other than ``.npz``, an entry named ``"metadata"``, or metadata that is not
        JSON-serialisable.
    OutputError
        The file cannot be written.
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise ParameterError(f".npz files must end in .npz, got {path.name}")
    if METADATA in arrays:
        raise ParameterError(f"an array cannot be named {METADATA!r} (reserved)")
    meta = dict(metadata)
    meta["format"] = format
    try:
        text = json.dumps(meta)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"metadata is not JSON-serialisable: {exc}") from None
    entries = {name: np.asarray(a) for name, a in arrays.items()}
    entries[METADATA] = np.array(text)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **entries)
    return path


def _depth(obj, limit: int) -> int:
    """Nesting depth of a parsed JSON value, stopping once it exceeds ``limit``."""
    stack = [(obj, 1)]
    deepest = 0
    while stack:
        item, d = stack.pop()
        deepest = max(deepest, d)
        if deepest > limit:
            break
        if isinstance(item, dict):
            stack.extend((v, d + 1) for v in item.values())
        elif isinstance(item, list):
            stack.extend((v, d + 1) for v in item)
    return deepest


def _parse_metadata(entry: np.ndarray, path: Path, error: type[SoftmapsError]) -> dict:
    if entry.ndim != 0 or entry.dtype.kind != "U":
        raise error(f"{path}: metadata is not a JSON string")
    try:
        meta = json.loads(str(entry))
    except (RecursionError, ValueError):  # ValueError covers JSONDecodeError
        raise error(f"{path}: metadata is not valid JSON") from None
    if not isinstance(meta, dict):
        raise error(f"{path}: metadata is not a JSON object")
    if _depth(meta, MAX_DEPTH) > MAX_DEPTH:
        raise error(f"{path}: metadata is nested too deeply")
    return meta


def read_npz(path: str | os.PathLike, *, format: str | tuple[str, ...],
             required: Sequence[str] = (), error: type[SoftmapsError] = MapFileError,
             what: str = "file") -> tuple[dict[str, np.ndarray], dict]:
    """Read a file written by :func:`write_npz`, checking its layout.

    Parameters
    ----------
    path : path-like
    format : str or tuple of str
        Accepted value(s) of the metadata's ``"format"``.
    required : sequence of str
        Entries that must be present (``"metadata"`` always is).
    error : type
        Exception raised on any failure (a :class:`~softmaps.errors.SoftmapsError`).
    what : str
        What the file is, for messages (``"soft-map file"``).

    Returns
    -------
    arrays : dict of str to ndarray
        Every entry except the metadata.
    metadata : dict
        The parsed metadata, a JSON object with the accepted ``"format"``.

    Raises
    ------
    error
        Missing file, not a zip archive, damaged compression, an entry that is not a plain
        array (pickled objects are never loaded), bad metadata JSON, another format, missing
        entries.
    """
    path = Path(path)
    formats = (format,) if isinstance(format, str) else tuple(format)
    if not path.is_file():
        raise error(f"{what} not found: {path}")
    try:
        with open(path, "rb") as fh:
            # Checked first: numpy would try other file kinds on a non-zip.
            if not zipfile.is_zipfile(fh):
                raise error(f"{path} is not a readable .npz file (not a zip archive)")
            fh.seek(0)
            with np.load(fh, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
    except SoftmapsError:
        raise
    except MemoryError:  # a header announcing an absurd array
        raise error(f"{path} is not a readable .npz file (an entry is too large)") from None
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error,
            NotImplementedError, RuntimeError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise error(f"{path} is not a readable .npz file: {reason}") from None
    missing = [k for k in (*required, METADATA) if k not in data]
    if missing:
        raise error(f"{path} is not a {what} (missing {', '.join(dict.fromkeys(missing))})")
    meta = _parse_metadata(data.pop(METADATA), path, error)
    if meta.get("format") not in formats:
        found = meta.get("format")
        shown = repr(found) if isinstance(found, str) and len(found) < 80 else "another"
        raise error(f"{path}: {shown} is not a known {what} format (expected "
                    f"{', '.join(formats)})")
    return data, meta
