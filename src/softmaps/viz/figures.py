"""Static figures with matplotlib (Agg backend, no display needed).

- :func:`plot_panel`: Figure 1 of the paper: a few source patches in distinct colours and their
  forward soft maps superposed on the target, from fixed camera views.
- :func:`plot_lambda_sweep`: Figure 4, the two energies of program (4) against lambda.
- :func:`plot_singular_values`: Figure 7, singular values of a map (or collection) basis.
- :func:`plot_basis`: Figure 6, basis vectors (functions on patches) drawn on a surface.

Surfaces are drawn by :func:`softmaps.viz.render.draw_surface` (point clouds as points, by
:func:`softmaps.viz.render.draw_points`). The output format follows the
file suffix: ``.png``, ``.svg`` or ``.pdf``. Every file is written atomically.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .._io import atomic_path, check_writable
from ..errors import ParameterError
from ..validate import check_bool, check_int
from ._common import (BASE, PALETTE, boundary_faces, boundary_points, check_map_matches,
                      check_patches_arg, hex_to_rgb, spread_patches, superpose)
from .render import VIEWS, View, draw_surface

if TYPE_CHECKING:
    from ..mesh import Mesh
    from ..softmap import SoftMap

__all__ = ["FORMATS", "VIEWS", "check_figure_path", "draw_surface", "panel_colours",
           "plot_panel", "plot_lambda_sweep", "plot_singular_values", "plot_basis"]

#: Figure file suffixes and the matplotlib format of each.
FORMATS = {".png": "png", ".svg": "svg", ".pdf": "pdf"}
#: Smallest figure side in pixels.
MIN_PIXELS = 200


def _check_size(size, *, auto_height: bool = False) -> tuple[int, int | None]:
    """``(width, height)`` in pixels, each ``>= MIN_PIXELS``; a None height if allowed."""
    try:
        width, height = size
    except (TypeError, ValueError):
        raise ParameterError(f"size is (width, height) in pixels, got {size!r}") from None
    width = check_int("figure width", width, MIN_PIXELS)
    if height is None and auto_height:
        return width, None
    return width, check_int("figure height", height, MIN_PIXELS)


def _figure(width_px: int, height_px: int, dpi: int):
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:  # pragma: no cover - matplotlib is in the viz extra
        raise ParameterError("figures need matplotlib: pip install 'softmaps[viz]'") from None
    fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _check_output(path) -> tuple[Path, str]:
    path = Path(path)
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ParameterError(f"figure files end in {', '.join(FORMATS)}; got {path.name}")
    return check_writable(path), fmt


def check_figure_path(path: str | os.PathLike) -> Path:
    """Check that a figure can be written to ``path`` before any work is done.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.png``, ``.svg`` or ``.pdf`` file in an existing, writable folder.

    Returns
    -------
    Path

    Raises
    ------
    ParameterError
        Unknown suffix.
    OutputError
        The file cannot be written there.
    """
    return _check_output(path)[0]


def _boundary(V: np.ndarray, F: np.ndarray, labels: np.ndarray,
              edges: np.ndarray | None = None) -> np.ndarray:
    """Patch-boundary triangles ``(m,)`` of a mesh, or boundary points ``(n,)`` of a cloud
    (on ``edges``, by default its k-nearest-neighbour graph)."""
    if len(F):
        return boundary_faces(F, labels)
    if edges is None:
        from ..pointcloud import DEFAULT_GRAPH_NEIGHBORS, knn_edges

        edges = knn_edges(V, min(DEFAULT_GRAPH_NEIGHBORS, len(V) - 1))
    return boundary_points(edges, labels)


def _save(fig, path: Path, fmt: str) -> Path:
    with atomic_path(path, suffix=path.suffix) as tmp:
        fig.savefig(tmp, format=fmt, dpi=fig.dpi, facecolor="white")
    return path


def panel_colours(sm: SoftMap, source: Mesh, target: Mesh,
                  patches: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Vertex colours of the Figure-1 panel.

    Parameters
    ----------
    sm : SoftMap
        The map.
    source, target : Mesh
        Its meshes.
    patches : sequence of int
        Source patches shown, in palette order.

    Returns
    -------
    source_rgb : (n1, 3) float64
        The shown source patches in their palette colours, the rest grey.
    target_rgb : (n2, 3) float64
        Their forward soft maps superposed (:func:`softmaps.viz._common.superpose`).
    """
    labels1 = np.asarray(sm.source_patches.labels)
    labels2 = np.asarray(sm.target_patches.labels)
    src = np.tile(hex_to_rgb(BASE), (len(labels1), 1))
    for k, p in enumerate(patches):
        src[labels1 == p] = hex_to_rgb(PALETTE[k % len(PALETTE)])
    tgt = superpose(sm.forward[patches], labels2)
    return src, tgt


