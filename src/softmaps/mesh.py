"""Loading, validating and normalising triangle meshes and point clouds.

Every check of mesh input lives here (file structure in :mod:`softmaps.mesh_files`, point
clouds in :mod:`softmaps.pointcloud`), so that the rest of the pipeline can assume a clean,
single-component triangle mesh, centred on the origin and of unit area (paper §3.1). A point
cloud is a :class:`Mesh` without triangles (``F`` of shape ``(0, 3)``, ``kind == "points"``)
whose areas are the lumped mass of the point-cloud Laplacian.

Centring and scaling (:mod:`softmaps.geometry`) are done with exact operations where possible,
so that a translated or power-of-two-scaled copy of a mesh gives the same vertex positions.
"""
from __future__ import annotations

import os
import sys
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple, Union

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ._files import show_path
from .errors import MeshError
from .geometry import (AreaNormalized, Centered, center_vertices, conditioned, face_areas,
                       mesh_edges, normalize_area, vertex_areas)
from .mesh_files import (INPUT_FORMATS, POINT_CLOUD_FORMATS, SUPPORTED_FORMATS,
                         fan_triangulate, read_mesh_file)
from .pointcloud import DEFAULT_GRAPH_NEIGHBORS, DEFAULT_N_NEIGHBORS, knn_edges
from .validate import check_bool

__all__ = ["Mesh", "MeshLike", "SUPPORTED_FORMATS", "POINT_CLOUD_FORMATS", "INPUT_FORMATS",
           "ValidatedMesh", "Centered", "AreaNormalized",
           "face_areas", "vertex_areas", "mesh_edges", "validate_mesh", "center_vertices",
           "normalize_area", "make_mesh", "load_mesh", "as_mesh"]

#: What :func:`as_mesh` accepts: a :class:`Mesh`, a file path, a ``(V, F)`` pair, an
#: ``(n, 3)`` array of points, a ``trimesh.Trimesh`` or a ``trimesh.PointCloud``.
MeshLike = Union["Mesh", str, os.PathLike, tuple, np.ndarray, "trimesh.Trimesh"]


