"""Refinement of a soft map from the map itself: new correspondence evidence, same program.

A soft map ``A`` says, for every source patch, where its neighbourhood goes. A good
correspondence also preserves distances: if ``U_k`` goes to ``V_l``, then ``U_i`` should go to
a ``V_j`` with ``d_2(V_j, V_l) ~ d_1(U_i, U_k)``. The *consistency distance* measures how far
sending ``U_i`` to ``V_j`` is from that, given where the map sends every other patch:

``G_ij = 1/2 sum_k a_k smin_{l ~ R_k} |d_1(i, k) - d_2(j, l)|
+ 1/2 sum_l b_l smin_{k ~ Q_l} |d_1(i, k) - d_2(j, l)|``,

with ``R`` the forward map (rows of ``A`` normalised), ``Q`` the backward map (columns
normalised), ``a`` and ``b`` the patch areas normalised to sum 1, ``d_1``, ``d_2``
shortest-path distances along the two patch graphs, and ``smin_{s ~ w} c_s = -tau log sum_s
w_s exp(-c_s / tau)`` a soft minimum over the patches the map sends ``U_k`` to (receives
``V_l`` from), weighted by the map. The soft minimum asks whether sending ``U_i`` to ``V_j``
agrees with *some* branch of the map: where the map splits ``U_k`` between a limb and its
mirror twin, ``V_j`` and its twin both find their agreeing branch, whatever the split, so the
left-right ambiguity left by the descriptors is not turned into a preference for the larger
branch (a plain average over the branches would be). ``tau`` is :data:`TAU_FACTOR` times the
mean patch-graph edge length.

A refinement round solves the same convex program (same graphs and garbage cost) with

``Phi' = Phi / mean(Phi) + w G / mean(G)``

(``w`` the refinement weight, times :data:`SPECTRAL_WEIGHT_FACTOR` in spectral rounds), always
combined with the *original* ``Phi`` so that rounds do not drift from the descriptors.
Two settings of the round differ from the map's. Its sharpness weight is at least
:data:`REFINE_BETA`: ``G`` is sharper than ``Phi`` and carries the small asymmetries of the two
patch layouts, and the sharpness term is what prefers an even mixture of two equally good
branches over either branch. Its lambda is :data:`REFINE_LAMBDA_FACTOR` times the map's
``lambda_scale`` times the round's own ``lambda*``: ``G`` is built from distances along the
surfaces and so already rewards continuous maps. The result is again a distribution per patch
from the program, never a point map.

The *spectral* method (``refine_method="spectral"``) draws its evidence from the whole
surface instead of the patch graphs. ZoomOut (:mod:`softmaps.fmap`) from a functional map
gives a vertex map ``t`` from the target to the source; it starts from the map's own
functional map or from the descriptor-preserving one (:func:`descriptor_point_maps`), whichever
point maps distort distances less (:func:`point_map_distortion`), and

``H_ij = 1/|V_j| sum_{y in V_j} m_y d_1(c_i, t(y))``

is how far from source patch centre ``c_i`` the image of target patch ``V_j`` lies (geodesic
distances on the source, ``m_y`` vertex areas). ZoomOut commits to one point map, and so to one
side of a left-right symmetric pair; to leave that choice where the unrefined map has it (with
the descriptors, which cannot tell the sides apart, and the continuity term), the distance is
taken modulo the source's own intrinsic symmetry ``s`` (:func:`softmaps.fmap.self_symmetry`):
with ``H'`` the same distance for the vertex map ``s o t``, each side measured from its own
best patch,

``G_ij = smin(H_ij - min_l H_il, H'_ij - min_l H'_il) ** p``, ``smin(x, y) = -tau log
(exp(-x / tau) / 2 + exp(-y / tau) / 2)``, ``p =`` :data:`SPECTRAL_POWER`.

Measuring each side from its best patch leaves no side ahead merely because the target's patch
layout happens to fit its image better (a farthest-point layout seldom treats the two sides of
a surface alike); a power below 1 makes the cost rise steeply away from the best patches, so
the round's map concentrates there, while keeping the order of the patches. Its rounds solve
with a sharpness weight of at least :data:`SPECTRAL_BETA` (the two sides tie in ``G``, and the
sharpness term is what prefers an even mixture of them over either side), weigh ``G`` by
:data:`SPECTRAL_WEIGHT_FACTOR` times the refinement weight, and solve at
:data:`SPECTRAL_LAMBDA_FACTOR` times the map's ``lambda_scale`` times the round's own
``lambda*``: ``G`` already rewards maps that are continuous along the whole surface. ZoomOut
assumes a near-isometry, and between surfaces far from one (a gorilla and a
human) its point maps mislead while staying self-consistent; so a spectral round first
measures how much its point maps distort the distances between patch centres
(:class:`SpectralDistances`) and is not solved above :data:`SPECTRAL_DISTORTION_LIMIT`: the
rounds stop there and the previous map is kept.

A partial map (:mod:`softmaps.partial`) starts with a consistency round, whatever the
method asked for: its unrefined map is too spread for a functional-map start. ``G`` is
computed on the joint map with the partial side's distances at its true size and the whole
side's patches weighted by the map's mass on them rather than by their areas (a removed
region, which receives little mass, does not weigh in); the round's ``Phi'`` keeps the
partial program's area scaling; it solves at ``beta >= PARTIAL_ROUND_BETA`` and
:data:`softmaps.partial.PARTIAL_LAMBDA_FACTOR` times the map's ``lambda_scale`` times its own
``lambda*``. Its later rounds are spectral rounds (with the spectral method) measured through
a point map from the partial side to the whole one, the direction in which every point has
an image (:func:`partial_spectral_start`): ZoomOut from the joint map's functional map from
the whole side to the partial one (the whole side's eigenfunctions, restricted to the
covered region, expand in the partial side's basis). ``H_ij`` is then how far, on the whole
side, the image of partial patch ``i`` lies from whole patch centre ``j``, measured from the
partial patch's best whole patch (a whole patch in the removed region is far from every
image and stays expensive), taken modulo the whole side's symmetry as above, to the power
``p`` (:func:`partial_spectral_cost`); the round solves with the spectral settings. Its
distortion check (:func:`partial_point_map_distortion`) weighs the whole side's centres by
the map's mass on them.

Each round is judged without ground truth by its *cycle error*: the expected patch-graph
distance between a source patch and where the forward map followed by the backward map brings
it back, area-weighted, averaged with the same quantity from the target side.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import shortest_path
from scipy.special import logsumexp

from ._threads import Beside, side_by_side
from .errors import SoftmapsError, SolverError
from .params import (DEFAULT_REFINE, DEFAULT_REFINE_METHOD, DEFAULT_REFINE_WEIGHT,
                     REFINE_METHODS)
from .patches import Patches
from .program import Program
from .validate import check_choice

if TYPE_CHECKING:
    from .preprocess import Shape

__all__ = ["REFINE_BETA", "REFINE_LAMBDA_FACTOR", "SPECTRAL_LAMBDA_FACTOR", "SPECTRAL_BETA",
           "PARTIAL_ROUND_BETA",
           "SPECTRAL_WEIGHT_FACTOR", "SPECTRAL_POWER",
           "SPECTRAL_DISTORTION_LIMIT", "SpectralDistances", "spectral_distances",
           "SpectralStart", "spectral_start", "spectral_cost", "PartialSpectralStart",
           "partial_spectral_start", "partial_spectral_cost", "partial_point_map_distortion",
           "point_map_distortion", "descriptor_point_maps", "spectral_inputs",
           "has_spectral_data",
           "round_settings", "RoundSettings", "TAU_FACTOR", "REFINE_METHODS", "DEFAULT_REFINE",
           "DEFAULT_REFINE_METHOD", "DEFAULT_REFINE_WEIGHT",
           "patch_graph_distances", "consistency_distances", "refined_phi", "cycle_error",
           "RefineRound", "refine_rounds", "round_method"]

#: Temperature of the soft minimum as a multiple of the mean patch-graph edge length: a
#: branch of the map with a tenth of the mass of the best one costs about ``2.3 tau`` more.
TAU_FACTOR = 0.5


#: Smallest sharpness weight of a refinement round (see the module notes).
REFINE_BETA = 1e-2
#: A refinement round solves at this times the map's ``lambda_scale`` times its own
#: ``lambda*`` (module notes).
REFINE_LAMBDA_FACTOR = 0.5
#: A spectral round solves at this times the map's ``lambda_scale`` times its own
#: ``lambda*`` (module notes).
SPECTRAL_LAMBDA_FACTOR = 0.15
#: Smallest sharpness weight of a spectral round (module notes).
SPECTRAL_BETA = 2e-3
#: Smallest sharpness weight of a partial map's (consistency) round (module notes).
PARTIAL_ROUND_BETA = 2e-3
#: A spectral round weighs its distance by this times the refinement weight (module notes).
SPECTRAL_WEIGHT_FACTOR = 1.5
#: Power of a spectral round's distance (module notes).
SPECTRAL_POWER = 0.6
#: A spectral round whose ZoomOut point map distorts the distances between patch centres by
#: more than this (relative, :class:`SpectralDistances`) is not solved: the surfaces are too
#: far from isometric for its evidence (module notes).
SPECTRAL_DISTORTION_LIMIT = 0.28


def patch_graph_distances(patches: Patches) -> np.ndarray:
    """Shortest-path distances between all patches along the patch graph.

    The patch graph is always available (also in compact shapes that carry no per-vertex
    geodesics), and its edge lengths are centre-to-centre geodesics, so paths follow the
    surface.

    Parameters
    ----------
    patches : Patches
        ``N`` patches with their adjacency graph.

    Returns
    -------
    (N, N) float64
        Symmetric, zero on the diagonal; finite for a connected graph.

    Raises
    ------
    SolverError
        The patch graph is not connected.
    """
    n = patches.n_patches
    e = np.asarray(patches.edges, dtype=np.int64).reshape(-1, 2)
    w = np.asarray(patches.lengths, dtype=np.float64)
    W = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    D = shortest_path(W, method="D", directed=False)
    if not np.all(np.isfinite(D)):
        raise SolverError("cannot refine: the patch graph is not connected")
    return D


def _normalised(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward ``R`` (rows of ``A`` normalised) and backward ``Q`` (columns normalised, as
    rows); a patch without mass sends nothing (its row of ``R`` or ``Q`` stays zero)."""
    rows = A.sum(axis=1, keepdims=True)
    cols = A.sum(axis=0, keepdims=True)
    R = np.divide(A, rows, out=np.zeros_like(A), where=rows > 0)
    Q = np.divide(A, cols, out=np.zeros_like(A), where=cols > 0).T
    return R, Q


