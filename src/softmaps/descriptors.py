"""Point descriptors (wave and heat kernel signatures) and patch descriptor distances Phi.

The geodesic-distance descriptors of the patches, which see the whole surface, are in
:mod:`softmaps.descriptors_geodesic`.
"""
from __future__ import annotations

import os

import numpy as np
import scipy.sparse as sp

from .errors import ParameterError
# the choices are checked by MapParams: defined there, importable from here too
from .params import DEFAULT_N_DESCRIPTOR, DESCRIPTORS, PHI_MODES
from .spectral import Spectrum
from .validate import check_int, check_positive, renamed


def _positive_spectrum(spec: Spectrum) -> tuple[np.ndarray, np.ndarray]:
    # The constant eigenvector carries no shape information and log(0) is undefined.
    keep = spec.evals > 1e-8 * max(float(spec.evals[-1]), 1e-300)
    if keep.sum() < 2:
        raise ParameterError("need at least two non-zero eigenvalues for a kernel signature")
    return spec.evals[keep], spec.evecs[:, keep]


def wks_energies(spec: Spectrum, n_descriptor: int = DEFAULT_N_DESCRIPTOR,
                 variance: float = 6.0) -> tuple[np.ndarray, float]:
    """Log-energies and band width of a surface's wave kernel signature (:func:`wks`).

    Parameters
    ----------
    spec : Spectrum
        Eigenpairs of the surface; at least two non-zero eigenvalues.
    n_descriptor : int
        Number of log-energy samples ``E``, ``>= 2``.
    variance : float
        Band width in sampling steps, ``> 0``.

    Returns
    -------
    energies : (E,) float64
        Evenly spaced on ``[log lambda_1, log lambda_max / 1.02]``.
    sigma : float
        ``variance`` times the sampling step.
    """
    n_descriptor = check_int("n_descriptor", n_descriptor, 2)
    variance = check_positive("variance", variance)
    log_l = np.log(_positive_spectrum(spec)[0])
    e = np.linspace(log_l[0], log_l[-1] / 1.02, n_descriptor)
    return e, float((e[1] - e[0]) * variance)


def wks_at(spec: Spectrum, energies: np.ndarray, sigma: float, *,
           area: float = 1.0) -> np.ndarray:
    """Wave kernel signature at given log-energies, of the surface scaled to ``area``.

    A unit-area surface scaled to area ``a`` has eigenvalues ``lambda_k / a`` and
    eigenfunctions ``phi_k / sqrt(a)``: evaluating both shapes of a partial map on the whole
    side's energies, with the partial side at its true area, makes their signatures
    comparable (:func:`softmaps.partial.partial_descriptors`).

    Parameters
    ----------
    spec : Spectrum
        Eigenpairs of the unit-area surface.
    energies : (E,) float
        Log-energies.
    sigma : float
        Band width, ``> 0``.
    area : float
        Area the surface is scaled to, ``> 0`` (1: as it is).

    Returns
    -------
    (n, E) float64
    """
    lam, phi = _positive_spectrum(spec)
    weights = wks_weights(lam / area, energies, sigma)
    sq = phi**2 if area == 1.0 else phi**2 / area
    return (sq @ weights) / weights.sum(axis=0)


def wks_weights(evals: np.ndarray, energies: np.ndarray, sigma: float) -> np.ndarray:
    """The WKS band weights ``exp(-(e - log lambda_k)^2 / (2 sigma^2))``.

    Parameters
    ----------
    evals : (k,) float
        Positive eigenvalues.
    energies : (E,) float
        Log-energies.
    sigma : float
        Band width, ``> 0``.

    Returns
    -------
    (k, E) float64
    """
    e = np.asarray(energies, dtype=np.float64)
    log_l = np.log(evals)
    return np.exp(-((e[None, :] - log_l[:, None]) ** 2) / (2.0 * sigma**2))


def hks_weights(evals: np.ndarray, times: np.ndarray) -> np.ndarray:
    """The HKS weights ``exp(-lambda_k t)``.

    Parameters
    ----------
    evals : (k,) float
        Positive eigenvalues.
    times : (T,) float
        Diffusion times.

    Returns
    -------
    (k, T) float64
    """
    return np.exp(-np.asarray(evals)[:, None] * np.asarray(times, dtype=np.float64)[None, :])


