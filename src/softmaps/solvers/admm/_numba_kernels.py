"""Numba-compiled kernels of the fast solver (imported only when Numba is installed and
the kernels are used; see :mod:`softmaps.solvers.admm._kernels`).

The inner loops are written without branches on the data (selects instead) so that LLVM
vectorises them; ``reassoc`` lets it reorder the sums (the results differ from the NumPy
path by rounding only, and are the same from run to run).
"""
import numba
import numpy as np

# error_model="numpy": NaN input gives NaN (caught by the solver), not an exception
_njit = numba.njit(cache=True, nogil=True, error_model="numpy",
                   fastmath={"reassoc", "contract"})
#: Rows solved together by :func:`factor_solve_rows` (their block stays in the core's cache).
_SOLVE_ROWS = 256


@_njit
def proj_row(x, w, ww, iw, t0, cone, tau0, warm, z, wa, q):  # pragma: no cover - compiled
    """Project ``x`` on the weighted l1 ball of radius ``t0`` (or the cone) into ``z``.

    Parameters
    ----------
    x : (n,) float64 array
        The row to project.
    w, ww, iw : (n,) float64 arrays
        Positive weights, ``w * w`` and ``1 / w`` (a product instead of a division per
        entry).
    t0 : float
        Radius (ball) or cone height.
    cone : bool
        Project ``(x, t0)`` on the cone ``{(z, t) : ||z||_w <= t}``; then ``t = t0 + tau``.
    tau0 : float
        Starting threshold, used when ``warm``.
    warm : bool
        Start from ``tau0`` (a guess only: the result is the same).
    z : (n,) float64 array
        Output: the projection.
    wa, q : (n,) float64 arrays
        Buffers.

    Returns
    -------
    float
        The threshold ``tau`` (``z = sign(x) max(|x| - tau w, 0)``).
    """
    n = x.shape[0]
    extra = 1.0 if cone else 0.0
    s1 = 0.0
    qmax = 0.0
    ww_all = 0.0
    for j in range(n):
        a = abs(x[j])
        wa[j] = w[j] * a
        q[j] = a * iw[j]
        s1 += wa[j]
        ww_all += ww[j]
        qmax = max(qmax, q[j])
    if cone and qmax <= -t0:
        for j in range(n):
            z[j] = 0.0
        return -t0
    if s1 <= t0:
        for j in range(n):
            z[j] = x[j]
        return 0.0
    # Newton on g(tau) = sum_j w_j max(|x_j| - tau w_j, 0) - t0 - extra tau: convex and
    # decreasing, so one step from any start lands at or left of the root and the steps
    # from the left increase to it in finitely many steps.
    cold = (s1 - t0) / (ww_all + extra)
    t = tau0 if warm else cold
    if not (t < qmax):      # keep at least one entry active (and catch NaN)
        t = cold
    first = warm
    for _ in range(200):
        num = 0.0
        den = extra
        for j in range(n):
            act = q[j] > t
            num += wa[j] if act else 0.0
            den += ww[j] if act else 0.0
        new = (num - t0) / den
        if first:
            first = False
            if new == t:
                break
            t = new
            continue
        if new <= t + 1e-15 * abs(t):
            t = max(t, new)
            break
        t = new
    for j in range(n):
        r = max(abs(x[j]) - t * w[j], 0.0)
        z[j] = r if x[j] > 0 else -r
    return t


@_njit
def proj_rows(X, w, t0, cone, tau0, warm, Z, tau_out):  # pragma: no cover - compiled
    """:func:`proj_row` of every row of ``X``, in place in ``Z`` and ``tau_out``.

    Parameters
    ----------
    X : (R, n) float64 array
        Rows to project.
    w : (n,) float64 array
        Positive weights.
    t0 : (R,) float64 array
        Radii (ball) or cone heights.
    cone : bool
        Cone instead of balls.
    tau0 : (R,) float64 array
        Starting thresholds, used when ``warm``.
    warm : bool
        Start from ``tau0``.
    Z : (R, n) float64 array
        Output: the projections.
    tau_out : (R,) float64 array
        Output: the thresholds.
    """
    n = w.shape[0]
    ww = w * w
    iw = 1.0 / w
    wa = np.empty(n)
    q = np.empty(n)
    for i in range(X.shape[0]):
        tau_out[i] = proj_row(X[i], w, ww, iw, t0[i], cone, tau0[i], warm, Z[i], wa, q)


