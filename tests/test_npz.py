"""The package's checked .npz writer and reader (softmaps.npz)."""
import io
import json
import os
import tracemalloc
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
    assert "is a folder, not a regular file" in _one_line_error(tmp_path / "dir.npz")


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
    msg = _one_line_error(tmp_path / "h.npz")
    assert "x.npy declares 10000000000000 elements of float64 (80.0 TB) but holds 64" in msg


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
    ("{not json", "not valid JSON"), ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ('{"a": ' + "[" * 40 + "]" * 40 + "}", "nested too deeply"),
    ('{"format": 3}', "not a known"), ('{"n": ' + "1" * 5000 + "}", "not valid JSON"),
], ids=["list", "number", "string", "broken", "deep", "deeper-than-allowed", "format",
        "long-int"])
def test_bad_metadata(tmp_path, text, why):
    path = _npz_with_metadata(tmp_path / "m.npz", text)
    assert why in _one_line_error(path)


def test_metadata_not_a_string(tmp_path):
    np.savez(tmp_path / "m.npz", metadata=np.zeros(3))
    assert "not a JSON string" in _one_line_error(tmp_path / "m.npz")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
def test_fifo_refused_without_blocking(tmp_path):
    os.mkfifo(tmp_path / "pipe.npz")
    # No writer ever opens the FIFO: a blocking open or read would hang here.
    assert "is a FIFO (named pipe), not a regular file" in _one_line_error(tmp_path / "pipe.npz")


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero")
def test_device_refused():
    assert "is a device, not a regular file" in _one_line_error("/dev/zero")


def test_odd_paths(tmp_path):
    assert "file name too long" in _one_line_error(tmp_path / ("x" * 300 + ".npz"))
    assert "cannot read" in _one_line_error("a\0b.npz")
    msg = _one_line_error(tmp_path / "new\nline.npz")
    assert "new\\nline.npz" in msg


def _zip(path, members, method=zipfile.ZIP_DEFLATED):
    with zipfile.ZipFile(path, "w", method) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def _npy(a):
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.asarray(a), allow_pickle=False)
    return buf.getvalue()