def _soft_min(cost: np.ndarray, weights: np.ndarray, tau: float) -> np.ndarray:
    """``-tau log sum_s w_s exp(-cost[..., s] / tau)`` over the last axis."""
    return -tau * logsumexp(-cost / tau, axis=-1, b=weights)


def consistency_distances(A: np.ndarray, D1: np.ndarray, D2: np.ndarray, a: np.ndarray,
                          b: np.ndarray, tau: float) -> np.ndarray:
    """The consistency distance ``G`` of a soft map (module notes).

    Parameters
    ----------
    A : (N1, N2) float
        A soft map, non-negative.
    D1 : (N1, N1) float
        Distances between source patches.
    D2 : (N2, N2) float
        Distances between target patches.
    a : (N1,) float
        Source patch weights, summing to 1.
    b : (N2,) float
        Target patch weights, summing to 1.
    tau : float
        Temperature of the soft minimum, ``> 0``, in the units of the distances.

    Returns
    -------
    (N1, N2) float64
        ``G_ij = 1/2 (sum_k a_k smin_{l ~ R_k} |D1_ik - D2_jl|
        + sum_l b_l smin_{k ~ Q_l} |D1_ik - D2_jl|)``.
    """
    A = np.asarray(A, dtype=np.float64)
    R, Q = _normalised(A)
    G = np.zeros(A.shape)
    for k in range(A.shape[0]):
        # Entries below 1e-9 of the row's largest weigh less than exp(-20): left out.
        support = np.flatnonzero(R[k] > 1e-9 * R[k].max()) if R[k].max() > 0 else []
        if len(support):
            cost = np.abs(D1[:, k][:, None, None] - D2[None, :, support])
            G += a[k] * _soft_min(cost, R[k, support], tau)
    for l in range(A.shape[1]):
        support = np.flatnonzero(Q[l] > 1e-9 * Q[l].max()) if Q[l].max() > 0 else []
        if len(support):
            cost = np.abs(D1[:, support][:, None, :] - D2[:, l][None, :, None])
            G += b[l] * _soft_min(cost, Q[l, support], tau)
    return 0.5 * G


