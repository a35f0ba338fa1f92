import numpy as np
import pytest

import softmaps
from softmaps import ParameterError
from softmaps.evaluate import (PointDistances, argmax_point_map, error_curve,
                               expected_geodesic_error, expected_point_map, gt_pairs,
                               point_map_errors, pointmap_to_softmap, read_vts,
                               scaled_sharpness, sharpness_ratio, validation_score,
                               validation_scores)
from softmaps.patches import farthest_point_sampling, patches_from_samples
from softmaps.softmap import SoftMap
from softmaps.transfer import (transfer_patch_function, transfer_segmentation,
                               transfer_vertex_function)
from conftest import symmetric_patches


def _softmap(A, p1, p2):
    return SoftMap(A=A, lambda_=0.0, mode="fixed", beta=0.0, E_phi=0.0, E_cont=0.0,
                   E_s=float((A**2).sum()), source_patches=p1, target_patches=p2,
                   phi=np.zeros(A.shape), source_n_vertices=len(p1.labels), source_n_faces=0,
                   target_n_vertices=len(p2.labels), target_n_faces=0)


@pytest.fixture(scope="module")
def mesh(pair):
    return pair[0]


@pytest.fixture(scope="module")
def patches(mesh):
    # plain farthest-point samples (compute_patches pairs the symmetric figure's samples)
    solver = softmaps.patches.GeodesicSolver(mesh)
    return patches_from_samples(mesh, *farthest_point_sampling(solver, 60, seed=0))


@pytest.fixture(scope="module")
def self_pairs(mesh):
    x = np.arange(0, mesh.n_vertices, 37)
    return np.stack([x, x], axis=1)


def test_validation_score_permutation_uniform_shuffled(patches, self_pairs):
    N = patches.n_patches
    ident = np.eye(N) / N
    lab = patches.labels
    assert validation_score(ident, lab, lab, self_pairs) == pytest.approx(1.0)
    assert validation_score(np.full((N, N), 1 / N**2), lab, lab, self_pairs) == pytest.approx(1.0)
    perm = np.random.default_rng(0).permutation(N)
    assert validation_score(ident[:, perm], lab, lab, self_pairs) < 0.2
    s = validation_scores(ident, lab, lab, [self_pairs, self_pairs[::-1]])
    assert s.E_av == pytest.approx(1.0) and s.E_max == pytest.approx(1.0)
    shuffled = validation_score(ident[:, perm], lab, lab, self_pairs)
    s = validation_scores(ident[:, perm], lab, lab, [self_pairs, self_pairs])
    assert s.scores == (shuffled, shuffled) and s.E_av == pytest.approx(shuffled)
    mixed = validation_scores(ident, lab, lab, [self_pairs, np.stack([self_pairs[:, 0],
                                                                       self_pairs[::-1, 1]], 1)])
    assert mixed.E_max == pytest.approx(1.0) and mixed.E_av < 1.0
    assert mixed.E_av == pytest.approx(np.mean(mixed.scores))
    with pytest.warns(DeprecationWarning, match=r"\.E_av"):
        assert s["E_av"] == s.E_av
    with pytest.raises(ParameterError, match="at least one"):
        validation_scores(ident, lab, lab, [])
    assert scaled_sharpness(ident) == pytest.approx(1.0)
    assert sharpness_ratio(np.full((N, N), 1 / N**2)) == pytest.approx(1.0)


def test_expected_error_permutation_and_uniform(mesh, patches, self_pairs):
    N = patches.n_patches
    dist = PointDistances(mesh, patches, self_pairs[:, 1])
    ident = np.eye(N) / N
    rep = expected_geodesic_error(ident, patches.labels, mesh, patches, self_pairs, distances=dist)
    solver = softmaps.patches.GeodesicSolver(mesh)
    radius = max(solver.distance(int(c))[patches.labels == k].max()
                 for k, c in enumerate(patches.centers))
    assert rep.error <= radius
    assert rep.ratio < 0.2
    assert radius < 0.1 and rep.mass_within[0.1] == pytest.approx(1.0)
    uni = expected_geodesic_error(np.full((N, N), 1 / N**2), patches.labels, mesh, patches,
                                  self_pairs, distances=dist)
    assert uni.ratio == pytest.approx(1.0)
    assert rep.curve[-1] == 1.0 and (np.diff(rep.curve) >= 0).all()


def test_symmetric_variant_of_mirrored_map_equals_direct(mesh):
    p, perm, sigma = symmetric_patches(mesh, 12)
    N = len(perm)
    x = np.arange(0, mesh.n_vertices, 23)
    pairs = np.stack([x, x], axis=1)
    ident = np.eye(N) / N
    mirrored = ident[:, perm]
    direct = expected_geodesic_error(ident, p.labels, mesh, p, pairs)
    sym = expected_geodesic_error(mirrored, p.labels, mesh, p, pairs, symmetric_targets=sigma[x])
    plain = expected_geodesic_error(mirrored, p.labels, mesh, p, pairs)
    assert sym.error == pytest.approx(direct.error, rel=0.05)
    assert plain.error > 3 * direct.error