def plot_panel(sm: SoftMap, source: Mesh, target: Mesh, path: str | os.PathLike, *,
               patches: Sequence[int] | None = None, n_show: int = 4,
               views: Sequence[View] = ("front",), separate: bool = True,
               size: tuple[int, int | None] = (1200, None), dpi: int = 100,
               title: str | None = None, boundaries: bool = True) -> Path:
    """Figure-1 style panel of soft map ``sm``: source patches and their superposed soft maps.

    Parameters
    ----------
    sm : SoftMap
        Rows are source patches; the target shows the forward maps (rows of ``A``
        normalised), each in the colour of its source patch and scaled to its own maximum.
    source, target : Mesh
        The meshes the map was computed on (checked).
    path : str or os.PathLike
        ``.png``, ``.svg`` or ``.pdf``.
    patches : sequence of int, optional
        Source patches to show (default: ``n_show`` patches spread over the surface).
    n_show : int, default 4
        Number of patches chosen when ``patches`` is None.
    views : sequence, default ("front",)
        One row per view: "front", "back", "left", "right", "top" or (azimuth, elevation).
    separate : bool, default True
        Add a row with one small copy of the target per patch (as the paper does when maps
        overlap too much to superpose), drawn from the first view.
    size : (int, int or None), default (1200, None)
        Figure size in pixels (at ``dpi``), each side ``>= 200``; a height of None follows
        from the rows: ``width * (0.6 * len(views) + 0.3 * separate)`` plus a header for the
        legend.
    dpi : int, default 100
        Resolution; the pixel size stays ``size``.
    title : str, optional
        Title over the legend.
    boundaries : bool, default True
        Darken the triangles along patch boundaries (of a point cloud: its points with a
        graph neighbour in another patch).

    Returns
    -------
    Path
        ``path``, written atomically.

    Raises
    ------
    MapFileError
        ``sm`` does not belong to these meshes (nothing is written).
    ParameterError
        Bad suffix, patches, views, size or flags.
    OutputError
        ``path`` cannot be written.
    """
    from matplotlib.patches import Patch

    path, fmt = _check_output(path)
    check_map_matches(sm, source, target)
    N1, N2 = sm.A.shape
    separate = check_bool("separate", separate)
    boundaries = check_bool("boundaries", boundaries)
    dpi = check_int("dpi", dpi, 1)
    if patches is None:
        patches = spread_patches(np.asarray(source.V)[sm.source_patches.centers],
                                 check_int("n_show", n_show, 1))
    patches = check_patches_arg(patches, N1)
    views = list(views) or ["front"]
    src, tgt = panel_colours(sm, source, target, patches)
    width, height = _check_size(size, auto_height=True)
    ncol = 2 if len(patches) > 2 else len(patches)
    legend_px = 22 * int(np.ceil(len(patches) / ncol)) + 8
    title_px = 34 if title else 6
    big, small = 0.6 * width, (0.3 * width if separate else 0.0)
    head = title_px + legend_px + 26
    if height is None:
        height = int(round(big * len(views) + small + head))
    fig = _figure(width, height, dpi)
    top = 1 - head / height
    ratios = [big] * len(views) + ([small] if separate else [])
    gs = fig.add_gridspec(len(ratios), 1, left=0.01, right=0.99, bottom=0.01, top=top,
                          hspace=0.04, height_ratios=ratios)
    dark1, dark2 = (
        _boundary(np.asarray(m.V), np.asarray(m.F).reshape(-1, 3), np.asarray(pt.labels),
                  m.edges() if getattr(m, "is_point_cloud", False) else None)
        if boundaries else None
        for m, pt in ((source, sm.source_patches), (target, sm.target_patches)))
    names = (getattr(source, "name", "source"), getattr(target, "name", "target"))
    for r, view in enumerate(views):
        sub = gs[r].subgridspec(1, 2, wspace=0.02)
        for col, (mesh, rgb, dark) in enumerate(((source, src, dark1), (target, tgt, dark2))):
            ax = fig.add_subplot(sub[0, col])
            draw_surface(ax, mesh.V, mesh.F, rgb, view, dark_faces=dark)
            if r == 0:
                fig.text(0.255 if col == 0 else 0.745, top + 4 / height,
                         f"source: {names[0]} ({N1} patches)" if col == 0 else
                         f"target: {names[1]} ({N2} patches), superposed soft maps",
                         ha="center", va="bottom", fontsize=11.5)
    fwd = sm.forward
    if separate:
        sub = gs[len(views)].subgridspec(1, len(patches), wspace=0.02)
        for k, p in enumerate(patches):
            ax = fig.add_subplot(sub[0, k])
            draw_surface(ax, target.V, target.F,
                         superpose(fwd[p][None], sm.target_patches.labels, [k]), views[0],
                         dark_faces=dark2)
            ax.set_title(f"U{p} alone", fontsize=9.5, color=PALETTE[k % len(PALETTE)])
    # Legend: one swatch per shown source patch, with its most likely target patch.
    handles = [Patch(color=PALETTE[k % len(PALETTE)],
                     label=f"source patch U{p}: most likely V{int(np.argmax(fwd[p]))} "
                           f"(p = {fwd[p].max():.2f})")
               for k, p in enumerate(patches)]
    fig.legend(handles=handles, loc="upper center", ncol=ncol, frameon=False, fontsize=10,
               bbox_to_anchor=(0.5, 1 - title_px / height), borderaxespad=0.2)
    if title:
        fig.suptitle(title, fontsize=13, y=1 - 6 / height, va="top")
    return _save(fig, path, fmt)


