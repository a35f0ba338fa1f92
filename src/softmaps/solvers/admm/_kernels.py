"""Compiled kernels of the fast solver (optional: used when Numba is installed).

In NumPy, most of an ADMM iteration is spent on the two edge blocks ``(E, E' + N')``: the
flows of the x-step (a product with the scaled incidence ``C``), the over-relaxed point, the
row-wise weighted-l1 projections (each Michelot-Newton step a handful of full passes with
temporaries) and the multiplier update. :func:`edge_block` does all of it row by row with
the row in cache, in place, from the x-step's map (forming the block's differences and
their product with ``(I + kappa^2 L_w)^{-1}`` itself, by the sparse :class:`Factor` of
``I + kappa^2 L_w``), and forms the ``Q + P C`` of the next x-step on the way
(:func:`split_sum` does that alone, for a step that starts from a changed state); each
edge's two endpoints replace the sparse matrix. :func:`x_step` runs the
x-step's Sylvester solve, :func:`nonneg_step` the ``A >= 0`` block. The kernels release the
GIL and work in fixed halves: with ``Solver(program, n_threads=2)`` the halves run side by
side in Numba's threads, with the same result as on one thread.

Both paths compute the same exact projection (the same finite Newton iteration on the
threshold, started from the caller's guess), so they agree to rounding.

Install with ``pip install softmaps[fast]``; ``SOFTMAPS_NO_NUMBA=1`` forces the NumPy path
(as does ``Solver(program, compiled=False)``). The first use compiles the kernels and
caches them on disk.
"""
from __future__ import annotations

import os
import threading

import numpy as np

__all__ = ["available", "edge_block", "edge_ends", "nonneg_step", "proj_l1_rows", "proj_simplex",
           "split_sum", "x_step", "EdgeWork", "XWork", "CSR", "Factor", "csr_times",
           "dual_norm_rows", "EDGE_PARTS"]

_compiled = None
_failed = False
_PARALLEL = threading.Lock()    # held while a thread runs a parallel kernel
#: Row ranges of an edge block in :func:`edge_block` (fixed, so that the iterates are the same
#: on one thread or two).
EDGE_PARTS = 2


def available() -> bool:
    """Whether the compiled kernels can be used (Numba importable, not disabled).

    Returns
    -------
    bool
    """
    return _load() is not None


def _load():
    global _compiled, _failed
    if _compiled is not None or _failed:
        return _compiled
    if os.environ.get("SOFTMAPS_NO_NUMBA", "") not in ("", "0"):
        _failed = True
        return None
    try:
        from . import _numba_kernels
    except ImportError:
        _failed = True
        return None
    _compiled = dict(proj_rows=_numba_kernels.proj_rows, split_sum=_numba_kernels.split_sum,
                     edge_block=_numba_kernels.edge_block,
                     edge_block_parallel=_numba_kernels.edge_block_parallel,
                     x_step=_numba_kernels.x_step,
                     x_step_parallel=_numba_kernels.x_step_parallel,
                     proj_simplex=_numba_kernels.proj_simplex,
                     nonneg_step=_numba_kernels.nonneg_step,
                     csr_times=_numba_kernels.csr_times,
                     factor_solve_rows=_numba_kernels.factor_solve_rows,
                     dual_norm_rows=_numba_kernels.dual_norm_rows)
    return _compiled


def proj_l1_rows(X: np.ndarray, w: np.ndarray, t0: np.ndarray, cone: bool,
                 tau0: np.ndarray | None = None, out: np.ndarray | None = None):
    """Compiled :func:`softmaps.solvers.admm.projections.proj_l1_rows` with a warm start.

    The solver runs the same row projection inside :func:`edge_block`; this entry point
    checks it on its own against the NumPy one (tests).

    Parameters
    ----------
    X : (R, n) float64 array
        Rows to project.
    w : (n,) float64 array
        Positive weights.
    t0 : (R,) float64 array
        Radii (ball) or cone heights.
    cone : bool
        Project on the cone ``{(z, t) : ||z||_w <= t}`` instead of the balls.
    tau0 : (R,) float64 array, optional
        Thresholds of a nearby problem (the previous iteration): a guess only, the result is
        exact whatever it is.
    out : (R, n) float64 array, optional
        Array to write the projection into (may be a view).

    Returns
    -------
    Z : (R, n) float64 array
        The projection of each row (``out`` when given).
    tau : (R,) float64 array
        The thresholds.

    Raises
    ------
    RuntimeError
        The compiled kernels are unavailable (see :func:`available`).
    """
    kernels = _get()
    Z = np.empty_like(X) if out is None else out
    tau = np.empty(X.shape[0])
    warm = tau0 is not None
    kernels["proj_rows"](X, w, t0, bool(cone), tau0 if warm else tau, warm, Z, tau)
    return Z, tau


