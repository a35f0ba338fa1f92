"""The package's ``.npz`` files: plain arrays plus one JSON metadata entry.

Every file the package writes as ``.npz`` (soft maps, cached shapes of a collection store...)
goes through :func:`write_npz` and is read back through :func:`read_npz`. A file holds named
NumPy arrays readable by ``numpy.load(path, allow_pickle=False)`` without this package, and an
entry ``"metadata"``: a 0-d string array holding a JSON object whose ``"format"`` names the
layout (for example ``"softmaps.softmap/1"``).

Reading never unpickles and never lets a damaged or foreign file surface as anything but the
caller's error type with a one-line message. Only regular files are opened (a folder, FIFO or
device is refused without reading), and sizes are checked before any data is read:

- every entry must be a stored or deflated ``.npy`` member whose header (at most
  :data:`MAX_HEADER` characters) describes a plain array (booleans, integers, reals, complex
  numbers or text; no objects, no structured dtypes) whose byte count is exactly what the member
  holds after its header;
- the zip directory may not claim a compression ratio above :data:`MAX_RATIO` (more than
  deflate can reach), and a file holds at most :data:`MAX_ENTRIES` entries;
- all entries together may take at most :data:`MAX_EXPANSION` times the file's size once read,
  or :data:`MIN_BUDGET` bytes where that is more, which bounds the memory a small hostile file
  (a "zip bomb") can claim.
"""
from __future__ import annotations

import json
import math
import os
import warnings
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ._files import open_regular, show_path
from ._io import atomic_path
from .errors import MapFileError, ParameterError, SoftmapsError

__all__ = ["write_npz", "read_npz", "METADATA", "MAX_ENTRIES", "MAX_HEADER", "MAX_RATIO",
           "MAX_EXPANSION", "MIN_BUDGET"]

#: Name of the JSON metadata entry.
METADATA = "metadata"
#: Deepest nesting of lists/objects accepted in the metadata (far above what the package
#: writes; bounds the recursion of the JSON parser on a hostile file).
MAX_DEPTH = 32
#: Most entries one file may hold (the package's files hold about twenty).
MAX_ENTRIES = 256
#: Longest ``.npy`` header read, in characters (NumPy's own default limit).
MAX_HEADER = 10_000
#: Largest ratio of an entry's size to its compressed size that the zip directory may claim;
#: deflate cannot exceed about 1032.
MAX_RATIO = 1100
#: Bytes the entries of a file may take once read, as a multiple of the file's size.
MAX_EXPANSION = 100
#: Bytes the entries of a file may take once read whatever its size (256 MiB).
MIN_BUDGET = 256 * 2**20
#: Kinds of NumPy dtypes an entry may have: booleans, integers, reals, complex, text.
_KINDS = "biufcU"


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


def _size(n: int) -> str:
    """A byte count for people."""
    for unit, k in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= k:
            return f"{n / k:.1f} {unit}"
    return f"{n} bytes"


def _entry_header(zf: zipfile.ZipFile, info: zipfile.ZipInfo, fail) -> int:
    """Check one member's zip record and ``.npy`` header; the bytes its array takes."""
    name = show_path(info.filename)[:80]
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        raise fail(f"entry {name} uses compression method {info.compress_type} (only stored "
                   "and deflated entries are read)")
    if info.file_size > MAX_RATIO * max(info.compress_size, 1):
        raise fail(f"entry {name} claims {_size(info.file_size)} from "
                   f"{_size(info.compress_size)} (a compression ratio above {MAX_RATIO})")
    with zf.open(info) as fp, warnings.catch_warnings():
        # NumPy warns, then repairs, a header it cannot parse as written; refuse it instead.
        warnings.simplefilter("error", UserWarning)
        version = np.lib.format.read_magic(fp)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fp, max_header_size=MAX_HEADER)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(fp, max_header_size=MAX_HEADER)
        else:
            raise fail(f"entry {name} has .npy version {version[0]}.{version[1]} "
                       "(1.0 and 2.0 are read)")
        start = fp.tell()
    if dtype.hasobject:
        raise fail(f"entry {name} holds Python objects (never unpickled)")
    if dtype.names is not None or dtype.subdtype is not None or dtype.kind not in _KINDS:
        raise fail(f"entry {name} has dtype {dtype} (not a plain numeric or text array)")
    if any(d < 0 for d in shape):
        raise fail(f"entry {name} has a negative dimension in its shape {shape}")
    count = math.prod(shape)
    nbytes = count * dtype.itemsize
    held = info.file_size - start
    if nbytes != held:
        raise fail(f"entry {name} declares {count} elements of {dtype} ({_size(nbytes)}) "
                   f"but holds {_size(max(held, 0))}")
    return nbytes


