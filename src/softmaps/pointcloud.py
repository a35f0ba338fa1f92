"""Point clouds as surfaces: validation, the k-nearest-neighbour graph and unit-"area" scaling.

A point cloud is a :class:`~softmaps.mesh.Mesh` with no triangles (``F`` of shape ``(0, 3)``,
``mesh.kind == "points"``), so every stage of the pipeline takes it where it takes a mesh; the
stages that need connectivity or areas ask the mesh and get, for a point cloud:

- **areas**: the lumped mass of the point-cloud Laplacian of :mod:`robust_laplacian`
  (Sharp & Crane 2020: a local Delaunay triangulation of each point's ``n_neighbors`` nearest
  neighbours in its tangent plane, glued into an intrinsic "tufted" mesh), stored on the mesh;
  the cloud is rescaled so that they sum to 1 (the unit-area convention of meshes);
- **spectrum**: the generalised eigenpairs of that Laplacian (:mod:`softmaps.spectral`);
- **geodesics**: the heat method of potpourri3d on the union of its local triangulations
  (``PointCloudLocalTriangulation``: each point's fan of Delaunay triangles in its tangent
  plane), a non-manifold triangle soup that its intrinsic-Delaunay ("robust") mesh solver
  takes as it is (:func:`local_triangles`, :class:`softmaps.patches.GeodesicSolver`);
- **edges** (Voronoi repair and patch adjacency): the symmetric k-nearest-neighbour graph of
  the points, ``i ~ j`` when either is among the other's ``graph_neighbors`` nearest
  (:func:`knn_edges`); by default the smallest ``k >= 8`` (up to ``n_neighbors``) for which
  the graph is connected.

A cloud is refused (:class:`~softmaps.errors.MeshError`, one line) when it has too few points,
non-finite coordinates, exact duplicate points, all points on a plane or a line, or a
disconnected k-nearest-neighbour graph (unless ``keep_largest``, which keeps the component
with the most points).
"""
from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .errors import MeshError, ParameterError
from .geometry import _pow2_exponent, center_vertices
from .validate import check_bool, check_int

__all__ = ["DEFAULT_N_NEIGHBORS", "DEFAULT_GRAPH_NEIGHBORS", "MIN_POINTS", "PLANAR_TOL",
           "ValidatedPoints", "knn_edges", "local_triangles", "validate_points",
           "make_point_cloud"]

#: Neighbours of each point in the point-cloud Laplacian and its mass (robust_laplacian's
#: default).
DEFAULT_N_NEIGHBORS = 30
#: Smallest ``k`` of the symmetric k-nearest-neighbour graph that stands for a mesh's edges
#: (by default the graph takes the smallest ``k`` from this one on that connects it).
DEFAULT_GRAPH_NEIGHBORS = 8
#: Fewest points of a cloud: potpourri3d's local triangulations use 30 neighbours per
#: point and need one point more.
MIN_POINTS = 31
#: A cloud whose centred coordinates have a singular value at most this fraction of the
#: largest lies on a plane (or a line) and is refused.
PLANAR_TOL = 1e-8


