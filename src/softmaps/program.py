"""The soft-map convex program (paper §4, Appendix A) as data, and its sparse LP/QP form.

Notation of ``docs/method.md``: ``D1`` ``(E1, N1)`` signed incidence of the source patch graph,
``B2 = D2^T`` ``(N2, E2)`` node-by-edge incidence of the target graph, ``l1, l2`` edge lengths,
``d1, d2`` garbage costs. Continuity of all source edges at once (rows of A, measured on the
target graph) and of all target edges (columns, on the source graph)::

    D1 A   = X1 B2^T + H1        sum_e' l2 |X1[e, :]| + d2 sum |H1[e, :]| <= budget
    D2 A^T = X2 B1^T + H2        sum_e  l1 |X2[e, :]| + d1 sum |H2[e, :]| <= budget

Automatic lambda (Appendix A): ``min <Phi - mean Phi, A> + beta_auto ||A||^2`` with budget 1 and
``A >= 0`` (no sum constraint); the soft map is ``A / sum A`` and, for ``beta = 0``,
``lambda* = -optimum``. Fixed lambda (4): ``min <Phi, A> + lambda y + beta_fixed ||A||^2`` with
``sum A = 1``, ``A >= 0`` and budget ``y``.

The sharpness weight is given relative to the data so that one default serves every pair:
``beta_fixed = beta * std(Phi) * N1 * N2``, which makes the term ``beta * std(Phi)`` times the
sharpness relative to the uniform map (``N1 N2 ||A||^2``); the automatic form, whose ``A`` has
sum ``1 / E_cont`` instead of 1, uses ``beta_auto = beta_fixed * e_ref`` with ``e_ref`` the mean
of ``mean(l1) / N1`` and ``mean(l2) / N2``, the order of ``E_cont`` of a continuous map.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from ._legacy import KeyAccess
from .errors import ParameterError
from .gemd import DEFAULT_GARBAGE_FACTOR, garbage_cost, incidence
from .validate import check_float, check_int

#: Default relative sharpness weight ``beta`` (see the module notes).
DEFAULT_BETA = 1e-3


@dataclass(frozen=True, eq=False)
class Graph:
    """A checked patch graph with its garbage cost (made by :func:`make_graph`).

    Attributes
    ----------
    n : int
        Number of nodes (patches).
    edges : (E, 2) int64
        Edges ``(i, k)`` between distinct nodes.
    lengths : (E,) float64
        Positive edge lengths.
    garbage : float
        Garbage cost ``d`` of the GEMD on this graph.
    node_garbage : (n,) float64 or None
        Disposal cost of each node, at most ``garbage`` (None: ``garbage`` at every node). A
        partial shape disposes of mass cheaply at the patches on its cut (see
        :func:`with_node_garbage` and :mod:`softmaps.partial`).
    """

    n: int
    edges: np.ndarray
    lengths: np.ndarray
    garbage: float
    node_garbage: np.ndarray | None = None

    @property
    def n_edges(self) -> int:
        """Number of edges ``E``."""
        return int(len(self.edges))

    def as_tuple(self) -> tuple[np.ndarray, np.ndarray, float]:
        """The graph in the form :func:`softmaps.gemd.continuity_energies` takes.

        Returns
        -------
        edges : (E, 2) int64
        lengths : (E,) float64
        garbage : float or (n,) float64
            The garbage cost, or the disposal cost of each node where the graph has them.
        """
        return self.edges, self.lengths, (self.garbage if self.node_garbage is None
                                          else self.node_garbage)

    @property
    def garbage_vector(self) -> np.ndarray:
        """``(n,)`` disposal cost of every node (``garbage`` where none is set)."""
        if self.node_garbage is None:
            return np.full(self.n, self.garbage)
        return self.node_garbage


def make_graph(n: int, edges: ArrayLike, lengths: ArrayLike,
               garbage_factor: float = DEFAULT_GARBAGE_FACTOR) -> Graph:
    """Check a patch graph and attach its garbage cost ``garbage_factor * max(lengths)``.

    Parameters
    ----------
    n : int
        Number of nodes, ``>= 1``.
    edges : (E, 2) array_like of int
        Edges between distinct nodes in ``[0, n)``; at least one.
    lengths : (E,) array_like of float
        Finite positive edge lengths.
    garbage_factor : float, default :data:`softmaps.gemd.DEFAULT_GARBAGE_FACTOR`
        See :func:`softmaps.gemd.garbage_cost`.

    Returns
    -------
    Graph

    Raises
    ------
    ParameterError
        No edges, a length that is not finite and positive or a length per edge missing, a
        node out of range, a self-loop, or a garbage factor below 1.
    """
    n = check_int("number of nodes", n, 1)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    lengths = np.asarray(lengths, dtype=np.float64)
    if len(edges) == 0:
        raise ParameterError("patch graph has no edges")
    if len(lengths) != len(edges) or not np.all(np.isfinite(lengths)) or (lengths <= 0).any():
        raise ParameterError("patch graph edge lengths must be finite and positive, one per edge")
    if edges.min() < 0 or edges.max() >= n:
        raise ParameterError("patch graph edge refers to a node out of range")
    if (edges[:, 0] == edges[:, 1]).any():
        raise ParameterError("patch graph edge joins a node to itself")
    return Graph(n, edges, lengths, garbage_cost(lengths, garbage_factor))


def with_node_garbage(graph: Graph, costs: ArrayLike | None) -> Graph:
    """The graph with a disposal cost per node (the GEMD of :mod:`softmaps.gemd` then
    disposes of mass at node ``v`` at cost ``costs[v]``).

    Parameters
    ----------
    graph : Graph
    costs : (n,) array_like of float, or None
        Finite positive costs; entries above ``graph.garbage`` are lowered to it. None gives
        the graph with one garbage cost again.

    Returns
    -------
    Graph

    Raises
    ------
    ParameterError
        Wrong length, or a cost that is not finite and positive.
    """
    if costs is None:
        return Graph(graph.n, graph.edges, graph.lengths, graph.garbage)
    costs = np.asarray(costs, dtype=np.float64)
    if costs.shape != (graph.n,) or not np.all(np.isfinite(costs)) or (costs <= 0).any():
        raise ParameterError(f"node disposal costs must be {graph.n} finite positive numbers")
    return Graph(graph.n, graph.edges, graph.lengths, graph.garbage,
                 np.minimum(costs, graph.garbage))


#: Values of :attr:`Program.partial`.
PARTIAL = ("source", "target")


@dataclass(frozen=True, eq=False)
class Energies(KeyAccess):
    """The terms of the objective at a map (:meth:`Program.energies`).

    Attributes
    ----------
    E_phi : float
        Descriptor term ``<Phi, P>``.
    E_cont : float
        Continuity term: the largest exact GEMD over the edges of both patch graphs.
    E_s : float
        Sharpness ``||P||_F^2``.
    row_gemd : (E1,) float64
        GEMD of each source edge (rows of ``P`` on the target graph); NaN for an edge not
        evaluated (energies found from edge bounds evaluate only the edges that can attain
        ``E_cont``).
    col_gemd : (E2,) float64
        GEMD of each target edge (columns of ``P`` on the source graph), likewise.

    Notes
    -----
    ``energies["E_phi"]`` (the former dict access) still works for one release and emits a
    :class:`DeprecationWarning`; use the attributes.
    """

    E_phi: float
    E_cont: float
    E_s: float
    row_gemd: np.ndarray
    col_gemd: np.ndarray


@dataclass(frozen=True, eq=False)
class Program:
    """One instance of the soft-map program.

    Attributes
    ----------
    phi : (N1, N2) float64
        Descriptor distances, source patches by target patches.
    source, target : Graph
        Patch graphs of the two surfaces.
    beta : float
        Relative sharpness weight (see the module notes), ``>= 0``.
    partial : {None, "source", "target"}
        The program of a partial shape (``docs/method.md``, "Partial shapes"): the map's rows
        (``"source"``) or columns (``"target"``) all have the same sum, ``1 / N1`` (``1 / N2``)
        in the fixed form and a common ``t >= 0`` in the automatic form; the other side's
        marginal is free. ``phi`` is then the cost of that area-normalised map (see
        :mod:`softmaps.partial`). None: the whole-shape program.

    Raises
    ------
    ParameterError
        ``phi`` does not have shape ``(source.n, target.n)`` or has non-finite entries,
        ``beta`` is negative or not finite, or ``partial`` is not one of the values above.
    """

    phi: np.ndarray
    source: Graph
    target: Graph
    beta: float = DEFAULT_BETA
    partial: str | None = None

    def __post_init__(self) -> None:
        phi = np.asarray(self.phi, dtype=np.float64)
        if phi.shape != (self.source.n, self.target.n):
            raise ParameterError(
                f"Phi has shape {phi.shape}, expected ({self.source.n}, {self.target.n})"
            )
        if not np.all(np.isfinite(phi)):
            raise ParameterError("Phi has NaN or infinite entries")
        check_float("beta", self.beta, low=0.0)
        if self.partial is not None:
            check_partial(self.partial)
        object.__setattr__(self, "phi", phi)

    @property
    def marginal(self) -> float:
        """Sum of every fixed row (column) of the fixed form's map: ``1 / N1`` (``1 / N2``)."""
        return 1.0 / self.shape[0 if self.partial == "source" else 1]

    @property
    def shape(self) -> tuple[int, int]:
        """``(N1, N2)``: source and target patch counts."""
        return self.phi.shape

    @property
    def beta_fixed(self) -> float:
        """Coefficient of ``||A||_F^2`` in the fixed-lambda program: ``beta std(Phi) N1 N2``."""
        N1, N2 = self.shape
        return float(self.beta * np.std(self.phi) * N1 * N2)

    @property
    def beta_auto(self) -> float:
        """Coefficient of ``||A||_F^2`` in the automatic-lambda program: ``beta_fixed e_ref``."""
        e_ref = 0.5 * (self.source.lengths.mean() / self.source.n
                       + self.target.lengths.mean() / self.target.n)
        return self.beta_fixed * float(e_ref)

    def energies(self, P: np.ndarray,
                 edge_bounds: tuple[np.ndarray, np.ndarray] | None = None) -> Energies:
        """The descriptor, continuity and sharpness terms at a map.

        Parameters
        ----------
        P : (N1, N2) float64
            A map (normally a probability matrix).
        edge_bounds : ((E1,), (E2,)) float64, optional
            Upper bounds of the GEMD of every source and target edge of ``P`` (a solver's
            :attr:`~softmaps.solvers.SolverResult.edge_bounds`, rescaled with the map): only
            the edges that can attain ``E_cont`` are evaluated, and ``E_cont`` is as exact.

        Returns
        -------
        Energies
            ``E_phi = <Phi, P>``, ``E_cont`` = the largest exact GEMD over the edges of both
            graphs (:func:`softmaps.gemd.continuity_energies`), ``E_s = ||P||_F^2``, and the
            per-edge GEMDs (with ``edge_bounds``, NaN for the edges not evaluated).
        """
        from .gemd import continuity_energies

        rows, cols = continuity_energies(P, self.source.as_tuple(), self.target.as_tuple(),
                                         edge_bounds)
        return Energies(E_phi=float((self.phi * P).sum()),
                        E_cont=float(np.nanmax(np.concatenate([rows, cols]))),
                        E_s=float((P**2).sum()),
                        row_gemd=rows, col_gemd=cols)


