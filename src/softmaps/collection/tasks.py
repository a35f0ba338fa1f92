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

from .._memo import Memo, arrays_sha256
from ..mesh import Mesh
from .shapes import compact_shape, full_shape

__all__ = ["preprocess_task", "pair_task"]

#: Shapes a worker process keeps with their eigenvectors and centre distances recomputed
#: (about 7 MB each at 5,000 vertices): a collection's pairs reuse each shape many times.
FULL_SHAPES_KEPT = 8
_full_parts = Memo()  # shared by the threads of a worker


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
        ``timings["task"]`` (with the eigenvectors and centre distances a spectral refinement
        recomputes, :func:`~softmaps.collection.shapes.full_shape`). Solver warnings are
        silenced: the status travels in the map.
    """
    from ..pipeline import soft_map

    t = time.perf_counter()
    if params.refine and params.refine_method == "spectral":
        source, target = _full(source), _full(target)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sm = soft_map(source, target, params=params)
    return dataclasses.replace(sm, timings=dict(sm.timings, task=time.perf_counter() - t))


def _full(shape):
    """:func:`~softmaps.collection.shapes.full_shape`, remembered per worker process.

    Keyed by what determines the result: the mesh, the patch centres and the stored
    eigenvalues and masses; the :data:`FULL_SHAPES_KEPT` most recently used are kept.
    """
    key = arrays_sha256(dict(V=shape.mesh.V, F=shape.mesh.F, centers=shape.patches.centers,
                             evals=shape.spectrum.evals, mass=shape.spectrum.mass))
    parts = _full_parts.get(key)
    if parts is None:
        full = full_shape(shape)
        for a in (full.spectrum.evecs, full.center_distances):
            a.flags.writeable = False  # shared by the tasks that reuse it
        parts = (full.spectrum, full.center_distances)
        _full_parts.put(key, parts, FULL_SHAPES_KEPT)
    return dataclasses.replace(shape, spectrum=parts[0], center_distances=parts[1])
