"""A small orthographic surface renderer on 2-D matplotlib axes.

Painter's algorithm over the triangles (far to near) with two-sided Lambert shading, drawn as
one ``PolyCollection``; unlike mplot3d it stays quick on meshes of many thousand triangles and
gives the same picture on every run.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Union

import numpy as np

from ..errors import ParameterError
from ..validate import check_choice
from ._common import view_frame

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = ["VIEWS", "draw_surface"]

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
        Triangles.
    vertex_rgb : (n, 3) float64
        Colour of every vertex in ``[0, 1]``; a face takes the mean of its corners.
    view : str or (azimuth, elevation), default "front"
        "front" looks along the mesh's thinnest axis with its longest axis up; "back",
        "left", "right", "top" and angles in degrees are relative to it.
    dark_faces : (m,) bool, optional
        Faces drawn dark (patch boundaries).

    Raises
    ------
    ParameterError
        Unknown view.
    """
    from matplotlib.collections import PolyCollection

    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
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
