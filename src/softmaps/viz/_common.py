"""Pieces shared by the HTML viewer and the static figures.

Colours, the Figure-1 superposition rule, patch-boundary geometry, the automatic camera and the
check that a soft-map file belongs to the meshes it is shown on.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple, Sequence

import numpy as np

from ..errors import ParameterError

if TYPE_CHECKING:
    from ..mesh import Mesh
    from ..softmap import SoftMap

#: Distinct colours for superposed patches (Figure 1 style); cycled beyond ten.
PALETTE = ("#e41a1c", "#377eb8", "#4daf4a", "#984ea3", "#ff7f00",
           "#a65628", "#f781bf", "#17becf", "#bcbd22", "#666666")
#: Neutral surface colour where nothing is selected or the probability is zero.
BASE = "#d9d9d9"
#: Sequential colour scale of one distribution (light grey, yellow, red), as plotly pairs; the
#: early yellow keeps the small probabilities of a spread map visible.
DENSITY_SCALE = (
    (0.0, "#f2f2f2"), (0.08, "#ffeda0"), (0.25, "#feb24c"),
    (0.5, "#f03b20"), (0.75, "#bd0026"), (1.0, "#67000d"),
)


class ViewFrame(NamedTuple):
    """Result of :func:`view_frame`; unpacks as ``eye, up``.

    Attributes
    ----------
    eye : (3,) float64
        Unit vector from the shape towards the camera.
    up : (3,) float64
        Unit vector pointing up in the picture.
    """

    eye: np.ndarray
    up: np.ndarray


def hex_to_rgb(c: str) -> np.ndarray:
    """Colour ``"#rrggbb"`` as RGB floats.

    Parameters
    ----------
    c : str
        Hexadecimal colour, with or without the ``#``.

    Returns
    -------
    (3,) float64
        Red, green, blue in ``[0, 1]``.
    """
    c = c.lstrip("#")
    return np.array([int(c[k:k + 2], 16) for k in (0, 2, 4)], dtype=np.float64) / 255.0


def palette_rgb(k: int) -> np.ndarray:
    """The ``k``-th superposition colour of :data:`PALETTE` (cycled).

    Parameters
    ----------
    k : int
        Colour index, ``>= 0``.

    Returns
    -------
    (3,) float64
        RGB in ``[0, 1]``.
    """
    return hex_to_rgb(PALETTE[k % len(PALETTE)])


def superpose(distributions: np.ndarray, labels: np.ndarray,
              colours: Sequence[int] | None = None) -> np.ndarray:
    """Per-vertex colours of several distributions drawn at once (Figure 1).

    Parameters
    ----------
    distributions : (k, N) float64
        Row ``s`` is a distribution over the N patches of the surface shown, drawn in
        ``palette_rgb(s)``.
    labels : (n,) int64
        Patch of every vertex of that surface.
    colours : sequence of int, optional
        Palette index of each distribution (default ``0 .. k-1``).

    Returns
    -------
    (n, 3) float64
        RGB in ``[0, 1]``. Each distribution is scaled to its own maximum (weight ``w_s``
        in [0, 1] per patch); a vertex takes the colour of the distribution with the largest
        weight there, blended over the neutral grey by that weight. (Averaging the colours instead turns the
        symmetric ambiguities that soft maps exist to show into an unreadable grey.) The
        JavaScript viewer uses the same rule.
    """
    distributions = np.atleast_2d(np.asarray(distributions, dtype=np.float64))
    k, _ = distributions.shape
    n = len(labels)
    if k == 0:
        return np.tile(hex_to_rgb(BASE), (n, 1))
    peak = distributions.max(axis=1, keepdims=True)
    w = np.divide(distributions, peak, out=np.zeros_like(distributions), where=peak > 0)
    w = w[:, labels]  # (k, n)
    best = np.argmax(w, axis=0)
    alpha = w[best, np.arange(n)][:, None]
    idx = range(k) if colours is None else colours
    cols = np.stack([palette_rgb(int(s)) for s in idx])  # (k, 3)
    return hex_to_rgb(BASE)[None, :] * (1 - alpha) + cols[best] * alpha


def boundary_faces(F: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Triangles whose corners lie in more than one patch.

    Parameters
    ----------
    F : (m, 3) int64
        Triangles.
    labels : (n,) int64
        Patch of every vertex.

    Returns
    -------
    (m,) bool
    """
    L = labels[F]
    return (L[:, 0] != L[:, 1]) | (L[:, 1] != L[:, 2])


