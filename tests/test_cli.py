"""The command line: options, their aliases, validation through MapParams, subcommands."""
import numpy as np
import pytest

import softmaps.cli.main as cli_main
from softmaps import MapParams, ParameterError
from softmaps.cli._common import map_params
from softmaps.cli.main import build_parser, main


def parse(*argv):
    return build_parser().parse_args(["map", "a.off", "b.off", *argv])


def test_every_subcommand_is_registered(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for name in ("map", "preprocess", "example", "sweep", "evaluate", "view", "demo",
                 "collection", "collection-report"):
        assert name in out


def test_a_subcommand_that_fails_to_import_is_not_skipped(monkeypatch):
    monkeypatch.setattr(cli_main, "COMMANDS", cli_main.COMMANDS + ("no_such_command",))
    with pytest.raises(ModuleNotFoundError, match="no_such_command"):
        build_parser()


def test_defaults_are_the_library_defaults():
    p = map_params(parse())
    assert p == MapParams(n_threads=None)  # the command line lets the solver use its threads
    assert map_params(parse("--threads", "1")) == MapParams()
    sweep = build_parser().parse_args(["sweep", "a.off", "b.off"])
    assert sweep.solver == "fast" and map_params(sweep).solver == "fast"


@pytest.mark.parametrize("old, new, field, value", [
    ("--eigs", "--n-eigs", "n_eigs", 50), ("--phi", "--phi-mode", "phi_mode", "energy"),
    ("--threads", "--n-threads", "n_threads", 2), ("-n", "--patches", "n_patches", 12),
])
def test_option_aliases(old, new, field, value):
    a, b = map_params(parse(old, str(value))), map_params(parse(new, str(value)))
    assert getattr(a, field) == getattr(b, field) == value
    assert a == b


def test_auto_and_paper():
    auto = map_params(parse("--auto"))
    assert auto.mode == "auto" and auto.lambda_scale == 1.0 and auto.phi_mode == "mean"
    assert map_params(parse("--auto", "--lambda-scale", "1")).mode == "auto"
    assert map_params(parse("--lambda-scale", "0.5")).mode == "scaled"
    assert map_params(parse("--lambda", "3")).lam == 3.0
    paper = map_params(parse("--paper", "--descriptor", "wks", "-n", "12"))
    assert paper == MapParams.paper(n_patches=12, n_threads=None)
    for extra in (["--auto", "--lambda-scale", "0.5"], ["--paper", "--phi-mode", "energy"],
                  ["--paper", "--lambda-scale", "0.5"], ["--lambda", "3", "--paper"],
                  ["--lambda", "3", "--lambda-scale", "0.5"], ["--paper", "--descriptor", "hks"]):
        with pytest.raises(ParameterError):
            map_params(parse(*extra))


@pytest.fixture(scope="module")
def example_files(tmp_path_factory):
    from softmaps import example_pair
    from softmaps.cli.example import write_off

    out = tmp_path_factory.mktemp("example")
    paths = []
    for m in example_pair(resolution=0.08):  # coarse: the commands run in a second
        paths.append(str(out / f"{m.name}.off"))
        write_off(out / f"{m.name}.off", m.V, m.F)
    return tuple(paths)


@pytest.mark.parametrize("argv", [
    ["preprocess", "{a}", "-n", "1"], ["preprocess", "{a}", "--n-eigs", "2"],
    ["preprocess", "{a}", "--descriptor", "sift"], ["preprocess", "{a}", "--n-descriptor", "1"],
    ["preprocess", "{a}", "--seed", "-1"], ["preprocess", "{a}", "--phi", "max"],
    ["sweep", "{a}", "{b}", "--solver", "nope"], ["sweep", "{a}", "{b}", "--time-limit", "0"],
    ["sweep", "{a}", "{b}", "--beta", "nan"], ["map", "{a}", "{b}", "--n-threads", "0"],
    ["map", "{a}", "{b}", "--auto", "--lambda-scale", "0.3"],
    ["map", "{a}", "{b}", "--time-limit", "inf"], ["demo", "-n", "1", "--out", "{out}"],
])
def test_bad_values_one_line_exit_2(example_files, tmp_path, capsys, argv):
    a, b = example_files
    argv = [x.format(a=a, b=b, out=tmp_path / "demo") for x in argv]
    assert main(argv + (["-o", str(tmp_path / "x.npz")] if argv[0] == "map" else [])) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("softmaps: error:")
    assert not list(tmp_path.iterdir())  # nothing written, not even the demo folder


@pytest.mark.parametrize("argv, message", [
    (["map", "{a}", "{b}", "--threads", "0"], "--threads must be an integer >= 1, got 0"),
    (["map", "{a}", "{b}", "-n", "1"], "-n/--patches must be an integer >= 2, got 1"),
    (["sweep", "{a}", "{b}", "--phi-mode", "max"], "unknown --phi-mode 'max'"),
    (["preprocess", "{a}", "--n-eigs", "2"], "--n-eigs must be an integer >= 3"),
    (["demo", "-n", "1", "--out", "{out}"], "-n/--patches must be an integer >= 2"),
    (["map", "{a}", "{b}", "--refine-weight", "-2"], "--refine-weight must be >= 0"),
    (["map", "{a}", "{b}", "--refine-method", "zz"], "unknown --refine-method 'zz'"),
    (["map", "{a}", "{b}", "--geodesic-weight", "-1"], "--geodesic-weight must be >= 0"),
    (["map", "{a}", "{b}", "--partial", "left"], "--partial must be"),
])
def test_errors_name_the_option(example_files, tmp_path, capsys, argv, message):
    a, b = example_files
    argv = [x.format(a=a, b=b, out=tmp_path / "demo") for x in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"softmaps: error: {message}")
    assert "n_threads" not in err[0] and "n_patches" not in err[0] and "n_eigs" not in err[0]


def test_preprocess_reports(example_files, capsys):
    assert main(["preprocess", example_files[0], "-n", "6", "--eigs", "20",
                 "--descriptor", "hks", "--n-descriptor", "8"]) == 0
    out = capsys.readouterr().out
    assert "patches     6," in out and "20 eigenvalues" in out


def test_sweep_writes_table(example_files, tmp_path, capsys):
    csv = tmp_path / "s.csv"
    assert main(["sweep", *example_files, "-n", "6", "-q", "--solver", "highs",
                 "--csv", str(csv)]) == 0
    table = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert table.shape[1] == 4 and (np.diff(table[:, 0]) > 0).all()
    assert "lambda* =" in capsys.readouterr().out



def _stderr_lines(capsys):
    return capsys.readouterr().err.strip().splitlines()


@pytest.fixture
def failing_preprocess(monkeypatch):
    """Make ``softmaps preprocess`` raise the exception given to the returned setter."""
    import softmaps.cli.preprocess as module

    def arm(exc):
        def run(args):
            raise exc
        monkeypatch.setattr(module, "run", run)
    return arm


def test_an_internal_error_is_one_line_and_exit_1(failing_preprocess, capsys):
    failing_preprocess(OSError("boom\n  second line"))
    assert main(["preprocess", "x.off"]) == 1
    assert _stderr_lines(capsys) == [
        "softmaps: internal error: OSError: boom / second line "
        "(rerun with -v for the traceback)"]
    failing_preprocess(ValueError())
    assert main(["preprocess", "x.off"]) == 1
    assert _stderr_lines(capsys) == [
        "softmaps: internal error: ValueError (rerun with -v for the traceback)"]
    failing_preprocess(RuntimeError("x" * 1000))
    assert main(["preprocess", "x.off"]) == 1
    (line,) = _stderr_lines(capsys)
    assert len(line) < 400 and "..." in line


@pytest.mark.parametrize("where", ["before", "after"])
def test_verbose_shows_the_traceback(failing_preprocess, capsys, where):
    failing_preprocess(ZeroDivisionError("boom"))
    argv = ["-v", "preprocess", "x.off"] if where == "before" else ["preprocess", "x.off", "-v"]
    assert main(argv) == 1
    err = _stderr_lines(capsys)
    assert err[0] == "Traceback (most recent call last):" and "in run" in "\n".join(err)
    assert err[-1] == "softmaps: internal error: ZeroDivisionError: boom"
    failing_preprocess(softmaps_error := ParameterError("bad value"))
    assert main(argv) == 2
    err = _stderr_lines(capsys)
    assert err[0].startswith("Traceback") and err[-1] == "softmaps: error: bad value"
    assert str(softmaps_error) == "bad value"


def test_verbose_before_the_subcommand_is_kept():
    assert build_parser().parse_args(["-v", "map", "a", "b"]).verbose is True
    assert build_parser().parse_args(["map", "a", "b", "--verbose"]).verbose is True
    assert build_parser().parse_args(["map", "a", "b"]).verbose is False


def test_package_errors_exit_2_and_interrupts_130(failing_preprocess, capsys):
    failing_preprocess(ParameterError("first\nsecond"))
    assert main(["preprocess", "x.off"]) == 2
    assert _stderr_lines(capsys) == ["softmaps: error: first / second"]
    failing_preprocess(KeyboardInterrupt())
    assert main(["preprocess", "x.off"]) == 130
    assert _stderr_lines(capsys) == ["softmaps: interrupted"]


def test_usage_errors_stay_argparse(capsys):
    with pytest.raises(SystemExit) as info:
        main(["map", "a.off", "b.off", "-n", "ten"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: softmaps map") and "invalid int value: 'ten'" in err


def test_warnings_are_one_line_and_restored_after_main(monkeypatch, capsys):
    import warnings

    import softmaps.cli.preprocess as module

    def run(args):
        warnings.warn("first\nsecond", RuntimeWarning)
        return 0
    monkeypatch.setattr(module, "run", run)
    before = warnings.showwarning
    assert main(["preprocess", "x.off"]) == 0
    assert _stderr_lines(capsys) == ["warning: first / second"]
    assert warnings.showwarning is before


@pytest.mark.parametrize("argv, message", [
    (["-n", "0"], "-n/--patches must be an integer >= 2, got 0"),
    (["--seed", "-1"], "--seed must be an integer >= 0, got -1"),
    (["--beta", "2"], "--beta must be in [0, 1], got 2"),
    (["--beta", "1e308"], "--beta must be in [0, 1]"),
    (["--beta", "-0.5"], "--beta must be in [0, 1]"),
    (["--lambda", "-1"], "--lambda must be >= 0"),
    (["--lambda", "nan"], "--lambda must be finite"),
    (["--lambda", "inf"], "--lambda must be finite"),
    (["--lambda-scale", "0"], "--lambda-scale must be in (0, 1]"),
    (["--lambda-scale", "1.5"], "--lambda-scale must be in (0, 1]"),
    (["--time-limit", "-1"], "--time-limit must be > 0"),
    (["--time-limit", "nan"], "--time-limit must be finite"),
    (["--threads", "0"], "--threads must be an integer >= 1, got 0"),
    (["--n-descriptor", "99999999999999999999"], "--n-descriptor must be an integer in [2, 1000]"),
])
def test_no_value_silently_becomes_a_default(example_files, tmp_path, capsys, argv, message):
    out = tmp_path / "m.npz"
    assert main(["map", *example_files, "-o", str(out), *argv]) == 2
    err = _stderr_lines(capsys)
    assert err == [f"softmaps: error: {message}"] or (
        len(err) == 1 and err[0].startswith(f"softmaps: error: {message}"))
    assert not list(tmp_path.iterdir())


def test_beta_help_states_its_bound(capsys):
    with pytest.raises(SystemExit):
        main(["map", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "0 <= B <= 1" in out and "close to uniform" in out


#: A map of the coarse example pair in about a second: the exact LP on 6 patches.
QUICK_MAP = ["-n", "6", "-q", "--solver", "highs", "--beta", "0", "--n-eigs", "20",
             "--n-descriptor", "10"]


@pytest.mark.parametrize("outputs", [
    ["-o", "{d}/same.npz", "--html", "{d}/same.npz"],
    ["-o", "{d}/same.npz", "--png", "{d}/sub/../same.npz"],
    ["-o", "{d}/m.npz", "--point-map", "{d}/./m.npz"],
    ["-o", "{d}/m.npz", "--html", "{d}/v.html", "--point-map", "{d}/v.html"],
    ["-o", "{a}"], ["-o", "{d}/m.npz", "--point-map", "{b}"],
    ["-o", "{d}/link.npz"],  # a symbolic link to the source mesh
])
def test_an_output_never_overwrites_another_or_an_input(example_files, tmp_path, capsys,
                                                        outputs):
    a, b = example_files
    (tmp_path / "sub").mkdir()
    (tmp_path / "link.npz").symlink_to(a)
    before = {p: open(p, "rb").read() for p in example_files}
    argv = [x.format(d=tmp_path, a=a, b=b) for x in outputs]
    assert main(["map", a, b, *argv, *QUICK_MAP]) == 2
    (err,) = _stderr_lines(capsys)
    assert err.startswith("softmaps: error: ") and "would overwrite" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.npz", "sub"]
    assert {p: open(p, "rb").read() for p in example_files} == before


def test_sweep_outputs_are_distinct(example_files, tmp_path, capsys):
    same = str(tmp_path / "s.png")
    assert main(["sweep", *example_files, "--png", same, "--csv", same, "-n", "6"]) == 2
    assert "--csv would overwrite --png" in _stderr_lines(capsys)[0]
    assert not list(tmp_path.iterdir())


def test_the_point_map_is_checked_before_the_computation(example_files, tmp_path, capsys):
    bad = tmp_path / "missing" / "pm.txt"
    assert main(["map", *example_files, "-o", str(tmp_path / "m.npz"), "--point-map",
                 str(bad), *QUICK_MAP]) == 2
    assert "output folder does not exist" in _stderr_lines(capsys)[0]
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("method", ["argmax", "frechet"])
def test_point_map_file(example_files, tmp_path, capsys, method):
    from softmaps import SoftMap, load_mesh

    out, pm = tmp_path / "m.npz", tmp_path / "pm.txt"
    assert main(["map", *example_files, "-o", str(out), "--point-map", str(pm),
                 "--point-map-method", method, *QUICK_MAP]) == 0
    assert f"wrote {pm} (704 source vertices, {method})" in capsys.readouterr().out
    lines = pm.read_text().splitlines()
    ids = np.array([int(s) for s in lines])  # one plain integer per line
    sm = SoftMap.load(out)
    assert len(ids) == sm.source_n_vertices == 704
    assert ids.min() >= 0 and ids.max() < sm.target_n_vertices
    target = load_mesh(example_files[1])
    expected = sm.point_map("forward", method=method, mesh=target)
    np.testing.assert_array_equal(ids, expected)
    if method == "argmax":  # every vertex goes to one of the 6 target patch centres
        assert set(ids) <= set(sm.target_patches.centers.tolist())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.npz", "pm.txt"]  # no temporaries


def test_point_map_method_is_a_choice(capsys):
    with pytest.raises(SystemExit) as info:
        main(["map", "a.off", "b.off", "--point-map", "p.txt", "--point-map-method", "mean"])
    assert info.value.code == 2 and "invalid choice: 'mean'" in capsys.readouterr().err


def test_preprocess_refuses_a_non_finite_descriptor(example_files, capsys):
    assert main(["preprocess", example_files[0], "-n", "4", "--n-eigs", "3",
                 "--n-descriptor", "1000"]) == 2
    captured = capsys.readouterr()
    err = [s for s in captured.err.splitlines() if not s.startswith("warning:")]
    assert err == [f"softmaps: error: the wks descriptor of figure_a.off has non-finite values "
                   "with --n-descriptor 1000 and --n-eigs 3; give fewer descriptor values or "
                   "more eigenpairs"]
    assert captured.out == ""


def _console(tmp_path, *argv):
    """Run ``console()`` (the installed executable's entry) in a fresh process with an exit
    handler that leaves a mark."""
    import subprocess
    import sys

    mark = tmp_path / "mark"
    code = ("import atexit, sys\n"
            f"atexit.register(lambda: open({str(mark)!r}, 'w').write('ran'))\n"
            f"sys.argv = ['softmaps'] + {list(argv)!r}\n"
            "from softmaps.cli.main import console\n"
            "print('printed before the exit', end='')\n"
            "console()\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    return proc, mark


def test_console_exit_keeps_output_exit_code_and_exit_handlers(tmp_path):
    (tmp_path / "ex").mkdir()
    proc, mark = _console(tmp_path, "example", "--out", str(tmp_path / "ex"))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("printed before the exit")   # buffered stdout flushed
    assert mark.read_text() == "ran"
    assert {p.name for p in (tmp_path / "ex").iterdir()} == {"figure_a.off", "figure_b.off"}
    proc, mark = _console(tmp_path, "map", str(tmp_path / "missing.off"),
                          str(tmp_path / "ex" / "figure_b.off"))
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("softmaps: error: ")
    assert mark.read_text() == "ran"
