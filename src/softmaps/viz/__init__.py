"""Visualisation of soft maps: the interactive HTML viewer and static figures.

Needs the ``viz`` extra (plotly for the viewer, matplotlib for figures), imported on first use.

- :func:`write_view_html` / :func:`view_html`: one self-contained HTML page, both surfaces side
  by side; click a patch to see its forward or backward soft map.
- :func:`plot_panel`: Figure-1 style panel (source patches in distinct colours, their superposed
  soft maps on the target), PNG, SVG or PDF.
- :func:`plot_lambda_sweep` (Figure 4), :func:`plot_singular_values` (Figure 7),
  :func:`plot_basis` (Figure 6): from plain arrays.
"""
from __future__ import annotations

from ._common import check_map_matches, superpose
from .html import view_html, write_view_html

__all__ = ["check_map_matches", "superpose", "view_html", "write_view_html", "plot_panel",
           "plot_lambda_sweep", "plot_singular_values", "plot_basis"]


def __getattr__(name):  # figures import matplotlib; load it only when asked for
    if name in ("plot_panel", "plot_lambda_sweep", "plot_singular_values", "plot_basis"):
        from . import figures

        return getattr(figures, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
