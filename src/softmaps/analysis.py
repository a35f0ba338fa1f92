"""Linear-algebraic analysis of soft maps (paper §5): SVD bases, low-rank maps, collections.

Direction: for a map ``A`` ``(N1, N2)`` (rows = source patches), the *source* basis spans the
columns of ``A`` (vectors on the source patches, ``R^N1``) and the *target* basis spans its rows
(``R^N2``). Every basis is orthonormal and its first vector is the uniform vector
``1 / sqrt(N)``, so that it can always represent probability distributions (§5.1).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from .errors import ParameterError


@dataclass(frozen=True, eq=False)
class Basis:
    """An orthonormal basis on one surface's patches.

    Attributes
    ----------
    vectors : (N, r) float64
        Orthonormal columns; column 0 is uniform, the others are the left singular vectors of
        the centred data in decreasing order of singular value.
    singular_values : (r - 1,) float64
        Singular values of the centred data belonging to columns 1..r-1 (Figure 7).
    """

    vectors: np.ndarray
    singular_values: np.ndarray

    @property
    def size(self) -> int:
        return int(self.vectors.shape[1])

    def first(self, k: int) -> np.ndarray:
        """The first ``k`` vectors ``(N, k)`` (uniform included)."""
        if not isinstance(k, (int, np.integer)) or k < 1:
            raise ParameterError(f"k must be a positive integer, got {k!r}")
        if k > self.size:
            raise ParameterError(f"k = {k} exceeds the basis size {self.size} (the data's rank + 1)")
        return self.vectors[:, :k]


def basis_from_columns(X: np.ndarray, rtol: float = 1e-10) -> Basis:
    """Basis of the column space of ``X`` ``(N, m)`` with the uniform vector first.

    The uniform direction is projected out of the columns, the remainder decomposed by SVD
    (the steps of PCA), and the uniform vector put in front; directions with singular value
    below ``rtol`` times the largest are dropped.
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.size == 0 or not np.all(np.isfinite(X)):
        raise ParameterError("basis needs a finite, non-empty 2-d array")
    N = X.shape[0]
    u = np.full((N, 1), 1.0 / np.sqrt(N))
    Xc = X - u @ (u.T @ X)
    U, s, _ = np.linalg.svd(Xc, full_matrices=False)
    keep = s > rtol * max(s[0] if len(s) else 0.0, np.finfo(float).tiny)
    U, s = U[:, keep], s[keep]
    # Fix signs (largest entry positive) so bases are reproducible.
    idx = np.argmax(np.abs(U), axis=0)
    U = U * np.sign(U[idx, np.arange(U.shape[1])])
    return Basis(vectors=np.hstack([u, U]), singular_values=s)


@dataclass(frozen=True, eq=False)
class MapBases:
    """The two SVD bases of one map: ``source`` on the rows' index set, ``target`` on columns'."""

    source: Basis
    target: Basis


def map_bases(A: np.ndarray) -> MapBases:
    """SVD bases of one soft map (§5.1): source from A's columns, target from its rows."""
    A = np.asarray(A, dtype=np.float64)
    return MapBases(source=basis_from_columns(A), target=basis_from_columns(A.T))


