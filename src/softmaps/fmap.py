"""Functional maps read off a soft map, refined by ZoomOut, and the point maps they give.

A soft map ``A`` (source patches x target patches) transports functions: a function ``f`` on
the source becomes, on target patch ``V_j``, the mean of ``f`` over the source patches ``V_j``
receives mass from, weighted by the map's column ``j``. In the two Laplace-Beltrami bases
``Phi_1`` (source, ``M_1``-orthonormal) and ``Phi_2`` (target) this transport is the
*functional map* [OBSBG12]

``C = Phi_2^T M_2 Pi Phi_1``,   ``(k, k)``,

with ``Pi`` the soft pull-back above. Patch-level functions only resolve the low frequencies,
so ``C`` is estimated in a small basis (:data:`K_START` functions) and then refined by
ZoomOut [MRRSWO19]: alternately the point map that ``C`` implies and the functional map of
that point map in a basis grown by :data:`K_STEP` functions, up to :data:`K_END`. The first
point map sends each target vertex ``y`` to the source vertex whose image ``C^T Phi_1(x)`` is
nearest to ``Phi_2(y)``: a starting ``C`` is far from orthogonal (a blurred transport, or a
least-squares fit), and pulling target points back through it shrinks them towards a few
source vertices. From then on ``C`` is fitted to a point map, and each target vertex goes to
the source vertex nearest to ``Phi_2(y) C``. The result is a vertex-to-vertex map from the
target to the source, finer than the patches; the other direction is ZoomOut of the
transposed soft map.

A second starting point needs no map at all: the functional map that best preserves the
descriptors (:func:`fmap_from_descriptors`) [OBSBG12, NO17],

``min_C ||C F_1 - F_2||^2 / t_F + w_L ||C L_1 - L_2 C||^2 / t_L
+ w_D sum_d ||C X_d - Y_d C||^2 / t_D + w_O sum_d ||C O_d - O'_d C||^2 / t_O``,

with ``F_1 = Phi_1^T M_1 D_1`` the projected descriptor columns (each of unit ``M``-norm),
``L`` the diagonal eigenvalue matrices (Laplacian commutativity), ``X_d = Phi_1^T M_1
diag(D_1[:, d]) Phi_1`` and ``Y_d`` the descriptors as multiplication operators (descriptor
commutativity), ``O_d[i, j] = int phi_i <n x grad D_1[:, d], grad phi_j>`` and its target
twin ``O'_d`` the orientation operators, with which an orientation-preserving map commutes
[RPWO18] (meshes only), and each term divided by the mean
diagonal ``t`` of its normal matrix so that the weights are scale-free. The program is a
linear least-squares problem in the ``k^2`` entries of ``C``, solved exactly from its normal
equations. Which start is better depends on
the pair; the spectral refinement (:mod:`softmaps.refine`) tells them apart without ground
truth, by how much their point maps distort distances.

[OBSBG12] Ovsjanikov, Ben-Chen, Solomon, Butscher, Guibas. Functional maps: a flexible
representation of maps between shapes. SIGGRAPH 2012.
[MRRSWO19] Melzi, Ren, Rodola, Sharma, Wonka, Ovsjanikov. ZoomOut: spectral upsampling for
efficient shape correspondence. SIGGRAPH Asia 2019.
[NO17] Nogneng, Ovsjanikov. Informative descriptor preservation via commutativity for shape
matching. Eurographics 2017.
[RPWO18] Ren, Poulenard, Wonka, Ovsjanikov. Continuous and orientation-preserving
correspondences via functional maps. SIGGRAPH Asia 2018.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._memo import Memo, arrays_sha256
from ._threads import side_by_side
from .errors import ParameterError
from .patches import Patches
from .spectral import Spectrum

__all__ = ["K_START", "K_END", "K_STEP", "SAMPLES", "K_DESCRIPTORS", "LAPLACIAN_WEIGHT",
           "COMMUTATIVITY_WEIGHT", "ORIENTATION_WEIGHT", "DESCRIPTOR_EVERY", "patch_integrals",
           "fmap_from_soft_map", "fmap_from_descriptors", "descriptor_fmaps", "nearest_rows",
           "ZoomOut", "zoomout", "symmetry_signs", "symmetry_sign_candidates", "centre_distortion",
           "self_symmetry",
           "SIGN_BEAM", "SIGN_SAMPLES", "SIGN_REFERENCE", "SIGN_TIE"]

#: Basis size of the functional map estimated from the soft map's patches.
K_START = 20
#: Basis size ZoomOut ends at (capped by the eigenpairs the shapes carry).
K_END = 60
#: Functions added per ZoomOut step.
K_STEP = 5
#: Target vertices the intermediate ZoomOut steps fit the functional map on (all of them
#: when the target has fewer); the last point maps use every vertex.
SAMPLES = 1500
#: Basis size of the functional map fitted to the descriptors.
K_DESCRIPTORS = 35
#: Weight of Laplacian commutativity in :func:`fmap_from_descriptors`.
LAPLACIAN_WEIGHT = 1e-2
#: Weight of descriptor commutativity in :func:`fmap_from_descriptors`.
COMMUTATIVITY_WEIGHT = 1e-1
#: Weight of orientation preservation in :func:`fmap_from_descriptors`.
ORIENTATION_WEIGHT = 1e-1
#: :func:`fmap_from_descriptors` uses every this-many-th descriptor column: neighbouring WKS
#: energies are nearly the same function, and the commutativity term costs one operator each.
DESCRIPTOR_EVERY = 5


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


def _unit_columns(spectrum: Spectrum, descriptor: np.ndarray, every: int) -> np.ndarray:
    D = np.asarray(descriptor, dtype=np.float64)[:, ::every]
    norms = np.sqrt(spectrum.mass @ (D * D))
    return D / np.where(norms > 0, norms, 1.0)


def _commutativity_normal(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Normal matrix of ``sum_d ||C X_d - Y_d C||^2`` in column-major ``vec(C)``."""
    k = X.shape[1]
    eye = np.eye(k)
    # vec(C X) = (X^T kron I) vec(C), vec(Y C) = (I kron Y) vec(C)
    XXt, YtY = np.einsum("pab,pcb->ac", X, X), np.einsum("pba,pbc->ac", Y, Y)
    XY = np.tensordot(X, Y, axes=(0, 0)).transpose(0, 2, 1, 3).reshape(k * k, k * k)
    XtYt = np.tensordot(X.transpose(0, 2, 1), Y.transpose(0, 2, 1), axes=(0, 0))
    XtYt = XtYt.transpose(0, 2, 1, 3).reshape(k * k, k * k)
    return np.kron(XXt, eye) + np.kron(eye, YtY) - XY - XtYt


