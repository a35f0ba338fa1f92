"""Laplace-Beltrami operator and its low spectrum.

The cotangent Laplacian and lumped mass matrix come from :mod:`robust_laplacian` (Sharp & Crane
2020, "A Laplacian for Nonmanifold Triangle Meshes"), which stays well behaved on non-manifold
and poorly shaped input thanks to intrinsic Delaunay refinement and mollification. For a point
cloud (no triangles) the same library builds the operator from a local Delaunay triangulation of
each point's nearest neighbours in its tangent plane (:func:`point_cloud_laplacian`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from .errors import ParameterError, SoftmapsError
from .params import DEFAULT_N_EIGS
from .validate import check_int, renamed


@dataclass(frozen=True, eq=False)
class Spectrum:
    """Generalised eigenpairs ``L phi = lambda M phi`` in increasing order.

    Attributes
    ----------
    evals : (k,) float64
        Eigenvalues, ``evals[0] ~ 0`` for a closed connected surface.
    evecs : (n, k) float64
        Eigenvectors, ``M``-orthonormal (``evecs.T @ M @ evecs = I``).
    mass : (n,) float64
        Diagonal of the lumped mass matrix ``M`` (vertex areas).
    """

    evals: np.ndarray
    evecs: np.ndarray
    mass: np.ndarray


def laplacian(V: np.ndarray, F: np.ndarray) -> tuple[sp.csr_matrix, sp.dia_matrix]:
    """Cotangent Laplacian and lumped mass matrix of a triangle mesh.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int
        Triangles.

    Returns
    -------
    L : (n, n) scipy.sparse.csr_matrix
        Stiffness matrix, positive semi-definite.
    M : (n, n) scipy.sparse.dia_matrix
        Diagonal lumped mass matrix (vertex areas).
    """
    import robust_laplacian

    L, M = robust_laplacian.mesh_laplacian(np.ascontiguousarray(V), np.ascontiguousarray(F))
    return sp.csr_matrix(L), sp.dia_matrix(M)


def point_cloud_laplacian(V: np.ndarray, n_neighbors: int = 30
                          ) -> tuple[sp.csr_matrix, sp.dia_matrix]:
    """Laplacian and lumped mass matrix of a point cloud (robust_laplacian's point-cloud
    operator: the cotangent Laplacian of the "tufted" intrinsic mesh glued from local
    Delaunay triangulations of each point's ``n_neighbors`` nearest neighbours).

    Parameters
    ----------
    V : (n, 3) float64
        Points, pairwise distinct, ``n > n_neighbors``.
    n_neighbors : int, default 30
        Neighbours per point (the library's default).

    Returns
    -------
    L : (n, n) scipy.sparse.csr_matrix
        Stiffness matrix, positive semi-definite.
    M : (n, n) scipy.sparse.dia_matrix
        Diagonal lumped mass matrix (point areas).

    Raises
    ------
    ParameterError
        ``n_neighbors`` is not an integer ``>= 2`` below the point count.
    """
    import robust_laplacian

    n_neighbors = check_int("n_neighbors", n_neighbors, 2)
    if n_neighbors >= len(V):
        raise ParameterError(f"n_neighbors ({n_neighbors}) must be below the point count "
                             f"({len(V)})")
    L, M = robust_laplacian.point_cloud_laplacian(np.ascontiguousarray(V, dtype=np.float64),
                                                  n_neighbors=n_neighbors)
    return sp.csr_matrix(L), sp.dia_matrix(M)


def _shift_invert(L: sp.spmatrix, M: sp.spmatrix, sigma: float) -> sla.LinearOperator:
    """``(L - sigma M)^-1`` as an operator, factorised once.

    ``eigsh`` would factorise with SuperLU's default column ordering (COLAMD), which ignores
    the symmetry; the minimum-degree ordering of ``A^T + A`` in symmetric mode fills about
    half as many entries on Laplacians, so each of ARPACK's solves is cheaper (same
    eigenpairs to rounding).
    """
    lu = sla.splu((L - sigma * M).tocsc(), permc_spec="MMD_AT_PLUS_A",
                  options=dict(SymmetricMode=True))
    return sla.LinearOperator(L.shape, matvec=lu.solve, dtype=np.float64)


def eigenpairs(L: sp.spmatrix, M: sp.spmatrix, n_eigs: int = DEFAULT_N_EIGS, *,
               sigma: float = -1e-6, k: int | None = None) -> Spectrum:
    """The ``n_eigs`` smallest generalised eigenpairs ``L phi = lambda M phi``.

    Shift-invert Lanczos (ARPACK) from a fixed start vector, so the result is deterministic;
    each eigenvector's sign is fixed (largest-magnitude entry positive).

    Parameters
    ----------
    L, M : (n, n) sparse
        Stiffness (positive semi-definite) and diagonal mass matrix.
    n_eigs : int
        Number of eigenpairs ``k``, ``1 <= k < n - 1``.
    sigma : float
        Shift; slightly negative so that ``L - sigma M`` is positive definite.
    k : int, optional
        Deprecated alias of ``n_eigs``.

    Returns
    -------
    Spectrum
        ``evals`` ``(k,)``, ``evecs`` ``(n, k)``, ``mass`` ``(n,)``.

    Raises
    ------
    ParameterError
        ``n_eigs`` out of range.
    SoftmapsError
        ARPACK did not converge.
    """
    n_eigs = renamed("eigenpairs", "n_eigs", n_eigs, "k", k, DEFAULT_N_EIGS)
    n = L.shape[0]
    n_eigs = check_int("n_eigs", n_eigs, 1)
    if n_eigs >= n - 1:
        raise ParameterError(f"n_eigs ({n_eigs}) must be below the vertex count - 1 ({n - 1})")
    # A fixed start vector makes ARPACK (and so the whole pipeline) deterministic.
    v0 = np.ones(n) / np.sqrt(n)
    # One BLAS thread: ARPACK's small dense products gain nothing from more, and on a busy
    # machine a second BLAS thread makes the decomposition several times slower.
    from threadpoolctl import threadpool_limits

    L = L.tocsc()
    M = M.tocsc()
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            evals, evecs = sla.eigsh(L, k=n_eigs, M=M, sigma=sigma, which="LM", v0=v0,
                                     OPinv=_shift_invert(L, M, sigma))
    except (sla.ArpackNoConvergence, RuntimeError) as exc:
        raise SoftmapsError(f"eigen-decomposition failed: {exc}") from None
    order = np.argsort(evals)
    evals = np.maximum(evals[order], 0.0)
    evecs = evecs[:, order]
    idx = np.argmax(np.abs(evecs), axis=0)
    evecs = evecs * np.sign(evecs[idx, np.arange(n_eigs)])
    return Spectrum(evals=evals, evecs=evecs, mass=np.asarray(M.diagonal()).copy())


def spectrum(V: np.ndarray, F: np.ndarray, n_eigs: int = DEFAULT_N_EIGS, *,
             k: int | None = None, n_neighbors: int = 30) -> Spectrum:
    """Laplacian of a mesh or point cloud and its ``n_eigs`` smallest eigenpairs in one call.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int
        Triangles; ``(0, 3)`` for a point cloud (:func:`point_cloud_laplacian`).
    n_eigs : int
        Number of eigenpairs ``k`` (see :func:`eigenpairs`).
    k : int, optional
        Deprecated alias of ``n_eigs``.
    n_neighbors : int, default 30
        Point clouds only: neighbours per point of the Laplacian.

    Returns
    -------
    Spectrum
        ``evals`` ``(k,)``, ``evecs`` ``(n, k)``, ``mass`` ``(n,)``.
    """
    n_eigs = renamed("spectrum", "n_eigs", n_eigs, "k", k, DEFAULT_N_EIGS)
    if len(F) == 0:
        L, M = point_cloud_laplacian(V, n_neighbors)
    else:
        L, M = laplacian(V, F)
    return eigenpairs(L, M, n_eigs)