def test_zip_bomb_refused_before_reading(tmp_path):
    # 300 MB of zeros declared honestly: a file of about 300 kB.
    n = 300 * 10**6 // 8
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False,
                                                  "shape": (n,)})
    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("x.npy", "w", force_zip64=True) as fh:
            fh.write(header.getvalue())
            chunk = bytes(2**24)
            left = n * 8
            while left:
                fh.write(chunk[:min(left, len(chunk))])
                left -= min(left, len(chunk))
        zf.writestr("metadata.npy", _npy(np.array(json.dumps({"format": FMT}))))
    assert path.stat().st_size < 2 * 10**6
    tracemalloc.start()
    try:
        msg = _one_line_error(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert "would take 300.0 MB once read, more than the" in msg
    assert peak < 20 * 10**6  # nothing of the 300 MB was allocated


def test_expansion_budget_scales_with_the_file(tmp_path, monkeypatch):
    import softmaps.npz as npz

    path = write_npz(tmp_path / "z.npz", {"x": np.zeros(10**5)}, {}, format=FMT)
    monkeypatch.setattr(npz, "MIN_BUDGET", 1000)
    assert "more than the" in _one_line_error(path)
    monkeypatch.setattr(npz, "MAX_EXPANSION", 10**4)
    assert read_npz(path, format=FMT)[0]["x"].shape == (10**5,)


def test_zip_directory_lies(tmp_path):
    path = write_npz(tmp_path / "a.npz", {"x": np.arange(1000.0)}, {}, format=FMT)
    raw = bytearray(path.read_bytes())
    # The central directory record of x.npy (the first member) claims 2 GiB uncompressed.
    cd = raw.index(b"PK\x01\x02")
    raw[cd + 24:cd + 28] = (2**31).to_bytes(4, "little")
    (tmp_path / "lie.npz").write_bytes(bytes(raw))
    assert "x.npy claims 2.1 GB from" in _one_line_error(tmp_path / "lie.npz")
    # A smaller lie within the ratio: the member's data ends before the size claimed.
    raw[cd + 24:cd + 28] = (9000).to_bytes(4, "little")
    (tmp_path / "lie2.npz").write_bytes(bytes(raw))
    assert "but holds" in _one_line_error(tmp_path / "lie2.npz")


@pytest.mark.parametrize("members, why", [
    ({"x.npy": _npy(np.zeros(3)), "notes.txt": b"hi"}, "notes.txt is not an .npy array"),
    ({"x.npy": _npy(np.zeros(3)).replace(b"\x01\x00", b"\x03\x00", 1)}, "version 3.0"),
    ({"x.npy": _npy(np.zeros(2, dtype=[("a", "<f8")]))}, "not a plain numeric or text"),
    ({"x.npy": _npy(np.zeros(2, dtype="datetime64[s]"))}, "not a plain numeric or text"),
    ({"x.npy": _npy(np.zeros(3))[:-8]}, "declares 3 elements of float64 (24 bytes) but holds 16"),
    ({"x.npy": _npy(np.zeros(3)) + b"\0" * 8}, "but holds 32 bytes"),
    ({"x.npy": b"\x93NUMPY\x01\x00\x10\x00{'descr': '<f8'}"}, "not a readable"),
    ({"x.npy": b"\x93NUMPY\x01\x00" + b"\xff\xff" + b"(" * 65535}, "not a readable"),
    # A header Python cannot parse, which NumPy then tokenizes (TokenError, not ValueError).
    ({"x.npy": b"\x93NUMPY\x01\x00\x1f\x00{'descr': ('<f8', 'shape': (3,\n"},
     "not a readable"),
    # A Python 2 header (3L) that NumPy would repair with a warning: refused.
    ({"x.npy": b"\x93NUMPY\x01\x00\x39\x00{'descr': '<f8', 'fortran_order': False, "
               b"'shape': (3L,)}\n" + bytes(24)}, "not a readable"),
])
def test_bad_members(tmp_path, members, why):
    members = dict(members, **{"metadata.npy": _npy(np.array(json.dumps({"format": FMT})))})
    assert why in _one_line_error(_zip(tmp_path / "m.npz", members))


def test_unsupported_compression_and_duplicates(tmp_path):
    meta = _npy(np.array(json.dumps({"format": FMT})))
    path = _zip(tmp_path / "b.npz", {"x.npy": _npy(np.zeros(3)), "metadata.npy": meta},
                method=zipfile.ZIP_BZIP2)
    assert "compression method 12" in _one_line_error(path)
    with pytest.warns(UserWarning, match="Duplicate name"):
        path = _zip(tmp_path / "d.npz", {"metadata.npy": meta})
        with zipfile.ZipFile(path, "a") as zf:
            zf.writestr("metadata.npy", meta)
    assert "occurs twice" in _one_line_error(path)


def test_plain_entries_read_back(tmp_path):
    arrays = {"f": np.asfortranarray(np.arange(6.0).reshape(2, 3)),
              "big": np.arange(4, dtype=">i4"), "b": np.array([True, False]),
              "c": np.array([1 + 2j]), "s": np.array(["ab", "c"]), "e": np.zeros((0, 2))}
    path = write_npz(tmp_path / "p.npz", arrays, {}, format=FMT)
    back, _ = read_npz(path, format=FMT)
    for k, v in arrays.items():
        np.testing.assert_array_equal(back[k], v)
        assert back[k].dtype == v.dtype and back[k].shape == v.shape


def test_every_single_byte_flip_is_one_line_or_the_same_data(good):
    data = good.read_bytes()
    rng = np.random.default_rng(0)
    ref = read_npz(good, format=FMT)
    for k, pos in enumerate(rng.choice(len(data), size=120, replace=False)):
        bad = bytearray(data)
        bad[pos] ^= 1 << int(rng.integers(8))
        path = good.with_name(f"flip{k}.npz")
        path.write_bytes(bytes(bad))
        try:
            arrays, meta = read_npz(path, format=FMT)
        except MapFileError as exc:
            assert str(exc) and "\n" not in str(exc)
            continue
        # A flip the zip format does not notice (a name's case, a timestamp...) left the
        # contents as they were: the CRC of every member still held.
        assert meta == ref[1]
        assert all(np.array_equal(arrays[k], ref[0][k]) for k in ref[0])