def test_pointmap_softmap_roundtrip(mesh, patches, self_pairs):
    lab = patches.labels
    # Identity point map: counting gives the patch-diagonal map, whose argmax maps back home.
    A = pointmap_to_softmap(lab, lab, forward=np.arange(len(lab)), backward=np.arange(len(lab)))
    np.testing.assert_allclose(A, np.diag(np.bincount(lab) / len(lab)))
    back = argmax_point_map(A, lab, patches.centers)
    np.testing.assert_array_equal(back, patches.centers[lab])
    # The Frechet mean of a point mass on one patch is that patch's centre (up to the
    # heat method's error near the source).
    solver = softmaps.patches.GeodesicSolver(mesh)
    D = np.stack([solver.distance(int(c)) for c in patches.centers])
    mean = expected_point_map(A, lab, D)
    assert (mean == patches.centers[lab]).mean() > 0.9
    assert D[lab, mean].max() < 0.02 * D.max()
    # Errors of point maps: zero for the identity, d(y, centre of y's patch) for the argmax map.
    assert (point_map_errors(np.arange(len(lab)), self_pairs, mesh) == 0).all()
    want = [solver.distance(int(y))[back[x]] for x, y in self_pairs]
    np.testing.assert_allclose(point_map_errors(back, self_pairs, mesh), want, rtol=1e-12)
    with pytest.raises(ParameterError, match="forward or a backward"):
        pointmap_to_softmap(lab, lab)


def test_transfer(patches):
    rng = np.random.default_rng(2)
    N = patches.n_patches
    A = rng.random((N, N)) ** 4
    A /= A.sum()
    sm = _softmap(A, patches, patches)
    np.testing.assert_allclose(transfer_patch_function(sm, np.full(N, 3.5)), 3.5)
    np.testing.assert_allclose(transfer_vertex_function(sm, np.full(len(patches.labels), -2.0),
                                                        direction="backward"), -2.0)
    i = 7
    g = transfer_patch_function(sm, np.eye(N)[i])
    assert (g * A.sum(axis=0)).sum() == pytest.approx(A[i].sum())
    seg = (patches.labels % 3).astype(int)
    res = transfer_segmentation(sm, seg, n_labels=4)
    lab, prob = res
    assert res.labels is lab and res.probabilities is prob and prob.shape == (len(seg), 4)
    np.testing.assert_allclose(prob.sum(axis=1), 1.0)
    np.testing.assert_array_equal(prob[:, 3], 0.0)  # a label nobody carries
    np.testing.assert_array_equal(lab, np.argmax(prob, axis=1))
    # Forward: the label shares of the source patches, averaged under each column of A.
    share = np.stack([np.bincount(patches.labels, weights=seg == c, minlength=N)
                      / np.bincount(patches.labels) for c in range(3)], axis=1)
    np.testing.assert_allclose(prob[:, :3], (sm.backward @ share)[patches.labels], rtol=1e-12)
    ident = _softmap(np.eye(N) / N, patches, patches)
    np.testing.assert_array_equal(transfer_segmentation(ident, seg).labels, seg)
    with pytest.raises(ParameterError):
        transfer_patch_function(sm, np.zeros(N + 1))
    with pytest.raises(ParameterError, match="direction"):
        transfer_vertex_function(sm, np.zeros(len(patches.labels)), direction="sideways")
    with pytest.raises(ParameterError, match="n_labels"):
        transfer_segmentation(sm, seg, n_labels=2)


def test_ground_truth_errors(tmp_path):
    f = tmp_path / "a.vts"
    f.write_text("1\n2\n5\n")
    assert read_vts(f, 5).tolist() == [0, 1, 4]
    with pytest.raises(ParameterError, match="out of range"):
        read_vts(f, 4)
    (tmp_path / "b.vts").write_text("1\nx\n")
    with pytest.raises(ParameterError, match="integers"):
        read_vts(tmp_path / "b.vts")
    with pytest.raises(ParameterError, match="differ in length"):
        gt_pairs(np.arange(3), np.arange(4))
    with pytest.raises(ParameterError, match="out of range"):
        validation_score(np.eye(2) / 2, np.array([0, 1]), np.array([0, 1]), np.array([[0, 5]]))
    assert error_curve(np.array([0.0, 0.1, 0.3]))[-1] == pytest.approx(2 / 3)


@pytest.mark.data
@pytest.mark.slow
def test_cli_evaluate_on_faust(shared_data, tmp_path, capsys):
    from softmaps.cli.main import main

    d = shared_data / "faust_r5k"
    a, b = d / "meshes" / "tr_reg_000.off", d / "meshes" / "tr_reg_005.off"
    out = tmp_path / "m.npz"
    assert main(["map", str(a), str(b), "-n", "10", "-q", "-o", str(out)]) == 0
    capsys.readouterr()
    args = ["evaluate", str(out), "--source-gt", str(d / "gt" / "tr_reg_000.vts"),
            "--target-gt", str(d / "gt" / "tr_reg_005.vts"),
            "--symmetric-gt", str(d / "gt" / "tr_reg_005.sym.vts")]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "E_av" in text and "x uniform" in text
    # Ground truth of the wrong mesh (indices beyond its vertex count) is refused.
    bad = tmp_path / "bad.vts"
    bad.write_text("1\n99999\n")
    assert main(["evaluate", str(out), "--source-gt", str(bad), "--target-gt", str(bad)]) == 2


def test_rows_without_mass_read_as_uniform(mesh, patches, self_pairs):
    N = patches.n_patches
    A = np.eye(N) / (N - 1)
    A[0, 0] = 0.0  # source patch 0 receives nothing, as in a counted point map
    dist = PointDistances(mesh, patches, self_pairs[:, 1])
    rep = expected_geodesic_error(A, patches.labels, mesh, patches, self_pairs, distances=dist)
    assert np.isfinite(rep.per_pair).all()
    uni = expected_geodesic_error(np.full((N, N), 1 / N**2), patches.labels, mesh, patches,
                                  self_pairs, distances=dist)
    hit = patches.labels[self_pairs[:, 0]] == 0
    np.testing.assert_allclose(rep.per_pair[hit], uni.per_pair[hit])
