"""The structured first-order solver against the exact references (HiGHS LP, Clarabel QP)."""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from softmaps.errors import SolverError
from softmaps.program import Program, make_graph
from softmaps.solvers import SOLVERS, make_solver, solve
from softmaps.solvers.admm import solve_fast
from softmaps.solvers.admm.projections import proj_l1_rows, proj_simplex
from softmaps.gemd import continuity_energies

from conftest import data_dir  # noqa: E402

DATA = data_dir() or Path("/nonexistent")


def grid_graph(rows, cols, rng):
    """A jittered grid patch graph with diagonals (planar, like a patch adjacency)."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    pts = np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), -1).reshape(-1, 2).astype(float)
    pts += rng.uniform(-0.25, 0.25, pts.shape)
    edges = []
    for r in range(rows):
        for c in range(cols):
            if c + 1 < cols:
                edges.append((idx[r, c], idx[r, c + 1]))
            if r + 1 < rows:
                edges.append((idx[r, c], idx[r + 1, c]))
            if r + 1 < rows and c + 1 < cols and rng.random() < 0.5:
                edges.append((idx[r, c], idx[r + 1, c + 1]))
    edges = np.sort(np.array(edges), axis=1)
    lengths = np.linalg.norm(pts[edges[:, 0]] - pts[edges[:, 1]], axis=1) / (rows * cols)
    return make_graph(rows * cols, edges, lengths), pts


def procedural(shape1=(3, 3), shape2=(3, 4), beta=0.0, seed=0):
    """Two grid graphs and a descriptor distance that prefers the 'identity' correspondence."""
    rng = np.random.default_rng(seed)
    g1, p1 = grid_graph(*shape1, rng)
    g2, p2 = grid_graph(*shape2, rng)
    q1 = p1 / p1.max(0)
    q2 = p2 / p2.max(0)
    phi = np.linalg.norm(q1[:, None] - q2[None], axis=-1) + 0.3 * rng.random((g1.n, g2.n))
    return Program(phi, g1, g2, beta)


@pytest.fixture(scope="module")
def lp():
    return procedural((3, 3), (3, 4), beta=0.0, seed=1)


@pytest.fixture(scope="module")
def qp():
    return procedural((3, 4), (3, 3), beta=1e-3, seed=2)


def rel(a, b):
    return abs(a - b) / max(abs(b), 1e-12)


def lambda_star(prog, A):
    """``-<Phi - mean Phi, P> / E_cont(P)`` of the normalised map (exact GEMDs)."""
    P = A / A.sum()
    r, c = continuity_energies(P, prog.source.as_tuple(), prog.target.as_tuple())
    return -float(((prog.phi - prog.phi.mean()) * P).sum()) / max(r.max(), c.max())


def check_feasible(prog, res, lam):
    A = res.A
    assert np.all(np.isfinite(A)) and A.min() >= 0
    r, c = continuity_energies(A, prog.source.as_tuple(), prog.target.as_tuple())
    emax = max(r.max(), c.max())
    if lam is None:
        assert A.min() == 0.0
        assert emax <= 1.0 + 1e-9
        val = ((prog.phi - prog.phi.mean()) * A).sum() + prog.beta_auto * (A * A).sum()
    else:
        assert abs(A.sum() - 1.0) <= 1e-12
        assert emax <= res.info["y"] * (1 + 1e-9) + 1e-15
        val = (prog.phi * A).sum() + lam * res.info["y"] + prog.beta_fixed * (A * A).sum()
    # the reported objective is attained by the returned (exactly feasible) map
    assert rel(val, res.objective) <= 1e-9
    assert res.gap is not None and 0 <= res.gap <= 1e-4
    assert res.status == "optimal"
    assert res.info["lower"] <= res.objective + 1e-9 * abs(res.objective)


def test_registered(lp):
    # the dispatcher reaches the ADMM solver by name, and refuses unknown names
    res = solve(lp, None, solver="fast", tol=1e-2)
    assert res.solver == "fast" and res.status == "optimal" and res.gap <= 1e-2
    from softmaps.errors import ParameterError

    with pytest.raises(ParameterError, match="unknown solver"):
        solve(lp, None, solver="simplex-by-hand")
    # every registered name builds a solver object
    from softmaps.solvers import make_solver

    assert all(hasattr(make_solver(lp, name), "solve") for name in SOLVERS)


def test_projections_exact():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((50, 20))
    w = rng.uniform(0.5, 3.0, 20)
    t0 = rng.uniform(0.1, 2.0, 50)
    Z, _ = proj_l1_rows(X, w, t0, cone=False)
    norms = np.abs(Z) @ w
    inside = np.abs(X) @ w <= t0
    assert np.allclose(Z[inside], X[inside])
    assert np.allclose(norms[~inside], t0[~inside])
    # optimality: the residual is a normal vector of the ball at Z (sign/ratio test)
    for i in np.flatnonzero(~inside)[:5]:
        d = X[i] - Z[i]
        ratio = d / w
        nz = Z[i] != 0
        assert np.allclose(ratio[nz], ratio[nz][0] * np.sign(Z[i][nz]) * np.sign(ratio[nz][0]))
    # cone: (z, t) with ||z||_w <= t and residual in the polar cone
    t0c = rng.uniform(-1.0, 1.0, 50)
    Zc, tau = proj_l1_rows(X, w, t0c, cone=True)
    assert np.all(np.abs(Zc) @ w <= t0c + tau + 1e-12)
    v = rng.random(30) - 0.3
    s = proj_simplex(v)
    assert s.min() >= 0 and abs(s.sum() - 1) < 1e-12


def test_auto_lp_matches_highs(lp):
    ref = solve(lp, None, solver="highs")
    res = solve(lp, None, solver="fast")
    assert res.status == "optimal" and res.solver == "fast"
    assert rel(res.objective, ref.objective) <= 1e-4
    # beta = 0: lambda*, read from the fast map's exact GEMDs, is minus the exact optimum
    assert rel(lambda_star(lp, res.A), -ref.objective) <= 1e-4
    check_feasible(lp, res, None)


def check_auto_qp_matches_clarabel(prog):
    """The automatic QP (beta > 0, unique optimiser) agrees with Clarabel's and is feasible."""
    ref = solve(prog, None, solver="clarabel")
    # A is only pinned down by the (small) beta term: ask for a tighter gap than the default
    res = solve_fast(prog, None, tol=1e-5)
    assert res.status == "optimal"
    assert rel(res.objective, ref.objective) <= 1e-4
    assert rel(lambda_star(prog, res.A), lambda_star(prog, ref.A)) <= 1e-4
    assert np.abs(res.A / res.A.sum() - ref.A / ref.A.sum()).sum() <= 1e-3
    check_feasible(prog, res, None)


def test_auto_qp_matches_clarabel(qp):
    check_auto_qp_matches_clarabel(qp)


@pytest.mark.parametrize("beta", [0.0, 1e-3])
def test_fixed_lambda_matches_reference(lp, beta):
    prog = Program(lp.phi, lp.source, lp.target, beta)
    lam_star = -solve(lp, None, solver="highs").objective
    lam = 0.5 * lam_star
    ref = solve(prog, lam, solver="highs")
    res = solve_fast(prog, lam, tol=1e-5 if beta > 0 else 1e-4)
    assert res.status == "optimal"
    assert rel(res.objective, ref.objective) <= 1e-4
    if beta > 0:
        assert np.abs(res.A - ref.A).sum() <= 1e-3
    check_feasible(prog, res, lam)


@pytest.mark.parametrize("scale", [0.1, 0.5])
def test_fixed_lambda_small_scale_qp_bounds(qp, scale):
    """The default path's fixed solve (lam a fraction of lambda*): certified against Clarabel,
    and the lower bound (x-step multipliers included) stays below the optimum mid-run."""
    lam = scale * lambda_star(qp, solve(qp, None, solver="clarabel").A)
    ref = solve(qp, lam, solver="clarabel")
    res = solve_fast(qp, lam, tol=1e-5)
    assert rel(res.objective, ref.objective) <= 1e-4
    check_feasible(qp, res, lam)
    assert res.info["lower"] <= ref.objective * (1 + 1e-7)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        early = solve_fast(qp, lam, max_iter=30, check_every=5)
    assert early.info["lower"] <= ref.objective * (1 + 1e-7)
    assert early.objective >= ref.objective * (1 - 1e-7)