@_njit
def factor_solve_rows(T, lo, hi, fac, out):  # pragma: no cover - compiled
    """``out[i] = K^{-1} T[i]`` for the rows ``lo:hi``, ``K`` given by its sparse factor.

    ``K[g][:, c] = L U`` with ``g = gather``, ``c = scatter`` (``L`` unit lower, ``U``
    upper triangular): ``x = K^{-1} t`` is ``z = U^{-1} L^{-1} t[g]``, ``x[c] = z``. The
    rows are solved together, each step of the two triangular solves an update of whole
    rows of the transposed block ``X`` (``(n, rows)``, in cache), so the work is a few
    ``nnz(L) * rows`` multiply-adds. Every right-hand side goes through the same operations
    whatever rows it is solved with: the result does not depend on ``lo, hi``.

    Parameters
    ----------
    T : (R, n) float64 array
        Right-hand sides, one per row.
    lo, hi : int
        The rows to solve.
    fac : tuple
        ``(gather, scatter, Lp, Li, Lx, Up, Ui, Ux, dinv)``: the two permutations, the
        strictly lower part of ``L`` and the strictly upper part of ``U`` in CSC storage,
        and the inverse of ``U``'s diagonal (:class:`softmaps.solvers.admm._kernels.Factor`).
    out : (R, n) float64 array
        Output (its rows ``lo:hi``).
    """
    gather, scatter, Lp, Li, Lx, Up, Ui, Ux, dinv = fac
    n = T.shape[1]
    for c0 in range(lo, hi, _SOLVE_ROWS):
        m = min(_SOLVE_ROWS, hi - c0)
        # (a row stride of a multiple of 256 bytes maps X's rows onto few cache sets)
        X = np.empty((n, m + 4 if m % 32 == 0 else m))
        for i in range(m):
            for p in range(n):
                X[p, i] = T[c0 + i, gather[p]]
        for j in range(n):
            for k in range(Lp[j], Lp[j + 1]):
                r = Li[k]
                a = Lx[k]
                for q in range(m):
                    X[r, q] -= a * X[j, q]
        for j in range(n - 1, -1, -1):
            d = dinv[j]
            for q in range(m):
                X[j, q] *= d
            for k in range(Up[j], Up[j + 1]):
                r = Ui[k]
                a = Ux[k]
                for q in range(m):
                    X[r, q] -= a * X[j, q]
        for i in range(m):
            for p in range(n):
                out[c0 + i, scatter[p]] = X[p, i]


@_njit
def split_sum(Z, W, ia, ib, ca, cb, Y):  # pragma: no cover - compiled
    """``Y = Q + P C`` with ``P = (Z - W)[:, :Ee]``, ``Q = (Z - W)[:, Ee:]``, in place.

    Parameters
    ----------
    Z, W : (R, Ee + ne) float64 arrays
        Split variable and scaled multiplier of one edge block.
    ia, ib : (Ee,) int64 arrays
        Row ``e`` of ``C`` is ``ca[e]`` at column ``ia[e]`` and ``cb[e]`` at ``ib[e]`` (an
        edge's endpoints).
    ca, cb : (Ee,) float64 arrays
        The values of those entries.
    Y : (R, ne) float64 array
        Output.
    """
    n_rows, n_v = Y.shape
    n_e = ia.shape[0]
    for i in range(n_rows):
        for k in range(n_v):
            Y[i, k] = Z[i, n_e + k] - W[i, n_e + k]
        for e in range(n_e):
            d = Z[i, e] - W[i, e]
            Y[i, ia[e]] += ca[e] * d
            Y[i, ib[e]] += cb[e] * d