class RoundSettings(NamedTuple):
    """How a refinement round of one method solves (module notes).

    Attributes
    ----------
    min_beta : float
        The round solves at ``beta >= min_beta``.
    lambda_factor : float
        ... and at ``lambda_factor`` times the map's ``lambda_scale`` times its own
        ``lambda*``.
    weight_factor : float
        Its distance enters ``Phi'`` with ``weight_factor`` times the refinement weight.
    """

    min_beta: float
    lambda_factor: float
    weight_factor: float


def round_method(method: str, partial: bool, r: int = 1) -> str:
    """The method of refinement round ``r`` (from 1): ``method``, except that a partial map's
    first round is a consistency round (module notes).

    Parameters
    ----------
    method : str
        One of :data:`REFINE_METHODS`.
    partial : bool
        The map is a partial one.
    r : int
        The round.

    Returns
    -------
    str
    """
    return "consistency" if partial and r == 1 else method


def round_settings(method: str, partial: bool = False) -> RoundSettings:
    """The settings of a refinement round of ``method`` (module notes).

    Parameters
    ----------
    method : str
        One of :data:`REFINE_METHODS`.
    partial : bool
        A partial map's round: a consistency round solves at :data:`PARTIAL_ROUND_BETA`,
        :data:`softmaps.partial.PARTIAL_LAMBDA_FACTOR` and weight factor 1; a spectral round
        as a whole map's.

    Returns
    -------
    RoundSettings
    """
    check_choice("refine_method", method, REFINE_METHODS)
    if method == "spectral":
        return RoundSettings(SPECTRAL_BETA, SPECTRAL_LAMBDA_FACTOR, SPECTRAL_WEIGHT_FACTOR)
    if partial:
        from .partial import PARTIAL_LAMBDA_FACTOR

        return RoundSettings(PARTIAL_ROUND_BETA, PARTIAL_LAMBDA_FACTOR, 1.0)
    return RoundSettings(REFINE_BETA, REFINE_LAMBDA_FACTOR, 1.0)


def has_spectral_data(shape) -> bool:
    """Whether a shape carries what the spectral method needs: eigenvectors (at least 2) and
    the geodesic distances from its patch centres (a compact shape of a collection does not).

    Parameters
    ----------
    shape : Shape

    Returns
    -------
    bool
    """
    return (np.shape(shape.center_distances) == (shape.patches.n_patches,
                                                 shape.mesh.n_vertices)
            and np.ndim(shape.spectrum.evecs) == 2 and shape.spectrum.evecs.shape[1] >= 2)


def _check_spectral(source, target) -> int:
    """The basis size of the spectral refinement's first functional map; ParameterError when
    a shape lacks what it needs."""
    from .errors import ParameterError
    from .fmap import K_START

    if not (has_spectral_data(source) and has_spectral_data(target)):
        raise ParameterError("the spectral refinement needs shapes made by preprocess() (with "
                             "their eigenvectors and centre distances)")
    return min(K_START, source.spectrum.evecs.shape[1], target.spectrum.evecs.shape[1])


class SpectralDistances(NamedTuple):
    """The result of :func:`spectral_distances`.

    Attributes
    ----------
    G : (N1, N2) float64
        The distance (module notes).
    distortion : float
        :func:`point_map_distortion` of the chosen point maps.
    start : str
        Where the chosen point maps started: ``"soft map"`` or ``"descriptors"``.
    distortions : dict
        The distortion of every start tried, by name.
    """

    G: np.ndarray
    distortion: float
    start: str
    distortions: dict


