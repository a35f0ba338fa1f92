"""Generalised Earth Mover's Distance on a patch graph (paper §3.3, [PW09], [Tak10]).

Between two non-negative node vectors ``c, c'`` of a graph with edge lengths ``l`` and a garbage
cost ``d``, GEMD is the transshipment problem with disposal

    GEMD(c, c') = min_{x, h}  sum_e l_e |x_e| + d sum_v |h_v|   s.t.  B x + h = c - c'

(``B`` the node-by-edge incidence). It equals the bipartite EMD of (2) with the shortest-path
ground distance capped at ``2 d`` and a garbage bin at cost ``d`` (:func:`ground_distance`).
Evaluation solves the transshipment LP itself, one row per node and a column per edge
direction and disposal sign (far smaller than the bipartite problem's ``n^2`` plans):
:class:`GEMD` sets it up once per graph with HiGHS and re-solves it from the previous optimal
basis for every new right-hand side.

A graph may also dispose of mass at a cost per node, ``sum_v d_v |h_v|`` (a partial shape's
cut, :mod:`softmaps.partial`). Mass at ``u`` then leaves at the cheapest node reachable,
``g_u = min_w (sp(u, w) + d_w)``, and the bipartite form has ground cost
``min(sp(u, v), g_u + g_v)`` and garbage cost ``g_u`` (:func:`node_ground_distance`); one
cost ``d`` everywhere gives back ``g = d`` and the cap ``2 d``.
"""
from __future__ import annotations

import threading
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from .errors import ParameterError, SolverError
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


#: Feasibility tolerances of the transshipment solves, whose right-hand sides are scaled to a
#: largest entry of 1 (HiGHS's defaults, ``1e-7``, leave GEMDs good to about ``1e-7`` only).
LP_TOLERANCE = 1e-10
#: Relative margin below the largest exact GEMD found under which an edge's upper bound
#: rules it out (rounding in the bounds themselves).
BOUND_MARGIN = 1e-12


class GEMD:
    """Exact GEMD on one graph: its transshipment LP, set up once.

    Parameters
    ----------
    n : int
        Number of nodes.
    edges : (E, 2) int64
        Undirected edges.
    lengths : (E,) float64
        Edge lengths, finite and ``>= 0``.
    garbage : float or (n,) float64
        Disposal cost ``d`` per unit mass, ``> 0``, or one per node.

    Raises
    ------
    ParameterError
        ``garbage`` is not a finite number ``> 0``, or not one per node; a negative or
        non-finite edge length.

    Notes
    -----
    The LP's variables are the flow on every edge in each direction and the disposal at every
    node with each sign, all ``>= 0``; its rows are the node balances ``B x + h = c - c'``.
    A call scales ``c - c'`` to a largest entry of 1, makes it the right-hand side and lets
    HiGHS re-solve from an optimal basis of an earlier call (only the right-hand side
    changes, so that basis stays dual feasible): the previous call's, or the one kept under
    the call's ``key`` (the GEMDs of one edge of successive iterates of a solve need few
    pivots from their own last basis). The optimum, scaled back, is the GEMD. The bipartite
    form (:func:`ground_distance`, solved with POT) gives the same values to ``1e-9``
    relative (tests). One instance solves one LP at a time: calls from several threads wait
    for each other. Copies and unpickled instances set up their own LP.
    """

    def __init__(self, n: int, edges: np.ndarray, lengths: np.ndarray,
                 garbage: float | np.ndarray) -> None:
        self.n = int(n)
        edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        lengths = np.asarray(lengths, dtype=np.float64).reshape(-1)
        if len(lengths) != len(edges) or not np.all(np.isfinite(lengths)) \
                or (lengths < 0).any():
            raise ParameterError(f"GEMD needs one finite length >= 0 for each of the "
                                 f"{len(edges)} edges")
        if np.ndim(garbage) == 0:
            garbage = check_positive("garbage cost", garbage)
            node_cost = np.full(self.n, garbage)
        else:
            node_cost = np.asarray(garbage, dtype=np.float64)
            if node_cost.shape != (self.n,) or not np.all(np.isfinite(node_cost)) \
                    or (node_cost <= 0).any():
                raise ParameterError(f"node garbage costs must be {self.n} finite numbers > 0")
        self.garbage = garbage
        B = incidence(self.n, edges).T.tocsc()
        eye = sp.identity(self.n, format="csc")
        self._matrix = sp.hstack([B, -B, eye, -eye], format="csc")
        self._cost = np.concatenate([lengths, lengths, node_cost, node_cost])
        self._rows = np.arange(self.n, dtype=np.int32)
        self._highs = None
        self._bases: dict = {}
        self._lock = threading.Lock()

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_highs"] = state["_lock"] = None
        state["_bases"] = {}
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def _setup(self):
        import highspy

        h = highspy.Highs()
        for key, value in (("output_flag", False), ("presolve", "off"), ("threads", 1),
                           ("random_seed", 0), ("primal_feasibility_tolerance", LP_TOLERANCE),
                           ("dual_feasibility_tolerance", LP_TOLERANCE)):
            h.setOptionValue(key, value)
        K = self._matrix
        lp = highspy.HighsLp()
        lp.num_col_, lp.num_row_ = K.shape[1], K.shape[0]
        lp.col_cost_ = self._cost
        lp.col_lower_ = np.zeros(K.shape[1])
        lp.col_upper_ = np.full(K.shape[1], highspy.kHighsInf)
        lp.row_lower_ = lp.row_upper_ = np.zeros(K.shape[0])
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_, lp.a_matrix_.index_ = K.indptr, K.indices
        lp.a_matrix_.value_ = K.data
        h.passModel(lp)
        self._optimal = highspy.HighsModelStatus.kOptimal
        return h

    def __call__(self, c: np.ndarray, c2: np.ndarray, key=None) -> float:
        """GEMD between two non-negative node vectors.

        Parameters
        ----------
        c, c2 : (n,) float64
            Finite non-negative masses; their totals may differ.
        key : hashable, optional
            Start from the optimal basis of the last call with this key, and keep this
            call's under it (a start only: the value does not depend on it beyond rounding).

        Returns
        -------
        float
            ``GEMD(c, c2)``; 0 when they are equal.

        Raises
        ------
        ParameterError
            Wrong shape, or a negative or non-finite entry.
        SolverError
            HiGHS did not end optimal (not seen: the LP is always feasible and bounded).
        """
        c = np.asarray(c, dtype=np.float64)
        c2 = np.asarray(c2, dtype=np.float64)
        if c.shape != (self.n,) or c2.shape != (self.n,):
            raise ParameterError(f"GEMD vectors must have shape ({self.n},)")
        r = c - c2
        if not np.all(np.isfinite(r)):
            raise ParameterError("GEMD is defined for finite vectors")
        if (c < 0).any() or (c2 < 0).any():
            raise ParameterError("GEMD is defined for non-negative vectors")
        scale = float(np.max(np.abs(r)))
        if scale == 0.0:
            return 0.0
        r /= scale
        with self._lock:
            if self._highs is None:
                self._highs = self._setup()
            h = self._highs
            if key is not None and key in self._bases:
                h.setBasis(self._bases[key])
            h.changeRowsBounds(self.n, self._rows, r, r)
            h.run()
            if h.getModelStatus() != self._optimal:
                raise SolverError(f"HiGHS ended the GEMD transshipment with status "
                                  f"{h.modelStatusToString(h.getModelStatus())}")
            value = h.getInfo().objective_function_value
            if key is not None:
                self._bases[key] = h.getBasis()
        return max(0.0, float(value)) * scale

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