@_njit
def edge_rows(lo, hi, Z, W, Yp, ia, ib, ca, cb, relax, w, t0, cone, tau0, warm, om, want_x, G,
              Ux, tau_out, res, Ynext):  # pragma: no cover - compiled
    """Second half of the ADMM step for the rows ``lo:hi`` of one block of edge rows, in
    place.

    ``G = P + Yp C^T`` (the flows of the x-step, ``P = (Z - W)[:, :Ee]``), ``K = [G, R - G
    C]``, ``V = relax K + (1 - relax) Z + W``; each row of ``V`` is projected into ``Z`` and
    ``W = V - Z``. The disposals ``R - G C`` are formed as ``Q + Yp`` (``Q = (Z - W)[:, Ee:]``),
    equal in exact arithmetic: ``G C = P C + Yp C^T C`` with ``C^T C = M^{-1} - I`` and
    ``Yp M^{-1} = R - Y``, ``Y = Q + P C``; so the x-step's disposal multipliers
    ``Ux = (R - G C) - Z_h + W_h`` are ``Yp``. ``res[i] = om_i ||(Zn, Wn)_i - (Z, W)_i||^2``
    (summed by the caller, in a fixed order); ``G`` and ``Ux`` are written only when ``want_x``;
    ``Ynext = Q + P C`` of the new state (the :func:`split_sum` of the next step) is formed
    while its row is in cache. Each row is read completely before it is written; the state
    is read and written once per step (the edge blocks are most of the memory traffic).

    Parameters
    ----------
    lo, hi : int
        The rows to update.
    Z, W : (R, Ee + ne) float64 arrays
        Split variable and scaled multiplier; overwritten by the new ones.
    Yp : (R, ne) float64 array
        ``(R - Y) M`` of the x-step.
    ia, ib, ca, cb : (Ee,) arrays
        ``C`` as in :func:`split_sum`.
    relax : float
        Over-relaxation factor.
    w, t0, cone, tau0, warm
        As in :func:`proj_rows`.
    om : (R,) float64 array
        Row weights of the residual.
    want_x : bool
        Also write ``G`` and ``Ux``.
    G : (R, Ee) float64 array
        Output: the flows (``want_x``).
    Ux : (R, ne) float64 array
        Output: the x-step's disposal multipliers, unscaled (``want_x``).
    tau_out : (R,) float64 array
        Output: the thresholds.
    res : (R,) float64 array
        Output: the weighted residual of each row.
    Ynext : (R, ne) float64 array
        Output: ``Q + P C`` of the new state.
    """
    n_v = Yp.shape[1]
    n_e = ia.shape[0]
    n = n_e + n_v
    ww = w * w
    iw = 1.0 / w
    c = 1.0 - relax
    wa = np.empty(n)
    q = np.empty(n)
    v = np.empty(n)
    zb = np.empty(n)
    for i in range(lo, hi):
        for e in range(n_e):
            g = Z[i, e] - W[i, e] + ca[e] * Yp[i, ia[e]] + cb[e] * Yp[i, ib[e]]
            if want_x:
                G[i, e] = g
            v[e] = relax * g + c * Z[i, e] + W[i, e]
        for k in range(n_v):
            # R - G C = Q + Yp: G C = P C + Yp C^T C and C^T C = M^{-1} - I, Yp M^{-1} = R - Y
            j = n_e + k
            if want_x:
                Ux[i, k] = Yp[i, k]
            v[j] = relax * (Z[i, j] - W[i, j] + Yp[i, k]) + c * Z[i, j] + W[i, j]
        tau_out[i] = proj_row(v, w, ww, iw, t0[i], cone, tau0[i], warm, zb, wa, q)
        r = 0.0
        for j in range(n):
            wn = v[j] - zb[j]
            dz = zb[j] - Z[i, j]
            dw = wn - W[i, j]
            r += dz * dz + dw * dw
            Z[i, j] = zb[j]
            W[i, j] = wn
            v[j] = zb[j] - wn
        res[i] = om[i] * r
        for k in range(n_v):
            Ynext[i, k] = v[n_e + k]
        for e in range(n_e):
            d = v[e]
            Ynext[i, ia[e]] += ca[e] * d
            Ynext[i, ib[e]] += cb[e] * d