def point_map_distortion(source, target, backward: np.ndarray, forward: np.ndarray) -> float:
    """How much a pair of vertex maps distorts the distances between patch centres.

    ``mean_ij |d_1(c_i, t(c'_j)) - d_2(c'_j, f(c_i))| / mean_ij d_1(c_i, t(c'_j))`` over
    source patch centres ``c_i`` and target patch centres ``c'_j``, with ``t`` the map from
    the target to the source and ``f`` the map the other way: 0 when they are inverse
    isometries, large when the two surfaces are far from isometric (then spectral evidence
    misleads) or when the maps are poor.

    Parameters
    ----------
    source, target : Shape
        Surfaces with their centre distances.
    backward : (n2,) int
        ``t``, a source vertex for every target vertex.
    forward : (n1,) int
        ``f``, a target vertex for every source vertex.

    Returns
    -------
    float
    """
    from .fmap import centre_distortion

    return centre_distortion(source.center_distances, target.center_distances,
                             np.asarray(backward)[np.asarray(target.patches.centers)],
                             np.asarray(forward)[np.asarray(source.patches.centers)])


def descriptor_point_maps(source, target,
                          n_threads: int | None = 1) -> tuple[np.ndarray, np.ndarray]:
    """ZoomOut from the descriptor-preserving functional maps, both directions.

    Parameters
    ----------
    source, target : Shape
        Preprocessed surfaces carrying the same descriptor.
    n_threads : int or None
        Threads for the two directions, which are independent (the same maps with any
        count; None: the machine's cores).

    Returns
    -------
    backward : (n2,) int64
        A source vertex for every target vertex.
    forward : (n1,) int64
        A target vertex for every source vertex.
    """
    from .fmap import descriptor_fmaps, zoomout

    s, t = source, target
    C, Cr = descriptor_fmaps(s.spectrum, s.descriptor, t.spectrum, t.descriptor,
                             meshes=(s.mesh, t.mesh), n_threads=n_threads)
    backward, forward = side_by_side([lambda: zoomout(C, s.spectrum, t.spectrum).backward,
                                      lambda: zoomout(Cr, t.spectrum, s.spectrum).backward],
                                     n_threads)
    return backward, forward


def spectral_inputs(source, target) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """What the spectral rounds of a whole map take from its two shapes alone.

    :func:`descriptor_point_maps` of the pair and the source's
    :func:`~softmaps.fmap.self_symmetry`, one after the other on one BLAS thread (as
    :func:`refine_rounds` computes them), for a caller that computes them elsewhere, beside
    the map's first solves (:mod:`softmaps.helper`) and hands them to ``refine_rounds``.

    Parameters
    ----------
    source, target : Shape
        Preprocessed surfaces carrying the same descriptor, the source with its centre
        distances.

    Returns
    -------
    descriptor_maps : ((n2,) int64, (n1,) int64)
        ``descriptor_point_maps(source, target)``.
    symmetry : (n1,) int64 or SoftmapsError
        The source's self-symmetry, or the error finding it raised (raised by the rounds
        only if a round asks for the symmetry, as when they find it themselves).
    """
    from .fmap import self_symmetry
    from .solvers.admm.blas import blas_threads

    with blas_threads(1):
        maps = descriptor_point_maps(source, target, 1)
        try:
            symmetry = self_symmetry(source.spectrum, source.descriptor,
                                     source.patches.centers, source.center_distances)
        except SoftmapsError as exc:
            symmetry = exc
    return maps, symmetry


class SpectralStart(NamedTuple):
    """The result of :func:`spectral_start`.

    Attributes
    ----------
    backward : (n2,) int64
        The chosen point map, source vertex of every target vertex.
    distortion : float
        :func:`point_map_distortion` of the chosen point maps.
    start : str
        Where they started: ``"soft map"`` or ``"descriptors"``.
    distortions : dict
        The distortion of every start tried, by name.
    """

    backward: np.ndarray
    distortion: float
    start: str
    distortions: dict


def spectral_start(A: np.ndarray, source, target, descriptor_maps: tuple | None = None,
                   n_threads: int | None = 1) -> SpectralStart:
    """The point maps a spectral round measures its distance with (module notes).

    ZoomOut from the soft map's functional maps (both directions) and, when given, from the
    descriptors' point maps; the start whose maps distort the patch-centre distances least.

    Parameters
    ----------
    A : (N1, N2) float
        A soft map, non-negative.
    source, target : Shape
        The preprocessed surfaces (eigenvectors, patches and, for the source, the geodesic
        distances from its patch centres).
    descriptor_maps : (backward, forward) or None
        :func:`descriptor_point_maps` of the pair, a second start; None: the soft map's
        functional maps only.
    n_threads : int or None
        Threads for the two ZoomOuts, which are independent (the same maps with any count;
        None: the machine's cores).

    Returns
    -------
    SpectralStart

    Raises
    ------
    ParameterError
        A shape without its eigenvectors or centre distances (a compact shape of a
        collection).
    """
    from .fmap import fmap_from_soft_map, zoomout

    k = _check_spectral(source, target)
    C = fmap_from_soft_map(A, (source.spectrum, source.patches),
                           (target.spectrum, target.patches), k)
    Cr = fmap_from_soft_map(A.T, (target.spectrum, target.patches),
                            (source.spectrum, source.patches), k)
    starts = {"soft map": tuple(side_by_side(
        [lambda: zoomout(C, source.spectrum, target.spectrum).backward,
         lambda: zoomout(Cr, target.spectrum, source.spectrum).backward], n_threads))}
    if descriptor_maps is not None:
        starts["descriptors"] = descriptor_maps
    distortions = {name: point_map_distortion(source, target, *maps)
                   for name, maps in starts.items()}
    start = min(distortions, key=distortions.get)     # ties keep the soft map's
    return SpectralStart(starts[start][0], distortions[start], start, distortions)


