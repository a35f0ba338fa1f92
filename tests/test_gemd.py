import numpy as np
import pytest
from scipy.optimize import linprog

from softmaps.gemd import GEMD, continuity_energies, garbage_cost, incidence
from softmaps.errors import ParameterError


def random_graph(rng, n):
    # A random spanning tree plus extra edges: connected, with cycles.
    edges = {tuple(sorted((k, int(rng.integers(k))))) for k in range(1, n)}
    while len(edges) < 2 * n:
        i, j = rng.choice(n, 2, replace=False)
        edges.add((min(i, j), max(i, j)))
    edges = np.array(sorted(edges))
    return edges, rng.uniform(0.5, 2.0, len(edges))


def transshipment_lp(c, c2, edges, lengths, d):
    """Independent oracle: min sum l |x| + d sum |h| s.t. B x + h = c - c2, as a dense LP."""
    n = len(c)
    B = incidence(n, edges).T.toarray()
    # variables x+, x-, h+, h- >= 0
    A_eq = np.hstack([B, -B, np.eye(n), -np.eye(n)])
    cost = np.concatenate([lengths, lengths, np.full(2 * n, d)])
    res = linprog(cost, A_eq=A_eq, b_eq=c - c2, bounds=(0, None), method="highs")
    assert res.status == 0
    return res.fun


@pytest.mark.parametrize("seed", range(6))
def test_gemd_equals_transshipment_lp(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 25))
    edges, lengths = random_graph(rng, n)
    d = garbage_cost(lengths, float(rng.choice([1.0, 3.0, 10.0])))
    g = GEMD(n, edges, lengths, d)
    for _ in range(5):
        c = rng.random(n) * (rng.random(n) < 0.7)
        c2 = rng.random(n) * rng.uniform(0.2, 3.0)
        assert g(c, c2) == pytest.approx(transshipment_lp(c, c2, edges, lengths, d), abs=1e-8, rel=1e-9)


def test_gemd_is_a_metric_on_samples():
    rng = np.random.default_rng(11)
    edges, lengths = random_graph(rng, 15)
    g = GEMD(15, edges, lengths, garbage_cost(lengths))
    X = rng.random((8, 15)) * rng.uniform(0.1, 2.0, (8, 1))
    for a in X:
        assert g(a, a) == pytest.approx(0.0, abs=1e-12)
        for b in X:
            assert g(a, b) == pytest.approx(g(b, a), abs=1e-10)
            if not np.allclose(a, b):
                assert g(a, b) > 0
            for c in X:
                assert g(a, c) <= g(a, b) + g(b, c) + 1e-10


def test_gemd_garbage_handles_unequal_mass():
    edges = np.array([[0, 1], [1, 2]])
    g = GEMD(3, edges, np.array([1.0, 1.0]), 5.0)
    # Moving one unit over one edge costs 1; disposing of one unit costs the garbage cost.
    assert g(np.array([1.0, 0, 0]), np.array([0, 1.0, 0])) == pytest.approx(1.0)
    assert g(np.array([1.0, 0, 0]), np.zeros(3)) == pytest.approx(5.0)
    with pytest.raises(ParameterError):
        g(np.array([-1.0, 0, 0]), np.zeros(3))
    with pytest.raises(ParameterError):
        garbage_cost(np.array([1.0]), 0.5)


def test_continuity_energies_of_the_identity_on_a_path():
    n = 5
    edges = np.array([[k, k + 1] for k in range(n - 1)])
    lengths = np.array([1.0, 2.0, 0.5, 1.5])
    d = garbage_cost(lengths)
    A = np.eye(n) / n
    res = continuity_energies(A, (edges, lengths, d), (edges, lengths, d))
    # Rows i and k of the identity map are point masses 1/n on adjacent nodes: one edge apart.
    np.testing.assert_allclose(res.row_gemd, lengths / n, rtol=1e-12)
    np.testing.assert_allclose(res.col_gemd, lengths / n, rtol=1e-12)
    rows, cols = res
    assert rows is res.row_gemd and cols is res.col_gemd


def test_gemd_caps_the_ground_distance():
    edges = np.array([[0, 1], [1, 2]])
    g = GEMD(3, edges, np.array([1.0, 1.0]), 0.75)
    # Two edges cost 2 > 2 d = 1.5: dispose at node 0 and create at node 2 instead.
    assert g(np.array([1.0, 0, 0]), np.array([0, 0, 1.0])) == pytest.approx(1.5)
    with pytest.raises(ParameterError, match="garbage cost must be > 0"):
        GEMD(3, edges, np.array([1.0, 1.0]), 0.0)