@dataclass(frozen=True, eq=False)
class LinearForm:
    """The program as one sparse LP/QP over a stacked variable vector ``v``.

    ``min c^T v + 1/2 v^T diag(q) v`` s.t. ``row_lower <= M v <= row_upper`` and
    ``col_lower <= v <= col_upper``.

    Attributes
    ----------
    c : (n_var,) float64
        Linear cost.
    q : (n_var,) float64
        Diagonal of the quadratic cost (non-zero on ``A``'s entries only).
    M : (n_row, n_var) scipy.sparse.csc_matrix
        Constraint matrix.
    row_lower, row_upper : (n_row,) float64
        Row bounds (``-inf`` where a row has none).
    col_lower, col_upper : (n_var,) float64
        Variable bounds.
    a : slice
        The part of ``v`` holding ``A`` in row-major order.
    y : int or None
        Index of the budget variable (fixed lambda), None for the automatic form.
    """

    c: np.ndarray
    q: np.ndarray
    M: sp.csc_matrix
    row_lower: np.ndarray
    row_upper: np.ndarray
    col_lower: np.ndarray
    col_upper: np.ndarray
    a: slice
    y: int | None


def _transpose_permutation(N1: int, N2: int) -> sp.csr_matrix:
    """``P`` with ``P @ vec(A) = vec(A^T)`` for row-major vectorisation of ``A`` ``(N1, N2)``."""
    idx = np.arange(N1 * N2).reshape(N1, N2).T.ravel()
    return sp.csr_matrix((np.ones(N1 * N2), (np.arange(N1 * N2), idx)), shape=(N1 * N2, N1 * N2))


