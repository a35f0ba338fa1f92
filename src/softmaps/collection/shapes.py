"""Compact shapes: what a collection caches and ships of a preprocessed shape, and its arrays.

A pair computation needs a shape's mesh, spectrum values and masses, descriptor and patches,
never its eigenvectors ``(n, k)`` or its centre distances ``(N, n)``: several MB per shape.
The compact shape replaces them by empty arrays, and is stored as the named arrays below.
"""
from __future__ import annotations

import numpy as np

__all__ = ["compact_shape", "shape_arrays", "shape_from_arrays", "SHAPE_ARRAYS"]

#: Entries of a cached shape's file.
SHAPE_ARRAYS = ("V", "F", "scale", "original_index", "evals", "mass", "descriptor", "labels",
                "centers", "areas", "edges", "lengths")


def compact_shape(shape, timings: dict | None = None):
    """The parts of a :class:`~softmaps.preprocess.Shape` the soft-map program needs.

    Parameters
    ----------
    shape : Shape
    timings : dict, optional
        Timings of the result (default: a copy of ``shape.timings``).

    Returns
    -------
    Shape
        The same mesh, descriptor and patches; the eigenvectors become ``(n, 0)`` and the
        centre distances ``(N, 0)``: they are several MB per shape and no pair computation
        reads them, so what is cached and shipped to the workers stays small.
    """
    from ..preprocess import Shape
    from ..spectral import Spectrum

    n, N = shape.mesh.n_vertices, shape.patches.n_patches
    spec = Spectrum(evals=shape.spectrum.evals, evecs=np.zeros((n, 0)), mass=shape.spectrum.mass)
    return Shape(mesh=shape.mesh, spectrum=spec, descriptor=shape.descriptor,
                 patches=shape.patches, center_distances=np.zeros((N, 0)),
                 params=dict(shape.params),
                 timings=dict(shape.timings if timings is None else timings))


def shape_arrays(shape) -> dict:
    """The arrays of a compact shape's file.

    Parameters
    ----------
    shape : Shape

    Returns
    -------
    dict
        Keys :data:`SHAPE_ARRAYS`: the mesh's ``V`` ``(n, 3)``, ``F`` ``(m, 3)``, ``scale``
        (0-d) and ``original_index`` ``(n,)``; the spectrum's ``evals`` ``(k,)`` and ``mass``
        ``(n,)``; the ``descriptor`` ``(n, K)``; the patches' ``labels`` ``(n,)``,
        ``centers`` ``(N,)``, ``areas`` ``(N,)``, ``edges`` ``(E, 2)`` and ``lengths`` ``(E,)``.
    """
    m, p = shape.mesh, shape.patches
    return dict(V=m.V, F=m.F, scale=np.float64(m.scale), original_index=m.original_index,
                evals=shape.spectrum.evals, mass=shape.spectrum.mass,
                descriptor=shape.descriptor, labels=p.labels, centers=p.centers,
                areas=p.areas, edges=p.edges, lengths=p.lengths)


def shape_from_arrays(a: dict, meta: dict):
    """The compact shape of :func:`shape_arrays`' arrays.

    Parameters
    ----------
    a : dict
        The arrays (see :func:`shape_arrays`).
    meta : dict
        Its file's metadata: ``mesh_name``, ``params`` and ``timings``.

    Returns
    -------
    Shape

    Raises
    ------
    KeyError, TypeError, ValueError
        Missing entries, or arrays that do not fit together.
    """
    from ..mesh import Mesh
    from ..patches import Patches
    from ..preprocess import Shape
    from ..spectral import Spectrum

    mesh = Mesh(V=a["V"], F=a["F"].astype(np.int64), scale=float(a["scale"]),
                original_index=a["original_index"].astype(np.int64), name=meta["mesh_name"])
    n = mesh.n_vertices
    patches = Patches(labels=a["labels"].astype(np.int64), centers=a["centers"].astype(np.int64),
                      areas=a["areas"], edges=a["edges"].astype(np.int64), lengths=a["lengths"])
    if a["descriptor"].shape[0] != n or patches.labels.shape != (n,):
        raise ValueError("inconsistent shape arrays")
    spec = Spectrum(evals=a["evals"], evecs=np.zeros((n, 0)), mass=a["mass"])
    return Shape(mesh=mesh, spectrum=spec, descriptor=a["descriptor"], patches=patches,
                 center_distances=np.zeros((patches.n_patches, 0)),
                 params=dict(meta.get("params", {})), timings=dict(meta.get("timings", {})))


