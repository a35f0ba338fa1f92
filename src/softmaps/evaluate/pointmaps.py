"""Point-to-point maps: from soft maps, to soft maps, and their geodesic errors.

- :func:`pointmap_to_softmap`: the counting conversion the paper applies to [KLF11].
- :func:`argmax_point_map`, :func:`expected_point_map`: point maps read off a soft map.
- :func:`point_map_errors`: geodesic error of a point map on ground-truth pairs.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..analysis import normalise_rows
from ..errors import ParameterError
from ..patches import GeodesicSolver
from .groundtruth import check_pairs

if TYPE_CHECKING:
    from ..mesh import Mesh

__all__ = ["pointmap_to_softmap", "argmax_point_map", "expected_point_map", "point_map_errors"]


def pointmap_to_softmap(source_labels: np.ndarray, target_labels: np.ndarray,
                        forward: np.ndarray | None = None,
                        backward: np.ndarray | None = None) -> np.ndarray:
    """Soft map of a point-to-point map by counting (the paper's conversion of [KLF11]).

    Counts of (source patch, target patch) pairs from both directions are added and
    normalised to sum 1.

    Parameters
    ----------
    source_labels : (n1,) int64
        Patch of every source vertex.
    target_labels : (n2,) int64
        Patch of every target vertex.
    forward : (n1,) int64, optional
        ``forward[v]``: the target vertex of source vertex ``v``.
    backward : (n2,) int64, optional
        ``backward[w]``: the source vertex of target vertex ``w``.

    Returns
    -------
    (N1, N2) float64
        Sums to 1; ``N1, N2`` are one more than the largest labels.

    Raises
    ------
    ParameterError
        Neither map is given, or one has the wrong length.
    """
    N1, N2 = int(source_labels.max()) + 1, int(target_labels.max()) + 1
    C = np.zeros((N1, N2))
    if forward is None and backward is None:
        raise ParameterError("give a forward or a backward point map")
    if forward is not None:
        forward = np.asarray(forward)
        if forward.shape != source_labels.shape:
            raise ParameterError("forward map needs one target vertex per source vertex")
        np.add.at(C, (source_labels, target_labels[forward]), 1.0)
    if backward is not None:
        backward = np.asarray(backward)
        if backward.shape != target_labels.shape:
            raise ParameterError("backward map needs one source vertex per target vertex")
        np.add.at(C, (source_labels[backward], target_labels), 1.0)
    return C / C.sum()


def argmax_point_map(A: np.ndarray, source_labels: np.ndarray,
                     target_centers: np.ndarray) -> np.ndarray:
    """A point map from a soft map: each source vertex goes to the centre of the most probable
    target patch of its patch.

    Parameters
    ----------
    A : (N1, N2) float64
        The soft map.
    source_labels : (n1,) int64
        Patch of every source vertex.
    target_centers : (N2,) int64
        Centre vertex of every target patch.

    Returns
    -------
    (n1,) int64
        Target vertex of every source vertex.
    """
    return np.asarray(target_centers)[np.argmax(A, axis=1)][source_labels]


def expected_point_map(A: np.ndarray, source_labels: np.ndarray,
                       target_center_distances: np.ndarray) -> np.ndarray:
    """A point map from a soft map through geodesic Frechet means on the target.

    Each source vertex goes to the target vertex minimising the expected squared geodesic
    distance to the patch centres under the forward distribution of its patch.

    Parameters
    ----------
    A : (N1, N2) float64
        The soft map.
    source_labels : (n1,) int64
        Patch of every source vertex.
    target_center_distances : (N2, n2) float64
        Distance from each target patch centre to every target vertex
        (:attr:`softmaps.preprocess.Shape.center_distances`).

    Returns
    -------
    (n1,) int64
        Target vertex of every source vertex.
    """
    cost = normalise_rows(A) @ (np.asarray(target_center_distances) ** 2)  # (N1, n2)
    return np.argmin(cost, axis=1)[source_labels]


def point_map_errors(mapped: np.ndarray, pairs: np.ndarray, target_mesh: Mesh,
                     symmetric_targets: np.ndarray | None = None) -> np.ndarray:
    """Geodesic error of a point map on each ground-truth pair.

    Parameters
    ----------
    mapped : (n1,) int64
        Target vertex of every source vertex.
    pairs : (m, 2) int64
        Ground-truth pairs ``(x, y)``.
    target_mesh : Mesh
        The target surface.
    symmetric_targets : (m,) int64, optional
        The symmetric twin of each ``y``; the error is then the smaller of the two distances.

    Returns
    -------
    (m,) float64
        ``d(mapped[x], y)`` in units of ``sqrt(area)``.

    Raises
    ------
    ParameterError
        Bad ``pairs``.
    """

    pairs = check_pairs(pairs, len(mapped), target_mesh.n_vertices)
    solver = GeodesicSolver(target_mesh)
    pred = np.asarray(mapped)[pairs[:, 0]]
    out = np.empty(len(pairs))
    targets = [pairs[:, 1]] if symmetric_targets is None else [pairs[:, 1], symmetric_targets]
    out[:] = np.inf
    for tg in targets:
        for p in np.unique(tg):
            sel = tg == p
            out[sel] = np.minimum(out[sel], solver.distance(int(p))[pred[sel]])
    return out