@_njit
def edge_range(lo, hi, Amap, ja, jb, da, db, kappa, Y, K, T, Z, W, Yp, ia, ib, ca, cb,
               relax, w, t0, cone, tau0, warm, om, want_x, G, Ux, tau_out, res,
               Ynext):  # pragma: no cover - compiled
    """The rows ``lo:hi`` of one edge block's step from the x-step's map.

    ``R = kappa D A`` (row ``i``: ``kappa (da_i A[ja_i] + db_i A[jb_i])``, the difference of
    the map's rows at the edge's two ends; pass ``A^T`` for the block of the target edges),
    ``Yp = (R - Y) M`` with ``M = K^{-1}`` (:func:`factor_solve_rows`), then
    :func:`edge_rows`.

    Parameters
    ----------
    lo, hi : int
        The rows.
    Amap : (n, ne) float64 array
        ``A`` (block 1) or ``A^T`` (block 2), C-contiguous.
    ja, jb, da, db : (R,) arrays
        The two entries of each row of the incidence ``D`` (as :func:`split_sum`'s ``C``).
    kappa : float
        The block's disposal scale.
    Y : (R, ne) float64 array
        ``Q + P C`` of the state.
    K : tuple
        The factor of the block's ``I + kappa^2 L_w`` (as :func:`factor_solve_rows`).
    T, Yp : (R, ne) float64 arrays
        Buffers (``Yp`` holds the rows' ``(R - Y) M`` afterwards).
    Z, W, ia, ib, ca, cb, relax, w, t0, cone, tau0, warm, om, want_x, G, Ux, tau_out, res, Ynext
        As in :func:`edge_rows`.
    """
    n_v = T.shape[1]
    for i in range(lo, hi):
        a = ja[i]
        b = jb[i]
        for k in range(n_v):
            T[i, k] = kappa * (da[i] * Amap[a, k] + db[i] * Amap[b, k]) - Y[i, k]
    factor_solve_rows(T, lo, hi, K, Yp)
    edge_rows(lo, hi, Z, W, Yp, ia, ib, ca, cb, relax, w, t0, cone, tau0, warm, om, want_x, G,
              Ux, tau_out, res, Ynext)


@_njit
def edge_block(n_parts, Amap, ja, jb, da, db, kappa, Y, K, T, Z, W, Yp, ia, ib, ca, cb,
               relax, w, t0, cone, tau0, warm, om, want_x, G, Ux, tau_out, res,
               Ynext):  # pragma: no cover - compiled
    """:func:`edge_range` of ``n_parts`` consecutive ranges of the rows, one after another."""
    n_rows = T.shape[0]
    for p in range(n_parts):
        edge_range((n_rows * p) // n_parts, (n_rows * (p + 1)) // n_parts, Amap, ja, jb, da, db,
                   kappa, Y, K, T, Z, W, Yp, ia, ib, ca, cb, relax, w, t0, cone, tau0,
                   warm, om, want_x, G, Ux, tau_out, res, Ynext)


@numba.njit(cache=True, nogil=True, error_model="numpy", parallel=True)
def edge_block_parallel(n_parts, Amap, ja, jb, da, db, kappa, Y, K, T, Z, W, Yp, ia, ib,
                        ca, cb, relax, w, t0, cone, tau0, warm, om, want_x, G, Ux, tau_out,
                        res, Ynext):  # pragma: no cover - compiled
    """:func:`edge_block` with the ranges side by side in Numba's threads: every range is
    computed as there, so the result does not depend on the number of threads."""
    n_rows = T.shape[0]
    for p in numba.prange(n_parts):
        edge_range((n_rows * p) // n_parts, (n_rows * (p + 1)) // n_parts, Amap, ja, jb, da, db,
                   kappa, Y, K, T, Z, W, Yp, ia, ib, ca, cb, relax, w, t0, cone, tau0,
                   warm, om, want_x, G, Ux, tau_out, res, Ynext)


@_njit
def _adjoint_times(Y, om, ja, jb, da, db, K, Sb, out):  # pragma: no cover - compiled
    """``out = (D^T (om Y)) K^{-1}`` (``D`` by the two entries of its rows, ``K`` by its
    factor, ``Sb`` a buffer)."""
    Sb[:] = 0.0
    for e in range(Y.shape[0]):
        a = ja[e]
        b = jb[e]
        ca = da[e] * om[e]
        cb = db[e] * om[e]
        for k in range(Y.shape[1]):
            y = Y[e, k]
            Sb[a, k] += ca * y
            Sb[b, k] += cb * y
    factor_solve_rows(Sb, 0, Sb.shape[0], K, out)


