"""The command line on mutated inputs: never a traceback, one line per error, nothing written.

Cases come from the generator of ``benchmarks/fuzz.py`` (mutated OFF/OBJ/PLY/STL meshes,
damaged and hostile map files, bad option values, special files), seeded, and run in-process
through :func:`softmaps.cli.main.main`. Each must exit with 0 or 2 (1 only for a reported
partial failure, which these commands do not have), print at most one error line, write nothing
when it fails, and refuse (or warn about) an input that contradicts itself.
"""
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from softmaps.cli.main import main

_path = Path(__file__).resolve().parents[1] / "benchmarks" / "fuzz.py"
_spec = importlib.util.spec_from_file_location("softmaps_fuzz", _path)
fuzz = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = fuzz  # dataclasses look their module up
_spec.loader.exec_module(fuzz)

#: Campaign seed and size of the quick suite (the benchmark runs thousands).
SEED, N_CASES = 2024, 300
#: What a zip bomb expands to here (in-process: small enough to survive a missing check).
BOMB_BYTES = 256 << 20


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz-seeds")
    return folder, fuzz.make_seeds(folder)


def run_inprocess(case, folder: Path, seeds_dir: Path, capsys) -> tuple[str, str]:
    """Run one case through main(); its outcome (fuzz.judge) and stderr."""
    case.prepare(folder)
    before = fuzz.listing(folder)
    capsys.readouterr()
    escaped = None
    try:
        rc = main(case.resolve(folder, seeds_dir))
    except SystemExit as exc:  # argparse
        rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    except BaseException as exc:  # anything else escaping main() is a defect
        rc, escaped = 1, f"{type(exc).__name__}: {exc}"
    err = capsys.readouterr().err
    new = sorted(fuzz.listing(folder) - before)
    return fuzz.judge(case, rc, err, new, escaped), err


def check(case, outcome: str, err: str) -> None:
    assert outcome not in fuzz.FAILURES, (
        f"{outcome}: {case.kind} {case.label} (expect {case.expect})\n"
        f"softmaps {' '.join(case.argv)}\n{err[-1500:]}")


@pytest.mark.parametrize("index", range(N_CASES))
def test_fuzz_case(seeds, tmp_path, capsys, index):
    folder, data = seeds
    case = fuzz.generate(data, SEED, index, bomb_bytes=BOMB_BYTES)
    if case.subprocess_only:
        pytest.skip("may block in-process; run by benchmarks/fuzz.py")
    check(case, *run_inprocess(case, tmp_path / "case", folder, capsys))


@pytest.mark.parametrize("number", range(29))
def test_special_case(seeds, tmp_path, capsys, number):
    folder, data = seeds
    cases = fuzz.special_cases(data)
    assert len(cases) == 29
    case = cases[number]
    if case.subprocess_only:
        pytest.skip("may block in-process; run by benchmarks/fuzz.py")
    check(case, *run_inprocess(case, tmp_path / "case", folder, capsys))


def test_cases_are_reproducible_and_varied(seeds):
    _, data = seeds
    first = [fuzz.generate(data, SEED, i, bomb_bytes=1 << 20) for i in range(60)]
    again = [fuzz.generate(data, SEED, i, bomb_bytes=1 << 20) for i in range(60)]
    assert [(c.label, c.argv, c.files) for c in first] == \
        [(c.label, c.argv, c.files) for c in again]
    assert {c.kind for c in first} == {"mesh", "map", "param", "special"}
    assert {c.expect for c in first} >= {"refuse", "any"}
    assert len({c.label for c in first}) > 50


def test_the_strict_reading_of_mesh_files():
    V, _, F = fuzz.seed_meshes()
    good = {f: fuzz.mesh_bytes(f, V, F) for f in ("off", "obj", "ply")}
    assert all(fuzz.well_formed(f, b) is True for f, b in good.items())
    off = good["off"].decode().split("\n")
    bad = {
        "vertex line deleted": "\n".join(off[:5] + off[6:]),
        "face arity 2": "\n".join(off[:-3] + ["2 0 1"] + off[-2:]),
        "index out of range": "\n".join(off[:-3] + ["3 0 1 42"] + off[-2:]),
        "nan coordinate": "\n".join(off[:2] + ["nan 0 0"] + off[3:]),
        "non-numeric coordinate": "\n".join(off[:2] + ["0.1 0.u 0"] + off[3:]),
        "face count too large": "\n".join(off[:1] + ["42 81 0"] + off[2:]),
        "truncated": "\n".join(off[:30]),
    }
    for what, text in bad.items():
        assert fuzz.well_formed("off", text.encode()) is False, what
    obj = good["obj"].decode().split("\n")
    assert fuzz.well_formed("obj", "\n".join(obj[1:]).encode()) is False  # a vertex less
    assert fuzz.well_formed("obj", "\n".join(obj[:42]).encode()) is None  # a point cloud
    assert fuzz.well_formed("obj", ("vn 0 0 1\n" + good["obj"].decode()).encode()) is None
    assert fuzz.well_formed("off", b"COFF\n" + good["off"][4:]) is None
    ply = good["ply"].decode().replace("element face 80", "element face 79").encode()
    assert fuzz.well_formed("ply", ply) is False


def test_the_judge():
    case = fuzz.Case("mesh", "x", ("preprocess",), expect="refuse")
    assert fuzz.judge(case, 2, "softmaps: error: bad\n", []) == "refused"
    assert fuzz.judge(case, 0, "", []) == "accepted"
    assert fuzz.judge(case, 0, "warning: odd\n", []) == "warned"
    assert fuzz.judge(case, 2, "softmaps: error: a\nsecond\n", []) == "noisy"
    assert fuzz.judge(case, 2, "softmaps: error: bad\n", ["out.npz"]) == "wrote"
    assert fuzz.judge(case, 1, "softmaps: internal error: KeyError\n", []) == "internal"
    assert fuzz.judge(case, 2, "Traceback (most recent call last):\n", []) == "traceback"
    assert fuzz.judge(case, None, "", []) == "hang"
    assert fuzz.judge(case, -11, "", []) == "crash"
    assert fuzz.judge(case, 2, "usage: softmaps\nsoftmaps: error: argument\n", []) == "usage"
    valid = fuzz.Case("special", "y", ("preprocess",), expect="accept")
    assert fuzz.judge(valid, 2, "softmaps: error: bad\n", []) == "rejected"
    assert fuzz.judge(valid, 0, "", []) == "ok"


def test_zip_bomb_is_what_it_claims(seeds):
    import io
    import zipfile

    _, data = seeds
    bomb = fuzz.zip_bomb(fuzz.seed_arrays(data), 64 << 20)
    info = zipfile.ZipFile(io.BytesIO(bomb)).getinfo("A.npy")
    assert info.file_size > 64 << 20 and len(bomb) < (64 << 20) // 500
    assert np.load(io.BytesIO(fuzz.huge_header()), allow_pickle=False).files == ["A"]