class EdgeGEMDs:
    """The GEMDs of a map's edges on both patch graphs (their LPs set up once).

    Parameters
    ----------
    n_source, n_target : int
        Patches of the two graphs.
    source, target : (edges, lengths, garbage)
        ``(E, 2) int64`` edges, ``(E,) float64`` lengths and the garbage cost of each patch
        graph, a number or one per node (:meth:`softmaps.program.Graph.as_tuple`).

    Attributes
    ----------
    evaluated : int
        GEMDs evaluated so far.
    """

    def __init__(self, n_source: int, n_target: int, source: tuple, target: tuple) -> None:
        self.source_edges = np.asarray(source[0], dtype=np.int64).reshape(-1, 2)
        self.target_edges = np.asarray(target[0], dtype=np.int64).reshape(-1, 2)
        self.on_target = GEMD(n_target, *target)    # rows of A, one per source edge
        self.on_source = GEMD(n_source, *source)    # columns of A, one per target edge
        self.evaluated = 0

    def __call__(self, A: np.ndarray, bounds: tuple[np.ndarray, np.ndarray] | None = None
                 ) -> ContinuityEnergies:
        """Exact GEMD of every edge, or of the edges that can attain the largest.

        Parameters
        ----------
        A : (N1, N2) float64
            The map; negative entries are read as 0.
        bounds : ((E1,), (E2,)) float64, optional
            Upper bounds of every source-edge and target-edge GEMD of ``A`` (for example
            from a solver's flows). Edges are then evaluated in order of decreasing bound
            until the next bound is below the largest exact value found: the largest is
            exact, usually after a few edges.

        Returns
        -------
        ContinuityEnergies
            ``(row_gemd, col_gemd)``; with ``bounds``, NaN for the edges not evaluated.
        """
        A = np.maximum(np.asarray(A, dtype=np.float64), 0.0)
        AT = A.T
        E1, E2 = len(self.source_edges), len(self.target_edges)
        out = np.full(E1 + E2, np.nan)
        if bounds is None:
            order, ub = np.arange(E1 + E2), None
        else:
            ub = np.concatenate([np.asarray(b, dtype=np.float64).reshape(-1) for b in bounds])
            if ub.shape != (E1 + E2,):
                raise ParameterError(f"edge GEMD bounds must be ({E1},) and ({E2},)")
            order = np.argsort(-ub, kind="stable")
        best = -np.inf
        for k in order:
            if ub is not None and best >= 0 and ub[k] <= best * (1.0 - BOUND_MARGIN):
                break
            # a bounded evaluation is a solver's check, repeated on nearby maps: each edge
            # starts from its own last basis (a full one visits every edge once)
            key = None if ub is None else k
            if k < E1:
                p, q = self.source_edges[k]
                out[k] = self.on_target(A[p], A[q], key=key)
            else:
                p, q = self.target_edges[k - E1]
                out[k] = self.on_source(AT[p], AT[q], key=key)
            self.evaluated += 1
            best = max(best, out[k])
        return ContinuityEnergies(out[:E1], out[E1:])


def continuity_energies(
    A: np.ndarray,
    source: tuple[np.ndarray, np.ndarray, float],
    target: tuple[np.ndarray, np.ndarray, float],
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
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
    bounds : ((E1,), (E2,)) float64, optional
        Upper bounds of the edges' GEMDs: only the edges that can attain the largest are
        evaluated (:class:`EdgeGEMDs`).

    Returns
    -------
    ContinuityEnergies
        ``(row_gemd, col_gemd)``, ``(E1,)`` and ``(E2,) float64`` (with ``bounds``, NaN for
        the edges not evaluated).
    """
    N1, N2 = np.shape(A)
    return EdgeGEMDs(N1, N2, source, target)(A, bounds)
