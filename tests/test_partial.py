"""Partial shapes: the program with a fixed marginal, its projections, node disposal costs,
the fast solver against the references, and maps of a cut shape to the whole one."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import linprog, minimize_scalar

import softmaps
import softmaps.refine as refine_mod
from softmaps.params import AUTO_PARTIAL_REFINE
from softmaps.cli.main import main
from softmaps.errors import ParameterError
from softmaps.gemd import GEMD, continuity_energies, incidence
from softmaps.mesh import make_mesh
from softmaps.partial import (boundary_vertices, build_partial_program, cut_costs,
                              fit_partial_area, partial_area, partial_descriptors)
from softmaps.program import Program, linear_form, make_graph, with_node_garbage
from softmaps.solvers import solve
from softmaps.solvers.admm.projections import (equal_rows_cone_min, proj_equal_rows_cone,
                                               proj_rows_simplex, rows_simplex_min)

from test_fast_solver import grid_graph


def sort_projection(v, r):
    """Projection of ``v`` on ``{x >= 0, sum x = r}`` by sorting (an independent method)."""
    u = np.sort(v)[::-1]
    c = np.cumsum(u) - r
    k = np.nonzero(u - c / np.arange(1, len(v) + 1) > 0)[0][-1]
    return np.maximum(v - c[k] / (k + 1), 0.0)


def test_row_simplex_and_cone_projections():
    rng = np.random.default_rng(0)
    for _ in range(60):
        R, n = rng.integers(1, 7), rng.integers(1, 8)
        V = rng.normal(size=(R, n)) * rng.uniform(0.01, 10) + rng.normal()
        r = rng.uniform(0.05, 3)
        P = proj_rows_simplex(V, r)
        np.testing.assert_allclose(P, [sort_projection(v, r) for v in V], atol=1e-12)
        A, t = proj_equal_rows_cone(V, rng.choice([None, 0.01, 1.0, 100.0]))
        assert (A >= 0).all()
        np.testing.assert_allclose(A.sum(1), t, atol=1e-12)

        # the cone projection beats every common row sum found by a scalar search
        def dist(s):
            return ((V - np.array([sort_projection(v, max(s, 1e-300)) for v in V])) ** 2).sum()

        best = minimize_scalar(dist, bounds=(0, 2 * np.abs(V).sum() + 1), method="bounded",
                               options=dict(xatol=1e-12))
        assert ((V - A) ** 2).sum() <= min(best.fun, (V ** 2).sum()) + 1e-9


def test_marginal_minima_match_their_minimisers():
    rng = np.random.default_rng(1)
    G = rng.normal(size=(4, 5))
    # beta = 0: each row puts its mass on its cheapest entry
    assert rows_simplex_min(G, 0.0, 0.25) == pytest.approx(0.25 * G.min(1).sum())
    # beta > 0: no feasible point does better than the minimum
    val = rows_simplex_min(G, 0.7, 0.25)
    for _ in range(200):
        X = rng.dirichlet(np.ones(5), size=4) * 0.25
        assert val <= (G * X).sum() + 0.7 * (X ** 2).sum() + 1e-12
    # cone: unbounded below exactly when some ray has a negative cost
    assert equal_rows_cone_min(G - G.min(1, keepdims=True), 0.0) == 0.0
    assert equal_rows_cone_min(G - G.min(1, keepdims=True) - 0.1, 0.0) == -np.inf
    vc = equal_rows_cone_min(G, 0.3)
    for _ in range(200):
        X = rng.dirichlet(np.ones(5), size=4) * rng.uniform(0, 3)
        assert vc <= (G * X).sum() + 0.3 * (X ** 2).sum() + 1e-12


def transshipment_lp(n, edges, lengths, costs, r):
    """GEMD as the transshipment LP with node disposal costs (scipy's HiGHS)."""
    B = incidence(n, edges).T.toarray()
    E = len(edges)
    c = np.concatenate([lengths, lengths, costs, costs])
    A_eq = np.hstack([B, -B, np.eye(n), -np.eye(n)])
    return linprog(c, A_eq=A_eq, b_eq=r, bounds=(0, None), method="highs").fun


def test_node_disposal_gemd_matches_transshipment_lp():
    rng = np.random.default_rng(2)
    g, _ = grid_graph(3, 4, rng)
    costs = g.garbage * np.where(rng.random(g.n) < 0.4, rng.uniform(0.01, 0.2, g.n), 1.0)
    gem = GEMD(g.n, g.edges, g.lengths, costs)
    for _ in range(4):
        c, c2 = rng.random(g.n) * (rng.random(g.n) < 0.6), rng.random(g.n)
        assert gem(c, c2) == pytest.approx(
            transshipment_lp(g.n, g.edges, g.lengths, costs, c - c2), rel=1e-9, abs=1e-12)
    # one cost everywhere is the plain GEMD
    flat = GEMD(g.n, g.edges, g.lengths, np.full(g.n, g.garbage))
    plain = GEMD(g.n, g.edges, g.lengths, g.garbage)
    c, c2 = rng.random(g.n), rng.random(g.n)
    assert flat(c, c2) == pytest.approx(plain(c, c2), rel=1e-12)


def partial_program(partial, beta, seed=3, shapes=((3, 3), (3, 4))):
    """Two grid graphs, a descriptor distance preferring the identity, and cheap disposal at
    a few nodes of the partial side (its 'cut')."""
    rng = np.random.default_rng(seed)
    g1, p1 = grid_graph(*shapes[0], rng)
    g2, p2 = grid_graph(*shapes[1], rng)
    phi = (np.linalg.norm(p1[:, None] / p1.max(0) - p2[None] / p2.max(0), axis=-1)
           + 0.3 * rng.random((g1.n, g2.n)))
    side = g1 if partial == "source" else g2
    costs = np.full(side.n, side.garbage)
    costs[:3] = 0.1 * side.garbage
    side = with_node_garbage(side, costs)
    g1, g2 = (side, g2) if partial == "source" else (g1, side)
    return Program(phi, g1, g2, beta, partial=partial)


def check_partial_feasible(prog, A, lam):
    sums = A.sum(1) if prog.partial == "source" else A.sum(0)
    assert A.min() >= 0
    if lam is None:
        np.testing.assert_allclose(sums, sums.mean(), rtol=1e-9)
    else:
        np.testing.assert_allclose(sums, prog.marginal, rtol=1e-9)


@pytest.mark.parametrize("partial, lam, shapes", [
    ("source", 40.0, ((2, 3), (2, 3))),
    pytest.param("source", None, ((3, 3), (3, 4)), marks=pytest.mark.slow),
    pytest.param("source", 40.0, ((3, 3), (3, 4)), marks=pytest.mark.slow),
    pytest.param("target", None, ((3, 3), (3, 4)), marks=pytest.mark.slow),
    pytest.param("target", 40.0, ((3, 3), (3, 4)), marks=pytest.mark.slow)])
def test_fast_solver_agrees_with_highs_on_partial_lp(partial, lam, shapes):
    prog = partial_program(partial, 0.0, shapes=shapes)
    ref = solve(prog, lam, "highs")
    fast = solve(prog, lam, "fast", tol=1e-4, time_limit=30)
    check_partial_feasible(prog, ref.A, lam)
    check_partial_feasible(prog, fast.A, lam)
    # edge bounds come with whole-shape programs only (energies then evaluate every edge)
    assert fast.edge_bounds is None
    assert fast.objective >= ref.objective - 1e-9 * abs(ref.objective)
    assert abs(fast.objective - ref.objective) <= 2e-4 * abs(ref.objective)
    # the objective the fast solver reports is attained: exact GEMDs of its map
    r, c = continuity_energies(fast.A, prog.source.as_tuple(), prog.target.as_tuple())
    emax = max(r.max(), c.max())
    if lam is None:
        assert emax <= 1 + 1e-9
        assert fast.objective == pytest.approx(((prog.phi - prog.phi.mean()) * fast.A).sum(),
                                               rel=1e-9)
    else:
        assert fast.objective == pytest.approx((prog.phi * fast.A).sum() + lam * emax
                                               + prog.beta_fixed * (fast.A ** 2).sum(), rel=1e-7)


@pytest.mark.slow
@pytest.mark.parametrize("lam", [None, 40.0])
def test_fast_solver_agrees_with_clarabel_on_partial_qp(lam):
    prog = partial_program("source", 1e-3, seed=4)
    ref = solve(prog, lam, "clarabel")
    fast = solve(prog, lam, "fast", tol=1e-4, time_limit=30)
    check_partial_feasible(prog, fast.A, lam)
    assert abs(fast.objective - ref.objective) <= 2e-4 * abs(ref.objective)


def test_partial_none_program_is_the_whole_shape_program():
    rng = np.random.default_rng(5)
    g1, _ = grid_graph(2, 3, rng)
    g2, _ = grid_graph(3, 2, rng)
    phi = rng.random((g1.n, g2.n))
    a, b = Program(phi, g1, g2, 1e-3), Program(phi, g1, g2, 1e-3, partial=None)
    for lam in (None, 3.0):
        fa, fb = linear_form(a, lam), linear_form(b, lam)
        assert (fa.M != fb.M).nnz == 0 and np.array_equal(fa.row_upper, fb.row_upper)
    # explicit node costs equal to the garbage cost: the same LP as one garbage cost
    c = Program(phi, with_node_garbage(g1, np.full(g1.n, g1.garbage)), g2, 1e-3)
    assert (linear_form(c, 3.0).M != linear_form(a, 3.0).M).nnz == 0
    with pytest.raises(ParameterError, match="partial"):
        Program(phi, g1, g2, partial="left")


def cut_example(frac=0.7, axis=1):
    """The built-in figure (pose a) cut by a plane: the part below the ``frac`` quantile of
    coordinate ``axis``, largest component, in the whole mesh's input units; the kept
    vertices' ids in the whole mesh."""
    S, _ = softmaps.example_pair()
    V, F = S.V, S.F
    thr = np.quantile(V[:, axis], frac)
    F2 = F[(V[F, axis] < thr).all(1)]
    used = np.unique(F2)
    new = -np.ones(len(V), dtype=np.int64)
    new[used] = np.arange(len(used))
    # (one component: the plane below the shoulders keeps the figure connected)
    return S, make_mesh(V[used] / S.scale + S.center, new[F2]), used, thr


def kept_area(S, P):
    """Area of the cut mesh as a fraction of the whole one's (same input units)."""
    return float(softmaps.geometry.face_areas(P.V / P.scale, P.F).sum()
                 / softmaps.geometry.face_areas(S.V / S.scale, S.F).sum())


@pytest.fixture(scope="module")
def cut_shapes():
    # head, arms and shoulders removed
    S, P, used, thr = cut_example(0.7, axis=2)
    return softmaps.preprocess(P, 20), softmaps.preprocess(S, 20), kept_area(S, P), used


def test_partial_area_from_units_and_from_descriptors(cut_shapes):
    part, whole, true, _ = cut_shapes
    assert 0.55 < true < 0.85
    units, facts = partial_area(part, whole)
    assert units == pytest.approx(true, rel=1e-9) and facts["source"] == "units"
    # the descriptor fit knows nothing of units and lands near the true area
    fit = fit_partial_area(part, whole)
    assert fit == pytest.approx(true, rel=0.15)
    assert facts["fit"] == fit and partial_area(part, whole, "fit") == (fit, facts | {"source": "fit"})
    assert partial_area(part, whole, 0.5) == (0.5, {"source": "given"})


def test_partial_area_warns_when_units_disagree():
    S, P, _, _ = cut_example()
    # the cut shape in millimetres against the whole one in metres
    part = softmaps.preprocess(make_mesh(P.V / P.scale * 1000.0, P.F), 12)
    whole = softmaps.preprocess(S, 12)
    with pytest.raises(ParameterError, match="different units"):
        partial_area(part, whole)
    part = softmaps.preprocess(make_mesh(P.V / P.scale * 0.5, P.F), 12)
    with pytest.warns(RuntimeWarning, match="different units") as rec:
        partial_area(part, whole)
    # the warning names the caller, not a line of the package
    assert rec[0].filename == __file__


@pytest.mark.parametrize("bad", [0.0, -0.2, 1.6, float("nan"), "big", True])
def test_partial_area_bad_values(cut_shapes, bad):
    part, whole, _, _ = cut_shapes
    with pytest.raises(ParameterError, match="partial_area"):
        partial_area(part, whole, bad)


def test_partial_descriptor_matches_the_whole_one_at_the_true_area(cut_shapes):
    part, whole, true, used = cut_shapes
    assert np.array_equal(partial_descriptors(whole, whole, 1.0), whole.descriptor)
    # away from the cut, the local (upper) half of the bands is closer to the whole surface's
    # at the true area than with the cut shape left at unit area
    far = softmaps.partial.cut_distances(part) > 0.2
    half = whole.descriptor.shape[1] // 2
    ref = whole.descriptor[used[far], half:]

    def rel(D):
        return float(np.abs(D[far, half:] - ref).sum() / np.abs(ref).sum())

    at_true, at_one = rel(partial_descriptors(part, whole, true)), rel(part.descriptor)
    assert at_true < 0.75 * at_one


def test_open_mesh_goes_through_preprocessing():
    S, P, used, _ = cut_example()
    bnd = boundary_vertices(P.F, P.n_vertices)
    assert len(bnd) > 0 and len(boundary_vertices(S.F, S.n_vertices)) == 0
    shape = softmaps.preprocess(P, 12)
    assert shape.patches.n_patches == 12 and np.isfinite(shape.patches.lengths).all()
    g = make_graph(12, shape.patches.edges, shape.patches.lengths)
    costs = cut_costs(shape, g)
    on_cut = np.unique(shape.patches.labels[bnd])
    # patches on the cut dispose of mass cheaply, the others at the garbage cost
    assert (costs[on_cut] < g.garbage).all()
    assert np.array_equal(np.flatnonzero(costs < g.garbage), on_cut)


@pytest.mark.slow
def test_cut_figure_mapped_to_the_whole_keeps_mass_off_the_removed_part():
    S, P, used, thr = cut_example()
    n = 20
    src, tgt = softmaps.preprocess(P, n), softmaps.preprocess(S, n)
    # target patches mostly beyond the cut plane form the removed region
    w = S.vertex_areas()
    beyond = np.bincount(tgt.patches.labels, weights=w * (S.V[:, 1] >= thr), minlength=n)
    removed = beyond / tgt.patches.areas > 0.5
    assert removed.any()
    # the program itself, unrefined (a consistency round can move mass either way)
    maps = {p: softmaps.soft_map(src, tgt, partial=p, refine=0) for p in (None, "source")}
    m = maps["source"]
    assert m.metadata["partial"]["area"] == pytest.approx(kept_area(S, P), rel=1e-9)
    np.testing.assert_allclose(m.A.sum(1), src.patches.areas / src.patches.areas.sum(),
                               rtol=1e-9)
    assert m.A.min() >= 0 and m.metadata["params"]["partial"] == "source"
    # less mass on the removed region than the cut shape mapped as if whole (docs/quality.md,
    # "Partial shapes", measures how much: the descriptors of a cut shape limit it)
    share = {p: float(mp.A[:, removed].sum()) for p, mp in maps.items()}
    assert share["source"] < share[None]


def test_build_partial_program_joint_map(shapes10):
    pp = build_partial_program(*shapes10, "target", beta=0.0)
    b = pp.weights
    assert pp.program.partial == "target" and b.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(pp.program.phi, pp.phi * (len(b) * b)[None, :])
    P = np.full(pp.phi.shape, 1.0 / pp.phi.size)
    A = pp.joint(P)
    np.testing.assert_allclose(A.sum(0), b)
    # <Phi', P> is the descriptor term of the joint map
    assert (pp.program.phi * P).sum() == pytest.approx((pp.phi * A).sum())
    with pytest.raises(ParameterError):
        build_partial_program(*shapes10, None)


@pytest.mark.parametrize("value", ["left", "Source"])
def test_cli_partial_bad_value(tmp_path, capsys, value):
    # (the value is refused before the meshes are read: a tetrahedron will do)
    src, tgt = tmp_path / "a.off", tmp_path / "b.off"
    for path in (src, tgt):
        path.write_text("OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n"
                        "3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")
    out = tmp_path / "m.npz"
    rc = main(["map", str(src), str(tgt), "-o", str(out), "--partial", value, "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and not out.exists()
    assert len(err.splitlines()) == 1 and "partial" in err


def test_soft_map_refuses_bad_partial(pair):
    with pytest.raises(ParameterError, match="partial"):
        softmaps.soft_map(*pair, 4, partial="both")
    with pytest.raises(ParameterError, match="partial_area applies"):
        softmaps.soft_map(*pair, 4, partial_area=0.5)
    with pytest.raises(ParameterError, match="partial_area"):
        softmaps.soft_map(*pair, 4, partial="source", partial_area=2.0)


@pytest.mark.parametrize("opts, words", [(["--partial", "source", "--partial-area", "0"],
                                          "--partial-area"),
                                         (["--partial", "source", "--partial-area", "x"],
                                          "--partial-area"),
                                         (["--partial-area", "0.5"], "--partial")])
def test_cli_partial_area_bad_value(tmp_path, capsys, opts, words):
    src, tgt = tmp_path / "a.off", tmp_path / "b.off"
    for path in (src, tgt):
        path.write_text("OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n"
                        "3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")
    out = tmp_path / "m.npz"
    rc = main(["map", str(src), str(tgt), "-o", str(out), "-q", *opts])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and not out.exists()
    assert len(err.splitlines()) == 1 and words in err


def test_partial_map_rounds_start_with_consistency_then_spectral(cut_shapes, monkeypatch):
    part, whole, true, used = cut_shapes
    # a partial map's first round is a consistency round, whatever the method; the default is
    # AUTO_PARTIAL_REFINE rounds, the later ones spectral, each solved unless its point maps
    # distort distances too much (then the rounds stop, and the map says so)
    schedule = ["consistency"] + ["spectral"] * (AUTO_PARTIAL_REFINE - 1)
    m = softmaps.soft_map(part, whole, partial="source")
    meta = m.metadata["refine"]
    done = [r["method"] for r in meta["rounds"][1:]] + [r["method"] for r in meta["skipped"]]
    assert done == schedule[:len(done)] and len(done) >= 2
    for rec in meta["skipped"]:
        assert rec["distortion"] > refine_mod.SPECTRAL_DISTORTION_LIMIT
        assert any("not solved" in n for n in m.notes)
    # every round solved (on this 20-patch figure the spectral round's check is near the
    # limit; the rest of the test lifts it)
    monkeypatch.setattr(refine_mod, "SPECTRAL_DISTORTION_LIMIT", np.inf)
    m = softmaps.soft_map(part, whole, partial="source")
    meta = m.metadata["refine"]
    assert [r["round"] for r in meta["rounds"]] == list(range(AUTO_PARTIAL_REFINE + 1))
    assert [r["method"] for r in meta["rounds"][1:]] == schedule and not meta["skipped"]
    for rec in meta["rounds"][2:]:
        assert rec["distortion"] >= 0 and rec["beta"] >= refine_mod.SPECTRAL_BETA
    # the refined map is still the joint map of a partial source
    np.testing.assert_allclose(m.A.sum(1), part.patches.areas / part.patches.areas.sum(),
                               rtol=1e-9)
    assert m.A.min() >= 0 and m.A.sum() == pytest.approx(1.0)
    one = softmaps.soft_map(part, whole, partial="source", refine=1, refine_method="spectral")
    assert [r["method"] for r in one.metadata["refine"]["rounds"][1:]] == ["consistency"]
    unrefined = softmaps.soft_map(part, whole, partial="source", refine=0)
    assert not np.allclose(m.A, unrefined.A) and not np.allclose(m.A, one.A)
    assert m.metadata["partial"]["area"] == pytest.approx(true, rel=1e-9)
    # phi and E_phi are the partial program's descriptor term, refined or not
    for mp in (m, one, unrefined):
        assert mp.E_phi == pytest.approx(float((mp.phi * mp.A).sum()), rel=1e-9)
    np.testing.assert_array_equal(m.phi, unrefined.phi)
    # the consistency method keeps every round a consistency round
    mc = softmaps.soft_map(part, whole, partial="source", refine_method="consistency")
    assert [r["method"] for r in mc.metadata["refine"]["rounds"][1:]] == ["consistency"]
    # the same with the roles exchanged: the columns keep the partial target's areas
    mt = softmaps.soft_map(whole, part, partial="target", refine=2)
    assert [r["method"] for r in mt.metadata["refine"]["rounds"][1:]] == [
        "consistency", "spectral"]
    np.testing.assert_allclose(mt.A.sum(0), part.patches.areas / part.patches.areas.sum(),
                               rtol=1e-9)
    assert mt.A.min() >= 0


def test_partial_spectral_cost_from_its_definition(cut_shapes):
    part, whole, _, _ = cut_shapes
    rng = np.random.default_rng(0)
    f = rng.integers(0, whole.mesh.n_vertices, part.mesh.n_vertices)
    G = refine_mod.partial_spectral_cost(f, part, whole, "source", None, 0.01)
    # H_ij: mass-weighted mean over partial patch i of the whole side's distance from centre
    # j to the images, minus the row's least entry, to the power p
    lab, m = part.patches.labels, part.spectrum.mass
    H = np.array([[np.sum(m[lab == i] * whole.center_distances[j, f[lab == i]])
                   / np.sum(m[lab == i]) for j in range(whole.patches.n_patches)]
                  for i in range(part.patches.n_patches)])
    H -= H.min(axis=1, keepdims=True)
    np.testing.assert_allclose(G, H ** refine_mod.SPECTRAL_POWER, rtol=1e-10, atol=1e-12)
    # the roles exchanged give the transpose; the identity as symmetry changes nothing
    np.testing.assert_allclose(refine_mod.partial_spectral_cost(f, whole, part, "target",
                                                                None, 0.01), G.T)
    ident = np.arange(whole.mesh.n_vertices)
    np.testing.assert_allclose(refine_mod.partial_spectral_cost(f, part, whole, "source",
                                                                ident, 0.01), G, atol=1e-12)


def test_partial_point_map_distortion_of_an_isometry_is_zero(cut_shapes):
    _, whole, _, _ = cut_shapes
    n, N = whole.mesh.n_vertices, whole.patches.n_patches
    ident = np.arange(n)
    w = np.full(N, 1.0 / N)
    # zero up to the heat method's asymmetry d(c_i, c'_j) != d(c'_j, c_i)
    d0 = refine_mod.partial_point_map_distortion(whole, whole, ident, ident, 1.0, w, w)
    assert 0 <= d0 < 0.03
    # scaled distances on the partial side are compared at its true size
    assert refine_mod.partial_point_map_distortion(whole, whole, ident, ident, 0.25, w, w) \
        == pytest.approx(1.0, abs=0.06)
    shuffled = np.random.default_rng(1).permutation(n)
    assert refine_mod.partial_point_map_distortion(whole, whole, shuffled, shuffled, 1.0, w,
                                                   w) > 10 * d0
    # a whole centre without mass does not count
    w0 = w.copy()
    w0[0] = 0.0
    g = ident.copy()
    g[whole.patches.centers[0]] = shuffled[whole.patches.centers[0]]
    d_all = refine_mod.partial_point_map_distortion(whole, whole, ident, g, 1.0, w, w)
    d_masked = refine_mod.partial_point_map_distortion(whole, whole, ident, g, 1.0, w, w0)
    assert d_all > d0 and d_masked == pytest.approx(
        refine_mod.partial_point_map_distortion(whole, whole, ident, ident, 1.0, w, w0),
        rel=1e-12)
