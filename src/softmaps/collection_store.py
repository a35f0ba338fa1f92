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
in flight. The files of the maps are the truth: each carries a *key*, a hash of everything its
result depends on (the two input files' SHA-256, the preprocessing and program parameters and the
store format), and a file whose key differs from the one the current inputs give is stale and is
recomputed, never reused. The manifest is rebuilt from them under a lock.

Concurrent runs on one store coordinate with ``flock`` locks held by the process that computes a
pair (the kernel drops them if that process dies, even by SIGKILL); a run skips a pair locked by
another and takes it over if that run goes away without writing it.
"""
from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import re
import socket
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from . import __version__
from ._io import atomic_path
from .errors import MapFileError, OutputError, SoftmapsError

#: Version of the store layout and of its keys; a store of another format is refused.
STORE_FORMAT = "softmaps.collection/1"
SHAPE_FORMAT = "softmaps.collection.shape/1"
#: Leftover temporary files (of a killed run) older than this are removed on open.
STALE_TMP_SECONDS = 15 * 60
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")


class StoreError(SoftmapsError, ValueError):
    """A store folder cannot be used: not a store, another format, or other parameters."""


def check_name(name: str) -> str:
    """Shape names become file names: letters, digits and ``._+-``, not starting with a dot."""
    if not isinstance(name, str) or not _NAME.match(name) or len(name) > 200:
        raise StoreError(f"shape name {name!r} cannot be used in a store (use letters, digits "
                         "and ._+- only; rename the file)")
    return name


def digest(obj) -> str:
    """SHA-256 of a JSON-serialisable object (keys sorted), hex."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def file_sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(obj, indent=1, sort_keys=True, default=str) + "\n")


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return None


# -- compact shapes -------------------------------------------------------------------------
def compact_shape(shape):
    """The parts of a :class:`~softmaps.preprocess.Shape` the soft-map program needs.

    The eigenvectors ``(n, k)`` and the centre distances ``(N, n)`` are dropped (replaced by
    empty arrays): they are several MB per shape and no pair computation reads them, so what
    is cached and shipped to the workers stays small.
    """
    from .preprocess import Shape
    from .spectral import Spectrum

    n, N = shape.mesh.n_vertices, shape.patches.n_patches
    spec = Spectrum(evals=shape.spectrum.evals, evecs=np.zeros((n, 0)), mass=shape.spectrum.mass)
    return Shape(mesh=shape.mesh, spectrum=spec, descriptor=shape.descriptor,
                 patches=shape.patches, center_distances=np.zeros((N, 0)),
                 params=dict(shape.params), timings=dict(shape.timings))


def _shape_arrays(shape) -> dict:
    m, p = shape.mesh, shape.patches
    return dict(V=m.V, F=m.F, scale=np.float64(m.scale), original_index=m.original_index,
                evals=shape.spectrum.evals, mass=shape.spectrum.mass,
                descriptor=shape.descriptor, labels=p.labels, centers=p.centers,
                areas=p.areas, edges=p.edges, lengths=p.lengths)


def _shape_from_arrays(a: dict, meta: dict):
    from .mesh import Mesh
    from .patches import Patches
    from .preprocess import Shape
    from .spectral import Spectrum

    mesh = Mesh(V=a["V"], F=a["F"].astype(np.int64), scale=float(a["scale"]),
                original_index=a["original_index"].astype(np.int64), name=meta["mesh_name"])
    n = mesh.n_vertices
    patches = Patches(labels=a["labels"].astype(np.int64), centers=a["centers"].astype(np.int64),
                      areas=a["areas"], edges=a["edges"].astype(np.int64), lengths=a["lengths"])
    if a["descriptor"].shape[0] != n or patches.labels.shape != (n,):
        raise ValueError("inconsistent shape arrays")
    spec = Spectrum(evals=a["evals"], evecs=np.zeros((n, 0)), mass=a["mass"])
    return Shape(mesh=mesh, spectrum=spec, descriptor=a["descriptor"], patches=patches,
                 center_distances=np.zeros((patches.n_patches, 0)),
                 params=dict(meta.get("params", {})), timings=dict(meta.get("timings", {})))


