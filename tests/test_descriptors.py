import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import softmaps
from softmaps import make_mesh
from softmaps.descriptors import (energy_distance_matrix, hks, patch_distance_matrix,
                                  patch_self_distances, wks)
from softmaps.errors import ParameterError
from softmaps.patches import compute_patches
from softmaps.spectral import spectrum


def test_wks_invariant_to_rigid_motion_and_scale(pair):
    m = pair[0]
    R = Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix()
    moved = make_mesh(7.5 * m.V @ R.T + [1.0, -2.0, 3.0], m.F)
    w1 = wks(spectrum(m.V, m.F, 50))
    w2 = wks(spectrum(moved.V, moved.F, 50))
    np.testing.assert_allclose(w2, w1, rtol=1e-6, atol=1e-9 * np.abs(w1).max())
    h1 = hks(spectrum(m.V, m.F, 50))
    h2 = hks(spectrum(moved.V, moved.F, 50))
    np.testing.assert_allclose(h2, h1, rtol=1e-6, atol=1e-9 * np.abs(h1).max())


@pytest.mark.slow
def test_wks_stable_under_remeshing():
    coarse = softmaps.example_shape("a", resolution=0.045)
    fine = softmaps.example_shape("a", resolution=0.03)
    wc = wks(spectrum(coarse.V, coarse.F, 60))
    wf = wks(spectrum(fine.V, fine.F, 60))
    _, nn = cKDTree(fine.V).query(coarse.V)
    rel = np.abs(wc - wf[nn]).sum(axis=1) / np.abs(wc).sum(axis=1)
    assert np.median(rel) < 0.1
    # The same comparison against another pose's descriptor at the same positions is far worse.
    other = softmaps.example_shape("b", resolution=0.03)
    wo = wks(spectrum(other.V, other.F, 60))
    _, nn2 = cKDTree(other.V).query(coarse.V)
    rel_other = np.abs(wc - wo[nn2]).sum(axis=1) / np.abs(wc).sum(axis=1)
    assert np.median(rel_other) > 2 * np.median(rel)


def test_phi_is_exact_mean_l1():
    rng = np.random.default_rng(3)
    d1 = rng.normal(size=(60, 5))
    d2 = rng.normal(size=(45, 5))
    d2[:5] = d1[:5]  # ties across the two sets
    l1 = rng.integers(0, 4, 60)
    l2 = rng.integers(0, 3, 45)
    l1[:4] = np.arange(4)
    l2[:3] = np.arange(3)
    P = patch_distance_matrix(d1, l1, d2, l2)
    for i in range(4):
        for j in range(3):
            a, b = d1[l1 == i], d2[l2 == j]
            brute = np.abs(a[:, None, :] - b[None, :, :]).sum(-1).mean()
            assert P[i, j] == pytest.approx(brute, rel=1e-12)


def _asymmetric(m):
    # Stretch the right half so that no patch has a mirror twin with the same descriptor.
    V = m.V.copy()
    V[:, 0] = np.where(V[:, 0] > 0, V[:, 0] * 1.25, V[:, 0])
    V[:, 2] += 0.15 * np.maximum(V[:, 0], 0) ** 2
    return make_mesh(V, m.F)


def test_phi_diagonal_for_rigid_copy(pair):
    m = _asymmetric(pair[1])
    R = Rotation.from_euler("z", 1.0).as_matrix()
    moved = make_mesh(m.V @ R.T + 2.0, m.F)
    p = compute_patches(m, 40, seed=1)
    w1 = wks(spectrum(m.V, m.F, 60))
    w2 = wks(spectrum(moved.V, moved.F, 60))
    P = patch_distance_matrix(w1, p.labels, w2, p.labels)
    s1 = patch_self_distances(w1, p.labels)
    s2 = patch_self_distances(w2, p.labels)
    # The paper's mean difference keeps each patch's own spread on the diagonal ...
    np.testing.assert_allclose(np.diag(P), s1, rtol=1e-6)
    # ... and dominates the mean of the two self terms (energy distance >= 0) ...
    assert (P - 0.5 * (s1[:, None] + s2[None, :]) >= -1e-9 * P.max()).all()
    # ... so the energy distance, which removes the spread, finds every copy.
    E = energy_distance_matrix(P, s1, s2)
    assert (np.argmin(E, axis=1) == np.arange(40)).mean() >= 0.95
    # The raw mean difference finds most (not all: a low-spread neighbour can be nearer).
    assert (np.argmin(P, axis=1) == np.arange(40)).mean() >= 0.6


