import json

import numpy as np
import pytest

import softmaps
from softmaps import MapFileError, OutputError, SoftMap, soft_map
from softmaps.cli.main import main


@pytest.fixture(scope="module")
def small_map(shapes10):
    return soft_map(*shapes10, refine=0)


@pytest.fixture(scope="module")
def default_map(shapes10):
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


def test_default_map_is_refined_once_where_it_can_be(shapes10, small_map, default_map):
    from softmaps.collection.shapes import compact_shape
    from softmaps.params import AUTO_PARTIAL_REFINE, AUTO_REFINE, MapParams

    m = default_map
    assert m.metadata["params"]["refine"] == AUTO_REFINE == 1
    meta = m.metadata["refine"]
    assert meta["method"] == "spectral"
    assert [r["round"] for r in meta["rounds"] + meta["skipped"]] == [0, 1]
    assert m.A.min() >= 0 and m.A.sum() == pytest.approx(1.0)
    if meta["skipped"]:  # a round not solved keeps the unrefined map, and says so
        np.testing.assert_array_equal(m.A, small_map.A)
        assert any("not solved" in n for n in m.notes)
    # shapes without eigenvectors (a collection's compact shapes) are not refined by default
    c = [compact_shape(s) for s in shapes10]
    plain = soft_map(*c)
    assert "refine" not in plain.metadata["params"] and "refine" not in plain.metadata
    # the rule itself
    auto = MapParams()
    assert auto.refine is None and auto.resolved_refine(True, True) == 1
    assert auto.resolved_refine(True, False) == 0
    # a partial map: a consistency round, then spectral rounds where the shapes allow them
    assert auto.resolved_refine(False, True) == AUTO_PARTIAL_REFINE
    assert auto.resolved_refine(False, False) == 1
    assert MapParams(refine_method="consistency").resolved_refine(False, True) == 1
    assert MapParams(lam=2.0).resolved_refine(False, False) == 0
    assert MapParams(refine_method="consistency").resolved_refine(True, False) == 1
    assert MapParams(refine=3).resolved_refine(False, False) == 3
    assert MapParams(lam=2.0).resolved_refine(True, True) == 0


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
    with pytest.raises(softmaps.ParameterError, match="lambda_scale"):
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


def _rewrite(src, dst, **changes):
    """Copy of the map file ``src`` with entries replaced (None: removed)."""
    with np.load(src, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            data.pop(k)
        else:
            data[k] = v
    np.savez(dst, **data)
    return dst


def test_old_file_with_the_seed_twice_loads(small_map, tmp_path):
    path = small_map.save(tmp_path / "m.npz")
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["metadata"]))
    assert "seed" not in meta and meta["params"]["seed"] == 0  # stored once
    meta["seed"] = 0
    old = _rewrite(path, tmp_path / "old.npz", metadata=np.array(json.dumps(meta)))
    back = SoftMap.load(old)
    np.testing.assert_array_equal(back.A, small_map.A)
    # Optional entries of early files may be missing.
    minimal = _rewrite(path, tmp_path / "min.npz", phi=None, beta=None, source_areas=None,
                       source_edges=None, source_lengths=None, lambda_star=None)
    m = SoftMap.load(minimal)
    assert np.isnan(m.beta) and m.lambda_star is None and m.source_patches.n_edges == 0


@pytest.mark.parametrize("changes, why", [
    (dict(A=np.zeros((10, 10), complex) + 0.01), "A is not"),
    (dict(A=np.full(100, 0.01)), "A is not"),
    (dict(A=np.full((10, 10), 0.02)), "probability"),
    (dict(A=np.full((10, 10), np.nan)), "non-finite"),
    (dict(lambda_=np.array([1.0, 2.0])), "lambda_ is not a real scalar"),
    (dict(lambda_=np.array("x")), "lambda_ is not a real scalar"),
    (dict(source_n_vertices=np.float64(3.0)), "source_n_vertices"),
    (dict(source_n_faces=np.int64(-1)), "source_n_faces"),
    (dict(source_labels=np.full(5, 99)), "labels do not match"),
    (dict(target_centers=np.array([10**9] * 10)), "centres"),
    (dict(source_areas=np.full(10, np.nan)), "non-finite"),
    (dict(target_edges=np.array([[0, 50]])), "patch graph"),
    (dict(phi=np.zeros((3, 3))), "phi does not match"),
])
def test_inconsistent_map_files(small_map, tmp_path, changes, why):
    path = small_map.save(tmp_path / "m.npz")
    if "source_labels" in changes:
        changes["source_labels"] = np.full(small_map.source_n_vertices, 99)
    bad = _rewrite(path, tmp_path / "bad.npz", **changes)
    with pytest.raises(MapFileError, match=why) as info:
        SoftMap.load(bad)
    assert "\n" not in str(info.value)


