import json

import numpy as np
import pytest

import softmaps
from softmaps import MapFileError, OutputError, SoftMap, soft_map
from softmaps.cli.main import main


@pytest.fixture(scope="module")
def small_map(shapes10):
    return soft_map(*shapes10)


def test_result_fields(small_map):
    m = small_map
    assert m.A.shape == (10, 10) and (m.A >= 0).all() and m.A.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(m.forward.sum(axis=1), 1.0)
    np.testing.assert_allclose(m.backward.sum(axis=1), 1.0)
    np.testing.assert_allclose(m.forward * m.A.sum(axis=1, keepdims=True), m.A)
    # The default: the fixed program at DEFAULT_LAMBDA_SCALE x lambda*.
    assert m.mode == "scaled" and m.lambda_star > 0
    assert m.lambda_ == pytest.approx(softmaps.softmap.DEFAULT_LAMBDA_SCALE * m.lambda_star)
    assert m.E_s == pytest.approx((m.A**2).sum())
    assert m.E_phi == pytest.approx((m.A * m.phi).sum())
    assert m.E_cont > 0 and m.status == "optimal"
    assert "x lambda*" in m.summary()


def test_paper_recipe_and_scaled_map(shapes10, small_map):
    paper = soft_map(*shapes10, **softmaps.softmap.PAPER_RECIPE)
    assert paper.mode == "auto" and paper.lambda_ == paper.lambda_star
    assert "lambda*" in paper.summary()
    # lambda* of the default run (found to 1e-2) agrees with the paper run's.
    assert small_map.lambda_star == pytest.approx(paper.lambda_star, rel=2e-2)
    # Below lambda* the optimum trades continuity for descriptor energy: sharper, lower E_phi.
    assert small_map.sharpness_ratio > paper.sharpness_ratio
    assert small_map.E_phi < paper.E_phi
    # The scaled map is the fixed-lambda optimum at that lambda.
    fixed = soft_map(*shapes10, lam=small_map.lambda_)
    assert fixed.mode == "fixed" and fixed.lambda_star is None
    assert np.abs(fixed.A - small_map.A).sum() < 1e-2
    assert fixed.E_phi + fixed.lambda_ * fixed.E_cont == pytest.approx(
        small_map.E_phi + small_map.lambda_ * small_map.E_cont, rel=1e-3)


@pytest.mark.parametrize("scale", [0, -0.1, 1.5, float("nan"), "x"])
def test_bad_lambda_scale(shapes10, scale):
    with pytest.raises(softmaps.ParameterError, match="lambda scale"):
        soft_map(*shapes10, lambda_scale=scale)


def test_save_load_roundtrip_and_plain_arrays(small_map, tmp_path):
    path = small_map.save(tmp_path / "m.npz")
    with np.load(path, allow_pickle=False) as z:  # readable without the package
        for key in ("A", "source_labels", "target_labels", "source_centers", "target_centers",
                    "lambda_", "source_n_vertices", "source_n_faces", "target_n_vertices",
                    "target_n_faces", "metadata"):
            assert key in z.files
        meta = json.loads(str(z["metadata"]))
        assert meta["params"]["seed"] == 0 and "numpy" in meta["versions"]
    back = SoftMap.load(path)
    np.testing.assert_array_equal(back.A, small_map.A)
    np.testing.assert_array_equal(back.source_patches.labels, small_map.source_patches.labels)
    assert back.lambda_ == small_map.lambda_ and back.E_cont == small_map.E_cont
    assert back.mode == small_map.mode and back.lambda_star == small_map.lambda_star
    assert [p.name for p in tmp_path.iterdir()] == ["m.npz"]  # no temporary left behind


def test_bad_map_files(tmp_path, small_map):
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(MapFileError, match="not a readable"):
        SoftMap.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "foreign.npz", x=np.zeros(3))
    with pytest.raises(MapFileError, match="not a soft-map file"):
        SoftMap.load(tmp_path / "foreign.npz")
    with pytest.raises(MapFileError, match="not found"):
        SoftMap.load(tmp_path / "none.npz")


def test_output_checked_before_computing(pair, tmp_path):
    with pytest.raises(OutputError, match="does not exist"):
        soft_map(*pair, n_patches=8, output=tmp_path / "missing" / "m.npz")


def test_deterministic(shapes10, small_map):
    again = soft_map(*shapes10)
    np.testing.assert_array_equal(again.A, small_map.A)


def test_cli_map_on_example(tmp_path, capsys):
    assert main(["example", "--out", str(tmp_path)]) == 0
    out = tmp_path / "m.npz"
    code = main(["map", str(tmp_path / "figure_a.off"), str(tmp_path / "figure_b.off"),
                 "-n", "8", "--seed", "1", "-q", "-o", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "lambda*" in text and "wrote" in text
    m = SoftMap.load(out)
    assert m.A.shape == (8, 8) and m.source_n_vertices > 1000
    assert m.mode == "scaled"
    paper = tmp_path / "paper.npz"
    assert main(["map", str(tmp_path / "figure_a.off"), str(tmp_path / "figure_b.off"),
                 "-n", "8", "--seed", "1", "-q", "--paper", "-o", str(paper)]) == 0
    p = SoftMap.load(paper)
    assert p.mode == "auto" and p.metadata["params"]["phi_mode"] == "mean"
    assert p.lambda_star == pytest.approx(m.lambda_star, rel=2e-2)


def test_cli_parameter_errors(tmp_path, capsys):
    assert main(["example", "--out", str(tmp_path)]) == 0
    a, b = str(tmp_path / "figure_a.off"), str(tmp_path / "figure_b.off")
    for extra in (["--lambda", "-1"], ["--beta", "-0.1"], ["--solver", "nope"],
                  ["--garbage-factor", "0.2"], ["-n", "1"], ["--lambda-scale", "2"],
                  ["--paper", "--phi", "energy"], ["--paper", "--lambda-scale", "0.5"],
                  ["--lambda", "3", "--lambda-scale", "0.5"], ["--lambda", "3", "--paper"],
                  ["--threads", "0"]):
        assert main(["map", a, b, "-q", "-o", str(tmp_path / "x.npz")] + extra) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("softmaps: error:")
    assert not (tmp_path / "x.npz").exists()


@pytest.mark.data
def test_cli_map_on_faust_pair(shared_data, tmp_path, capsys):
    meshes = shared_data / "faust_r5k" / "meshes"
    out = tmp_path / "faust.npz"
    code = main(["map", str(meshes / "tr_reg_000.off"), str(meshes / "tr_reg_005.off"),
                 "-n", "12", "-q", "-o", str(out)])
    assert code == 0
    m = SoftMap.load(out)
    assert m.A.shape == (12, 12) and m.lambda_ > 0
    assert m.source_n_vertices == softmaps.load_mesh(meshes / "tr_reg_000.off").n_vertices


def test_lambda_sweep_shows_transition(program10, tmp_path):
    from softmaps.sweep import lambda_sweep

    sw = lambda_sweep(program10, fractions=(0.5, 0.9, 1.1, 1.5))
    assert sw.E_cont[0] > 0 and sw.E_cont[1] > 0
    assert sw.E_cont[2:].max() < 1e-6 * sw.E_cont[0]
    np.testing.assert_allclose(sw.E_phi[2:], program10.phi.mean(), rtol=1e-6)
    assert sw.E_phi[0] <= sw.E_phi[1] <= sw.E_phi[2] + 1e-9
    sw.plot(tmp_path / "sweep.png")
    assert (tmp_path / "sweep.png").stat().st_size > 1000
