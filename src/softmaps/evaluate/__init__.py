"""Judging soft maps against ground truth (paper §6.1, and measures that cannot be gamed).

Ground truth is a list of point pairs ``(x_m, y_m)``: source vertex, target vertex. Geodesic
quantities are in units of ``sqrt(area)`` (meshes are unit-area).

- :mod:`.groundtruth`: :func:`read_vts`, :func:`read_map`, :func:`gt_pairs`,
  :func:`to_mesh_indices`.
- :mod:`.scores`: :func:`validation_score` (Eq. (5); the uniform map scores exactly 1, so it is
  reported beside sharpness and expected error), :func:`validation_scores` (``E_av``,
  ``E_max``), :func:`scaled_sharpness` (``E_S``, 1 for a patch-to-patch permutation map),
  :func:`sharpness_ratio`.
- :mod:`.geodesic`: :func:`expected_geodesic_error`, :class:`PointDistances`,
  :func:`error_curve`.
- :mod:`.pointmaps`: :func:`pointmap_to_softmap` (the counting conversion the paper applies
  to [KLF11]), :func:`argmax_point_map`, :func:`expected_point_map`, :func:`point_map_errors`.
"""
from __future__ import annotations

from .geodesic import (THRESHOLDS, GeodesicReport, PointDistances, error_curve,
                       expected_geodesic_error)
from .groundtruth import check_pairs, gt_pairs, read_map, read_vts, to_mesh_indices
from .pointmaps import (argmax_point_map, expected_point_map, point_map_errors,
                        pointmap_to_softmap)
from .scores import (ValidationScores, scaled_sharpness, sharpness_ratio, validation_score,
                     validation_scores)

__all__ = ["THRESHOLDS", "GeodesicReport", "PointDistances", "ValidationScores",
           "argmax_point_map", "check_pairs", "error_curve", "expected_geodesic_error",
           "expected_point_map", "gt_pairs", "point_map_errors", "pointmap_to_softmap",
           "read_map", "read_vts", "scaled_sharpness", "sharpness_ratio", "to_mesh_indices",
           "validation_score", "validation_scores"]
