"""The JSON records of a collection store: failure records and the manifest (``index.json``).

They are derived data beside the map files (see :mod:`softmaps.collection.store`): a failure
record says why a shape or a pair failed and is removed once it succeeds; the manifest holds
one summary entry per stored map and is rewritten under the store lock.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from .._io import atomic_path
from .keys import STORE_FORMAT

__all__ = ["record_failure", "clear_failure", "failures", "update_index", "read_index",
           "read_json", "write_json"]


def write_json(path: Path, obj) -> None:
    """Write JSON atomically (its folder is created).

    Parameters
    ----------
    path : Path
    obj : object
        Written indented, keys sorted (``str`` for values JSON does not know).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(obj, indent=1, sort_keys=True, default=str) + "\n")


def read_json(path: Path):
    """A JSON file's contents.

    Parameters
    ----------
    path : Path

    Returns
    -------
    object or None
        None when the file is absent, unreadable or not JSON.
    """
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):  # ValueError: bad JSON or bad UTF-8
        return None


def _failure_path(store, item) -> Path:
    if isinstance(item, str):
        return store.root / "failures" / "shapes" / f"{item}.json"
    source, target = item
    return store.root / "failures" / "maps" / source / f"{target}.json"


def record_failure(store, item, info: dict) -> None:
    """Write why a shape or a pair failed.

    Parameters
    ----------
    store : Store
    item : str or (str, str)
        A shape's name, or a pair ``(source, target)``.
    info : dict
        The record (``"error"``: the message), JSON-serialisable.
    """
    who = dict(name=item) if isinstance(item, str) else dict(source=item[0], target=item[1])
    write_json(_failure_path(store, item), dict(info, **who, time=time.time()))


def clear_failure(store, item) -> None:
    """Remove the failure record of a shape or a pair, if any.

    Parameters
    ----------
    store : Store
    item : str or (str, str)
        A shape's name, or a pair ``(source, target)``.
    """
    _failure_path(store, item).unlink(missing_ok=True)


def failures(store) -> dict:
    """The recorded failures.

    Parameters
    ----------
    store : Store

    Returns
    -------
    dict
        ``{"shapes": {name: record}, "maps": {(source, target): record}}``.
    """
    d = store.root / "failures"
    records = {"shapes": {}, "maps": {}}
    for kind, pattern in (("shapes", "*.json"), ("maps", "*/*.json")):
        for p in sorted((d / kind).glob(pattern)):
            rec = None if p.name.startswith(".") else read_json(p)
            if rec is not None:
                records[kind][p.stem if kind == "shapes" else (p.parent.name, p.stem)] = rec
    return records


def update_index(store, entries: dict[tuple[str, str], dict]) -> None:
    """Merge summary entries into ``index.json`` under the store lock.

    Parameters
    ----------
    store : Store
    entries : dict
        ``{(source, target): summary}``; entries whose map file is gone are dropped.
    """
    with store.lock():
        index = read_json(store.index_path)
        if not isinstance(index, dict) or index.get("format") != STORE_FORMAT:
            index = dict(format=STORE_FORMAT, maps={})
        maps = index.setdefault("maps", {})
        for (s, t), e in entries.items():
            maps[f"{s}/{t}"] = e
        for k in list(maps):
            s, _, t = k.partition("/")
            if not store.map_path(s, t).is_file():
                del maps[k]
        index["updated"] = time.time()
        write_json(store.index_path, index)


def read_index(store) -> dict:
    """The manifest's entries.

    Parameters
    ----------
    store : Store

    Returns
    -------
    dict
        ``{(source, target): summary}``.
    """
    index = read_json(store.index_path)
    if not isinstance(index, dict):
        return {}
    return {tuple(k.split("/", 1)): v for k, v in index.get("maps", {}).items()}
