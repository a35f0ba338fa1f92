import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from softmaps import ParameterError, compute_patches, preprocess
from softmaps.mesh import make_mesh, mesh_edges
from softmaps.patches import (PAIR_GAP, GeodesicSolver, farthest_point_sampling,
                               mirror_symmetry)


@pytest.fixture(scope="module")
def mesh(pair):
    return pair[1]


def test_fps_covers_the_surface(mesh):
    solver = GeodesicSolver(mesh)
    centers, dists = farthest_point_sampling(solver, 40, seed=0)
    covering = dists.min(axis=0).max()
    cd = dists[:, centers]
    separation = (cd + np.eye(40) * 1e9).min()
    packing = separation / 2
    # Farthest-point property: every point is within the separation of some sample.
    assert packing <= covering <= 2.0 * packing * 1.1


def test_cells_partition_and_are_connected(mesh):
    p = compute_patches(mesh, 30, seed=2)
    assert p.labels.shape == (mesh.n_vertices,)
    assert set(np.unique(p.labels)) == set(range(30))
    np.testing.assert_array_equal(p.labels[p.centers], np.arange(30))
    assert p.areas.sum() == pytest.approx(1.0)
    e = mesh_edges(mesh.F)
    for k in range(30):
        inside = np.flatnonzero(p.labels == k)
        sub = e[(p.labels[e[:, 0]] == k) & (p.labels[e[:, 1]] == k)]
        idx = np.searchsorted(inside, sub)
        g = sp.coo_matrix((np.ones(len(sub)), (idx[:, 0], idx[:, 1])), shape=(len(inside),) * 2)
        assert connected_components(g, directed=False)[0] == 1, f"cell {k} is not connected"


def test_patch_graph_connected_and_lengths_positive(mesh):
    p = compute_patches(mesh, 30, seed=2)
    assert (p.edges[:, 0] < p.edges[:, 1]).all()
    g = sp.coo_matrix((np.ones(p.n_edges), (p.edges[:, 0], p.edges[:, 1])), shape=(30, 30))
    assert connected_components(g, directed=False)[0] == 1
    assert (p.lengths > 0).all()
    # Adjacent centres are closer than the whole surface is wide.
    assert p.lengths.max() < 1.0


def test_patch_edges_are_the_touching_cells(mesh):
    solver = GeodesicSolver(mesh)
    samples = farthest_point_sampling(solver, 25, seed=4, symmetry=mirror_symmetry(mesh))
    p = compute_patches(mesh, 25, seed=4, solver=solver)
    np.testing.assert_array_equal(p.centers, samples.centers)
    e = mesh_edges(mesh.F)
    touching = {tuple(sorted(pair)) for pair in p.labels[e].tolist() if pair[0] != pair[1]}
    assert [tuple(x) for x in p.edges.tolist()] == sorted(touching)
    cd = samples.dists[:, samples.centers]
    np.testing.assert_allclose(p.lengths, 0.5 * (cd + cd.T)[p.edges[:, 0], p.edges[:, 1]])


def test_seeded_and_deterministic(mesh):
    a = compute_patches(mesh, 20, seed=5)
    b = compute_patches(mesh, 20, seed=5)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.centers, b.centers)
    # the seed picks the first sample (on the exactly symmetric figure the first mirror pair,
    # often the same one: the farthest points from most vertices are a hand and its twin)
    V = mesh.V * np.where(mesh.V[:, [0]] > 0, [1.03, 1.0, 1.0], 1.0)
    stretched = make_mesh(V, mesh.F)
    c, d = (compute_patches(stretched, 20, seed=k) for k in (5, 6))
    assert not np.array_equal(c.centers, d.centers)


def test_patch_count_checked(mesh):
    with pytest.raises(ParameterError, match=">= 2"):
        compute_patches(mesh, 1)
    with pytest.raises(ParameterError, match="integer"):
        compute_patches(mesh, 10.5)
    with pytest.raises(ParameterError, match="seed"):
        compute_patches(mesh, 10, seed=-1)
    with pytest.raises(ParameterError, match="exceeds the vertex count"):
        preprocess(mesh, mesh.n_vertices + 1)


def test_mirror_symmetry_is_exact_or_none(mesh):
    s = mirror_symmetry(mesh)
    # the figure is mirror-symmetric in x: s is an involution onto the reflected positions
    assert s is not None and np.array_equal(s[s], np.arange(mesh.n_vertices))
    np.testing.assert_allclose(mesh.V[s], mesh.V * [-1.0, 1.0, 1.0], atol=1e-6)
    assert np.all(s != np.arange(mesh.n_vertices))
    # a rigid motion keeps it; moving one vertex by 1e-4 of the size does not
    R = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0]
    moved = make_mesh(mesh.V @ R.T + 3.0, mesh.F)
    np.testing.assert_array_equal(mirror_symmetry(moved), s)
    V = mesh.V.copy()
    V[7] += 1e-4
    assert mirror_symmetry(make_mesh(V, mesh.F)) is None


