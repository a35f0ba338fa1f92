import numpy as np
import pytest

import softmaps
from softmaps import ParameterError, SolverError, make_mesh, soft_map
from softmaps.descriptors import patch_distance_matrix, wks
from conftest import mirror_map as _mirror_map, symmetric_patches as _symmetric_patches
from softmaps.program import Energies, Program, make_graph
from softmaps.solvers import solve


def _is_uniform(A, tol=1e-6):
    return np.abs(A * A.size - 1).max() < tol


def _check_probability(A):
    assert (A >= 0).all()
    assert A.sum() == pytest.approx(1.0, abs=1e-9)


def _lambda_star(prog, A):
    """lambda* of Appendix A read off a map: ``-<Phi - mean Phi, P> / E_cont(P)``."""
    P = A / A.sum()
    phit = prog.phi - prog.phi.mean()
    return float(-(phit * P).sum() / prog.energies(P).E_cont)


def test_auto_lambda_is_the_phase_transition(program10):
    auto = solve(program10, None, solver="highs")
    P = auto.A / auto.A.sum()
    _check_probability(P)
    assert auto.A.min() == 0.0  # sharpest member of the ray of optima
    # The optimum is attained by the returned A, whose largest exact GEMD is the budget 1.
    phit = program10.phi - program10.phi.mean()
    assert auto.objective < 0
    assert float((phit * auto.A).sum()) == pytest.approx(auto.objective, rel=1e-6)
    assert program10.energies(auto.A).E_cont == pytest.approx(1.0, rel=1e-6)
    # beta = 0: lambda*, read from the exact GEMD of the map, is minus the LP optimum.
    lam_star = _lambda_star(program10, auto.A)
    assert lam_star == pytest.approx(-auto.objective, rel=1e-6)
    below = solve(program10, 0.9 * lam_star, solver="highs")
    above = solve(program10, 1.1 * lam_star, solver="highs")
    _check_probability(below.A)
    _check_probability(above.A)
    assert not _is_uniform(below.A, 1e-2)
    assert _is_uniform(above.A)


def test_lambda_star_agrees_with_bisection(program10):
    lam_star = -solve(program10, None, solver="highs").objective
    lo, hi = 0.0, 2.0 * lam_star
    assert _is_uniform(solve(program10, hi, solver="highs").A)
    while hi - lo > 1e-5 * lam_star:
        mid = 0.5 * (lo + hi)
        if _is_uniform(solve(program10, mid, solver="highs").A):
            hi = mid
        else:
            lo = mid
    assert 0.5 * (lo + hi) == pytest.approx(lam_star, rel=1e-4)


def test_beta_removes_the_offset(shapes10):
    prog = softmaps.build_program(*shapes10, beta=1e-3)
    res = solve(prog, None, solver="highs")
    # beta > 0 picks the member of the optimal ray with the smallest norm: min(A) = 0.
    assert res.A.min() <= 1e-6 * res.A.max()
    _check_probability(res.A / res.A.sum())
    lam = _lambda_star(prog, res.A)
    lp = solve(softmaps.build_program(*shapes10, beta=0.0), None, solver="highs")
    assert lam == pytest.approx(-lp.objective, rel=0.05)  # a tie-breaker, not a new problem


def test_map_to_mirror_image_is_symmetric(pair):
    src = pair[0]
    mirror = make_mesh(src.V * [-1.0, 1.0, 1.0], src.F[:, ::-1])
    patches, perm, sigma = _symmetric_patches(src, 6)
    N = len(perm)
    assert (perm[patches.labels] == patches.labels[sigma]).mean() > 0.97
    w1 = wks(softmaps.spectral.spectrum(src.V, src.F, 60))
    w2 = wks(softmaps.spectral.spectrum(mirror.V, mirror.F, 60))
    phi = patch_distance_matrix(w1, patches.labels, w2, patches.labels)
    # Exact symmetry of the data (the triangulation itself is not mirror-symmetric).
    phi = 0.5 * (phi + phi[perm][:, perm])
    e = {tuple(sorted(p)) for p in patches.edges.tolist()}
    e |= {tuple(sorted((perm[i], perm[k]))) for i, k in e}
    edges = np.array(sorted(e))
    cd = {tuple(p): l for p, l in zip(patches.edges.tolist(), patches.lengths)}
    lengths = np.array([cd.get((i, k), cd.get(tuple(sorted((perm[i], perm[k]))), np.nan))
                        for i, k in edges])
    g = make_graph(N, edges, lengths)
    prog = Program(phi, g, g, beta=1e-3)
    A = solve(prog, None, solver="highs").A
    P = A / A.sum()
    _check_probability(P)
    assert not _is_uniform(P, 1e-2)
    np.testing.assert_allclose(P[perm][:, perm], P, atol=1e-5 * P.max())


