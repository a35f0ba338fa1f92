"""Generalised Earth Mover's Distance on a patch graph (paper §3.3, [PW09], [Tak10]).

Between two non-negative node vectors ``c, c'`` of a graph with edge lengths ``l`` and a garbage
cost ``d``, GEMD is the transshipment problem with disposal

    GEMD(c, c') = min_{x, h}  sum_e l_e |x_e| + d sum_v |h_v|   s.t.  B x + h = c - c'

(``B`` the node-by-edge incidence). It equals the bipartite EMD of (2) with the shortest-path
ground distance capped at ``2 d`` and a garbage bin at cost ``d``. Evaluation here uses that
bipartite form with POT's exact network simplex (:func:`ot.emd2`).

A graph may also dispose of mass at a cost per node, ``sum_v d_v |h_v|`` (a partial shape's
cut, :mod:`softmaps.partial`). Mass at ``u`` then leaves at the cheapest node reachable,
``g_u = min_w (sp(u, w) + d_w)``, and the bipartite form has ground cost
``min(sp(u, v), g_u + g_v)`` and garbage cost ``g_u``; one cost ``d`` everywhere gives back
``g = d`` and the cap ``2 d``.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from .errors import ParameterError
from .validate import check_float, check_positive

#: Garbage cost relative to the longest patch-graph edge (paper §4.3).
DEFAULT_GARBAGE_FACTOR = 10.0


class ContinuityEnergies(NamedTuple):
    """Result of :func:`continuity_energies`; unpacks as ``row_gemd, col_gemd``.

    Attributes
    ----------
    row_gemd : (E1,) float64
        GEMD on the target graph between the rows of ``A`` at the two ends of each source edge.
    col_gemd : (E2,) float64
        GEMD on the source graph between the columns of ``A`` at the ends of each target edge.
    """

    row_gemd: np.ndarray
    col_gemd: np.ndarray


def incidence(n: int, edges: np.ndarray) -> sp.csr_matrix:
    """Signed edge-by-node incidence matrix of a graph.

    Parameters
    ----------
    n : int
        Number of nodes.
    edges : (E, 2) int64
        Edges ``(i, k)``.

    Returns
    -------
    D : (E, n) scipy.sparse.csr_matrix
        Row ``e = (i, k)`` is ``+1`` in column ``i`` and ``-1`` in column ``k``; ``D.T`` is the
        node-by-edge incidence ``B`` of the transshipment constraint.
    """
    E = len(edges)
    rows = np.repeat(np.arange(E), 2)
    cols = np.asarray(edges).ravel()
    vals = np.tile([1.0, -1.0], E)
    return sp.csr_matrix((vals, (rows, cols)), shape=(E, n))


def garbage_cost(lengths: np.ndarray, factor: float = DEFAULT_GARBAGE_FACTOR) -> float:
    """Garbage-bin cost ``d = factor * max(lengths)`` (paper §4.3 uses factor 10).

    Parameters
    ----------
    lengths : (E,) float64
        Edge lengths of the graph.
    factor : float, default :data:`DEFAULT_GARBAGE_FACTOR`
        Multiple of the longest edge, ``>= 1`` (below 1, disposing of mass would be cheaper
        than moving it over one edge).

    Returns
    -------
    float

    Raises
    ------
    ParameterError
        ``factor`` is not a finite number ``>= 1``.
    """
    factor = check_float("garbage factor", factor, low=1.0)
    return float(factor * np.max(lengths))


def ground_distance(n: int, edges: np.ndarray, lengths: np.ndarray, garbage: float) -> np.ndarray:
    """Shortest-path distances on a graph, capped at twice the garbage cost.

    Beyond ``2 d`` it is cheaper to dispose of mass at one node and create it at the other,
    which is what the cap expresses; disconnected pairs get the cap as well.

    Parameters
    ----------
    n : int
        Number of nodes.
    edges : (E, 2) int64
        Undirected edges.
    lengths : (E,) float64
        Positive edge lengths.
    garbage : float
        Garbage cost ``d``.

    Returns
    -------
    (n, n) float64
        ``min(shortest path, 2 d)``.
    """
    W = sp.coo_matrix((lengths, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    D = dijkstra(W, directed=False)
    return np.minimum(D, 2.0 * garbage)


def node_ground_distance(n: int, edges: np.ndarray, lengths: np.ndarray,
                         costs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ground and garbage costs of the bipartite GEMD with a disposal cost per node.

    Parameters
    ----------
    n : int
        Number of nodes.
    edges : (E, 2) int64
        Undirected edges.
    lengths : (E,) float64
        Positive edge lengths.
    costs : (n,) float64
        Finite positive disposal cost of each node.

    Returns
    -------
    ground : (n, n) float64
        ``min(sp(u, v), g_u + g_v)``.
    leave : (n,) float64
        ``g_u = min_w (sp(u, w) + costs_w)``, the cheapest way for mass at ``u`` to leave.

    Raises
    ------
    ParameterError
        ``costs`` not ``(n,)``, finite and positive.
    """
    costs = np.asarray(costs, dtype=np.float64)
    if costs.shape != (n,) or not np.all(np.isfinite(costs)) or (costs <= 0).any():
        raise ParameterError(f"node garbage costs must be {n} finite numbers > 0")
    W = sp.coo_matrix((lengths, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    D = dijkstra(W, directed=False)
    leave = np.min(D + costs[None, :], axis=1)
    return np.minimum(D, leave[:, None] + leave[None, :]), leave


class GEMD:
    """Exact GEMD on one graph, with the ground distance computed once.

    Parameters
    ----------
    n : int
        Number of nodes.
    edges : (E, 2) int64
        Undirected edges.
    lengths : (E,) float64
        Positive edge lengths.
    garbage : float or (n,) float64
        Disposal cost ``d`` per unit mass, ``> 0``, or one per node.

    Raises
    ------
    ParameterError
        ``garbage`` is not a finite number ``> 0``, or not one per node.

    Notes
    -----
    The value is the bipartite EMD between ``(c, sum c')`` and ``(c', sum c)`` with ground
    cost :func:`ground_distance` between nodes and ``d`` to the extra (garbage) node, solved
    exactly with :func:`ot.emd2`.
    """

    def __init__(self, n: int, edges: np.ndarray, lengths: np.ndarray,
                 garbage: float | np.ndarray) -> None:
        self.n = int(n)
        if np.ndim(garbage) == 0:
            garbage = check_positive("garbage cost", garbage)
            G = ground_distance(self.n, np.asarray(edges), np.asarray(lengths, dtype=float),
                                garbage)
            leave = garbage
        else:
            G, leave = node_ground_distance(self.n, np.asarray(edges),
                                            np.asarray(lengths, dtype=float), garbage)
        self.garbage = garbage
        self._M = np.zeros((self.n + 1, self.n + 1))
        self._M[: self.n, : self.n] = G
        self._M[: self.n, self.n] = leave
        self._M[self.n, : self.n] = leave

    def __call__(self, c: np.ndarray, c2: np.ndarray) -> float:
        """GEMD between two non-negative node vectors.

        Parameters
        ----------
        c, c2 : (n,) float64
            Non-negative masses; their totals may differ.

        Returns
        -------
        float
            ``GEMD(c, c2)``; 0 when both are zero.

        Raises
        ------
        ParameterError
            Wrong shape or a negative entry.
        """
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
        """GEMD between pairs of rows of a matrix.

        Parameters
        ----------
        X : (m, n) float64
            Non-negative rows.
        pairs : (P, 2) int64
            Row pairs ``(p, q)``.

        Returns
        -------
        (P,) float64
            ``GEMD(X[p], X[q])`` for every pair.
        """
        return np.array([self(X[p], X[q]) for p, q in np.asarray(pairs)])


def continuity_energies(
    A: np.ndarray,
    source: tuple[np.ndarray, np.ndarray, float],
    target: tuple[np.ndarray, np.ndarray, float],
) -> ContinuityEnergies:
    """Exact GEMD of every source edge and every target edge of a map (paper §4.1).

    For a source edge ``(i, k)`` the rows ``A[i]`` and ``A[k]`` are compared on the target
    graph; for a target edge ``(j, l)`` the columns ``A[:, j]`` and ``A[:, l]`` on the source
    graph. ``E_cont`` of the paper is the largest of all these values.

    Parameters
    ----------
    A : (N1, N2) float64
        The map; negative entries are read as 0.
    source, target : (edges, lengths, garbage)
        ``(E, 2) int64`` edges, ``(E,) float64`` lengths and the garbage cost of each patch
        graph, a number or one per node (:meth:`softmaps.program.Graph.as_tuple`).

    Returns
    -------
    ContinuityEnergies
        ``(row_gemd, col_gemd)``, ``(E1,)`` and ``(E2,) float64``.
    """
    A = np.maximum(np.asarray(A, dtype=np.float64), 0.0)
    N1, N2 = A.shape
    g2 = GEMD(N2, target[0], target[1], target[2])
    g1 = GEMD(N1, source[0], source[1], source[2])
    return ContinuityEnergies(g2.pairs(A, source[0]), g1.pairs(A.T, target[0]))
