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
