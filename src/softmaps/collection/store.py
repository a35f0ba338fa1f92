"""The on-disk store of a shape collection: cached shapes, one file per soft map, a manifest.

Layout of a store folder ``DIR``::

    DIR/store.json              format, run parameters, versions (written once, atomically)
    DIR/shapes/<name>.npz       preprocessed shape (compact: mesh, descriptor, patches) + key
    DIR/maps/<source>/<target>.npz
                                the soft map source -> target (SoftMap.save) with its key
    DIR/failures/shapes/<name>.json, DIR/failures/maps/<source>/<target>.json
                                why a shape or pair failed (removed once it succeeds)
    DIR/index.json              manifest: one summary entry per stored map (derived data)
    DIR/bases.npz               collection bases (paper §5.2) of the last complete run
    DIR/claims/<source>/<target>.lock, DIR/.lock
                                advisory locks (flock) of concurrent runs

Every file is written to a temporary name in its folder and renamed into place, so a reader
sees either the old or the new file, never a partial one; killing a run loses at most the pairs
in flight. The files of the maps are the truth: each carries a *key*
(:mod:`softmaps.collection.keys`), and a file whose key differs from the one the current inputs
give is stale and is recomputed, never reused. The manifest is rebuilt from them under a lock.

Concurrent runs on one store coordinate with ``flock`` locks held by the process that computes a
pair (the kernel drops them if that process dies, even by SIGKILL); a run skips a pair locked by
another and takes it over if that run goes away without writing it.
"""
from __future__ import annotations

import dataclasses
import errno
import fcntl
import os
import socket
import time
from contextlib import contextmanager
from pathlib import Path

from .. import __version__
from ..errors import MapFileError, OutputError, StoreError
from ..npz import read_npz, write_npz
from .keys import SHAPE_FORMAT, STORE_FORMAT
from .records import clear_failure, read_json, write_json
from .shapes import SHAPE_ARRAYS, shape_arrays, shape_from_arrays

__all__ = ["Store", "STALE_TMP_SECONDS"]

#: Leftover temporary files (of a killed run) older than this are removed on open.
STALE_TMP_SECONDS = 15 * 60


