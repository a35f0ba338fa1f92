"""A small orthographic surface renderer on 2-D matplotlib axes.

Painter's algorithm over the triangles (far to near) with two-sided Lambert shading, drawn as
one ``PolyCollection``; unlike mplot3d it stays quick on meshes of many thousand triangles and
gives the same picture on every run. A point cloud (no triangles) is drawn as one scatter of
its points, far to near, darkened with depth.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Union

import numpy as np

from ..errors import ParameterError
from ..validate import check_choice
from ._common import view_frame

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = ["VIEWS", "draw_surface", "draw_points"]

#: Named camera views, relative to :func:`softmaps.viz._common.view_frame`.
VIEWS = ("front", "back", "left", "right", "top")
#: A view: one of :data:`VIEWS` or ``(azimuth, elevation)`` in degrees.
View = Union[str, tuple[float, float]]


def _camera(V: np.ndarray, view: View) -> tuple[np.ndarray, np.ndarray]:
    """Eye direction and up vector for a named view (relative to :func:`view_frame`)."""
    eye, up = view_frame(V)
    right = np.cross(up, eye)
    if isinstance(view, str):
        check_choice("view", view, VIEWS)
        e = {"front": eye, "back": -eye, "left": -right, "right": right, "top": up}[view]
        u = up if view != "top" else -eye
        return e, u
    try:
        azim, elev = (float(t) for t in view)
    except (TypeError, ValueError):
        raise ParameterError(f"a view is a name or (azimuth, elevation) in degrees, "
                             f"got {view!r}") from None
    a, b = np.radians(azim), np.radians(elev)
    e = np.cos(b) * (np.cos(a) * eye + np.sin(a) * right) + np.sin(b) * up
    u = up - (up @ e) * e
    return e / np.linalg.norm(e), u / np.linalg.norm(u)


def draw_surface(ax: Axes, V: np.ndarray, F: np.ndarray, vertex_rgb: np.ndarray,
                 view: View = "front",
                 *, dark_faces: np.ndarray | None = None) -> None:
    """Draw a shaded mesh on a 2-D matplotlib axes from a fixed orthographic camera.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Axes to draw on (their limits and aspect are set, the frame hidden).
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int64
        Triangles; with none (``(0, 3)``, a point cloud) the points are drawn by
        :func:`draw_points`.
    vertex_rgb : (n, 3) float64
        Colour of every vertex in ``[0, 1]``; a face takes the mean of its corners.
    view : str or (azimuth, elevation), default "front"
        "front" looks along the mesh's thinnest axis with its longest axis up; "back",
        "left", "right", "top" and angles in degrees are relative to it.
    dark_faces : (m,) bool, optional
        Faces drawn dark (patch boundaries); for a point cloud ``(n,)``, points drawn dark.

    Raises
    ------
    ParameterError
        Unknown view.
    """
    from matplotlib.collections import PolyCollection

    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    if len(F) == 0:
        draw_points(ax, V, vertex_rgb, view, dark_points=dark_faces)
        return
    eye, up = _camera(V, view)
    right = np.cross(up, eye)
    up = np.cross(eye, right)
    c = (V.max(axis=0) + V.min(axis=0)) / 2
    P = V - c
    xy = np.stack([P @ right, P @ up], axis=1)
    depth = (P @ eye)[F].mean(axis=1)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    light = eye + 0.6 * up - 0.4 * right
    light /= np.linalg.norm(light)
    shade = 0.45 + 0.55 * np.abs(n @ light)
    col = np.asarray(vertex_rgb, dtype=np.float64)[F].mean(axis=1)
    if dark_faces is not None:
        col[dark_faces] *= 0.55
    col = np.clip(col * shade[:, None], 0, 1)
    order = np.argsort(depth, kind="stable")  # far to near
    polys = xy[F[order]]
    pc = PolyCollection(polys, facecolors=col[order], edgecolors=col[order], linewidths=0.25,
                        antialiaseds=False)
    ax.add_collection(pc)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    pad = 0.03 * (hi - lo).max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_axis_off()


def draw_points(ax: Axes, V: np.ndarray, vertex_rgb: np.ndarray, view: View = "front", *,
                dark_points: np.ndarray | None = None, size: float | None = None) -> None:
    """Draw a point cloud on a 2-D matplotlib axes from a fixed orthographic camera.

    The points are drawn far to near (nearer points cover farther ones) and darkened with
    depth, which stands in for the shading of a surface: a cloud has no normals.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Axes to draw on (their limits and aspect are set, the frame hidden).
    V : (n, 3) float64
        Point positions.
    vertex_rgb : (n, 3) float64
        Colour of every point in ``[0, 1]``.
    view : str or (azimuth, elevation), default "front"
        As for :func:`draw_surface`.
    dark_points : (n,) bool, optional
        Points drawn dark (patch boundaries); ignored when not of length ``n``.
    size : float, optional
        Marker area in points^2 (default ``16 * sqrt(5000 / n)``: large enough that the
        near side of a cloud hides the far side).

    Raises
    ------
    ParameterError
        Unknown view.
    """
    V = np.asarray(V, dtype=np.float64)
    eye, up = _camera(V, view)
    right = np.cross(up, eye)
    up = np.cross(eye, right)
    P = V - (V.max(axis=0) + V.min(axis=0)) / 2
    xy = np.stack([P @ right, P @ up], axis=1)
    depth = P @ eye  # larger is nearer the camera
    span = float(np.ptp(depth)) or 1.0
    shade = 0.5 + 0.5 * (depth - depth.min()) / span
    col = np.asarray(vertex_rgb, dtype=np.float64).copy()
    if dark_points is not None and np.shape(dark_points) == (len(V),):
        col[np.asarray(dark_points, dtype=bool)] *= 0.7
    col = np.clip(col * shade[:, None], 0, 1)
    order = np.argsort(depth, kind="stable")  # far to near (as draw_surface)
    if size is None:
        size = float(np.clip(16.0 * np.sqrt(5000.0 / max(len(V), 1)), 1.0, 60.0))
    ax.scatter(xy[order, 0], xy[order, 1], s=size, c=col[order], marker="o", linewidths=0)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    pad = 0.03 * (hi - lo).max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_axis_off()