@dataclass(frozen=True, eq=False)
class Mesh:
    """A validated triangle mesh or point cloud, centred and rescaled to unit surface area.

    A point cloud has no triangles (``F`` of shape ``(0, 3)``, :attr:`kind` ``"points"``); its
    vertex areas are the lumped mass of the point-cloud Laplacian (:attr:`point_mass`) and its
    edges those of the symmetric k-nearest-neighbour graph (:meth:`edges`). Make one with
    :func:`softmaps.pointcloud.make_point_cloud` (or :func:`load_mesh`, :func:`as_mesh`).

    Attributes
    ----------
    V : (n, 3) float64
        Vertex positions, ``(input - center) * scale``.
    F : (m, 3) int64
        Triangles, 0-based, consistently indexed into ``V``; ``(0, 3)`` for a point cloud.
    scale : float
        Factor the centred input coordinates were multiplied by (``1 / sqrt(input area)``).
    original_index : (n,) int64
        Index of each vertex in the input (vertices can be dropped by validation).
    name : str
        File name or a user-given name.
    center : (3,) float64
        Point of the input subtracted before scaling (the centre of its bounding box);
        zeros when unknown.
    point_mass : (n,) float64 or None
        Point clouds: lumped mass of every point (sums to 1 for a cloud made by
        ``make_point_cloud``); computed from ``V`` when None. Unused for triangle meshes.
    n_neighbors : int
        Point clouds: neighbours per point of the point-cloud Laplacian (default 30).
    graph_neighbors : int
        Point clouds: ``k`` of the k-nearest-neighbour graph (``make_point_cloud`` chooses the
        smallest from 8 on that connects the graph, unless given one).
    point_laplacian : (L, M) of scipy.sparse matrices, or None
        Point clouds: the point-cloud Laplacian ``(n, n)`` and its diagonal mass ``(n, n)``
        (``M`` of diagonal ``point_mass``), kept from ``make_point_cloud`` so that
        preprocessing does not build them again; None: built from ``V`` where needed.
    """

    V: np.ndarray
    F: np.ndarray
    scale: float = 1.0
    original_index: np.ndarray = field(default=None)  # type: ignore[assignment]
    name: str = "mesh"
    center: np.ndarray = field(default=None)  # type: ignore[assignment]
    point_mass: np.ndarray | None = None
    n_neighbors: int = DEFAULT_N_NEIGHBORS
    graph_neighbors: int = DEFAULT_GRAPH_NEIGHBORS
    point_laplacian: tuple | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.original_index is None:
            object.__setattr__(self, "original_index", np.arange(len(self.V), dtype=np.int64))
        if self.center is None:
            object.__setattr__(self, "center", np.zeros(3))

    @property
    def kind(self) -> str:
        """``"mesh"`` for a triangle mesh, ``"points"`` for a point cloud (no triangles)."""
        return "points" if self.F.shape[0] == 0 else "mesh"

    @property
    def is_point_cloud(self) -> bool:
        """Whether this is a point cloud (``kind == "points"``)."""
        return self.F.shape[0] == 0

    @property
    def n_vertices(self) -> int:
        """Number of vertices ``n``."""
        return int(self.V.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of triangles ``m`` (0 for a point cloud)."""
        return int(self.F.shape[0])

    @property
    def area(self) -> float:
        """Total surface area (1 up to rounding for a mesh made by :func:`make_mesh`); for a
        point cloud the total lumped mass."""
        if self.is_point_cloud:
            return float(self.vertex_areas().sum())
        return float(face_areas(self.V, self.F).sum())

    def vertex_areas(self) -> np.ndarray:
        """Barycentric area of every vertex (one third of its adjacent triangles); for a point
        cloud the lumped mass of its point-cloud Laplacian.

        Returns
        -------
        (n,) float64
            Sums to :attr:`area`.
        """
        if self.is_point_cloud:
            mass = getattr(self, "point_mass", None)  # None also in a Mesh pickled without it
            if mass is None:
                from .pointcloud import point_mass

                mass = point_mass(self.V, getattr(self, "n_neighbors", DEFAULT_N_NEIGHBORS))
                object.__setattr__(self, "point_mass", mass)
            return mass
        return vertex_areas(self.V, self.F)

    def edges(self) -> np.ndarray:
        """The vertex graph: unique mesh edges, or a point cloud's k-nearest-neighbour graph.

        Returns
        -------
        (k, 2) int64
            Each edge once as ``(i, j)``, ``i < j``, sorted (:func:`mesh_edges`, or
            :func:`softmaps.pointcloud.knn_edges` with ``graph_neighbors``).
        """
        if self.is_point_cloud:
            return knn_edges(self.V, getattr(self, "graph_neighbors", DEFAULT_GRAPH_NEIGHBORS))
        return mesh_edges(self.F)


class ValidatedMesh(NamedTuple):
    """Result of :func:`validate_mesh`; unpacks as ``V, F, kept``.

    Attributes
    ----------
    V : (n', 3) float64
        Vertex positions of the kept vertices.
    F : (m', 3) int64
        Triangles, indexed into ``V``.
    kept : (n',) int64
        Index into the input vertices of every kept vertex.
    """

    V: np.ndarray
    F: np.ndarray
    kept: np.ndarray


def _triangulate(F: np.ndarray) -> np.ndarray:
    """Fan-triangulate polygons given as an ``(m, k)`` array, ``k >= 3``."""
    return fan_triangulate([(np.arange(len(F)), F)])


def validate_mesh(
    V: np.ndarray,
    F: np.ndarray,
    *,
    keep_largest: bool = False,
    name: str = "mesh",
) -> ValidatedMesh:
    """Check a mesh and clean what can be cleaned safely.

    Parameters
    ----------
    V : (n, 3) array_like of float
        Vertex positions.
    F : (m, k) array_like of int
        Faces with ``k >= 3`` corners; polygons are fan-triangulated.
    keep_largest : bool, default False
        Keep only the largest connected component (by area) instead of failing on several.
    name : str, default "mesh"
        Used in messages.

    Returns
    -------
    ValidatedMesh
        ``(V, F, kept)``: ``V`` ``(n', 3) float64``, ``F`` ``(m', 3) int64`` and ``kept``
        ``(n',) int64``, the index into the input ``V`` of every kept vertex.

    Raises
    ------
    MeshError
        Empty mesh, wrong shapes, non-finite coordinates, indices out of range, faces with
        fewer than three corners, or more than one connected component.
    ParameterError
        ``keep_largest`` is not a boolean.

    Notes
    -----
    Degenerate faces (repeated corners or zero area) and unreferenced vertices are removed
    with a :class:`UserWarning`.
    """
    keep_largest = check_bool("keep_largest", keep_largest)
    try:
        V = np.asarray(V)
        if V.dtype.kind not in "iuf":
            raise TypeError
        V = V.astype(np.float64)
        F = np.asarray(F)
    except (TypeError, ValueError):
        raise MeshError(f"{name}: vertex array is not a real-valued numeric array") from None
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"{name}: vertices must have shape (n, 3), got {V.shape}")
    if V.shape[0] == 0:
        raise MeshError(f"{name}: mesh has no vertices")
    if F.size == 0:
        raise MeshError(f"{name}: mesh has no faces (a point cloud: pass the (n, 3) array alone "
                        "or use softmaps.pointcloud.make_point_cloud)")
    if F.ndim != 2:
        raise MeshError(f"{name}: faces must have shape (m, 3), got {F.shape}")
    if F.shape[1] < 3:
        raise MeshError(
            f"{name}: faces have {F.shape[1]} corners; at least 3 are needed to triangulate"
        )
    if F.dtype.kind not in "iu":
        if F.dtype.kind != "f" or not np.all(np.isfinite(F)) or np.any(F != np.round(F)):
            raise MeshError(f"{name}: face indices are not integers")
    if not np.all(np.isfinite(V)):
        bad = int((~np.isfinite(V)).any(axis=1).sum())
        raise MeshError(f"{name}: {bad} vertices have NaN or infinite coordinates")
    if F.min() < 0 or F.max() >= len(V):
        raise MeshError(
            f"{name}: face indices out of range [0, {len(V) - 1}] "
            f"(found {int(F.min())}..{int(F.max())})"
        )
    F = _triangulate(F.astype(np.int64))

    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    # Areas are compared, never used: measure them where they cannot overflow or underflow.
    Vc = conditioned(V, used)
    areas = face_areas(Vc, F)
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    tiny = areas <= 1e-12 * max(float(areas.max()), np.finfo(float).tiny)
    degenerate = repeated | tiny
    if degenerate.all():
        raise MeshError(f"{name}: every face is degenerate (zero area)")
    if degenerate.any():
        warnings.warn(f"{name}: removed {int(degenerate.sum())} degenerate faces", stacklevel=2)
        F = F[~degenerate]
        used[:] = False
        used[F.ravel()] = True

    kept = np.flatnonzero(used)
    if len(kept) < len(V):
        warnings.warn(
            f"{name}: removed {len(V) - len(kept)} unreferenced vertices", stacklevel=2
        )
    remap = np.full(len(V), -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    V, Vc = V[kept], Vc[kept]
    F = remap[F]

    n_comp, comp = _components(len(V), F)
    if n_comp > 1:
        if not keep_largest:
            raise MeshError(
                f"{name}: mesh has {n_comp} connected components; soft maps need one "
                "(use keep_largest=True / --keep-largest to keep the largest)"
            )
        comp_area = np.bincount(comp, weights=vertex_areas(Vc, F), minlength=n_comp)
        big = int(np.argmax(comp_area))
        warnings.warn(
            f"{name}: kept the largest of {n_comp} connected components", stacklevel=2
        )
        keep_v = comp == big
        keep_f = keep_v[F[:, 0]]
        remap = np.full(len(V), -1, dtype=np.int64)
        remap[keep_v] = np.arange(int(keep_v.sum()))
        F = remap[F[keep_f]]
        V = V[keep_v]
        kept = kept[keep_v]
    return ValidatedMesh(V, F, kept)


def _components(n: int, F: np.ndarray) -> tuple[int, np.ndarray]:
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]]])
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    return connected_components(adj, directed=False)


def make_mesh(
    V: np.ndarray, F: np.ndarray, *, keep_largest: bool = False, name: str = "mesh"
) -> Mesh:
    """Validate ``(V, F)`` and return a unit-area :class:`Mesh`.

    Parameters
    ----------
    V : (n, 3) array_like of float
        Vertex positions.
    F : (m, k) array_like of int
        Faces, ``k >= 3`` corners each.
    keep_largest : bool, default False
        Keep the largest connected component instead of failing on several.
    name : str, default "mesh"
        Name of the mesh, used in messages.

    Returns
    -------
    Mesh
        The cleaned mesh, rescaled to unit area; ``original_index`` maps its vertices back
        to the rows of the input ``V``.

    Raises
    ------
    MeshError
        Any failure of :func:`validate_mesh` or :func:`normalize_area`.
    """
    V, F, kept = validate_mesh(V, F, keep_largest=keep_largest, name=name)
    try:
        V, center = center_vertices(V)
        V, s = normalize_area(V, F)
    except MeshError as exc:
        raise MeshError(f"{name}: {exc}") from None
    return Mesh(V=V, F=F, scale=s, original_index=kept, name=name, center=center)


def load_mesh(path: str | os.PathLike, *, keep_largest: bool = False,
              n_neighbors: int = DEFAULT_N_NEIGHBORS,
              graph_neighbors: int | None = None) -> Mesh:
    """Read a mesh or point-cloud file into a validated unit-area :class:`Mesh`.

    Parameters
    ----------
    path : str or os.PathLike
        OFF, OBJ, PLY or STL mesh, or XYZ / NPY point cloud; the format follows the suffix
        (:data:`INPUT_FORMATS`). An OFF, OBJ or PLY file without faces is a point cloud.
    keep_largest : bool, default False
        Keep the largest connected component instead of failing on several (for a point
        cloud: of its k-nearest-neighbour graph, by point count).
    n_neighbors : int, default 30
        Point clouds only: neighbours per point of the point-cloud Laplacian.
    graph_neighbors : int or None, default None
        Point clouds only: ``k`` of the k-nearest-neighbour graph; None: the smallest from 8
        up to ``n_neighbors`` that connects it.

    Returns
    -------
    Mesh
        Named after the file; vertex order is the file's (minus any dropped vertices,
        see ``original_index``); ``kind == "points"`` for a point cloud.

    Raises
    ------
    MeshError
        Missing or unreadable file, not a regular file, unknown format, a file that breaks
        the rules of its format (:mod:`softmaps.mesh_files`), or any failure of
        :func:`make_mesh` or :func:`softmaps.pointcloud.make_point_cloud`; messages name the
        file's path.
    ParameterError
        Bad neighbour counts for a point cloud.
    """
    V, F = read_mesh_file(path)
    if len(F) == 0:
        from .pointcloud import make_point_cloud

        mesh = make_point_cloud(V, n_neighbors=n_neighbors, graph_neighbors=graph_neighbors,
                                keep_largest=keep_largest, name=show_path(path))
    else:
        mesh = make_mesh(V, F, keep_largest=keep_largest, name=show_path(path))
    return replace(mesh, name=Path(path).name)


def as_mesh(obj: MeshLike, *, keep_largest: bool = False, name: str = "mesh") -> Mesh:
    """Accept a :class:`Mesh`, a file path, a ``(V, F)`` pair, an ``(n, 3)`` point array, or a
    ``trimesh.Trimesh`` / ``trimesh.PointCloud``.

    Parameters
    ----------
    obj : Mesh, str, os.PathLike, (V, F), (n, 3) ndarray, trimesh.Trimesh or trimesh.PointCloud
        A mesh is returned as is; a path goes through :func:`load_mesh`; a pair, or the
        ``vertices`` and ``faces`` of a trimesh object (in its own vertex order), through
        :func:`make_mesh`; an ``(n, 3)`` array, a pair with an empty face array or the
        ``vertices`` of a ``trimesh.PointCloud`` through
        :func:`softmaps.pointcloud.make_point_cloud` (default neighbour counts).
    keep_largest : bool, default False
        Passed on to :func:`load_mesh` / :func:`make_mesh` / ``make_point_cloud``.
    name : str, default "mesh"
        Name given to a mesh made from arrays or a trimesh object.

    Returns
    -------
    Mesh

    Raises
    ------
    MeshError
        ``obj`` is none of the accepted kinds, or loading or validating it fails.
    """
    from .pointcloud import make_point_cloud

    if isinstance(obj, Mesh):
        return obj
    if isinstance(obj, (str, os.PathLike)):
        return load_mesh(obj, keep_largest=keep_largest)
    if isinstance(obj, np.ndarray):
        return make_point_cloud(obj, keep_largest=keep_largest, name=name)
    if isinstance(obj, (tuple, list)) and len(obj) == 2:
        if np.size(obj[1]) == 0 and np.ndim(obj[0]) == 2:
            return make_point_cloud(obj[0], keep_largest=keep_largest, name=name)
        return make_mesh(obj[0], obj[1], keep_largest=keep_largest, name=name)
    trimesh = sys.modules.get("trimesh")  # a trimesh object implies trimesh is imported
    if trimesh is not None:
        if isinstance(obj, trimesh.Trimesh):
            return make_mesh(np.asarray(obj.vertices), np.asarray(obj.faces),
                             keep_largest=keep_largest, name=name)
        if isinstance(obj, trimesh.Scene):
            raise MeshError(f"{name}: a trimesh.Scene holds several geometries; pass one "
                            "trimesh.Trimesh (e.g. scene.to_mesh())")
        if isinstance(obj, trimesh.PointCloud):
            return make_point_cloud(np.asarray(obj.vertices), keep_largest=keep_largest,
                                    name=name)
    raise MeshError(
        f"expected a Mesh, a file path, a (V, F) pair, an (n, 3) point array or a "
        f"trimesh.Trimesh, got {type(obj).__name__}"
    )