def boundary_points(edges: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Points of a cloud with a graph neighbour in another patch (its patch boundaries).

    Parameters
    ----------
    edges : (k, 2) int64
        The cloud's vertex graph (:meth:`softmaps.mesh.Mesh.edges`).
    labels : (n,) int64
        Patch of every point.

    Returns
    -------
    (n,) bool
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    cut = edges[labels[edges[:, 0]] != labels[edges[:, 1]]]
    out = np.zeros(len(labels), dtype=bool)
    out[cut.ravel()] = True
    return out


def boundary_segments(V: np.ndarray, F: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Line segments tracing the patch boundaries across the triangles.

    In a triangle with two patches the segment joins the midpoints of its two cut edges; with
    three patches, each cut edge's midpoint is joined to the centroid.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int64
        Triangles.
    labels : (n,) int64
        Patch of every vertex.

    Returns
    -------
    (s, 2, 3) float64
        End points of every segment: first one per two-patch triangle (in the order of ``F``),
        then three per three-patch triangle (all first segments, then all second, then all
        third).
    """
    F = np.asarray(F)
    L = labels[F]
    mask = boundary_faces(F, labels)
    Fb, Lb = F[mask], L[mask]
    if not len(Fb):
        return np.zeros((0, 2, 3))
    P = V[Fb]  # (b, 3, 3)
    mids = [(P[:, a] + P[:, b]) / 2 for a, b in ((0, 1), (1, 2), (2, 0))]
    cut = np.stack([Lb[:, 0] != Lb[:, 1], Lb[:, 1] != Lb[:, 2], Lb[:, 2] != Lb[:, 0]], axis=1)
    ncut = cut.sum(axis=1)
    segs = []
    two = ncut == 2
    if two.any():
        # Two cut edges: join their midpoints.
        idx = np.argsort(~cut[two], axis=1, kind="stable")[:, :2]
        M = np.stack(mids, axis=1)[two]  # (t, 3, 3)
        r = np.arange(len(M))
        segs.append(np.stack([M[r, idx[:, 0]], M[r, idx[:, 1]]], axis=1))
    three = ncut == 3
    if three.any():
        c = P[three].mean(axis=1)
        for m in mids:
            segs.append(np.stack([m[three], c], axis=1))
    return np.concatenate(segs) if segs else np.zeros((0, 2, 3))


def view_frame(V: np.ndarray) -> ViewFrame:
    """A camera direction and up vector that suit most standing shapes.

    The eye looks along the axis of least extent (the front of a standing figure whose depth
    is smallest, from the positive side), with the axis of largest extent up.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.

    Returns
    -------
    ViewFrame
        ``(eye, up)``, two ``(3,)`` coordinate axes of the mesh.
    """
    ext = V.max(axis=0) - V.min(axis=0)
    order = np.argsort(ext)
    eye = np.zeros(3)
    eye[order[0]] = 1.0
    up = np.zeros(3)
    up[order[2]] = 1.0
    return ViewFrame(eye, up)


def spread_patches(centers_xyz: np.ndarray, k: int) -> list[int]:
    """``k`` patches far apart from each other (farthest-point order on the patch centres).

    Starts from the centre farthest from the centroid, which is deterministic and usually a
    limb tip, the most telling place to show a soft map.

    Parameters
    ----------
    centers_xyz : (N, 3) float64
        Positions of the patch centres.
    k : int
        Number of patches wanted (clipped to ``[1, N]``).

    Returns
    -------
    list of int
        Patch ids in the order chosen.
    """
    n = len(centers_xyz)
    k = max(1, min(int(k), n))
    d0 = np.linalg.norm(centers_xyz - centers_xyz.mean(axis=0), axis=1)
    chosen = [int(np.argmax(d0))]
    dist = np.linalg.norm(centers_xyz - centers_xyz[chosen[0]], axis=1)
    while len(chosen) < k:
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(centers_xyz - centers_xyz[nxt], axis=1))
    return chosen


def check_patches_arg(patches: Sequence[int], n: int) -> list[int]:
    """Check a non-empty list of patch ids.

    Parameters
    ----------
    patches : sequence of int
        Patch ids.
    n : int
        Number of patches; ids must lie in ``[0, n)``.

    Returns
    -------
    list of int

    Raises
    ------
    ParameterError
        Not integers, empty, or an id out of range.
    """
    try:
        out = [int(p) for p in patches]
    except (TypeError, ValueError):
        raise ParameterError(f"patches must be a list of integers, got {patches!r}") from None
    bad = [p for p in out if not 0 <= p < n]
    if bad or not out:
        raise ParameterError(f"patch ids must be in [0, {n - 1}], got {out}")
    return out


def check_map_matches(sm: SoftMap, source: Mesh, target: Mesh,
                      source_name: str = "source mesh",
                      target_name: str = "target mesh", *,
                      allow_other_mesh: bool = False) -> None:
    """Raise :class:`MapFileError` unless ``sm`` was computed on these two meshes.

    Compares the mesh digests the map records with those of the meshes given, and the vertex
    and face counts and the length of the stored per-vertex patch labels (see
    :meth:`SoftMap.check_meshes`); says when source and target look swapped.

    Parameters
    ----------
    sm : SoftMap
        The map.
    source, target : Mesh
        The meshes to check it against.
    source_name, target_name : str
        How the meshes are named in the message.
    allow_other_mesh : bool, default False
        Compare the counts only (see :meth:`SoftMap.check_meshes` for what that risks).

    Raises
    ------
    MapFileError
        A digest or count differs (the message says which side, or that the two look
        swapped).
    """
    sm.check_meshes(source, target, source_name=source_name, target_name=target_name,
                    allow_other_mesh=allow_other_mesh)