def _multiplication_operators(W: np.ndarray, D: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``X_d = Phi^T M diag(D[:, d]) Phi``, ``(p, k, k)``, with ``W = M Phi``."""
    return np.stack([(W * D[:, [d]]).T @ P for d in range(D.shape[1])])


def _orientation_operators(mesh, spectrum: Spectrum, D: np.ndarray, k: int) -> np.ndarray:
    """``O_d[i, j] = int phi_i <n x grad D_d, grad phi_j>`` on the triangles, ``(p, k, k)``."""
    from .geometry import face_areas, face_gradients, face_normals

    V, F = np.asarray(mesh.V, dtype=np.float64), np.asarray(mesh.F)
    P = spectrum.evecs[:, :k]
    grads = face_gradients(V, F, np.hstack([P, D]))                    # (m, 3, k + p)
    grad_p = grads[:, :, :k]
    turned = np.cross(face_normals(V, F)[:, :, None], grads[:, :, k:], axis=1)
    weights = P[F].mean(axis=1) * face_areas(V, F)[:, None]            # (m, k)
    return np.stack([weights.T @ np.einsum("mc,mck->mk", turned[:, :, d], grad_p)
                     for d in range(D.shape[1])])


def fmap_from_descriptors(source: Spectrum, source_descriptor: np.ndarray, target: Spectrum,
                          target_descriptor: np.ndarray, k: int = K_DESCRIPTORS,
                          laplacian_weight: float = LAPLACIAN_WEIGHT,
                          commutativity_weight: float = COMMUTATIVITY_WEIGHT,
                          every: int = DESCRIPTOR_EVERY, *, meshes: tuple | None = None,
                          orientation_weight: float = ORIENTATION_WEIGHT) -> np.ndarray:
    """The functional map that best preserves the descriptors (module notes).

    Parameters
    ----------
    source, target : Spectrum
        Eigenpairs of the two surfaces, at least ``k`` each.
    source_descriptor : (n1, K) float
        Per-vertex descriptor of the source.
    target_descriptor : (n2, K) float
        The same descriptor on the target.
    k : int
        Basis size, capped by the eigenpairs either spectrum carries.
    laplacian_weight, commutativity_weight : float
        ``w_L`` and ``w_D``, ``>= 0``.
    every : int
        Use every ``every``-th descriptor column, ``>= 1``.
    meshes : (Mesh, Mesh) or None
        The two surfaces, for the orientation term; skipped when None or when either is a
        point cloud.
    orientation_weight : float
        ``w_O``, ``>= 0``.

    Returns
    -------
    (k, k) float64
        Source coefficients to target coefficients.

    Raises
    ------
    ParameterError
        Descriptors of different widths, or a negative weight.

    See Also
    --------
    descriptor_fmaps : both directions at once.
    """
    s, t = _descriptor_problem(source, source_descriptor, target, target_descriptor, k,
                               laplacian_weight, commutativity_weight, every, meshes,
                               orientation_weight)
    return _fit_descriptor_fmap(s, t, laplacian_weight, commutativity_weight,
                                orientation_weight)


class _DescriptorTerms(NamedTuple):
    """What one surface contributes to :func:`fmap_from_descriptors`, in a ``k`` basis."""

    F: np.ndarray                  # (k, p) projected unit descriptor columns
    evals: np.ndarray              # (k,)
    X: np.ndarray | None           # (p, k, k) multiplication operators
    O: np.ndarray | None           # (p, k, k) orientation operators


def _descriptor_terms(spectrum: Spectrum, descriptor: np.ndarray, k: int, every: int,
                      mesh, multiplication: bool) -> _DescriptorTerms:
    D = _unit_columns(spectrum, descriptor, every)
    P = spectrum.evecs[:, :k]
    W = P * spectrum.mass[:, None]
    return _DescriptorTerms(F=W.T @ D, evals=spectrum.evals[:k],
                            X=_multiplication_operators(W, D, P) if multiplication else None,
                            O=None if mesh is None else _orientation_operators(mesh, spectrum,
                                                                               D, k))


def _fit_descriptor_fmap(s: _DescriptorTerms, t: _DescriptorTerms, laplacian_weight: float,
                         commutativity_weight: float, orientation_weight: float) -> np.ndarray:
    """The least-squares functional map from the terms of its source ``s`` and target ``t``."""
    k = s.F.shape[0]
    # column-major vec(C): vec(C F1) = (F1^T kron I) vec(C)
    t_f = np.sum(s.F * s.F) / k                    # mean diagonal of kron(F1 F1^T, I)
    normal = np.kron(s.F @ s.F.T, np.eye(k)) / t_f
    rhs = (t.F @ s.F.T).ravel(order="F") / t_f
    lap = ((t.evals[:, None] - s.evals[None, :]) ** 2).ravel(order="F")
    if laplacian_weight > 0 and lap.sum() > 0:
        normal[np.diag_indices_from(normal)] += laplacian_weight * lap / lap.mean()
    for weight, X, Y in ((commutativity_weight, s.X, t.X), (orientation_weight, s.O, t.O)):
        if weight > 0 and X is not None and Y is not None:
            comm = _commutativity_normal(X, Y)
            scale = np.trace(comm) / (k * k)
            if scale > 0:
                normal += weight * comm / scale
    # a symmetric surface leaves directions of (almost) zero energy: a tiny ridge picks the
    # least-norm solution among them
    normal[np.diag_indices_from(normal)] += 1e-9
    c = np.linalg.solve(normal, rhs)
    return c.reshape((k, k), order="F")


def _descriptor_problem(source: Spectrum, source_descriptor: np.ndarray, target: Spectrum,
                        target_descriptor: np.ndarray, k: int, laplacian_weight: float,
                        commutativity_weight: float, every: int, meshes: tuple | None,
                        orientation_weight: float, n_threads: int | None = 1
                        ) -> tuple[_DescriptorTerms, _DescriptorTerms]:
    """The checked inputs of :func:`fmap_from_descriptors` as the terms of its two surfaces
    (computed side by side with ``n_threads``)."""
    D1 = np.asarray(source_descriptor, dtype=np.float64)
    D2 = np.asarray(target_descriptor, dtype=np.float64)
    if D1.ndim != 2 or D2.ndim != 2 or D1.shape[1] != D2.shape[1]:
        raise ParameterError(f"descriptors must have the same columns, got {D1.shape} and "
                             f"{D2.shape}")
    if min(laplacian_weight, commutativity_weight, orientation_weight) < 0 or int(every) < 1:
        raise ParameterError("weights must be >= 0 and every >= 1")
    k = min(int(k), source.evecs.shape[1], target.evecs.shape[1])
    oriented = (orientation_weight > 0 and meshes is not None
                and all(len(np.asarray(m.F)) for m in meshes))
    m1, m2 = meshes if oriented else (None, None)
    mult = commutativity_weight > 0
    s, t = side_by_side([lambda: _descriptor_terms(source, D1, k, int(every), m1, mult),
                         lambda: _descriptor_terms(target, D2, k, int(every), m2, mult)],
                        n_threads)
    return s, t


def descriptor_fmaps(source: Spectrum, source_descriptor: np.ndarray, target: Spectrum,
                     target_descriptor: np.ndarray, k: int = K_DESCRIPTORS,
                     laplacian_weight: float = LAPLACIAN_WEIGHT,
                     commutativity_weight: float = COMMUTATIVITY_WEIGHT,
                     every: int = DESCRIPTOR_EVERY, *, meshes: tuple | None = None,
                     orientation_weight: float = ORIENTATION_WEIGHT,
                     n_threads: int | None = 1) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fmap_from_descriptors` from the source to the target and back, each surface's
    operators computed once.

    Parameters
    ----------
    source, target, source_descriptor, target_descriptor, k, laplacian_weight, \
commutativity_weight, every, meshes, orientation_weight
        As for :func:`fmap_from_descriptors`.
    n_threads : int or None
        Threads for the two surfaces' operators and the two fits, which are independent
        (the same maps with any count; None: the machine's cores).

    Returns
    -------
    forward : (k, k) float64
        ``fmap_from_descriptors(source, ..., target, ...)``.
    backward : (k, k) float64
        ``fmap_from_descriptors(target, ..., source, ...)``.

    Raises
    ------
    ParameterError
        Descriptors of different widths, or a negative weight.
    """
    s, t = _descriptor_problem(source, source_descriptor, target, target_descriptor, k,
                               laplacian_weight, commutativity_weight, every, meshes,
                               orientation_weight, n_threads)
    weights = (laplacian_weight, commutativity_weight, orientation_weight)
    forward, backward = side_by_side([lambda: _fit_descriptor_fmap(s, t, *weights),
                                      lambda: _fit_descriptor_fmap(t, s, *weights)], n_threads)
    return forward, backward


def nearest_rows(query: np.ndarray, reference: np.ndarray, chunk: int = 128) -> np.ndarray:
    """Index of the nearest row of ``reference`` (Euclidean) for every row of ``query``.

    Exhaustive, in blocks of ``chunk`` query rows: spectral coordinates have tens of
    dimensions, where tree searches visit most of the points anyway. The scores
    ``|r|^2 - 2 q.r`` are screened in single precision (twice the matrix-product speed),
    with a rigorous bound on their rounding error; a query whose screen leaves more than one
    candidate within twice that bound of its best is decided on the candidates' scores in
    double precision, so the result is the double-precision nearest row.

    Parameters
    ----------
    query : (q, d) float
    reference : (r, d) float
    chunk : int
        Query rows per block: small blocks of scores stay in cache for the three passes
        over them (minimum, screen, count), large ones go through main memory.

    Returns
    -------
    (q,) int64
        Ties go to the lowest index.
    """
    query = np.asarray(query, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    sq = np.einsum("ij,ij->i", reference, reference)
    out = np.empty(len(query), dtype=np.int64)
    if len(query) == 0:
        return out
    d = reference.shape[1]
    # -2 r is exact in binary; the rounding of a single-precision score is at most
    # u ((2d + 6) |q| max|r| + 2 max|r|^2) (the inputs' rounding, a length-d dot product in
    # any order, with or without FMA, the rounding of |r|^2 and of the sum): the exact best
    # lies within twice that of the screen's best, and the threshold's own rounding in
    # single precision adds u (2 |q| max|r| + max|r|^2)
    u = float(np.finfo(np.float32).eps) / 2
    ref32 = np.ascontiguousarray((-2.0 * reference).T, dtype=np.float32)
    sq32 = sq.astype(np.float32)
    rmax, sqmax = float(np.sqrt(sq.max(initial=0.0))), float(sq.max(initial=0.0))
    qnorm = np.sqrt(np.einsum("ij,ij->i", query, query))
    slack = 1.01 * u * ((4 * d + 20) * qnorm * rmax + 6.0 * sqmax)
    for s in range(0, len(query), chunk):
        rows = slice(s, s + chunk)
        block = query[rows].astype(np.float32) @ ref32
        block += sq32
        best = np.argmin(block, axis=1)
        level = block[np.arange(len(best)), best] + slack[rows].astype(np.float32)
        near = block <= level[:, None]
        ambiguous = np.flatnonzero(np.count_nonzero(near, axis=1) > 1)
        for i in ambiguous:
            cand = np.flatnonzero(near[i])
            exact = sq[cand] - 2.0 * (reference[cand] @ query[s + i])
            best[i] = cand[np.argmin(exact)]
        out[rows] = best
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


def _target_to_source(C: np.ndarray, P1: np.ndarray, P2: np.ndarray, fitted: bool) -> np.ndarray:
    """The point map of ``C`` (``k`` wide) for the rows of ``P2``: by nearest image while ``C``
    is a start, far from orthogonal; by pull-back once it is fitted to a point map."""
    k = C.shape[0]
    if fitted:
        return nearest_rows(P2[:, :k] @ C, P1[:, :k])
    return nearest_rows(P2[:, :k], P1[:, :k] @ C.T)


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
    fitted = False
    while k < k_end:
        p21 = _target_to_source(C, P1, P2[sub], fitted)
        k = min(k + step, k_end)
        # Least squares on the sample: the sampled rows of the basis are not orthonormal.
        C = np.linalg.lstsq(P2[sub, :k], P1[p21, :k], rcond=None)[0]
        fitted = True
    return ZoomOut(C=C, backward=_target_to_source(C, P1, P2, fitted))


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
    size = _descriptor_projections(spectrum, descriptor, k)
    return np.where(size < odd_fraction * size.max(), -1.0, 1.0)


def _descriptor_projections(spectrum: Spectrum, descriptor: np.ndarray, k: int) -> np.ndarray:
    """``||phi_l^T M D||`` over the descriptor's columns, for the first ``k`` eigenfunctions."""
    P = spectrum.evecs[:, :k] * spectrum.mass[:, None]
    return np.linalg.norm(P.T @ np.asarray(descriptor, dtype=np.float64), axis=1)


#: Sign patterns :func:`symmetry_sign_candidates` keeps while it adds eigenfunctions.
SIGN_BEAM = 6
#: Vertices whose signed embedding scores a sign pattern there (drawn once with the seed).
SIGN_SAMPLES = 100
#: At most this many vertices make the embedding those samples are matched against.
SIGN_REFERENCE = 1500
#: :func:`self_symmetry` refines by ZoomOut every candidate whose map of the patch centres
#: is within this factor of the best one's defect, and judges those maps again.
SIGN_TIE = 1.25


def symmetry_sign_candidates(spectrum: Spectrum, descriptor: np.ndarray, k: int = K_START,
                             beam: int = SIGN_BEAM, samples: int = SIGN_SAMPLES,
                             seed: int = 0) -> np.ndarray:
    """Candidate signs of the first ``k`` eigenfunctions under an intrinsic symmetry.

    Under an intrinsic reflective symmetry ``s`` with ``phi_i o s = e_i phi_i``, the signed
    spectral embedding ``x -> (e_i phi_i(x))_i`` of every vertex is the embedding of its
    mirror image, so it lands on (near) the embedding of some vertex [OSG08]. A beam search
    adds the eigenfunctions in the order of their eigenvalues and keeps the ``beam`` sign
    patterns under which ``samples`` vertices, signed, lie nearest to the embedding of the
    surface (mean squared nearest-neighbour distance over the functions added so far). All
    signs ``+1``, the identity, would fit exactly; it is ruled out by making odd the
    eigenfunction, among the first five non-constant ones, with the least descriptor
    projection (:func:`symmetry_signs`: an intrinsic descriptor is even, so its projection on
    an odd eigenfunction vanishes); a surface whose first five non-constant eigenfunctions
    are all even under its symmetry has no right pattern in the beam. The last row is
    :func:`symmetry_signs`' own estimate with that eigenfunction held odd too, which is right
    where the surface is close to symmetric and its odd eigenfunctions stand out, but on
    bodies in asymmetric poses calls several even eigenfunctions odd.

    Parameters
    ----------
    spectrum : Spectrum
        Eigenpairs, at least ``k >= 2``.
    descriptor : (n, K) float
        Per-vertex intrinsic descriptor (WKS or HKS).
    k : int
        Number of eigenfunctions.
    beam : int
        Patterns kept per step, ``>= 1``.
    samples : int
        Vertices that score a pattern.
    seed : int
        Seed of the draw of those vertices (and of the reference vertices of a large surface).

    Returns
    -------
    (m, k) float64
        ``+1`` / ``-1`` rows, the beam's best first, then :func:`symmetry_signs`' (with the
        held eigenfunction odd); ``m <= beam + 1``. No row is all ``+1``.

    Raises
    ------
    ParameterError
        ``k < 2``, ``beam < 1`` or ``samples < 1``.
    """
    if k < 2 or beam < 1 or samples < 1:
        raise ParameterError(f"need k >= 2, beam >= 1 and samples >= 1, got k={k}, "
                             f"beam={beam}, samples={samples}")
    E = np.asarray(spectrum.evecs[:, :k], dtype=np.float64)
    n = E.shape[0]
    size = _descriptor_projections(spectrum, descriptor, k)
    odd = 1 + int(np.argmin(size[1:min(k, 6)]))
    rng = np.random.default_rng(seed)
    query = rng.choice(n, min(samples, n), replace=False)
    ref = np.sort(rng.choice(n, SIGN_REFERENCE, replace=False)) if n > SIGN_REFERENCE else \
        np.arange(n)
    # float32 squared distances from each signed sample to each reference vertex, summed
    # over the functions added so far, one array per kept pattern
    Q, R = E[query].astype(np.float32), E[ref].astype(np.float32)
    kept = [(np.ones(1), np.zeros((len(query), len(ref)), dtype=np.float32))]
    for j in range(1, k):
        q, r = Q[:, j][:, None], R[:, j][None, :]
        grown = []
        for signs, D in kept:
            for e in ((-1.0,) if j == odd else (1.0, -1.0)):
                Dj = D + (e * q - r) ** 2
                grown.append((float(Dj.min(axis=1).mean()), len(grown), np.append(signs, e), Dj))
        grown.sort(key=lambda g: g[:2])
        kept = [(g[2], g[3]) for g in grown[:beam]]
    plain = symmetry_signs(spectrum, descriptor, k)
    plain[odd] = -1.0      # never the identity, which fixes every vertex and so no defect
    return np.stack([signs for signs, _ in kept] + [plain])


def centre_distortion(D1: np.ndarray, D2: np.ndarray, back: np.ndarray,
                      fore: np.ndarray, weights: np.ndarray | None = None) -> float:
    """How far point maps between two surfaces are from inverse isometries, at their centres.

    ``mean_ij |D1[i, back_j] - D2[j, fore_i]| / mean_ij D1[i, back_j]``, or with ``weights``
    ``w`` the same with both means weighted by ``w_ij``.

    Parameters
    ----------
    D1 : (N1, n1) float
        Geodesic distances from the source's patch centres ``c_i`` to every source vertex.
    D2 : (N2, n2) float
        The same on the target, from its centres ``c'_j``.
    back : (N2,) int
        ``t(c'_j)``: the source vertex each target centre is sent to.
    fore : (N1,) int
        ``f(c_i)``: the target vertex each source centre is sent to.
    weights : (N1, N2) float, optional
        Non-negative weights of the pairs of centres; None: equal.

    Returns
    -------
    float
    """
    d1 = np.asarray(D1)[:, back]
    d2 = np.asarray(D2)[:, fore].T
    if weights is None:
        return float(np.mean(np.abs(d1 - d2)) / max(float(np.mean(d1)), 1e-300))
    w = np.asarray(weights, dtype=np.float64)
    return float((w * np.abs(d1 - d2)).sum() / max(float((w * d1).sum()), 1e-300))


def self_symmetry(spectrum: Spectrum, descriptor: np.ndarray, centers: np.ndarray,
                  center_distances: np.ndarray) -> np.ndarray:
    """A vertex map of a surface onto itself that follows its intrinsic symmetry.

    Each sign pattern of :func:`symmetry_sign_candidates` maps the patch centres ``c_i`` to
    the vertices nearest to their signed embeddings, ``s(c_i)``; an intrinsic reflective
    symmetry is an isometric involution, so ``d(c_i, s(c_j)) = d(s(c_i), s(s(c_j))) =
    d(c_j, s(c_i))``, and the pattern whose map departs least from that,
    ``mean_ij |d(c_i, s(c_j)) - d(c_j, s(c_i))| / mean_ij d(c_i, s(c_j))`` (geodesic
    distances from the centres), is kept, and the map is ZoomOut (:func:`zoomout`) from its
    diagonal functional map. Patterns that differ in eigenfunctions of small amplitude can
    send the centres to the same vertices: every pattern within :data:`SIGN_TIE` of the
    least defect is refined by ZoomOut and judged again by the same defect. On a surface
    without such a symmetry the result is merely some self-map; its users weigh it by what
    it explains.

    Parameters
    ----------
    spectrum : Spectrum
        Eigenpairs, at least :data:`K_START`.
    descriptor : (n, K) float
        Per-vertex intrinsic descriptor.
    centers : (N,) int
        Vertices (the patch centres) the candidates are judged on.
    center_distances : (N, n) float
        Geodesic distances from each of them to every vertex.

    Returns
    -------
    (n,) int64
        Image of every vertex (read-only: the result is remembered, by the values of its
        inputs, for the :data:`SYMMETRIES_KEPT` surfaces used last, since mapping one source
        to many targets asks for it once per map).

    Raises
    ------
    ParameterError
        ``center_distances`` not ``(len(centers), n)``.
    """
    descriptor = np.asarray(descriptor, dtype=np.float64)
    centers = np.asarray(centers, dtype=np.int64)
    D = np.asarray(center_distances, dtype=np.float64)
    if D.shape != (len(centers), spectrum.evecs.shape[0]):
        raise ParameterError(f"centre distances must be ({len(centers)}, "
                             f"{spectrum.evecs.shape[0]}), got {D.shape}")
    key = arrays_sha256(dict(evals=spectrum.evals, evecs=spectrum.evecs, mass=spectrum.mass,
                             descriptor=descriptor, centers=centers, distances=D))
    out = _symmetries.get(key)
    if out is None:
        def defect(images: np.ndarray) -> float:
            # the map on both sides: |d(c_i, s(c_j)) - d(c_j, s(c_i))|
            return centre_distortion(D, D, images, images)

        k = min(K_START, spectrum.evecs.shape[1])
        E = spectrum.evecs[:, :k]
        found = symmetry_sign_candidates(spectrum, descriptor, k)
        found = found[np.sort(np.unique(found, axis=0, return_index=True)[1])]
        quick = np.array([defect(nearest_rows(E[centers] * signs, E)) for signs in found])
        close = np.flatnonzero(quick <= SIGN_TIE * quick.min())
        maps = [zoomout(np.diag(found[i]), spectrum, spectrum).backward for i in close]
        # ties keep the beam's order
        out = maps[int(np.argmin([defect(m[centers]) for m in maps]))] if len(maps) > 1 \
            else maps[0]
        out.flags.writeable = False
        _symmetries.put(key, out, SYMMETRIES_KEPT)
    return out


#: Surfaces whose :func:`self_symmetry` is remembered (an ``(n,)`` vertex map each).
SYMMETRIES_KEPT = 16
_symmetries = Memo()
