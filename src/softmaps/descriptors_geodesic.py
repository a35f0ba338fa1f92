"""Patch descriptors that see the whole surface: distributions of geodesic distances.

A patch is described by the distribution of the geodesic distance from its centre to a point
drawn uniformly (by area) on the unit-area surface. The distribution is intrinsic, so it is
invariant to rigid motion and, on the unit-area surface, to uniform scale; it changes little
under near-isometric deformation; and, unlike a kernel signature averaged over a patch, it
depends on where the patch lies on the whole shape (a hand is far from most of the body, a
chest near it). Mirror patches of an intrinsically symmetric shape have the same distribution,
so a soft map built on it keeps the symmetric ambiguity.

Two patches are compared by the 1-D Wasserstein distance between their distributions (the
earth mover's distance on the line), computed from quantile functions sampled at ``M`` evenly
spaced levels:

``Q_i(u) = min{ t : sum_{x : d(c_i, x) <= t} a_x >= u }``, ``u_k = (k - 1/2) / M``,

``Phi^geo_ij = (1 / M) sum_k | Q_i(u_k) - Q'_j(u_k) |``,

with ``c_i`` the centre of patch ``i``, ``a_x`` the (barycentric) vertex areas normalised to sum
to 1 and ``Q'`` the quantile functions of the other surface. As ``M`` grows this tends to
``W_1 = int_0^1 |Q_i - Q'_j| du = int |F_i - F'_j| dt`` (the L1 distance between the CDFs).
"""
from __future__ import annotations

import numpy as np

from .errors import ParameterError
from .validate import check_float, check_int

#: Quantile levels sampled per distribution by default.
DEFAULT_N_QUANTILES = 128
#: Weight of the geodesic term in the combined descriptor distances by default.
DEFAULT_GEODESIC_WEIGHT = 1.0


def distance_quantiles(center_distances: np.ndarray, vertex_areas: np.ndarray,
                       n_quantiles: int = DEFAULT_N_QUANTILES) -> np.ndarray:
    """Area-weighted quantile functions of the distances from each patch centre.

    ``Q[i, k] = min{ t : sum_{x : D[i, x] <= t} a_x >= u_k }`` with ``u_k = (k + 1/2) / M``
    (0-based ``k``) and ``a`` the vertex areas normalised to sum to 1.

    Parameters
    ----------
    center_distances : (N, n) float
        Geodesic distance from every patch centre to every vertex
        (:attr:`softmaps.preprocess.Shape.center_distances`), non-negative and finite.
    vertex_areas : (n,) float
        Area of every vertex (:meth:`softmaps.mesh.Mesh.vertex_areas`), non-negative with a
        positive sum.
    n_quantiles : int
        Number of levels ``M``, ``>= 2``.

    Returns
    -------
    (N, M) float64
        Non-decreasing along each row.

    Raises
    ------
    ParameterError
        Arrays of the wrong shape, negative or non-finite values, or a bad ``n_quantiles``.
    """
    n_quantiles = check_int("n_quantiles", n_quantiles, 2)
    D = np.asarray(center_distances, dtype=np.float64)
    a = np.asarray(vertex_areas, dtype=np.float64)
    if D.ndim != 2 or a.ndim != 1 or D.shape[1] != a.shape[0]:
        raise ParameterError(f"center_distances must be (N, n) and vertex_areas (n,), got "
                             f"{D.shape} and {a.shape}")
    if not (np.isfinite(D).all() and np.isfinite(a).all()) or (D < 0).any() or (a < 0).any() \
            or a.sum() <= 0:
        raise ParameterError("distances and vertex areas must be finite and non-negative, "
                             "with a positive total area")
    a = a / a.sum()
    levels = (np.arange(n_quantiles) + 0.5) / n_quantiles
    # the order among equal distances changes a quantile at most by the rounding of the
    # cumulative areas (tied vertices share their distance), so the faster unstable sort will do
    order = np.argsort(D, axis=1)
    sorted_d = np.take_along_axis(D, order, axis=1)
    cum = np.cumsum(a[order], axis=1)
    out = np.empty((D.shape[0], n_quantiles))
    last = D.shape[1] - 1
    for i in range(D.shape[0]):
        # First sorted vertex whose cumulative area reaches the level (the generalised inverse).
        idx = np.minimum(np.searchsorted(cum[i], levels, side="left"), last)
        out[i] = sorted_d[i, idx]
    return out


def quantile_distance_matrix(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """1-D Wasserstein distances between every pair of sampled quantile functions.

    ``W[i, j] = (1 / M) sum_k | q1[i, k] - q2[j, k] |``.

    Parameters
    ----------
    q1 : (N1, M) float
    q2 : (N2, M) float

    Returns
    -------
    (N1, N2) float64
    """
    q1 = np.asarray(q1, dtype=np.float64)
    q2 = np.asarray(q2, dtype=np.float64)
    if q1.ndim != 2 or q2.ndim != 2 or q1.shape[1] != q2.shape[1]:
        raise ParameterError(f"quantile arrays must be (N, M) with the same M, got {q1.shape} "
                             f"and {q2.shape}")
    out = np.empty((q1.shape[0], q2.shape[0]))
    for i in range(q1.shape[0]):  # row by row: (N2, M) temporaries only
        out[i] = np.abs(q2 - q1[i]).mean(axis=1)
    return out


def combine_distances(phi: np.ndarray, phi_geo: np.ndarray, weight: float) -> np.ndarray:
    """``Phi / mean(Phi) + weight * Phi_geo / mean(Phi_geo)``: two patch distances of
    different units on one scale, each divided by its mean over all patch pairs.

    Parameters
    ----------
    phi : (N1, N2) float
        A descriptor distance (e.g. WKS), not all zero.
    phi_geo : (N1, N2) float
        The geodesic-distribution distance (:func:`quantile_distance_matrix`), not all zero.
    weight : float
        Weight of the second term, ``>= 0``.

    Returns
    -------
    (N1, N2) float64
        Mean ``1 + weight``.
    """
    weight = check_float("geodesic_weight", weight, low=0.0)
    phi = np.asarray(phi, dtype=np.float64)
    phi_geo = np.asarray(phi_geo, dtype=np.float64)
    if phi.shape != phi_geo.shape:
        raise ParameterError(f"the two distances differ in shape: {phi.shape}, {phi_geo.shape}")
    m1, m2 = float(phi.mean()), float(phi_geo.mean())
    if not (m1 > 0 and m2 > 0):
        raise ParameterError("cannot combine a patch distance that is zero everywhere")
    return phi / m1 + weight * (phi_geo / m2)