def test_bad_metadata_fields(small_map, tmp_path):
    path = small_map.save(tmp_path / "m.npz")
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["metadata"]))
    for key, value, why in (("mode", "best", "unknown mode"), ("gap", "small", "gap"),
                            ("timings", [1], "timings"), ("status", 3, "strings"),
                            ("format", "softmaps.softmap/9", "format")):
        bad = _rewrite(path, tmp_path / "bad.npz",
                       metadata=np.array(json.dumps(dict(meta, **{key: value}))))
        with pytest.raises(MapFileError, match=why):
            SoftMap.load(bad)


def test_params_object_and_deprecated_threads(shapes10, small_map, default_map):
    from softmaps import MapParams

    m = soft_map(*shapes10, params=MapParams())
    np.testing.assert_array_equal(m.A, default_map.A)
    with pytest.raises(softmaps.ParameterError, match="not both.*beta"):
        soft_map(*shapes10, params=MapParams(), beta=0.0)
    with pytest.raises(softmaps.ParameterError, match="MapParams"):
        soft_map(*shapes10, params=dict(beta=0.0))
    with pytest.warns(DeprecationWarning, match="n_threads"):
        again = soft_map(*shapes10, threads=1, refine=0)
    np.testing.assert_array_equal(again.A, small_map.A)


def test_non_optimal_stop_warns_once(shapes10, monkeypatch):
    import dataclasses
    import warnings

    import softmaps.pipeline as pipeline

    real = pipeline.make_solver

    class Stopped:  # both solves of a scaled map stop at their time limit
        def __init__(self, *args, **kwargs):
            self.solver = real(*args, **kwargs)

        def solve(self, *args, **kwargs):
            res = self.solver.solve(*args, **kwargs)
            return dataclasses.replace(res, status="time_limit", gap=0.5)

    monkeypatch.setattr(pipeline, "make_solver", Stopped)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = soft_map(*shapes10, refine=0)
    ours = [w for w in caught if "solver stopped with status" in str(w.message)]
    assert m.status == "time_limit" and m.gap == 0.5
    assert len(ours) == 1 and ours[0].filename == __file__
    assert "automatic program (gap 5.00e-01) and time_limit on the fixed" in str(ours[0].message)


def test_lambda_star_stop_reported_in_map(shapes10, monkeypatch, tmp_path):
    import dataclasses
    import warnings

    import softmaps.pipeline as pipeline

    real = pipeline.make_solver

    class FirstStopped:  # only the automatic (lambda*) solve stops at its time limit
        def __init__(self, *args, **kwargs):
            self.solver, self.calls = real(*args, **kwargs), 0

        def solve(self, *args, **kwargs):
            res = self.solver.solve(*args, **kwargs)
            self.calls += 1
            return dataclasses.replace(res, status="time_limit", gap=0.3) \
                if self.calls == 1 else res

    monkeypatch.setattr(pipeline, "make_solver", FirstStopped)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        m = soft_map(*shapes10, refine=0)
    # the fixed solve ended optimal, yet the map says the lambda* solve did not
    assert m.status == "time_limit" and m.gap == 0.3
    solves = m.metadata["solves"]
    assert [s["form"] for s in solves] == ["automatic", "fixed"]
    assert [s["status"] for s in solves] == ["time_limit", "optimal"]
    assert type(solves[0]["status"]) is str and solves[0]["gap"] == 0.3
    assert 0 <= solves[1]["gap"] < 0.3 and all(s["iterations"] > 0 for s in solves)
    json.dumps(solves)
    m.save(tmp_path / "m.npz")
    back = SoftMap.load(tmp_path / "m.npz")
    assert back.status == "time_limit" and back.gap == 0.3
    assert back.metadata["solves"] == solves


def test_reference_solver_gap_stays_none(shapes10):
    m = soft_map(*shapes10, solver="clarabel", refine=0)  # interior point: no certified gap
    assert m.status == "optimal" and m.gap is None
    assert [s["gap"] for s in m.metadata["solves"]] == [None, None]


def test_output_checked_before_computing(pair, tmp_path):
    with pytest.raises(OutputError, match="does not exist"):
        soft_map(*pair, n_patches=8, output=tmp_path / "missing" / "m.npz")