def test_descriptor_parameters_checked(pair):
    spec = spectrum(pair[0].V, pair[0].F, 20)
    for call, name in ((lambda: wks(spec, 1), "n_descriptor"),
                       (lambda: wks(spec, 2.5), "n_descriptor"),
                       (lambda: wks(spec, variance=0), "variance"),
                       (lambda: hks(spec, True), "n_descriptor")):
        with pytest.raises(ParameterError, match=name):
            call()


def test_deprecated_descriptor_keywords(pair, shapes10):
    from softmaps.preprocess import descriptor_distances

    spec = spectrum(pair[0].V, pair[0].F, 20)
    with pytest.warns(DeprecationWarning, match=r"wks\(n_energies=\.\.\.\) is deprecated"):
        old = wks(spec, n_energies=7)
    np.testing.assert_array_equal(old, wks(spec, n_descriptor=7))
    assert old.shape == (pair[0].n_vertices, 7)
    with pytest.warns(DeprecationWarning, match="n_times"):
        np.testing.assert_array_equal(hks(spec, n_times=5), hks(spec, 5))
    with pytest.raises(ParameterError, match="not both"), pytest.warns(DeprecationWarning):
        wks(spec, 8, n_energies=7)
    s, t = shapes10
    with pytest.warns(DeprecationWarning, match="phi_mode"):
        e = descriptor_distances(s, t, mode="energy")
    np.testing.assert_array_equal(e, descriptor_distances(s, t, phi_mode="energy"))
    assert not np.array_equal(e, descriptor_distances(s, t))
    with pytest.raises(ParameterError, match="unknown phi_mode"):
        descriptor_distances(s, t, "max")


# --- geodesic-distance distributions -------------------------------------------------------

from conftest import mirror_map, symmetric_patches  # noqa: E402

from softmaps.descriptors_geodesic import (combine_distances, distance_quantiles,  # noqa: E402
                                           quantile_distance_matrix)
from softmaps.patches import GeodesicSolver  # noqa: E402
from softmaps.preprocess import Shape, descriptor_distances  # noqa: E402


def test_distance_quantiles_are_the_weighted_inverse_cdf():
    rng = np.random.default_rng(5)
    D = rng.uniform(0, 2, size=(3, 50))
    a = rng.uniform(0.5, 1.5, 50)
    Q = distance_quantiles(D, 4 * a, n_quantiles=16)  # the areas' total does not matter
    u = (np.arange(16) + 0.5) / 16
    for i in range(3):
        o = np.argsort(D[i])
        F = np.cumsum(a[o]) / a.sum()
        brute = [D[i, o][np.argmax(F >= level)] for level in u]
        np.testing.assert_array_equal(Q[i], brute)
    assert (np.diff(Q, axis=1) >= 0).all()
    # Two point masses: W1 between them is the distance between the points.
    q1 = distance_quantiles(np.full((1, 4), 0.25), np.ones(4))
    q2 = distance_quantiles(np.full((2, 4), 1.0), np.ones(4))
    np.testing.assert_allclose(quantile_distance_matrix(q1, q2), [[0.75, 0.75]], rtol=1e-15)


def test_geodesic_phi_invariant_to_rigid_motion_and_scale(pair):
    m = pair[0]
    R = Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix()
    moved = make_mesh(7.5 * m.V @ R.T + [1.0, -2.0, 3.0], m.F)
    s1 = softmaps.preprocess(m, 12, n_eigs=20)
    s2 = softmaps.preprocess(moved, 12, n_eigs=20)
    np.testing.assert_array_equal(s2.patches.centers, s1.patches.centers)  # the same patches
    np.testing.assert_allclose(s2.distance_quantiles, s1.distance_quantiles, rtol=1e-6)
    G11 = descriptor_distances(s1, s1, "geodesic")
    G12 = descriptor_distances(s1, s2, "geodesic")
    np.testing.assert_allclose(G12, G11, rtol=1e-6, atol=1e-6 * G11.max())
    # Each patch is nearest to itself, and not all patches look alike.
    assert (np.argmin(G12, axis=1) == np.arange(12)).all()
    assert np.median(G11[~np.eye(12, dtype=bool)]) > 0.05 * s1.distance_quantiles.mean()


def _mirror_rows(mesh, patches, sigma):
    solver = GeodesicSolver(mesh)
    rows = [solver.distance(c) for c in patches.centers[::2]]
    return np.stack([r for d in rows for r in (d, d[sigma])])