class Store:
    """A collection store folder (see the module notes for its layout).

    Parameters
    ----------
    root : path-like
        The folder; nothing is read or created until a method needs it.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)

    # -- paths ---------------------------------------------------------------------------
    @property
    def meta_path(self) -> Path:
        """``store.json``."""
        return self.root / "store.json"

    @property
    def index_path(self) -> Path:
        """``index.json``, the manifest."""
        return self.root / "index.json"

    @property
    def bases_path(self) -> Path:
        """``bases.npz``, the collection bases."""
        return self.root / "bases.npz"

    def shape_path(self, name: str) -> Path:
        """File of a cached shape.

        Parameters
        ----------
        name : str

        Returns
        -------
        Path
            ``shapes/<name>.npz``.
        """
        return self.root / "shapes" / f"{name}.npz"

    def map_path(self, source: str, target: str) -> Path:
        """File of a map.

        Parameters
        ----------
        source, target : str

        Returns
        -------
        Path
            ``maps/<source>/<target>.npz``.
        """
        return self.root / "maps" / source / f"{target}.npz"


    # -- opening -------------------------------------------------------------------------
    def read_meta(self) -> dict | None:
        """The store description.

        Returns
        -------
        dict or None
            ``store.json``; None for a folder that is absent or empty.

        Raises
        ------
        StoreError
            A path that is not a folder, a non-empty folder without ``store.json``, or an
            unreadable ``store.json``.
        """
        if not self.root.exists():
            return None
        if not self.root.is_dir():
            raise StoreError(f"store path is not a folder: {self.root}")
        if not self.meta_path.exists():
            visible = [p for p in self.root.iterdir() if not p.name.startswith(".")]
            if not visible:
                return None
            raise StoreError(f"{self.root} is not a collection store (no store.json) and is not "
                             "empty; use another --store")
        meta = read_json(self.meta_path)
        if not isinstance(meta, dict):
            raise StoreError(f"{self.meta_path} is unreadable; use another --store, or "
                             "--recompute to start this store afresh")
        return meta

    def check_compatible(self, params: dict, recompute: bool = False) -> dict | None:
        """Refuse a store of another format or with other parameters. Writes nothing.

        Parameters
        ----------
        params : dict
            The run's parameters (``store.json``'s ``params``).
        recompute : bool
            Accept another format or other parameters (never a folder that is not a store).

        Returns
        -------
        dict or None
            The current ``store.json`` (``{}`` for an unreadable one taken over with
            ``recompute``; None for a new store).

        Raises
        ------
        StoreError
        """
        try:
            meta = self.read_meta()
        except StoreError:
            if recompute and self.root.is_dir() and self.meta_path.exists():
                return {}  # an unreadable store.json, started afresh
            raise  # never take over a foreign folder, even with --recompute
        if meta is None or recompute:
            return meta
        fmt = meta.get("format")
        if fmt != STORE_FORMAT:
            raise StoreError(
                f"{self.root} is a store of format {fmt!r} (written by softmaps "
                f"{meta.get('versions', {}).get('softmaps', '?')}); this version reads "
                f"{STORE_FORMAT!r}. Use another --store, or --recompute to recompute its "
                "results in place")
        old = meta.get("params", {})
        diffs = [f"{k} {old.get(k)!r} -> {v!r}" for k, v in sorted(params.items())
                 if old.get(k) != v]
        diffs += [f"{k} {v!r} -> (unset)" for k, v in sorted(old.items()) if k not in params]
        if diffs:
            raise StoreError(
                f"{self.root} was computed with other parameters ({'; '.join(diffs)}). "
                "Use another --store, run with the store's parameters, or pass --recompute to "
                "recompute its results with the new ones")
        return meta

    def initialise(self, params: dict) -> None:
        """Create the folders and (re)write ``store.json`` with ``params``.

        Parameters
        ----------
        params : dict
            The run's parameters.

        Raises
        ------
        OutputError
            The folder cannot be created or written.
        """
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            for sub in ("shapes", "maps", "failures", "claims"):
                (self.root / sub).mkdir(exist_ok=True)
        except OSError as exc:
            raise OutputError(f"cannot create store {self.root}: {exc.strerror or exc}") from None
        if not os.access(self.root, os.W_OK | os.X_OK):
            raise OutputError(f"store folder is not writable: {self.root}")
        with self.lock():
            meta = read_json(self.meta_path)
            if (isinstance(meta, dict) and meta.get("format") == STORE_FORMAT
                    and meta.get("params") == params):
                return
            created = meta.get("created") if isinstance(meta, dict) else None
            write_json(self.meta_path, dict(
                format=STORE_FORMAT, params=params, created=created or time.time(),
                updated=time.time(), versions=dict(softmaps=__version__)))
        self.clean_temporaries()

    def clean_temporaries(self, older_than: float = STALE_TMP_SECONDS) -> int:
        """Remove the temporary files left by killed runs.

        Parameters
        ----------
        older_than : float
            Age in seconds; younger files are kept (a live concurrent run may be writing one).

        Returns
        -------
        int
            How many were removed.
        """
        now, removed = time.time(), 0
        for path in self.root.rglob(".*"):
            if not path.is_file() or path.name == ".lock":
                continue
            try:
                if now - path.stat().st_mtime > older_than:
                    path.unlink()
                    removed += 1
            except OSError:  # renamed or removed by another run, or not ours: only litter
                continue
        return removed

    # -- locks ---------------------------------------------------------------------------
    @contextmanager
    def lock(self):
        """Exclusive store-wide lock for short read-modify-write steps (the manifest).

        Yields
        ------
        None
            The lock is held inside the ``with`` block.
        """
        fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)

    def claim(self, source: str, target: str) -> int | None:
        """Take the lock of a pair without waiting.

        Parameters
        ----------
        source, target : str

        Returns
        -------
        int or None
            A file descriptor to pass to :meth:`release`, or None when another live process
            holds the lock.
        """
        path = self.root / "claims" / source / f"{target}.lock"
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                return None
            raise
        try:  # who holds it, for people looking at the folder; the lock alone counts
            os.ftruncate(fd, 0)
            os.write(fd, f"{socket.gethostname()} {os.getpid()} {time.time():.0f}\n".encode())
        except OSError:
            pass
        return fd

    @staticmethod
    def release(fd: int | None) -> None:
        """Drop a lock taken by :meth:`claim`.

        Parameters
        ----------
        fd : int or None
            What :meth:`claim` returned (None is ignored).
        """
        if fd is not None:
            os.close(fd)  # closing the last descriptor drops the flock

    # -- shapes --------------------------------------------------------------------------
    def load_shape(self, name: str, key: str):
        """The cached shape ``name``.

        Parameters
        ----------
        name, key : str
            The shape and the key it must have.

        Returns
        -------
        Shape or None
            None when absent, unreadable, foreign or of another key (it is then recomputed).
        """
        try:
            arrays, meta = read_npz(self.shape_path(name), format=SHAPE_FORMAT,
                                    required=SHAPE_ARRAYS, error=StoreError,
                                    what="cached shape")
        except StoreError:
            return None
        if meta.get("key") != key:
            return None
        try:
            return shape_from_arrays(arrays, meta)
        except (KeyError, TypeError, ValueError):  # arrays that do not fit together
            return None

    def save_shape(self, name: str, shape, key: str, info: dict) -> Path:
        """Write a (compact) shape with its key and provenance, atomically.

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
        path = self.shape_path(name)
        meta = dict(info, key=key, name=name, mesh_name=shape.mesh.name,
                    params=shape.params, timings=shape.timings, saved=time.time())
        path.parent.mkdir(parents=True, exist_ok=True)
        return write_npz(path, shape_arrays(shape), meta, format=SHAPE_FORMAT)

    def shape_info(self, name: str) -> dict | None:
        """Metadata of a cached shape, without its arrays.

        Parameters
        ----------
        name : str

        Returns
        -------
        dict or None
            None when absent or unreadable.
        """
        try:
            return read_npz(self.shape_path(name), format=SHAPE_FORMAT, error=StoreError)[1]
        except StoreError:
            return None

    def shape_names(self) -> list[str]:
        """The cached shapes.

        Returns
        -------
        list of str
            Sorted names.
        """
        d = self.root / "shapes"
        return sorted(p.stem for p in d.glob("*.npz") if not p.name.startswith(".")) \
            if d.is_dir() else []

    # -- maps ----------------------------------------------------------------------------
    def load_map(self, source: str, target: str, key: str | None = None):
        """The stored map ``source -> target``.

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
        from ..softmap import SoftMap

        path = self.map_path(source, target)
        if not path.is_file():
            return None
        try:
            sm = SoftMap.load(path)
        except MapFileError:
            return None
        info = sm.metadata.get("collection") or {}
        if info.get("format") != STORE_FORMAT:
            return None
        if key is not None and info.get("key") != key:
            return None
        return sm

    def save_map(self, source: str, target: str, sm, key: str, info: dict) -> Path:
        """Write a map with its key and provenance, atomically; clear its failure record.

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
        Path
            The map's file.
        """
        path = self.map_path(source, target)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = dict(sm.metadata)
        meta["collection"] = dict(info, format=STORE_FORMAT, key=key, source=source,
                                  target=target, saved=time.time(),
                                  host=socket.gethostname())
        dataclasses.replace(sm, metadata=meta).save(path)
        clear_failure(self, (source, target))
        return path

    def stored_pairs(self) -> list[tuple[str, str]]:
        """The pairs that have a map file (current or not).

        Returns
        -------
        list of (str, str)
            Sorted ``(source, target)``.
        """
        d = self.root / "maps"
        if not d.is_dir():
            return []
        return sorted((p.parent.name, p.stem) for p in d.glob("*/*.npz")
                      if not p.name.startswith("."))