@_njit
def _x_part(phase, p, Y1, om1, ja1, jb1, da1, db1, K1, Y2, om2, ja2, jb2, da2, db2, K2, c1, c2,
            base, V1, V1T, V2, V2T, dg, S1, S2, rhs1, rhs2, rhs, tmp, H, Aw, inc, keep, prev,
            Aprev, A):  # pragma: no cover
    """Part ``p`` (0 or 1) of a phase of :func:`x_step`."""
    h = A.shape[0] // 2
    lo, hi = (0, h) if p == 0 else (h, A.shape[0])
    if phase == 0:
        if p == 0:
            _adjoint_times(Y1, om1, ja1, jb1, da1, db1, K1, S1, rhs1)
        else:
            _adjoint_times(Y2, om2, ja2, jb2, da2, db2, K2, S2, rhs2)
    elif phase == 1:
        for i in range(lo, hi):
            for j in range(A.shape[1]):
                r = base[i, j] + c1 * rhs1[i, j] + c2 * rhs2[j, i]
                # (an increment: its rounding in single precision shrinks with it)
                rhs[i, j] = r - prev[i, j] if inc else r
                if keep:
                    prev[i, j] = r
    elif phase == 2:
        if hi > lo:
            np.dot(V1T[lo:hi], rhs, tmp[lo:hi])
            np.dot(tmp[lo:hi], V2, H[lo:hi])
        for i in range(lo, hi):
            for j in range(A.shape[1]):
                H[i, j] /= dg[i, j]
    elif hi > lo:
        np.dot(V1[lo:hi], H, tmp[lo:hi])
        np.dot(tmp[lo:hi], V2T, Aw[lo:hi])
        if inc:
            for i in range(lo, hi):
                for j in range(A.shape[1]):
                    A[i, j] = Aprev[i, j] + Aw[i, j]
        if keep:
            Aprev[lo:hi] = A[lo:hi]


@_njit
def x_step(Y1, om1, ja1, jb1, da1, db1, K1, Y2, om2, ja2, jb2, da2, db2, K2, c1, c2, base, V1,
           V1T, V2, V2T, dg, zero_mode, S1, S2, rhs1, rhs2, rhs, tmp, H, Aw, inc, keep, prev,
           Aprev, A):  # pragma: no cover - compiled
    """The map of the x-step, ``A = V1 [(V1^T rhs V2) / dg] V2^T`` with
    ``rhs = base + c1 (D1^T (om1 Y1)) M1 + c2 [(D2^T (om2 Y2)) M2]^T``, ``M = K^{-1}``, in
    fixed halves of the rows (see :func:`x_step_parallel`); ``zero_mode`` sets
    ``H[0, 0] = 0``. With ``inc`` the products act on the change of ``rhs`` since the last
    call (``prev``), added to the last map (``Aprev``): the map is linear in ``rhs``.

    Parameters
    ----------
    Y1, Y2 : (E1, N2), (E2, N1) float64 arrays
        ``Q + P C`` of the two edge blocks.
    om1, om2 : (E1,), (E2,) float64 arrays
        Row weights.
    ja1, jb1, da1, db1, ja2, jb2, da2, db2 : arrays
        The two entries of each row of the incidences ``D1, D2``.
    K1, K2 : tuple
        The factors of the blocks' ``I + kappa^2 L_w`` (``N2`` and ``N1`` nodes; as
        :func:`factor_solve_rows`).
    c1, c2 : float
        ``rho kappa`` of each block.
    base : (N1, N2) float64 array
        The rest of the right-hand side (``-Phi0`` and the ``A >= 0`` block's part).
    V1, V1T, V2, V2T : float32 or float64 arrays
        The eigenbases and their transposes (C-contiguous), in the products' precision.
    dg : (N1, N2) array
        The diagonal of the system in the eigenbasis, in the products' precision.
    zero_mode : bool
        Keep the ``(0, 0)`` mode at zero (the automatic LP's offset ray).
    S1, S2, rhs1, rhs2 : float64 arrays
        Buffers (``(N1, N2)``, ``(N2, N1)``, ``(N1, N2)``, ``(N2, N1)``).
    rhs, tmp, H, Aw : (N1, N2) arrays
        Buffers in the products' precision (``Aw`` is ``A`` itself for a full step).
    inc : bool
        An incremental step (else a full one, ``Aw`` being ``A``).
    keep : bool
        Store this call's right-hand side and map in ``prev`` and ``Aprev`` (for an
        incremental step next).
    prev, Aprev : (N1, N2) float64 arrays
        The last call's right-hand side and map, overwritten by this call's (``keep``; else
        not used).
    A : (N1, N2) float64 array
        Output.
    """
    for phase in range(4):
        for p in range(2):
            _x_part(phase, p, Y1, om1, ja1, jb1, da1, db1, K1, Y2, om2, ja2, jb2, da2, db2, K2,
                    c1, c2, base, V1, V1T, V2, V2T, dg, S1, S2, rhs1, rhs2, rhs, tmp, H, Aw,
                    inc, keep, prev, Aprev, A)
        if phase == 2 and zero_mode:
            H[0, 0] = 0.0


