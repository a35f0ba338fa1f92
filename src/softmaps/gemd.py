"""Generalised Earth Mover's Distance on a patch graph (paper §3.3, [PW09], [Tak10]).

Between two non-negative node vectors ``c, c'`` of a graph with edge lengths ``l`` and a garbage
cost ``d``, GEMD is the transshipment problem with disposal

    GEMD(c, c') = min_{x, h}  sum_e l_e |x_e| + d sum_v |h_v|   s.t.  B x + h = c - c'

(``B`` the node-by-edge incidence). It equals the bipartite EMD of (2) with the shortest-path
ground distance capped at ``2 d`` and a garbage bin at cost ``d``. Evaluation here uses that
bipartite form with POT's exact network simplex (:func:`ot.emd2`), about 0.3 ms per pair.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from .errors import ParameterError

DEFAULT_GARBAGE_FACTOR = 10.0


def incidence(n: int, edges: np.ndarray) -> sp.csr_matrix:
    """Signed edge-by-node incidence ``D`` ``(E, n)``: row ``(i, k)`` is ``+1`` at i, ``-1`` at k."""
    E = len(edges)
    rows = np.repeat(np.arange(E), 2)
    cols = np.asarray(edges).ravel()
    vals = np.tile([1.0, -1.0], E)
    return sp.csr_matrix((vals, (rows, cols)), shape=(E, n))


def garbage_cost(lengths: np.ndarray, factor: float = DEFAULT_GARBAGE_FACTOR) -> float:
    """Garbage-bin cost ``d = factor * max edge length`` (paper §4.3: factor 10)."""
    if not np.isfinite(factor) or factor < 1:
        raise ParameterError(f"garbage factor must be >= 1, got {factor}")
    return float(factor * np.max(lengths))


def ground_distance(n: int, edges: np.ndarray, lengths: np.ndarray, garbage: float) -> np.ndarray:
    """Shortest-path distances on the graph, capped at ``2 * garbage`` ``(n, n)``."""
    W = sp.coo_matrix((lengths, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    D = dijkstra(W, directed=False)
    return np.minimum(D, 2.0 * garbage)


class GEMD:
    """Exact GEMD on one graph, with the ground distance computed once.

    Parameters
    ----------
    n : int
        Number of nodes.
    edges : (E, 2) int
    lengths : (E,) float, positive
    garbage : float
        Disposal cost per unit mass.
    """

    def __init__(self, n: int, edges: np.ndarray, lengths: np.ndarray, garbage: float) -> None:
        if garbage <= 0:
            raise ParameterError(f"garbage cost must be positive, got {garbage}")
        self.n = int(n)
        self.garbage = float(garbage)
        G = ground_distance(self.n, np.asarray(edges), np.asarray(lengths, dtype=float), garbage)
        self._M = np.zeros((self.n + 1, self.n + 1))
        self._M[: self.n, : self.n] = G
        self._M[: self.n, self.n] = garbage
        self._M[self.n, : self.n] = garbage

    def __call__(self, c: np.ndarray, c2: np.ndarray) -> float:
        """GEMD between two non-negative vectors of length ``n``."""
        import ot

        c = np.asarray(c, dtype=np.float64)
        c2 = np.asarray(c2, dtype=np.float64)
        if c.shape != (self.n,) or c2.shape != (self.n,):
            raise ParameterError(f"GEMD vectors must have shape ({self.n},)")
        if (c < 0).any() or (c2 < 0).any():
            raise ParameterError("GEMD is defined for non-negative vectors")
        s, s2 = c.sum(), c2.sum()
        if s + s2 <= 0:
            return 0.0
        # Each side gets a dummy node holding the other side's mass, so both totals are s + s2.
        a = np.append(c, s2)
        b = np.append(c2, s)
        return float(ot.emd2(a, b, self._M, numItermax=10_000_000))

    def pairs(self, X: np.ndarray, pairs: np.ndarray) -> np.ndarray:
        """GEMD between rows ``X[p]`` and ``X[q]`` for every ``(p, q)`` in ``pairs`` ``(P,)``."""
        return np.array([self(X[p], X[q]) for p, q in np.asarray(pairs)])


def continuity_energies(
    A: np.ndarray,
    source: tuple[np.ndarray, np.ndarray, float],
    target: tuple[np.ndarray, np.ndarray, float],
) -> tuple[np.ndarray, np.ndarray]:
    """GEMD of every source edge (rows of A, on the target graph) and target edge (columns).

    Parameters
    ----------
    A : (N1, N2) non-negative
    source, target : (edges, lengths, garbage) of each patch graph

    Returns
    -------
    row_gemd : (E1,) float64
    col_gemd : (E2,) float64
    """
    A = np.maximum(np.asarray(A, dtype=np.float64), 0.0)
    N1, N2 = A.shape
    g2 = GEMD(N2, target[0], target[1], target[2])
    g1 = GEMD(N1, source[0], source[1], source[2])
    return g2.pairs(A, source[0]), g1.pairs(A.T, target[0])