def _as_1d(name: str, a, n: int | None = None) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64).ravel()
    if a.size == 0 or not np.all(np.isfinite(a)):
        raise ParameterError(f"{name} must be a non-empty array of finite numbers")
    if n is not None and a.size != n:
        raise ParameterError(f"{name} has {a.size} values, expected {n}")
    return a


def plot_lambda_sweep(lambdas: np.ndarray, E_phi: np.ndarray, E_cont: np.ndarray,
                      lambda_star: float | None, path: str | os.PathLike, *,
                      size: tuple[int, int] = (900, 560), dpi: int = 100,
                      title: str | None = None) -> Path:
    """Figure 4: descriptor energy ``E_phi`` and continuity ``E_cont`` against lambda.

    Parameters
    ----------
    lambdas, E_phi, E_cont : (k,) float64
        Continuity weights and the two terms of program (4) at the optimum for each.
    lambda_star : float or None
        The automatic weight (Appendix A), marked by a vertical line.
    path : str or os.PathLike
        ``.png``, ``.svg`` or ``.pdf``.
    size : (int, int), default (900, 560)
        Figure size in pixels, each side ``>= 200``.
    dpi : int, default 100
        Resolution.
    title : str, optional
        Axes title.

    Returns
    -------
    Path
        ``path``, written atomically.

    Raises
    ------
    ParameterError
        Arrays that are empty, not finite or of different lengths; bad suffix or size.
    OutputError
        ``path`` cannot be written.
    """
    path, fmt = _check_output(path)
    size = _check_size(size)
    dpi = check_int("dpi", dpi, 1)
    lam = _as_1d("lambdas", lambdas)
    e1 = _as_1d("E_phi", E_phi, lam.size)
    e2 = _as_1d("E_cont", E_cont, lam.size)
    order = np.argsort(lam)
    lam, e1, e2 = lam[order], e1[order], e2[order]
    fig = _figure(size[0], size[1], dpi)
    ax = fig.add_subplot(111)
    c1, c2 = "#1f77b4", "#d62728"
    ax.plot(lam, e1, "o-", color=c1, ms=4, lw=1.6, label=r"$E_\phi = \langle \Phi, A\rangle$")
    ax.set_xlabel(r"continuity weight $\lambda$")
    ax.set_ylabel(r"descriptor term $E_\phi$", color=c1)
    ax.tick_params(axis="y", colors=c1)
    ax2 = ax.twinx()
    ax2.plot(lam, e2, "s-", color=c2, ms=4, lw=1.6, label=r"$E_{cont}$ (max GEMD)")
    ax2.set_ylabel(r"continuity term $E_{cont}$", color=c2)
    ax2.tick_params(axis="y", colors=c2)
    if lam.min() > 0 and lam.max() / lam.min() > 20:
        ax.set_xscale("log")
    handles = ax.get_lines() + ax2.get_lines()
    if lambda_star is not None and np.isfinite(lambda_star):
        vl = ax.axvline(float(lambda_star), color="#444", ls="--", lw=1.2,
                        label=rf"$\lambda^* = {float(lambda_star):.4g}$")
        handles = handles + [vl]
    ax.legend(handles=handles, labels=[h.get_label() for h in handles], loc="best",
              fontsize=9.5, framealpha=0.9)
    ax.grid(alpha=0.25)
    ax.set_title(title or "energies of the soft map against the continuity weight")
    fig.tight_layout()
    return _save(fig, path, fmt)


