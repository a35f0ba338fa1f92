"""Reading the results of a collection store: its current maps and its collection bases."""
from __future__ import annotations

import os

from ..errors import StoreError
from ..npz import read_npz
from .keys import BASES_FORMAT, STORE_FORMAT, pair_key, program_params
from .store import Store

__all__ = ["load_bases", "load_collection_maps"]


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
