"""Loading, validating and normalising triangle meshes.

Every check of mesh input lives here, so that the rest of the pipeline can assume a clean,
single-component triangle mesh of unit area (paper §3.1).

Files are read with :mod:`trimesh`: it reads OFF, OBJ, PLY and STL with one API, triangulates
polygonal faces, and with ``process=False`` keeps the file's vertex order, which ground-truth
correspondences (vertex indices) depend on. meshio was the alternative; trimesh also merges the
duplicated corners of STL files, which meshio does not.
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple, Union

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .errors import MeshError
from .validate import check_bool

#: File suffixes :func:`load_mesh` reads.
SUPPORTED_FORMATS = (".off", ".obj", ".ply", ".stl")

#: What :func:`as_mesh` accepts: a :class:`Mesh`, a file path, or a ``(V, F)`` pair.
MeshLike = Union["Mesh", str, os.PathLike, tuple]


@dataclass(frozen=True, eq=False)
class Mesh:
    """A validated triangle mesh, rescaled to unit surface area.

    Attributes
    ----------
    V : (n, 3) float64
        Vertex positions (after rescaling).
    F : (m, 3) int64
        Triangles, 0-based, consistently indexed into ``V``.
    scale : float
        Factor the input coordinates were multiplied by (``1 / sqrt(input area)``).
    original_index : (n,) int64
        Index of each vertex in the input (vertices can be dropped by validation).
    name : str
        File stem or a user-given name.
    """

    V: np.ndarray
    F: np.ndarray
    scale: float = 1.0
    original_index: np.ndarray = field(default=None)  # type: ignore[assignment]
    name: str = "mesh"

    def __post_init__(self) -> None:
        if self.original_index is None:
            object.__setattr__(self, "original_index", np.arange(len(self.V), dtype=np.int64))

    @property
    def n_vertices(self) -> int:
        """Number of vertices ``n``."""
        return int(self.V.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of triangles ``m``."""
        return int(self.F.shape[0])

    @property
    def area(self) -> float:
        """Total surface area (1 up to rounding for a mesh made by :func:`make_mesh`)."""
        return float(face_areas(self.V, self.F).sum())

    def vertex_areas(self) -> np.ndarray:
        """Barycentric area of every vertex (one third of its adjacent triangles).

        Returns
        -------
        (n,) float64
            Sums to :attr:`area`.
        """
        return vertex_areas(self.V, self.F)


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


class AreaNormalized(NamedTuple):
    """Result of :func:`normalize_area`; unpacks as ``V, scale``.

    Attributes
    ----------
    V : (n, 3) float64
        Rescaled vertex positions.
    scale : float
        Factor the input positions were multiplied by.
    """

    V: np.ndarray
    scale: float


def face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area of every triangle.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int64
        Triangles.

    Returns
    -------
    (m,) float64
        Half the norm of the cross product of two edge vectors.
    """
    e1 = V[F[:, 1]] - V[F[:, 0]]
    e2 = V[F[:, 2]] - V[F[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


def vertex_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Barycentric vertex areas: one third of the area of every adjacent triangle.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int64
        Triangles.

    Returns
    -------
    (n,) float64
        Area of each vertex; they sum to the surface area.
    """
    fa = face_areas(V, F) / 3.0
    return np.bincount(F.ravel(), weights=np.repeat(fa, 3), minlength=len(V))