def test_time_limit_returns_feasible_map(lp):
    with pytest.warns(RuntimeWarning, match="gap"):
        res = solve_fast(lp, None, time_limit=1e-6)
    assert res.status == "time_limit"
    assert res.gap is not None and res.gap > 1e-4
    A = res.A
    r, c = continuity_energies(A, lp.source.as_tuple(), lp.target.as_tuple())
    assert A.min() == 0.0 and max(r.max(), c.max()) <= 1.0 + 1e-9
    assert res.objective <= 0.0


def test_time_limit_fixed_form(lp):
    with pytest.warns(RuntimeWarning):
        res = solve_fast(lp, 10.0, time_limit=1e-6)
    assert res.status == "time_limit" and abs(res.A.sum() - 1) < 1e-12 and res.A.min() >= 0


def test_nan_phi_raises(lp):
    bad = Program(lp.phi, lp.source, lp.target, 0.0)
    phi = bad.phi.copy()
    phi[0, 0] = np.nan
    object.__setattr__(bad, "phi", phi)  # bypass Program's own check
    with pytest.raises(SolverError):
        solve_fast(bad)


def test_divergence_raises(lp):
    from softmaps.errors import ParameterError

    with pytest.raises(ParameterError, match="rho"):
        solve_fast(lp, None, rho=float("nan"))
    # a state that is not finite (here: a poisoned warm start) is a SolverError, not a map
    from softmaps.solvers.admm import Solver

    state = Solver(lp, max_iter=20).solve().info["state"]
    bad = dict(state, u=np.full_like(state["u"], np.nan))
    with pytest.raises(SolverError, match="diverged|non-finite"):
        solve_fast(lp, None, warm_start=bad)


@pytest.mark.slow
@pytest.mark.skipif(not (DATA / "faust_r5k" / "meshes").is_dir(), reason="data folder absent")
def test_real_mesh_pair():
    import softmaps
    from softmaps.mesh import load_mesh

    m = DATA / "faust_r5k" / "meshes"
    s = softmaps.preprocess(load_mesh(str(m / "tr_reg_000.off")), 10)
    t = softmaps.preprocess(load_mesh(str(m / "tr_reg_005.off")), 10)
    prog = softmaps.build_program(s, t, beta=1e-3)
    check_auto_qp_matches_clarabel(prog)


def test_halpern_restarts_match_highs(lp):
    ref = solve(lp, None, solver="highs")
    res = solve_fast(lp, None, halpern=True)
    assert res.status == "optimal" and res.info["restarts"] >= 1
    assert rel(res.objective, ref.objective) <= 1e-4
    check_feasible(lp, res, None)


def test_exact_max_skips_edges_but_keeps_the_max(lp):
    from softmaps.solvers.admm.certificate import ExactMax

    rng = np.random.default_rng(3)
    A = rng.random(lp.shape)
    r, c = continuity_energies(A, lp.source.as_tuple(), lp.target.as_tuple())
    # any upper bounds of the edge GEMDs: exact values inflated at random
    b1 = r * (1.0 + rng.uniform(0.0, 0.05, r.shape))
    b2 = c * (1.0 + rng.uniform(0.0, 0.05, c.shape))
    em = ExactMax(lp)
    got = float(em(A, b1, b2)[0])
    assert abs(got - max(r.max(), c.max())) <= 1e-12 * max(r.max(), c.max())
    assert em.evaluated < len(r) + len(c)


@pytest.mark.parametrize("form", ["auto", "fixed"])
def test_edge_bounds_bound_every_edge_and_give_the_exact_energy(lp, qp, form):
    from softmaps.pipeline import map_from_solution

    for prog in (lp, qp):
        solver = make_solver(prog, "fast")
        lam = None if form == "auto" else 0.5 * lambda_star(prog, solver.solve(None).A)
        res = solver.solve(lam)
        b1, b2 = res.edge_bounds
        r, c = continuity_energies(res.A, prog.source.as_tuple(), prog.target.as_tuple())
        assert np.all(r <= b1 * (1 + 1e-12)) and np.all(c <= b2 * (1 + 1e-12))
        P, _, e = map_from_solution(prog, res, lam)
        full = prog.energies(P)
        assert e.E_cont == pytest.approx(full.E_cont, rel=1e-12)
        assert np.isnan(np.concatenate([e.row_gemd, e.col_gemd])).any() or \
            np.allclose(e.row_gemd, full.row_gemd)


# ----------------------------------------------------------------------------- array backends

def _backend_available(name):
    """Skip unless the optional packages of backend ``name`` are installed."""
    if name == "torch":
        pytest.importorskip("array_api_compat")
        pytest.importorskip("torch")
    else:
        pytest.importorskip(name)


# array_api_strict (the standard only, slow) on one case; torch on both
@pytest.mark.slow
@pytest.mark.parametrize("backend, case", [("torch", "lp"), ("torch", "qp"),
                                           ("array_api_strict", "lp")])
def test_array_backend_matches_numpy(backend, case, lp, qp):
    """The array-API loop follows the NumPy one up to rounding: same certified optimum."""
    _backend_available(backend)
    prog = lp if case == "lp" else qp
    # (other backends transform in double precision: the NumPy reference too)
    auto = solve_fast(prog, None, transforms="double")
    lam = 0.5 * lambda_star(prog, auto.A)
    for lam_, ref in ((None, auto), (lam, solve_fast(prog, lam, transforms="double"))):
        res = solve_fast(prog, lam_, backend=backend)
        assert res.info["backend"] == backend
        assert isinstance(res.A, np.ndarray) and isinstance(res.info["state"]["u"], np.ndarray)
        assert rel(res.objective, ref.objective) <= 1e-6
        check_feasible(prog, res, lam_)
        # same iterates up to rounding: the stopping check lands at the same iteration here
        assert res.iterations == ref.iterations


@pytest.mark.slow
def test_array_backend_accelerations_and_warm_start(lp):
    backend = "torch"
    _backend_available(backend)
    for kw in (dict(halpern=True), dict(anderson=3)):
        res = solve_fast(lp, None, backend=backend, **kw)
        check_feasible(lp, res, None)
    with pytest.warns(RuntimeWarning, match="max_iter"):
        first = solve_fast(lp, None, backend=backend, max_iter=200, tol=1e-12,
                           exact_check=False)
    warm = solve_fast(lp, None, backend=backend, warm_start=first.info["state"])
    check_feasible(lp, warm, None)


def test_array_projections_match_numpy():
    # the same projection code run by array_api_strict (standard only) and by NumPy
    _backend_available("array_api_strict")
    import array_api_strict as xp

    rng = np.random.default_rng(3)
    X = rng.standard_normal((40, 15))
    w = rng.uniform(0.5, 3.0, 15)
    for cone, t0 in ((False, rng.uniform(0.1, 2.0, 40)), (True, rng.uniform(-1.0, 1.0, 40))):
        Z, tau = proj_l1_rows(X, w, t0, cone)
        Zx, taux = proj_l1_rows(xp.asarray(X), xp.asarray(w), xp.asarray(t0), cone, xp=xp)
        assert np.allclose(np.from_dlpack(Zx), Z, rtol=0, atol=1e-13)
        assert np.allclose(np.from_dlpack(taux), tau, rtol=0, atol=1e-13)
    v = rng.random((6, 5)) - 0.3
    assert np.allclose(np.from_dlpack(proj_simplex(xp.asarray(v), xp=xp)), proj_simplex(v),
                       rtol=0, atol=1e-15)


