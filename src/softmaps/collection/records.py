"""The failure records of a collection store.

A failure record says why a shape or a pair failed and is removed once it succeeds; records
are derived data beside the map files (see :mod:`softmaps.collection.store`), read
defensively: an unusable record is ignored (and said so), never fatal. The manifest lives in
:mod:`softmaps.collection.index` (its functions are importable from here too).
"""
from __future__ import annotations

import time
from pathlib import Path

from .files import read_json, read_json_file, write_json

__all__ = ["record_failure", "clear_failure", "failures", "read_failures", "update_index",
           "read_index", "read_json", "write_json"]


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
    try:
        _failure_path(store, item).unlink(missing_ok=True)
    except OSError:  # a file where its folder should be: the record cannot exist there
        pass


def read_failures(store) -> tuple[dict, list[str]]:
    """The recorded failures, and the records that cannot be used.

    Parameters
    ----------
    store : Store

    Returns
    -------
    records : dict
        ``{"shapes": {name: record}, "maps": {(source, target): record}}``; a record is a
        dict whose ``"error"`` is the message.
    unusable : list of str
        One line per record left out (unreadable, not JSON, not a record, a link).
    """
    d = store.root / "failures"
    records, unusable = {"shapes": {}, "maps": {}}, []
    for kind, pattern in (("shapes", "*.json"), ("maps", "*/*.json")):
        folder = d / kind
        if folder.is_symlink() or not folder.is_dir():
            continue
        for p in sorted(folder.glob(pattern)):
            if p.name.startswith("."):
                continue
            rec, problem = read_json_file(p)
            if problem is None and not (isinstance(rec, dict) and isinstance(rec.get("error"),
                                                                               str)):
                problem = "is not a failure record"
            if problem is not None:
                unusable.append(f"failure record {p.relative_to(store.root)} {problem}; "
                                "ignored")
                continue
            records[kind][p.stem if kind == "shapes" else (p.parent.name, p.stem)] = rec
    return records, unusable


def failures(store) -> dict:
    """The recorded failures (unusable records are left out).

    Parameters
    ----------
    store : Store

    Returns
    -------
    dict
        ``{"shapes": {name: record}, "maps": {(source, target): record}}``.
    """
    return read_failures(store)[0]


# The manifest's functions, where they were first defined.
from .index import read_index, update_index  # noqa: E402
