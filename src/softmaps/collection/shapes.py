"""Compact shapes: what a collection caches and ships of a preprocessed shape, and its arrays.

The soft-map program needs a shape's mesh, spectrum values and masses, descriptor and patches,
not its eigenvectors ``(n, k)`` or its centre distances ``(N, n)``: several MB per shape.
The compact shape replaces them by empty arrays, and is stored as the named arrays below. It
keeps the quantile functions of the centre distances ``(N, M)``, small, which the geodesic
``phi_mode`` values need. A spectral refinement round does need both; the pair task recomputes
them from the mesh (:func:`full_shape`: the eigen-decomposition and one heat-method solve per
patch centre, well under a second on a 5,000-vertex mesh) rather than store and ship them.
"""
from __future__ import annotations

import numpy as np

__all__ = ["compact_shape", "full_shape", "shape_arrays", "shape_from_arrays", "SHAPE_ARRAYS",
           "OPTIONAL_SHAPE_ARRAYS"]

#: Entries of a cached shape's file.
SHAPE_ARRAYS = ("V", "F", "scale", "original_index", "evals", "mass", "descriptor", "labels",
                "centers", "areas", "edges", "lengths")
#: Entries a cached shape's file may lack (files written before they were kept).
OPTIONAL_SHAPE_ARRAYS = ("distance_quantiles",)


def _quantiles(shape) -> np.ndarray | None:
    """The shape's distance quantiles, computed where it has its centre distances, else None."""
    from ..errors import ParameterError

    try:
        return shape.geodesic_quantiles()
    except ParameterError:  # a compact shape that never had them
        return None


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
        The same mesh, descriptor, patches and distance quantiles (``(N, M)``, computed from
        the centre distances when the shape does not hold them; None when it has neither);
        the eigenvectors become ``(n, 0)`` and the centre distances ``(N, 0)``: they are
        several MB per shape and no pair computation reads them, so what is cached and shipped
        to the workers stays small.
    """
    from ..preprocess import Shape
    from ..spectral import Spectrum

    n, N = shape.mesh.n_vertices, shape.patches.n_patches
    spec = Spectrum(evals=shape.spectrum.evals, evecs=np.zeros((n, 0)), mass=shape.spectrum.mass)
    return Shape(mesh=shape.mesh, spectrum=spec, descriptor=shape.descriptor,
                 patches=shape.patches, center_distances=np.zeros((N, 0)),
                 params=dict(shape.params),
                 timings=dict(shape.timings if timings is None else timings),
                 distance_quantiles=_quantiles(shape))


def full_shape(shape):
    """A compact shape with its eigenvectors and centre distances recomputed from its mesh.

    The eigenpairs are those of :func:`softmaps.preprocess.surface_spectrum` with the shape's
    ``n_eigs`` (for a point cloud, of the point-cloud Laplacian rebuilt from its points, with
    the stored mass), the centre distances the heat-method distances from its patch centres
    (:class:`softmaps.patches.GeodesicSolver`): what :func:`softmaps.preprocess.preprocess`
    computed, to rounding, so the maps are those of the uncompacted shape.

    Parameters
    ----------
    shape : Shape
        A compact shape (:func:`compact_shape`); a shape that has both already is returned
        as it is.

    Returns
    -------
    Shape

    Raises
    ------
    SoftmapsError
        The recomputed eigenvalues or masses differ from the stored ones (relative 1e-8): the
        stored shape does not belong to its mesh, or was computed otherwise.
    """
    import dataclasses

    from ..errors import SoftmapsError
    from ..patches import GeodesicSolver
    from ..preprocess import surface_spectrum

    if shape.spectrum.evecs.shape[1] and shape.center_distances.shape[1]:
        return shape
    stored = shape.spectrum
    spec = _cloud_spectrum(shape) if shape.mesh.is_point_cloud else \
        surface_spectrum(shape.mesh, len(stored.evals))
    scale = max(float(np.abs(stored.evals).max()), 1e-300)
    if spec.evals.shape != stored.evals.shape or spec.mass.shape != stored.mass.shape or \
            not (np.allclose(spec.evals, stored.evals, rtol=1e-8, atol=1e-8 * scale)
                 and np.allclose(spec.mass, stored.mass, rtol=1e-8, atol=0.0)):
        raise SoftmapsError(f"{shape.mesh.name}: the spectrum recomputed from its mesh differs "
                            "from the stored one; preprocess the shape again")
    solver = GeodesicSolver(shape.mesh)
    D = np.stack([solver.distance(int(c)) for c in shape.patches.centers])
    return dataclasses.replace(shape, spectrum=spec, center_distances=D)


def _cloud_spectrum(shape):
    """The eigenpairs of a compact cloud, whose mesh no longer holds its Laplacian: the
    operator :func:`softmaps.pointcloud.make_point_cloud` builds, from the centred points
    before rescaling (a collection reads clouds with the default neighbour count), against the
    stored mass."""
    import scipy.sparse as sp

    from ..pointcloud import make_point_cloud
    from ..spectral import eigenpairs

    mesh = shape.mesh
    cloud = make_point_cloud(mesh.V / mesh.scale, n_neighbors=mesh.n_neighbors, name=mesh.name)
    L, _ = cloud.point_laplacian
    mass = shape.spectrum.mass
    return eigenpairs(L, sp.dia_matrix((mass[None, :], [0]), shape=(len(mass), len(mass))),
                      len(shape.spectrum.evals))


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
        ``centers`` ``(N,)``, ``areas`` ``(N,)``, ``edges`` ``(E, 2)`` and ``lengths`` ``(E,)``;
        and, where the shape has them (:data:`OPTIONAL_SHAPE_ARRAYS`), the
        ``distance_quantiles`` ``(N, M)``.
    """
    m, p = shape.mesh, shape.patches
    out = dict(V=m.V, F=m.F, scale=np.float64(m.scale), original_index=m.original_index,
               evals=shape.spectrum.evals, mass=shape.spectrum.mass,
               descriptor=shape.descriptor, labels=p.labels, centers=p.centers,
               areas=p.areas, edges=p.edges, lengths=p.lengths)
    quantiles = _quantiles(shape)
    if quantiles is not None:
        out["distance_quantiles"] = quantiles
    return out