@numba.njit(cache=True, nogil=True, error_model="numpy", parallel=True)
def x_step_parallel(Y1, om1, ja1, jb1, da1, db1, K1, Y2, om2, ja2, jb2, da2, db2, K2, c1, c2,
                    base, V1, V1T, V2, V2T, dg, zero_mode, S1, S2, rhs1, rhs2, rhs, tmp, H,
                    Aw, inc, keep, prev, Aprev, A):  # pragma: no cover - compiled
    """:func:`x_step` with the two parts of each phase side by side in Numba's threads (the
    same products on the same halves: the result does not depend on the thread count)."""
    for phase in range(4):
        for p in numba.prange(2):
            _x_part(phase, p, Y1, om1, ja1, jb1, da1, db1, K1, Y2, om2, ja2, jb2, da2, db2, K2,
                    c1, c2, base, V1, V1T, V2, V2T, dg, S1, S2, rhs1, rhs2, rhs, tmp, H, Aw,
                    inc, keep, prev, Aprev, A)
        if phase == 2 and zero_mode:
            H[0, 0] = 0.0


@_njit
def simplex_threshold(v, total):  # pragma: no cover - compiled
    """Threshold ``tau`` of the projection ``max(v - tau, 0)`` of ``v`` on the simplex.

    The same finite iteration as :func:`softmaps.solvers.admm.projections.proj_simplex`
    (Michelot's, from the mean): ``tau`` increases to the root and stops once the active set
    no longer changes.

    Parameters
    ----------
    v : (n,) float64 array
        The point (one vector).
    total : float
        Sum of the simplex.

    Returns
    -------
    float
    """
    n = v.shape[0]
    s = 0.0
    for j in range(n):
        s += v[j]
    tau = (s - total) / n
    for _ in range(500):
        num = 0.0
        cnt = 0.0
        for j in range(n):
            act = v[j] > tau
            num += v[j] if act else 0.0
            cnt += 1.0 if act else 0.0
        new = (num - total) / cnt
        if new <= tau + 1e-15 * abs(tau):
            tau = max(new, tau)
            break
        tau = new
    return tau


@_njit
def proj_simplex(v, total, out):  # pragma: no cover - compiled
    """``out = max(v - tau, 0)``, the projection of ``v`` on ``{x >= 0, sum x = total}``.

    Parameters
    ----------
    v : (n,) float64 array
        The point.
    total : float
        Sum of the simplex.
    out : (n,) float64 array
        Output (may be ``v``).
    """
    tau = simplex_threshold(v, total)
    for j in range(v.shape[0]):
        out[j] = max(v[j] - tau, 0.0)


