"""Expected geodesic error of a soft map against ground truth, and error curves.

:func:`expected_geodesic_error` takes the expectation, over the forward soft map of ``x``'s
patch, of the area-weighted mean geodesic distance from each target patch to ``y``; optionally
symmetry-aware. Distances are in units of ``sqrt(area)`` (meshes are unit-area).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..analysis import normalise_rows
from ..errors import ParameterError
from ..patches import GeodesicSolver
from .groundtruth import check_pairs

if TYPE_CHECKING:
    from ..mesh import Mesh
    from ..patches import Patches

__all__ = ["THRESHOLDS", "PointDistances", "GeodesicReport", "expected_geodesic_error",
           "error_curve"]

#: Error thresholds (units of sqrt(area)) of the cumulative curves of Kim et al. 2011.
THRESHOLDS = np.linspace(0.0, 0.25, 51)


class PointDistances:
    """Geodesic distances from a set of target vertices, computed once per unique vertex.

    Parameters
    ----------
    mesh : Mesh
        The target surface.
    patches : Patches
        Its patches.
    points : (q,) int64
        Target vertices (repeats are computed once).
    extra : (e,) int64, optional
        Further vertices at which every distance field is sampled.

    Attributes
    ----------
    points : (p,) int64
        Sorted unique target vertex ids.
    patch_mean : (p, N2) float64
        Area-weighted mean distance from each patch's vertices to each point.
    center : (p, N2) float64
        Distance from each patch centre to each point.
    at_extra : (p, e) float64 or None
        Distance from each point to each ``extra`` vertex.
    """

    def __init__(self, mesh: Mesh, patches: Patches, points: np.ndarray,
                 extra: np.ndarray | None = None) -> None:
        self.points = np.unique(points)
        solver = GeodesicSolver(mesh)
        w = mesh.vertex_areas()
        N = patches.n_patches
        pool = np.zeros((N, mesh.n_vertices))
        pool[patches.labels, np.arange(mesh.n_vertices)] = w
        pool /= pool.sum(axis=1, keepdims=True)
        self.patch_mean = np.empty((len(self.points), N))
        self.center = np.empty((len(self.points), N))
        self._extra = None if extra is None else np.asarray(extra)
        self.at_extra = None if extra is None else np.empty((len(self.points), len(extra)))
        for r, p in enumerate(self.points):
            d = solver.distance(int(p))
            self.patch_mean[r] = pool @ d
            self.center[r] = d[patches.centers]
            if self._extra is not None:
                self.at_extra[r] = d[self._extra]

    def rows(self, vertices: np.ndarray) -> np.ndarray:
        """Row of each vertex in the distance tables.

        Parameters
        ----------
        vertices : (q,) int64
            Vertices among :attr:`points`.

        Returns
        -------
        (q,) int64
        """
        return np.searchsorted(self.points, vertices)


@dataclass(frozen=True, eq=False)
class GeodesicReport:
    """Expected geodesic error of a soft map and its uniform baseline.

    Attributes
    ----------
    error : float
        Mean over ground-truth pairs of the expected distance (units of sqrt(area)).
    uniform_error : float
        The same for the uniform map.
    ratio : float
        ``error / uniform_error`` (below 1 is better than knowing nothing).
    per_pair : (m,) float64
        Expected error of each ground-truth pair.
    curve : (51,) float64
        Fraction of pairs whose expected error is at most each of ``THRESHOLDS``.
    mass_within : dict of float to float
        Mean probability mass on target patches whose centre lies within ``r`` of ``y``, for
        ``r`` = 0.05 and 0.1.
    """

    error: float
    uniform_error: float
    ratio: float
    per_pair: np.ndarray
    curve: np.ndarray
    mass_within: dict = field(default_factory=dict)


def expected_geodesic_error(A: np.ndarray, source_labels: np.ndarray, target_mesh: Mesh,
                            target_patches: Patches,
                            pairs: np.ndarray, symmetric_targets: np.ndarray | None = None,
                            distances: PointDistances | None = None) -> GeodesicReport:
    """Expected geodesic error of the forward soft map against ground truth.

    For each pair ``(x, y)`` with ``k`` the patch of x, ``E_j~A[k,:] d(V_j, y)`` where
    ``d(V_j, y)`` is the area-weighted mean geodesic distance from V_j's vertices to y. With
    ``symmetric_targets`` (``y_sym`` aligned with ``pairs``), the distance is
    ``min(d(V_j, y), d(V_j, y_sym))``, so a map that follows either symmetric branch scores well.

    Parameters
    ----------
    A : (N1, N2) float64
        The soft map; a row without mass is read as uniform.
    source_labels : (n1,) int64
        Patch of every source vertex.
    target_mesh : Mesh
        The target surface.
    target_patches : Patches
        Its patches.
    pairs : (m, 2) int64
        Ground-truth pairs ``(x, y)``.
    symmetric_targets : (m,) int64, optional
        The symmetric twin ``y_sym`` of each ``y``.
    distances : PointDistances, optional
        Precomputed distances from every ``y`` (and ``y_sym``) to reuse.

    Returns
    -------
    GeodesicReport
        Distances in units of ``sqrt(area)``; lower is better, and ``ratio`` compares with
        the uniform map.

    Raises
    ------
    ParameterError
        Bad ``pairs``, or ``symmetric_targets`` not aligned with them.
    """
    A = np.asarray(A, dtype=np.float64)
    pairs = check_pairs(pairs, len(source_labels), target_mesh.n_vertices)
    ys = pairs[:, 1]
    pts = ys if symmetric_targets is None else np.concatenate([ys, symmetric_targets])
    dist = distances or PointDistances(target_mesh, target_patches, pts)
    D = dist.patch_mean[dist.rows(ys)]
    Dc = dist.center[dist.rows(ys)]
    if symmetric_targets is not None:
        symmetric_targets = np.asarray(symmetric_targets)
        if symmetric_targets.shape != ys.shape:
            raise ParameterError("symmetric ground truth must be aligned with the pairs")
        D = np.minimum(D, dist.patch_mean[dist.rows(symmetric_targets)])
        Dc = np.minimum(Dc, dist.center[dist.rows(symmetric_targets)])
    # A row without mass (a counted point map can miss a patch) is read as uniform.
    F = normalise_rows(A)[source_labels[pairs[:, 0]]]
    per_pair = (F * D).sum(axis=1)
    uniform = D.mean(axis=1)
    err, uerr = float(per_pair.mean()), float(uniform.mean())
    within = {r: float((F * (Dc <= r)).sum(axis=1).mean()) for r in (0.05, 0.1)}
    curve = (per_pair[None, :] <= THRESHOLDS[:, None]).mean(axis=1)
    return GeodesicReport(error=err, uniform_error=uerr, ratio=err / uerr if uerr > 0 else np.nan,
                          per_pair=per_pair, curve=curve, mass_within=within)


def error_curve(errors: np.ndarray, thresholds: np.ndarray = THRESHOLDS) -> np.ndarray:
    """Fraction of errors at or below each threshold (the curves of Kim et al. 2011).

    Parameters
    ----------
    errors : (m,) float64
        E.g. :func:`point_map_errors` or ``GeodesicReport.per_pair``.
    thresholds : (t,) float64, default :data:`THRESHOLDS`

    Returns
    -------
    (t,) float64
        Non-decreasing in the threshold.
    """
    errors = np.asarray(errors)
    return (errors[None, :] <= np.asarray(thresholds)[:, None]).mean(axis=1)