def linear_form(prog: Program, lam: float | None = None) -> LinearForm:
    """The program as one sparse LP/QP (the form of the reference solvers).

    Parameters
    ----------
    prog : Program
        The instance.
    lam : float or None, default None
        Continuity weight of the fixed-lambda program (4); None gives the automatic-lambda
        form of Appendix A.

    Returns
    -------
    LinearForm
        Variables, in order: ``a`` (N1 N2), ``X1+, X1-`` (E1 E2 each), ``H1+, H1-`` (E1 N2
        each), ``X2+, X2-`` (E2 E1 each), ``H2+, H2-`` (E2 N1 each), then ``y`` for fixed
        lambda; all ``>= 0``.
    """
    N1, N2 = prog.shape
    E1, E2 = prog.source.n_edges, prog.target.n_edges
    D1 = incidence(N1, prog.source.edges)
    D2 = incidence(N2, prog.target.edges)
    B1, B2 = D1.T.tocsr(), D2.T.tocsr()
    l1, l2 = prog.source.lengths, prog.target.lengths
    d1, d2 = prog.source.garbage, prog.target.garbage
    # (node disposal costs where a graph has them: a partial shape's cut)
    dn1 = np.full((1, N1), d1) if prog.source.node_garbage is None \
        else prog.source.node_garbage[None, :]
    dn2 = np.full((1, N2), d2) if prog.target.node_garbage is None \
        else prog.target.node_garbage[None, :]

    # Equalities: kron(D1, I) a - kron(I, B2) (X1+ - X1-) - (H1+ - H1-) = 0, and likewise.
    K1a = sp.kron(D1, sp.identity(N2), format="csr")
    K1x = sp.kron(sp.identity(E1), B2, format="csr")
    I1h = sp.identity(E1 * N2, format="csr")
    K2a = sp.kron(D2, sp.identity(N1), format="csr") @ _transpose_permutation(N1, N2)
    K2x = sp.kron(sp.identity(E2), B1, format="csr")
    I2h = sp.identity(E2 * N1, format="csr")
    Z = lambda r, c: sp.csr_matrix((r, c))  # noqa: E731
    nx1, nh1, nx2, nh2 = E1 * E2, E1 * N2, E2 * E1, E2 * N1
    eq1 = sp.hstack([K1a, -K1x, K1x, -I1h, I1h, Z(E1 * N2, 2 * nx2 + 2 * nh2)])
    eq2 = sp.hstack([K2a, Z(E2 * N1, 2 * nx1 + 2 * nh1), -K2x, K2x, -I2h, I2h])

    # Budgets: one row per edge, weighted L1 norm of that edge's flow and disposal.
    W1x = sp.kron(sp.identity(E1), l2[None, :], format="csr")
    W1h = sp.kron(sp.identity(E1), dn2, format="csr")
    W2x = sp.kron(sp.identity(E2), l1[None, :], format="csr")
    W2h = sp.kron(sp.identity(E2), dn1, format="csr")
    bud1 = sp.hstack([Z(E1, N1 * N2), W1x, W1x, W1h, W1h, Z(E1, 2 * nx2 + 2 * nh2)])
    bud2 = sp.hstack([Z(E2, N1 * N2 + 2 * nx1 + 2 * nh1), W2x, W2x, W2h, W2h])

    nvar = N1 * N2 + 2 * (nx1 + nh1 + nx2 + nh2)
    blocks = [eq1, eq2, bud1, bud2]
    lower = [np.zeros(E1 * N2), np.zeros(E2 * N1), np.full(E1 + E2, -np.inf)]
    phi = prog.phi.ravel()
    if lam is None:
        c = np.concatenate([phi - phi.mean(), np.zeros(nvar - N1 * N2)])
        upper = [np.zeros(E1 * N2), np.zeros(E2 * N1), np.ones(E1 + E2)]
        qa = 2.0 * prog.beta_auto
        y = None
    else:
        # Budget rows become "GEMD_e - y <= 0"; one more row fixes the total mass.
        ycol = sp.csr_matrix(np.concatenate([np.zeros(E1 * N2 + E2 * N1), -np.ones(E1 + E2)])[:, None])
        blocks = [sp.hstack([sp.vstack(blocks), ycol]),
                  sp.hstack([sp.csr_matrix(np.ones((1, N1 * N2))), Z(1, nvar - N1 * N2 + 1)])]
        y = nvar
        nvar += 1
        c = np.concatenate([phi, np.zeros(nvar - N1 * N2 - 1), [lam]])
        upper = [np.zeros(E1 * N2), np.zeros(E2 * N1), np.zeros(E1 + E2), [1.0]]
        lower.append([1.0])
        qa = 2.0 * prog.beta_fixed
    if prog.partial is not None:
        blocks, lower, upper = _marginal_rows(prog, lam, nvar, blocks, lower, upper)
    M = sp.vstack(blocks, format="csc")
    q = np.zeros(nvar)
    q[: N1 * N2] = qa
    return LinearForm(c=c, q=q, M=M, row_lower=np.concatenate(lower),
                      row_upper=np.concatenate(upper), col_lower=np.zeros(nvar),
                      col_upper=np.full(nvar, np.inf), a=slice(0, N1 * N2), y=y)