def _image_distances(point_map: np.ndarray, near, far, symmetry: np.ndarray | None,
                     tau: float, best_axis: int) -> np.ndarray:
    """``(N_far, N_near)``: how far from each far-side patch centre the image of each
    near-side patch lies under ``point_map`` (near vertices to far vertices), each entry
    measured from the best patch along ``best_axis``, taken modulo the far side's
    ``symmetry`` by a soft minimum, to the power :data:`SPECTRAL_POWER` (module notes)."""
    from .transfer import patch_means

    D = np.asarray(far.center_distances)
    labels, mass = near.patches.labels, near.spectrum.mass

    def from_best(t: np.ndarray) -> np.ndarray:
        # area-weighted mean over each near patch of the distance to its image
        H = patch_means(D[:, t].T, labels, mass).T
        return H - H.min(axis=best_axis, keepdims=True)

    H = from_best(point_map)
    if symmetry is not None:
        H2 = from_best(np.asarray(symmetry)[point_map])
        H = -tau * np.logaddexp(-H / tau, -H2 / tau) + tau * np.log(2.0)
    return np.maximum(H, 0.0) ** SPECTRAL_POWER


def spectral_cost(backward: np.ndarray, source, target, symmetry: np.ndarray | None,
                  tau: float) -> np.ndarray:
    """The spectral distance ``G`` measured through a point map (module notes).

    Parameters
    ----------
    backward : (n2,) int
        Source vertex of every target vertex (:attr:`SpectralStart.backward`).
    source, target : Shape
        The preprocessed surfaces.
    symmetry : (n1,) int or None
        A self-map of the source (:func:`softmaps.fmap.self_symmetry`); None: ``G = H``.
    tau : float
        Temperature of the soft minimum, ``> 0``.

    Returns
    -------
    (N1, N2) float64
        Non-negative.

    Raises
    ------
    ParameterError
        A shape without its eigenvectors or centre distances.
    """
    _check_spectral(source, target)
    # each source patch measured from the target patch whose image is nearest it
    return _image_distances(backward, target, source, symmetry, tau, best_axis=1)


class PartialSpectralStart(NamedTuple):
    """The result of :func:`partial_spectral_start`.

    Attributes
    ----------
    point_map : (n_part,) int64
        A vertex of the whole side for every vertex of the partial side.
    distortion : float
        :func:`partial_point_map_distortion` of the point maps.
    """

    point_map: np.ndarray
    distortion: float


def _part_whole(source, target, partial: str):
    return (source, target) if partial == "source" else (target, source)


def partial_point_map_distortion(part, whole, forward: np.ndarray, backward: np.ndarray,
                                 area: float, part_weights: np.ndarray,
                                 whole_weights: np.ndarray) -> float:
    """How much a pair of vertex maps between a partial and a whole surface distorts the
    distances between patch centres, where the partial side covers the whole one.

    ``sum_ij a_i b_j |sqrt(area) d_p(c_i, g(c'_j)) - d_w(c'_j, f(c_i))| / sum_ij a_i b_j
    sqrt(area) d_p(c_i, g(c'_j))`` over the partial side's centres ``c_i`` (weights ``a``,
    its patch areas) and the whole side's ``c'_j`` (weights ``b``, the map's mass on them, so
    that a removed region, which the map leaves empty, does not count), with ``f`` the map
    from the partial side to the whole one and ``g`` the other way: 0 for inverse isometries
    of the covered region.

    Parameters
    ----------
    part, whole : Shape
        The partial and the whole surface, with their centre distances.
    forward : (n_part,) int
        ``f``.
    backward : (n_whole,) int
        ``g``.
    area : float
        The partial side's area relative to the whole one's (its distances are scaled by
        ``sqrt(area)``).
    part_weights : (N_part,) float
        ``a``, non-negative.
    whole_weights : (N_whole,) float
        ``b``, non-negative.

    Returns
    -------
    float
    """
    from .fmap import centre_distortion

    return centre_distortion(np.sqrt(area) * np.asarray(part.center_distances),
                             whole.center_distances,
                             np.asarray(backward)[np.asarray(whole.patches.centers)],
                             np.asarray(forward)[np.asarray(part.patches.centers)],
                             np.outer(part_weights, whole_weights))


def partial_spectral_start(A: np.ndarray, source, target, partial: str, area: float,
                           part_weights: np.ndarray) -> PartialSpectralStart:
    """The point maps a partial map's spectral round measures its distance with.

    ZoomOut from the joint map's functional map from the whole side to the partial one
    gives a whole-side vertex for every partial-side vertex (the direction in which every
    point has an image: the whole side's eigenfunctions restricted to the covered region are
    smooth there and expand in the partial side's basis); ZoomOut the other way gives the
    map back, which only :func:`partial_point_map_distortion` uses.

    Parameters
    ----------
    A : (N1, N2) float
        The joint map, non-negative.
    source, target : Shape
        The preprocessed surfaces, one of them partial.
    partial : {"source", "target"}
        The partial side.
    area : float
        Its area relative to the whole side's.
    part_weights : (N_part,) float
        The partial side's patch area fractions.

    Returns
    -------
    PartialSpectralStart

    Raises
    ------
    ParameterError
        A shape without its eigenvectors or centre distances.
    """
    from .fmap import fmap_from_soft_map, zoomout

    part, whole = _part_whole(source, target, partial)
    k = _check_spectral(part, whole)
    Aw = np.asarray(A, dtype=np.float64)
    Aw = Aw.T if partial == "source" else Aw                         # (N_whole, N_part)
    sw, sp_ = (whole.spectrum, whole.patches), (part.spectrum, part.patches)
    forward = zoomout(fmap_from_soft_map(Aw, sw, sp_, k), whole.spectrum,
                      part.spectrum).backward
    backward = zoomout(fmap_from_soft_map(Aw.T, sp_, sw, k), part.spectrum,
                       whole.spectrum).backward
    mass = Aw.sum(axis=1)
    distortion = partial_point_map_distortion(part, whole, forward, backward, area,
                                              part_weights, mass / mass.sum())
    return PartialSpectralStart(forward, distortion)