def local_triangles(V: np.ndarray) -> np.ndarray:
    """The union of the local Delaunay triangulations of a point cloud.

    potpourri3d's ``PointCloudLocalTriangulation`` gives each point a fan of triangles: the
    Delaunay triangulation of its nearest neighbours projected to its tangent plane. Each
    triangle appears in up to three fans (those of its corners); it is kept once.

    Parameters
    ----------
    V : (n, 3) float64
        Points.

    Returns
    -------
    (m, 3) int64
        Triangles, each with its vertex ids in increasing order, rows sorted. A point may be
        in none of them (its own fan empty, as for a degenerate neighbourhood, and in no
        neighbour's).
    """
    import potpourri3d as pp3d

    fans = pp3d.PointCloudLocalTriangulation(np.ascontiguousarray(V, dtype=np.float64))
    T = np.asarray(fans.get_local_triangulation(), dtype=np.int64).reshape(-1, 3)
    T = np.sort(T[T[:, 0] >= 0], axis=1)
    # one integer key per triangle (exact: n**3 < 2**63 for n below two million points);
    # a 1-d unique is several times faster than unique over rows
    n = np.int64(len(V))
    if len(V) >= 2_000_000:
        return np.unique(T, axis=0)
    keys = np.unique((T[:, 0] * n + T[:, 1]) * n + T[:, 2])
    return np.stack([keys // (n * n), keys // n % n, keys % n], axis=1)


class ValidatedPoints(NamedTuple):
    """Result of :func:`validate_points`; unpacks as ``V, kept, graph_neighbors``.

    Attributes
    ----------
    V : (n', 3) float64
        The kept points.
    kept : (n',) int64
        Index into the input of every kept point.
    graph_neighbors : int
        ``k`` of the k-nearest-neighbour graph: the one given, or the one chosen.
    """

    V: np.ndarray
    kept: np.ndarray
    graph_neighbors: int


def knn_edges(V: np.ndarray, k: int) -> np.ndarray:
    """Edges of the symmetric k-nearest-neighbour graph of a point set.

    Parameters
    ----------
    V : (n, 3) float64
        Points, pairwise distinct, ``n > k``.
    k : int
        Neighbours per point, ``>= 1``.

    Returns
    -------
    (E, 2) int64
        Each edge once as ``(i, j)``, ``i < j``, sorted lexicographically: ``j`` is among the
        ``k`` nearest points of ``i`` or ``i`` among those of ``j``.
    """
    from scipy.spatial import cKDTree

    _, nbr = cKDTree(V).query(V, k=k + 1)  # the first neighbour is the point itself
    return _edges(nbr, k)


def _edges(nbr: np.ndarray, k: int) -> np.ndarray:
    """Symmetric graph edges from the neighbour lists ``(n, >= k + 1)`` of a k-d tree query."""
    n = len(nbr)
    i = np.repeat(np.arange(n, dtype=np.int64), k)
    j = nbr[:, 1:k + 1].reshape(-1).astype(np.int64)
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    key = np.unique(lo * n + hi)
    return np.stack([key // n, key % n], axis=1)


def _components(n: int, e: np.ndarray) -> tuple[int, np.ndarray]:
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    return connected_components(adj, directed=False)


def _check_neighbors(n_neighbors: int, graph_neighbors: int | None) -> tuple[int, int | None]:
    return (check_int("n_neighbors", n_neighbors, 2),
            None if graph_neighbors is None else check_int("graph_neighbors", graph_neighbors, 1))


def validate_points(
    P: np.ndarray,
    *,
    n_neighbors: int = DEFAULT_N_NEIGHBORS,
    graph_neighbors: int | None = None,
    keep_largest: bool = False,
    name: str = "point cloud",
) -> ValidatedPoints:
    """Check a point cloud; keep its largest connected part if asked.

    Parameters
    ----------
    P : (n, 3) array_like of float
        Point positions.
    n_neighbors : int, default 30
        Neighbours per point of the Laplacian, ``>= 2`` and below the point count.
    graph_neighbors : int or None, default None
        ``k`` of the k-nearest-neighbour graph, ``>= 1`` and below the point count. None: the
        smallest ``k`` from :data:`DEFAULT_GRAPH_NEIGHBORS` (8) up to ``n_neighbors`` for
        which the graph is connected (an unevenly sampled cloud, with small dense clusters,
        needs more than 8).
    keep_largest : bool, default False
        Keep the connected component of the k-nearest-neighbour graph with the most points
        instead of failing on several.
    name : str, default "point cloud"
        Used in messages.

    Returns
    -------
    ValidatedPoints
        ``(V, kept, graph_neighbors)``: the points ``(n', 3) float64``, their input rows
        ``(n',) int64`` and the ``k`` of the graph.

    Raises
    ------
    MeshError
        Wrong shape or type, fewer than :data:`MIN_POINTS` points, NaN or infinite
        coordinates, exact duplicate points (with their count), all points on a line or a
        plane, or a k-nearest-neighbour graph of several components (with their count; with
        ``graph_neighbors=None``, still several at ``k = n_neighbors``).
    ParameterError
        A neighbour count that is not an integer in range, or not below the point count.
    """
    keep_largest = check_bool("keep_largest", keep_largest)
    n_neighbors, graph_neighbors = _check_neighbors(n_neighbors, graph_neighbors)
    try:
        V = np.asarray(P)
        if V.dtype.kind not in "iuf":
            raise TypeError
        V = V.astype(np.float64)
    except (TypeError, ValueError):
        raise MeshError(f"{name}: point array is not a real-valued numeric array") from None
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"{name}: points must have shape (n, 3), got {V.shape}")
    if not np.all(np.isfinite(V)):
        bad = int((~np.isfinite(V)).any(axis=1).sum())
        raise MeshError(f"{name}: {bad} points have NaN or infinite coordinates")
    n = len(V)
    if n < MIN_POINTS:
        raise MeshError(f"{name}: point cloud has {n} points; at least {MIN_POINTS} are needed")
    for what, k in (("n_neighbors", n_neighbors), ("graph_neighbors", graph_neighbors)):
        if k is not None and k >= n:
            raise ParameterError(f"{what} ({k}) must be below the point count of {name} ({n})")
    n_unique = len(np.unique(V + 0.0, axis=0))  # + 0.0: -0.0 and 0.0 are one point
    if n_unique < n:
        raise MeshError(f"{name}: {n - n_unique} points repeat an earlier point exactly; "
                        "remove the duplicates")
    # The rank of the centred coordinates, measured where they cannot overflow.
    W = V - V.mean(axis=0)
    W = np.ldexp(W, -_pow2_exponent(float(np.abs(W).max())))
    sv = np.linalg.svd(W, compute_uv=False)
    if sv[1] <= PLANAR_TOL * sv[0]:
        raise MeshError(f"{name}: all points lie on a line; a point cloud must sample a surface")
    if sv[2] <= PLANAR_TOL * sv[0]:
        raise MeshError(f"{name}: all points lie on a plane; a point cloud must sample a "
                        "curved surface in 3-D")
    from scipy.spatial import cKDTree

    ks = [graph_neighbors] if graph_neighbors is not None else \
        list(range(min(DEFAULT_GRAPH_NEIGHBORS, n_neighbors), n_neighbors + 1))
    _, nbr = cKDTree(V).query(V, k=ks[-1] + 1)
    for k in ks:  # the sparsest graph that is connected
        n_comp, comp = _components(n, _edges(nbr, k))
        if n_comp == 1:
            return ValidatedPoints(V, np.arange(n, dtype=np.int64), k)
    if not keep_largest:
        raise MeshError(
            f"{name}: the {k}-nearest-neighbour graph of the points has {n_comp} connected "
            "components; soft maps need one (use keep_largest=True / --keep-largest to keep "
            "the largest" + (", or more graph_neighbors)" if graph_neighbors is not None
                             else ", or more n_neighbors)"))
    big = int(np.argmax(np.bincount(comp)))
    warnings.warn(f"{name}: kept the largest of {n_comp} connected components "
                  f"({int((comp == big).sum())} of {n} points)", stacklevel=3)
    kept = np.flatnonzero(comp == big).astype(np.int64)
    # The neighbours of a kept point are kept (the graph is symmetric), so the rest is a
    # connected cloud; it only needs to be large enough and not flat.
    return validate_points(V[kept], n_neighbors=n_neighbors, graph_neighbors=graph_neighbors,
                           keep_largest=False, name=name)._replace(kept=kept)


def point_mass(V: np.ndarray, n_neighbors: int = DEFAULT_N_NEIGHBORS) -> np.ndarray:
    """Lumped mass (area) of every point: the diagonal of the point-cloud Laplacian's mass.

    Parameters
    ----------
    V : (n, 3) float64
        Points.
    n_neighbors : int, default 30
        Neighbours per point of the Laplacian.

    Returns
    -------
    (n,) float64
        Positive; for a dense sampling of a surface they sum to about its area.
    """
    from .spectral import point_cloud_laplacian

    return np.asarray(point_cloud_laplacian(V, n_neighbors)[1].diagonal(), dtype=np.float64)


def make_point_cloud(
    P: np.ndarray,
    *,
    n_neighbors: int = DEFAULT_N_NEIGHBORS,
    graph_neighbors: int | None = None,
    keep_largest: bool = False,
    name: str = "point cloud",
):
    """Validate a point cloud and return it as a unit-"area" :class:`~softmaps.mesh.Mesh`.

    Parameters
    ----------
    P : (n, 3) array_like of float
        Point positions.
    n_neighbors : int, default 30
        Neighbours per point of the point-cloud Laplacian (its spectrum and the point areas).
    graph_neighbors : int or None, default None
        ``k`` of the symmetric k-nearest-neighbour graph (Voronoi cells and patch adjacency);
        None: the smallest from 8 up to ``n_neighbors`` that makes the graph connected (see
        :func:`validate_points`).
    keep_largest : bool, default False
        Keep the largest connected part (most points) instead of failing on several.
    name : str, default "point cloud"
        Name of the cloud, used in messages.

    Returns
    -------
    Mesh
        ``F`` of shape ``(0, 3)`` and ``kind == "points"``; centred on its bounding box and
        rescaled so that the lumped masses (``point_mass``) sum to 1; ``original_index``
        maps the points back to the rows of ``P``; ``point_laplacian`` holds the Laplacian
        and mass matrix (built once, here, and used by the spectrum).

    Raises
    ------
    MeshError
        Any failure of :func:`validate_points`, or coordinates too large or too small to
        rescale.
    ParameterError
        Bad neighbour counts.
    """
    from .mesh import Mesh

    V, kept, graph_neighbors = validate_points(P, n_neighbors=n_neighbors,
                                               graph_neighbors=graph_neighbors,
                                               keep_largest=keep_largest, name=name)
    V, center = center_vertices(V)
    # Measure the mass at a power-of-two scale (exact) so it can neither overflow nor
    # underflow; the neighbourhoods and the Laplacian's weights do not depend on scale.
    peak = float(np.abs(V).max())
    e = _pow2_exponent(peak)
    W = np.ldexp(V, -e)
    from .spectral import point_cloud_laplacian

    L, M = point_cloud_laplacian(W, n_neighbors)
    mass = np.asarray(M.diagonal(), dtype=np.float64)
    total = float(mass.sum())
    if not np.isfinite(total) or total <= 0:
        raise MeshError(f"{name}: the point-cloud Laplacian gives zero total area")
    s = 1.0 / np.sqrt(total)
    with np.errstate(over="ignore", under="ignore"):
        scale = float(np.ldexp(s, -e))
    if not 0.0 < scale < np.inf:
        raise MeshError(f"{name}: point coordinates (largest {peak:.3g}) are too large or too "
                        "small to rescale to unit area")
    mass = mass / total
    # Cotangent weights do not change with scale and the mass scales with its square, so the
    # operator measured on W is that of W * s with the mass divided by its total.
    return Mesh(V=W * s, F=np.zeros((0, 3), dtype=np.int64), scale=scale, original_index=kept,
                name=name, center=center, point_mass=mass, n_neighbors=n_neighbors,
                graph_neighbors=graph_neighbors, point_laplacian=(L, sp.dia_matrix(
                    (mass[None, :], [0]), shape=(len(mass), len(mass)))))