def test_unknown_backend_raises(lp):
    from softmaps.errors import ParameterError

    with pytest.raises(ParameterError):
        solve_fast(lp, None, backend="jax-on-a-toaster")
    with pytest.raises(ParameterError):
        solve_fast(lp, None, device="cuda")


def _projection_cases(seed=3):
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((60, 25))
    w = rng.uniform(0.5, 3.0, 25)
    return X, w, rng.uniform(0.1, 2.0, 60), rng.uniform(-1.0, 1.0, 60), rng


def test_projection_warm_start_is_exact():
    X, w, t_ball, t_cone, rng = _projection_cases()
    for cone, t0 in ((False, t_ball), (True, t_cone)):
        Z, tau = proj_l1_rows(X, w, t0, cone)
        # guesses left and right of the thresholds, zero, and far beyond every entry
        for guess in (tau * 0.5, tau * 1.7 + 0.1, np.zeros_like(tau), tau + 1e3,
                      rng.uniform(-1, 3, len(tau))):
            Zg, taug = proj_l1_rows(X, w, t0, cone, tau0=guess)
            assert np.abs(Zg - Z).max() <= 1e-12
            assert np.abs(taug - tau).max() <= 1e-12


def _compiled():
    from softmaps.solvers.admm import _kernels
    return _kernels.available()


@pytest.mark.skipif(not _compiled(), reason="Numba not installed (extra softmaps[fast])")
def test_compiled_projection_matches_numpy():
    from softmaps.solvers.admm import _kernels

    X, w, t_ball, t_cone, rng = _projection_cases(4)
    for cone, t0 in ((False, t_ball), (True, t_cone)):
        Z, tau = proj_l1_rows(X, w, t0, cone)
        for guess in (None, tau * 0.5, tau + 1e3, rng.uniform(-1, 3, len(tau))):
            Zc, tauc = _kernels.proj_l1_rows(X, w, t0, cone, tau0=guess)
            assert np.abs(Zc - Z).max() <= 1e-12
            assert np.abs(tauc - tau).max() <= 1e-12


@pytest.mark.skipif(not _compiled(), reason="Numba not installed (extra softmaps[fast])")
@pytest.mark.parametrize("case", ["auto-lp", "auto-qp", "fixed-qp", "auto-qp-balanced"])
def test_compiled_solver_matches_numpy(case, lp, qp):
    prog, lam = {"auto-lp": (lp, None), "auto-qp": (qp, None), "fixed-qp": (qp, 0.05),
                 "auto-qp-balanced": (qp, None)}[case]
    # frequent residual balancing: rho changes, and the compiled path's cached Q + P C of the
    # next step must be dropped whenever the multipliers are rescaled
    kw = dict(balance_every=20, rho_scale=0.2) if case.endswith("balanced") else {}
    ref = solve_fast(prog, lam, compiled=False, **kw)
    res = solve_fast(prog, lam, compiled=True, **kw)
    if kw:
        assert res.info["rho"] != 0.2 * np.abs(qp.phi - qp.phi.mean()).max()
    assert ref.status == res.status == "optimal"
    # the same iteration up to rounding (the kernels sum in another order)
    assert abs(res.iterations - ref.iterations) <= 20
    assert rel(res.objective, ref.objective) <= 1e-6
    assert np.abs(res.A - ref.A).sum() <= 1e-3 * np.abs(ref.A).sum()
    check_feasible(prog, res, lam)


