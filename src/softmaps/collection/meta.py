"""``store.json``: a store's format and parameters, read defensively, recovered from the maps.

``store.json`` says which parameters a store's results were computed with, so that a run with
other ones is refused instead of overwriting them. Every map file records the same parameters
(``metadata["collection"]["params"]``), so a ``store.json`` that is missing, unreadable or
damaged in a folder laid out as a store is recovered from the newest readable map (or, without
any, accepts the run's parameters: there are no results to protect) and rewritten.
"""
from __future__ import annotations

import time

from .. import __version__
from ..errors import StoreError
from .files import read_json_file, write_json
from .keys import STORE_FORMAT

__all__ = ["SUBFOLDERS", "STORE_ENTRIES", "read_meta", "refusal", "write_meta"]

#: Folders of a store.
SUBFOLDERS = ("shapes", "maps", "failures", "claims")
#: What a store folder may hold besides hidden files (``report`` is the report's default).
STORE_ENTRIES = frozenset(SUBFOLDERS + ("store.json", "index.json", "bases.npz", "report"))


def _newest_map_params(store) -> dict | None:
    """The parameters recorded by the newest readable map of the store, if any."""
    best, params = None, None
    for s, t in store.stored_pairs():
        sm = store.read_map(s, t).value
        if sm is None:
            continue
        info = sm.metadata["collection"]
        saved = info.get("saved")
        saved = saved if isinstance(saved, (int, float)) else 0.0
        if isinstance(info.get("params"), dict) and (best is None or saved > best):
            best, params = saved, info["params"]
    return params


def read_meta(store) -> dict | None:
    """A store's description: its ``store.json``, or one recovered from its map files.

    Parameters
    ----------
    store : Store

    Returns
    -------
    dict or None
        None for an absent or empty folder (a new store). Else ``store.json``'s object
        (``format``, ``params``, ...), or, when it is missing or unusable in a folder that
        holds nothing but a store's entries, ``{"format": STORE_FORMAT, "params": P,
        "recovered": why}`` with ``P`` the parameters of the newest readable map (None when
        there is none).

    Raises
    ------
    StoreError
        The path is not a folder, cannot be listed, or holds other files than a store's.
    """
    root = store.root
    if not root.exists():
        return None
    if not root.is_dir():
        raise StoreError(f"store path is not a folder: {root}")
    try:
        visible = {p.name for p in root.iterdir() if not p.name.startswith(".")}
    except OSError as exc:
        raise StoreError(f"cannot read the store folder {root}: "
                         f"{exc.strerror or exc}") from None
    meta, problem = read_json_file(store.meta_path)
    if meta is None and problem is None:
        if not visible:
            return None
        problem = "is missing"
    if meta is not None and not (isinstance(meta, dict) and isinstance(meta.get("format"), str)
                                 and isinstance(meta.get("params"), dict)):
        problem = "is not a store description"
    if problem is None:
        return meta
    if not visible <= STORE_ENTRIES:  # never take over a folder that holds other things
        if "store.json" in visible:
            raise StoreError(f"{store.meta_path} {problem} and {root} holds files a store "
                             "does not; use another --store")
        raise StoreError(f"{root} is not a collection store (no store.json) and is not "
                         "empty; use another --store")
    return dict(format=STORE_FORMAT, params=_newest_map_params(store),
                recovered=f"store.json {problem}")


def refusal(root, meta: dict, params: dict) -> str | None:
    """Why a run with ``params`` must not write into a store described by ``meta``.

    Parameters
    ----------
    root : Path
        The store (for the message).
    meta : dict
        See :func:`read_meta`.
    params : dict
        The run's parameters.

    Returns
    -------
    str or None
        The message of the refusal; None when the run may go on.
    """
    fmt = meta.get("format")
    if fmt != STORE_FORMAT:
        versions = meta.get("versions")
        by = versions.get("softmaps", "?") if isinstance(versions, dict) else "?"
        return (f"{root} is a store of format {fmt!r} (written by softmaps {by}); this "
                f"version reads {STORE_FORMAT!r}. Use another --store, or --recompute to "
                "recompute its results in place")
    old = meta.get("params")
    if old is None:  # recovered, and no map to protect
        return None
    diffs = [f"{k} {old.get(k)!r} -> {v!r}" for k, v in sorted(params.items())
             if old.get(k) != v]
    diffs += [f"{k} {v!r} -> (unset)" for k, v in sorted(old.items()) if k not in params]
    if not diffs:
        return None
    whose = (f" ({meta['recovered']}; the parameters of its newest map)"
             if meta.get("recovered") else "")
    return (f"{root} was computed with other parameters ({'; '.join(diffs)}){whose}. Use "
            "another --store, run with the store's parameters, or pass --recompute to "
            "recompute its results with the new ones")


def write_meta(store, params: dict, meta: dict | None) -> None:
    """Write ``store.json`` (the caller holds the store lock).

    Parameters
    ----------
    store : Store
    params : dict
        The run's parameters.
    meta : dict or None
        The description it replaces (its creation time is kept).
    """
    created = meta.get("created") if isinstance(meta, dict) else None
    if not isinstance(created, (int, float)):
        created = time.time()
    write_json(store.meta_path, dict(format=STORE_FORMAT, params=params, created=created,
                                     updated=time.time(), versions=dict(softmaps=__version__)))
