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

import numpy as np

from .analysis import normalise_rows
from .errors import ParameterError

THRESHOLDS = np.linspace(0.0, 0.25, 51)


# -- ground truth files ------------------------------------------------------------------------
def read_vts(path: str | os.PathLike, n_vertices: int | None = None) -> np.ndarray:
    """Read a ``.vts`` file (one 1-based vertex index per line) as 0-based indices.

    Raises
    ------
    ParameterError
        Missing file, non-integer lines, or an index outside ``[1, n_vertices]``.
    """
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
    """Read a point-to-point map file: line k holds the 0-based target vertex of source vertex k."""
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
    """Pair up two aligned index lists into an ``(m, 2)`` array."""
    source_idx, target_idx = np.asarray(source_idx), np.asarray(target_idx)
    if source_idx.shape != target_idx.shape or source_idx.ndim != 1:
        raise ParameterError(
            f"ground-truth lists differ in length ({len(source_idx)} vs {len(target_idx)})")
    return np.stack([source_idx, target_idx], axis=1)


def to_mesh_indices(pairs: np.ndarray, source_mesh, target_mesh) -> np.ndarray:
    """Map file vertex ids to the ids of validated meshes (validation may drop vertices)."""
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
def validation_score(A: np.ndarray, source_labels: np.ndarray, target_labels: np.ndarray,
                     pairs: np.ndarray) -> float:
    """Eq. (5) of the paper for one ground-truth map, in ``[0, 1]``."""
    A = np.asarray(A, dtype=np.float64)
    pairs = _check_pairs(pairs, len(source_labels), len(target_labels))
    k = source_labels[pairs[:, 0]]
    l = target_labels[pairs[:, 1]]
    row_max = A.max(axis=1)
    col_max = A.max(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = 0.5 * (A[k, l] / row_max[k] + A[k, l] / col_max[l])
    return float(np.nan_to_num(s).mean())


def validation_scores(A, source_labels, target_labels, pairs_list) -> dict:
    """``E_av`` and ``E_max``: mean and max of Eq. (5) over several ground-truth maps."""
    scores = [validation_score(A, source_labels, target_labels, p) for p in pairs_list]
    return dict(E_av=float(np.mean(scores)), E_max=float(np.max(scores)), scores=scores)


def scaled_sharpness(A: np.ndarray) -> float:
    """``min(N1, N2) ||A||_F^2``: 1 for a patch-to-patch permutation map (Table 1's E_S)."""
    A = np.asarray(A, dtype=np.float64)
    return float(min(A.shape) * (A**2).sum())


def sharpness_ratio(A: np.ndarray) -> float:
    """``N1 N2 ||A||_F^2``: sharpness relative to the uniform map (1 = uniform)."""
    A = np.asarray(A, dtype=np.float64)
    return float(A.size * (A**2).sum())


def pointmap_to_softmap(source_labels: np.ndarray, target_labels: np.ndarray,
                        forward: np.ndarray | None = None,
                        backward: np.ndarray | None = None) -> np.ndarray:
    """Soft map of a point-to-point map by counting (the paper's conversion of [KLF11]).

    ``forward[v]`` is the target vertex of source vertex v, ``backward[w]`` the source vertex of
    target vertex w; counts of (source patch, target patch) pairs from both are added and
    normalised to sum 1.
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

    Attributes
    ----------
    points : (p,) unique target vertex ids
    patch_mean : (p, N2) area-weighted mean distance from each patch's vertices to each point
    center : (p, N2) distance from each patch centre to each point
    """

    def __init__(self, mesh, patches, points: np.ndarray, extra: np.ndarray | None = None) -> None:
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
    curve : (51,) float64
        Fraction of pairs whose expected error is below each of ``THRESHOLDS``.
    mass_within : dict
        Mean probability mass on target patches whose centre lies within r of y, r = 0.05, 0.1.
    """

    error: float
    uniform_error: float
    ratio: float
    per_pair: np.ndarray
    curve: np.ndarray
    mass_within: dict = field(default_factory=dict)


def expected_geodesic_error(A: np.ndarray, source_labels: np.ndarray, target_mesh, target_patches,
                            pairs: np.ndarray, symmetric_targets: np.ndarray | None = None,
                            distances: PointDistances | None = None) -> GeodesicReport:
    """Expected geodesic error of the forward soft map against ground truth.

    For each pair ``(x, y)`` with ``k`` the patch of x, ``E_j~A[k,:] d(V_j, y)`` where
    ``d(V_j, y)`` is the area-weighted mean geodesic distance from V_j's vertices to y. With
    ``symmetric_targets`` (``y_sym`` aligned with ``pairs``), the distance is
    ``min(d(V_j, y), d(V_j, y_sym))``, so a map that follows either symmetric branch scores well.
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


def argmax_point_map(A: np.ndarray, source_labels: np.ndarray, target_centers: np.ndarray) -> np.ndarray:
    """Per source vertex, the centre vertex of the most probable target patch of its patch."""
    return np.asarray(target_centers)[np.argmax(A, axis=1)][source_labels]


def expected_point_map(A: np.ndarray, source_labels: np.ndarray,
                       target_center_distances: np.ndarray) -> np.ndarray:
    """Per source vertex, the target vertex minimising the expected squared geodesic distance
    to the centres of its forward distribution (a geodesic Frechet mean on the target).

    ``target_center_distances`` is ``(N2, n2)``, as :attr:`softmaps.preprocess.Shape.center_distances`.
    """
    cost = normalise_rows(A) @ (np.asarray(target_center_distances) ** 2)  # (N1, n2)
    return np.argmin(cost, axis=1)[source_labels]


def point_map_errors(mapped: np.ndarray, pairs: np.ndarray, target_mesh,
                     symmetric_targets: np.ndarray | None = None) -> np.ndarray:
    """Geodesic error ``d(map(x), y)`` (or the min with ``y_sym``) of a point map on each pair."""
    from .patches import GeodesicSolver

    pairs = np.asarray(pairs)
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
    """Fraction of errors at or below each threshold (Kim et al. 2011 curves)."""
    errors = np.asarray(errors)
    return (errors[None, :] <= np.asarray(thresholds)[:, None]).mean(axis=1)