class Store:
    """A collection store folder (see the module notes for its layout)."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)

    # -- paths ---------------------------------------------------------------------------
    @property
    def meta_path(self) -> Path:
        return self.root / "store.json"

    @property
    def index_path(self) -> Path:
        return self.root / "index.json"

    @property
    def bases_path(self) -> Path:
        return self.root / "bases.npz"

    def shape_path(self, name: str) -> Path:
        return self.root / "shapes" / f"{name}.npz"

    def map_path(self, source: str, target: str) -> Path:
        return self.root / "maps" / source / f"{target}.npz"

    def shape_failure_path(self, name: str) -> Path:
        return self.root / "failures" / "shapes" / f"{name}.json"

    def map_failure_path(self, source: str, target: str) -> Path:
        return self.root / "failures" / "maps" / source / f"{target}.json"

    # -- opening -------------------------------------------------------------------------
    def read_meta(self) -> dict | None:
        """``store.json`` or None for a folder that is absent or empty; raises for a foreign
        folder or an unreadable store description."""
        if not self.root.exists():
            return None
        if not self.root.is_dir():
            raise StoreError(f"store path is not a folder: {self.root}")
        meta_exists = self.meta_path.exists()
        if not meta_exists:
            visible = [p for p in self.root.iterdir() if not p.name.startswith(".")]
            if not visible:
                return None
            raise StoreError(f"{self.root} is not a collection store (no store.json) and is not "
                             "empty; use another --store")
        meta = _read_json(self.meta_path)
        if not isinstance(meta, dict):
            raise StoreError(f"{self.meta_path} is unreadable; use another --store, or "
                             "--recompute to start this store afresh")
        return meta

    def check_compatible(self, params: dict, recompute: bool = False) -> dict | None:
        """Refuse a store of another format or with other parameters (unless ``recompute``).

        Returns the current ``store.json`` (None for a new store). Writes nothing.
        """
        try:
            meta = self.read_meta()
        except StoreError:
            if recompute and self.root.is_dir() and not self.meta_path.exists():
                raise  # never take over a foreign folder, even with --recompute
            if recompute:
                return {}
            raise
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
        """Create the folders and (re)write ``store.json`` with ``params``."""
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            for sub in ("shapes", "maps", "failures", "claims"):
                (self.root / sub).mkdir(exist_ok=True)
        except OSError as exc:
            raise OutputError(f"cannot create store {self.root}: {exc.strerror or exc}") from None
        if not os.access(self.root, os.W_OK | os.X_OK):
            raise OutputError(f"store folder is not writable: {self.root}")
        with self.lock():
            meta = _read_json(self.meta_path)
            if (isinstance(meta, dict) and meta.get("format") == STORE_FORMAT
                    and meta.get("params") == params):
                return
            created = meta.get("created") if isinstance(meta, dict) else None
            _write_json(self.meta_path, dict(
                format=STORE_FORMAT, params=params, created=created or time.time(),
                updated=time.time(), versions=dict(softmaps=__version__)))
        self.clean_temporaries()

    def clean_temporaries(self, older_than: float = STALE_TMP_SECONDS) -> int:
        """Remove temporary files left by killed runs (only old ones: a live concurrent run
        may be writing a fresh one). Returns how many were removed."""
        now, removed = time.time(), 0
        for path in self.root.rglob(".*"):
            if not path.is_file() or path.name == ".lock":
                continue
            try:
                if now - path.stat().st_mtime > older_than:
                    path.unlink()
                    removed += 1
            except OSError:
                pass
        return removed

    # -- locks ---------------------------------------------------------------------------
    @contextmanager
    def lock(self):
        """Exclusive store-wide lock for short read-modify-write steps (the manifest)."""
        fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)

    def claim(self, source: str, target: str) -> int | None:
        """Take the pair's lock without waiting: a file descriptor to pass to :meth:`release`,
        or None when another live process holds it."""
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
        try:  # who holds it, for people looking at the folder
            os.ftruncate(fd, 0)
            os.write(fd, f"{socket.gethostname()} {os.getpid()} {time.time():.0f}\n".encode())
        except OSError:
            pass
        return fd

    @staticmethod
    def release(fd: int | None) -> None:
        if fd is not None:
            os.close(fd)  # closing the last descriptor drops the flock

    # -- shapes --------------------------------------------------------------------------
    def load_shape(self, name: str, key: str):
        """The cached shape ``name`` if its key is ``key``, else None."""
        path = self.shape_path(name)
        try:
            with np.load(path, allow_pickle=False) as z:
                a = {k: z[k] for k in z.files}
            meta = json.loads(str(a.pop("metadata")))
            if meta.get("format") != SHAPE_FORMAT or meta.get("key") != key:
                return None
            return _shape_from_arrays(a, meta)
        except FileNotFoundError:
            return None
        except Exception:  # corrupt or foreign file: recompute it
            return None

    def save_shape(self, name: str, shape, key: str, info: dict) -> Path:
        path = self.shape_path(name)
        meta = dict(info, format=SHAPE_FORMAT, key=key, name=name, mesh_name=shape.mesh.name,
                    params=shape.params, timings=shape.timings, saved=time.time())
        arrays = _shape_arrays(shape)
        arrays["metadata"] = np.array(json.dumps(meta, default=str))
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path, suffix=".npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
        return path

    def shape_info(self, name: str) -> dict | None:
        """Metadata of the cached shape ``name`` (without loading its arrays)."""
        try:
            with np.load(self.shape_path(name), allow_pickle=False) as z:
                return json.loads(str(z["metadata"]))
        except Exception:
            return None

    def shape_names(self) -> list[str]:
        d = self.root / "shapes"
        return sorted(p.stem for p in d.glob("*.npz") if not p.name.startswith(".")) \
            if d.is_dir() else []

    # -- maps ----------------------------------------------------------------------------
    def load_map(self, source: str, target: str, key: str | None = None):
        """The stored map ``source -> target`` if present, valid and (given ``key``) current;
        else None."""
        from .softmap import SoftMap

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
        """Write the map with its key and provenance, atomically; clear its failure record."""
        import dataclasses

        path = self.map_path(source, target)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = dict(sm.metadata)
        meta["collection"] = dict(info, format=STORE_FORMAT, key=key, source=source,
                                  target=target, saved=time.time(),
                                  host=socket.gethostname())
        dataclasses.replace(sm, metadata=meta).save(path)
        self.clear_map_failure(source, target)
        return path

    def stored_pairs(self) -> list[tuple[str, str]]:
        d = self.root / "maps"
        if not d.is_dir():
            return []
        return sorted((p.parent.name, p.stem) for p in d.glob("*/*.npz")
                      if not p.name.startswith("."))

    # -- failures ------------------------------------------------------------------------
    def record_shape_failure(self, name: str, info: dict) -> None:
        _write_json(self.shape_failure_path(name), dict(info, name=name, time=time.time()))

    def clear_shape_failure(self, name: str) -> None:
        try:
            self.shape_failure_path(name).unlink()
        except FileNotFoundError:
            pass

    def record_map_failure(self, source: str, target: str, info: dict) -> None:
        _write_json(self.map_failure_path(source, target),
                    dict(info, source=source, target=target, time=time.time()))

    def clear_map_failure(self, source: str, target: str) -> None:
        try:
            self.map_failure_path(source, target).unlink()
        except FileNotFoundError:
            pass

    def failures(self) -> dict:
        """``{"shapes": {name: record}, "maps": {(s, t): record}}`` of the recorded failures."""
        out: dict = {"shapes": {}, "maps": {}}
        d = self.root / "failures"
        for p in sorted((d / "shapes").glob("*.json")):
            if not p.name.startswith("."):
                rec = _read_json(p)
                if rec is not None:
                    out["shapes"][p.stem] = rec
        for p in sorted((d / "maps").glob("*/*.json")):
            if not p.name.startswith("."):
                rec = _read_json(p)
                if rec is not None:
                    out["maps"][(p.parent.name, p.stem)] = rec
        return out

    # -- manifest ------------------------------------------------------------------------
    def update_index(self, entries: dict[tuple[str, str], dict]) -> None:
        """Merge summary ``entries`` into ``index.json`` (under the store lock), dropping
        entries whose map file is gone."""
        with self.lock():
            index = _read_json(self.index_path)
            if not isinstance(index, dict) or index.get("format") != STORE_FORMAT:
                index = dict(format=STORE_FORMAT, maps={})
            maps = index.setdefault("maps", {})
            for (s, t), e in entries.items():
                maps[f"{s}/{t}"] = e
            for k in list(maps):
                s, _, t = k.partition("/")
                if not self.map_path(s, t).is_file():
                    del maps[k]
            index["updated"] = time.time()
            _write_json(self.index_path, index)

    def read_index(self) -> dict:
        index = _read_json(self.index_path)
        if not isinstance(index, dict):
            return {}
        return {tuple(k.split("/", 1)): v for k, v in index.get("maps", {}).items()}