def wks(spec: Spectrum, n_descriptor: int = DEFAULT_N_DESCRIPTOR, variance: float = 6.0, *,
        n_energies: int | None = None) -> np.ndarray:
    """Wave kernel signature (Aubry, Schlickewei, Cremers 2011).

    ``WKS(x, e) = sum_k phi_k(x)^2 exp(-(e - log lambda_k)^2 / (2 sigma^2)) / C_e`` with the
    log-energies ``e`` evenly spaced on ``[log lambda_1, log lambda_max / 1.02]`` (the original
    sampling), ``sigma = variance * (e_2 - e_1)`` and ``C_e`` the sum of the Gaussian weights,
    so that every energy band is normalised.

    Parameters
    ----------
    spec : Spectrum
        Eigenpairs of the surface, ``evecs`` ``(n, k)``; at least two non-zero eigenvalues.
    n_descriptor : int
        Number of log-energy samples ``E`` (the descriptor dimension), ``>= 2``.
    variance : float
        Width of the energy bands in units of the sampling step (6 in the original code),
        ``> 0``.
    n_energies : int, optional
        Deprecated alias of ``n_descriptor``.

    Returns
    -------
    (n, E) float64
    """
    n_descriptor = renamed("wks", "n_descriptor", n_descriptor, "n_energies", n_energies,
                           DEFAULT_N_DESCRIPTOR)
    return wks_at(spec, *wks_energies(spec, n_descriptor, variance))


def hks_times(spec: Spectrum, n_descriptor: int = DEFAULT_N_DESCRIPTOR) -> np.ndarray:
    """Times of a surface's heat kernel signature (:func:`hks`).

    Parameters
    ----------
    spec : Spectrum
        Eigenpairs of the surface; at least two non-zero eigenvalues.
    n_descriptor : int
        Number of times ``T``, ``>= 2``.

    Returns
    -------
    (T,) float64
        Log-spaced on ``[4 ln 10 / lambda_max, 4 ln 10 / lambda_1]``.
    """
    n_descriptor = check_int("n_descriptor", n_descriptor, 2)
    lam = _positive_spectrum(spec)[0]
    return np.geomspace(4 * np.log(10) / lam[-1], 4 * np.log(10) / lam[0], n_descriptor)


def hks_at(spec: Spectrum, times: np.ndarray, *, area: float = 1.0) -> np.ndarray:
    """Scaled heat kernel signature at given times, of the surface scaled to ``area``.

    As :func:`wks_at`: eigenvalues ``lambda_k / a``, eigenfunctions ``phi_k / sqrt(a)``.

    Parameters
    ----------
    spec : Spectrum
        Eigenpairs of the unit-area surface.
    times : (T,) float
        Diffusion times, ``> 0``.
    area : float
        Area the surface is scaled to, ``> 0`` (1: as it is).

    Returns
    -------
    (n, T) float64
    """
    lam, phi = _positive_spectrum(spec)
    weights = hks_weights(lam / area, times)
    sq = phi**2 if area == 1.0 else phi**2 / area
    return (sq @ weights) / weights.sum(axis=0)


def hks(spec: Spectrum, n_descriptor: int = DEFAULT_N_DESCRIPTOR, *,
        n_times: int | None = None) -> np.ndarray:
    """Scaled heat kernel signature (Sun, Ovsjanikov, Guibas 2009).

    ``HKS(x, t) = sum_k exp(-lambda_k t) phi_k(x)^2 / sum_k exp(-lambda_k t)`` at
    ``n_descriptor`` times log-spaced on ``[4 ln 10 / lambda_max, 4 ln 10 / lambda_1]``.

    Parameters
    ----------
    spec : Spectrum
        Eigenpairs of the surface, ``evecs`` ``(n, k)``; at least two non-zero eigenvalues.
    n_descriptor : int
        Number of times ``T`` (the descriptor dimension), ``>= 2``.
    n_times : int, optional
        Deprecated alias of ``n_descriptor``.

    Returns
    -------
    (n, T) float64
    """
    n_descriptor = renamed("hks", "n_descriptor", n_descriptor, "n_times", n_times,
                           DEFAULT_N_DESCRIPTOR)
    return hks_at(spec, hks_times(spec, n_descriptor))


def _compiled_phi():
    """The compiled sweep (:mod:`softmaps._numba_phi`), or None without Numba or with
    ``SOFTMAPS_NO_NUMBA=1`` (the same switch as the solver's kernels)."""
    if os.environ.get("SOFTMAPS_NO_NUMBA", "") not in ("", "0"):
        return None
    try:
        from . import _numba_phi
    except ImportError:
        return None
    return _numba_phi


