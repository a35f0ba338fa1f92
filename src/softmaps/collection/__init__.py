"""Soft maps between all pairs of a shape collection, on Dask, into a resumable store (§5.2).

:func:`compute_collection` preprocesses every shape once (one task per shape, cached in the
store), computes the soft map of every requested ordered pair (one task per pair), writes each
map to the store as soon as it arrives, and finally computes the collection bases
(:func:`softmaps.analysis.collection_bases`) into ``bases.npz``. :func:`collection_report`
summarises a store: a per-pair table, validation scores, Figures 13 and 9(d).

The work runs on ``dask.distributed``: an embedded local cluster sized to this machine by
default, or an existing cluster given by its scheduler address; ``scheduler="serial"`` runs
it in the calling process instead. Dask is imported only when a collection is computed on a
cluster (an optional dependency: ``pip install "dask[distributed]"``).

The store is fault tolerant: each map is written atomically with a key hashing its inputs and
parameters and a checksum of its contents, so killing a run at any instant loses at most the
pairs in flight, rerunning computes only what is missing, stale or damaged (a damaged file is
recomputed and said, never fatal), the manifest is rebuilt from the map files when it
disagrees with them, and concurrent runs on one store split the pairs between them through
per-pair locks. Direction: the map of pair ``(s, t)`` has the source ``s``'s patches as rows.

Modules: :mod:`~.inputs` (shapes and pairs), :mod:`~.keys` (what a result depends on,
checksums), :mod:`~.files` (the one write helper, defensive reads, links), :mod:`~.store`
(the folder: layout, locks, shapes, maps), :mod:`~.meta` (``store.json``), :mod:`~.index`
(the manifest), :mod:`~.records` (failure records), :mod:`~.shapes` (what is cached of a
shape), :mod:`~.cluster` (Dask, or serial), :mod:`~.tasks` (what the workers run),
:mod:`~.schedule` (a run's loop), :mod:`~.runner` (the run), :mod:`~.result` (its outcome),
:mod:`~.outputs` (what a store holds: its maps, the bases file) and :mod:`~.report`.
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
