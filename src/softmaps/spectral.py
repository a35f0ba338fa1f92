"""Laplace-Beltrami operator and its low spectrum.

The cotangent Laplacian and lumped mass matrix come from :mod:`robust_laplacian` (Sharp & Crane
2020, "A Laplacian for Nonmanifold Triangle Meshes"), which stays well behaved on non-manifold
and poorly shaped input thanks to intrinsic Delaunay refinement and mollification.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from .errors import ParameterError, SoftmapsError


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
    """Cotangent Laplacian ``L`` (positive semi-definite, ``(n, n)``) and lumped mass ``M``.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int
    """
    import robust_laplacian

    L, M = robust_laplacian.mesh_laplacian(np.ascontiguousarray(V), np.ascontiguousarray(F))
    return sp.csr_matrix(L), sp.dia_matrix(M)


def eigenpairs(
    L: sp.spmatrix, M: sp.spmatrix, k: int = 100, *, sigma: float = -1e-6
) -> Spectrum:
    """The ``k`` smallest generalised eigenpairs by shift-invert Lanczos.

    Parameters
    ----------
    L, M : (n, n) sparse
        Stiffness (positive semi-definite) and diagonal mass matrix.
    k : int
        Number of eigenpairs, ``1 <= k < n``.
    sigma : float
        Shift; slightly negative so that ``L - sigma M`` is positive definite.
    """
    n = L.shape[0]
    if not isinstance(k, (int, np.integer)) or k < 1:
        raise ParameterError(f"number of eigenpairs must be a positive integer, got {k!r}")
    if k >= n - 1:
        raise ParameterError(f"number of eigenpairs ({k}) must be below the vertex count - 1 ({n - 1})")
    # A fixed start vector makes ARPACK (and so the whole pipeline) deterministic.
    v0 = np.ones(n) / np.sqrt(n)
    try:
        evals, evecs = sla.eigsh(L.tocsc(), k=k, M=M.tocsc(), sigma=sigma, which="LM", v0=v0)
    except (sla.ArpackNoConvergence, RuntimeError) as exc:
        raise SoftmapsError(f"eigen-decomposition failed: {exc}") from None
    order = np.argsort(evals)
    evals = np.maximum(evals[order], 0.0)
    evecs = evecs[:, order]
    # Fix each eigenvector's sign (largest-magnitude entry positive) for reproducibility.
    idx = np.argmax(np.abs(evecs), axis=0)
    evecs = evecs * np.sign(evecs[idx, np.arange(k)])
    return Spectrum(evals=evals, evecs=evecs, mass=np.asarray(M.diagonal()).copy())


def spectrum(V: np.ndarray, F: np.ndarray, k: int = 100) -> Spectrum:
    """Laplacian and its ``k`` smallest eigenpairs in one call."""
    L, M = laplacian(V, F)
    return eigenpairs(L, M, k)
