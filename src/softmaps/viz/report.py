"""Figures of a collection report (matplotlib, Agg backend, written atomically).

- :func:`plot_score_boxes`: Figure 13 of the paper, box plots of the validation scores and of
  the scaled sharpness for the maps and for their projections onto collection bases.
- :func:`plot_basis_errors`: Figure 9(d), the relative error of every map projected onto the
  first k vectors of its source and target collection bases, as an image.

The output format follows the file suffix: ``.png``, ``.svg`` or ``.pdf``.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .figures import _check_output, _figure, _save

__all__ = ["plot_score_boxes", "plot_basis_errors"]

#: Resolution of the report's figures (dots per inch).
DPI = 110


def _boxplot(ax, data, labels) -> None:
    # An empty group (no ground truth for the projections) is drawn as nothing.
    data = [np.asarray(d, dtype=float) if len(d) else np.array([np.nan]) for d in data]
    ax.boxplot(data, positions=range(1, len(data) + 1))
    ax.set_xticks(range(1, len(data) + 1))
    ax.set_xticklabels(labels)


def plot_score_boxes(box: dict, path: str | os.PathLike, title: str = "") -> Path:
    """Figure 13: box plots of validation scores (a) and scaled sharpness (b).

    Parameters
    ----------
    box : dict
        ``{label: {"E_av": (m,) float, "E_s": (m,) float}}``, one group per kind of map
        (``"maps"``, ``"k=5"``, ...), in the order drawn. Panel (a) is drawn only when some
        group has validation scores ``E_av`` (they need ground truth).
    path : path-like
        Output file (``.png``, ``.svg`` or ``.pdf``).
    title : str
        Figure title.

    Returns
    -------
    Path
        ``path``; the figure is 1100 x 462 pixels with both panels, 605 x 462 with one.
    """
    path, fmt = _check_output(path)
    labels = list(box)
    has_v = any(len(b["E_av"]) for b in box.values())
    fig = _figure(int((10 if has_v else 5.5) * DPI), int(4.2 * DPI), DPI)
    axes = fig.subplots(1, 2 if has_v else 1, squeeze=False)[0]
    if has_v:
        ax = axes[0]
        _boxplot(ax, [box[lb]["E_av"] for lb in labels], labels)
        ax.set_title("(a) validation score E_av (Eq. 5)")
        ax.set_ylim(0, 1.02)
        ax.axhline(1.0, color="0.6", lw=0.8, ls=":")
    ax = axes[-1]
    _boxplot(ax, [box[lb]["E_s"] for lb in labels], labels)
    ax.set_title(("(b) " if has_v else "") + "scaled sharpness E_S (1 = permutation)")
    ax.set_ylim(bottom=0)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path, fmt)


def plot_basis_errors(names, errors: np.ndarray, k: int, path: str | os.PathLike,
                      vmax: float = 0.25) -> Path:
    """Figure 9(d): the projection-error matrix as an image.

    Parameters
    ----------
    names : sequence of str
        The ``n`` shapes, rows (sources) and columns (targets) of ``errors``.
    errors : (n, n) float
        Relative L2 projection errors; nan where there is no map (drawn blank).
    k : int
        Basis size the errors were computed with (for the title).
    path : path-like
        Output file (``.png``, ``.svg`` or ``.pdf``).
    vmax : float
        Top of the colour scale (the paper's: 25 %).

    Returns
    -------
    Path
        ``path``; the figure is ``(4.2 + 0.35 n) x (3 + 0.35 n)`` inches (at most
        13.2 x 12) at 110 dpi, the pixel sizes rounded down.
    """
    path, fmt = _check_output(path)
    n = len(names)
    size = min(12.0, 3.0 + 0.35 * n)
    fig = _figure(int((size + 1.2) * DPI), int(size * DPI), DPI)
    ax = fig.subplots()
    im = ax.imshow(np.ma.masked_invalid(errors), vmin=0.0, vmax=vmax, cmap="viridis")
    ax.set_xticks(range(n))
    ax.set_yticks(range(n))
    fs = 8 if n <= 20 else 6
    ax.set_xticklabels(names, rotation=90, fontsize=fs)
    ax.set_yticklabels(names, fontsize=fs)
    ax.set_xlabel("target")
    ax.set_ylabel("source")
    ax.set_title(f"relative L2 error of the projection on k = {k} collection-basis vectors\n"
                 "(k capped at each basis size)", fontsize=9)
    cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    cb.set_label(f"error (clipped at {100 * vmax:g} %)")
    fig.tight_layout()
    return _save(fig, path, fmt)
