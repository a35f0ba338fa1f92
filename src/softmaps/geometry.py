"""Geometry of triangle meshes given as arrays: areas, edges, centring and scaling.

Centring uses the centre of the bounding box: it is exact for coordinates on a common binary
grid, so that translating a mesh by a representable offset gives the same vertex positions
(and hence the same map). Scale is handled with powers of two (exact) before any area is
computed, so that meshes of very large or very small coordinates are measured without overflow
or underflow.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .errors import MeshError

__all__ = ["Centered", "AreaNormalized", "face_areas", "vertex_areas", "mesh_edges",
           "center_vertices", "normalize_area", "conditioned"]


class Centered(NamedTuple):
    """Result of :func:`center_vertices`; unpacks as ``V, center``.

    Attributes
    ----------
    V : (n, 3) float64
        Vertex positions minus ``center``.
    center : (3,) float64
        Centre of the bounding box of the input.
    """

    V: np.ndarray
    center: np.ndarray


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


def face_gradients(V: np.ndarray, F: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Gradient of piecewise-linear vertex functions on every triangle.

    On triangle ``(i, j, k)`` with unit normal ``n`` and area ``a``, the hat function of
    vertex ``i`` has gradient ``n x (x_k - x_j) / (2 a)`` (the opposite edge turned a quarter
    inwards, over the height).

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int64
        Triangles, none degenerate.
    values : (n, p) float64
        ``p`` functions by their vertex values.

    Returns
    -------
    (m, 3, p) float64
        Gradient of each function on each triangle, in the triangle's plane.
    """
    X = V[F]                                              # (m, 3, 3): corners
    normal = np.cross(X[:, 1] - X[:, 0], X[:, 2] - X[:, 0])
    twice_area = np.linalg.norm(normal, axis=1)
    normal = normal / twice_area[:, None]
    out = np.zeros((len(F), 3, values.shape[1]))
    for c in range(3):
        edge = X[:, (c + 2) % 3] - X[:, (c + 1) % 3]      # opposite edge, counter-clockwise
        hat = np.cross(normal, edge) / twice_area[:, None]
        out += hat[:, :, None] * values[F[:, c]][:, None, :]
    return out


def face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unit normal of every triangle (right-hand rule on its vertex order).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64

    Returns
    -------
    (m, 3) float64
    """
    normal = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    return normal / np.linalg.norm(normal, axis=1, keepdims=True)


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


def _pow2_exponent(x: float) -> int:
    """``e`` such that ``x * 2**-e`` lies in ``[0.5, 1)`` (0 for ``x == 0``)."""
    return int(np.frexp(x)[1]) if x > 0 else 0


def conditioned(V: np.ndarray, used: np.ndarray) -> np.ndarray:
    """Vertices moved and scaled exactly enough that areas computed from them cannot overflow.

    Parameters
    ----------
    V : (n, 3) float64
        Finite vertex positions.
    used : (n,) bool
        The vertices that faces refer to (at least one).

    Returns
    -------
    (n, 3) float64
        ``V`` about the bounding-box centre of the used vertices, times the power of two that
        brings their largest coordinate below 1. Ratios of areas (degeneracy, component
        sizes) are those of ``V``, without the overflow or underflow that coordinates like
        1e150 or 1e-150 would cause; far-away unused vertices do not take part (they may
        become infinite).
    """
    lo, hi = V[used].min(axis=0), V[used].max(axis=0)
    c = 0.5 * lo + 0.5 * hi  # halves first: lo + hi can overflow
    W = 0.5 * V - 0.5 * c
    with np.errstate(over="ignore"):  # only unreferenced vertices can overflow here
        return np.ldexp(W, -_pow2_exponent(float(np.abs(W[used]).max())))


def center_vertices(V: np.ndarray) -> Centered:
    """Translate ``V`` so that the centre of its bounding box is the origin.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions, finite, ``n >= 1``.

    Returns
    -------
    Centered
        ``(V - center, center)``: ``(n, 3) float64`` and ``(3,) float64``.

    Notes
    -----
    The bounding-box centre needs no areas (unlike the area-weighted centroid), so it is
    computed before any rescaling, with one rounding per axis; for coordinates on a common
    binary grid it is exact, and a translated copy of a mesh is centred to the same
    positions. Measured from the centre of the box, no coordinate exceeds half the box's
    extent, so the subtraction cannot overflow.
    """
    lo, hi = V.min(axis=0), V.max(axis=0)
    center = 0.5 * lo + 0.5 * hi  # halves first: lo + hi can overflow
    return Centered(V - center, center)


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
        The surface area is zero, or the factor is not representable (coordinates near the
        smallest or largest float64).

    Notes
    -----
    The area is measured after scaling ``V`` by the power of two that brings its largest
    coordinate into ``[0.5, 1)``: exact, so the result is the same as scaling by
    ``1 / sqrt(area)`` directly, but without overflow or underflow for huge or tiny meshes.
    """
    peak = float(np.abs(V).max()) if V.size else 0.0
    e = _pow2_exponent(peak)
    W = np.ldexp(V, -e)
    area = float(face_areas(W, F).sum())
    if not np.isfinite(area) or area <= 0:
        raise MeshError("mesh has zero surface area")
    s = 1.0 / np.sqrt(area)
    with np.errstate(over="ignore"):
        scale = float(np.ldexp(s, -e))
    if not 0.0 < scale < np.inf:
        raise MeshError(f"mesh coordinates (largest {peak:.3g}) are too large or too small "
                        "to rescale to unit area")
    return AreaNormalized(W * s, scale)
