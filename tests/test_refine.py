"""Refinement of a soft map from the map itself (softmaps.refine, soft_map(refine=K)), the
geodesic-weight option, and compact collection shapes that keep the distance quantiles."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import softmaps
import softmaps.refine as refine_mod
from softmaps.cli.example import write_off
from softmaps.cli.main import main
from softmaps.collection import Store, compute_collection
from softmaps.collection.shapes import compact_shape, shape_arrays, shape_from_arrays
from softmaps.errors import ParameterError, SoftmapsError, SolverError
from softmaps.fmap import self_symmetry
from softmaps.params import MapParams
from softmaps.preprocess import descriptor_distances
from softmaps.transfer import patch_means
from softmaps.refine import consistency_distances, cycle_error, patch_graph_distances

N = 14


@pytest.fixture(scope="module")
def figure():
    return softmaps.preprocess(softmaps.example_shape("a", 0.08), N, n_eigs=30)


@pytest.fixture(scope="module")
def mirrored():
    m = softmaps.example_shape("a", 0.08)
    return softmaps.preprocess(softmaps.make_mesh(m.V * [-1.0, 1.0, 1.0], m.F[:, ::-1],
                                                  name="mirrored a"), N, n_eigs=30)


@pytest.fixture(scope="module")
def base_self(figure):
    return softmaps.soft_map(figure, figure, refine=0)


@pytest.fixture(scope="module")
def self_maps(figure, base_self):
    return base_self, softmaps.soft_map(figure, figure, refine=2, refine_method="consistency")


def _identity_error(A: np.ndarray, shape) -> float:
    """Expected geodesic distance (surface geodesics between patch centres, computed apart
    from the refinement's patch-graph distances) from each patch to where the map sends it,
    area-weighted."""
    D = shape.center_distances[:, shape.patches.centers]
    R = A / A.sum(axis=1, keepdims=True)
    w = shape.patches.areas / shape.patches.areas.sum()
    return float(w @ (R * 0.5 * (D + D.T)).sum(axis=1))


def test_consistency_distances_match_the_four_index_sum():
    rng = np.random.default_rng(3)
    N1, N2 = 5, 6
    x1, x2 = rng.random((N1, 3)), rng.random((N2, 3))
    D1 = np.linalg.norm(x1[:, None] - x1[None], axis=2)
    D2 = np.linalg.norm(x2[:, None] - x2[None], axis=2)
    A = rng.random((N1, N2)) * (rng.random((N1, N2)) > 0.3)
    A[2] = 0.0  # a patch without mass sends nothing
    a, b = rng.random(N1), rng.random(N2)
    a, b = a / a.sum(), b / b.sum()
    rows, cols = A.sum(1, keepdims=True), A.sum(0, keepdims=True)
    R = np.where(rows > 0, A / np.where(rows > 0, rows, 1), 0)
    Q = np.where(cols > 0, A / np.where(cols > 0, cols, 1), 0)
    tau = 0.07
    want = np.zeros((N1, N2))
    for i in range(N1):
        for j in range(N2):
            c = np.abs(D1[i][:, None] - D2[j][None, :])  # (k, l)
            for k in range(N1):
                if R[k].sum() > 0:
                    want[i, j] += 0.5 * a[k] * -tau * np.log(R[k] @ np.exp(-c[k] / tau))
            for l in range(N2):
                want[i, j] += 0.5 * b[l] * -tau * np.log(Q[:, l] @ np.exp(-c[:, l] / tau))
    np.testing.assert_allclose(consistency_distances(A, D1, D2, a, b, tau), want, rtol=1e-10)
    # as tau -> 0 the soft minimum is the minimum over the branches, whatever their mass
    G = consistency_distances(A, D1, D2, a, b, 1e-6)
    A2 = A * rng.uniform(0.5, 2.0, A.shape)  # same branches, other masses
    np.testing.assert_allclose(consistency_distances(A2, D1, D2, a, b, 1e-6), G, atol=1e-4)
    # a bijection between identical graphs brings every patch back: zero cycle error
    P = np.eye(N1) / N1
    assert cycle_error(P, D1, D1, a, a) == 0.0
    assert cycle_error(np.full((N1, N2), 1.0 / (N1 * N2)), D1, D2, a, b) > 0


def test_patch_graph_distances_are_a_metric(figure):
    D = patch_graph_distances(figure.patches)
    assert D.shape == (N, N) and np.allclose(D, D.T) and np.all(np.diag(D) == 0)
    assert np.all(D[:, :, None] <= D[:, None, :] + D.T[None, :, :] + 1e-12)  # triangle
    # paths along the graph follow the surface: close to the (heat-method, so approximate)
    # geodesic between the centres, and not much shorter
    G = figure.center_distances[:, figure.patches.centers]
    G = 0.5 * (G + G.T)
    off = ~np.eye(N, dtype=bool)
    assert np.all(D[off] >= 0.95 * G[off]) and np.median(D[off] / G[off]) < 1.2


def test_refine_zero_is_the_unrefined_map(figure, base_self):
    base = base_self
    again = softmaps.soft_map(figure, figure, refine=0)
    np.testing.assert_array_equal(again.A, base.A)
    np.testing.assert_array_equal(again.phi, base.phi)
    assert "refine" not in again.metadata and "refine" not in again.metadata["params"]
    assert MapParams(refine=0).cache_key() == MapParams().cache_key()
    assert MapParams(refine=1).cache_key()["refine"] == 1


@pytest.mark.slow
def test_refined_self_map_is_as_sharp_and_as_accurate(figure, self_maps):
    base, ref = self_maps
    assert ref.sharpness_ratio >= base.sharpness_ratio
    assert _identity_error(ref.A, figure) <= _identity_error(base.A, figure) + 1e-12
    # still a soft map from the program: a probability matrix, not a permutation
    assert np.isclose(ref.A.sum(), 1.0) and ref.A.min() >= 0
    assert ref.sharpness_ratio < N  # a permutation would score N


@pytest.fixture(scope="module")
def spectral_self(figure):
    return softmaps.soft_map(figure, figure, refine=1, refine_method="spectral")


@pytest.mark.slow
def test_spectral_refined_self_map_is_as_sharp_and_as_accurate(figure, base_self,
                                                              spectral_self):
    ref = spectral_self
    assert ref.metadata["refine"]["method"] == "spectral"
    assert ref.sharpness_ratio >= base_self.sharpness_ratio
    assert _identity_error(ref.A, figure) <= _identity_error(base_self.A, figure) + 1e-12
    assert np.isclose(ref.A.sum(), 1.0) and ref.A.min() >= 0
    assert ref.sharpness_ratio < N
    rounds = ref.metadata["refine"]["rounds"]
    assert [r["round"] for r in rounds] == [0, 1] and rounds[1]["status"] == "optimal"
    # a spectral round solves at a sharpness weight of at least SPECTRAL_BETA, and the map
    # says which weight it was solved at
    assert rounds[0]["beta"] == base_self.beta
    assert rounds[1]["beta"] == max(base_self.beta, refine_mod.SPECTRAL_BETA) == ref.beta


def test_spectral_distances_of_the_identity_are_smallest_on_the_diagonal(figure):
    a = figure.patches.areas
    A = np.diag(a / a.sum())
    H, distortion, start, _ = refine_mod.spectral_distances(A, figure, figure, None, 0.01)
    assert start == "soft map"
    # H_ij: how far from centre i the (identity) image of patch j lies: least at j = i
    assert (H.argmin(axis=0) == np.arange(N)).mean() >= 0.9
    assert np.all(np.diag(H) < 0.5 * np.median(H, axis=0))
    # a self-map from the identity is (nearly) an isometry
    assert 0 <= distortion < 0.5 * refine_mod.SPECTRAL_DISTORTION_LIMIT
    # modulo the symmetry, a patch and its mirror twin are equally near
    sigma = self_symmetry(figure.spectrum, figure.descriptor, figure.patches.centers,
                          figure.center_distances)
    tau = 1e-4
    G = refine_mod.spectral_distances(A, figure, figure, sigma, tau).G
    twin = figure.patches.labels[sigma[figure.patches.centers]]
    xs = figure.mesh.V[figure.patches.centers, 0]
    limb = np.flatnonzero(np.abs(xs) > 0.1)
    assert np.all(twin[limb] != limb)
    assert np.median(G[limb, twin[limb]]) < np.median(G[limb]) * 0.5
    # a power of a soft minimum of the two branches with weights 1/2, each measured from its
    # best patch (a row's least entry is 0)
    q = 1.0 / refine_mod.SPECTRAL_POWER
    assert np.all(G**q <= H**q + tau * np.log(2) + 1e-12)
    assert np.allclose(H.min(axis=1), 0.0)
    assert np.all(G.min(axis=1) <= (tau * np.log(2)) ** refine_mod.SPECTRAL_POWER)


def test_spectral_cost_modulo_the_symmetry_is_below_either_side(figure):
    rng = np.random.default_rng(3)
    n = figure.patches.n_patches
    A = np.eye(n) + 0.05 * rng.random((n, n))
    sigma = np.arange(figure.mesh.n_vertices)[::-1].copy()
    st = refine_mod.spectral_start(A, figure, figure)
    G = refine_mod.spectral_cost(st.backward, figure, figure, sigma, 0.02)
    # without the symmetry the cost is at least as large: a soft minimum of two sides is below
    # each (up to the tau log 2 the module adds back); each side's rows start at 0
    G1 = refine_mod.spectral_cost(st.backward, figure, figure, None, 0.02)
    p = refine_mod.SPECTRAL_POWER
    assert np.all(G >= 0) and np.allclose(G1.min(axis=1), 0.0)
    assert np.all(G ** (1 / p) <= G1 ** (1 / p) + 0.02 * np.log(2) + 1e-12)
    assert not np.allclose(G, G1)  # the symmetry changes the cost


def test_spectral_distances_take_the_least_distorting_start(figure):
    a = figure.patches.areas
    A = np.diag(a / a.sum())
    n = figure.mesh.n_vertices
    # a start that sends every vertex to one vertex distorts every distance
    bad = (np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64))
    sd = refine_mod.spectral_distances(A, figure, figure, None, 0.01, descriptor_maps=bad)
    assert sd.start == "soft map" and set(sd.distortions) == {"soft map", "descriptors"}
    assert sd.distortions["descriptors"] > max(0.3, 2 * sd.distortion)
    # beside an uninformative (uniform) map, the identity is the better start: chosen, with
    # almost no distortion, and its G is a power of the patch means of the centre distances,
    # each row from its least
    ident = (np.arange(n), np.arange(n))
    U = np.outer(a, a) / a.sum() ** 2
    sd = refine_mod.spectral_distances(U, figure, figure, None, 0.01, descriptor_maps=ident)
    assert sd.distortions["soft map"] > 0
    # (not exactly 0: heat-method distances are not exactly symmetric)
    assert sd.start == "descriptors" and sd.distortion < 0.05
    want = patch_means(figure.center_distances.T, figure.patches.labels,
                       figure.spectrum.mass).T
    np.testing.assert_allclose(
        sd.G, (want - want.min(axis=1, keepdims=True)) ** refine_mod.SPECTRAL_POWER)


def test_descriptor_point_maps_of_a_shape_onto_itself_are_near_the_identity(figure):
    back, fwd = refine_mod.descriptor_point_maps(figure, figure)
    # up to the left-right symmetry the descriptors cannot see
    sigma = self_symmetry(figure.spectrum, figure.descriptor, figure.patches.centers,
                          figure.center_distances)
    for m in (back, fwd):
        assert refine_mod.point_map_distortion(figure, figure, m, m) < 0.1
        d = np.linalg.norm(figure.mesh.V[m] - figure.mesh.V, axis=1)
        ds = np.linalg.norm(figure.mesh.V[m] - figure.mesh.V[sigma], axis=1)
        assert min(d.mean(), ds.mean()) < 0.05


def test_spectral_refinement_needs_full_shapes(figure):
    small = compact_shape(figure)
    with pytest.raises(ParameterError, match="spectral refinement needs shapes"):
        softmaps.soft_map(small, small, refine=1, refine_method="spectral")


@pytest.mark.slow
def test_refinement_records_every_round(figure, self_maps):
    base, ref = self_maps
    meta = ref.metadata["refine"]
    assert meta["method"] == "consistency" and meta["weight"] == 1.0
    rounds = meta["rounds"]
    assert [r["round"] for r in rounds] == [0, 1, 2]
    assert rounds[0]["sharpness"] == pytest.approx(base.sharpness_ratio, rel=1e-9)
    assert rounds[-1]["sharpness"] == pytest.approx(ref.sharpness_ratio, rel=1e-9)
    for r in rounds:
        assert r["seconds"] > 0 and np.isfinite(r["objective"]) and r["status"] == "optimal"
        assert r["cycle_error"] >= 0 and np.isfinite(r["original_objective"])
    # the unrefined map minimises the original program, so no refined map does better there
    for r in rounds[1:]:
        assert r["original_objective"] >= rounds[0]["original_objective"] * (1 - 1e-3)
        assert r["worse"] == (r["cycle_error"] > rounds[r["round"] - 1]["cycle_error"])
    named = [n for n in ref.notes if "raised the cycle error" in n]
    assert len(named) == sum(r["worse"] for r in rounds)
    solves = ref.metadata["solves"]
    assert [s.get("round") for s in solves] == [None, None, 1, 1, 2, 2]
    assert ref.metadata["params"]["refine"] == 2
    assert ref.timings["refine"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("method, rounds", [("consistency", 1), ("spectral", 2)])
def test_mirrored_pair_keeps_mass_on_both_sides(figure, mirrored, method, rounds):
    """Each limb patch's mean share on its lesser side of the symmetry plane stays >= 0.3
    (the spectral rounds' ZoomOut alone would commit to one side)."""
    xs = figure.mesh.V[figure.patches.centers, 0]
    xt = mirrored.mesh.V[mirrored.patches.centers, 0]
    limb = np.abs(xs) > 0.1
    assert limb.sum() >= 4
    A = softmaps.soft_map(figure, mirrored, refine=rounds, refine_method=method).A
    R = A / A.sum(axis=1, keepdims=True)
    same = (R * (np.sign(xt)[None, :] == np.sign(xs)[:, None])).sum(axis=1)
    assert np.minimum(same, 1 - same)[limb].mean() >= 0.3


@pytest.mark.parametrize("bad, message", [
    (dict(refine=-1), "refine must be an integer in"), (dict(refine=1.5), "whole number"),
    (dict(refine=True), "whole number"), (dict(refine_method="zoomout"), "unknown refine_method"),
    (dict(refine_weight=-1.0), "refine_weight"), (dict(geodesic_weight=float("nan")),
                                                   "geodesic_weight"),
])
def test_bad_refinement_values_are_refused(figure, bad, message):
    with pytest.raises(ParameterError, match=message):
        softmaps.soft_map(figure, figure, **bad)


@pytest.fixture(scope="module")
def example_files(tmp_path_factory):
    out = tmp_path_factory.mktemp("refine_cli")
    paths = []
    for m in softmaps.example_pair(resolution=0.08):
        write_off(out / f"{m.name}.off", m.V, m.F)
        paths.append(str(out / f"{m.name}.off"))
    return paths


@pytest.mark.parametrize("extra", [["--refine", "-1"], ["--refine", "1.5"],
                                   ["--refine", "x"], ["--refine-method", "zoomout"],
                                   ["--refine-weight", "-2"], ["--geodesic-weight", "-1"]])
def test_cli_bad_values_exit_2_and_write_nothing(example_files, tmp_path, capsys, extra):
    out = tmp_path / "m.npz"
    argv = ["map", *example_files, "-n", "8", "--n-eigs", "20", "-q", "-o", str(out), *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("softmaps: error:")
    assert not list(tmp_path.iterdir())


def test_a_round_that_produces_nan_is_one_error_and_nothing_written(example_files, figure,
                                                                    tmp_path, capsys,
                                                                    monkeypatch):
    monkeypatch.setattr(refine_mod, "consistency_distances",
                        lambda A, *args: np.full(A.shape, np.nan))
    out = tmp_path / "m.npz"
    assert main(["map", *example_files, "-n", "8", "--n-eigs", "20", "-q", "--refine", "1",
                 "--refine-method", "consistency", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "non-finite" in err[0]
    assert not list(tmp_path.iterdir())
    with pytest.raises(SolverError, match="non-finite"):
        softmaps.soft_map(figure, figure, refine=1, refine_method="consistency")


@pytest.mark.slow
def test_cli_refine_and_geodesic_weight_reach_the_map(example_files, tmp_path, capsys):
    out = tmp_path / "m.npz"
    assert main(["map", *example_files, "-n", "8", "--n-eigs", "20", "-q", "--refine", "1",
                 "--phi-mode", "mean+geodesic", "--geodesic-weight", "0.5",
                 "-o", str(out)]) == 0
    m = softmaps.SoftMap.load(out)
    assert m.metadata["params"]["refine"] == 1
    assert m.metadata["params"]["geodesic_weight"] == 0.5
    meta = m.metadata["refine"]
    assert meta["method"] == "spectral"  # the default method
    # eight patches on the coarse figure: round 1 is solved or, if its point map is too
    # distorted, recorded as not solved
    assert [r["round"] for r in meta["rounds"] + meta["skipped"]] == [0, 1]


def test_geodesic_weight_is_the_weight_of_descriptor_distances(figure, mirrored):
    m = softmaps.soft_map(figure, mirrored, phi_mode="mean+geodesic", geodesic_weight=3.0,
                          lam=1.0, refine=0)
    want = descriptor_distances(figure, mirrored, "mean+geodesic", geodesic_weight=3.0)
    np.testing.assert_array_equal(m.phi, want)
    assert not np.allclose(want, descriptor_distances(figure, mirrored, "mean+geodesic"))
    key = MapParams(phi_mode="mean+geodesic", geodesic_weight=3.0).cache_key()
    assert key["geodesic_weight"] == 3.0
    assert "geodesic_weight" not in MapParams(geodesic_weight=3.0).cache_key()  # unused


def test_compact_shape_keeps_distance_quantiles(figure, tmp_path):
    small = compact_shape(figure)
    assert small.center_distances.shape == (N, 0)
    np.testing.assert_array_equal(small.distance_quantiles, figure.geodesic_quantiles())
    arrays = {k: np.asarray(v) for k, v in shape_arrays(small).items()}  # as read from .npz
    meta = dict(mesh_name=small.mesh.name, params=small.params, timings={})
    back = shape_from_arrays(arrays, meta)
    np.testing.assert_array_equal(back.distance_quantiles, small.distance_quantiles)
    np.testing.assert_array_equal(descriptor_distances(back, back, "geodesic"),
                                  descriptor_distances(figure, figure, "geodesic"))
    # a file written without them still reads; the geodesic modes then say what is missing
    old = shape_from_arrays({k: v for k, v in arrays.items() if k != "distance_quantiles"},
                            meta)
    assert old.distance_quantiles is None
    with pytest.raises(SoftmapsError, match="geodesic distances"):
        descriptor_distances(old, old, "geodesic")
    st = Store(tmp_path / "store")
    st.initialise({"x": 1})
    st.save_shape("a", small, "k", dict(input="a.off"))
    np.testing.assert_array_equal(st.load_shape("a", "k").distance_quantiles,
                                  small.distance_quantiles)


def test_collection_with_a_geodesic_phi_mode(example_files, tmp_path):
    # unrefined: the stored Phi is then the program's own (a round's Phi is another)
    res = compute_collection(example_files, tmp_path / "store", scheduler="serial",
                             params=MapParams(n_patches=6, n_eigs=20, solver="highs",
                                              phi_mode="mean+geodesic", refine=0))
    assert res.complete and not res.notes and not res.failed_pairs
    S, T = (softmaps.preprocess(p, 6, n_eigs=20) for p in example_files)
    a, b = (Path(p).stem for p in example_files)
    m = softmaps.SoftMap.load(tmp_path / "store" / "maps" / a / f"{b}.npz")
    np.testing.assert_allclose(m.phi, descriptor_distances(S, T, "mean+geodesic"), rtol=1e-10)


def test_a_collection_refines_by_default_as_soft_map_does(example_files, tmp_path):
    # the store keeps compact shapes; the pair task recomputes their eigenvectors and centre
    # distances, so the stored map is the one soft_map makes of the preprocessed shapes
    res = compute_collection(list(example_files), tmp_path / "store", n_patches=8, n_eigs=20,
                             scheduler="serial")
    assert res.complete and not res.failed_pairs
    S, T = (softmaps.preprocess(p, 8, n_eigs=20) for p in example_files)
    a, b = (Path(p).stem for p in example_files)
    m = softmaps.SoftMap.load(tmp_path / "store" / "maps" / a / f"{b}.npz")
    ref = softmaps.soft_map(S, T)
    assert ref.metadata["params"]["refine"] == m.metadata["params"]["refine"] == 1
    np.testing.assert_array_equal(m.A, ref.A)
    # and the store reads its refined maps back as current (their keys name the rounds)
    from softmaps.collection import load_collection_maps

    maps, _, stale = load_collection_maps(tmp_path / "store")
    assert not stale and set(maps) == {(a, b), (b, a)}


def test_a_collection_of_clouds_refines_from_its_cached_shapes(tmp_path):
    # the second run reads both shapes back from the store: their Laplacian is rebuilt from
    # the points, and the maps are those of soft_map on the preprocessed clouds
    files = []
    for m in softmaps.example_pair(resolution=0.08):
        files.append(tmp_path / f"{m.name}.npy")
        np.save(files[-1], m.V)
    a, b = (f.stem for f in files)
    store = tmp_path / "store"
    opts = dict(n_patches=8, n_eigs=20, scheduler="serial")
    first = compute_collection(files, store, pairs=[(a, b)], **opts)
    assert first.complete and not first.failed_pairs
    second = compute_collection(files, store, **opts)
    assert second.complete and not second.failed_pairs and len(second.computed) == 1
    S, T = (softmaps.preprocess(f, 8, n_eigs=20) for f in files)
    maps = {k: softmaps.SoftMap.load(store / "maps" / k[0] / f"{k[1]}.npz")
            for k in ((a, b), (b, a))}
    for (s, t), (X, Y) in (((a, b), (S, T)), ((b, a), (T, S))):
        ref = softmaps.soft_map(X, Y)
        assert maps[(s, t)].metadata["params"]["refine"] == 1
        np.testing.assert_allclose(maps[(s, t)].A, ref.A, rtol=0, atol=1e-12)


def test_pair_tasks_recompute_a_shape_once_per_worker(figure, monkeypatch):
    import softmaps.collection.tasks as tasks

    calls = []
    real = tasks.full_shape
    monkeypatch.setattr(tasks, "full_shape", lambda s: calls.append(1) or real(s))
    monkeypatch.setattr(tasks, "_full_parts", type(tasks._full_parts)())
    small = compact_shape(figure)
    a, b = tasks._full(small), tasks._full(compact_shape(figure))
    assert len(calls) == 1
    np.testing.assert_array_equal(a.spectrum.evecs, figure.spectrum.evecs)
    assert b.center_distances is a.center_distances
    # another shape is another entry; beyond FULL_SHAPES_KEPT the oldest goes
    monkeypatch.setattr(tasks, "FULL_SHAPES_KEPT", 1)
    other = softmaps.preprocess(softmaps.example_shape("b", 0.08), N, n_eigs=30)
    c = tasks._full(compact_shape(other))
    assert len(calls) == 2 and len(tasks._full_parts) == 1
    np.testing.assert_array_equal(c.spectrum.evecs, other.spectrum.evecs)
    tasks._full(small)  # evicted: computed again
    assert len(calls) == 3


def test_full_shape_recomputes_what_compact_shape_drops(figure):
    from softmaps.collection.shapes import full_shape

    small = compact_shape(figure)
    assert small.spectrum.evecs.shape[1] == 0 and small.center_distances.shape[1] == 0
    back = full_shape(small)
    np.testing.assert_array_equal(back.spectrum.evecs, figure.spectrum.evecs)
    np.testing.assert_array_equal(back.center_distances, figure.center_distances)
    assert full_shape(figure) is figure
    # a stored spectrum that is not its mesh's is refused, not silently replaced
    import dataclasses

    from softmaps.spectral import Spectrum

    wrong = dataclasses.replace(small, spectrum=Spectrum(
        evals=small.spectrum.evals * 1.01, evecs=small.spectrum.evecs, mass=small.spectrum.mass))
    with pytest.raises(SoftmapsError, match="recomputed"):
        full_shape(wrong)


def test_a_spectral_round_on_distorted_evidence_is_not_solved_and_said(figure, base_self,
                                                                       monkeypatch):
    import softmaps.fmap as fmap_mod

    def no_symmetry(*args):
        raise AssertionError("a skipped round needs no self-symmetry")

    monkeypatch.setattr(refine_mod, "SPECTRAL_DISTORTION_LIMIT", -1.0)
    monkeypatch.setattr(fmap_mod, "self_symmetry", no_symmetry)
    with pytest.warns(RuntimeWarning, match="round 1 was not solved"):
        sm = softmaps.soft_map(figure, figure, refine=2, refine_method="spectral")
    np.testing.assert_array_equal(sm.A, base_self.A)
    # the unrefined map's solve, stopped early for a seed, went on to the full tolerance
    def untimed(solves):
        return [{k: v for k, v in s.items() if k != "seconds"} for s in solves]

    assert untimed(sm.metadata["solves"]) == untimed(base_self.metadata["solves"])
    assert "tol" not in sm.metadata["solves"][1] and sm.gap <= 1e-4
    meta = sm.metadata["refine"]
    assert [r["round"] for r in meta["rounds"]] == [0]
    assert meta["rounds"][0]["gap"] == sm.gap
    assert len(meta["skipped"]) == 1 and meta["skipped"][0]["round"] == 1
    assert meta["skipped"][0]["distortion"] >= 0
    assert any("round 1 was not solved" in n and "distorts" in n for n in sm.notes)


def test_the_map_that_seeds_a_spectral_round_stops_at_the_seed_tolerance(figure, base_self):
    from softmaps.pipeline import SEED_TOL

    sm = softmaps.soft_map(figure, figure, refine=1, refine_method="spectral")
    seed, final = sm.metadata["solves"][1], sm.metadata["solves"][-1]
    assert seed["form"] == "fixed" and seed["tol"] == SEED_TOL and "round" not in seed
    assert seed["status"] == "optimal" and 1e-4 < seed["gap"] <= SEED_TOL
    assert seed["iterations"] < base_self.metadata["solves"][1]["iterations"]
    assert final["round"] == 1 and "tol" not in final and final["gap"] <= 1e-4
    assert sm.status == "optimal" and sm.gap == final["gap"]
    # the consistency method's distances follow the map itself: no seed tolerance
    cons = softmaps.soft_map(figure, figure, refine=1, refine_method="consistency")
    assert all("tol" not in s for s in cons.metadata["solves"])


def test_a_later_round_that_seeds_a_spectral_round_stops_early_and_is_completed_if_last(
        figure, monkeypatch):
    from softmaps.pipeline import ROUND_SEED_TOL, SEED_TOL

    # refine=2: round 1's map only seeds the spectral round 2
    two = softmaps.soft_map(figure, figure, refine=2, refine_method="spectral")
    rounds = [s.get("round", 0) for s in two.metadata["solves"]]
    assert rounds == [0, 0, 1, 1, 2, 2]
    seeds = [s for s in two.metadata["solves"] if s["form"] == "fixed" and "tol" in s]
    assert [s.get("round", 0) for s in seeds] == [0, 1]
    assert [s["tol"] for s in seeds] == [SEED_TOL, ROUND_SEED_TOL]
    assert all(1e-4 < s["gap"] <= s["tol"] for s in seeds)
    final = two.metadata["solves"][-1]
    assert "tol" not in final and final["gap"] <= 1e-4 and two.gap == final["gap"]

    # round 2 not solved: round 1's map is the answer, its solve gone on to the full
    # tolerance, the same map as when round 1 is the last round
    one = softmaps.soft_map(figure, figure, refine=1, refine_method="spectral")
    real, calls = refine_mod.spectral_start, []

    def second_distorted(*args, **kwargs):
        st = real(*args, **kwargs)
        calls.append(1)
        return st._replace(distortion=np.inf) if len(calls) == 2 else st

    monkeypatch.setattr(refine_mod, "spectral_start", second_distorted)
    with pytest.warns(RuntimeWarning, match="round 2 was not solved"):
        sm = softmaps.soft_map(figure, figure, refine=2, refine_method="spectral")
    assert len(calls) == 2
    np.testing.assert_array_equal(sm.A, one.A)

    def untimed(solves):
        return [{k: v for k, v in s.items() if k != "seconds"} for s in solves]

    assert untimed(sm.metadata["solves"]) == untimed(one.metadata["solves"])
    meta = sm.metadata["refine"]
    assert [r["round"] for r in meta["rounds"]] == [0, 1]
    assert meta["rounds"][1]["gap"] == sm.gap <= 1e-4
    assert [r["round"] for r in meta["skipped"]] == [2]


def test_a_spectral_round_is_the_same_with_two_threads(figure, monkeypatch):
    # the round's independent pieces (ZoomOuts, descriptor functional maps, the symmetry)
    # run side by side with a second thread: the same point maps, distances and map
    import softmaps.fmap as fmap_mod
    from softmaps._memo import Memo

    other = softmaps.preprocess(softmaps.example_shape("b", 0.1), N, n_eigs=30)
    assert other.mesh.n_vertices != figure.mesh.n_vertices
    one = refine_mod.descriptor_point_maps(figure, other)
    two = refine_mod.descriptor_point_maps(figure, other, n_threads=2)
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a, b)
    A = softmaps.soft_map(figure, other, refine=0).A
    st1 = refine_mod.spectral_start(A, figure, other, one)
    st2 = refine_mod.spectral_start(A, figure, other, two, n_threads=2)
    np.testing.assert_array_equal(st1.backward, st2.backward)
    assert st1.distortions == st2.distortions and st1.start == st2.start
    maps = []
    for n in (1, 2):
        monkeypatch.setattr(fmap_mod, "_symmetries", Memo())   # the symmetry found anew
        maps.append(softmaps.soft_map(figure, other, refine=1, refine_method="spectral",
                                      n_threads=n))
    np.testing.assert_array_equal(maps[0].A, maps[1].A)
    r1, r2 = (m.metadata["refine"]["rounds"][1] for m in maps)
    assert {k: v for k, v in r1.items() if k != "seconds"} == \
        {k: v for k, v in r2.items() if k != "seconds"}


def test_a_partial_maps_spectral_round_is_the_same_with_two_threads(figure, monkeypatch):
    # (the symmetry of the whole side is found beside the partial side's point map)
    import softmaps.fmap as fmap_mod
    from softmaps._memo import Memo

    maps = []
    for n in (1, 2):
        monkeypatch.setattr(fmap_mod, "_symmetries", Memo())
        maps.append(softmaps.soft_map(figure, figure, partial="source", refine=2,
                                      refine_method="spectral", n_threads=n))
    assert [r["method"] for r in maps[0].metadata["refine"]["rounds"][1:]] == \
        ["consistency", "spectral"]
    np.testing.assert_array_equal(maps[0].A, maps[1].A)
