"""Functional maps read off a soft map, refined by ZoomOut, and the point maps they give.

A soft map ``A`` (source patches x target patches) transports functions: a function ``f`` on
the source becomes, on target patch ``V_j``, the mean of ``f`` over the source patches ``V_j``
receives mass from, weighted by the map's column ``j``. In the two Laplace-Beltrami bases
``Phi_1`` (source, ``M_1``-orthonormal) and ``Phi_2`` (target) this transport is the
*functional map* [OBSBG12]

``C = Phi_2^T M_2 Pi Phi_1``,   ``(k, k)``,

with ``Pi`` the soft pull-back above. Patch-level functions only resolve the low frequencies,
so ``C`` is estimated in a small basis (:data:`K_START` functions) and then refined by
ZoomOut [MRRSWO19]: alternately the point map that ``C`` implies (each target vertex ``y`` to
the source vertex whose spectral coordinates are nearest to ``Phi_2(y) C``) and the
functional map of that point map in a basis grown by :data:`K_STEP` functions, up to
:data:`K_END`. The result is a vertex-to-vertex map from the target to the source, finer than
the patches; the other direction is ZoomOut of the transposed soft map (the nearest image of
each source vertex under ``C`` is a much worse point map).

[OBSBG12] Ovsjanikov, Ben-Chen, Solomon, Butscher, Guibas. Functional maps: a flexible
representation of maps between shapes. SIGGRAPH 2012.
[MRRSWO19] Melzi, Ren, Rodola, Sharma, Wonka, Ovsjanikov. ZoomOut: spectral upsampling for
efficient shape correspondence. SIGGRAPH Asia 2019.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .errors import ParameterError
from .patches import Patches
from .spectral import Spectrum

__all__ = ["K_START", "K_END", "K_STEP", "SAMPLES", "patch_integrals",
           "fmap_from_soft_map", "nearest_rows", "ZoomOut", "zoomout"]

#: Basis size of the functional map estimated from the soft map's patches.
K_START = 20
#: Basis size ZoomOut ends at (capped by the eigenpairs the shapes carry).
K_END = 60
#: Functions added per ZoomOut step.
K_STEP = 5
#: Target vertices the intermediate ZoomOut steps fit the functional map on (all of them
#: when the target has fewer); the last point maps use every vertex.
SAMPLES = 1500


def patch_integrals(spectrum: Spectrum, patches: Patches, k: int) -> np.ndarray:
    """Integrals of the first ``k`` eigenfunctions over each patch.

    Parameters
    ----------
    spectrum : Spectrum
        ``n`` vertices, at least ``k`` eigenpairs.
    patches : Patches
        ``N`` patches of the same surface.
    k : int
        Number of eigenfunctions.

    Returns
    -------
    (N, k) float64
        ``out[i, l] = sum_{v in patch i} m_v phi_l(v)``.
    """
    weighted = spectrum.evecs[:, :k] * spectrum.mass[:, None]
    out = np.zeros((patches.n_patches, k))
    np.add.at(out, np.asarray(patches.labels), weighted)
    return out


def fmap_from_soft_map(A: np.ndarray, source: tuple[Spectrum, Patches],
                       target: tuple[Spectrum, Patches], k: int = K_START) -> np.ndarray:
    """The functional map ``C = Phi_2^T M_2 Pi Phi_1`` of a soft map (module notes).

    Parameters
    ----------
    A : (N1, N2) float
        Non-negative soft map; a target patch without mass receives nothing.
    source, target : (Spectrum, Patches)
        Eigenpairs and patches of the two surfaces.
    k : int
        Basis size, at most the eigenpairs of either surface.

    Returns
    -------
    (k, k) float64
        Source coefficients to target coefficients.
    """
    (sp1, p1), (sp2, p2) = source, target
    cols = A.sum(axis=0)
    back = np.divide(A, cols[None, :], out=np.zeros_like(A, dtype=np.float64),
                     where=cols[None, :] > 0).T                       # (N2, N1)
    means = patch_integrals(sp1, p1, k) / np.asarray(p1.areas)[:, None]  # (N1, k)
    return patch_integrals(sp2, p2, k).T @ (back @ means)


def nearest_rows(query: np.ndarray, reference: np.ndarray, chunk: int = 1024) -> np.ndarray:
    """Index of the nearest row of ``reference`` (Euclidean) for every row of ``query``.

    Exhaustive, in blocks of ``chunk`` query rows: spectral coordinates have tens of
    dimensions, where tree searches visit most of the points anyway.

    Parameters
    ----------
    query : (q, d) float
    reference : (r, d) float
    chunk : int

    Returns
    -------
    (q,) int64
        Ties go to the lowest index.
    """
    sq = np.einsum("ij,ij->i", reference, reference)
    out = np.empty(len(query), dtype=np.int64)
    for s in range(0, len(query), chunk):
        out[s:s + chunk] = np.argmin(sq[None, :] - 2.0 * (query[s:s + chunk] @ reference.T),
                                     axis=1)
    return out


class ZoomOut(NamedTuple):
    """The result of :func:`zoomout`.

    Attributes
    ----------
    C : (k, k) float64
        The refined functional map, source coefficients to target coefficients.
    backward : (n2,) int64
        Source vertex of every target vertex (the point map ``C`` implies).
    """

    C: np.ndarray
    backward: np.ndarray


def zoomout(C: np.ndarray, source: Spectrum, target: Spectrum, k_end: int = K_END,
            step: int = K_STEP, samples: int = SAMPLES, seed: int = 0) -> ZoomOut:
    """ZoomOut refinement of a functional map (module notes).

    Parameters
    ----------
    C : (k0, k0) float
        Initial functional map, source coefficients to target coefficients.
    source, target : Spectrum
        Eigenpairs of the two surfaces.
    k_end : int
        Final basis size, capped by the eigenpairs both spectra carry.
    step : int
        Functions added per step, ``>= 1``.
    samples : int
        Target vertices the intermediate steps fit on (drawn once with ``seed``).
    seed : int
        Seed of that draw.

    Returns
    -------
    ZoomOut

    Raises
    ------
    ParameterError
        ``C`` is not square, larger than the spectra, or not finite.
    """
    C = np.asarray(C, dtype=np.float64)
    k = C.shape[0]
    kmax = min(source.evecs.shape[1], target.evecs.shape[1])
    if C.ndim != 2 or C.shape[1] != k or not 1 <= k <= kmax:
        raise ParameterError(f"a functional map must be square and at most {kmax} wide, "
                             f"got shape {C.shape}")
    if not np.all(np.isfinite(C)):
        raise ParameterError("the functional map has non-finite entries")
    if step < 1:
        raise ParameterError(f"step must be >= 1, got {step}")
    k_end = max(k, min(int(k_end), kmax))
    P1, P2 = source.evecs, target.evecs
    n2 = P2.shape[0]
    rng = np.random.default_rng(seed)
    sub = np.sort(rng.choice(n2, samples, replace=False)) if n2 > samples else np.arange(n2)
    while k < k_end:
        p21 = nearest_rows(P2[sub, :k] @ C, P1[:, :k])
        k = min(k + step, k_end)
        # Least squares on the sample: the sampled rows of the basis are not orthonormal.
        C = np.linalg.lstsq(P2[sub, :k], P1[p21, :k], rcond=None)[0]
    return ZoomOut(C=C, backward=nearest_rows(P2[:, :k] @ C, P1[:, :k]))


#: An eigenfunction counts as odd under the shape's symmetry when its descriptor
#: projections are below this fraction of the largest one (:func:`symmetry_signs`).
ODD_FRACTION = 0.02


def symmetry_signs(spectrum: Spectrum, descriptor: np.ndarray, k: int = K_START,
                   odd_fraction: float = ODD_FRACTION) -> np.ndarray:
    """Signs of the first ``k`` eigenfunctions under the surface's intrinsic symmetry.

    Under an intrinsic reflective symmetry ``s`` each eigenfunction with a simple eigenvalue
    is even (``phi o s = phi``) or odd (``phi o s = -phi``) [OSG08], and an intrinsic
    descriptor is an even function, so its projection on an odd eigenfunction vanishes. An
    eigenfunction whose projections (the norm over the descriptor's columns of
    ``phi^T M D``) are below ``odd_fraction`` of the largest one is called odd.

    Parameters
    ----------
    spectrum : Spectrum
        Eigenpairs, at least ``k``.
    descriptor : (n, K) float
        Per-vertex intrinsic descriptor (WKS or HKS).
    k : int
        Number of eigenfunctions.
    odd_fraction : float
        Threshold, ``(0, 1)``.

    Returns
    -------
    (k,) float64
        ``+1`` (even) or ``-1`` (odd): the diagonal of the symmetry's functional map.

    References
    ----------
    [OSG08] Ovsjanikov, Sun, Guibas. Global intrinsic symmetries of shapes. SGP 2008.
    """
    P = spectrum.evecs[:, :k] * spectrum.mass[:, None]
    size = np.linalg.norm(P.T @ np.asarray(descriptor, dtype=np.float64), axis=1)
    return np.where(size < odd_fraction * size.max(), -1.0, 1.0)


def self_symmetry(spectrum: Spectrum, descriptor: np.ndarray) -> np.ndarray:
    """A vertex map of a surface onto itself that follows its intrinsic symmetry.

    ZoomOut (:func:`zoomout`) started from the diagonal functional map of
    :func:`symmetry_signs`. On a surface without such a symmetry the result is merely some
    self-map; its users weigh it by what it explains.

    Parameters
    ----------
    spectrum : Spectrum
        Eigenpairs, at least :data:`K_START`.
    descriptor : (n, K) float
        Per-vertex intrinsic descriptor.

    Returns
    -------
    (n,) int64
        Image of every vertex.
    """
    k = min(K_START, spectrum.evecs.shape[1])
    return zoomout(np.diag(symmetry_signs(spectrum, descriptor, k)), spectrum, spectrum).backward