def edge_ends(C) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The two entries of each row of a scaled incidence ``C`` (the kernels' form of ``C``).

    Parameters
    ----------
    C : (Ee, ne) scipy.sparse matrix
        One row per edge, two nonzero entries (its endpoints).

    Returns
    -------
    ia, ib : (Ee,) int64 arrays
        Columns of the two entries of each row.
    ca, cb : (Ee,) float64 arrays
        Their values.

    Raises
    ------
    ValueError
        A row without exactly two distinct entries.
    """
    C = C.tocsr(copy=True)
    C.sum_duplicates()
    C.sort_indices()
    if not np.all(np.diff(C.indptr) == 2):
        # make_graph rejects self-loops, so this is an internal invariant
        raise ValueError("every edge needs two distinct endpoints")
    idx = C.indices.astype(np.int64)
    return idx[0::2].copy(), idx[1::2].copy(), C.data[0::2].copy(), C.data[1::2].copy()


def split_sum(Z: np.ndarray, W: np.ndarray, ends, n_v: int) -> np.ndarray:
    """``Q + P C`` for ``P, Q`` = the flow and disposal columns of ``Z - W``.

    Parameters
    ----------
    Z, W : (R, Ee + ne) float64 arrays
        Split variable and scaled multiplier of one edge block.
    ends : tuple
        :func:`edge_ends` of ``C`` ``(Ee, ne)``.
    n_v : int
        ``ne``.

    Returns
    -------
    Y : (R, ne) float64 array

    Raises
    ------
    RuntimeError
        The compiled kernels are unavailable (see :func:`available`).
    """
    Y = np.empty((Z.shape[0], n_v))
    _get()["split_sum"](Z, W, *ends, Y)
    return Y


def edge_block(Z: np.ndarray, W: np.ndarray, Amap: np.ndarray, d_ends, kappa: float,
               Y: np.ndarray, K: Factor, ends, relax: float, w: np.ndarray,
               t0: np.ndarray, cone: bool, tau0: np.ndarray | None, om: np.ndarray,
               want_x: bool, parallel: bool = False, work: EdgeWork | None = None):
    """Flows, over-relaxation, row projections and multiplier update of one edge block from
    the x-step's map, in place, fused with the :func:`split_sum` of the next step.

    ``R = kappa D A`` and ``Yp = (R - Y) M``, ``M = (I + kappa^2 L_w)^{-1}`` (by the sparse
    factor ``K`` of ``I + kappa^2 L_w``) are formed row range by row range inside the kernel;
    then ``G = P + Yp C^T`` with ``P = (Z - W)[:, :Ee]``, ``Kx = [G, R - G C]``,
    ``V = relax Kx + (1 - relax) Z + W``; each row of ``V`` is projected (as
    :func:`proj_l1_rows`, warm-started at ``tau0``) into ``Z``, and ``W = V - Z``. The rows
    are always taken in :data:`EDGE_PARTS` ranges (each with its own solves), so the
    result is the same whether the ranges run one after another or side by side.

    Parameters
    ----------
    Z, W : (R, Ee + ne) float64 arrays, C-contiguous
        The block's split variable and scaled multiplier; overwritten by the new ones.
    Amap : (n, ne) float64 array, C-contiguous
        The map ``A`` (source-edge block) or ``A^T`` (target-edge block).
    d_ends : tuple
        :func:`edge_ends` of the incidence ``D`` ``(R, n)`` of the block's rows.
    kappa : float
        The block's disposal scale.
    Y : (R, ne) float64 array
        ``Q + P C`` of the state.
    K : Factor
        The factor of ``I + kappa^2 L_w`` ``(ne, ne)``, ``L_w`` the other graph's weighted
        Laplacian.
    ends : tuple
        :func:`edge_ends` of ``C`` ``(Ee, ne)``.
    relax : float
        Over-relaxation factor.
    w, t0, cone, tau0
        As in :func:`proj_l1_rows`.
    om : (R,) float64 array
        Row weights of the residual norm.
    want_x : bool
        Also return the flows ``G`` and ``Ux = (R - G C) - Z_h + W_h`` (the disposal
        multipliers of the x-step up to the factor ``kappa rho omega``), for the bounds.
    parallel : bool
        Run the ranges side by side in Numba's threads. Only one thread of the process at a
        time runs the parallel kernel (Numba's default threading layer is not thread-safe);
        a concurrent call runs its ranges one after another.
    work : EdgeWork, optional
        Buffers to reuse (a solver's steps): the returned ``tau`` and ``Ynext`` are then
        two of its arrays, overwritten by the call after next.

    Returns
    -------
    G : (R, Ee) float64 array or None
        The flows (``want_x`` only).
    tau : (R,) float64 array
        The projection thresholds.
    res : float
        ``sum_i om_i ||(Zn, Wn)_i - (Z, W)_i||^2``.
    Ux : (R, ne) float64 array or None
        The x-step's disposal multipliers, unscaled (``want_x`` only).
    Ynext : (R, ne) float64 array
        ``Q + P C`` of the new iterate.

    Raises
    ------
    RuntimeError
        The compiled kernels are unavailable (see :func:`available`).
    """
    n_rows, n_e, n_v = Z.shape[0], len(ends[0]), Y.shape[1]
    if work is None:
        work = EdgeWork(n_rows, n_v)
    G, Ux = _edge_outputs(n_rows, n_e, n_v, want_x)
    T, Yp, res = work.T, work.Yp, work.res
    tau, Ynext = work.next()
    warm = tau0 is not None
    args = (EDGE_PARTS, Amap, *d_ends, float(kappa), Y, K.parts, T, Z, W, Yp, *ends,
            float(relax),
            w, t0, bool(cone), tau0 if warm else tau, warm, om, bool(want_x), G, Ux, tau, res,
            Ynext)
    _run("edge_block", args, parallel)
    return (G if want_x else None), tau, float(res.sum()), (Ux if want_x else None), Ynext


def x_step(Y1: np.ndarray, Y2: np.ndarray, d_ends1, d_ends2, om1: np.ndarray,
           om2: np.ndarray, K1: Factor, K2: Factor, c1: float, c2: float,
           base: np.ndarray, V1: np.ndarray, V1T: np.ndarray, V2: np.ndarray,
           V2T: np.ndarray, dg: np.ndarray, zero_mode: bool,
           parallel: bool = False, work: XWork | None = None,
           incremental: bool = False) -> np.ndarray:
    """The map of the x-step: ``A = V1 [(V1^T rhs V2) / dg] V2^T`` with
    ``rhs = base + c1 (D1^T (om1 Y1)) M1 + c2 [(D2^T (om2 Y2)) M2]^T``, ``M1, M2`` the
    inverses of the blocks' ``I + kappa^2 L_w`` (by their sparse factors ``K1, K2``).

    The work is done in fixed halves (the two right-hand side terms, then the two halves of
    the rows of each transform), side by side in Numba's threads when ``parallel`` (and no
    other thread runs a parallel kernel): the same result either way.

    An *incremental* step does the four products in single precision on the change of
    ``rhs`` since the last step with ``work`` and adds the result to that step's map (the
    map is linear in ``rhs``, and ``dg`` must be the same): the products about twice as
    fast, and their rounding relative to the change, which vanishes as the iteration
    converges.

    Parameters
    ----------
    Y1, Y2 : (E1, N2), (E2, N1) float64 arrays
        ``Q + P C`` of the two edge blocks.
    d_ends1, d_ends2 : tuple
        :func:`edge_ends` of the incidences ``D1`` ``(E1, N1)`` and ``D2`` ``(E2, N2)``.
    om1, om2 : (E1,), (E2,) float64 arrays
        The blocks' row weights.
    K1, K2 : Factor
        The factors of the blocks' ``I + kappa^2 L_w`` (``(N2, N2)`` and ``(N1, N1)``).
    c1, c2 : float
        ``rho kappa`` of each block.
    base : (N1, N2) float64 array, C-contiguous
        The rest of the right-hand side.
    V1, V1T, V2, V2T : float64 arrays (float32: incremental), C-contiguous
        The eigenbases of the two weighted Laplacians and their transposes.
    dg : (N1, N2) float64 array (float32: incremental)
        The system's diagonal in the eigenbasis.
    zero_mode : bool
        Keep the ``(0, 0)`` mode at zero.
    parallel : bool
        Use Numba's threads.
    work : XWork, optional
        Scratch buffers to reuse (a solver's steps), and the last step's data.
    incremental : bool
        An incremental step (``work`` single, after a step with the same ``dg``).

    Returns
    -------
    A : (N1, N2) float64 array

    Raises
    ------
    RuntimeError
        The compiled kernels are unavailable (see :func:`available`).
    ValueError
        An incremental step without a single-precision ``work`` that holds a step, or
        operands of the wrong precision.
    """
    N1, N2 = base.shape
    A = np.empty((N1, N2))
    work = work if work is not None else XWork(N1, N2)
    want = np.float32 if incremental else np.float64
    if incremental and (work.single is None or not work.ready):
        raise ValueError("an incremental x-step needs single buffers after a step")
    if any(a.dtype != want for a in (V1, V1T, V2, V2T, dg)):
        raise ValueError(f"x_step: the eigenbases and dg must be {np.dtype(want).name}")
    bufs = work.single if incremental else work.full + (A,)
    args = (Y1, om1, *d_ends1, K1.parts, Y2, om2, *d_ends2, K2.parts, float(c1), float(c2),
            base, V1, V1T, V2, V2T, dg, bool(zero_mode), *work.bufs, *bufs,
            bool(incremental), work.single is not None, work.prev, work.Aprev, A)
    _run("x_step", args, parallel)
    work.ready = True
    return A


def proj_simplex(v: np.ndarray, total: float = 1.0) -> np.ndarray:
    """Compiled :func:`softmaps.solvers.admm.projections.proj_simplex` (same iteration).

    Parameters
    ----------
    v : float64 array, any shape
        The point (all entries one vector).
    total : float
        Sum of the simplex.

    Returns
    -------
    float64 array, shaped like ``v``

    Raises
    ------
    RuntimeError
        The compiled kernels are unavailable (see :func:`available`).
    """
    flat = np.ascontiguousarray(v, dtype=np.float64).reshape(-1)
    out = np.empty_like(flat)
    _get()["proj_simplex"](flat, float(total), out)
    return out.reshape(np.shape(v))


def nonneg_step(A: np.ndarray, Z0: np.ndarray, W0: np.ndarray, relax: float, simplex: bool,
                Z0n: np.ndarray, W0n: np.ndarray) -> float:
    """The ``A >= 0`` block of a step: ``V = relax A + (1 - relax) Z0 + W0``, ``Z0n`` = its
    projection on the simplex (``simplex``) or the orthant, ``W0n = V - Z0n``.

    Parameters
    ----------
    A, Z0, W0 : (N1, N2) float64 arrays, C-contiguous
        The x-step's map, the block's split variable and its scaled multiplier.
    relax : float
        Over-relaxation factor.
    simplex : bool
        The simplex of sum 1 (fixed form) instead of the orthant.
    Z0n, W0n : (N1, N2) float64 arrays, C-contiguous
        Output (may be ``Z0, W0``: updated in place).

    Returns
    -------
    float
        ``||Z0n - Z0||^2 + ||W0n - W0||^2``.

    Raises
    ------
    RuntimeError
        The compiled kernels are unavailable (see :func:`available`).
    """
    V = np.empty(A.size)
    return float(_get()["nonneg_step"](A.reshape(-1), Z0.reshape(-1), W0.reshape(-1),
                                        float(relax), 1.0, bool(simplex), V,
                                        Z0n.reshape(-1), W0n.reshape(-1)))


class CSR:
    """A SciPy sparse matrix for the compiled sparse products (:func:`csr_times`).

    Parameters
    ----------
    M : (R, n) scipy.sparse matrix

    Attributes
    ----------
    pairs : tuple of four (R,) arrays or None
        Where every row has exactly two stored entries (an incidence) and the storage is
        canonical: :func:`edge_ends` of ``M``, whose order is then the storage order
        (:func:`dual_norm_rows`).
    """

    def __init__(self, M) -> None:
        M = M.tocsr()
        self.shape = M.shape
        self.indptr = M.indptr.astype(np.int64)
        self.indices = M.indices.astype(np.int64)
        self.data = np.asarray(M.data, dtype=np.float64)
        two = M.has_canonical_format and np.all(np.diff(self.indptr) == 2)
        self.pairs = edge_ends(M) if two else None


class Factor:
    """Sparse factor of a symmetric positive definite matrix ``K``, for the kernels' products
    with ``K^{-1}``.

    The edge blocks and the x-step multiply by ``M = (I + kappa^2 L_w)^{-1}`` (``L_w`` a
    patch graph's weighted Laplacian). ``M`` is dense, but ``K = I + kappa^2 L_w`` has the
    sparsity of the patch graph and, in a fill-reducing order, so does its factor: at 320
    patches about 2,200 entries against ``M``'s 102,400. Solving with the factor costs
    ``4 nnz(L)`` operations per right-hand side against ``2 n^2`` for the product with
    ``M``, and is closer to ``K^{-1}`` than ``M`` formed from an eigendecomposition.

    SuperLU (``scipy.sparse.linalg.splu``) factors ``K`` in its symmetric mode (minimum
    degree on ``K``, diagonal pivots): ``K[g][:, c] = L U``.

    Parameters
    ----------
    K : (n, n) scipy.sparse matrix
        Symmetric positive definite.

    Attributes
    ----------
    parts : tuple
        ``(gather, scatter, Lp, Li, Lx, Up, Ui, Ux, dinv)``: ``g``, ``c``, the strictly lower
        part of ``L`` and the strictly upper part of ``U`` (CSC), ``1 / diag(U)``.
    nnz : int
        Entries of the two triangular factors.

    Raises
    ------
    ValueError
        ``K`` is not square, or its factor has a pivot that is not positive and finite.
    """

    def __init__(self, K) -> None:
        import scipy.sparse as sp
        from scipy.sparse.linalg import splu

        K = sp.csc_matrix(K, dtype=np.float64)
        if K.shape[0] != K.shape[1]:
            raise ValueError(f"Factor needs a square matrix, got shape {K.shape}")
        lu = splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options=dict(SymmetricMode=True))
        U = lu.U.tocsc()
        d = U.diagonal()
        if not np.all(np.isfinite(d) & (d > 0)):
            raise ValueError("Factor needs a symmetric positive definite matrix")
        L = sp.tril(lu.L, -1, format="csc")
        U = sp.triu(U, 1, format="csc")
        self.shape = K.shape
        self.nnz = int(L.nnz + U.nnz + len(d))

        def ints(a):
            return np.ascontiguousarray(a, dtype=np.int64)

        self.parts = (ints(np.argsort(lu.perm_r)), ints(np.argsort(lu.perm_c)),
                      ints(L.indptr), ints(L.indices), np.ascontiguousarray(L.data),
                      ints(U.indptr), ints(U.indices), np.ascontiguousarray(U.data),
                      1.0 / d)

    def solve_rows(self, T: np.ndarray) -> np.ndarray:
        """``T K^{-1}`` (``K`` is symmetric: each row of ``T`` solved), as in the kernels.

        Parameters
        ----------
        T : (R, n) float64 array

        Returns
        -------
        (R, n) float64 array

        Raises
        ------
        RuntimeError
            The compiled kernels are unavailable (see :func:`available`).
        """
        T = np.ascontiguousarray(T, dtype=np.float64)
        out = np.empty_like(T)
        _get()["factor_solve_rows"](T, 0, T.shape[0], self.parts, out)
        return out


def csr_times(M: CSR, X: np.ndarray) -> np.ndarray:
    """``M @ X`` for a :class:`CSR` ``M`` and a dense ``X``: the same floating-point operations,
    in the same order, as SciPy's product of the matrix ``M`` was made from.

    Parameters
    ----------
    M : CSR
        ``(R, n)``.
    X : (n, k) float64 array
        Any layout.

    Returns
    -------
    (R, k) float64 array

    Raises
    ------
    RuntimeError
        The compiled kernels are unavailable (see :func:`available`).
    """
    out = np.empty((M.shape[0], X.shape[1]))
    _get()["csr_times"](M.indptr, M.indices, M.data, X, out)
    return out


def dual_norm_rows(U: np.ndarray, D: CSR, lengths: np.ndarray,
                   node_cost: np.ndarray) -> np.ndarray:
    """The GEMD dual norm of every row of ``U``: ``max(max_j |U_ij| / c_j,
    max_f |(D U_i)_f| / l_f)`` (the products as :func:`csr_times`; NaN where a row has NaN).

    Parameters
    ----------
    U : (R, n) float64 array
        Potentials.
    D : CSR
        Incidence ``(F, n)`` of the graph (two entries in every row: :attr:`CSR.pairs`).
    lengths : (F,) float64 array
        Its edge lengths.
    node_cost : (n,) float64 array
        Disposal cost of each node.

    Returns
    -------
    (R,) float64 array

    Raises
    ------
    ValueError
        ``D`` is not an incidence in canonical storage (:attr:`CSR.pairs` is None).
    RuntimeError
        The compiled kernels are unavailable (see :func:`available`).
    """
    if D.pairs is None:
        raise ValueError("dual_norm_rows needs an incidence in canonical CSR storage")
    out = np.empty(U.shape[0])
    work = np.empty(U.shape[1] + len(lengths))
    _get()["dual_norm_rows"](U, *D.pairs, lengths, node_cost, out, work)
    return out


def _edge_outputs(n_rows: int, n_e: int, n_v: int, want_x: bool):
    """The flows and multipliers an edge kernel writes: ``G, Ux`` (placeholders unless
    ``want_x``; new arrays, since a bound check keeps them)."""
    G = np.empty((n_rows, n_e)) if want_x else np.empty((1, 1))
    Ux = np.empty((n_rows, n_v)) if want_x else np.empty((1, 1))
    return G, Ux


class EdgeWork:
    """Buffers of :func:`edge_block` for one edge block, reused from step to step.

    The kernel's scratch (``T``, ``Yp``, the rows' residuals) is overwritten by every
    call. The thresholds and the next ``Q + P C`` that a call returns are read by the next
    call (as ``tau0`` and ``Y``), so they alternate between two arrays each.

    Parameters
    ----------
    n_rows : int
        Rows of the block (its edges).
    n_v : int
        Patches of the other surface.
    """

    def __init__(self, n_rows: int, n_v: int) -> None:
        self.T, self.Yp = np.empty((n_rows, n_v)), np.empty((n_rows, n_v))
        self.res = np.empty(n_rows)
        self._pairs = [(np.empty(n_rows), np.empty((n_rows, n_v))) for _ in range(2)]
        self._turn = 0

    def next(self) -> tuple[np.ndarray, np.ndarray]:
        """The thresholds and ``Q + P C`` arrays for the next call (not the last call's)."""
        self._turn ^= 1
        return self._pairs[self._turn]


class XWork:
    """Scratch buffers of :func:`x_step` for one program's sizes, reused from step to step,
    and the last step's right-hand side and map (for an incremental step).

    Parameters
    ----------
    N1, N2 : int
        Patches of the two surfaces.
    single : bool
        Also hold the buffers of incremental steps in single precision.
    """

    def __init__(self, N1: int, N2: int, single: bool = False) -> None:
        self.bufs = (np.empty((N1, N2)), np.empty((N2, N1)), np.empty((N1, N2)),
                     np.empty((N2, N1)))
        self.full = tuple(np.empty((N1, N2)) for _ in range(3))
        self.single = (tuple(np.empty((N1, N2), np.float32) for _ in range(4)) if single
                       else None)
        # (only incremental steps need the last step's right-hand side and map)
        shape = (N1, N2) if single else (0, 0)
        self.prev, self.Aprev = np.empty(shape), np.empty(shape)
        #: ``prev`` and ``Aprev`` hold a step's (an incremental step may follow)
        self.ready = False


def _run(name: str, args: tuple, parallel: bool) -> None:
    """Kernel ``name`` on ``args``: its parallel form when asked for and no other thread of
    the process runs one (Numba's default threading layer is not thread-safe), else the
    serial one (the same result)."""
    if parallel and _PARALLEL.acquire(blocking=False):
        try:
            _get()[name + "_parallel"](*args)
        finally:
            _PARALLEL.release()
    else:
        _get()[name](*args)


def _get():
    kernels = _load()
    if kernels is None:
        raise RuntimeError("compiled kernels unavailable (Numba not installed or disabled)")
    return kernels
