"""Linear-algebraic analysis of soft maps (paper §5): SVD bases, low-rank maps, collections.

Direction: for a map ``A`` ``(N1, N2)`` (rows = source patches), the *source* basis spans the
columns of ``A`` (vectors on the source patches, ``R^N1``) and the *target* basis spans its rows
(``R^N2``). Every basis is orthonormal and its first vector is the uniform vector
``1 / sqrt(N)``, so that it can always represent probability distributions (§5.1).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, NamedTuple, Sequence

import numpy as np

from .errors import ParameterError
from .validate import check_bool, check_float, check_int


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
        """Number of basis vectors ``r`` (the rank of the centred data plus one)."""
        return int(self.vectors.shape[1])

    def first(self, k: int) -> np.ndarray:
        """The first ``k`` basis vectors, the uniform one included.

        Parameters
        ----------
        k : int
            ``1 <= k <= size``.

        Returns
        -------
        (N, k) float64

        Raises
        ------
        ParameterError
            ``k`` is not an integer in ``[1, size]``.
        """
        k = check_int("k", k, 1)
        if k > self.size:
            raise ParameterError(f"k = {k} exceeds the basis size {self.size} (the data's rank + 1)")
        return self.vectors[:, :k]


class LowRankErrors(NamedTuple):
    """Result of :func:`low_rank_errors`; unpacks as ``ks, errors``.

    Attributes
    ----------
    ks : (K,) int64
        Basis sizes.
    errors : (K,) float64
        ``||A - A_k||_F / ||A||_F`` for each size.
    """

    ks: np.ndarray
    errors: np.ndarray


class ProjectionErrors(NamedTuple):
    """Result of :func:`projection_errors`; unpacks as ``names, errors``.

    Attributes
    ----------
    names : list of str
        Shape names in sorted order (rows and columns of ``errors``).
    errors : (S, S) float64
        ``errors[s, t]``: relative error of the map ``s -> t``; ``nan`` where none is given.
    """

    names: list[str]
    errors: np.ndarray


def basis_from_columns(X: np.ndarray, rtol: float = 1e-10) -> Basis:
    """Basis of the column space of a matrix with the uniform vector first.

    The uniform direction is projected out of the columns, the remainder decomposed by SVD
    (the steps of PCA), and the uniform vector put in front; directions with singular value
    below ``rtol`` times the largest are dropped. Signs are fixed so that the largest entry
    of each vector is positive, which makes bases reproducible.

    Parameters
    ----------
    X : (N, m) float64
        Columns are functions on ``N`` patches.
    rtol : float, default 1e-10
        Relative singular-value cut-off, ``>= 0``.

    Returns
    -------
    Basis

    Raises
    ------
    ParameterError
        ``X`` is not a finite, non-empty 2-d array, or ``rtol`` is negative.
    """
    rtol = check_float("rtol", rtol, low=0.0)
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
    """The two SVD bases of one map (:func:`map_bases`).

    Attributes
    ----------
    source : Basis
        Basis on the source patches (``R^N1``), spanning the columns of ``A``.
    target : Basis
        Basis on the target patches (``R^N2``), spanning the rows of ``A``.
    """

    source: Basis
    target: Basis


def map_bases(A: np.ndarray) -> MapBases:
    """SVD bases of one soft map (§5.1): source from A's columns, target from its rows.

    Parameters
    ----------
    A : (N1, N2) float64
        A soft map.

    Returns
    -------
    MapBases
    """
    A = np.asarray(A, dtype=np.float64)
    return MapBases(source=basis_from_columns(A), target=basis_from_columns(A.T))


def project(A: np.ndarray, source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """A map expressed in the spans of two sets of orthonormal vectors: ``S S^T A T T^T``.

    Parameters
    ----------
    A : (N1, N2) float64
        The map.
    source : (N1, k1) float64
        Orthonormal columns on the source patches.
    target : (N2, k2) float64
        Orthonormal columns on the target patches.

    Returns
    -------
    (N1, N2) float64
        The projection; entries may be negative (see :func:`to_probability`).
    """
    return source @ (source.T @ A @ target) @ target.T


def low_rank(A: np.ndarray, k: int, bases: MapBases | None = None) -> np.ndarray:
    """Projection of a map onto the first ``k`` vectors of its own bases (Fig. 8).

    Parameters
    ----------
    A : (N1, N2) float64
        The map.
    k : int
        Number of vectors per side, ``>= 1``; a side with a smaller basis uses all of it.
    bases : MapBases, optional
        ``map_bases(A)``, if already computed.

    Returns
    -------
    (N1, N2) float64
        ``A_k``; ``k = 1`` gives the uniform map with ``A``'s total mass.

    Raises
    ------
    ParameterError
        ``k`` is not an integer ``>= 1``.
    """
    k = check_int("k", k, 1)
    bases = bases or map_bases(A)
    return project(A, bases.source.first(min(k, bases.source.size)),
                   bases.target.first(min(k, bases.target.size)))


def low_rank_errors(A: np.ndarray, ks: Sequence[int] | None = None) -> LowRankErrors:
    """Relative Frobenius error of the low-rank projections of a map (Fig. 8).

    Parameters
    ----------
    A : (N1, N2) float64
        The map.
    ks : sequence of int, optional
        Basis sizes; default ``1 .. max(source size, target size)``.

    Returns
    -------
    LowRankErrors
        ``(ks, errors)`` with ``errors[i] = ||A - A_k|| / ||A||`` for ``k = ks[i]``,
        non-increasing in ``k``.

    Raises
    ------
    ParameterError
        A ``k`` below 1 or above the largest basis size.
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
    return LowRankErrors(ks, errs)


