"""The interactive viewer: one self-contained HTML file per soft map.

Both surfaces are drawn side by side with plotly's ``Mesh3d``, a point cloud as ``Scatter3d``
markers coloured like mesh vertices (plotly.js is embedded from the installed ``plotly``
package, so the file opens without network access). Clicking a patch on one
surface shows its soft map on the other: the forward map (row of ``A``, normalised) when a source
patch is clicked, the backward map (column, normalised) for a target patch. A toggle superposes
several patches in distinct colours, as in Figure 1 of the paper.

The file embeds only compact data: vertex positions (float32), triangles, per-vertex patch
labels, the patch-boundary polylines and the small ``A`` matrix; every colour is computed in the
page. The page exposes its state for tests and scripts as ``window.softmapsState`` (see
:data:`STATE_DOC`) and an API ``window.softmaps`` (``select(side, patch)``, ``clear()``,
``setMode("single" | "superpose")``, ``project(side, vertex)`` -> page pixel coordinates).
"""
from __future__ import annotations

import base64
import html as _html
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._io import atomic_path, check_writable
from ..errors import ParameterError
from ._common import (BASE, DENSITY_SCALE, PALETTE, boundary_faces, boundary_segments,
                      check_map_matches, view_frame)
from ._page import APP_JS, TEMPLATE

if TYPE_CHECKING:
    from ..mesh import Mesh
    from ..softmap import SoftMap

#: What the page's ``window.softmapsState`` holds (tests and scripts read it).
STATE_DOC = """window.softmapsState:
  mode            "single" or "superpose"
  selectedSide    "source", "target" or null (the surface clicked)
  selectedPatch   last patch clicked (id on selectedSide) or null
  selectedVertex  vertex clicked, or null when selected through the API
  selectedPatches patches selected (one in single mode)
  shownSide       the other surface, where the soft map is drawn, or null
  direction       "forward" (source patch -> target) or "backward"
  distribution    single mode: the soft map of selectedPatch over shownSide's patches
                  (row of A normalised for forward, column normalised for backward)
  distributions   one such array per selected patch
  intensity       single mode: per-vertex value drawn on shownSide (distribution[label])
  scale           "probability" or "density" (probability per unit area)
  clicks          number of selections made so far"""


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


def _index_dtype(n: int) -> str:
    return "<u2" if n < 2 ** 16 else "<u4"


def _side_payload(mesh, patches, name: str) -> dict:
    V = np.asarray(mesh.V, dtype=np.float64)
    F = np.asarray(mesh.F, dtype=np.int64).reshape(-1, 3)
    labels = np.asarray(patches.labels, dtype=np.int64)
    N = int(patches.n_patches)
    # a point cloud (no triangles) has no boundary lines: its points carry the patch colours
    segs = boundary_segments(V, F, labels) if len(F) else np.zeros((0, 2, 3))
    if len(segs):
        # Lift the boundary lines slightly off the surface so that they are not hidden in it.
        Fb = F[boundary_faces(F, labels)]
        n = np.cross(V[Fb[:, 1]] - V[Fb[:, 0]], V[Fb[:, 2]] - V[Fb[:, 0]])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        # boundary_segments lists two-patch faces first, then three segments per three-patch face
        L = labels[Fb]
        ncut = ((L[:, 0] != L[:, 1]).astype(int) + (L[:, 1] != L[:, 2]) + (L[:, 2] != L[:, 0]))
        normals = np.concatenate([n[ncut == 2]] + [n[ncut == 3]] * 3)
        diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
        segs = segs + 0.004 * diag * normals[:, None, :]
    eye, up = view_frame(V)
    areas = np.asarray(patches.areas, dtype=np.float64)
    if areas.shape != (N,) or not np.all(areas > 0):
        areas = np.bincount(labels, weights=mesh.vertex_areas(), minlength=N)
    ldt = "<u1" if N <= 256 else ("<u2" if N < 2 ** 16 else "<u4")
    return dict(
        name=name, nv=int(len(V)), nf=int(len(F)), N=N,
        V=_b64(V, "<f4"), F=_b64(F, _index_dtype(len(V))), Fdtype=_index_dtype(len(V))[1:],
        labels=_b64(labels, ldt), ldtype=ldt[1:],
        centers=[int(c) for c in patches.centers],
        areas=[float(a) for a in areas],
        boundary=_b64(segs.reshape(-1, 3), "<f4"), nseg=int(len(segs)),
        eye=[float(x) for x in eye], up=[float(x) for x in up],
        camera=[float(x) for x in 2.5 * eye + 0.45 * up],
    )