def partial_spectral_cost(point_map: np.ndarray, source, target, partial: str,
                          symmetry: np.ndarray | None, tau: float) -> np.ndarray:
    """A partial map's spectral distance ``G`` (module notes).

    ``H_ij``: how far (on the whole side) the image of the partial side's patch lies from
    the whole side's patch centre, each partial patch measured from its best whole patch (a
    whole patch in the removed region is far from every image, and stays so), modulo the
    whole side's ``symmetry``, to the power :data:`SPECTRAL_POWER`.

    Parameters
    ----------
    point_map : (n_part,) int
        :attr:`PartialSpectralStart.point_map`.
    source, target : Shape
        The preprocessed surfaces, one of them partial.
    partial : {"source", "target"}
        The partial side.
    symmetry : (n_whole,) int or None
        A self-map of the whole side (:func:`softmaps.fmap.self_symmetry`).
    tau : float
        Temperature of the soft minimum, ``> 0``.

    Returns
    -------
    (N1, N2) float64
        Non-negative.
    """
    part, whole = _part_whole(source, target, partial)
    _check_spectral(part, whole)
    H = _image_distances(point_map, part, whole, symmetry, tau, best_axis=0)  # (N_w, N_p)
    return H.T if partial == "source" else H


def spectral_distances(A: np.ndarray, source, target, symmetry: np.ndarray | None,
                       tau: float, descriptor_maps: tuple | None = None) -> SpectralDistances:
    """The spectral refinement's distance ``G`` of a soft map (module notes).

    :func:`spectral_start`, then :func:`spectral_cost`.

    Parameters
    ----------
    A : (N1, N2) float
        A soft map, non-negative.
    source, target : Shape
        The preprocessed surfaces (eigenvectors, patches and, for the source, the geodesic
        distances from its patch centres).
    symmetry : (n1,) int or None
        A self-map of the source (:func:`softmaps.fmap.self_symmetry`); None: ``G = H``.
    tau : float
        Temperature of the soft minimum, ``> 0``.
    descriptor_maps : (backward, forward) or None
        :func:`descriptor_point_maps` of the pair, a second start; None: the soft map's
        functional maps only.

    Returns
    -------
    SpectralDistances

    Raises
    ------
    ParameterError
        A shape without its eigenvectors or centre distances (a compact shape of a
        collection).
    """
    st = spectral_start(A, source, target, descriptor_maps)
    return SpectralDistances(spectral_cost(st.backward, source, target, symmetry, tau),
                             st.distortion, st.start, st.distortions)


def refined_phi(phi: np.ndarray, G: np.ndarray, weight: float) -> np.ndarray:
    """``Phi / mean(Phi) + weight * G / mean(G)``.

    Parameters
    ----------
    phi : (N1, N2) float
        The original descriptor distance, with a positive mean.
    G : (N1, N2) float
        The consistency distance.
    weight : float
        ``w >= 0``.

    Returns
    -------
    (N1, N2) float64

    Raises
    ------
    SolverError
        ``G`` or the result has non-finite entries, or ``G`` is zero everywhere.
    """
    mg, mp = float(np.mean(G)), float(np.mean(phi))
    if not (np.all(np.isfinite(G)) and np.isfinite(mg)):
        raise SolverError("a refinement round produced non-finite consistency distances")
    if not (mg > 0 and mp > 0):
        raise SolverError("a refinement round produced a patch distance that is zero "
                          "everywhere")
    out = phi / mp + weight * (G / mg)
    if not np.all(np.isfinite(out)):
        raise SolverError("a refinement round produced non-finite patch distances")
    return out


def cycle_error(A: np.ndarray, D1: np.ndarray, D2: np.ndarray, a: np.ndarray,
                b: np.ndarray) -> float:
    """Expected distance of a round trip through the map, from both sides (module notes).

    Parameters
    ----------
    A : (N1, N2) float
        A soft map with positive row and column sums.
    D1, D2 : (N1, N1), (N2, N2) float
        Patch distances of the two surfaces.
    a, b : (N1,), (N2,) float
        Patch weights of the two surfaces, each summing to 1.

    Returns
    -------
    float
        ``1/2 (sum_i a_i [R Q]_i . D1_i + sum_j b_j [Q R]_j . D2_j)``, 0 for a bijection,
        in the units of the distances.
    """
    R, Q = _normalised(np.asarray(A, dtype=np.float64))
    src = float(a @ ((R @ Q) * D1).sum(axis=1))
    tgt = float(b @ ((Q @ R) * D2).sum(axis=1))
    return 0.5 * (src + tgt)


@dataclass(frozen=True)
class RefineRound:
    """One map of a refinement: round 0 is the unrefined map.

    Attributes
    ----------
    P : (N1, N2) float64
        The map, a probability matrix.
    program : Program
        The program it solves.
    solution : object
        What the solve function returned for it.
    record : dict
        JSON-serialisable summary (see :func:`refine_rounds`).
    """

    P: np.ndarray
    program: Program
    solution: object
    record: dict