def project(A: np.ndarray, source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``S S^T A T T^T``: the map expressed in the spans of ``source`` ``(N1, k1)`` and
    ``target`` ``(N2, k2)`` orthonormal columns. Entries may be negative; see
    :func:`to_probability`."""
    return source @ (source.T @ A @ target) @ target.T


def low_rank(A: np.ndarray, k: int, bases: MapBases | None = None) -> np.ndarray:
    """Projection of ``A`` onto the first ``k`` vectors of its source and target bases (Fig. 8)."""
    bases = bases or map_bases(A)
    return project(A, bases.source.first(min(k, bases.source.size)),
                   bases.target.first(min(k, bases.target.size)))


def low_rank_errors(A: np.ndarray, ks: Sequence[int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Relative Frobenius error ``||A - A_k|| / ||A||`` for each ``k`` (non-increasing in k).

    Returns ``(ks, errors)``; ``ks`` defaults to ``1 .. max basis size``.
    """
    bases = map_bases(A)
    kmax = max(bases.source.size, bases.target.size)
    ks = np.arange(1, kmax + 1) if ks is None else np.asarray(ks, dtype=int)
    if (ks < 1).any():
        raise ParameterError("k must be >= 1")
    if (ks > kmax).any():
        raise ParameterError(f"k exceeds the largest basis size {kmax} (the map's rank + 1)")
    norm = np.linalg.norm(A)
    errs = np.array([np.linalg.norm(A - low_rank(A, int(k), bases)) / norm for k in ks])
    return ks, errs


def normalise_rows(A: np.ndarray) -> np.ndarray:
    """Rows of ``A`` scaled to sum 1; a row without mass becomes uniform (it says nothing)."""
    A = np.asarray(A, dtype=np.float64)
    s = A.sum(axis=1, keepdims=True)
    return np.divide(A, s, out=np.full_like(A, 1.0 / A.shape[1]), where=s > 0)


def to_probability(A: np.ndarray) -> np.ndarray:
    """Clip negative entries of a projected map and renormalise it to sum 1."""
    P = np.maximum(np.asarray(A, dtype=np.float64), 0.0)
    total = P.sum()
    if total <= 0:
        raise ParameterError("projected map has no positive mass")
    return P / total


MapCollection = Mapping[tuple[str, str], np.ndarray]


def _shape_names(maps: MapCollection) -> list[str]:
    names = sorted({s for s, _ in maps} | {t for _, t in maps})
    return names


def collection_bases(maps: MapCollection, k: int | None = None, *,
                     skip_missing: bool = False) -> dict[str, Basis]:
    """Probabilistic bases of a shape collection (§5.2).

    For each shape ``s``, the columns of all its outgoing maps ``maps[(s, t)]``, ``t != s``, are
    concatenated, the uniform vector projected out, and the result decomposed by SVD. Self maps
    are left out (their exactly matching descriptors favour the identity).

    Parameters
    ----------
    maps : mapping ``(source name, target name) -> (N_s, N_t)`` probability matrix
    k : int, optional
        Keep only the first ``k`` vectors of each basis.
    skip_missing : bool
        Leave out shapes that have no outgoing map to another shape (e.g. a partial pair list)
        instead of raising.
    """
    names = _shape_names(maps)
    if len(names) < 2:
        raise ParameterError("a collection needs at least two shapes")
    out = {}
    for s in names:
        blocks = [np.asarray(A, dtype=np.float64) for (a, t), A in sorted(maps.items())
                  if a == s and t != s]
        if not blocks:
            if skip_missing:
                continue
            raise ParameterError(f"shape {s!r} has no outgoing map to another shape")
        if len({b.shape[0] for b in blocks}) != 1:
            raise ParameterError(f"maps from {s!r} disagree on its number of patches")
        b = basis_from_columns(np.hstack(blocks))
        if k is not None:
            b = Basis(b.first(min(k, b.size)), b.singular_values[: max(0, min(k, b.size) - 1)])
        out[s] = b
    return out


def projection_errors(maps: MapCollection, bases: Mapping[str, Basis],
                      k: int | None = None) -> tuple[list[str], np.ndarray]:
    """Relative L2 error of every map projected onto its shapes' collection bases (Fig. 9d).

    Returns the shape names and an ``(n, n)`` matrix, ``nan`` where no map is given.
    """
    names = _shape_names(maps)
    index = {n: i for i, n in enumerate(names)}
    E = np.full((len(names), len(names)), np.nan)
    for (s, t), A in maps.items():
        A = np.asarray(A, dtype=np.float64)
        S = bases[s].vectors if k is None else bases[s].first(min(k, bases[s].size))
        T = bases[t].vectors if k is None else bases[t].first(min(k, bases[t].size))
        E[index[s], index[t]] = np.linalg.norm(A - project(A, S, T)) / np.linalg.norm(A)
    return names, E


def varimax(B: np.ndarray, *, max_iter: int = 500, tol: float = 1e-10) -> np.ndarray:
    """Rotate orthonormal columns ``B`` ``(N, k)`` to maximise the variance of their squared
    entries (Kaiser's varimax), giving spatially localised vectors with the same span.

    This is the "untangling" of §5.2 done with a classical rotation criterion rather than the
    sparse method of [SBCBG11]; the rotation is orthogonal, so the span is unchanged.
    """
    B = np.asarray(B, dtype=np.float64)
    N, k = B.shape
    R = np.eye(k)
    last = 0.0
    for _ in range(max_iter):
        L = B @ R
        G = B.T @ (L**3 - L @ np.diag((L**2).sum(axis=0)) / N)
        U, s, Vt = np.linalg.svd(G)
        R = U @ Vt
        if s.sum() < last * (1 + tol):
            break
        last = s.sum()
    L = B @ R
    idx = np.argmax(np.abs(L), axis=0)
    return L * np.sign(L[idx, np.arange(k)])


def untangle(basis: Basis, k: int | None = None) -> np.ndarray:
    """Varimax-untangled first ``k`` vectors of a basis ``(N, k)`` (same span, localised)."""
    return varimax(basis.first(k or basis.size))