def _plotly_js() -> str:
    try:
        from plotly.offline import get_plotlyjs
    except ImportError:  # pragma: no cover - plotly is in the viz extra
        raise ParameterError("the HTML viewer needs plotly: pip install 'softmaps[viz]'") from None
    return get_plotlyjs()


def view_html(sm: SoftMap, source: Mesh, target: Mesh, *, title: str | None = None,
              source_name: str | None = None, target_name: str | None = None) -> str:
    """The viewer page of soft map ``sm`` between meshes ``source`` and ``target``, as text.

    Parameters
    ----------
    sm : SoftMap
        Rows of ``sm.A`` are source patches.
    source, target : Mesh
        The meshes the map was computed on (checked: vertex/face counts and label lengths).
    title : str, optional
        Page title (default: "soft map SOURCE -> TARGET").
    source_name, target_name : str, optional
        Names shown over the two surfaces (default: the meshes' names).

    Returns
    -------
    str
        A self-contained HTML document (plotly.js embedded, no network access needed).

    Raises
    ------
    MapFileError
        The map does not belong to these meshes.
    ParameterError
        plotly is not installed.
    """
    source_name = source_name or getattr(source, "name", "source")
    target_name = target_name or getattr(target, "name", "target")
    check_map_matches(sm, source, target, source_name, target_name)
    A = np.asarray(sm.A, dtype=np.float64)
    title = title or f"soft map {source_name} \u2192 {target_name}"
    data = dict(
        title=title, N1=int(A.shape[0]), N2=int(A.shape[1]), A=_b64(A, "<f8"),
        lambda_=float(sm.lambda_), mode=str(sm.mode),
        sides=dict(source=_side_payload(source, sm.source_patches, source_name),
                   target=_side_payload(target, sm.target_patches, target_name)),
        palette=list(PALETTE), base=BASE, scale=[list(p) for p in DENSITY_SCALE],
    )
    payload = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    lam = f"{'lambda*' if sm.mode == 'auto' else 'lambda'} = {sm.lambda_:.4g}"
    if sm.mode == "scaled" and getattr(sm, "lambda_star", None):
        lam += f" ({sm.lambda_ / sm.lambda_star:.3g} x lambda*)"
    info = (f"{A.shape[0]} source patches ({sm.source_n_vertices} vertices) \u00d7 "
            f"{A.shape[1]} target patches ({sm.target_n_vertices} vertices); {lam}")
    page = TEMPLATE
    for key, value in (("@@TITLE@@", _html.escape(title)), ("@@INFO@@", _html.escape(info)),
                       ("@@APP@@", APP_JS), ("@@DATA@@", payload)):
        page = page.replace(key, value)
    # plotly.js goes in last so that no placeholder can be matched inside it.
    return page.replace("@@PLOTLYJS@@", _plotly_js())


def write_view_html(sm: SoftMap, source: Mesh, target: Mesh, path: str | os.PathLike,
                    **kwargs) -> Path:
    """Write :func:`view_html` to a file atomically.

    Parameters
    ----------
    sm : SoftMap
        The map.
    source, target : Mesh
        The meshes the map was computed on.
    path : str or os.PathLike
        Output file (its folder must exist).
    **kwargs
        ``title``, ``source_name``, ``target_name`` of :func:`view_html`.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    MapFileError
        The map does not belong to these meshes (nothing is written).
    OutputError
        ``path`` cannot be written.
    """
    path = check_writable(path)
    text = view_html(sm, source, target, **kwargs)
    with atomic_path(path, suffix=".html") as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path