def test_deterministic(shapes10, small_map, default_map):
    np.testing.assert_array_equal(soft_map(*shapes10, refine=0).A, small_map.A)
    np.testing.assert_array_equal(soft_map(*shapes10).A, default_map.A)


def test_cli_map_on_example(tmp_path, capsys):
    assert main(["example", "--out", str(tmp_path)]) == 0
    out = tmp_path / "paper.npz"
    code = main(["map", str(tmp_path / "figure_a.off"), str(tmp_path / "figure_b.off"),
                 "-n", "8", "--seed", "1", "-q", "--paper", "-o", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "lambda*" in text and "wrote" in text
    p = SoftMap.load(out)
    assert p.A.shape == (8, 8) and p.source_n_vertices > 1000
    assert p.mode == "auto" and p.lambda_ == p.lambda_star > 0
    assert p.metadata["params"]["phi_mode"] == "mean"
    assert p.metadata["params"]["seed"] == 1 and p.metadata["params"]["lambda_scale"] == 1.0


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


@pytest.mark.slow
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

    sw = lambda_sweep(program10, fractions=(0.5, 0.9, 1.1, 1.5), solver="highs")
    assert sw.E_cont[0] > 0 and sw.E_cont[1] > 0
    assert sw.E_cont[2:].max() < 1e-6 * sw.E_cont[0]
    np.testing.assert_allclose(sw.E_phi[2:], program10.phi.mean(), rtol=1e-6)
    assert sw.E_phi[0] <= sw.E_phi[1] <= sw.E_phi[2] + 1e-9
    import matplotlib.image

    img = matplotlib.image.imread(sw.plot(tmp_path / "sweep.png"))
    assert img.shape[:2] == (560, 900)  # the default size, rows by columns
    drawn = (img[..., :3] < 0.98).any(axis=2).mean()  # share of non-white pixels
    assert 0.02 < drawn < 0.9


def test_lambda_sweep_defaults_to_the_fast_solver(program10):
    import inspect

    from softmaps.sweep import lambda_sweep

    assert inspect.signature(lambda_sweep).parameters["solver"].default == "fast"

    exact = lambda_sweep(program10, fractions=(0.5, 1.5), solver="highs")
    fast = lambda_sweep(program10, fractions=(0.5, 1.5))  # the package's default solver
    # The fast solver's certified gap, not the exact solver's last digits.
    assert fast.lambda_star == pytest.approx(exact.lambda_star, rel=1e-3)
    assert fast.E_phi[0] == pytest.approx(exact.E_phi[0], rel=1e-3)
    assert fast.E_cont[1] < 1e-3 * fast.E_cont[0]
    with pytest.raises(softmaps.ParameterError, match="unknown solver"):
        lambda_sweep(program10, solver="cplex")


def test_package_attributes_are_lazy():
    import subprocess
    import sys

    code = ("import sys, softmaps\n"
            "heavy = ('numpy', 'scipy', 'matplotlib', 'plotly', 'dask', 'distributed',\n"
            "         'numba', 'ot', 'softmaps.evaluate', 'softmaps.transfer',\n"
            "         'softmaps.viz', 'softmaps.collection')\n"
            "print(sorted(m for m in heavy if m in sys.modules))\n"
            "names = ('analysis', 'evaluate', 'transfer', 'viz', 'collection', 'MapParams',\n"
            "         'soft_map', 'Shape', 'preprocess')\n"
            "print(all(hasattr(softmaps, n) and n in dir(softmaps) for n in names))\n"
            "import softmaps.preprocess as sub, softmaps.mesh\n"
            "print(callable(softmaps.preprocess), sub is softmaps.preprocess)\n"
            "from softmaps import *\n"
            "print(sorted(set(softmaps.__all__) - set(globals())))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    # the function, not the submodule of its name, even once that is imported
    assert out == ["[]", "True", "True", "True", "[]"]
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        softmaps.nope


def test_both_solves_share_one_solver_setup(shapes10, monkeypatch):
    # a scaled map solves the automatic and the fixed program with one solver object
    import softmaps.pipeline as pipeline

    built = []
    real = pipeline.make_solver

    def counting(*args, **kwargs):
        built.append(args[1])
        return real(*args, **kwargs)

    monkeypatch.setattr(pipeline, "make_solver", counting)
    m = soft_map(*shapes10, refine=0)
    assert built == ["fast"] and m.mode == "scaled" and m.status == "optimal"