def _read_entries(fh, file_size: int, fail) -> dict[str, np.ndarray]:
    """Every ``.npy`` member of the zip archive ``fh``, each checked before it is read."""
    with zipfile.ZipFile(fh) as zf:
        infos = zf.infolist()
        if len(infos) > MAX_ENTRIES:
            raise fail(f"{len(infos)} entries (at most {MAX_ENTRIES} are read)")
        names = [i.filename for i in infos]
        if len(set(names)) != len(names):
            raise fail("an entry name occurs twice")
        odd = next((n for n in names if not n.endswith(".npy")), None)
        if odd is not None:
            raise fail(f"entry {show_path(odd)[:80]} is not an .npy array")
        total = sum(_entry_header(zf, info, fail) for info in infos)
        budget = max(MIN_BUDGET, MAX_EXPANSION * file_size)
        if total > budget:
            raise fail(f"its entries would take {_size(total)} once read, more than the "
                       f"{_size(budget)} allowed for a file of {_size(file_size)} "
                       f"(softmaps.npz.MAX_EXPANSION)")
        data = {}
        for info in infos:
            with zf.open(info) as fp:  # a CRC mismatch surfaces at the member's end
                data[info.filename[:-4]] = np.lib.format.read_array(
                    fp, allow_pickle=False, max_header_size=MAX_HEADER)
        return data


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


def _parse_metadata(entry: np.ndarray, path: str, error: type[SoftmapsError]) -> dict:
    if entry.ndim != 0 or entry.dtype.kind != "U":
        raise error(f"{path}: metadata is not a JSON string")
    try:
        meta = json.loads(str(entry))
    except RecursionError:
        raise error(f"{path}: metadata is nested too deeply") from None
    except ValueError:  # JSONDecodeError, and integers too long to convert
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
        Missing path, not a regular file, not a zip archive, damaged compression, an entry
        that is not a plain array (pickled objects are never loaded) or whose sizes break the
        limits of the module notes, bad metadata JSON, another format, missing entries. The
        message is one line naming the file.
    """
    path = Path(path)
    formats = (format,) if isinstance(format, str) else tuple(format)
    shown = show_path(path)

    def fail(why: str) -> SoftmapsError:
        return error(f"{shown} is not a readable .npz file: {why}")

    with open_regular(path, what=what, error=error) as fh:
        try:
            file_size = os.fstat(fh.fileno()).st_size
            # Checked first: a non-zip would otherwise be tried as other file kinds.
            if not zipfile.is_zipfile(fh):
                raise error(f"{shown} is not a readable .npz file (not a zip archive)")
            fh.seek(0)
            data = _read_entries(fh, file_size, fail)
        except SoftmapsError:
            raise
        except MemoryError:
            raise fail("an entry is too large to read") from None
        except RecursionError:
            raise fail("an entry header is nested too deeply") from None
        except Exception as exc:  # noqa: BLE001 - whatever a damaged file makes the zip
            # and .npy parsers raise (zlib.error, BadZipFile, EOFError, ValueError,
            # tokenize.TokenError, OverflowError, struct.error...) is a damaged file
            text = str(exc).strip()
            reason = text.splitlines()[0][:200] if text else type(exc).__name__
            raise fail(reason) from None
    missing = [k for k in (*required, METADATA) if k not in data]
    if missing:
        raise error(f"{shown} is not a {what} (missing {', '.join(dict.fromkeys(missing))})")
    meta = _parse_metadata(data.pop(METADATA), shown, error)
    if meta.get("format") not in formats:
        found = meta.get("format")
        found_text = repr(found) if isinstance(found, str) and len(found) < 80 else "another"
        raise error(f"{shown}: {found_text} is not a known {what} format (expected "
                    f"{', '.join(formats)})")
    return data, meta