def _marginal_rows(prog: Program, lam, nvar: int, blocks, lower, upper):
    """The equality rows of a partial program's fixed marginal (see :class:`Program`).

    Fixed form: every line of the partial side sums to :attr:`Program.marginal` (these rows
    replace the total-mass row, which they imply). Automatic form: every line sums to the
    first one's.
    """
    N1, N2 = prog.shape
    sums = sp.kron(sp.identity(N1), np.ones((1, N2)), format="csr") if prog.partial == "source" \
        else sp.kron(np.ones((1, N1)), sp.identity(N2), format="csr")
    n = sums.shape[0]
    if lam is not None:
        rows = sp.hstack([sums, sp.csr_matrix((n, nvar - N1 * N2))])
        rhs = np.full(n, prog.marginal)
        return blocks[:-1] + [rows], lower[:-1] + [rhs], upper[:-1] + [rhs]
    diff = (sums[1:] - sp.vstack([sums[:1]] * (n - 1))) if n > 1 else sums[:0]
    rows = sp.hstack([diff, sp.csr_matrix((n - 1, nvar - N1 * N2))])
    return blocks + [rows], lower + [np.zeros(n - 1)], upper + [np.zeros(n - 1)]


def check_partial(partial: str | None) -> str | None:
    """The partial side of a map: None, ``"source"`` or ``"target"``.

    Parameters
    ----------
    partial : str or None

    Returns
    -------
    str or None

    Raises
    ------
    ParameterError
        Any other value.
    """
    if partial is None or (isinstance(partial, str) and partial in PARTIAL):
        return partial
    raise ParameterError(f"partial must be None, 'source' or 'target', got {partial!r}")


def check_lambda(lam: float) -> float:
    """A fixed continuity weight: a finite number ``>= 0``.

    Parameters
    ----------
    lam : float

    Returns
    -------
    float

    Raises
    ------
    ParameterError
        ``lam`` is None, not a number, not finite, or negative.
    """
    return check_float("lambda", lam, low=0.0)