def refine_rounds(program: Program, solution, P: np.ndarray, source: Shape, target: Shape,
                  rounds: int, solve: Callable[[Program], tuple], *, weight: float,
                  original_objective: Callable[[np.ndarray, float], float], E_cont: float,
                  method: str = DEFAULT_REFINE_METHOD,
                  report=None, partial=None, finish: Callable | None = None,
                  n_threads: int | None = 1,
                  prepared=None) -> tuple[list[RefineRound], list[dict]]:
    """Rounds of refinement, each a solve of the program with a new ``Phi``.

    Parameters
    ----------
    program : Program
        The original program (its ``Phi``, graphs and ``beta``).
    solution : object
        The solve function's result for ``program`` (kept in round 0).
    P : (N1, N2) float
        The unrefined map.
    source, target : Shape
        The two preprocessed surfaces (``N1`` and ``N2`` patches).
    rounds : int
        Number of refinement rounds ``K >= 1``.
    solve : callable
        ``solve(program, lambda_factor, seed) -> (P, solution, record)``: the map of a
        program at ``lambda_factor`` (the round's :attr:`RoundSettings.lambda_factor`) times
        the map's ``lambda_scale`` times its own ``lambda*``, whatever the caller
        keeps of the solve, and a dict of per-round facts (objective, gap, seconds...) that
        holds ``"E_cont"``, the map's continuity energy (:meth:`Program.energies`; every
        round has the original program's patch graphs, so it is also the original one's).
        ``seed`` is True when the map only seeds a spectral round (the next one): its solve
        may then stop short (:data:`softmaps.pipeline.ROUND_SEED_TOL`), for ``finish`` to
        complete should that round not be solved.
    weight : float
        Weight of the round's distance (times the method's
        :attr:`RoundSettings.weight_factor`).
    original_objective : callable
        ``(map, E_cont) -> float``: the original program's objective at an ``(N1, N2)`` map
        whose continuity energy is ``E_cont``.
    E_cont : float
        The continuity energy of ``P``.
    method : str
        One of :data:`REFINE_METHODS`.
    report : callable, optional
        Progress messages.
    partial : PartialProgram, optional
        The map is a partial one (:mod:`softmaps.partial`; ``program`` is its program and
        ``P`` its solution): its first round is a consistency round (whatever ``method``
        says) on the joint map, with the partial side's patch-graph distances at its true
        size and the whole side's patches weighted by the map's mass on them (removed
        regions weigh nothing); later rounds use ``method`` (a spectral round through the
        partial side's point map, :func:`partial_spectral_cost`); every ``Phi'`` keeps the
        partial side's area scaling and ``program``'s partial form.
    finish : callable, optional
        ``finish(program, solution) -> (P, solution, record)`` (as ``solve``'s) or None: the
        map of a round (round 0: ``solution``) completed, for when it is the answer (the next
        round not solved) and its solve stopped short for a map that only seeds that round;
        None when the solve is complete. The round's record then describes the completed
        map. Without ``finish`` every map is taken as complete.
    n_threads : int or None
        Threads for the independent dense work of a spectral round (its ZoomOuts, the
        descriptor functional maps and, beside them, the self-symmetry); the same rounds
        with any count (None: the machine's cores). The solves keep their own count.
    prepared : object, optional
        For a whole map whose rounds include a spectral one: :func:`spectral_inputs` of
        ``(source, target)`` computed elsewhere, as an object whose ``result()`` gives it
        (a :class:`softmaps.helper.Pending`); taken when the rounds start. None: computed
        here.

    Returns
    -------
    rounds : list of RefineRound
        The solved rounds, round 0 (the unrefined map) first. Each record holds ``round``,
        ``seconds`` (of the round: its distance and solves), ``beta`` (the sharpness weight
        it was solved at), ``sharpness``
        (``N1 N2 ||P||^2``), ``cycle_error`` (:func:`cycle_error`), ``original_objective``
        and ``worse`` (the cycle error rose over the previous round's), ``method`` (of the
        round, :func:`round_method`), ``distortion`` (spectral rounds,
        :class:`SpectralDistances`), plus the solve function's record.
    skipped : list of dict
        The spectral round whose distortion exceeded :data:`SPECTRAL_DISTORTION_LIMIT`
        (``round``, ``seconds``, ``method``, ``distortion``), not solved; the rounds stop
        there. Empty
        when every round was solved.

    Raises
    ------
    ParameterError
        An unknown ``method``.
    SolverError
        A round produced non-finite distances or a non-finite map.
    """
    check_choice("refine_method", method, REFINE_METHODS)
    is_partial = partial is not None
    p1, p2 = source.patches, target.patches
    D1, D2 = patch_graph_distances(p1), patch_graph_distances(p2)
    a = np.asarray(p1.areas, dtype=np.float64)
    b = np.asarray(p2.areas, dtype=np.float64)
    a, b = a / a.sum(), b / b.sum()
    l1, l2 = float(np.mean(p1.lengths)), float(np.mean(p2.lengths))
    joint = (lambda Pr: Pr) if partial is None else partial.joint
    if partial is not None:
        # the partial side at its true size (as its program's graph)
        length = float(np.sqrt(partial.area))
        if partial.partial == "source":
            D1, l1 = D1 * length, l1 * length
        else:
            D2, l2 = D2 * length, l2 * length
    tau = TAU_FACTOR * 0.5 * (l1 + l2)

    def weights(Pr):
        """Patch weights of the two sides: areas, or on a partial map's whole side the
        map's mass."""
        if partial is None:
            return a, b
        A = joint(Pr)
        if partial.partial == "source":
            return partial.weights, A.sum(axis=0) / A.sum()
        return A.sum(axis=1) / A.sum(), partial.weights

    def round_phi(G, settings):
        w = weight * settings.weight_factor
        if partial is None:
            return refined_phi(program.phi, G, w)
        return partial.cost(refined_phi(partial.phi, G, w))

    methods = [round_method(method, is_partial, r) for r in range(1, rounds + 1)]
    symmetry = None
    if "spectral" in methods:
        from .fmap import self_symmetry
        _check_spectral(source, target)
        # the side whose symmetry a spectral round's distance is taken modulo: the source
        # of a whole map, the whole side of a partial one
        sym_side = source if partial is None else _part_whole(source, target,
                                                              partial.partial)[1]

        def find_symmetry():
            return self_symmetry(sym_side.spectrum, sym_side.descriptor,
                                 sym_side.patches.centers, sym_side.center_distances)

        if partial is None and prepared is not None:
            descriptor_maps, found = prepared.result()

            def found_symmetry():
                if isinstance(found, BaseException):
                    raise found
                return found

            symmetry = Beside(found_symmetry, 1)
        elif partial is None:
            # Only a round that is solved needs the symmetry (remembered across rounds and
            # maps); with a second thread it is found beside the point maps.
            symmetry = Beside(find_symmetry, n_threads)
            descriptor_maps = descriptor_point_maps(source, target, n_threads)

    def probe(round_method_: str, Pr):
        nonlocal symmetry
        if round_method_ != "spectral":
            return None, {}
        if symmetry is None:
            # (a partial map's first spectral round: beside its point map)
            symmetry = Beside(find_symmetry, n_threads)
        if partial is not None:
            st = partial_spectral_start(joint(Pr), source, target, partial.partial,
                                        partial.area, partial.weights)
            return st, dict(distortion=st.distortion, start="soft map")
        st = spectral_start(Pr, source, target, descriptor_maps, n_threads)
        return st, dict(distortion=st.distortion, start=st.start, distortions=st.distortions)

    def distances(round_method_: str, st, Pr):
        if round_method_ != "spectral":
            return consistency_distances(joint(Pr), D1, D2, *weights(Pr), tau)
        if partial is not None:
            return partial_spectral_cost(st.point_map, source, target, partial.partial,
                                         symmetry.result(), tau)
        return spectral_cost(st.backward, source, target, symmetry.result(), tau)

    # every round's cycle error with the unrefined map's weights, so that they compare
    cycle_weights = weights(P)

    def summary(r: int, Pr: np.ndarray, seconds: float, extra: dict, prev: float | None,
                e_cont: float, beta: float):
        cyc = cycle_error(joint(Pr), D1, D2, *cycle_weights)
        return dict(extra, round=r, seconds=float(seconds), beta=float(beta),
                    sharpness=float(Pr.size * np.sum(Pr * Pr)), cycle_error=cyc,
                    original_objective=float(original_objective(Pr, e_cont)),
                    worse=bool(prev is not None and cyc > prev))

    out = [RefineRound(P, program, solution, summary(0, P, 0.0, {}, None, E_cont, program.beta))]
    skipped: list[dict] = []

    def completed(k: int) -> None:
        # the map of round k is the answer: its solve, if it stopped short, goes on
        t_k = time.perf_counter()
        done = None if finish is None else finish(out[k].program, out[k].solution)
        if done is None:
            return
        Pk, sol_k, rec = done
        prev = out[k - 1].record["cycle_error"] if k else None
        if k == 0:
            extra, seconds = {}, 0.0
        else:
            # the round's method and probe facts kept, its solve's facts and the summary's
            # measures of the completed map new
            extra = dict(out[k].record, **rec)
            seconds = out[k].record["seconds"] + time.perf_counter() - t_k
        out[k] = RefineRound(Pk, out[k].program, sol_k,
                             summary(k, Pk, seconds, extra, prev, rec["E_cont"],
                                     out[k].program.beta))

    try:
        for r, m in enumerate(methods, start=1):
            t = time.perf_counter()
            settings = round_settings(m, is_partial)
            if report is not None:
                report(f"refinement round {r} of {rounds} ({m})")
            st, facts = probe(m, out[-1].P)
            if facts.get("distortion", 0.0) > SPECTRAL_DISTORTION_LIMIT:
                if report is not None:
                    report(f"refinement round {r} not solved: its point map distorts distances by "
                           f"{facts['distortion']:.3f}")
                skipped.append(dict(round=r, seconds=float(time.perf_counter() - t), method=m,
                                    **facts))
                completed(r - 1)
                break
            G = distances(m, st, out[-1].P)
            prog = Program(round_phi(G, settings), program.source, program.target,
                           max(program.beta, settings.min_beta), partial=program.partial)
            # (a map that only seeds the next, spectral, round)
            seed = r < rounds and methods[r] == "spectral"
            Pr, sol, extra = solve(prog, settings.lambda_factor, seed)
            if not np.all(np.isfinite(Pr)):
                raise SolverError(f"refinement round {r} produced a non-finite map")
            out.append(RefineRound(Pr, prog, sol, summary(r, Pr, time.perf_counter() - t,
                                                          dict(extra, method=m, **facts),
                                                          out[-1].record["cycle_error"],
                                                          extra["E_cont"], prog.beta)))
    finally:
        # (the symmetry found beside is in the memo for later maps: under this call's
        # BLAS limit)
        if symmetry is not None:
            symmetry.wait()
    return out, skipped