def bipartite_emd(c, c2, ground, leave):
    """Independent oracle: the bipartite form with a garbage bin, by POT's network simplex."""
    import ot

    n = len(c)
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n], M[n, :n] = ground, leave, leave
    return float(ot.emd2(np.append(c, c2.sum()), np.append(c2, c.sum()), M))


@pytest.mark.parametrize("seed", range(4))
def test_gemd_equals_the_bipartite_form(seed):
    from softmaps.gemd import ground_distance, node_ground_distance

    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(20, 60))
    edges, lengths = random_graph(rng, n)
    d = garbage_cost(lengths)
    per_node = rng.uniform(0.5, 2.0, n) * d
    g, gn = GEMD(n, edges, lengths, d), GEMD(n, edges, lengths, per_node)
    ground = ground_distance(n, edges, lengths, d)
    ground_n, leave_n = node_ground_distance(n, edges, lengths, per_node)
    for _ in range(6):
        # tiny masses (a map's entries are about 1 / (N1 N2)) and unequal totals
        c = rng.random(n) * (rng.random(n) < 0.6) * 1e-4
        c2 = rng.random(n) * rng.uniform(0.3, 2.0) * 1e-4
        assert g(c, c2) == pytest.approx(bipartite_emd(c, c2, ground, d), rel=1e-9)
        assert gn(c, c2) == pytest.approx(bipartite_emd(c, c2, ground_n, leave_n), rel=1e-9)


def test_gemd_rejects_non_finite_input_and_survives_pickling():
    import copy
    import pickle

    rng = np.random.default_rng(3)
    edges, lengths = random_graph(rng, 12)
    g = GEMD(12, edges, lengths, garbage_cost(lengths))
    c, c2 = rng.random(12), rng.random(12)
    value = g(c, c2)
    with pytest.raises(ParameterError, match="finite"):
        g(np.full(12, np.nan), c2)
    with pytest.raises(ParameterError, match="length"):
        GEMD(12, edges, -lengths, 1.0)
    for other in (pickle.loads(pickle.dumps(g)), copy.deepcopy(g)):
        assert other(c, c2) == pytest.approx(value, rel=1e-12)
    assert g(c, c) == 0.0


def test_edge_gemds_with_bounds_find_the_exact_largest():
    from softmaps.gemd import EdgeGEMDs

    rng = np.random.default_rng(8)
    n1, n2 = 18, 22
    (e1, l1), (e2, l2) = random_graph(rng, n1), random_graph(rng, n2)
    src, tgt = (e1, l1, garbage_cost(l1)), (e2, l2, garbage_cost(l2))
    A = rng.random((n1, n2)) ** 4
    full = continuity_energies(A, src, tgt)
    largest = max(full.row_gemd.max(), full.col_gemd.max())
    # valid but loose upper bounds: the exact values inflated by up to 30 %
    b1 = full.row_gemd * rng.uniform(1.0, 1.3, len(e1))
    b2 = full.col_gemd * rng.uniform(1.0, 1.3, len(e2))
    edges = EdgeGEMDs(n1, n2, src, tgt)
    rows, cols = edges(A, (b1, b2))
    both = np.concatenate([rows, cols])
    assert np.nanmax(both) == pytest.approx(largest, rel=1e-12)
    done = ~np.isnan(both)
    assert 0 < done.sum() < len(both) == edges.evaluated + (~done).sum()
    np.testing.assert_allclose(both[done], np.concatenate([full.row_gemd, full.col_gemd])[done],
                               rtol=1e-12)
    # every skipped edge's bound is below the largest
    assert np.all(np.concatenate([b1, b2])[~done] <= largest)
    with pytest.raises(ParameterError, match="bounds"):
        edges(A, (b1[:-1], b2))


def test_gemd_from_several_threads_at_once():
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(21)
    edges, lengths = random_graph(rng, 30)
    g = GEMD(30, edges, lengths, garbage_cost(lengths))
    pairs = [(rng.random(30), rng.random(30)) for _ in range(40)]
    serial = [GEMD(30, edges, lengths, garbage_cost(lengths))(a, b) for a, b in pairs]
    with ThreadPoolExecutor(4) as pool:
        # keys shared between threads: a kept basis is a start only
        got = list(pool.map(lambda k: g(*pairs[k], key=k % 3), range(len(pairs))))
    np.testing.assert_allclose(got, serial, rtol=1e-9)


def test_a_map_imports_no_optimal_transport_library():
    """The exact GEMDs are HiGHS LPs: a map never imports POT (nor scikit-learn through it)."""
    import subprocess
    import sys

    code = ("import sys, softmaps; "
            "m = softmaps.soft_map(*softmaps.example_pair(0.08), n_patches=12, n_eigs=20, "
            "refine=0); "
            "print(sorted({k.split('.')[0] for k in sys.modules} & {'ot', 'sklearn'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"
