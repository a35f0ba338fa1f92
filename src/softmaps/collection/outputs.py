"""What a collection store holds for its users: its current maps, and the collection-bases file."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import SoftmapsError, StoreError
from ..npz import read_npz, write_npz
from .files import write_file
from .keys import BASES_FORMAT, STORE_FORMAT, maps_digest, pair_key, program_params
from .store import OTHER_KEY, Store

__all__ = ["save_bases", "compute_bases", "load_bases", "load_collection_maps",
           "read_collection_maps"]


def save_bases(store: Store, bases: dict, metadata: dict) -> Path:
    """Write collection bases into the store's ``bases.npz``, atomically.

    Parameters
    ----------
    store : Store
    bases : dict
        ``{name: Basis}``; a basis has ``vectors`` ``(N, r) float64`` and
        ``singular_values`` ``(r - 1,) float64``.
    metadata : dict
        Provenance (which maps, which parameters); the sorted names are added.

    Returns
    -------
    Path
        :attr:`Store.bases_path`.
    """
    names = sorted(bases)
    arrays = {}
    for i, n in enumerate(names):
        arrays[f"vectors_{i}"] = bases[n].vectors
        arrays[f"singular_values_{i}"] = bases[n].singular_values
    meta = dict(metadata, names=names)
    return write_file(store.bases_path,
                      lambda p: write_npz(p, arrays, meta, format=BASES_FORMAT))

def compute_bases(st: Store, current: dict, params: dict, report) -> Path | None:
    """Collection bases (paper §5.2) of a run's current maps, into ``bases.npz``.

    Parameters
    ----------
    st : Store
    current : dict
        ``{(source, target): A}``, ``A`` ``(N1, N2)``; self maps are left out.
    params : dict
        The store's parameters, recorded with the bases.
    report : callable
        Takes one progress line.

    Returns
    -------
    Path or None
        The file; None when there are no maps or the bases cannot be computed from them
        (reported).
    """
    from ..analysis import collection_bases

    maps = {k: A for k, A in sorted(current.items()) if k[0] != k[1]}
    if not maps:
        return None
    try:
        bases = collection_bases(maps, skip_missing=True)
    except SoftmapsError as exc:
        report(f"collection bases skipped: {exc}")
        return None
    path = save_bases(st, bases, dict(pairs=[f"{s}/{t}" for s, t in sorted(maps)],
                                      maps_digest=maps_digest(maps), params=params))
    report(f"collection bases of {len(bases)} shapes from {len(maps)} maps -> {path}")
    return path


def load_bases(path: str | os.PathLike) -> tuple[dict, dict]:
    """The collection bases written by a collection run.

    Parameters
    ----------
    path : path-like
        A ``bases.npz``.

    Returns
    -------
    bases : dict
        ``{name: Basis}`` (see :class:`softmaps.analysis.Basis`).
    metadata : dict
        Its ``names``, ``pairs`` (``"source/target"``), ``maps_digest`` and ``params``.

    Raises
    ------
    StoreError
        Absent, unreadable or foreign file.
    """
    from ..analysis import Basis

    arrays, meta = read_npz(path, format=BASES_FORMAT, error=StoreError,
                            what="collection-bases file")
    names = meta.get("names")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names) or \
            len(set(names)) != len(names):
        raise StoreError(f"{path}: the bases' names are not a list of distinct names")
    bases = {}
    for i, n in enumerate(names):
        v, sv = arrays.get(f"vectors_{i}"), arrays.get(f"singular_values_{i}")
        if not (isinstance(v, np.ndarray) and isinstance(sv, np.ndarray)
                and v.dtype.kind == "f" and sv.dtype.kind == "f" and v.ndim == 2
                and sv.ndim == 1 and 1 <= v.shape[1] <= v.shape[0]
                and np.isfinite(v).all() and np.isfinite(sv).all()):
            raise StoreError(f"{path}: the basis of {n!r} is missing or malformed")
        bases[n] = Basis(vectors=v.astype(np.float64), singular_values=sv.astype(np.float64))
    return bases, meta


def read_collection_maps(store: str | os.PathLike) -> tuple[dict, dict, dict, list]:
    """The current maps of a store, and what was found wrong with its files.

    A map is current when its file is usable and its key matches the cached shapes' keys and
    the store's parameters.

    Parameters
    ----------
    store : path-like
        A store folder.

    Returns
    -------
    maps : dict
        ``{(source, target): SoftMap}``; ``A`` of a map is ``(N1, N2)``, source patches as rows.
    shapes : dict
        ``{name: metadata}`` of the usable cached shapes.
    stale : dict
        ``{(source, target): reason}`` of the stored maps left out.
    notes : list of str
        One line per unusable file (a recovered ``store.json``, a damaged shape or map).

    Raises
    ------
    StoreError
        Not a store, or a store of another format.
    """
    st = Store(store)
    meta = st.read_meta()
    if meta is None:
        raise StoreError(f"{st.root} is not a collection store (no store.json)")
    if meta.get("format") != STORE_FORMAT:
        raise StoreError(f"{st.root} is a store of format {meta.get('format')!r}; this version "
                         f"reads {STORE_FORMAT!r}")
    notes = [f"{meta['recovered']}; parameters taken from the newest map"] \
        if meta.get("recovered") else []
    prog = program_params(meta.get("params") or {})
    shapes = {}
    for n in st.shape_names():
        info, problem = st.read_shape_info(n)
        if info is not None:
            shapes[n] = info
        else:
            notes.append(f"cached shape {n} {problem}; its maps are left out")
    maps, stale = {}, {}
    for s, t in st.stored_pairs():
        loaded = st.read_map(s, t)
        if loaded.value is None:
            stale[(s, t)] = loaded.problem
            notes.append(f"map {s} -> {t} {loaded.problem}; left out")
        elif s not in shapes or t not in shapes:
            stale[(s, t)] = "its shapes are not in the store"
        elif meta.get("params") is not None and loaded.value.metadata["collection"].get(
                "key") != pair_key(shapes[s]["key"], shapes[t]["key"], prog):
            stale[(s, t)] = OTHER_KEY
        else:
            maps[(s, t)] = loaded.value
    return maps, shapes, stale, notes


def load_collection_maps(store: str | os.PathLike) -> tuple[dict, dict, dict]:
    """The current maps of a store.

    A map is current when its key matches the cached shapes' keys and the store's parameters.

    Parameters
    ----------
    store : path-like
        A store folder.

    Returns
    -------
    maps : dict
        ``{(source, target): SoftMap}``; ``A`` of a map is ``(N1, N2)``, source patches as rows.
    shapes : dict
        ``{name: metadata}`` of the usable cached shapes.
    stale : dict
        ``{(source, target): reason}`` of the stored maps left out.

    Raises
    ------
    StoreError
        Not a store, or a store of another format.
    """
    return read_collection_maps(store)[:3]