@pytest.mark.skipif(not _compiled(), reason="Numba not installed (extra softmaps[fast])")
@pytest.mark.parametrize("n, n_rows", [(40, 7), (60, 600)])
def test_sparse_factor_solves_the_system(n, n_rows):
    """``Factor(K).solve_rows(T)`` is ``T K^{-1}`` for ``K = I + kappa^2 L_w`` of a patch-like
    graph (a triangulated grid), its factor sparse; a row's solution has the same bits
    whatever rows it is solved with (more rows than one block of the kernel, too)."""
    import scipy.sparse as sp

    from softmaps.gemd import incidence
    from softmaps.solvers.admm import _kernels

    rng = np.random.default_rng(3)
    side = int(np.sqrt(n))
    n = side * side
    idx = np.arange(n).reshape(side, side)
    edges = np.vstack([np.c_[idx[:, :-1].ravel(), idx[:, 1:].ravel()],
                       np.c_[idx[:-1].ravel(), idx[1:].ravel()],
                       np.c_[idx[:-1, :-1].ravel(), idx[1:, 1:].ravel()]])
    D = incidence(n, edges)
    K = sp.identity(n) + 2.5 * (D.T @ sp.diags(rng.uniform(0.5, 2.0, len(edges))) @ D)
    f = _kernels.Factor(K)
    assert f.nnz < 0.5 * n * n            # (a dense inverse has n^2 entries)
    T = rng.normal(size=(n_rows, n))
    X = f.solve_rows(T)
    ref = np.linalg.solve(K.toarray(), T.T).T
    assert np.allclose(X, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    assert np.allclose(X @ K.toarray(), T, rtol=0, atol=1e-11)
    for rows in (slice(0, 1), slice(n_rows // 3, n_rows)):
        assert np.array_equal(f.solve_rows(T[rows]), X[rows])
    with pytest.raises(ValueError, match="positive definite"):
        _kernels.Factor(sp.identity(n) - 3.0 * K)
    with pytest.raises(ValueError, match="square"):
        _kernels.Factor(sp.random(3, 4, density=0.5, random_state=0))


@pytest.mark.skipif(not _compiled(), reason="Numba not installed (extra softmaps[fast])")
@pytest.mark.parametrize("cone, n_rows", [(False, 23), (True, 23), (True, 1)])
def test_fused_edge_step_matches_numpy(cone, n_rows):
    """The in-place edge kernel against the step written out in NumPy: the block's
    differences ``R = kappa D A`` and ``Yp = (R - Y) M``, flows ``G = P + Yp C^T``,
    ``V = relax [G, R - G C] + (1 - relax) Z + W`` projected by rows, the new multiplier, the
    residual, and the next step's ``Q + P C``; the same bits with its row ranges on one
    thread or two."""
    import scipy.sparse as sp

    from softmaps.solvers.admm import _kernels

    rng = np.random.default_rng(7)
    n_v, n_map, relax, kappa = 9, 6, 1.8, 1.7
    edges = np.array([(i, (i + 1) % n_v) for i in range(n_v)] + [(0, 4), (2, 7), (3, 8)])
    n_e = len(edges)
    C = sp.csr_matrix((np.r_[rng.uniform(1, 2, n_e), -rng.uniform(1, 2, n_e)],
                       (np.r_[np.arange(n_e), np.arange(n_e)], np.r_[edges[:, 0], edges[:, 1]])),
                      shape=(n_e, n_v))
    a = rng.integers(0, n_map, n_rows)
    b = (a + rng.integers(1, n_map, n_rows)) % n_map
    D = sp.csr_matrix((np.r_[np.ones(n_rows), -np.ones(n_rows)],
                       (np.r_[np.arange(n_rows), np.arange(n_rows)], np.r_[a, b])),
                      shape=(n_rows, n_map))
    Z, W = rng.normal(size=(2, n_rows, n_e + n_v))
    A = rng.normal(size=(n_map, n_v))
    Y = (Z - W)[:, n_e:] + (Z - W)[:, :n_e] @ C.toarray()   # the state's Q + P C
    K = sp.identity(n_v) + C.T @ C
    M = np.linalg.inv(K.toarray())
    Kf = _kernels.Factor(K)
    w = rng.uniform(0.5, 2.0, n_e + n_v)
    t0 = rng.uniform(-0.5, 2.0, n_rows) if cone else rng.uniform(0.1, 2.0, n_rows)
    tau0, om = rng.uniform(0, 1, n_rows), rng.uniform(0.5, 1.5, n_rows)

    R = kappa * (D @ A)
    Yp = (R - Y) @ M
    G = (Z - W)[:, :n_e] + Yp @ C.T.toarray()
    H = R - G @ C.toarray()
    V = relax * np.hstack([G, H]) + (1 - relax) * Z + W
    Zn, tau = proj_l1_rows(V, w, t0, cone)
    Wn = V - Zn
    res = float(om @ ((Zn - Z) ** 2 + (Wn - W) ** 2).sum(axis=1))
    Ux = H - Z[:, n_e:] + W[:, n_e:]
    Ynext = (Zn - Wn)[:, n_e:] + (Zn - Wn)[:, :n_e] @ C.toarray()

    ends, d_ends = _kernels.edge_ends(C), _kernels.edge_ends(D)
    outs = []
    for parallel in (False, True):
        Zi, Wi = Z.copy(), W.copy()
        outs.append((Zi, Wi) + _kernels.edge_block(Zi, Wi, A, d_ends, kappa, Y, Kf, ends, relax,
                                                   w, t0, cone, tau0, om, True, parallel))
    for x, y in zip(*outs):
        assert np.array_equal(x, y)
    Zi, Wi, Gi, taui, resi, Uxi, Yi = outs[0]
    for x, y in ((Zi, Zn), (Wi, Wn), (Gi, G), (taui, tau), (Uxi, Ux), (Yi, Ynext)):
        assert np.allclose(x, y, rtol=0, atol=1e-12)
    assert abs(resi - res) <= 1e-12 * res
    assert not np.array_equal(Zi, Z)       # (the step did move the rows)
    assert np.allclose(_kernels.split_sum(Zi, Wi, ends, n_v), Ynext, rtol=0, atol=1e-12)
    Zj, Wj = Z.copy(), W.copy()
    Gj, _, _, Uxj, Yj = _kernels.edge_block(Zj, Wj, A, d_ends, kappa, Y, Kf, ends, relax, w, t0,
                                            cone, tau0, om, False)
    assert Gj is None and Uxj is None      # the flows are formed only when asked for
    assert np.array_equal(Zj, Zi) and np.array_equal(Yj, Yi)

    # reused buffers: the same step, and a call's thresholds and Q + P C (read by the next
    # call as tau0 and Y) are not overwritten by that next call
    work = _kernels.EdgeWork(n_rows, n_v)
    Zk, Wk = Z.copy(), W.copy()
    _, tau_k, res_k, _, Yk = _kernels.edge_block(Zk, Wk, A, d_ends, kappa, Y, Kf, ends, relax,
                                                 w, t0, cone, tau0, om, False, work=work)
    assert np.array_equal(Zk, Zi) and np.array_equal(Yk, Yi) and np.array_equal(tau_k, taui)
    assert res_k == resi
    tau_keep, Y_keep = tau_k.copy(), Yk.copy()
    Zl, Wl = Zk.copy(), Wk.copy()
    _, tau_l, _, _, Yl = _kernels.edge_block(Zl, Wl, A, d_ends, kappa, Yk, Kf, ends, relax, w,
                                             t0, cone, tau_k, om, False, work=work)
    assert np.array_equal(tau_k, tau_keep) and np.array_equal(Yk, Y_keep)
    Zm, Wm = Zk.copy(), Wk.copy()
    _, tau_m, _, _, Ym = _kernels.edge_block(Zm, Wm, A, d_ends, kappa, Y_keep, Kf, ends, relax,
                                             w, t0, cone, tau_keep, om, False)
    assert np.array_equal(Zl, Zm) and np.array_equal(tau_l, tau_m) and np.array_equal(Yl, Ym)


def test_compiled_required_but_unavailable(lp, monkeypatch):
    from softmaps.errors import ParameterError
    from softmaps.solvers.admm import _kernels

    monkeypatch.setattr(_kernels, "_load", lambda: None)
    with pytest.raises(ParameterError, match="Numba"):
        solve_fast(lp, None, compiled=True)
    assert solve_fast(lp, None).status == "optimal"      # falls back to NumPy


def test_fixed_form_tiny_lambda_converges(qp):
    """lam = 0.1% of lambda*: residual balancing used to cycle rho between two values (the
    gap stalled at 1e-2); it now balances less often after each reversal."""
    ref = solve(qp, 0.05, solver="clarabel")
    res = solve_fast(qp, 0.05, time_limit=60)
    assert res.status == "optimal"
    assert rel(res.objective, ref.objective) <= 1e-4
    check_feasible(qp, res, 0.05)


@pytest.mark.skipif(not _compiled(), reason="Numba not installed (extra softmaps[fast])")
@pytest.mark.parametrize("lam", [None, 0.05])
def test_compiled_threads_do_not_change_the_result(qp, lam):
    """Two threads run the fixed halves of every kernel side by side: the same iterates."""
    one = solve_fast(qp, lam, n_threads=1)
    two = solve_fast(qp, lam, n_threads=2)
    assert one.iterations == two.iterations
    assert np.array_equal(one.A, two.A) and one.objective == two.objective


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("lam", [None, 0.05])
def test_single_precision_transforms_follow_the_double_iteration(qp, lam, compiled):
    """Incremental single-precision x-steps (the default) stay on the double-precision
    iteration's path: the same certified optimum to a tight gap, nearly the same steps."""
    if compiled and not _compiled():
        pytest.skip("Numba not installed (extra softmaps[fast])")
    double = solve_fast(qp, lam, tol=1e-6, transforms="double", compiled=compiled)
    single = solve_fast(qp, lam, tol=1e-6, transforms="single", compiled=compiled)
    assert double.status == single.status == "optimal"
    assert abs(single.iterations - double.iterations) <= 0.05 * double.iterations
    assert rel(single.objective, double.objective) <= 2e-6
    assert np.abs(single.A - double.A).sum() <= 1e-3 * np.abs(double.A).sum()
    # (each certificate holds on its own: the other's optimum is within its bounds)
    for a, b in ((single, double), (double, single)):
        assert a.info["lower"] <= b.objective + 1e-12 * abs(b.objective)


@pytest.mark.skipif(not _compiled(), reason="Numba not installed (extra softmaps[fast])")
@pytest.mark.parametrize("zero_mode", [False, True])
def test_compiled_x_step_is_the_sylvester_solve(zero_mode):
    """The x-step kernel against its formula in NumPy, and the same bits on two threads."""
    import scipy.sparse as sp

    from softmaps.solvers.admm import _kernels

    rng = np.random.default_rng(11)
    N1, N2, E1, E2 = 7, 5, 9, 6

    def incidence(k, n):
        a = rng.integers(0, n, k)
        b = (a + rng.integers(1, n, k)) % n
        return sp.csr_matrix((np.r_[np.ones(k), -np.ones(k)],
                              (np.r_[np.arange(k), np.arange(k)], np.r_[a, b])), shape=(k, n))

    D1, D2 = incidence(E1, N1), incidence(E2, N2)
    Y1, Y2 = rng.normal(size=(E1, N2)), rng.normal(size=(E2, N1))
    om1, om2 = rng.uniform(0.5, 2, E1), rng.uniform(0.5, 2, E2)
    # (K = I + a random graph's weighted Laplacian: a sparse factor with fill-in)
    K1, K2 = (sp.identity(n) + D.T @ sp.diags(rng.uniform(0.5, 2, 2 * n)) @ D
              for n, D in ((N2, incidence(2 * N2, N2)), (N1, incidence(2 * N1, N1))))
    M1, M2 = (np.linalg.inv(K.toarray()) for K in (K1, K2))
    V1 = np.linalg.qr(rng.normal(size=(N1, N1)))[0]
    V2 = np.linalg.qr(rng.normal(size=(N2, N2)))[0]
    base, dg = rng.normal(size=(N1, N2)), rng.uniform(1, 3, (N1, N2))
    rhs = base + 0.7 * (D1.T @ (om1[:, None] * Y1)) @ M1 + 1.3 * ((D2.T @ (om2[:, None] * Y2))
                                                                   @ M2).T
    H = V1.T @ rhs @ V2 / dg
    if zero_mode:
        H[0, 0] = 0.0
    ref = V1 @ H @ V2.T
    args = (Y1, Y2, _kernels.edge_ends(D1), _kernels.edge_ends(D2), om1, om2,
            _kernels.Factor(K1), _kernels.Factor(K2), 0.7,
            1.3, base, V1, np.ascontiguousarray(V1.T), V2, np.ascontiguousarray(V2.T), dg,
            zero_mode)
    one = _kernels.x_step(*args)
    two = _kernels.x_step(*args, parallel=True)
    assert np.allclose(one, ref, rtol=0, atol=1e-12)
    assert np.array_equal(one, two)

    # an incremental step: single-precision products on the change of rhs since the last
    # step with the same buffers, added to its map; its error is relative to the change
    def solve(Y1, Y2):
        r = base + 0.7 * (D1.T @ (om1[:, None] * Y1)) @ M1 + 1.3 * (
            (D2.T @ (om2[:, None] * Y2)) @ M2).T
        H = V1.T @ r @ V2 / dg
        if zero_mode:
            H[0, 0] = 0.0
        return V1 @ H @ V2.T

    single = tuple(np.ascontiguousarray(a, dtype=np.float32)
                   for a in (V1, V1.T, V2, V2.T, dg))
    with pytest.raises(ValueError, match="incremental"):
        _kernels.x_step(*args[:11], *single, zero_mode, incremental=True)
    Y1b, Y2b = Y1 + 1e-3 * rng.normal(size=Y1.shape), Y2 + 1e-3 * rng.normal(size=Y2.shape)
    out = []
    for parallel in (False, True):
        work = _kernels.XWork(N1, N2, single=True)
        full = _kernels.x_step(*args, work=work, parallel=parallel)
        assert np.array_equal(full, one)
        out.append(_kernels.x_step(Y1b, Y2b, *args[2:11], *single, zero_mode,
                                   work=work, parallel=parallel, incremental=True))
    new = solve(Y1b, Y2b)
    change = np.abs(new - ref).max()
    assert change > 1e-5
    assert np.abs(out[0] - new).max() <= 1e-5 * change   # (single precision: 6e-8 relative)
    assert np.array_equal(out[0], out[1])


@pytest.mark.skipif(not _compiled(), reason="Numba not installed (extra softmaps[fast])")
def test_compiled_simplex_projection_and_nonneg_block():
    from softmaps.solvers.admm import _kernels
    from softmaps.solvers.admm.projections import proj_simplex

    rng = np.random.default_rng(5)
    for shape, total, spread in (((7, 9), 1.0, 1.0), ((50,), 3.0, 0.01), ((4, 4), 1.0, 100.0)):
        v = rng.normal(size=shape) * spread
        ref = proj_simplex(v, total)
        got = proj_simplex(v, total, compiled=True)
        assert got.shape == shape
        assert np.abs(got - ref).max() <= 1e-14 * max(1.0, np.abs(v).max())
        assert got.min() >= 0 and abs(got.sum() - total) <= 1e-12 * max(1.0, total)
    A, Z0, W0 = rng.normal(size=(3, 6, 5)) / 30
    for simplex in (True, False):
        V = 1.7 * A + (1 - 1.7) * Z0 + W0
        Zref = proj_simplex(V) if simplex else np.maximum(V, 0.0)
        Wref = V - Zref
        Zn, Wn = Z0.copy(), W0.copy()          # in place, as the solver calls it
        res = _kernels.nonneg_step(A, Zn, Wn, 1.7, simplex, Zn, Wn)
        assert np.allclose(Zn, Zref, rtol=0, atol=1e-15)
        assert np.allclose(Wn, Wref, rtol=0, atol=1e-15)
        assert res == pytest.approx(((Zref - Z0) ** 2).sum() + ((Wref - W0) ** 2).sum(),
                                    rel=1e-12)


def test_bad_thread_count_raises(lp):
    from softmaps.errors import ParameterError

    for bad in (0, -1, 1.5, "2", True):
        with pytest.raises(ParameterError, match="n_threads"):
            solve_fast(lp, None, n_threads=bad)
    with pytest.raises(ParameterError, match="Program"):
        solve_fast(object(), None, n_threads=2)


def test_solver_object_serves_both_forms_like_separate_solves(qp):
    # one set-up (eigenbases, exact-GEMD ground distances) for the automatic and the fixed
    # solve gives exactly what two independent solves give
    from softmaps.solvers.admm import Solver

    solver = Solver(qp)
    auto, fixed = solver.solve(), solver.solve(0.05)
    assert np.array_equal(auto.A, solve_fast(qp, None).A)
    assert np.array_equal(fixed.A, solve_fast(qp, 0.05).A)
    assert auto.info["setup_seconds"] == fixed.info["setup_seconds"] > 0
    check_feasible(qp, fixed, 0.05)


def test_status_enum_and_no_warning_from_the_object(lp):
    from softmaps.solvers import Status
    from softmaps.solvers.admm import Solver

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = Solver(lp, max_iter=40).solve()
    assert res.status is Status.MAX_ITER and res.status == "max_iter"
    assert res.info["stop"] == "max_iter" and res.iterations == 40 and not res.optimal
    # a cap between two bound checks stops there, certified
    odd = Solver(lp, max_iter=45).solve()
    assert odd.iterations == 45 and odd.status is Status.MAX_ITER and np.isfinite(odd.gap)
    assert f"{res.status}" == str(res.status) == "max_iter"
    with pytest.warns(RuntimeWarning, match="max_iter"):
        solve_fast(lp, None, max_iter=40)


def test_settings_are_validated_in_one_place(lp):
    from softmaps.errors import ParameterError
    from softmaps.solvers.admm import Settings, Solver

    for bad in (dict(tol=0), dict(time_limit=-1), dict(relax=2.0), dict(check_every=0),
                dict(anderson=-1), dict(restart_beta=(0.2, 0.8)), dict(exact_share=2),
                dict(exact_gap=0),
                dict(compiled="yes"), dict(max_iter=1.5), dict(no_such_option=1)):
        with pytest.raises(ParameterError):
            Solver(lp, **bad)
    assert Settings(halpern=True).for_form(False).relax == 1.9
    assert Settings().for_form(False).relax == 1.8
    # a replaced variant takes its own default relaxation
    assert Settings.from_options(None, halpern=True).for_form(False).relax == 1.9
    auto, fixed = Settings().for_form(False), Settings().for_form(True)
    assert (auto.relax, fixed.relax) == (1.8, 1.9)
    assert auto.nonneg_weight < fixed.nonneg_weight
    assert auto.check_every * auto.average_window == fixed.check_every * fixed.average_window
    assert auto.stall_window == 0 and fixed.stall_window > 0
    assert auto.bound_window > 0 and fixed.bound_window == 0
    given = Settings(relax=1.5, nonneg_weight=0.2, check_every=7, average_window=0,
                     stall_window=100, bound_window=300)
    assert given.for_form(True) == given.for_form(False) == given
    assert given.for_form(True, 640.0) == given          # a given window stays as given
    # the fixed form's default window grows with the size above STALL_WINDOW_FROM patches
    from softmaps.solvers.admm.settings import STALL_WINDOW_FROM, stall_window

    w = fixed.stall_window
    assert [Settings().for_form(True, n).stall_window for n in (40, 80, STALL_WINDOW_FROM)] \
        == [w, w, w]
    assert Settings().for_form(True, 2 * STALL_WINDOW_FROM).stall_window == 2 * w
    assert Settings().for_form(False, 640.0).stall_window == 0 == stall_window(0, 640.0)
    assert stall_window(400, 240.0) == 600
    for bad in (dict(nonneg_weight=0), dict(check_every=0), dict(average_window=-1),
                dict(stall_window=-1), dict(stall_fraction=0), dict(stall_limit=1.5),
                dict(bound_window=-1), dict(bound_ratio=0), dict(bound_start=-1.0),
                dict(bound_limit=0.5), dict(bound_keep=-0.1), dict(transforms="half")):
        with pytest.raises(ParameterError):
            Settings(**bad)


def test_automatic_penalty_rule_is_continuous_and_grows_with_the_size():
    from softmaps.solvers.admm.settings import auto_rho_scale

    # the three pieces meet at 80 and 160 patches, and the floor 2 below about 26
    for join in (80.0, 160.0):
        assert auto_rho_scale(join - 1e-9) == pytest.approx(auto_rho_scale(join + 1e-9))
    assert auto_rho_scale(20.0) == auto_rho_scale(10.0) == 2.0
    assert auto_rho_scale(40.0) == pytest.approx(7.5)
    assert auto_rho_scale(80.0) == pytest.approx(30.0)
    sizes = np.linspace(5.0, 700.0, 2000)
    values = np.array([auto_rho_scale(n) for n in sizes])
    assert np.all(np.diff(values) >= 0)
    # no jump anywhere: each piece grows at most as n^3
    assert np.all(np.diff(np.log(values)) <= 3.0 * np.diff(np.log(sizes)) + 1e-12)


def test_exact_gemds_start_at_the_smaller_of_the_two_gaps():
    from softmaps.solvers.admm import Solver

    prog = procedural((4, 4), (4, 5), beta=1e-3, seed=2)
    runs = {g: [Solver(prog, exact_gap=g).solve(None, tol=tol) for tol in (1e-2, 1e-4)]
            for g in (1.0, 2e-2, 1e-12)}
    # a loose stage evaluates them from 2e-2 only, not from 20 x 1e-2
    assert runs[2e-2][0].info["n_exact"] < runs[1.0][0].info["n_exact"]
    # the tight stage's 20 x 1e-4 is below the default cap: the same solve
    assert runs[2e-2][1].iterations == runs[1.0][1].iterations
    assert runs[2e-2][1].info["n_exact"] == runs[1.0][1].info["n_exact"] > 1
    # no cap reached: the only exact evaluation is the returned map's
    for r in runs[1e-12]:
        assert r.info["n_exact"] == 1 and r.status == "optimal"


def test_partial_programs_start_from_their_own_penalty_rule(lp):
    from dataclasses import replace

    from softmaps.solvers.admm import Solver
    from softmaps.solvers.admm.settings import initial_rho

    s, lam = 3.0, 10.0
    for n, factor in ((10.0, 1 / 16), (33.5, 1 / 16), (50.0, (50 / 134) ** 2), (160.0, 0.25)):
        assert initial_rho(s, n, partial=True) == pytest.approx(s * n / 50)
        assert initial_rho(s, n, lam, partial=True) == pytest.approx(
            factor * initial_rho(s, n, lam))
    # whole programs keep their rule; an explicit rho_scale is the caller's in either case
    assert initial_rho(s, 80.0) == pytest.approx(30 * s)
    assert initial_rho(s, 80.0, lam) == pytest.approx(60 * lam)
    assert initial_rho(s, 80.0, None, 5.0, partial=True) == initial_rho(s, 80.0, None, 5.0) == 15
    # a solve of a partial program starts from the partial rule, of a whole one from the other
    part = replace(lp, partial="source")
    for prog, is_partial in ((part, True), (lp, False)):
        solver = Solver(prog)
        for form in (None, 0.5):
            want = initial_rho(solver.scale, solver.n_eff, form, partial=is_partial)
            assert solver.start(form).rho == pytest.approx(want)
    assert Solver(part).start(None).rho < Solver(lp).start(None).rho


def test_stall_rule_raises_rho_only_after_a_window_without_progress():
    from softmaps.solvers.admm.acceleration import StallRule

    rule = StallRule(window=100, fraction=0.1, limit=2)
    lower = 7.8
    # the upper bound gains 0.2 per 50 iterations against a gap of 1-2: progress
    assert [rule.factor_for(it, 10.0 - 0.004 * it, lower) for it in range(50, 301, 50)] \
        == [None] * 6
    # then it stalls: the first check a full window after the last progress raises rho,
    # and the next window counts from the raise; then the limit holds
    facts = [rule.factor_for(it, 8.8, lower) for it in range(350, 701, 50)]
    assert facts == [None, StallRule.FACTOR, None, StallRule.FACTOR] + [None] * 4
    assert rule.raises == 2
    # progress of at least the fraction of the gap is progress
    other = StallRule(window=100, fraction=0.1, limit=5)
    assert [other.factor_for(it, 9.0 - 0.001 * it, 8.0) for it in range(50, 1001, 50)] \
        == [None] * 20
    # an upper bound that stalls while the lower bound moves: the dual side is behind
    dual = StallRule(window=100, fraction=0.1, limit=5)
    assert [dual.factor_for(it, 9.0, 7.0 + 0.002 * it) for it in range(50, 501, 50)] \
        == [None] * 10
    assert StallRule(window=0, fraction=0.1, limit=2).factor_for(1000, 1.0, 0.0) is None


def test_bound_balance_moves_rho_towards_the_bound_that_lags():
    from softmaps.solvers.admm.acceleration import BoundBalance

    tol = 1e-4
    # the lower bound still rises while the upper bound has stopped: halve rho, once per
    # window, counted from the change, and at most `limit` times
    rule = BoundBalance(window=100, ratio=10.0, start=20.0, limit=2)
    facts = [rule.factor_for(it, 1.0, 1.0 - 1e-3 + 1e-6 * it, 1e-3, tol)
             for it in range(20, 501, 20)]
    half = 1.0 / BoundBalance.FACTOR
    # first at 120, the first check a full window after one (20), then 100 after the change
    assert facts[:5] == [None] * 5 and facts[5] == half
    assert facts[6:10] == [None] * 4 and facts[10] == half
    assert facts[11:] == [None] * 14 and rule.changes == 2
    # the upper bound falling alone: double rho
    up = BoundBalance(window=100, ratio=10.0, start=20.0, limit=2)
    facts = [up.factor_for(it, 1.0 - 1e-6 * it, 0.999, 1e-3, tol) for it in range(20, 201, 20)]
    assert facts.count(BoundBalance.FACTOR) == 1 and facts.count(None) == 9
    # both moving alike: no change
    both = BoundBalance(window=100, ratio=10.0, start=20.0, limit=5)
    assert [both.factor_for(it, 1.0 - 1e-6 * it, 0.998 + 2e-6 * it, 1e-3, tol)
            for it in range(20, 1001, 20)] == [None] * 50
    # a gap above start * tol: no change, however the bounds move; and off with window 0
    far = BoundBalance(window=100, ratio=10.0, start=20.0, limit=5)
    assert [far.factor_for(it, 1.0, 0.9 + 1e-6 * it, 0.1, tol)
            for it in range(20, 1001, 20)] == [None] * 50
    assert BoundBalance(0, 10.0, 20.0, 2).factor_for(1000, 1.0, 0.0, 1e-4, tol) is None


def test_bound_balance_undoes_a_change_after_which_the_gap_closes_more_slowly():
    from softmaps.solvers.admm.acceleration import BoundBalance

    tol = 1e-4
    rule = BoundBalance(window=100, ratio=10.0, start=20.0, limit=3)
    # the lower bound rises, the gap halving every 100 iterations up to the change at 120 ...
    facts = [rule.factor_for(it, 1.0, 1.0 - 1e-3 * 2.0 ** (-it / 100), 1e-3 * 2.0 ** (-it / 100),
                             tol) for it in range(20, 121, 20)]
    assert facts == [None] * 5 + [1.0 / BoundBalance.FACTOR]
    # ... and closing more slowly after it: the change is undone a window later, and the
    # rule stops for the solve
    gap = 1e-3 * 2.0 ** -1.2
    facts = [rule.factor_for(it, 1.0, 1.0 - gap * 0.999 ** ((it - 120) / 20), gap *
                             0.999 ** ((it - 120) / 20), tol) for it in range(140, 601, 20)]
    assert facts[:4] == [None] * 4 and facts[4] == BoundBalance.FACTOR
    assert facts[5:] == [None] * (len(facts) - 5)
    assert rule.undone == 1 and rule.changes == rule.limit
    # a change after which the gap closes faster is kept
    kept = BoundBalance(window=100, ratio=10.0, start=20.0, limit=1)
    for it in range(20, 121, 20):
        g = 1e-3 * 0.999 ** (it / 20)
        kept.factor_for(it, 1.0, 1.0 - g, g, tol)
    assert kept.changes == 1
    g0 = 1e-3 * 0.999 ** 6
    assert [kept.factor_for(it, 1.0, 1.0 - g0 * 0.5 ** ((it - 120) / 100),
                            g0 * 0.5 ** ((it - 120) / 100), tol)
            for it in range(140, 401, 20)] == [None] * 14
    assert kept.undone == 0


def test_bound_balance_ends_residual_balancing_and_keeps_the_certificate(lp):
    from softmaps.solvers.admm import Solver

    # a window short enough to act on this small program, from any gap
    opts = dict(bound_window=60, bound_start=1e6, check_every=20)
    run = Solver(lp, **opts).start(None)
    res = run.solve()
    assert res.gap <= 1e-4
    # it acted, and residual balancing did not check again after its first change
    assert run.bounds.changes >= 1 and run.balancer.every == 0
    assert res.info["bound_changes"] == run.bounds.changes
    assert res.info["bound_undone"] == run.bounds.undone
    off = Solver(lp, **dict(opts, bound_window=0)).start(None)
    ref = off.solve()
    assert off.bounds.changes == 0 and ref.gap <= 1e-4
    assert rel(res.objective, ref.objective) <= 2e-4


def test_check_schedule_skips_checks_far_from_the_tolerance():
    from softmaps.solvers.admm.acceleration import CheckSchedule

    tol = 1e-4
    sched = CheckSchedule(horizon=100)
    # the gap closes by a factor 10 every 1000 iterations and reaches tol at iteration 3010
    gap = lambda it: 1e-1 * 10.0 ** (-(it - 10) / 1000.0)   # noqa: E731
    evaluated = []
    for it in range(20, 4001, 20):
        if sched.due(it, tol):
            evaluated.append(it)
            sched.record(it, gap(it))
            if gap(it) <= tol:
                break
    # every check until the rate is measured over a full window, then those that the rate
    # puts within the horizon (100 iterations) of the stop
    assert evaluated == list(range(20, 221, 20)) + list(range(2920, 3021, 20))
    assert sched.skipped == 3020 // 20 - len(evaluated)
    # a gap that has not moved over the window predicts nothing: wait
    flat = CheckSchedule(horizon=100)
    for it in (100, 200, 300, 400):
        flat.record(it, 1e-2)
    assert not flat.due(420, tol)
    # a horizon of 0, or a gap within the tolerance: every check
    assert CheckSchedule(horizon=0).due(20, tol)
    flat.record(440, 5e-5)
    assert flat.due(460, tol)


@pytest.mark.parametrize("lam", [None, 5.0])
def test_check_schedule_certifies_the_same_optimum_with_fewer_bound_evaluations(lp, lam):
    from softmaps.solvers.admm import Solver

    every = Solver(lp, check_horizon=0).solve(lam)
    sched = Solver(lp).solve(lam)
    assert every.info["checks_skipped"] == 0 and sched.info["checks_skipped"] > 0
    assert sched.gap <= 1e-4 and every.gap <= 1e-4
    assert rel(sched.objective, every.objective) <= 2e-4
    hist = sched.info["history"]
    assert len(hist) < len(every.info["history"])
    step = 20 if lam is None else 40
    assert all(h[0] % step == 0 for h in hist)
    # the checks that were not evaluated are those between the evaluated ones
    assert len(hist) + sched.info["checks_skipped"] == sched.iterations // step


def test_per_solve_tolerance_and_reference_objects(lp):
    from softmaps.solvers import make_solver

    solver = make_solver(lp, "fast")
    coarse, fine = solver.solve(tol=1e-2), solver.solve()
    assert coarse.gap <= 1e-2 and fine.gap <= 1e-4 and coarse.iterations < fine.iterations
    ref = make_solver(lp, "highs")
    assert rel(fine.objective, ref.solve().objective) <= 2e-4


def test_highs_says_when_clarabel_solved_the_qp(qp):
    from softmaps.solvers import Status, make_solver
    from softmaps.solvers.highs import DELEGATED

    res = make_solver(qp, "highs").solve()
    assert res.solver == "clarabel" and res.status is Status.OPTIMAL
    assert res.info["requested"] == "highs" and res.info["delegated"] == DELEGATED


def test_clarabel_thread_count_is_passed_and_checked(qp, monkeypatch):
    import clarabel

    from softmaps.errors import ParameterError
    from softmaps.solvers import make_solver

    seen = []
    real = clarabel.DefaultSolver

    def spy(*args):
        seen.append(args[-1].max_threads)    # (the settings are the last argument)
        return real(*args)

    monkeypatch.setattr(clarabel, "DefaultSolver", spy)
    one = make_solver(qp, "clarabel", n_threads=1).solve()
    every = make_solver(qp, "clarabel").solve()
    assert seen == [1, 0]                    # (0: Clarabel's default, every core)
    assert rel(one.objective, every.objective) <= 1e-7
    for bad in (0, 1.5, "2"):
        with pytest.raises(ParameterError, match="n_threads"):
            make_solver(qp, "clarabel", n_threads=bad).solve()


def test_clarabel_reduced_accuracy_is_not_optimal(lp, monkeypatch):
    import clarabel

    from softmaps.solvers import Status, solve

    real = clarabel.DefaultSolver

    class Almost:   # Clarabel's answer, reported as converged to reduced accuracy only
        def __init__(self, *args):
            self.inner = real(*args)

        def solve(self):
            sol = self.inner.solve()

            class Sol:
                status, x, obj_val, iterations = "AlmostSolved", sol.x, sol.obj_val, 1
            return Sol

    monkeypatch.setattr(clarabel, "DefaultSolver", Almost)
    res = solve(lp, None, solver="clarabel")
    assert res.status is Status.INACCURATE and not res.optimal
    assert res.info["clarabel_status"] == "AlmostSolved"


def test_constant_phi_is_certified_at_once(lp):
    # Phi = 0: the optimum is 0 and both bounds are rounding noise around it; the gap is
    # measured against the problem's own scale, so the solve ends instead of running to
    # its iteration cap with a 'relative gap' of 1
    from softmaps.solvers.admm import Solver

    prog = Program(np.zeros_like(lp.phi), lp.source, lp.target, 0.0)
    for lam in (None, 5.0):
        res = Solver(prog, max_iter=5000).solve(lam)
        assert res.status == "optimal" and res.iterations < 5000


def test_callback_sees_every_bound_check(lp):
    from softmaps.solvers.admm import Solver

    checks = []
    res = Solver(lp, check_every=20).solve(None, callback=checks.append)
    hist = res.info["history"]
    # every check, the ones that evaluated the bounds (the history) among them
    assert len(checks) == res.iterations // 20 >= len(hist) >= 1
    assert {h[0] for h in hist} <= {c.iteration for c in checks}
    assert all(c.iteration % 20 == 0 or c.iteration == res.iterations for c in checks)
    assert all(b.lower >= a.lower and b.upper <= a.upper for a, b in zip(checks, checks[1:]))
    # the bounds bracket the certified optimum at every check
    assert all(c.lower <= res.objective + 1e-9 * abs(res.objective) for c in checks)
    assert not any(c.fixed for c in checks)
    fixed = []
    Solver(lp).solve(5.0, callback=fixed.append)
    assert fixed and all(c.fixed for c in fixed)


def test_progress_reports_solver_bounds():
    from softmaps._progress import Progress
    from softmaps.solvers.admm import Check

    lines = []
    cb = Progress(lines.append).solver_callback("fixed program", every=0.0)
    cb(Check(40, 0.5, 2.0, 1.0, 0.5, True))
    assert len(lines) == 1 and "iteration 40" in lines[0] and "gap 5.0e-01" in lines[0]
    assert Progress(False).solver_callback("x") is None


def _run_chooser(chooser, fast_mode, steps, slow=20e-3):
    modes = []
    for step in range(1, steps + 1):
        m = chooser.mode(step)
        modes.append(m)
        chooser.record(1e-3 if m == fast_mode else slow)
    return np.array(modes)


@pytest.mark.parametrize("fast_mode", [True, False])
def test_thread_chooser_keeps_the_faster_mode(fast_mode, monkeypatch):
    """Steps of the faster mode take 1 ms, of the other 20 ms (two threads on busy cores):
    the chooser ends up on the faster one and runs most steps there, whichever it is."""
    from softmaps.solvers.admm import acceleration as acc

    monkeypatch.setattr(acc, "_LAST_MODE", {})
    chooser = acc.ThreadChooser(True)
    chooser.start()
    modes = _run_chooser(chooser, fast_mode, 2000)
    assert chooser.parallel == fast_mode
    assert np.mean(modes == fast_mode) > 0.97
    chooser.start()                          # the next solve starts where this one ended
    assert chooser.mode(1) == fast_mode
    never = acc.ThreadChooser(False)
    assert not any(never.mode(k) for k in range(1, 50))


def test_thread_chooser_warm_up_loads_both_modes_and_a_slow_probe_ends_at_once(monkeypatch):
    from softmaps.solvers.admm import acceleration as acc

    monkeypatch.setattr(acc, "_LAST_MODE", {})
    chooser = acc.ThreadChooser(True)
    assert not chooser.parallel              # a process's first chooser starts on one
    modes = _run_chooser(chooser, False, 3000, slow=50e-3)
    assert list(modes[:4]) == [False, False, True, True]
    assert not chooser.parallel and chooser.switches == 0
    # every probe of two threads ran one step only (the first longer than twice the mean)
    timed = modes[4:]
    probes = np.count_nonzero(timed[1:] & ~timed[:-1]) + int(timed[0])
    assert probes >= 5 and np.count_nonzero(timed) == probes
    # without the early end every probe would run its four steps
    monkeypatch.setattr(acc, "_LAST_MODE", {})
    slow = acc.ThreadChooser(True, abort=np.inf)
    again = _run_chooser(slow, False, 3000, slow=50e-3)[4:]
    assert np.count_nonzero(again) == 4 * (np.count_nonzero(again[1:] & ~again[:-1])
                                           + int(again[0]))


def test_a_new_thread_chooser_starts_in_the_last_mode(monkeypatch):
    from softmaps.solvers.admm import acceleration as acc

    monkeypatch.setattr(acc, "_LAST_MODE", {})
    first = acc.ThreadChooser(True)
    _run_chooser(first, True, 500)
    assert first.parallel
    later = acc.ThreadChooser(True)
    assert later.parallel and later.every <= acc.NEW_EVERY
    # (both modes' kernels ran in the first chooser's warm-up: this one stays in its mode)
    assert all(later.mode(k) for k in range(1, 5))
    later.start()
    # a chooser that may not use two threads neither reads nor writes the process's mode
    never = acc.ThreadChooser(False)
    assert not never.parallel
    _run_chooser(never, False, 100)
    assert acc._LAST_MODE["parallel"]
    _run_chooser(later, False, 2000)
    assert not later.parallel and not acc.ThreadChooser(True).parallel


@pytest.mark.skipif(not _compiled(), reason="Numba not installed (extra softmaps[fast])")
def test_two_thread_solves_in_concurrent_threads(qp):
    """Numba's default threading layer is not thread-safe: solves on two threads started
    from several Python threads at once must neither crash nor change (a solve whose
    parallel kernel is busy elsewhere runs that kernel on one thread)."""
    import threading

    ref = solve_fast(qp, 0.05, n_threads=1)
    out = {}

    def work(k):
        out[k] = solve_fast(qp, 0.05, n_threads=2)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(out) == [0, 1, 2]
    for r in out.values():
        assert r.iterations == ref.iterations and np.array_equal(r.A, ref.A)


@pytest.mark.parametrize("case", ["lp", "qp"])
@pytest.mark.parametrize("form", ["auto", "fixed"])
def test_a_run_in_stages_has_the_iterates_of_one_solve(lp, qp, case, form):
    from softmaps.solvers.admm import Solver

    prog = lp if case == "lp" else qp
    lam = None if form == "auto" else 0.5 * lambda_star(prog, solve_fast(prog, None).A)
    # a short residual-balancing interval, so that a stage stops at a check where the
    # penalty changes; the iteration cap ends both solves at the same step; every check
    # evaluates the bounds (the check schedule follows each stage's tolerance)
    solver = Solver(prog, max_iter=600, tol=1e-12, balance_every=20, balance_ratio=2.0,
                    check_horizon=0)
    whole = solver.solve(lam)
    run = solver.start(lam)
    first = run.solve(tol=1e-2)
    assert first.status == "optimal" and first.gap <= 1e-2 and first.iterations < 600
    last = run.solve()
    assert run.iterations == last.iterations == whole.iterations == 600
    np.testing.assert_array_equal(last.info["last_x"]["A"], whole.info["last_x"]["A"])
    assert last.info["rho"] == whole.info["rho"]
    assert [h[0] for h in last.info["history"]] == [h[0] for h in whole.info["history"]]
    # the first result is not changed by the second stage
    assert len(first.info["history"]) < len(last.info["history"])
    assert last.seconds >= first.seconds
    assert last.gap < first.gap and last.info["lower"] >= first.info["lower"]


def test_compiled_sparse_products_are_scipys_bit_for_bit(qp):
    import scipy.sparse as sp

    from softmaps.solvers.admm import _kernels
    from softmaps.solvers.admm.structure import Structure

    if not _kernels.available():
        pytest.skip("Numba not installed")
    rng = np.random.default_rng(5)
    M = sp.random(9, 7, density=0.4, random_state=6, format="csr") * 3.7
    X = rng.normal(size=(7, 5))
    for Xi in (X, np.asfortranarray(X), rng.normal(size=(5, 7)).T):
        assert np.array_equal(_kernels.csr_times(_kernels.CSR(M), Xi), M @ Xi)
    # the certificate's products on a program, with and without the kernels
    plain = Structure(qp, 1.0, 1.0)
    fast = Structure(qp, 1.0, 1.0)
    fast.use_compiled()
    N1, N2 = qp.shape
    A = rng.normal(size=(N1, N2))
    U1, U2 = rng.normal(size=(plain.D1.shape[0], N2)), rng.normal(size=(plain.D2.shape[0], N1))
    for name in ("R1", "R2"):
        assert np.array_equal(getattr(fast, name)(A), getattr(plain, name)(A))
    assert np.array_equal(fast.T(U1, U2), plain.T(U1, U2))
    for a, b in zip(fast.dual_norms(U1, U2), plain.dual_norms(U1, U2)):
        assert np.array_equal(a, b)
    Delta = A - A.mean()
    for a, b in zip(fast.correction(Delta), plain.correction(Delta)):
        assert np.array_equal(a, b)
    G1 = rng.normal(size=(U1.shape[0], U2.shape[0]))
    G2 = rng.normal(size=(U2.shape[0], U1.shape[0]))
    for a, b in zip(fast.flow_gemd_bounds(A, G1, G2), plain.flow_gemd_bounds(A, G1, G2)):
        assert np.array_equal(a, b)
    # a NaN potential gives a NaN norm, as NumPy's maximum does
    U1[1, 2] = np.nan
    assert np.isnan(fast.dual_norms(U1, U2)[0][1]) and np.isnan(plain.dual_norms(U1, U2)[0][1])
