"""What a collection store holds for its users: its current maps, and the collection-bases file."""
from __future__ import annotations

import os
from pathlib import Path

from ..errors import SoftmapsError, StoreError
from ..npz import read_npz, write_npz
from .keys import BASES_FORMAT, STORE_FORMAT, maps_digest, pair_key, program_params
from .store import Store

__all__ = ["save_bases", "compute_bases", "load_bases", "load_collection_maps"]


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
    return write_npz(store.bases_path, arrays, dict(metadata, names=names), format=BASES_FORMAT)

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
    if not isinstance(names, list) or not all(
            f"{a}_{i}" in arrays for i in range(len(names))
            for a in ("vectors", "singular_values")):
        raise StoreError(f"{path}: the bases do not match their list of names")
    bases = {n: Basis(vectors=arrays[f"vectors_{i}"],
                      singular_values=arrays[f"singular_values_{i}"])
             for i, n in enumerate(names)}
    return bases, meta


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
        ``{name: metadata}`` of the readable cached shapes.
    stale : dict
        ``{(source, target): reason}`` of the stored maps left out.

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
    prog = program_params(meta.get("params", {}))
    shapes = {n: st.shape_info(n) for n in st.shape_names()}
    shapes = {n: m for n, m in shapes.items() if m}
    maps, stale = {}, {}
    for s, t in st.stored_pairs():
        if s not in shapes or t not in shapes:
            stale[(s, t)] = "its shapes are not in the store"
            continue
        sm = st.load_map(s, t)
        if sm is None:
            stale[(s, t)] = "unreadable map file"
        elif sm.metadata["collection"].get("key") != pair_key(shapes[s]["key"],
                                                              shapes[t]["key"], prog):
            stale[(s, t)] = "computed from other inputs or parameters"
        else:
            maps[(s, t)] = sm
    return maps, shapes, stale