@_njit
def nonneg_step(A, Z0, W0, relax, total, simplex, V, Z0n, W0n):  # pragma: no cover
    """The ``A >= 0`` block of the ADMM step: ``V = relax A + (1 - relax) Z0 + W0``, ``Z0n``
    its projection on the simplex of sum ``total`` (``simplex``) or the orthant, and
    ``W0n = V - Z0n``; ``Z0n, W0n`` may be ``Z0, W0`` (each entry is read before it is
    written).

    Parameters
    ----------
    A, Z0, W0 : (n,) float64 arrays
        The x-step's map and the block's split variable and scaled multiplier.
    relax : float
        Over-relaxation factor.
    total : float
        Sum of the simplex.
    simplex : bool
        Project on the simplex (fixed form) instead of the orthant.
    V : (n,) float64 array
        Buffer.
    Z0n, W0n : (n,) float64 arrays
        Output: the new split variable and multiplier.

    Returns
    -------
    float
        ``||Z0n - Z0||^2 + ||W0n - W0||^2`` (unweighted).
    """
    n = A.shape[0]
    c = 1.0 - relax
    for j in range(n):
        V[j] = relax * A[j] + c * Z0[j] + W0[j]
    tau = simplex_threshold(V, total) if simplex else 0.0
    r = 0.0
    for j in range(n):
        z = max(V[j] - tau, 0.0)
        wn = V[j] - z
        dz = z - Z0[j]
        dw = wn - W0[j]
        r += dz * dz + dw * dw
        Z0n[j] = z
        W0n[j] = wn
    return r


# The certificate's sparse products, in the order of SciPy's CSR kernel (no fastmath: each
# entry is the same sum of the same products, so the bounds are those of the SciPy path).
_njit_exact = numba.njit(cache=True, nogil=True, error_model="numpy")


@_njit_exact
def csr_times(indptr, indices, data, X, out):  # pragma: no cover - compiled
    """``out = M X`` for the CSR matrix ``M`` (``indptr, indices, data``) and a dense ``X``.

    Each row of ``out`` starts at 0 and adds ``data[p] X[indices[p]]`` in storage order.

    Parameters
    ----------
    indptr, indices : int arrays
        The CSR structure of ``M`` ``(R, n)``.
    data : float64 array
        Its values.
    X : (n, k) float64 array
        Any layout.
    out : (R, k) float64 array
        Output.
    """
    for i in range(out.shape[0]):
        for k in range(out.shape[1]):
            out[i, k] = 0.0
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            a = data[p]
            for k in range(out.shape[1]):
                out[i, k] += a * X[j, k]


@_njit_exact
def dual_norm_rows(U, ia, ib, da, db, lengths, node_cost, out, q):  # pragma: no cover
    """``out[i] = max(max_j |U_ij| / c_j, max_f |(D U_i)_f| / l_f)``: the GEMD dual norm of
    every row of ``U`` on a graph with incidence ``D`` (row ``f``: ``da[f]`` at column
    ``ia[f]``, then ``db[f]`` at ``ib[f]``, in storage order), edge lengths ``l`` and disposal
    costs ``c`` per node.

    ``(D U_i)_f`` is the sum :func:`csr_times` forms; each row's quotients go to a buffer
    first, so that the divisions run back to back, and the maximum (which does not depend
    on the order) comes after. A NaN entry gives NaN.

    Parameters
    ----------
    U : (R, n) float64 array
        Potentials, one row per edge of the other graph.
    ia, ib, da, db : (F,) arrays
        The two entries of each row of ``D`` (:attr:`softmaps.solvers.admm._kernels.CSR.pairs`).
    lengths : (F,) float64 array
        Edge lengths.
    node_cost : (n,) float64 array
        Disposal cost of each node.
    out : (R,) float64 array
        Output.
    q : (n + F,) float64 array
        Buffer.
    """
    n = U.shape[1]
    n_f = lengths.shape[0]
    for i in range(U.shape[0]):
        for j in range(n):
            q[j] = abs(U[i, j]) / node_cost[j]
        for f in range(n_f):
            q[n + f] = abs((da[f] * U[i, ia[f]] + db[f] * U[i, ib[f]]) / lengths[f])
        m = 0.0
        bad = False
        for j in range(n + n_f):
            v = q[j]
            bad |= v != v
            m = max(m, v)
        out[i] = np.nan if bad else m
