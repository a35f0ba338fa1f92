"""Functional maps from soft maps, ZoomOut, and the intrinsic self-symmetry (softmaps.fmap)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist

import softmaps
from softmaps.errors import ParameterError
from softmaps.fmap import (K_START, descriptor_fmaps, fmap_from_descriptors, fmap_from_soft_map,
                           nearest_rows, patch_integrals, self_symmetry,
                           symmetry_sign_candidates, symmetry_signs, zoomout)


@pytest.fixture(scope="module")
def figure():
    return softmaps.preprocess(softmaps.example_shape("a", 0.08), 30, n_eigs=30)


def test_nearest_rows_is_the_exhaustive_nearest_neighbour():
    rng = np.random.default_rng(3)
    ref, query = rng.normal(size=(300, 7)), rng.normal(size=(250, 7))
    want = cdist(query, ref).argmin(axis=1)
    np.testing.assert_array_equal(nearest_rows(query, ref, chunk=64), want)
    np.testing.assert_array_equal(nearest_rows(ref[::3], ref), np.arange(0, 300, 3))


def test_nearest_rows_decides_in_double_precision_what_single_cannot_tell():
    # far from the origin the single-precision screen ties almost every row: the candidates
    # are decided in double precision, as an exhaustive search would
    rng = np.random.default_rng(5)
    ref = 30.0 + rng.normal(scale=1e-2, size=(200, 5))
    query = 30.0 + rng.normal(scale=1e-2, size=(150, 5))
    want = cdist(query, ref).argmin(axis=1)
    np.testing.assert_array_equal(nearest_rows(query, ref, chunk=64), want)
    # exact ties (a repeated reference) go to the lowest index
    np.testing.assert_array_equal(nearest_rows(query, np.vstack([ref, ref])), want)
    assert nearest_rows(query[:0], ref).shape == (0,)


def test_patch_integrals_sum_to_the_integrals_over_the_surface(figure):
    sp = figure.spectrum
    I = patch_integrals(sp, figure.patches, 5)
    np.testing.assert_allclose(I.sum(axis=0), sp.mass @ sp.evecs[:, :5], atol=1e-12)
    # the constant eigenfunction integrates to area / sqrt(area) over the whole surface
    assert abs(I[:, 0].sum()) == pytest.approx(np.sqrt(sp.mass.sum()), rel=1e-6)


def test_identity_soft_map_gives_a_near_identity_functional_map(figure):
    a = figure.patches.areas
    C = fmap_from_soft_map(np.diag(a / a.sum()), (figure.spectrum, figure.patches),
                           (figure.spectrum, figure.patches), k=6)
    # patch means keep the smooth eigenfunctions: C is the Gram matrix of their projections
    # onto patch-wise constants, close to the identity at low frequency
    assert np.abs(C - np.eye(6)).max() < 0.1
    # the product of the patch areas sends every function to its mean: only the (nearly)
    # constant first eigenfunction survives
    U = np.outer(a, a) / a.sum() ** 2
    Cu = fmap_from_soft_map(U, (figure.spectrum, figure.patches),
                            (figure.spectrum, figure.patches), k=6)
    assert abs(abs(Cu[0, 0]) - 1.0) < 1e-3 and np.abs(Cu[1:, :]).max() < 1e-3


def test_zoomout_of_the_identity_is_the_identity(figure):
    z = zoomout(np.eye(10), figure.spectrum, figure.spectrum, k_end=30, step=5, samples=500)
    n = figure.mesh.n_vertices
    np.testing.assert_array_equal(z.backward, np.arange(n))
    np.testing.assert_allclose(z.C, np.eye(30), atol=1e-8)


@pytest.mark.parametrize("C, message", [(np.eye(3)[:2], "square"), (np.eye(40), "at most"),
                                        (np.full((4, 4), np.nan), "non-finite")])
def test_zoomout_refuses_bad_functional_maps(figure, C, message):
    with pytest.raises(ParameterError, match=message):
        zoomout(C, figure.spectrum, figure.spectrum)


def _sigma(shape):
    return self_symmetry(shape.spectrum, shape.descriptor, shape.patches.centers,
                         shape.center_distances)


def _mirror_signs(shape):
    """Signs of the eigenfunctions under the reflection x -> -x, read off the embedding."""
    V = shape.mesh.V
    ref = np.argmin(((V[:, None, :] * [-1.0, 1.0, 1.0] - V[None]) ** 2).sum(-1), axis=1)
    E = shape.spectrum.evecs[:, :K_START]
    return np.sign(np.einsum("ij,i,ij->j", E, shape.spectrum.mass, E[ref])), ref


def test_self_symmetry_of_the_figure_is_its_mirror(figure):
    """The figure is built left-right symmetric, so its intrinsic symmetry is the reflection
    x -> -x: checked against the embedding, which the spectral construction never sees."""
    s = symmetry_signs(figure.spectrum, figure.descriptor)
    assert s[0] == 1.0 and (s < 0).sum() >= 3 and (s > 0).sum() >= 3
    V = figure.mesh.V
    sigma = _sigma(figure)
    mirrored = V * [-1.0, 1.0, 1.0]
    err = np.linalg.norm(V[sigma] - mirrored, axis=1)
    moved = np.linalg.norm(V[sigma] - V, axis=1)
    limbs = np.abs(V[:, 0]) > 0.1
    # limb vertices land on their mirror images, far from where they started
    assert np.median(err[limbs]) < 0.05 * np.median(moved[limbs])
    assert np.quantile(err, 0.95) < 0.1 * np.median(moved[limbs])


def test_symmetry_sign_candidates_hold_the_mirror_signs(figure):
    true, _ = _mirror_signs(figure)
    cands = symmetry_sign_candidates(figure.spectrum, figure.descriptor)
    assert cands.shape[1] == K_START and set(np.unique(cands)) <= {-1.0, 1.0}
    np.testing.assert_array_equal(cands[-1], symmetry_signs(figure.spectrum, figure.descriptor))
    assert any(np.array_equal(c, true) for c in cands[:-1])
    with pytest.raises(ParameterError):
        symmetry_sign_candidates(figure.spectrum, figure.descriptor, k=1)
    with pytest.raises(ParameterError):
        symmetry_sign_candidates(figure.spectrum, figure.descriptor, samples=0)


def test_self_symmetry_is_never_the_identity(figure, monkeypatch):
    """The identity fixes every centre and so has almost no defect as an involution: no
    candidate may be it, not even when the projection test finds every eigenfunction even."""
    import softmaps.fmap as fmap_mod

    monkeypatch.setattr(fmap_mod, "_symmetries", type(fmap_mod._symmetries)())
    monkeypatch.setattr(fmap_mod, "symmetry_signs", lambda s, d, k=K_START, *a: np.ones(k))
    cands = symmetry_sign_candidates(figure.spectrum, figure.descriptor)
    assert np.all((cands < 0).any(axis=1))
    sigma = _sigma(figure)
    limbs = np.abs(figure.mesh.V[:, 0]) > 0.1
    assert np.mean(sigma[limbs] == np.flatnonzero(limbs)) < 0.05


def test_self_symmetry_refuses_mismatched_distances(figure):
    with pytest.raises(ParameterError, match="centre distances"):
        self_symmetry(figure.spectrum, figure.descriptor, figure.patches.centers,
                      figure.center_distances[:, :-1])


def test_self_symmetry_of_a_faust_body(shared_data):
    """A body in an asymmetric pose: several even eigenfunctions have small descriptor
    projections there, which the descriptor test alone calls odd; the map must still follow
    the left-right ground truth of the data set (distances in units of sqrt(area))."""
    from softmaps.evaluate.groundtruth import read_vts, to_mesh_indices
    from softmaps.patches import GeodesicSolver

    d = shared_data / "faust_r5k"
    S = softmaps.preprocess(d / "meshes" / "tr_reg_010.off", 40)
    n = S.mesh.n_vertices
    gt = to_mesh_indices(np.stack([read_vts(d / "gt" / "tr_reg_010.vts", n),
                                   read_vts(d / "gt" / "tr_reg_010.sym.vts", n)], 1),
                         S.mesh, S.mesh)[::50]
    sigma = _sigma(S)
    solver = GeodesicSolver(S.mesh)
    err = np.array([solver.distance(int(y))[sigma[x]] for x, y in gt])
    err /= np.sqrt(S.mesh.vertex_areas().sum())
    assert np.mean(err) < 0.06 and np.quantile(err, 0.9) < 0.1


def test_self_symmetry_is_remembered_by_value(figure, monkeypatch):
    import softmaps.fmap as fmap_mod

    monkeypatch.setattr(fmap_mod, "_symmetries", type(fmap_mod._symmetries)())
    calls = []
    real = fmap_mod.symmetry_sign_candidates
    monkeypatch.setattr(fmap_mod, "symmetry_sign_candidates",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    c, D = figure.patches.centers, figure.center_distances
    first = self_symmetry(figure.spectrum, figure.descriptor, c, D)
    again = self_symmetry(figure.spectrum, figure.descriptor.copy(), c.copy(), D.copy())  # a hit
    assert again is first and len(calls) == 1 and not first.flags.writeable
    other = self_symmetry(figure.spectrum, figure.descriptor * 2.0, c, D)  # other values
    assert len(calls) == 2
    self_symmetry(figure.spectrum, figure.descriptor, c, D * 2.0)  # other distances
    self_symmetry(figure.spectrum, figure.descriptor, c[::-1].copy(), D[::-1].copy())
    assert len(calls) == 4
    np.testing.assert_array_equal(other, first)  # the signs, hence the map, ignore the scale
    monkeypatch.setattr(fmap_mod, "SYMMETRIES_KEPT", 1)
    self_symmetry(figure.spectrum, figure.descriptor * 3.0, c, D)         # evicts the others
    self_symmetry(figure.spectrum, figure.descriptor, c, D)
    assert len(calls) == 6


def _descriptor_energy(C, s1, D1, s2, D2, wl, wd, every):
    """The energy of fmap_from_descriptors written term by term, on full vertex arrays."""
    k = C.shape[0]
    D1, D2 = D1[:, ::every], D2[:, ::every]
    D1 = D1 / np.sqrt(s1.mass @ D1 ** 2)
    D2 = D2 / np.sqrt(s2.mass @ D2 ** 2)
    P1, P2 = s1.evecs[:, :k], s2.evecs[:, :k]
    F1, F2 = P1.T @ (s1.mass[:, None] * D1), P2.T @ (s2.mass[:, None] * D2)
    L1, L2 = np.diag(s1.evals[:k]), np.diag(s2.evals[:k])
    X = [P1.T @ ((s1.mass * d)[:, None] * P1) for d in D1.T]
    Y = [P2.T @ ((s2.mass * d)[:, None] * P2) for d in D2.T]
    # each term over the mean diagonal of its normal matrix
    t_f = np.sum(F1 ** 2) / k
    lap = (np.diag(L2)[:, None] - np.diag(L1)[None, :]) ** 2
    t_d = sum(k * np.trace(x @ x) + k * np.trace(y @ y) - 2 * np.trace(x) * np.trace(y)
              for x, y in zip(X, Y)) / k ** 2
    return (np.sum((C @ F1 - F2) ** 2) / t_f + wl * np.sum((C @ L1 - L2 @ C) ** 2) / lap.mean()
            + wd * sum(np.sum((C @ x - y @ C) ** 2) for x, y in zip(X, Y)) / t_d)


def test_fmap_from_descriptors_minimises_its_energy(figure):
    other = softmaps.preprocess(softmaps.example_shape("b", 0.08), 30, n_eigs=30)
    s1, s2 = figure.spectrum, other.spectrum
    args = (s1, figure.descriptor, s2, other.descriptor)
    C = fmap_from_descriptors(*args, k=8, laplacian_weight=0.3, commutativity_weight=0.7,
                              every=7)
    assert C.shape == (8, 8)
    e0 = _descriptor_energy(C, s1, figure.descriptor, s2, other.descriptor, 0.3, 0.7, 7)
    rng = np.random.default_rng(0)
    for _ in range(5):
        E = rng.normal(size=C.shape) * 1e-2
        e = _descriptor_energy(C + E, s1, figure.descriptor, s2, other.descriptor, 0.3, 0.7, 7)
        assert e > e0
    # the gradient vanishes: the first-order change is far below the second-order one
    E = rng.normal(size=C.shape) * 1e-4
    ep = _descriptor_energy(C + E, s1, figure.descriptor, s2, other.descriptor, 0.3, 0.7, 7)
    em = _descriptor_energy(C - E, s1, figure.descriptor, s2, other.descriptor, 0.3, 0.7, 7)
    assert abs(ep - em) < 1e-3 * (ep + em - 2 * e0) + 1e-14


def test_descriptor_fmaps_are_the_fits_of_both_directions(figure):
    other = softmaps.preprocess(softmaps.example_shape("b", 0.08), 30, n_eigs=30)
    s1, s2 = figure.spectrum, other.spectrum
    kw = dict(k=8, every=7)
    C, Cr = descriptor_fmaps(s1, figure.descriptor, s2, other.descriptor,
                             meshes=(figure.mesh, other.mesh), **kw)
    np.testing.assert_array_equal(C, fmap_from_descriptors(
        s1, figure.descriptor, s2, other.descriptor, meshes=(figure.mesh, other.mesh), **kw))
    np.testing.assert_array_equal(Cr, fmap_from_descriptors(
        s2, other.descriptor, s1, figure.descriptor, meshes=(other.mesh, figure.mesh), **kw))
    assert not np.allclose(Cr, C.T, atol=1e-3)


def test_fmap_from_descriptors_refuses_mismatched_descriptors(figure):
    sp = figure.spectrum
    with pytest.raises(ParameterError, match="same columns"):
        fmap_from_descriptors(sp, figure.descriptor, sp, figure.descriptor[:, :5])
    with pytest.raises(ParameterError, match=">= 0"):
        fmap_from_descriptors(sp, figure.descriptor, sp, figure.descriptor,
                              laplacian_weight=-1.0)
    with pytest.raises(ParameterError, match=">= 0"):
        descriptor_fmaps(sp, figure.descriptor, sp, figure.descriptor, laplacian_weight=-1.0)


def test_orientation_operators_are_skew_and_change_sign_in_a_mirror(figure):
    from softmaps.fmap import _orientation_operators, _unit_columns

    D = _unit_columns(figure.spectrum, figure.descriptor, 10)
    O = _orientation_operators(figure.mesh, figure.spectrum, D, 12)
    assert O.shape == (D.shape[1], 12, 12) and np.abs(O).max() > 0
    # rotated gradients are divergence-free: <g, (n x grad f) . grad h> = -<h, ... grad g>
    np.testing.assert_allclose(O, -O.transpose(0, 2, 1), atol=1e-10 * np.abs(O).max())
    # a mirror image (faces reversed to keep the normals outward) reverses the orientation
    m = figure.mesh
    mirror = softmaps.make_mesh(m.V * [-1.0, 1.0, 1.0], m.F[:, ::-1])
    O2 = _orientation_operators(mirror, figure.spectrum, D, 12)
    np.testing.assert_allclose(O2, -O, atol=1e-10 * np.abs(O).max())


def test_face_gradients_of_a_linear_function_are_its_tangential_part(figure):
    from softmaps.geometry import face_gradients, face_normals

    V, F = figure.mesh.V, figure.mesh.F
    a = np.array([0.3, -1.2, 0.7])
    g = face_gradients(V, F, (V @ a)[:, None])[:, :, 0]
    n = face_normals(V, F)
    np.testing.assert_allclose(g, a[None, :] - (n @ a)[:, None] * n, atol=1e-10)