def patch_distance_matrix(
    desc1: np.ndarray,
    labels1: np.ndarray,
    desc2: np.ndarray,
    labels2: np.ndarray,
) -> np.ndarray:
    """Mean L1 descriptor difference between every pair of patches, exactly.

    ``Phi[i, j] = 1 / (|U_i| |V_j|) sum_{x in U_i} sum_{y in V_j} || d1(x) - d2(y) ||_1``

    No sampling: for each descriptor dimension, with ``cnt_j(a)`` the number and ``S_j(a)`` the
    sum of the values of patch ``V_j`` that are ``<= a`` and ``T_j`` their total,
    ``sum_{y in V_j} |a - b_y| = a (2 cnt_j(a) - |V_j|) - 2 S_j(a) + T_j``. Both counts come
    from cumulative sums over the sorted target values, read at each source value's rank; the
    per-vertex sums are then pooled over each source patch. Cost ``O(K n1 N2)`` plus sorting.
    With Numba installed, one compiled merged sweep of the two sorted value lists per dimension
    (:mod:`softmaps._numba_phi`) computes the same sums in a few passes less memory traffic
    (about ten times faster; equal up to rounding; ``SOFTMAPS_NO_NUMBA=1`` turns it off).

    Parameters
    ----------
    desc1 : (n1, K) float
    labels1 : (n1,) int in ``[0, N1)``
    desc2 : (n2, K) float
    labels2 : (n2,) int in ``[0, N2)``

    Returns
    -------
    (N1, N2) float64
    """
    desc1 = np.asarray(desc1, dtype=np.float64)
    desc2 = np.asarray(desc2, dtype=np.float64)
    if desc1.ndim != 2 or desc2.ndim != 2 or desc1.shape[1] != desc2.shape[1]:
        raise ParameterError(
            f"descriptor arrays must be (n, K) with the same K, got {desc1.shape} and {desc2.shape}"
        )
    labels1 = np.asarray(labels1)
    labels2 = np.asarray(labels2)
    n1, K = desc1.shape
    n2 = desc2.shape[0]
    N1 = int(labels1.max()) + 1
    N2 = int(labels2.max()) + 1
    compiled = _compiled_phi()
    if compiled is not None:
        return compiled.patch_l1_distances(desc1, labels1, desc2, labels2, N1, N2)
    size1 = np.bincount(labels1, minlength=N1).astype(np.float64)
    size2 = np.bincount(labels2, minlength=N2).astype(np.float64)

    F = np.zeros((n1, N2))  # F[x, j] = sum over y in V_j of ||d1(x) - d2(y)||_1
    rows = np.arange(1, n2 + 1)
    Q = np.empty((n2 + 1, 2 * N2))
    for k in range(K):
        b = desc2[:, k]
        order = np.argsort(b, kind="stable")
        bs = b[order]
        lab = labels2[order]
        Q.fill(0.0)
        Q[rows, lab] = 1.0
        Q[rows, N2 + lab] = bs
        np.cumsum(Q, axis=0, out=Q)
        a = desc1[:, k]
        G = Q[np.searchsorted(bs, a, side="right")]  # (n1, 2 N2): counts, sums up to a
        cnt, S = G[:, :N2], G[:, N2:]
        # In place on the gathered copy: F += a (2 cnt - |V|) - 2 S + T.
        cnt *= 2.0
        cnt -= size2
        cnt *= a[:, None]
        S *= -2.0
        S += Q[-1, N2:]
        F += cnt
        F += S
    pool = sp.csr_matrix((np.ones(n1), (labels1, np.arange(n1))), shape=(N1, n1))
    return (pool @ F) / (size1[:, None] * size2[None, :])


def patch_self_distances(desc: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Mean L1 descriptor difference within each patch: the diagonal of
    :func:`patch_distance_matrix` of a descriptor with itself.

    Uses ``sum_{x, x'} |a_x - a_x'| = 2 sum_k (2k - m + 1) a_(k)`` over sorted values.

    Parameters
    ----------
    desc : (n, K) float
        Per-vertex descriptor.
    labels : (n,) int in ``[0, N)``
        Patch of each vertex; every patch non-empty.

    Returns
    -------
    (N,) float64
    """
    desc = np.asarray(desc, dtype=np.float64)
    N = int(labels.max()) + 1
    out = np.zeros(N)
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(N + 1))
    for i in range(N):
        a = np.sort(desc[order[bounds[i]:bounds[i + 1]]], axis=0)
        m = len(a)
        w = 2.0 * np.arange(m) - m + 1
        out[i] = 2.0 * (w @ a).sum() / (m * m)
    return out


def energy_distance_matrix(phi: np.ndarray, self1: np.ndarray, self2: np.ndarray) -> np.ndarray:
    """``Phi_ij - (s1_i + s2_j) / 2``: the energy distance between the two patches' descriptor
    distributions (Szekely & Rizzo), zero for identical distributions and non-negative.

    The paper's mean L1 difference ``Phi`` includes each patch's own spread, so a patch can be
    nearer (in ``Phi``) to a neighbour with less spread than to an identical copy of itself;
    subtracting the within-patch terms removes that bias.

    Parameters
    ----------
    phi : (N1, N2) float
        Mean L1 differences (:func:`patch_distance_matrix`).
    self1 : (N1,) float
        Within-patch mean differences of the source patches (:func:`patch_self_distances`).
    self2 : (N2,) float
        Same for the target patches.

    Returns
    -------
    (N1, N2) float64
        Clipped at 0 against rounding.
    """
    return np.maximum(phi - 0.5 * (self1[:, None] + self2[None, :]), 0.0)