def plot_singular_values(values: np.ndarray, path: str | os.PathLike, *,
                         n_show: int | None = None,
                         log: bool = True, size: tuple[int, int] = (800, 500), dpi: int = 100,
                         title: str | None = None) -> Path:
    """Figure 7: singular values (descending) of a soft map's basis.

    Parameters
    ----------
    values : (k,) float64
        Non-negative singular values, in any order (they are sorted).
    path : str or os.PathLike
        ``.png``, ``.svg`` or ``.pdf``.
    n_show : int, optional
        Show only the first ``n_show`` values (``>= 1``).
    log : bool, default True
        Logarithmic value axis (zeros are left out of it).
    size : (int, int), default (800, 500)
        Figure size in pixels, each side ``>= 200``.
    dpi : int, default 100
        Resolution.
    title : str, optional
        Axes title.

    Returns
    -------
    Path
        ``path``, written atomically.

    Raises
    ------
    ParameterError
        Values that are empty, not finite or negative; bad suffix, size or ``n_show``.
    OutputError
        ``path`` cannot be written.
    """
    path, fmt = _check_output(path)
    size = _check_size(size)
    dpi = check_int("dpi", dpi, 1)
    log = check_bool("log", log)
    s = _as_1d("singular values", values)
    if (s < 0).any():
        raise ParameterError("singular values must be >= 0")
    s = np.sort(s)[::-1]
    if n_show is not None:
        s = s[:check_int("n_show", n_show, 1)]
    fig = _figure(size[0], size[1], dpi)
    ax = fig.add_subplot(111)
    k = np.arange(1, s.size + 1)
    if log and (s > 0).any():
        keep = s > 0
        ax.semilogy(k[keep], s[keep], "o-", ms=4, lw=1.4, color="#1f77b4")
    else:
        ax.plot(k, s, "o-", ms=4, lw=1.4, color="#1f77b4")
    ax.set_xlabel("index")
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("singular value")
    ax.grid(alpha=0.25, which="both")
    ax.set_title(title or "singular values")
    fig.tight_layout()
    return _save(fig, path, fmt)


