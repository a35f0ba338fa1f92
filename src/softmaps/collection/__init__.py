"""Soft maps between all pairs of a shape collection, on Dask, into a resumable store (§5.2).

:func:`compute_collection` preprocesses every shape once (one task per shape, cached in the
store), computes the soft map of every requested ordered pair (one task per pair), writes each
map to the store as soon as it arrives, and finally computes the collection bases
(:func:`softmaps.analysis.collection_bases`) into ``bases.npz``. :func:`collection_report`
summarises a store: a per-pair table, validation scores, Figures 13 and 9(d).

The work runs on ``dask.distributed``: an embedded local cluster sized to this machine by
default, or an existing cluster given by its scheduler address. Dask is imported only when a
collection is computed (an optional dependency: ``pip install "dask[distributed]"``).

The store is fault tolerant: each map is written atomically with a key hashing its inputs and
parameters, so killing a run loses at most the pairs in flight, rerunning computes only what is
missing or stale, and concurrent runs on one store split the pairs between them through
per-pair locks. Direction: the map of pair ``(s, t)`` has the source ``s``'s patches as rows.

Modules: :mod:`~.inputs` (shapes and pairs), :mod:`~.keys` (what a result depends on),
:mod:`~.store` (the folder: layout, locks, atomic files), :mod:`~.records` (failure records,
the manifest), :mod:`~.shapes` (what is cached of a shape), :mod:`~.cluster` (Dask),
:mod:`~.tasks` (what the workers run), :mod:`~.runner` (the run), :mod:`~.result` (its
outcome), :mod:`~.outputs` (what a store holds: its maps, the bases file) and :mod:`~.report`.
"""
from __future__ import annotations

from ..errors import SchedulerError, StoreError
from .inputs import read_pairs
from .report import CollectionReport, collection_report
from .result import CollectionResult
from .outputs import load_bases, load_collection_maps
from .runner import compute_collection
from .store import Store

__all__ = ["compute_collection", "CollectionResult", "collection_report", "CollectionReport",
           "read_pairs", "load_bases", "load_collection_maps", "Store", "StoreError",
           "SchedulerError"]
