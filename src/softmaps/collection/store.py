"""The on-disk store of a shape collection: cached shapes, one file per soft map, a manifest.

Layout of a store folder ``DIR``::

    DIR/store.json              format, run parameters, versions
    DIR/shapes/<name>.npz       preprocessed shape (compact: mesh, descriptor, patches), its
                                key and a checksum of its arrays
    DIR/maps/<source>/<target>.npz
                                the soft map source -> target (SoftMap.save); its metadata
                                ``"collection"`` holds its key, parameters, input hashes and
                                a checksum of its contents
    DIR/failures/shapes/<name>.json, DIR/failures/maps/<source>/<target>.json
                                why a shape or pair failed (removed once it succeeds)
    DIR/index.json              manifest: one summary entry per stored map (derived data)
    DIR/bases.npz               collection bases (paper §5.2) of the last complete run
    DIR/claims/<source>/<target>.lock, DIR/.lock
                                advisory locks (flock) of concurrent runs

Every file is written to a temporary name in its folder and renamed into place
(:func:`softmaps.collection.files.write_file`), so a reader sees either the old or the new
file, never a partial one; killing a run loses at most the pairs in flight. The files of the
maps are the truth: each describes itself (key, parameters, inputs, checksum), so the manifest
and even ``store.json`` can be rebuilt from them (:mod:`~softmaps.collection.index`,
:mod:`~softmaps.collection.meta`). Every stored file is read defensively: one that is
unreadable, foreign, inconsistent or of another key is stale, and is recomputed, never reused
and never fatal (the readers say why, :class:`Loaded`).

The parameters are checked, and ``store.json`` written, under the store lock, on the store's
resolved path; a store made with other parameters is refused even when two runs start on a
new store together. Concurrent runs coordinate with ``flock`` locks held by the process that
computes a pair (the kernel drops them if that process dies, even by SIGKILL); a run skips a
pair locked by another and takes it over if that run goes away without writing it.
"""
from __future__ import annotations

import errno
import fcntl
import os
import socket
import time
from contextlib import contextmanager
from pathlib import Path

from ..errors import OutputError, StoreError
from .files import links_in
from .keys import STORE_FORMAT
from .meta import SUBFOLDERS, read_meta, refusal, write_meta
from .stored import OTHER_KEY, Loaded, StoredFiles

__all__ = ["Store", "Loaded", "OTHER_KEY", "STALE_TMP_SECONDS"]

#: Leftover temporary files (of a killed run) older than this are removed on open.
STALE_TMP_SECONDS = 15 * 60


class Store(StoredFiles):
    """A collection store folder (see the module notes for its layout).

    Parameters
    ----------
    root : path-like
        The folder, resolved at once (``..`` and links), so that the folder checked is the
        folder written; nothing is read or created until a method needs it.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(os.path.realpath(os.fspath(root)))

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
        """The store description (see :func:`softmaps.collection.meta.read_meta`).

        Returns
        -------
        dict or None
            ``store.json``, or the description recovered from the map files when it is
            missing or unusable (then with ``"recovered"``: why); None for a folder that is
            absent or empty.

        Raises
        ------
        StoreError
            A path that is not a folder, or a folder that is not a store.
        """
        return read_meta(self)

    def check_links(self) -> list[str]:
        """Refuse symbolic links where the store writes into a folder or takes a lock.

        Returns
        -------
        list of str
            Notes on the linked data files: they are not read, and are replaced when written.

        Raises
        ------
        StoreError
            A linked folder or lock file inside the store.
        """
        if not self.root.is_dir():
            return []
        refused, replaced = links_in(self.root, SUBFOLDERS)
        if refused:
            more = f" (and {len(refused) - 1} more)" if len(refused) > 1 else ""
            raise StoreError(f"{refused[0]} is a symbolic link inside the store{more}; a store "
                             "writes into its own folders only: remove the link")
        return [f"{p.relative_to(self.root)} is a symbolic link: not followed, replaced when "
                "written" for p in replaced]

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
            The store description (see :meth:`read_meta`); None for a new store.

        Raises
        ------
        StoreError
            A foreign folder, another format or other parameters, a linked folder or lock.
        """
        meta = self.read_meta()
        self.check_links()
        if meta is not None and not recompute:
            why = refusal(self.root, meta, params)
            if why:
                raise StoreError(why)
        return meta

    def initialise(self, params: dict, recompute: bool = False) -> list[str]:
        """Create the store, or check it again, under the store lock; write ``store.json``.

        The check of :meth:`check_compatible` is repeated under the lock, so of two runs
        with other parameters starting on a new store, the second is refused.

        Parameters
        ----------
        params : dict
            The run's parameters.
        recompute : bool
            Rewrite ``store.json`` with ``params`` even when it holds other ones.

        Returns
        -------
        list of str
            What was repaired (a recovered ``store.json``) or will be (linked data files).

        Raises
        ------
        StoreError
            See :meth:`check_compatible`.
        OutputError
            The folder cannot be created or written.
        """
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"cannot create store {self.root}: {exc.strerror or exc}") from None
        if not os.access(self.root, os.W_OK | os.X_OK):
            raise OutputError(f"store folder is not writable: {self.root}")
        with self.lock():
            meta = self.check_compatible(params, recompute)
            notes = self.check_links()
            current = (isinstance(meta, dict) and not meta.get("recovered")
                       and meta.get("format") == STORE_FORMAT and meta.get("params") == params)
            if not current:
                if meta and meta.get("recovered"):
                    notes.append(f"{meta['recovered']}; rewritten")
                write_meta(self, params, meta)
            for sub in SUBFOLDERS:
                (self.root / sub).mkdir(exist_ok=True)
        self.clean_temporaries()
        return notes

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
            if path.name == ".lock" or path.is_symlink() or not path.is_file():
                continue
            try:
                if now - path.stat().st_mtime > older_than:
                    path.unlink()
                    removed += 1
            except OSError:  # renamed or removed by another run, or not ours: only litter
                continue
        return removed

    # -- locks ---------------------------------------------------------------------------
    def _open_lock(self, path: Path) -> int:
        try:
            return os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise StoreError(f"{path} is a symbolic link; a lock file must not be one: "
                                 "remove the link") from None
            raise StoreError(f"cannot open the lock {path}: {exc.strerror or exc}") from None

    @contextmanager
    def lock(self):
        """Exclusive store-wide lock for short read-modify-write steps (parameters, manifest).

        Yields
        ------
        None
            The lock is held inside the ``with`` block.
        """
        fd = self._open_lock(self.root / ".lock")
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

        Raises
        ------
        StoreError
            The lock cannot be created (a link, or a file where its folder should be).
        """
        path = self.root / "claims" / source / f"{target}.lock"
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:  # a file where the folder should be
            raise StoreError(f"cannot create the folder {path.parent} of the store: "
                             f"{exc.strerror or exc}") from None
        fd = self._open_lock(path)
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