def plot_basis(V: np.ndarray, F: np.ndarray, labels: np.ndarray, basis: np.ndarray,
               path: str | os.PathLike, *, n_show: int = 8, values: np.ndarray | None = None,
               view: View = "front", ncols: int = 4, cmap: str = "RdBu_r",
               size: tuple[int, int] | None = None, dpi: int = 100,
               title: str | None = None) -> Path:
    """Figure 6: basis vectors (functions on patches) drawn on a surface.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int64
        Triangles; ``(0, 3)`` for a point cloud, drawn as points.
    labels : (n,) int64
        Patch of every vertex.
    basis : (N,) or (N, k) float64
        Column ``c`` is a function on the N patches (e.g. a left singular vector of ``A``).
    path : str or os.PathLike
        ``.png``, ``.svg`` or ``.pdf``.
    n_show : int, default 8
        Number of columns drawn (the first ones; at most ``k``).
    values : (k,) float64, optional
        Singular values, printed over each vector.
    view : str or (azimuth, elevation), default "front"
        See :func:`draw_surface`.
    ncols : int, default 4
        Vectors per row.
    cmap : str, default "RdBu_r"
        A diverging matplotlib colour map; each vector is scaled to +-(its largest |value|).
    size : (int, int), optional
        Figure size in pixels (default: from the grid of vectors).
    dpi : int, default 100
        Resolution.
    title : str, optional
        Figure title.

    Returns
    -------
    Path
        ``path``, written atomically.

    Raises
    ------
    ParameterError
        A basis that is not a finite 2-d array, labels that do not give a patch per vertex,
        an unknown colour map, or bad counts, size or suffix.
    OutputError
        ``path`` cannot be written.
    """
    import matplotlib

    path, fmt = _check_output(path)
    n_show = check_int("n_show", n_show, 1)
    ncols = check_int("ncols", ncols, 1)
    dpi = check_int("dpi", dpi, 1)
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    labels = np.asarray(labels, dtype=np.int64)
    B = np.asarray(basis, dtype=np.float64)
    if B.ndim == 1:
        B = B[:, None]
    if B.ndim != 2 or not np.all(np.isfinite(B)):
        raise ParameterError("basis must be a finite (N, k) array")
    if labels.shape != (len(V),) or labels.min() < 0 or labels.max() >= B.shape[0]:
        raise ParameterError(f"labels must give a patch in [0, {B.shape[0] - 1}] for each of "
                             f"the {len(V)} vertices")
    k = min(n_show, B.shape[1])
    ncols = min(ncols, k)
    nrows = int(np.ceil(k / ncols))
    if size is None:
        size = (260 * ncols, 330 * nrows + 110 + (30 if title else 0))
    size = _check_size(size)
    try:
        cm = matplotlib.colormaps[cmap]
    except KeyError:
        raise ParameterError(f"unknown colour map {cmap!r}") from None
    fig = _figure(size[0], size[1], dpi)
    bottom = 90 / size[1]
    top = 1 - ((40 if title else 0) + 24) / size[1]
    gs = fig.add_gridspec(nrows, ncols, left=0.01, right=0.99, bottom=bottom, top=top,
                          wspace=0.03, hspace=0.12)
    dark = _boundary(V, F, labels)
    for c in range(k):
        col = B[:, c]
        m = np.abs(col).max()
        t = 0.5 + 0.5 * (col / m if m > 0 else col)
        rgb = cm(t[labels])[:, :3]
        ax = fig.add_subplot(gs[c // ncols, c % ncols])
        draw_surface(ax, V, F, rgb, view, dark_faces=dark)
        label = f"basis {c + 1}"
        if values is not None and c < np.size(values):
            label += f"  (\u03c3 = {float(np.ravel(values)[c]):.3g})"
        ax.set_title(label, fontsize=10)
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    cax = fig.add_axes([0.3, 45 / size[1], 0.4, 14 / size[1]])
    fig.colorbar(ScalarMappable(norm=Normalize(-1, 1), cmap=cm), cax=cax,
                 orientation="horizontal", label="value / max |value|")
    if title:
        fig.suptitle(title, fontsize=13, y=1 - 8 / size[1], va="top")
    return _save(fig, path, fmt)
