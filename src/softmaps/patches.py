"""Geodesic farthest-point sampling, Voronoi patches and the patch adjacency graph (paper §3.2).

Geodesic distances come from the heat method of potpourri3d (Crane, Weischedel, Wardetzky
2013), whose solver factorises its two linear systems once per mesh; each further source costs
two back-substitutions. On a point cloud the same intrinsic-Delaunay mesh solver runs on the
union of potpourri3d's local triangulations of the points
(:func:`softmaps.pointcloud.local_triangles`), and the mesh edges are replaced by the edges of
the symmetric k-nearest-neighbour graph of the points (:meth:`softmaps.mesh.Mesh.edges`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .errors import ParameterError
from .mesh import Mesh
from .validate import check_int, check_positive, check_seed


@dataclass(frozen=True, eq=False)
class Patches:
    """A decomposition of a mesh into geodesic Voronoi cells.

    Attributes
    ----------
    labels : (n,) int64
        Patch of each vertex.
    centers : (N,) int64
        Vertex id of each farthest-point sample (``labels[centers[i]] == i``).
    areas : (N,) float64
        Patch areas (sum of the vertex areas of the cell); they sum to the mesh area.
    edges : (E, 2) int64
        Adjacent patch pairs ``(i, k)``, ``i < k``: some mesh edge (for a point cloud, some
        edge of its k-nearest-neighbour graph) joins the two cells.
    lengths : (E,) float64
        Geodesic distance between the two centres of each patch edge.
    """

    labels: np.ndarray
    centers: np.ndarray
    areas: np.ndarray
    edges: np.ndarray
    lengths: np.ndarray

    @property
    def n_patches(self) -> int:
        """Number of patches ``N``."""
        return int(len(self.centers))

    @property
    def n_edges(self) -> int:
        """Number of patch-graph edges ``E``."""
        return int(len(self.edges))


class Samples(NamedTuple):
    """Result of :func:`farthest_point_sampling`; unpacks as ``centers, dists``.

    Attributes
    ----------
    centers : (N,) int64
        Vertex id of each sample, in the order they were picked.
    dists : (N, n) float64
        Geodesic distance from each sample to every vertex.
    """

    centers: np.ndarray
    dists: np.ndarray


class PatchGraph(NamedTuple):
    """Result of :func:`patch_graph`; unpacks as ``edges, lengths``.

    Attributes
    ----------
    edges : (E, 2) int64
        Adjacent patch pairs ``(i, k)``, ``i < k``, sorted.
    lengths : (E,) float64
        Geodesic distance between the centres of each pair.
    """

    edges: np.ndarray
    lengths: np.ndarray


def is_edge_manifold(F: np.ndarray) -> bool:
    """Whether every edge of a triangle mesh has one or two incident triangles.

    Parameters
    ----------
    F : (m, 3) int64
        Triangles.

    Returns
    -------
    bool
    """
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    n = int(F.max()) + 1
    _, counts = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
    return bool(counts.max() <= 2)


class GeodesicSolver:
    """Heat-method geodesic distances on one mesh or point cloud, factorised once.

    Parameters
    ----------
    mesh : Mesh
        The surface. A point cloud (``mesh.kind == "points"``) is solved on the union of
        its local triangulations (:func:`softmaps.pointcloud.local_triangles`, 30 neighbours
        per point), or, when some point is in no local triangle, by potpourri3d's
        ``PointCloudHeatSolver``.
    t_coef : float, default 1.0
        Heat-method time step factor (potpourri3d's default).

    Attributes
    ----------
    mesh : Mesh
    robust : bool
        Whether the intrinsic-Delaunay variant is used: always on a triangle mesh, since the
        plain heat method needs a Delaunay-like triangulation: on meshes with many obtuse
        triangles (every TOSCA mesh) its distances come out far too short (on cat0 the plain
        method's largest distance from a vertex is 0.70, the intrinsic-Delaunay one 0.99, and
        Dijkstra's upper bound along the edges 1.02). Also on a point cloud, whose union of
        local triangulations is not a manifold; False only for its fallback solver.
    """

    def __init__(self, mesh: Mesh, t_coef: float = 1.0) -> None:
        import potpourri3d as pp3d

        t_coef = check_positive("t_coef", t_coef)
        self.mesh = mesh
        if mesh.is_point_cloud:
            from .pointcloud import local_triangles

            V = np.ascontiguousarray(mesh.V)
            T = local_triangles(V)
            # potpourri3d's own point-cloud solver works on these same fans but costs about
            # four times as much per source; it stays the fallback when some point is in no
            # triangle (the mesh solver refuses unreferenced vertices)
            if len(T) and np.unique(T).size == len(V):
                self.robust = True
                self._solver = pp3d.MeshHeatMethodDistanceSolver(V, T, t_coef=t_coef,
                                                                 use_robust=True)
            else:
                self.robust = False
                self._solver = pp3d.PointCloudHeatSolver(V, t_coef=t_coef)
            return
        # the intrinsic-Delaunay ("robust") variant gives correct distances on any
        # triangulation, at a small cost per solve
        self.robust = True
        self._solver = pp3d.MeshHeatMethodDistanceSolver(
            mesh.V, mesh.F, t_coef=t_coef, use_robust=self.robust
        )

    def distance(self, source: int) -> np.ndarray:
        """Geodesic distance from one vertex to every vertex.

        Parameters
        ----------
        source : int
            Vertex id, ``0 <= source < n``.

        Returns
        -------
        (n,) float64
            Non-negative distances (the heat method's small negative values clipped to 0).
        """
        d = np.asarray(self._solver.compute_distance(int(source)), dtype=np.float64)
        return np.maximum(d, 0.0)


#: :func:`mirror_symmetry` accepts a reflection that moves every vertex onto another within
#: this fraction of the bounding-box diagonal: exact symmetry up to rounding (a synthetic or
#: CAD model); a scan's left and right sides differ by far more.
MIRROR_TOL = 1e-6

#: Symmetric farthest-point sampling picks no vertex nearer to its mirror image than this
#: times ``sqrt(area / N)`` (about the samples' final spacing): a pair of centres that close
#: would make two slivers of patches along the symmetry plane.
PAIR_GAP = 0.5


def _heights_can_mirror(height: np.ndarray, bound: float) -> bool:
    """Whether the heights ``h`` of the vertices above a plane can match ``-h`` one to one
    within ``bound``.

    A reflection that :func:`mirror_symmetry` accepts is a bijection moving every vertex
    within ``bound`` of its image, so it matches ``-h`` to ``h`` within ``bound``; two sets of
    numbers that match within a bound match within it in sorted order. A cheap necessary
    test: it rejects the planes of a scanned surface without a nearest-neighbour search.
    """
    h = np.sort(height)
    return bool(np.max(np.abs(h + h[::-1])) <= bound)


def mirror_symmetry(mesh: Mesh, tol: float = MIRROR_TOL) -> np.ndarray | None:
    """The vertex permutation of an exact mirror symmetry of the vertex positions, if any.

    Reflections across the planes through the centroid normal to the principal axes of the
    vertex positions are tried in turn; one is accepted when it sends every vertex within
    ``tol`` times the bounding-box diagonal of a vertex, and no two vertices to the same one.
    Only the positions are compared (the triangulation of a symmetric surface need not be
    symmetric).

    Parameters
    ----------
    mesh : Mesh
        A surface or point cloud.
    tol : float
        Relative tolerance, ``> 0``.

    Returns
    -------
    (n,) int64 or None
        ``s[v]``: the vertex at the mirror image of vertex ``v`` (an involution other than the
        identity); None when no principal plane is an exact symmetry plane.
    """
    tol = check_positive("tol", tol)
    X = np.asarray(mesh.V, dtype=np.float64)
    X = X - X.mean(axis=0)
    diagonal = float(np.linalg.norm(X.max(axis=0) - X.min(axis=0)))
    _, axes = np.linalg.eigh(X.T @ X)
    tree = None
    for k in range(3):
        normal = axes[:, k]
        height = X @ normal
        if not _heights_can_mirror(height, 1.01 * tol * diagonal):
            continue
        if tree is None:
            from scipy.spatial import cKDTree

            tree = cKDTree(X)
        dist, image = tree.query(X - 2.0 * np.outer(height, normal))
        ids = np.arange(image.size)
        # (the identity: the reflection of a flat surface across its own plane)
        if (dist.max() <= tol * diagonal and np.unique(image).size == image.size
                and np.array_equal(image[image], ids) and not np.array_equal(image, ids)):
            return image.astype(np.int64)
    return None


def farthest_point_sampling(
    solver: GeodesicSolver, n: int, *, seed: int = 0, symmetry: np.ndarray | None = None
) -> Samples:
    """Geodesic farthest-point samples.

    The first sample is the vertex farthest from a seeded random vertex; each further sample is
    the vertex farthest from all samples so far. With a ``symmetry`` (:func:`mirror_symmetry`)
    the samples come in mirror pairs (a vertex and its mirror image, the lower id first), and no
    vertex within ``PAIR_GAP * sqrt(area / n)`` of its image (measured in space) is picked, so
    that the layout is itself mirror-symmetric (the last sample is single when ``n`` is odd).
    A soft map between symmetric surfaces then sees its two mirror branches alike; with an
    ordinary layout, whichever branch happens to match the patch boundaries better wins.

    Parameters
    ----------
    solver : GeodesicSolver
        Distances on the mesh to sample.
    n : int
        Number of samples, ``2 <= n <= n_vertices``.
    seed : int, default 0
        Seed of the random start vertex.
    symmetry : (n_vertices,) int or None
        An involution of the vertices (the mirror image of each), or None: plain samples.

    Returns
    -------
    Samples
        ``(centers, dists)``: ``centers`` ``(n,) int64`` and ``dists``
        ``(n, n_vertices) float64``, the distance from each centre to every vertex.

    Raises
    ------
    ParameterError
        ``n`` is not an integer ``>= 2`` or exceeds the vertex count, or ``seed`` is not an
        integer ``>= 0``.
    """
    nv = solver.mesh.n_vertices
    n = check_int("number of patches", n, 2)
    seed = check_seed(seed)
    if n > nv:
        raise ParameterError(f"number of patches ({n}) exceeds the vertex count ({nv})")
    rng = np.random.default_rng(seed)
    start = int(rng.integers(nv))
    allowed = np.ones(nv, dtype=bool)
    if symmetry is not None:
        symmetry = np.asarray(symmetry, dtype=np.int64)
        V = np.asarray(solver.mesh.V)
        gap = PAIR_GAP * np.sqrt(float(solver.mesh.vertex_areas().sum()) / n)
        allowed = np.linalg.norm(V - V[symmetry], axis=1) >= gap
        if allowed.sum() < n:     # too few vertices off the plane: plain samples
            symmetry, allowed = None, np.ones(nv, dtype=bool)
    centers = np.empty(n, dtype=np.int64)
    dists = np.empty((n, nv))
    nearest = np.where(allowed, solver.distance(start), -1.0)
    k = 0
    while k < n:
        nearest[centers[:k]] = -1.0  # never pick a centre twice, even with inexact distances
        picks = [int(np.argmax(nearest))]
        if symmetry is not None and k + 1 < n:
            # a vertex and its image tie up to rounding: the lower id first, so that the
            # order does not depend on how the surface is placed
            picks = sorted([picks[0], int(symmetry[picks[0]])])
        for c in picks:
            centers[k] = c
            dists[k] = solver.distance(c)
            if k == 0:
                nearest = dists[0].copy()
            else:
                np.minimum(nearest, dists[k], out=nearest)
            k += 1
        if symmetry is not None:
            nearest[~allowed] = -1.0
    return Samples(centers, dists)


def _vertex_adjacency(n: int, edges: np.ndarray) -> sp.csr_matrix:
    w = np.ones(len(edges))
    A = sp.coo_matrix((w, (edges[:, 0], edges[:, 1])), shape=(n, n))
    return (A + A.T).tocsr()


def voronoi_labels(
    dists: np.ndarray, centers: np.ndarray, edges: np.ndarray
) -> np.ndarray:
    """Geodesic Voronoi cells, each made connected.

    Vertices go to their nearest centre. Heat-method distances are approximate, so a cell can
    have stray pieces cut off from its centre; those vertices are handed to an adjacent cell
    (the neighbour whose centre is nearest), which keeps the partition a set of connected cells.

    Parameters
    ----------
    dists : (N, n) float64
        Distance from each centre to every vertex.
    centers : (N,) int64
        Vertex id of each centre.
    edges : (k, 2) int64
        Mesh edges (:meth:`softmaps.mesh.Mesh.edges`: for a point cloud its k-nearest-neighbour
        graph).

    Returns
    -------
    (n,) int64
        Cell of every vertex; ``labels[centers[i]] == i`` and every cell is connected.
    """
    n_centers, nv = dists.shape
    labels = np.argmin(dists, axis=0)
    labels[centers] = np.arange(n_centers)
    for _ in range(nv):
        same = labels[edges[:, 0]] == labels[edges[:, 1]]
        _, comp = connected_components(_vertex_adjacency(nv, edges[same]), directed=False)
        orphan = comp != comp[centers][labels]
        if not orphan.any():
            return labels
        # Move the orphans that touch a non-orphan vertex; the rest follow in later rounds.
        e = edges[orphan[edges[:, 0]] != orphan[edges[:, 1]]]
        src = np.where(orphan[e[:, 0]], e[:, 0], e[:, 1])
        dst = np.where(orphan[e[:, 0]], e[:, 1], e[:, 0])
        cand = labels[dst]
        cost = dists[cand, src]
        order = np.lexsort((cost, src))
        src, cand = src[order], cand[order]
        first = np.ones(len(src), dtype=bool)
        first[1:] = src[1:] != src[:-1]
        labels[src[first]] = cand[first]
    raise RuntimeError("Voronoi repair did not converge")  # unreachable: each round shrinks orphans


def patch_graph(
    labels: np.ndarray, edges: np.ndarray, center_dists: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Adjacent patch pairs and the geodesic distance between their centres.

    Two patches are adjacent when some mesh edge joins them.

    Parameters
    ----------
    labels : (n,) int64
        Patch of every vertex.
    edges : (k, 2) int64
        Mesh edges (a point cloud's k-nearest-neighbour graph).
    center_dists : (N, N) float64
        Geodesic distance between centres (symmetrised).

    Returns
    -------
    PatchGraph
        ``(edges, lengths)``: ``(E, 2) int64`` pairs ``i < k`` and ``(E,) float64`` lengths.
    """
    pe = np.sort(labels[edges], axis=1)
    pe = pe[pe[:, 0] != pe[:, 1]]
    n = len(center_dists)
    key = np.unique(pe[:, 0] * n + pe[:, 1])
    pe = np.stack([key // n, key % n], axis=1)
    return PatchGraph(pe.astype(np.int64), center_dists[pe[:, 0], pe[:, 1]])


def patches_from_samples(mesh: Mesh, centers: np.ndarray, dists: np.ndarray) -> Patches:
    """Voronoi cells and patch graph for given centres and their distance fields.

    Parameters
    ----------
    mesh : Mesh
        The surface.
    centers : (N,) int64
        Vertex id of each centre.
    dists : (N, n) float64
        Geodesic distance from each centre to every vertex.

    Returns
    -------
    Patches
        Patch areas come from the barycentric vertex areas (a point cloud's lumped masses);
        edge lengths are the symmetrised centre-to-centre distances.
    """
    edges = mesh.edges()
    labels = voronoi_labels(dists, centers, edges)
    cd = dists[:, centers]
    cd = 0.5 * (cd + cd.T)
    pedges, lengths = patch_graph(labels, edges, cd)
    areas = np.bincount(labels, weights=mesh.vertex_areas(), minlength=len(centers))
    return Patches(labels=labels, centers=np.asarray(centers, dtype=np.int64), areas=areas,
                   edges=pedges, lengths=lengths)


def compute_patches(
    mesh: Mesh, n_patches: int, *, seed: int = 0, solver: GeodesicSolver | None = None
) -> Patches:
    """Farthest-point samples, Voronoi cells and patch graph of a mesh.

    The samples come in mirror pairs when the vertex positions are exactly mirror-symmetric
    (:func:`mirror_symmetry`, :func:`farthest_point_sampling`).

    Parameters
    ----------
    mesh : Mesh
        The surface.
    n_patches : int
        Number of patches ``N``, ``2 <= N <= n_vertices``.
    seed : int, default 0
        Seed of the first sample.
    solver : GeodesicSolver, optional
        A factorised solver of ``mesh`` to reuse.

    Returns
    -------
    Patches

    Raises
    ------
    ParameterError
        ``n_patches`` is not an integer in ``[2, n_vertices]``, or a bad ``seed``.
    """
    solver = solver or GeodesicSolver(mesh)
    centers, dists = farthest_point_sampling(solver, n_patches, seed=seed,
                                             symmetry=mirror_symmetry(mesh))
    return patches_from_samples(mesh, centers, dists)
