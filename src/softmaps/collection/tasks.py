"""The functions a collection runs on its Dask workers.

They are module-level functions so that workers import them by name; each returns its result
with the seconds it took in ``timings`` (``"total"`` of a shape, ``"task"`` of a map).
"""
from __future__ import annotations

import dataclasses
import tempfile
import time
import warnings
from pathlib import Path

from ..mesh import Mesh
from .shapes import compact_shape

__all__ = ["preprocess_task", "pair_task"]


def preprocess_task(payload, params):
    """Preprocess one shape.

    Parameters
    ----------
    payload : tuple (str, bytes) or Mesh
        The file's name and bytes (written to a temporary folder on the worker), or a mesh.
    params : MapParams
        With ``n_patches`` set.

    Returns
    -------
    Shape
        The compact shape (see :func:`softmaps.collection.shapes.compact_shape`), with the
        task's seconds as ``timings["total"]``.
    """
    from ..preprocess import preprocess

    t = time.perf_counter()
    if isinstance(payload, Mesh):
        shape = preprocess(payload, params.n_patches, **params.preprocess_options())
    else:
        fname, data = payload
        with tempfile.TemporaryDirectory(prefix="softmaps-") as d:
            path = Path(d) / fname
            path.write_bytes(data)
            shape = preprocess(path, params.n_patches, **params.preprocess_options())
    return compact_shape(shape, timings=dict(shape.timings, total=time.perf_counter() - t))


def pair_task(source, target, params):
    """Compute the soft map of one pair.

    Parameters
    ----------
    source, target : Shape
        Compact shapes.
    params : MapParams
        Its program parameters, time limit and threads are used (the shapes carry their
        preprocessing).

    Returns
    -------
    SoftMap
        ``A`` is ``(N1, N2)``, source patches as rows; the task's seconds are
        ``timings["task"]``. Solver warnings are silenced: the status travels in the map.
    """
    from ..pipeline import soft_map

    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sm = soft_map(source, target, params=params)
    return dataclasses.replace(sm, timings=dict(sm.timings, task=time.perf_counter() - t))
