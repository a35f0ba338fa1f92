"""The package's checked .npz writer and reader (softmaps.npz)."""
import io
import json
import zipfile

import numpy as np
import pytest

from softmaps import MapFileError, ParameterError, StoreError
from softmaps.npz import read_npz, write_npz

FMT = "softmaps.test/1"


@pytest.fixture
def good(tmp_path):
    path = write_npz(tmp_path / "a.npz", {"x": np.arange(4.0), "n": np.int64(3)},
                     {"note": "hi", "nested": {"k": [1, 2]}}, format=FMT)
    return path


def _npz_with_metadata(path, text):
    np.savez(path, x=np.zeros(2), metadata=np.array(text))
    return path


def test_roundtrip_is_plain_and_atomic(good, tmp_path):
    arrays, meta = read_npz(good, format=FMT, required=("x", "n"))
    np.testing.assert_array_equal(arrays["x"], np.arange(4.0))
    assert arrays["n"] == 3 and "metadata" not in arrays
    assert meta == {"note": "hi", "nested": {"k": [1, 2]}, "format": FMT}
    with np.load(good, allow_pickle=False) as z:  # readable without the package
        assert json.loads(str(z["metadata"]))["format"] == FMT
    assert [p.name for p in tmp_path.iterdir()] == ["a.npz"]
    # Several accepted formats.
    assert read_npz(good, format=("other/1", FMT))[1]["format"] == FMT


def test_write_refuses_bad_input(tmp_path):
    with pytest.raises(ParameterError, match=r"\.npz"):
        write_npz(tmp_path / "a.npy", {}, {}, format=FMT)
    with pytest.raises(ParameterError, match="reserved"):
        write_npz(tmp_path / "a.npz", {"metadata": np.zeros(1)}, {}, format=FMT)
    with pytest.raises(ParameterError, match="JSON"):
        write_npz(tmp_path / "a.npz", {}, {"x": object()}, format=FMT)
    assert not list(tmp_path.iterdir())


def _one_line_error(path, error=MapFileError, **kw):
    kw.setdefault("format", FMT)
    with pytest.raises(error) as info:
        read_npz(path, error=error, **kw)
    msg = str(info.value)
    assert msg and "\n" not in msg
    return msg


def test_missing_and_not_zip(tmp_path):
    assert "not found" in _one_line_error(tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip at all")
    assert "not a zip archive" in _one_line_error(tmp_path / "junk.npz")
    (tmp_path / "dir.npz").mkdir()
    assert "not found" in _one_line_error(tmp_path / "dir.npz")


def test_truncated_and_corrupt(good, tmp_path):
    data = good.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) // 2])
    assert "not a readable" in _one_line_error(cut)
    # Flip bytes inside the compressed streams, keeping the zip directory intact.
    bad = bytearray(data)
    for i in range(60, len(bad) - 200, 7):
        bad[i] ^= 0xFF
    (tmp_path / "flip.npz").write_bytes(bytes(bad))
    _one_line_error(tmp_path / "flip.npz")


def test_corrupt_deflate_stream(tmp_path):
    # A valid zip directory whose member's deflate data is garbage: zlib.error inside numpy.
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("x.npy", b"\x93NUMPY" + b"\0" * 400)
    raw = bytearray(buf.getvalue())
    start = raw.index(b"x.npy") + len("x.npy")
    raw[start:start + 20] = b"\xff" * 20
    (tmp_path / "z.npz").write_bytes(bytes(raw))
    assert "not a readable" in _one_line_error(tmp_path / "z.npz")


def test_pickled_entry_refused(tmp_path):
    np.savez(tmp_path / "p.npz", x=np.array([{"a": 1}], dtype=object),
             metadata=np.array(json.dumps({"format": FMT})))
    assert "not a readable" in _one_line_error(tmp_path / "p.npz")


def test_hostile_header(tmp_path):
    # An .npy header announcing an enormous array.
    header = "{'descr': '<f8', 'fortran_order': False, 'shape': (10000000000000,), }"
    header = header + " " * (118 - len(header)) + "\n"
    npy = b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode()
    with zipfile.ZipFile(tmp_path / "h.npz", "w") as zf:
        zf.writestr("x.npy", npy + b"\0" * 64)
        zf.writestr("metadata.npy", b"")
    assert "not a readable" in _one_line_error(tmp_path / "h.npz")


def test_wrong_format_and_missing_entries(good, tmp_path):
    assert "not a known file format" in _one_line_error(good, format="softmaps.other/1")
    msg = _one_line_error(good, required=("x", "y", "z"), what="soft-map file")
    assert "is not a soft-map file (missing y, z)" in msg
    np.savez(tmp_path / "foreign.npz", x=np.zeros(3))
    assert "missing metadata" in _one_line_error(tmp_path / "foreign.npz")
    # The error type is the caller's.
    _one_line_error(tmp_path / "foreign.npz", error=StoreError)


@pytest.mark.parametrize("text, why", [
    ("[]", "not a JSON object"), ("3", "not a JSON object"), ('"s"', "not a JSON object"),
    ("{not json", "not valid JSON"), ("[" * 100_000 + "]" * 100_000, "JSON"),
    ('{"a": ' + "[" * 40 + "]" * 40 + "}", "nested too deeply"),
    ('{"format": 3}', "not a known"),
])
def test_bad_metadata(tmp_path, text, why):
    path = _npz_with_metadata(tmp_path / "m.npz", text)
    assert why in _one_line_error(path)


def test_metadata_not_a_string(tmp_path):
    np.savez(tmp_path / "m.npz", metadata=np.zeros(3))
    assert "not a JSON string" in _one_line_error(tmp_path / "m.npz")
