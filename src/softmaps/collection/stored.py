"""The shape and map files of a collection store, read defensively and written atomically.

:class:`StoredFiles` holds the methods of :class:`~softmaps.collection.store.Store` that read
and write the cached shapes and the maps. Every read checks the file (a regular file, a
readable ``.npz`` of the right format, the right key, a checksum that matches, arrays that fit
together) and returns a :class:`Loaded`: the contents, or why the file cannot be used, so that
a damaged file is recomputed and said, never fatal.
"""
from __future__ import annotations

import dataclasses
import os
import socket
import stat
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import StoreError
from ..npz import read_npz, write_npz
from .files import file_signature, first_line, write_file
from .keys import SHAPE_FORMAT, STORE_FORMAT, arrays_sha256, map_checksum
from .records import clear_failure
from .shapes import SHAPE_ARRAYS, shape_arrays, shape_from_arrays

__all__ = ["StoredFiles", "Loaded", "OTHER_KEY"]

#: Why a stored file of another key is not used: stale, not damaged.
OTHER_KEY = "computed from other inputs or parameters"


@dataclass(frozen=True)
class Loaded:
    """A stored file as read: its contents, or why it cannot be used.

    Attributes
    ----------
    value : object or None
        The shape or map; None when absent or unusable.
    problem : str or None
        Why it is unusable (None when absent or usable).
    signature : list of int or None
        :func:`~softmaps.collection.files.file_signature` of the file taken before it was
        read (None when absent or not a regular file).
    """

    value: object = None
    problem: str | None = None
    signature: list | None = None

    @property
    def damaged(self) -> bool:
        """A file is there but cannot be used for another reason than its key."""
        return self.problem is not None and self.problem != OTHER_KEY


def _reason(path: Path, exc: BaseException) -> str:
    """A reader's message without the path it starts with (the caller names the file)."""
    msg = first_line(exc)
    for prefix in (f"{path}: ", f"{path} "):
        if msg.startswith(prefix):
            return msg[len(prefix):]
    return msg