def test_self_map_concentrates_on_diagonal_or_twin(pair):
    m = pair[0]
    s = softmaps.preprocess(m, 16, seed=3)
    sm = soft_map(s, s, beta=1e-3)
    _check_probability(sm.A)
    sigma = _mirror_map(m.V)
    twin = s.patches.labels[sigma[s.patches.centers]]
    N = 16
    near = np.zeros((N, N), dtype=bool)
    near[np.arange(N), np.arange(N)] = True
    near[np.arange(N), twin] = True
    # Mass on the diagonal and on each patch's mirror twin, against the uniform share.
    share = sm.A[near].sum()
    assert share > 5 * near.sum() / N**2
    # Most rows peak on the patch itself or its twin.
    hits = near[np.arange(N), np.argmax(sm.A, axis=1)]
    assert hits.mean() >= 0.75


def test_parameters_and_failures_are_reported(shapes10, program10):
    s, t = shapes10
    for kw, msg in [(dict(lam=-1.0), "lambda"), (dict(beta=-1e-3), "beta"),
                    (dict(garbage_factor=0.5), "garbage"), (dict(solver="cplex"), "unknown solver")]:
        with pytest.raises(ParameterError, match=msg):
            soft_map(s, t, **kw)
    with pytest.raises(SolverError, match="time limit"):
        solve(program10, None, time_limit=1e-6, solver="highs")
    with pytest.raises(ParameterError, match="NaN"):
        Program(np.full(program10.shape, np.nan), program10.source, program10.target)
    with pytest.raises(ParameterError, match="shape"):
        Program(program10.phi[:, :-1], program10.source, program10.target)
    with pytest.raises(ParameterError, match="beta"):
        Program(program10.phi, program10.source, program10.target, beta=np.inf)


def test_energies_are_named_and_match_the_definitions(program10):
    N1, N2 = program10.shape
    P = np.full((N1, N2), 1.0 / (N1 * N2))
    e = program10.energies(P)
    assert isinstance(e, Energies)
    assert e.E_phi == pytest.approx(program10.phi.mean())
    assert e.E_s == pytest.approx(1.0 / (N1 * N2))
    # The uniform map has identical rows and columns: no edge costs anything.
    assert e.E_cont == pytest.approx(0.0, abs=1e-12)
    assert e.row_gemd.shape == (program10.source.n_edges,)
    assert e.col_gemd.shape == (program10.target.n_edges,)
    with pytest.warns(DeprecationWarning, match="attribute"):
        assert e["E_phi"] == e.E_phi
    with pytest.raises(KeyError):
        e["E_other"]


def test_make_graph_rejects_bad_edges():
    with pytest.raises(ParameterError, match="itself"):
        make_graph(3, [[0, 1], [1, 1], [1, 2]], [1.0, 1.0, 1.0])
    with pytest.raises(ParameterError, match="out of range"):
        make_graph(3, [[0, 3]], [1.0])
    with pytest.raises(ParameterError, match="positive"):
        make_graph(3, [[0, 1], [1, 2]], [1.0, 0.0])
    with pytest.raises(ParameterError, match="no edges"):
        make_graph(3, np.zeros((0, 2)), [])
    with pytest.raises(ParameterError, match="garbage factor"):
        make_graph(3, [[0, 1], [1, 2]], [1.0, 2.0], garbage_factor=0.5)
    g = make_graph(3, [[0, 1], [1, 2]], [1.0, 2.0], garbage_factor=3.0)
    assert g.n_edges == 2 and g.garbage == pytest.approx(6.0)