def mesh_edges(F: np.ndarray) -> np.ndarray:
    """Unique undirected edges of a triangle mesh.

    Parameters
    ----------
    F : (m, 3) int64
        Triangles.

    Returns
    -------
    (k, 2) int64
        Each edge once, as ``(i, j)`` with ``i < j``, sorted lexicographically.
    """
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e.sort(axis=1)
    n = int(F.max()) + 1
    key = np.unique(e[:, 0] * n + e[:, 1])  # 1-d keys: cheaper than unique(axis=0)
    return np.stack([key // n, key % n], axis=1)


def _read_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    if not path.exists():
        raise MeshError(f"mesh file not found: {path}")
    if path.is_dir():
        raise MeshError(f"mesh path is a folder, not a file: {path}")
    ext = path.suffix.lower()
    if ext not in SUPPORTED_FORMATS:
        raise MeshError(
            f"unknown mesh format {ext or '(no extension)'!r} for {path}; "
            f"supported: {', '.join(SUPPORTED_FORMATS)}"
        )
    try:
        with open(path, "rb") as fh:
            fh.read(1)
    except OSError as exc:
        raise MeshError(f"cannot read mesh file {path}: {exc.strerror or exc}") from None

    import trimesh  # imported here: only file input needs it, and its import is slow

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded = trimesh.load(str(path), file_type=ext[1:], process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types on malformed files
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise MeshError(f"cannot parse {path} as {ext[1:].upper()}: {msg}") from None
    V = np.asarray(getattr(loaded, "vertices", np.empty((0, 3))), dtype=np.float64)
    F = np.asarray(getattr(loaded, "faces", np.empty((0, 3))), dtype=np.int64)
    if ext == ".stl" and len(V):
        # STL stores every triangle's corners separately: weld them to recover connectivity.
        loaded.merge_vertices(merge_tex=True, merge_norm=True)
        V = np.asarray(loaded.vertices, dtype=np.float64)
        F = np.asarray(loaded.faces, dtype=np.int64)
    return V, F


def _triangulate(F: np.ndarray) -> np.ndarray:
    """Fan-triangulate polygons given as an ``(m, k)`` array, ``k >= 3``."""
    k = F.shape[1]
    if k == 3:
        return F
    tris = [F[:, [0, i, i + 1]] for i in range(1, k - 1)]
    return np.concatenate(tris, axis=0)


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
        V = np.asarray(V, dtype=np.float64)
    except (TypeError, ValueError):
        raise MeshError(f"{name}: vertex array is not numeric") from None
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"{name}: vertices must have shape (n, 3), got {V.shape}")
    if V.shape[0] == 0:
        raise MeshError(f"{name}: mesh has no vertices")
    if F.size == 0:
        raise MeshError(f"{name}: mesh has no faces")
    if F.ndim != 2:
        raise MeshError(f"{name}: faces must have shape (m, 3), got {F.shape}")
    if F.shape[1] < 3:
        raise MeshError(
            f"{name}: faces have {F.shape[1]} corners; at least 3 are needed to triangulate"
        )
    if not np.issubdtype(F.dtype, np.integer):
        if not np.all(np.isfinite(F)) or np.any(F != np.round(F)):
            raise MeshError(f"{name}: face indices are not integers")
    F = F.astype(np.int64)
    if not np.all(np.isfinite(V)):
        bad = int((~np.isfinite(V)).any(axis=1).sum())
        raise MeshError(f"{name}: {bad} vertices have NaN or infinite coordinates")
    if F.min() < 0 or F.max() >= len(V):
        raise MeshError(
            f"{name}: face indices out of range [0, {len(V) - 1}] "
            f"(found {int(F.min())}..{int(F.max())})"
        )
    F = _triangulate(F)

    areas = face_areas(V, F)
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    tiny = areas <= 1e-12 * max(float(areas.max()), np.finfo(float).tiny)
    degenerate = repeated | tiny
    if degenerate.all():
        raise MeshError(f"{name}: every face is degenerate (zero area)")
    if degenerate.any():
        warnings.warn(f"{name}: removed {int(degenerate.sum())} degenerate faces", stacklevel=2)
        F = F[~degenerate]

    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    kept = np.flatnonzero(used)
    if len(kept) < len(V):
        warnings.warn(
            f"{name}: removed {len(V) - len(kept)} unreferenced vertices", stacklevel=2
        )
    remap = np.full(len(V), -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    V = V[kept]
    F = remap[F]

    n_comp, comp = _components(len(V), F)
    if n_comp > 1:
        if not keep_largest:
            raise MeshError(
                f"{name}: mesh has {n_comp} connected components; soft maps need one "
                "(use keep_largest=True / --keep-largest to keep the largest)"
            )
        comp_area = np.bincount(comp, weights=vertex_areas(V, F), minlength=n_comp)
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


def normalize_area(V: np.ndarray, F: np.ndarray) -> AreaNormalized:
    """Rescale ``V`` about the origin so that the surface area is 1 (paper §3.1).

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int64
        Triangles.

    Returns
    -------
    AreaNormalized
        ``(V, scale)``: the rescaled ``(n, 3) float64`` vertices and the factor
        ``1 / sqrt(area)`` applied.

    Raises
    ------
    MeshError
        The surface area is zero or not finite.
    """
    area = float(face_areas(V, F).sum())
    if not np.isfinite(area) or area <= 0:
        raise MeshError("mesh has zero surface area")
    s = 1.0 / np.sqrt(area)
    return AreaNormalized(V * s, s)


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
    V, s = normalize_area(V, F)
    return Mesh(V=V, F=F, scale=s, original_index=kept, name=name)


def load_mesh(path: str | os.PathLike, *, keep_largest: bool = False) -> Mesh:
    """Read an OFF, OBJ, PLY or STL file into a validated unit-area :class:`Mesh`.

    Parameters
    ----------
    path : str or os.PathLike
        Mesh file; the format follows the suffix (:data:`SUPPORTED_FORMATS`).
    keep_largest : bool, default False
        Keep the largest connected component instead of failing on several.

    Returns
    -------
    Mesh
        Named after the file; vertex order is the file's (minus any dropped vertices,
        see ``original_index``).

    Raises
    ------
    MeshError
        Missing or unreadable file, unknown format, or any failure of :func:`validate_mesh`.
    """
    path = Path(path)
    V, F = _read_file(path)
    return make_mesh(V, F, keep_largest=keep_largest, name=path.name)


def as_mesh(obj: MeshLike, *, keep_largest: bool = False, name: str = "mesh") -> Mesh:
    """Accept a :class:`Mesh`, a file path, or a ``(V, F)`` pair.

    Parameters
    ----------
    obj : Mesh, str, os.PathLike or (V, F)
        A mesh is returned as is; a path goes through :func:`load_mesh`, a pair through
        :func:`make_mesh`.
    keep_largest : bool, default False
        Passed on to :func:`load_mesh` / :func:`make_mesh`.
    name : str, default "mesh"
        Name given to a mesh made from a ``(V, F)`` pair.

    Returns
    -------
    Mesh

    Raises
    ------
    MeshError
        ``obj`` is none of the accepted kinds, or loading or validating it fails.
    """
    if isinstance(obj, Mesh):
        return obj
    if isinstance(obj, (str, os.PathLike)):
        return load_mesh(obj, keep_largest=keep_largest)
    if isinstance(obj, (tuple, list)) and len(obj) == 2:
        return make_mesh(obj[0], obj[1], keep_largest=keep_largest, name=name)
    raise MeshError(
        f"expected a Mesh, a file path or a (V, F) pair, got {type(obj).__name__}"
    )