def _check_file(path: Path) -> tuple[list | None, str | None]:
    """``(signature, None)`` of a regular file, ``(None, problem)``, or ``(None, None)``."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return None, None
    except OSError as exc:
        return None, f"cannot be read ({exc.strerror or first_line(exc)})"
    if stat.S_ISLNK(mode):
        return None, "is a symbolic link (not followed; replaced when written)"
    if not stat.S_ISREG(mode):
        return None, "is not a regular file"
    return file_signature(path), None


class StoredFiles:
    """The cached shapes and the maps of a store (a base of :class:`Store`).

    It needs the store's ``root``, ``shape_path(name)`` and ``map_path(source, target)``.
    """

    root: Path

    # -- shapes --------------------------------------------------------------------------
    def read_shape(self, name: str, key: str | None = None) -> Loaded:
        """The cached shape ``name``, checked.

        Parameters
        ----------
        name : str
        key : str, optional
            The key it must have (any when None).

        Returns
        -------
        Loaded
            ``value``: the compact Shape; ``problem`` when the file is a link, unreadable,
            foreign, of another key (:data:`OTHER_KEY`), fails its checksum, or holds arrays
            that do not fit together.
        """
        path = self.shape_path(name)
        sig, problem = _check_file(path)
        if sig is None:
            return Loaded(problem=problem)
        try:
            arrays, meta = read_npz(path, format=SHAPE_FORMAT, required=SHAPE_ARRAYS,
                                    error=StoreError, what="cached shape")
        except Exception as exc:  # any unreadable cache file is stale, never fatal
            return Loaded(problem=_reason(path, exc), signature=sig)
        if key is not None and meta.get("key") != key:
            return Loaded(problem=OTHER_KEY, signature=sig)
        if meta.get("checksum", arrays_sha256(arrays)) != arrays_sha256(arrays):
            return Loaded(problem="its arrays do not match their checksum", signature=sig)
        try:
            return Loaded(shape_from_arrays(arrays, meta), signature=sig)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            return Loaded(problem=f"inconsistent contents ({first_line(exc)})", signature=sig)

    def load_shape(self, name: str, key: str):
        """The cached shape ``name``, or None (see :meth:`read_shape`).

        Parameters
        ----------
        name, key : str
            The shape and the key it must have.

        Returns
        -------
        Shape or None
            None when absent, unreadable, foreign or of another key (it is then recomputed).
        """
        return self.read_shape(name, key).value

    def save_shape(self, name: str, shape, key: str, info: dict) -> Path:
        """Write a (compact) shape with its key, provenance and checksum, atomically.

        Parameters
        ----------
        name : str
        shape : Shape
            See :func:`softmaps.collection.shapes.compact_shape`.
        key : str
            Its key (see :func:`softmaps.collection.keys.shape_key`).
        info : dict
            Provenance (input path and hash, versions), JSON-serialisable.

        Returns
        -------
        Path
            The shape's file.
        """
        arrays = shape_arrays(shape)
        meta = dict(info, key=key, name=name, mesh_name=shape.mesh.name,
                    params=shape.params, timings=shape.timings, saved=time.time(),
                    checksum=arrays_sha256(arrays))
        return write_file(self.shape_path(name),
                          lambda p: write_npz(p, arrays, meta, format=SHAPE_FORMAT))

    def shape_info(self, name: str) -> dict | None:
        """Metadata of a cached shape that can be used.

        Parameters
        ----------
        name : str

        Returns
        -------
        dict or None
            None when absent or unusable (see :meth:`read_shape`).
        """
        return self.read_shape_info(name)[0]

    def read_shape_info(self, name: str) -> tuple[dict | None, str | None]:
        """Metadata of a cached shape, or why it cannot be used.

        Parameters
        ----------
        name : str

        Returns
        -------
        meta : dict or None
        problem : str or None
            See :meth:`read_shape`.
        """
        path = self.shape_path(name)
        loaded = self.read_shape(name)
        if loaded.value is None:
            return None, loaded.problem
        try:  # read again for the metadata only; the file was just checked
            return read_npz(path, format=SHAPE_FORMAT, error=StoreError)[1], None
        except Exception as exc:  # replaced in between by a damaged file
            return None, _reason(path, exc)

    def shape_names(self) -> list[str]:
        """The cached shapes (files, usable or not).

        Returns
        -------
        list of str
            Sorted names.
        """
        d = self.root / "shapes"
        return sorted(p.stem for p in d.glob("*.npz") if not p.name.startswith(".")) \
            if d.is_dir() and not d.is_symlink() else []

    # -- maps ----------------------------------------------------------------------------
    def read_map(self, source: str, target: str, key: str | None = None) -> Loaded:
        """The stored map ``source -> target``, checked.

        Parameters
        ----------
        source, target : str
        key : str, optional
            The key it must have (any when None).

        Returns
        -------
        Loaded
            ``value``: the SoftMap; ``problem`` when the file is a link, unreadable, not
            written by a store of this format, holds another pair, fails its checksum, or has
            another key (:data:`OTHER_KEY`).
        """
        from ..softmap import SoftMap

        path = self.map_path(source, target)
        sig, problem = _check_file(path)
        if sig is None:
            return Loaded(problem=problem)
        try:
            sm = SoftMap.load(path)
        except Exception as exc:  # any unreadable map file is stale, never fatal
            return Loaded(problem=_reason(path, exc), signature=sig)
        info = sm.metadata.get("collection")
        if not isinstance(info, dict) or info.get("format") != STORE_FORMAT:
            return Loaded(problem="not written by a collection store of this format",
                          signature=sig)
        if info.get("source") != source or info.get("target") != target:
            return Loaded(problem=f"holds the map {info.get('source')!r} -> "
                                  f"{info.get('target')!r}", signature=sig)
        # Files written before checksums were recorded rely on the zip's CRCs alone.
        if info.get("checksum", map_checksum(sm)) != map_checksum(sm):
            return Loaded(problem="its contents do not match their checksum", signature=sig)
        if key is not None and info.get("key") != key:
            return Loaded(problem=OTHER_KEY, signature=sig)
        return Loaded(sm, signature=sig)

    def load_map(self, source: str, target: str, key: str | None = None):
        """The stored map ``source -> target``, or None (see :meth:`read_map`).

        Parameters
        ----------
        source, target : str
        key : str, optional
            The key it must have (any when None).

        Returns
        -------
        SoftMap or None
            None when absent, unreadable, not written by a store, or of another key.
        """
        return self.read_map(source, target, key).value

    def write_map(self, source: str, target: str, sm, key: str, info: dict):
        """Write a map with its key, provenance and checksum, atomically; clear its failure.

        Parameters
        ----------
        source, target : str
        sm : SoftMap
        key : str
            Its key (see :func:`softmaps.collection.keys.pair_key`).
        info : dict
            Provenance (parameters, inputs), stored in ``metadata["collection"]``.

        Returns
        -------
        SoftMap
            The map as stored (with its ``metadata["collection"]``).
        """
        meta = dict(sm.metadata)
        meta["collection"] = dict(info, format=STORE_FORMAT, key=key, source=source,
                                  target=target, saved=time.time(),
                                  host=socket.gethostname(), checksum=map_checksum(sm))
        stored = dataclasses.replace(sm, metadata=meta)
        write_file(self.map_path(source, target), stored.save)
        clear_failure(self, (source, target))
        return stored

    def save_map(self, source: str, target: str, sm, key: str, info: dict) -> Path:
        """Write a map (see :meth:`write_map`).

        Parameters
        ----------
        source, target : str
        sm : SoftMap
        key : str
        info : dict

        Returns
        -------
        Path
            The map's file.
        """
        self.write_map(source, target, sm, key, info)
        return self.map_path(source, target)

    def stored_pairs(self) -> list[tuple[str, str]]:
        """The pairs that have a map file (usable or not).

        Returns
        -------
        list of (str, str)
            Sorted ``(source, target)``.
        """
        d = self.root / "maps"
        if not d.is_dir() or d.is_symlink():
            return []
        return sorted((p.parent.name, p.stem) for p in d.glob("*/*.npz")
                      if not p.name.startswith(".") and not p.parent.name.startswith("."))
