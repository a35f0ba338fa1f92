"""The manifest of a collection store, ``index.json``: derived from the map files alone.

It holds one summary entry per usable map file (:func:`index_entry`: its key, checksum,
lambda*, sharpness, status, solver, solve time, and the file's signature), keyed
``"source/target"``. A run merges the entry of each map it writes (:func:`update_index`) and,
when it starts and ends, checks the manifest against the files (:func:`sync_index`): an entry
whose file signature differs from the file is re-derived from the file, a file without an
entry is added (a run killed between writing a map and its entry), an entry without a usable
file is dropped, and an unreadable manifest is rebuilt; each repair is said.
"""
from __future__ import annotations

import json
import time

from .files import file_signature, read_json_file, write_json
from .keys import STORE_FORMAT

__all__ = ["index_entry", "update_index", "read_index", "read_index_file", "sync_index"]


def index_entry(store, source: str, target: str, sm, signature: list | None) -> dict:
    """The manifest's entry of a stored map: a summary of the file alone.

    Parameters
    ----------
    store : Store
    source, target : str
    sm : SoftMap
        The map as stored (its ``metadata["collection"]`` is read).
    signature : list of int or None
        :func:`~softmaps.collection.files.file_signature` of its file.

    Returns
    -------
    dict
        ``file``, ``key``, ``checksum``, ``lambda_``, ``E_s``, ``sharpness_ratio``,
        ``status``, ``solver``, ``solve_s``, ``time`` (when it was saved), ``stat``.
    """
    info = sm.metadata.get("collection", {})
    return dict(file=f"maps/{source}/{target}.npz", key=info.get("key"),
                checksum=info.get("checksum"), lambda_=float(sm.lambda_), E_s=float(sm.E_s),
                sharpness_ratio=float(sm.sharpness_ratio), status=str(sm.status),
                solver=str(sm.solver), solve_s=float(sm.timings.get("solve", 0.0)),
                time=info.get("saved"), stat=signature)


def read_index_file(store) -> tuple[dict, str | None]:
    """The manifest's entries, and why it cannot be used.

    Parameters
    ----------
    store : Store

    Returns
    -------
    entries : dict
        ``{(source, target): entry}`` of the well-formed entries.
    problem : str or None
        None when the file is absent or well-formed; else what is wrong with it.
    """
    index, problem = read_json_file(store.index_path)
    if index is None:
        return {}, problem
    maps = index.get("maps") if isinstance(index, dict) else None
    if not isinstance(index, dict) or index.get("format") != STORE_FORMAT or \
            not isinstance(maps, dict):
        return {}, "is not a manifest of this store format"
    entries = {}
    for k, v in maps.items():
        s, sep, t = k.partition("/")
        if not (sep and s and t and isinstance(v, dict)):
            problem = "has malformed entries"
            continue
        entries[(s, t)] = v
    return entries, problem


def read_index(store) -> dict:
    """The manifest's entries.

    Parameters
    ----------
    store : Store

    Returns
    -------
    dict
        ``{(source, target): summary}`` (empty when the manifest is absent or unusable).
    """
    return read_index_file(store)[0]


def _write(store, entries: dict) -> None:
    write_json(store.index_path, dict(format=STORE_FORMAT, updated=time.time(),
                                      maps={f"{s}/{t}": e for (s, t), e in
                                            sorted(entries.items())}))


def update_index(store, entries: dict[tuple[str, str], dict]) -> None:
    """Merge summary entries into ``index.json`` under the store lock.

    Parameters
    ----------
    store : Store
    entries : dict
        ``{(source, target): entry}`` (see :func:`index_entry`); entries whose map file is
        gone are dropped.
    """
    with store.lock():
        index = read_index(store)
        index.update(entries)
        _write(store, {(s, t): e for (s, t), e in index.items()
                       if store.map_path(s, t).is_file()})


def _same(a: dict, b: dict) -> bool:
    """Entries are equal as JSON (a NaN equals itself there)."""
    return json.dumps(a, sort_keys=True, default=str) == json.dumps(b, sort_keys=True, default=str)


def _describe(added: int, dropped: int, changed: int) -> str:
    parts = [(added, ("map file", "map files"), "not indexed"),
             (dropped, ("entry", "entries"), "without a usable file"),
             (changed, ("entry", "entries"), "out of date")]
    return ", ".join(f"{n} {words[n != 1]} {how}" for n, words, how in parts if n)


def _in_flight(store, source: str, target: str) -> bool:
    """Another live run holds the pair's claim (it writes the map, then its entry)."""
    fd = store.claim(source, target)
    store.release(fd)
    return fd is None


def sync_index(store, checked: dict | None = None) -> list[str]:
    """Make ``index.json`` agree with the map files, under the store lock.

    Parameters
    ----------
    store : Store
    checked : dict, optional
        ``{(source, target): Loaded}`` of the map files this run has read already (see
        :meth:`Store.read_map <softmaps.collection.store.Store.read_map>`); they are not read
        again while their signature holds. Every other file whose signature differs from
        its entry's is read and checked.

    Returns
    -------
    list of str
        What was repaired (empty when the manifest agreed with the files); only the
        unusable files this run had not read already are named.
    """
    checked = checked or {}
    notes = []
    with store.lock():
        old, problem = read_index_file(store)
        new = {}
        for s, t in store.stored_pairs():
            sig = file_signature(store.map_path(s, t))
            if sig is None:
                continue
            loaded = checked.get((s, t))
            if loaded is not None and loaded.signature != sig:
                loaded = None  # rewritten since it was read
            if loaded is not None and loaded.damaged:
                continue  # unusable, and already said by this run
            if loaded is not None and loaded.value is not None:
                new[(s, t)] = index_entry(store, s, t, loaded.value, sig)
            elif old.get((s, t), {}).get("stat") == sig:
                new[(s, t)] = old[(s, t)]
            elif _in_flight(store, s, t):
                if (s, t) in old:  # being written by a live run, which indexes it itself
                    new[(s, t)] = old[(s, t)]
            else:
                loaded = store.read_map(s, t)
                if loaded.value is None:
                    notes.append(f"map {s} -> {t} {loaded.problem}; left out of the index")
                    continue
                new[(s, t)] = index_entry(store, s, t, loaded.value, sig)
        changed = sum(1 for k in new.keys() & old.keys() if not _same(new[k], old[k]))
        if new.keys() != old.keys() or changed or problem:
            added = len(new.keys() - old.keys())
            dropped = len(old.keys() - new.keys())
            why = f"index.json {problem}" if problem else \
                f"index.json disagreed with the map files ({_describe(added, dropped, changed)})"
            _write(store, new)
            notes.append(f"{why}; rebuilt from the map files")
    return notes