def normalise_rows(A: np.ndarray) -> np.ndarray:
    """Rows of a map scaled to sum 1 (the forward soft maps of the source patches).

    Parameters
    ----------
    A : (N1, N2) float64
        Non-negative map.

    Returns
    -------
    (N1, N2) float64
        Row-stochastic; a row without mass becomes uniform (it says nothing).
    """
    A = np.asarray(A, dtype=np.float64)
    s = A.sum(axis=1, keepdims=True)
    return np.divide(A, s, out=np.full_like(A, 1.0 / A.shape[1]), where=s > 0)


def to_probability(A: np.ndarray) -> np.ndarray:
    """Clip negative entries of a projected map and renormalise it to sum 1.

    Parameters
    ----------
    A : (N1, N2) float64
        E.g. the output of :func:`project`.

    Returns
    -------
    (N1, N2) float64
        Non-negative, sums to 1.

    Raises
    ------
    ParameterError
        No entry is positive.
    """
    P = np.maximum(np.asarray(A, dtype=np.float64), 0.0)
    total = P.sum()
    if total <= 0:
        raise ParameterError("projected map has no positive mass")
    return P / total


#: Maps of a shape collection: ``(source name, target name) -> (N_s, N_t)`` matrix.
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
    maps : MapCollection
        ``(source name, target name) -> (N_s, N_t)`` probability matrix.
    k : int, optional
        Keep only the first ``k`` vectors of each basis (``>= 1``).
    skip_missing : bool, default False
        Leave out shapes that have no outgoing map to another shape (e.g. a partial pair list)
        instead of raising.

    Returns
    -------
    dict of str to Basis
        One basis per shape, on its ``N_s`` patches.

    Raises
    ------
    ParameterError
        Fewer than two shapes, a shape without an outgoing map (unless ``skip_missing``), maps
        from one shape that disagree on its patch count, or a bad ``k``.
    """
    if k is not None:
        k = check_int("k", k, 1)
    skip_missing = check_bool("skip_missing", skip_missing)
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
                      k: int | None = None) -> ProjectionErrors:
    """Relative L2 error of every map projected onto its shapes' collection bases (Fig. 9d).

    Parameters
    ----------
    maps : MapCollection
        The maps to project.
    bases : mapping of str to Basis
        A basis for every shape named in ``maps`` (e.g. :func:`collection_bases`).
    k : int, optional
        Use only the first ``k`` vectors of each basis (all when None).

    Returns
    -------
    ProjectionErrors
        ``(names, errors)``: the sorted shape names and an ``(S, S)`` matrix of
        ``||A - S S^T A T T^T|| / ||A||``, ``nan`` where no map is given.
    """
    if k is not None:
        k = check_int("k", k, 1)
    names = _shape_names(maps)
    index = {n: i for i, n in enumerate(names)}
    E = np.full((len(names), len(names)), np.nan)
    for (s, t), A in maps.items():
        A = np.asarray(A, dtype=np.float64)
        S = bases[s].vectors if k is None else bases[s].first(min(k, bases[s].size))
        T = bases[t].vectors if k is None else bases[t].first(min(k, bases[t].size))
        E[index[s], index[t]] = np.linalg.norm(A - project(A, S, T)) / np.linalg.norm(A)
    return ProjectionErrors(names, E)


def varimax(B: np.ndarray, *, max_iter: int = 500, tol: float = 1e-10) -> np.ndarray:
    """Rotate orthonormal vectors to maximise the variance of their squared entries.

    Kaiser's varimax gives spatially localised vectors with the same span. This is the
    "untangling" of §5.2 done with a classical rotation criterion rather than the sparse
    method of [SBCBG11]; the rotation is orthogonal, so the span is unchanged.

    Parameters
    ----------
    B : (N, k) float64
        Orthonormal columns.
    max_iter : int, default 500
        Iteration limit, ``>= 1``.
    tol : float, default 1e-10
        Stop when the criterion grows by less than this relative amount, ``>= 0``.

    Returns
    -------
    (N, k) float64
        ``B R`` for an orthogonal ``R``, signs fixed so that each column's largest entry is
        positive.
    """
    max_iter = check_int("max_iter", max_iter, 1)
    tol = check_float("tol", tol, low=0.0)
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
    """Varimax-untangled first ``k`` vectors of a basis (same span, localised; §5.2).

    Parameters
    ----------
    basis : Basis
        E.g. one of :func:`collection_bases`.
    k : int, optional
        Number of vectors, ``1 <= k <= basis.size``; all when None.

    Returns
    -------
    (N, k) float64
        See :func:`varimax`.
    """
    return varimax(basis.first(basis.size if k is None else k))