def test_symmetric_surfaces_get_mirror_pairs_of_samples(mesh):
    s = mirror_symmetry(mesh)
    solver = GeodesicSolver(mesh)
    n = 30
    centers, dists = farthest_point_sampling(solver, n, seed=0, symmetry=s)
    # consecutive mirror pairs, the lower id first, none near the plane, all distinct
    np.testing.assert_array_equal(centers[1::2], s[centers[0::2]])
    assert np.all(centers[0::2] < centers[1::2])
    assert len(set(centers.tolist())) == n
    gap = PAIR_GAP * np.sqrt(mesh.vertex_areas().sum() / n)
    assert np.all(np.linalg.norm(mesh.V[centers] - mesh.V[s[centers]], axis=1) >= gap)
    # the distances are the centres' own, and the covering stays near the plain samples'
    np.testing.assert_allclose(dists[3], solver.distance(int(centers[3])))
    plain = farthest_point_sampling(solver, n, seed=0)
    assert dists.min(axis=0).max() <= 1.5 * plain.dists.min(axis=0).max()
    # compute_patches and preprocess use them; their cells are mirror images (up to ties)
    p = compute_patches(mesh, n, seed=0, solver=solver)
    np.testing.assert_array_equal(p.centers, centers)
    twin = np.empty(n, dtype=np.int64)
    twin[0::2], twin[1::2] = np.arange(1, n, 2), np.arange(0, n, 2)
    assert np.mean(p.labels[s] == twin[p.labels]) > 0.98
    # an odd count ends with a single sample
    odd = farthest_point_sampling(solver, 7, seed=0, symmetry=s).centers
    np.testing.assert_array_equal(odd[1:6:2], s[odd[0:6:2]])
    assert odd[6] not in odd[:6] and s[odd[6]] not in odd[:6]


def test_symmetric_sampling_falls_back_when_too_few_vertices_are_off_the_plane():
    # a flat 21 x 11 grid, mirror-symmetric in y with its middle row on the plane (its own
    # plane, the identity, does not count)
    x, y = np.meshgrid(np.linspace(-1, 1, 21), np.linspace(-0.5, 0.5, 11))
    V = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    q = np.arange(21 * 11).reshape(11, 21)[:-1, :-1].ravel()
    F = np.concatenate([np.stack([q, q + 1, q + 22], 1), np.stack([q, q + 22, q + 21], 1)])
    mesh = make_mesh(V, F)
    s = mirror_symmetry(mesh)
    assert s is not None and (s == np.arange(mesh.n_vertices)).sum() == 21
    np.testing.assert_allclose(mesh.V[s][:, 1], -mesh.V[:, 1], atol=1e-9)
    solver = GeodesicSolver(mesh)
    # a few samples: mirror pairs, none on the middle row
    few = farthest_point_sampling(solver, 10, seed=0, symmetry=s).centers
    np.testing.assert_array_equal(few[1::2], s[few[0::2]])
    # every vertex a sample: the middle row must be sampled too, so the samples are plain
    n = mesh.n_vertices
    np.testing.assert_array_equal(farthest_point_sampling(solver, n, seed=1, symmetry=s).centers,
                                  farthest_point_sampling(solver, n, seed=1).centers)


def test_the_height_test_only_skips_reflections_the_search_would_reject(mesh, monkeypatch):
    import softmaps.patches as patches

    rng = np.random.default_rng(1)
    near = mesh.V.copy()   # still symmetric within the tolerance
    near[rng.integers(len(near), size=5)] += 3e-7 * np.ptp(mesh.V, axis=0).max()
    cases = [mesh, make_mesh(near, mesh.F), make_mesh(mesh.V * [1.0, 1.44, 0.64], mesh.F),
             make_mesh(mesh.V + rng.normal(scale=1e-3, size=mesh.V.shape), mesh.F)]
    with_test = [mirror_symmetry(m) for m in cases]
    assert with_test[0] is not None and with_test[1] is not None and with_test[3] is None
    assert not patches._heights_can_mirror(cases[3].V[:, 0] - cases[3].V[:, 0].mean(), 1e-6)
    monkeypatch.setattr(patches, "_heights_can_mirror", lambda height, bound: True)
    for a, b in zip(with_test, (mirror_symmetry(m) for m in cases)):
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a, b)