def _array(a: dict, name: str, kinds: str, shape: tuple) -> np.ndarray:
    """Entry ``name`` of a shape's file, checked: dtype kind, shape (None: any), finite."""
    x = a[name]
    if not isinstance(x, np.ndarray) or x.dtype.kind not in kinds or x.ndim != len(shape) or \
            any(d is not None and d != n for d, n in zip(shape, x.shape)):
        raise ValueError(f"{name} is not an array of shape {shape} and kind {kinds!r}")
    if x.dtype.kind == "f" and not np.isfinite(x).all():
        raise ValueError(f"{name} has non-finite values")
    return x


def _indices(a: dict, name: str, shape: tuple, bound: int) -> np.ndarray:
    """An integer entry whose values lie in ``[0, bound)``, as int64."""
    x = _array(a, name, "iu", shape)
    if x.size and (x.min() < 0 or x.max() >= bound):
        raise ValueError(f"{name} has values outside [0, {bound})")
    return x.astype(np.int64)


def shape_from_arrays(a: dict, meta: dict):
    """The compact shape of :func:`shape_arrays`' arrays, checked.

    Parameters
    ----------
    a : dict
        The arrays (see :func:`shape_arrays`); ``distance_quantiles`` may be absent.
    meta : dict
        Its file's metadata: ``mesh_name``, ``params`` and ``timings``.

    Returns
    -------
    Shape

    Raises
    ------
    KeyError, TypeError, ValueError
        Missing entries, or arrays of the wrong kind, shape or range, or that do not fit
        together.
    """
    from ..mesh import Mesh
    from ..patches import Patches
    from ..preprocess import Shape
    from ..spectral import Spectrum

    V = _array(a, "V", "f", (None, 3))
    n = len(V)
    F = _indices(a, "F", (None, 3), n)
    scale = float(_array(a, "scale", "f", ()))
    if not scale > 0:
        raise ValueError("scale must be > 0")
    centers = _indices(a, "centers", (None,), n)
    N = len(centers)
    edges = _indices(a, "edges", (None, 2), N)
    areas, lengths = _array(a, "areas", "f", (N,)), _array(a, "lengths", "f", (len(edges),))
    if (areas < 0).any() or (lengths < 0).any():
        raise ValueError("patch areas and edge lengths must be >= 0")
    name, params, timings = meta["mesh_name"], meta.get("params", {}), meta.get("timings", {})
    if not (isinstance(name, str) and isinstance(params, dict) and isinstance(timings, dict)):
        raise TypeError("mesh_name, params or timings of the wrong type")
    mesh = Mesh(V=V.astype(np.float64), F=F, scale=scale,
                original_index=_indices(a, "original_index", (n,), np.iinfo(np.int64).max),
                name=name)
    patches = Patches(labels=_indices(a, "labels", (n,), N), centers=centers,
                      areas=areas.astype(np.float64), edges=edges,
                      lengths=lengths.astype(np.float64))
    spec = Spectrum(evals=_array(a, "evals", "f", (None,)), evecs=np.zeros((n, 0)),
                    mass=_array(a, "mass", "f", (n,)))
    quantiles = None
    if "distance_quantiles" in a:
        quantiles = _array(a, "distance_quantiles", "f", (N, None)).astype(np.float64)
    return Shape(mesh=mesh, spectrum=spec, descriptor=_array(a, "descriptor", "f", (n, None)),
                 patches=patches, center_distances=np.zeros((N, 0)), params=dict(params),
                 timings=dict(timings), distance_quantiles=quantiles)