def test_mirror_patches_have_equal_distributions(pair):
    m = pair[0]
    patches, perm, sigma = symmetric_patches(m, 6)
    D = _mirror_rows(m, patches, sigma)
    # A left-right symmetric area measure: twin distributions are equal to rounding.
    a = m.vertex_areas()
    Q = distance_quantiles(D, 0.5 * (a + a[sigma]))
    np.testing.assert_allclose(Q[perm], Q, rtol=1e-12, atol=0)
    # With the mesh's own (not mirror-symmetric) triangulation, twins stay far nearer to each
    # other than to any other patch.
    Q = distance_quantiles(D, a)
    G = quantile_distance_matrix(Q, Q)
    twin = G[np.arange(12), perm]
    other = np.where(np.eye(12, dtype=bool) | (np.arange(12)[None, :] == perm[:, None]),
                     np.inf, G).min(axis=1)
    assert (twin < 0.1 * other).all()
    # The mirror image of the mesh is an isometric copy: its patch at the image of a source
    # patch's twin has the source patch's distribution.
    mirror = make_mesh(m.V * [-1.0, 1.0, 1.0], m.F[:, ::-1])
    sm = mirror_map(m.V)
    np.testing.assert_array_equal(sm, sigma)
    Qm = distance_quantiles(_mirror_rows(mirror, patches, sigma), mirror.vertex_areas())
    np.testing.assert_allclose(Qm, Q, rtol=1e-6, atol=1e-9)


def test_geodesic_options_checked(shapes10):
    s, t = shapes10
    for kw, name in ((dict(phi_mode="geodesics"), "phi_mode"),
                     (dict(phi_mode="mean+geodesic", geodesic_weight=-1.0), "geodesic_weight"),
                     (dict(phi_mode="geodesic", geodesic_weight="x"), "geodesic_weight")):
        with pytest.raises(ParameterError, match=name):
            descriptor_distances(s, t, **kw)
    D, a = s.center_distances, s.mesh.vertex_areas()
    for call, name in ((lambda: distance_quantiles(D, a, n_quantiles=1), "n_quantiles"),
                       (lambda: distance_quantiles(D, a[:-1]), "vertex_areas"),
                       (lambda: distance_quantiles(-D, a), "non-negative"),
                       (lambda: distance_quantiles(D, np.zeros_like(a)), "positive total"),
                       (lambda: quantile_distance_matrix(np.ones((2, 3)), np.ones((2, 4))),
                        "same M"),
                       (lambda: combine_distances(np.zeros((2, 2)), np.ones((2, 2)), 1.0), "zero")):
        with pytest.raises(ParameterError, match=name):
            call()
    # A compact shape (no centre distances, no quantiles) is refused with a reason.
    bare = Shape(mesh=s.mesh, spectrum=s.spectrum, descriptor=s.descriptor, patches=s.patches,
                 center_distances=np.zeros((s.patches.n_patches, 0)))
    with pytest.raises(ParameterError, match="no geodesic distances"):
        descriptor_distances(bare, t, "geodesic")
    # ... while one without stored quantiles gets them from its centre distances.
    derived = Shape(mesh=s.mesh, spectrum=s.spectrum, descriptor=s.descriptor,
                    patches=s.patches, center_distances=s.center_distances)
    np.testing.assert_array_equal(descriptor_distances(derived, t, "geodesic"),
                                  descriptor_distances(s, t, "geodesic"))


def test_combined_phi_is_the_weighted_sum_of_normalised_terms(shapes10):
    s, t = shapes10
    for base in ("mean", "energy"):
        phi = descriptor_distances(s, t, base)
        geo = descriptor_distances(s, t, "geodesic")
        for w in (0.0, 0.5, 2.0):
            got = descriptor_distances(s, t, f"{base}+geodesic", geodesic_weight=w)
            np.testing.assert_allclose(got, phi / phi.mean() + w * geo / geo.mean(), rtol=1e-12)


def test_soft_map_takes_the_geodesic_modes(shapes10):
    s, t = shapes10
    sm = softmaps.soft_map(s, t, phi_mode="mean+geodesic", refine=0)
    assert sm.metadata["params"]["phi_mode"] == "mean+geodesic"
    np.testing.assert_array_equal(sm.phi, descriptor_distances(s, t, "mean+geodesic"))
    assert sm.sharpness_ratio > 1.5
    with pytest.raises(ParameterError, match="phi_mode"):
        softmaps.soft_map(s, t, phi_mode="geodesic+mean")
