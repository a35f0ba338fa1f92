"""Judging soft maps against ground truth (paper §6.1, and measures that cannot be gamed).

Ground truth is a list of point pairs ``(x_m, y_m)``: source vertex, target vertex. Geodesic
quantities are in units of ``sqrt(area)`` (meshes are unit-area).

- :func:`validation_score`: Eq. (5), ``mean 0.5 (A_kl / max_j A_kj + A_kl / max_i A_il)``;
  the uniform map scores exactly 1, so it is reported beside sharpness and expected error.
- :func:`scaled_sharpness`: ``E_S`` scaled so a patch-to-patch permutation map scores 1.
- :func:`expected_geodesic_error`: expectation, over the forward soft map of x's patch, of the
  area-weighted mean geodesic distance from the target patch to y; optionally symmetry-aware.
- :func:`pointmap_to_softmap`: the counting conversion the paper applies to [KLF11].
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Sequence

import numpy as np

from ._legacy import KeyAccess
from .analysis import normalise_rows
from .errors import ParameterError
from .validate import check_int

if TYPE_CHECKING:
    from .mesh import Mesh
    from .patches import Patches

#: Error thresholds (units of sqrt(area)) of the cumulative curves of Kim et al. 2011.
THRESHOLDS = np.linspace(0.0, 0.25, 51)


# -- ground truth files ------------------------------------------------------------------------
def read_vts(path: str | os.PathLike, n_vertices: int | None = None) -> np.ndarray:
    """Read a ``.vts`` file (one 1-based vertex index per line) as 0-based indices.

    Parameters
    ----------
    path : str or os.PathLike
        The file (SHREC / TOSCA / FAUST ground-truth convention).
    n_vertices : int, optional
        Vertex count of the mesh the file belongs to; indices above it are refused.

    Returns
    -------
    (m,) int64
        0-based vertex ids.

    Raises
    ------
    ParameterError
        Missing file, empty file, non-integer lines, or an index outside ``[1, n_vertices]``.
    """
    if n_vertices is not None:
        n_vertices = check_int("n_vertices", n_vertices, 1)
    try:
        with open(path) as fh:
            tokens = fh.read().split()
    except OSError as exc:
        raise ParameterError(f"cannot read ground-truth file {path}: {exc.strerror or exc}") from None
    try:
        idx = np.array([int(t) for t in tokens], dtype=np.int64)
    except ValueError:
        raise ParameterError(f"{path}: ground-truth lines must be integers") from None
    if len(idx) == 0:
        raise ParameterError(f"{path}: ground-truth file is empty")
    if idx.min() < 1 or (n_vertices is not None and idx.max() > n_vertices):
        raise ParameterError(
            f"{path}: vertex index out of range 1..{n_vertices if n_vertices else 'n'} "
            f"(found {idx.min()}..{idx.max()}); is it the ground truth of this mesh?")
    return idx - 1


def read_map(path: str | os.PathLike, n_source: int, n_target: int) -> np.ndarray:
    """Read a point-to-point map file: line k holds the 0-based target vertex of source vertex k.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    n_source, n_target : int
        Vertex counts of the source and target meshes.

    Returns
    -------
    (n_source,) int64
        Target vertex of every source vertex.

    Raises
    ------
    ParameterError
        Unreadable file, a line count other than ``n_source``, or a target out of range.
    """
    n_source = check_int("n_source", n_source, 1)
    n_target = check_int("n_target", n_target, 1)
    try:
        idx = np.loadtxt(path, dtype=np.int64, ndmin=1)
    except (OSError, ValueError) as exc:
        raise ParameterError(f"cannot read point map {path}: {exc}") from None
    if len(idx) != n_source:
        raise ParameterError(f"{path}: {len(idx)} lines, expected one per source vertex ({n_source})")
    if idx.min() < 0 or idx.max() >= n_target:
        raise ParameterError(f"{path}: target vertex out of range 0..{n_target - 1}")
    return idx


def gt_pairs(source_idx: np.ndarray, target_idx: np.ndarray) -> np.ndarray:
    """Pair up two aligned index lists (e.g. two :func:`read_vts` results).

    Parameters
    ----------
    source_idx, target_idx : (m,) int64
        Entry ``i`` of both lists is one ground-truth correspondence.

    Returns
    -------
    (m, 2) int64
        Rows ``(source vertex, target vertex)``.

    Raises
    ------
    ParameterError
        The lists are not 1-d or differ in length.
    """
    source_idx, target_idx = np.asarray(source_idx), np.asarray(target_idx)
    if source_idx.shape != target_idx.shape or source_idx.ndim != 1:
        raise ParameterError(
            f"ground-truth lists differ in length ({len(source_idx)} vs {len(target_idx)})")
    return np.stack([source_idx, target_idx], axis=1)


def to_mesh_indices(pairs: np.ndarray, source_mesh: Mesh, target_mesh: Mesh) -> np.ndarray:
    """Map file vertex ids to the ids of validated meshes (validation may drop vertices).

    Parameters
    ----------
    pairs : (m, 2) int64
        Ground-truth pairs in the vertex numbering of the files.
    source_mesh, target_mesh : Mesh
        The validated meshes (their ``original_index`` relates the two numberings).

    Returns
    -------
    (m', 2) int64
        The pairs whose both vertices were kept, in the meshes' numbering; a
        :class:`UserWarning` says how many were dropped.
    """
    out = []
    for col, mesh in ((0, source_mesh), (1, target_mesh)):
        inv = np.full(int(mesh.original_index.max()) + 1, -1, dtype=np.int64)
        inv[mesh.original_index] = np.arange(mesh.n_vertices)
        ids = pairs[:, col]
        mapped = np.where(ids < len(inv), inv[np.minimum(ids, len(inv) - 1)], -1)
        out.append(mapped)
    res = np.stack(out, axis=1)
    keep = (res >= 0).all(axis=1)
    if not keep.all():
        warnings.warn(f"{int((~keep).sum())} ground-truth pairs refer to removed vertices",
                      stacklevel=2)
    return res[keep]


def _check_pairs(pairs, n1: int, n2: int) -> np.ndarray:
    pairs = np.asarray(pairs, dtype=np.int64)
    if pairs.ndim != 2 or pairs.shape[1] != 2 or len(pairs) == 0:
        raise ParameterError("ground truth must be a non-empty (m, 2) array of vertex pairs")
    if pairs.min() < 0 or pairs[:, 0].max() >= n1 or pairs[:, 1].max() >= n2:
        raise ParameterError(f"ground-truth vertex out of range (meshes have {n1} and {n2} vertices)")
    return pairs


# -- scores on A alone -------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ValidationScores(KeyAccess):
    """Eq. (5) over several ground-truth maps (:func:`validation_scores`).

    Attributes
    ----------
    E_av : float
        Mean of the scores.
    E_max : float
        Largest score.
    scores : tuple of float
        One score per ground-truth map, in the order given.

    Notes
    -----
    ``scores["E_av"]`` (the former dict access) still works for one release and emits a
    :class:`DeprecationWarning`; use the attributes.
    """

    E_av: float
    E_max: float
    scores: tuple[float, ...]


def validation_score(A: np.ndarray, source_labels: np.ndarray, target_labels: np.ndarray,
                     pairs: np.ndarray) -> float:
    """The validation score of Eq. (5) of the paper for one ground-truth map.

    With ``k`` the source patch of ``x_m`` and ``l`` the target patch of ``y_m``::

        E = mean_m 0.5 (A_kl / max_j A_kj + A_kl / max_i A_il)

    Parameters
    ----------
    A : (N1, N2) float64
        The soft map.
    source_labels : (n1,) int64
        Patch of every source vertex.
    target_labels : (n2,) int64
        Patch of every target vertex.
    pairs : (m, 2) int64
        Ground-truth pairs ``(x_m, y_m)``.

    Returns
    -------
    float
        In ``[0, 1]``, higher is better; the uniform map and any patch-to-patch permutation
        that follows the ground truth both score 1, so read it beside the sharpness.

    Raises
    ------
    ParameterError
        ``pairs`` is not a non-empty ``(m, 2)`` array of vertices in range.
    """
    A = np.asarray(A, dtype=np.float64)
    pairs = _check_pairs(pairs, len(source_labels), len(target_labels))
    k = source_labels[pairs[:, 0]]
    l = target_labels[pairs[:, 1]]
    row_max = A.max(axis=1)
    col_max = A.max(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = 0.5 * (A[k, l] / row_max[k] + A[k, l] / col_max[l])
    return float(np.nan_to_num(s).mean())


def validation_scores(A: np.ndarray, source_labels: np.ndarray, target_labels: np.ndarray,
                      pairs_list: Sequence[np.ndarray]) -> ValidationScores:
    """``E_av`` and ``E_max`` of Table 1: mean and max of Eq. (5) over ground-truth maps.

    Parameters
    ----------
    A : (N1, N2) float64
        The soft map.
    source_labels : (n1,) int64
        Patch of every source vertex.
    target_labels : (n2,) int64
        Patch of every target vertex.
    pairs_list : sequence of (m, 2) int64
        Ground-truth maps, e.g. the direct one and its left-right symmetric twin.

    Returns
    -------
    ValidationScores

    Raises
    ------
    ParameterError
        ``pairs_list`` is empty, or one of its maps is bad (see :func:`validation_score`).
    """
    scores = [validation_score(A, source_labels, target_labels, p) for p in pairs_list]
    if not scores:
        raise ParameterError("give at least one ground-truth map")
    return ValidationScores(E_av=float(np.mean(scores)), E_max=float(np.max(scores)),
                            scores=tuple(scores))


def scaled_sharpness(A: np.ndarray) -> float:
    """Scaled sharpness ``min(N1, N2) ||A||_F^2`` (Table 1's ``E_S``).

    Parameters
    ----------
    A : (N1, N2) float64
        A probability matrix.

    Returns
    -------
    float
        1 for a patch-to-patch permutation map, ``1 / max(N1, N2)`` for the uniform map.
    """
    A = np.asarray(A, dtype=np.float64)
    return float(min(A.shape) * (A**2).sum())


def sharpness_ratio(A: np.ndarray) -> float:
    """Sharpness relative to the uniform map, ``N1 N2 ||A||_F^2``.

    Parameters
    ----------
    A : (N1, N2) float64
        A probability matrix.

    Returns
    -------
    float
        1 for the uniform map, ``N`` for an ``N x N`` permutation map.
    """
    A = np.asarray(A, dtype=np.float64)
    return float(A.size * (A**2).sum())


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


# -- geodesic measures -------------------------------------------------------------------------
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
        from .patches import GeodesicSolver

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
    pairs = _check_pairs(pairs, len(source_labels), target_mesh.n_vertices)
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
    from .patches import GeodesicSolver

    pairs = _check_pairs(pairs, len(mapped), target_mesh.n_vertices)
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
