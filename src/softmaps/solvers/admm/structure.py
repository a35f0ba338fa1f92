"""The operator structure of the splitting: incidences, scalings, eigenbases.

Built once per :class:`~softmaps.program.Program` (the eigendecompositions of the two
weighted patch-graph Laplacians are the setup's main cost) and shared by every solve of it,
automatic or fixed form. ``docs/method.md`` derives the splitting.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ...gemd import incidence
from ...program import Program
from . import _kernels
from .backends import Backend, get_backend

__all__ = ["EdgeBlock", "Structure", "laplacian"]


class EdgeBlock:
    """One family of constraints: rows = edges of graph ``r``, entries on graph ``e``.

    Block 1: rows are source edges, ``R = D1 A`` ``(E1, N2)``, flows on target edges
    (``Er, Ee, ne = E1, E2, N2``). Block 2: rows are target edges, ``R = D2 A^T``
    ``(E2, N1)``, flows on source edges (``Er, Ee, ne = E2, E1, N1``). A row of the block's
    state is ``(Ee,)`` scaled flows followed by ``(ne,)`` scaled disposals.

    Parameters
    ----------
    Drow : (Er, nr) scipy.sparse matrix
        Incidence of the row graph (``D1`` ``(E1, N1)`` for block 1).
    omega : (Er,) float64 array
        Penalty weights of the rows.
    Be : (ne, Ee) scipy.sparse matrix
        Node-by-edge incidence of the other graph (``D2^T`` ``(N2, E2)`` for block 1).
    le : (Ee,) float64 array
        Edge lengths of the other graph.
    de : float
        Garbage (disposal) cost of the other graph.
    sigma_e : (Ee,) float64 array
        Flow scaling of the other graph's edges.
    kappa : float
        Scaling of the disposal part.
    Me : (ne, ne) float64 array
        ``(I + kappa^2 L_w,e)^{-1}``, ``L_w,e`` the other graph's weighted Laplacian.
    Ke : (ne, ne) scipy.sparse matrix
        ``I + kappa^2 L_w,e`` itself (the compiled kernels solve with its sparse factor).
    de_nodes : (ne,) float64 array, optional
        Disposal cost of each node of the other graph (a partial shape's cut), at most
        ``de``; None: ``de`` everywhere.
    """

    def __init__(self, Drow, omega, Be, le, de, sigma_e, kappa, Me, Ke, de_nodes=None):
        self.Drow = Drow                      # (Er, nr) sparse
        self.DrowT = Drow.T.tocsr()
        self.omega = omega                    # (Er,) row penalty weights
        self.omega_np = omega                 # (stays on NumPy for the host-side setup)
        self.kappa = float(kappa)
        self.sigma = sigma_e                  # (Ee,) flow scaling
        self.Be = Be                          # (ne, Ee) sparse
        self.le, self.de = le, float(de)
        # C = kappa diag(1/sigma) Be^T  (Ee, ne)
        self.C = sp.diags(self.kappa / sigma_e) @ Be.T.tocsr()
        self.C = sp.csr_matrix(self.C)
        self.CT = self.C.T.tocsr()
        self.M = Me                           # (ne, ne) = (I + kappa^2 L_w,e)^{-1}
        self.K = sp.csc_matrix(Ke)            # (ne, ne) = I + kappa^2 L_w,e, sparse
        self.wf = le / sigma_e                # ball weights of f'
        self.wh = np.full(Be.shape[0], de / self.kappa)  # ball weights of h'
        self.de_nodes = de_nodes
        if de_nodes is not None:
            self.wh = np.asarray(de_nodes, dtype=np.float64) / self.kappa
        self.w = np.concatenate([self.wf, self.wh])
        self.Ee = Be.shape[1]
        self.Er = Drow.shape[0]

    _ARRAYS = ("Drow", "DrowT", "omega", "sigma", "Be", "le", "C", "CT", "M", "wf", "wh", "w")

    def to_backend(self, bk: Backend):
        """Move the arrays to ``bk`` (sparse matrices become dense there), in place.

        Parameters
        ----------
        bk : Backend
            Target array backend.
        """
        for name in self._ARRAYS:
            setattr(self, name, bk.asarray(getattr(self, name)))
        if self.de_nodes is not None:
            self.de_nodes = bk.asarray(self.de_nodes)

    def right(self, G):
        """``G @ C``, the disposals moved by the flows ``G``.

        Parameters
        ----------
        G : (Er, Ee) array
            Scaled flows, one row per edge of the row graph.

        Returns
        -------
        (Er, ne) array
        """
        return (self.CT @ G.T).T

    def rightT(self, Y):
        """``Y @ C^T``, the adjoint of :meth:`right`.

        Parameters
        ----------
        Y : (Er, ne) array

        Returns
        -------
        (Er, Ee) array
        """
        return (self.C @ Y.T).T


def laplacian(n, edges, weights):
    """Dense weighted graph Laplacian ``D^T diag(weights) D`` and the incidence ``D``.

    Parameters
    ----------
    n : int
        Number of nodes.
    edges : (E, 2) int64 array
        Edges ``(i, k)``.
    weights : (E,) float64 array
        Edge weights.

    Returns
    -------
    L : (n, n) float64 array
        The weighted Laplacian.
    D : (E, n) scipy.sparse.csr_matrix
        The signed edge-by-node incidence (:func:`softmaps.gemd.incidence`).
    """
    D = incidence(n, edges)
    return (D.T @ sp.diags(weights) @ D).toarray(), D


class Structure:
    """Everything of the splitting that depends on the program's graphs only.

    Flows are scaled by ``sigma = l^flow_power``, rows weighted by ``omega = c / sigma^2`` so
    that the x-step's Laplacians commute with the eigenbases ``V1, V2``; ``grid`` holds the
    eigenvalues of the x-step's Sylvester operator (without ``rho`` and the diagonal part),
    ``corr_grid`` those of the Laplacian pair of the dual correction, both ``(N1, N2)``.
    ``b1`` and ``b2`` are the two :class:`EdgeBlock` (source-edge rows, target-edge rows).

    Parameters
    ----------
    prog : Program
        The program with ``N1`` source and ``N2`` target patches.
    flow_power : float
        Flows are scaled by ``sigma = l^flow_power`` (0: unscaled).
    kappa_factor : float
        Disposal scaling ``kappa = kappa_factor * d`` of each block.
    block_weight : float
        Penalty of the source-edge block relative to the target-edge block.
    """

    def __init__(self, prog: Program, flow_power: float, kappa_factor: float,
                 block_weight: float = 1.0):
        N1, N2 = prog.shape
        g1, g2 = prog.source, prog.target
        l1, l2 = g1.lengths, g2.lengths
        self.N1, self.N2 = N1, N2
        # Flow scaling sigma = l^p (normalised), row weights omega = c / sigma^2 (commuting).
        s1 = (l1 / l1.mean()) ** flow_power
        s2 = (l2 / l2.mean()) ** flow_power
        s1 = s1 * l1.mean()
        s2 = s2 * l2.mean()
        # block_weight: relative penalty of block 1 (source edges) over block 2
        gw1, gw2 = np.sqrt(block_weight), 1.0 / np.sqrt(block_weight)
        om1 = gw1 * (l1.mean() / s1) ** 2
        om2 = gw2 * (l2.mean() / s2) ** 2
        c1 = gw1 * l1.mean() ** 2
        c2 = gw2 * l2.mean() ** 2
        Lw1, D1 = laplacian(N1, g1.edges, 1.0 / s1**2)
        Lw2, D2 = laplacian(N2, g2.edges, 1.0 / s2**2)
        lam1, V1 = np.linalg.eigh(Lw1)
        lam2, V2 = np.linalg.eigh(Lw2)
        lam1 = np.maximum(lam1, 0.0)
        lam2 = np.maximum(lam2, 0.0)
        lam1[0] = lam2[0] = 0.0
        self.V1, self.V2, self.lam1, self.lam2 = V1, V2, lam1, lam2
        # row-major transposes for the compiled path's transforms by row halves
        self.V1T, self.V2T = np.ascontiguousarray(V1.T), np.ascontiguousarray(V2.T)
        # kappa: scaling of the disposal part; default balances it with the flows.
        k1 = kappa_factor * g1.garbage
        k2 = kappa_factor * g2.garbage
        M1 = (V1 / (1.0 + k1**2 * lam1)) @ V1.T
        M2 = (V2 / (1.0 + k2**2 * lam2)) @ V2.T
        # (the Laplacians' nonzeros: the patch graphs' sparsity)
        K1 = sp.identity(N1) + k1**2 * sp.csc_matrix(Lw1)
        K2 = sp.identity(N2) + k2**2 * sp.csc_matrix(Lw2)
        self.b1 = EdgeBlock(D1, om1, D2.T.tocsr(), l2, g2.garbage, s2, k2, M2, K2,
                            g2.node_garbage)
        self.b2 = EdgeBlock(D2, om2, D1.T.tocsr(), l1, g1.garbage, s1, k1, M1, K1,
                            g1.node_garbage)
        # Eigenvalue grid of the A-system (without rho and the diagonal part).
        self.grid = (k2**2 * c1 * lam1[:, None] / (1.0 + k2**2 * lam2[None, :])
                     + k1**2 * c2 * lam2[None, :] / (1.0 + k1**2 * lam1[:, None]))
        # Unweighted-or-weighted Laplacian pair for dual corrections: D^T Omega D = c Lw.
        self.corr_grid = c1 * lam1[:, None] + c2 * lam2[None, :]
        self.c1, self.c2 = c1, c2
        self.D1, self.D2 = D1, D2
        self.D1T, self.D2T = D1.T.tocsr(), D2.T.tocsr()
        self.B1, self.B2 = D1.T.tocsr(), D2.T.tocsr()
        self.l1, self.l2 = l1, l2
        self.d1, self.d2 = g1.garbage, g2.garbage
        self.grid_np = self.grid
        self.xp = np
        self.bk = get_backend("numpy")
        self._csr = None   # the compiled sparse products' matrices (use_compiled)
        self.factors = None   # the blocks' Factor of I + kappa^2 L_w (use_compiled)

    def use_compiled(self) -> None:
        """Form the sparse products of the bounds (:meth:`R1`, :meth:`R2`, :meth:`T`,
        :meth:`dual_norms`, :meth:`correction`, :meth:`flow_gemd_bounds`) with the compiled
        kernels (NumPy backend, Numba installed): the same values, without SciPy's per-call
        overhead, which is most of their cost at these sizes. Also factors each block's
        ``I + kappa^2 L_w`` once for every solve's kernels (:attr:`factors`).
        """
        CSR = _kernels.CSR
        self.factors = (_kernels.Factor(self.b1.K), _kernels.Factor(self.b2.K))
        # (the blocks' node-by-edge incidences Be are D2^T and D1^T)
        self._csr = dict(D1=CSR(self.D1), D2=CSR(self.D2), D1T=CSR(self.D1T),
                         D2T=CSR(self.D2T))
        n2 = np.full(self.N2, float(self.d2)) if self.b1.de_nodes is None \
            else np.asarray(self.b1.de_nodes, dtype=np.float64)
        n1 = np.full(self.N1, float(self.d1)) if self.b2.de_nodes is None \
            else np.asarray(self.b2.de_nodes, dtype=np.float64)
        self._node_costs = (n2, n1)

    def _times(self, name: str, X):
        """The sparse matrix ``name`` times the dense ``X`` (compiled when set up)."""
        if self._csr is not None:
            return _kernels.csr_times(self._csr[name], X)
        return getattr(self, name) @ X

    _ARRAYS = ("V1", "V2", "grid", "corr_grid", "D1", "D2", "D1T", "D2T", "B1", "B2",
               "l1", "l2")

    def to_backend(self, bk: Backend):
        """Move the arrays of the ADMM loop to ``bk``, in place (no-op for NumPy).

        Parameters
        ----------
        bk : Backend
            Target array backend.
        """
        if bk.is_numpy:
            return
        for name in self._ARRAYS:
            setattr(self, name, bk.asarray(getattr(self, name)))
        self.b1.to_backend(bk)
        self.b2.to_backend(bk)
        self.xp, self.bk = bk.xp, bk

    # --- eigenbasis transforms
    def to_eig(self, X):
        """``V1^T X V2``: a map into the eigenbases of the two weighted Laplacians.

        Parameters
        ----------
        X : (N1, N2) array

        Returns
        -------
        (N1, N2) array
        """
        return self.V1.T @ X @ self.V2

    def from_eig(self, X):
        """``V1 X V2^T``, the inverse of :meth:`to_eig`.

        Parameters
        ----------
        X : (N1, N2) array

        Returns
        -------
        (N1, N2) array
        """
        return self.V1 @ X @ self.V2.T

    # --- operator pieces
    def R1(self, A):
        """``D1 A``: differences of the rows of ``A`` along the source edges.

        Parameters
        ----------
        A : (N1, N2) array

        Returns
        -------
        (E1, N2) array
        """
        return self._times("D1", A)

    def R2(self, A):
        """``D2 A^T``: differences of the columns of ``A`` along the target edges.

        Parameters
        ----------
        A : (N1, N2) array

        Returns
        -------
        (E2, N1) array
        """
        return self._times("D2", A.T)

    def T(self, U1, U2):
        """``D1^T U1 + U2^T D2``, the adjoint of ``A -> (R1(A), R2(A))``.

        Parameters
        ----------
        U1 : (E1, N2) array
            Potentials of the source edges.
        U2 : (E2, N1) array
            Potentials of the target edges.

        Returns
        -------
        (N1, N2) array
        """
        return self._times("D1T", U1) + self._times("D2T", U2).T

    def dual_norms(self, U1, U2):
        """``N_2^*`` of the rows of ``U1`` and ``N_1^*`` of the rows of ``U2``.

        ``N_g^*(u) = max(max_j |u_j| / d_g, max_{(p, q)} |u_p - u_q| / l_pq)`` is the dual
        norm of the GEMD of graph ``g``.

        Parameters
        ----------
        U1 : (E1, N2) array
        U2 : (E2, N1) array

        Returns
        -------
        n1 : (E1,) array
        n2 : (E2,) array
        """
        xp = self.xp
        if self._csr is not None:
            c = self._csr
            return (_kernels.dual_norm_rows(U1, c["D2"], self.l2, self._node_costs[0]),
                    _kernels.dual_norm_rows(U2, c["D1"], self.l1, self._node_costs[1]))
        # (with disposal costs per node, the potential's bound at node v is its cost)
        g1 = self.b1.de_nodes
        g2 = self.b2.de_nodes
        n1 = xp.maximum(xp.max(xp.abs(U1), axis=1) / self.d2 if g1 is None
                        else xp.max(xp.abs(U1) / g1, axis=1),
                        xp.max(xp.abs((self.D2 @ U1.T).T / self.l2), axis=1))
        n2 = xp.maximum(xp.max(xp.abs(U2), axis=1) / self.d1 if g2 is None
                        else xp.max(xp.abs(U2) / g2, axis=1),
                        xp.max(xp.abs((self.D1 @ U2.T).T / self.l1), axis=1))
        return n1, n2

    def correction(self, Delta):
        """``(dU1, dU2)`` with ``T(dU1, dU2) = Delta`` (``Delta`` must sum to zero).

        ``dU1 = Omega1 D1 X``, ``dU2 = Omega2 D2 X^T`` with
        ``c1 Lw1 X + X c2 Lw2 = Delta`` solved in the eigenbases.

        Parameters
        ----------
        Delta : (N1, N2) array
            Change of the reduced cost, summing to zero.

        Returns
        -------
        dU1 : (E1, N2) array
        dU2 : (E2, N1) array
        """
        H = self.to_eig(Delta)
        g = self.bk.copy(self.corr_grid)
        g[0, 0] = 1.0
        H = H / g
        H[0, 0] = 0.0
        X = self.from_eig(H)
        dU1 = self.b1.omega[:, None] * self._times("D1", X) * 1.0
        dU2 = self.b2.omega[:, None] * self._times("D2", X.T)
        # omega = c / sigma^2 and Lw = D^T diag(1/sigma^2) D: T(dU) = c1 Lw1 X + X c2 Lw2.
        return dU1, dU2

    def flow_gemd_bounds(self, A, G1, G2):
        """Upper bounds of every edge GEMD of ``A`` from the scaled flows ``G1, G2``.

        Each bound is the GEMD objective of the flows (unscaled) with the disposal that
        closes the balance exactly, so it is at least the edge's exact GEMD.

        Parameters
        ----------
        A : (N1, N2) array
        G1 : (E1, E2) array
            Scaled flows on the target edges, one row per source edge.
        G2 : (E2, E1) array
            Scaled flows on the source edges, one row per target edge.

        Returns
        -------
        list of two arrays
            ``[e1, e2]``: ``(E1,)`` bounds of the source edges, ``(E2,)`` of the target edges.
        """
        out = []
        # (block 1's node-by-edge incidence Be is D2^T, block 2's D1^T)
        for b, R, G, Be in ((self.b1, self.R1(A), G1, "D2T"), (self.b2, self.R2(A), G2, "D1T")):
            f = G / b.sigma
            h = R - self._times(Be, f.T).T
            disposal = (b.de * self.xp.sum(self.xp.abs(h), axis=1) if b.de_nodes is None
                        else self.xp.abs(h) @ b.de_nodes)
            out.append(self.xp.abs(f) @ b.le + disposal)
        return out
