"""Visualisation of soft maps: the interactive HTML viewer and static figures.

Needs the ``viz`` extra (plotly for the viewer, matplotlib for figures), imported on first use.

- :func:`write_view_html` / :func:`view_html`: one self-contained HTML page, both surfaces side
  by side; click a patch to see its forward or backward soft map.
- :func:`plot_panel`: Figure-1 style panel (source patches in distinct colours, their superposed
  soft maps on the target), PNG, SVG or PDF.
- :func:`plot_lambda_sweep` (Figure 4), :func:`plot_singular_values` (Figure 7),
  :func:`plot_basis` (Figure 6): from plain arrays.
- :func:`plot_score_boxes` (Figure 13), :func:`plot_basis_errors` (Figure 9(d)): the figures
  of a collection report.
"""
from __future__ import annotations

from ._common import (BASE, PALETTE, boundary_segments, check_map_matches, hex_to_rgb,
                      superpose)
from .html import view_html, write_view_html

# Loaded on first use: these modules import matplotlib.
_LAZY = {
    "plot_panel": "figures", "plot_lambda_sweep": "figures", "plot_singular_values": "figures",
    "plot_basis": "figures", "plot_score_boxes": "report", "plot_basis_errors": "report",
}

__all__ = ["BASE", "PALETTE", "boundary_segments", "check_map_matches", "hex_to_rgb",
           "superpose", "view_html", "write_view_html", *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
