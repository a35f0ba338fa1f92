"""Map files as inputs: hostile or damaged files, maps tied to their meshes by content, and
results that say when they carry no correspondence."""
from __future__ import annotations

import dataclasses
import io
import json
import os
import warnings
import zipfile

import numpy as np
import pytest

from softmaps import MapFileError, soft_map
from softmaps.cli.example import write_off
from softmaps.cli.main import main
from softmaps.mesh import load_mesh
from softmaps.pipeline import result_notes
from softmaps.softmap import SoftMap, mesh_digest
from softmaps.transfer import transfer_segmentation, transfer_vertex_function


@pytest.fixture(scope="module")
def case(tmp_path_factory, pair):
    """The example pair as OFF files, the meshes read back, and a 10-patch map saved."""
    d = tmp_path_factory.mktemp("inputs")
    paths = [d / "a.off", d / "b.off"]
    for path, m in zip(paths, pair):
        write_off(path, m.V, m.F)
    src, tgt = load_mesh(paths[0]), load_mesh(paths[1])
    sm = soft_map(src, tgt, 10)
    sm.save(d / "map.npz")
    return dict(dir=d, source_path=paths[0], target_path=paths[1], source=src, target=tgt,
                sm=sm, map=d / "map.npz")


def _entries(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _rewrite(case, tmp_path, name="bad.npz", **changes):
    data = _entries(case["map"])
    for k, v in changes.items():
        data[k] = v
    np.savez_compressed(tmp_path / name, **data)
    return tmp_path / name


def _refused(path, *contains):
    with pytest.raises(MapFileError) as info:
        SoftMap.load(path)
    msg = str(info.value)
    assert msg and "\n" not in msg
    for text in contains:
        assert text in msg, msg
    return msg


# -- damaged and hostile files -----------------------------------------------------------

def _without_clock(value, key=""):
    """``value`` with every number of seconds set to 0 (so that its file's bytes, and where a
    seeded flip lands in them, do not depend on how fast the map was computed)."""
    if isinstance(value, dict):
        return {k: _without_clock(v, k) for k, v in value.items()}
    if isinstance(value, list):
        return [_without_clock(v, key) for v in value]
    return 0.0 if isinstance(value, float) and "seconds" in key else value


def test_single_byte_flips(case, tmp_path):
    sm = case["sm"]
    sm = dataclasses.replace(sm, timings={k: 0.0 for k in sm.timings},
                             metadata=_without_clock(sm.metadata))
    sm.save(tmp_path / "clockless.npz")
    raw = (tmp_path / "clockless.npz").read_bytes()
    rng = np.random.default_rng(1)
    refused = 0
    for k, pos in enumerate(rng.choice(len(raw), size=40, replace=False)):
        bad = bytearray(raw)
        bad[pos] = (bad[pos] + 1 + int(rng.integers(255))) % 256
        path = tmp_path / f"flip{k}.npz"
        path.write_bytes(bytes(bad))
        try:
            back = SoftMap.load(path)
        except MapFileError as exc:
            assert "\n" not in str(exc)
            refused += 1
            continue
        # A flip the format cannot notice (a timestamp, a name's padding) changed nothing.
        np.testing.assert_array_equal(back.A, case["sm"].A)
    assert refused >= 30


@pytest.mark.parametrize("text, why", [
    ("[]", "not a JSON object"), ("3", "not a JSON object"),
    ('{"format": "softmaps.softmap/1", "x": ' + "[" * 5000 + "]" * 5000 + "}", "nested"),
], ids=["list", "number", "deep"])
def test_metadata_not_an_object(case, tmp_path, text, why):
    _refused(_rewrite(case, tmp_path, metadata=np.array(text)), why)


@pytest.mark.parametrize("entry, value, why", [
    ("A", np.full((10, 10), "0.01"), "A is not a 2-d real array"),
    ("A", np.zeros((10, 10), dtype=[("a", "<f8")]), "not a plain numeric"),
    ("A", np.full((10, 10), 0.01 + 0j), "A is not a 2-d real array"),
    ("lambda_", np.array([1.0, 2.0]), "lambda_ is not a real scalar"),
    ("lambda_", np.array("1.0"), "lambda_ is not a real scalar"),
    ("lambda_", np.array(-1.0), "lambda_ must be >= 0"),
    ("lambda_", np.array(np.inf), "lambda_ must be finite"),
    ("source_n_vertices", np.array([3, 4]), "source_n_vertices is not a integer scalar"),
    ("source_n_vertices", np.array("2908"), "source_n_vertices is not a integer scalar"),
    ("target_n_faces", np.array(-3), "target_n_faces must be >= 0"),
    ("beta", np.array(-1e-3), "beta must be >= 0"),
    ("E_cont", np.array(np.inf), "E_cont must be finite"),
])
def test_wrong_dtypes_and_scalars(case, tmp_path, entry, value, why):
    _refused(_rewrite(case, tmp_path, **{entry: value}), why)


def test_out_of_range_patches(case, tmp_path):
    d = _entries(case["map"])
    centers = d["target_centers"].copy()
    centers[0] = 10**9
    _refused(_rewrite(case, tmp_path, target_centers=centers), "centres are not vertices")
    centers = d["source_centers"].copy()
    centers[1] = centers[0]
    _refused(_rewrite(case, tmp_path, source_centers=centers), "not distinct")
    centers = d["source_centers"].copy()
    centers[0] = int(np.flatnonzero(d["source_labels"] == 1)[0])
    _refused(_rewrite(case, tmp_path, source_centers=centers), "do not lie in their own")
    edges = d["source_edges"].copy()
    edges[0] = (0, 10)
    _refused(_rewrite(case, tmp_path, source_edges=edges), "source patch graph")
    edges[0] = (3, 3)
    _refused(_rewrite(case, tmp_path, source_edges=edges), "source patch graph")
    labels = d["target_labels"].copy()
    labels[5] = -1
    _refused(_rewrite(case, tmp_path, target_labels=labels), "labels do not match")


def test_non_finite_values(case, tmp_path):
    d = _entries(case["map"])
    areas = d["source_areas"].copy()
    areas[2] = np.nan
    _refused(_rewrite(case, tmp_path, source_areas=areas), "source_areas has non-finite")
    lengths = d["target_lengths"].copy()
    lengths[0] = np.inf
    _refused(_rewrite(case, tmp_path, target_lengths=lengths), "non-finite")
    phi = d["phi"].copy()
    phi[0, 0] = np.nan
    _refused(_rewrite(case, tmp_path, phi=phi), "phi has non-finite")


def test_metadata_fields(case, tmp_path):
    meta = json.loads(str(_entries(case["map"])["metadata"]))
    for key, value, why in (("gap", float("nan"), "gap"), ("gap", -1.0, "gap"),
                            ("source_digest", "abc", "SHA-256"), ("notes", "uniform", "notes"),
                            ("notes", [1], "notes"), ("timings", {"solve": "1"}, "timings")):
        text = json.dumps(dict(meta, **{key: value}))
        _refused(_rewrite(case, tmp_path, metadata=np.array(text)), why)


def test_foreign_and_special_files(case, tmp_path):
    npy = tmp_path / "a.npz"
    np.save(tmp_path / "a.npy", case["sm"].A)
    os.replace(tmp_path / "a.npy", npy)
    _refused(npy, "not a zip archive")
    _refused(tmp_path, "is a folder, not a regular file")
    if hasattr(os, "mkfifo"):
        os.mkfifo(tmp_path / "pipe.npz")
        _refused(tmp_path / "pipe.npz", "FIFO")
    if os.path.exists("/dev/zero"):
        _refused("/dev/zero", "is a device")


def test_huge_header_and_zip_bomb(case, tmp_path, monkeypatch):
    import softmaps.npz as npz

    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (10**13,)})
    data = _entries(case["map"])
    path = tmp_path / "huge.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for k, v in data.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, v)
            zf.writestr(f"{k}.npy", header.getvalue() if k == "A" else buf.getvalue())
    _refused(path, "A.npy declares 10000000000000 elements of float64 (80.0 TB)")
    # 80 MB of zeros as phi, a file of well under 1 MB, against a budget floor of 16 MiB
    # (the real floor is tested in test_npz).
    monkeypatch.setattr(npz, "MIN_BUDGET", 2**24)
    n = 2000
    bomb = tmp_path / "bomb.npz"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as zf:
        for k, v in data.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, v)
            if k != "phi":
                zf.writestr(f"{k}.npy", buf.getvalue())
                continue
            with zf.open("phi.npy", "w", force_zip64=True) as fh:
                h = io.BytesIO()
                np.lib.format.write_array_header_1_0(
                    h, {"descr": "<f8", "fortran_order": False, "shape": (n, n // 2 * 5)})
                fh.write(h.getvalue())
                for _ in range(5):
                    fh.write(bytes(8 * n * n // 2))
    assert bomb.stat().st_size < 10**6
    _refused(bomb, "would take 80.1 MB once read, more than the 16.8 MB allowed")


# -- maps tied to their meshes -----------------------------------------------------------

def test_digests_recorded_and_checked(case, tmp_path):
    sm = case["sm"]
    assert sm.source_digest == mesh_digest(case["source"])
    assert sm.target_digest == mesh_digest(load_mesh(case["target_path"]))
    back = SoftMap.load(case["map"])
    assert (back.source_digest, back.target_digest) == (sm.source_digest, sm.target_digest)
    sm.check_meshes(case["source"], case["target"])
    # Same counts, other coordinates: another pose of the same template, say.
    moved = dataclasses.replace(case["target"], V=case["target"].V * (1 + 1e-12))
    assert mesh_digest(moved) != sm.target_digest
    with pytest.raises(MapFileError, match="is not the target mesh the map was computed on "
                                           r"\(digest [0-9a-f]{12}, the map's") as info:
        sm.check_meshes(case["source"], moved, target_name="moved.off")
    assert str(info.value).startswith("moved.off is not") and "--allow-other-mesh" in str(
        info.value)
    sm.check_meshes(case["source"], moved, allow_other_mesh=True)
    with pytest.raises(MapFileError, match="swapped"):
        sm.check_meshes(case["target"], case["source"])
    # The override never lets other counts through.
    with pytest.raises(MapFileError, match="vertices"):
        sm.check_meshes(case["target"], case["target"], allow_other_mesh=True)


def test_files_without_digests_fall_back_to_counts(case, tmp_path):
    meta = json.loads(str(_entries(case["map"])["metadata"]))
    del meta["source_digest"], meta["target_digest"]
    old = SoftMap.load(_rewrite(case, tmp_path, metadata=np.array(json.dumps(meta))))
    assert old.source_digest is None and old.target_digest is None
    moved = dataclasses.replace(case["target"], V=case["target"].V * 1.5)
    old.check_meshes(case["source"], moved)  # counts agree: accepted, as before digests
    with pytest.raises(MapFileError, match="target mesh"):
        old.check_meshes(case["source"], case["source"])


def test_transfer_and_point_map_check_the_mesh(case):
    sm, src, tgt = case["sm"], case["source"], case["target"]
    moved = dataclasses.replace(src, V=src.V + 1e-9)
    values = src.V[:, 0]
    with_areas = transfer_vertex_function(sm, values, mesh=src)
    np.testing.assert_allclose(
        with_areas, transfer_vertex_function(sm, values, weights=src.vertex_areas()))
    with pytest.raises(MapFileError, match="not the source mesh"):
        transfer_vertex_function(sm, values, mesh=moved)
    transfer_vertex_function(sm, values, mesh=moved, allow_other_mesh=True)
    seg = (tgt.V[:, 1] > 0).astype(np.int64)
    with pytest.raises(MapFileError, match="not the target mesh"):
        transfer_segmentation(sm, seg, "backward", mesh=dataclasses.replace(tgt, V=-tgt.V))
    assert transfer_segmentation(sm, seg, "backward", mesh=tgt).labels.shape == (
        src.n_vertices,)
    with pytest.raises(MapFileError, match="not the target mesh"):
        sm.point_map(method="frechet", mesh=dataclasses.replace(tgt, V=tgt.V * 2))


def _fails(capsys, argv, contains):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert contains in err, err


def test_cli_view_and_evaluate_refuse_another_mesh(case, tmp_path, capsys):
    pytest.importorskip("plotly")
    mp, src = str(case["map"]), str(case["source_path"])
    other = tmp_path / "other.off"
    t = case["target"]
    V = t.V.copy()
    V[0] += 1e-3  # one vertex moved: same counts, other content
    write_off(other, V, t.F)
    assert (load_mesh(other).n_vertices, load_mesh(other).n_faces) == (t.n_vertices, t.n_faces)
    out = tmp_path / "v.html"
    _fails(capsys, ["view", mp, src, str(other), "-o", str(out)],
           "is not the target mesh the map was computed on")
    gt = tmp_path / "gt.vts"
    gt.write_text("1\n2\n3\n")
    _fails(capsys, ["evaluate", mp, "--source-gt", str(gt), "--target-gt", str(gt),
                    "--source", src, "--target", str(other)], "is not the target mesh")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gt.vts", "other.off"]
    assert main(["evaluate", mp, "--source-gt", str(gt), "--target-gt", str(gt),
                 "--source", src, "--target", str(other), "--allow-other-mesh"]) == 0
    assert "E_av" in capsys.readouterr().out


def test_cli_view_writes_nothing_on_error(case, tmp_path, capsys):
    pytest.importorskip("plotly")
    mp, src, tgt = str(case["map"]), str(case["source_path"]), str(case["target_path"])
    copy = tmp_path / "map.npz"
    copy.write_bytes(case["map"].read_bytes())
    before = copy.read_bytes()
    link = tmp_path / "link.html"
    link.symlink_to(copy)
    _fails(capsys, ["view", str(copy), src, tgt, "-o", str(link)], "would overwrite")
    png = tmp_path / "p.png"
    png.symlink_to(copy)
    _fails(capsys, ["view", str(copy), src, tgt, "-o", str(tmp_path / "v.html"), "--png",
                    str(png)], "would overwrite")
    png.unlink()
    assert copy.read_bytes() == before
    # A failure while drawing the panel leaves neither the page nor the panel behind.
    import softmaps.viz.figures as figures

    def broken(*args, **kwargs):
        raise MapFileError("panel failed")

    mp_patch = pytest.MonkeyPatch()
    mp_patch.setattr(figures, "plot_panel", broken)
    try:
        _fails(capsys, ["view", mp, src, tgt, "-o", str(tmp_path / "v.html"), "--png",
                        str(tmp_path / "p.png")], "panel failed")
    finally:
        mp_patch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.html", "map.npz"]


# -- results that say when they carry nothing ------------------------------------------

def test_uniform_fixed_map_is_warned_about_and_recorded(shapes10, tmp_path):
    with pytest.warns(RuntimeWarning, match="the map is uniform") as rec:
        m = soft_map(*shapes10, lam=1e6, refine=0, output=tmp_path / "m.npz")
    assert len([w for w in rec if "uniform" in str(w.message)]) == 1
    assert "smaller lambda (--lambda)" in m.notes[0] and m.status == "optimal"
    back = SoftMap.load(tmp_path / "m.npz")
    assert back.notes == m.notes and "note" in back.summary()


def test_lambda_star_zero(shapes10):
    flat = [dataclasses.replace(s, descriptor=np.ones_like(s.descriptor)) for s in shapes10]
    with pytest.warns(RuntimeWarning, match=r"lambda\* = 0") as rec:
        m = soft_map(*flat)
    assert len([w for w in rec if "lambda* = 0" in str(w.message)]) == 1
    assert m.lambda_star == 0 and "descriptors do not tell the patches apart" in m.notes[0]
    np.testing.assert_allclose(m.A, 1 / m.A.size)


def test_an_informative_map_has_no_notes(case):
    assert case["sm"].notes == [] and case["sm"].metadata["notes"] == []
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        SoftMap.load(case["map"])


def test_result_notes_rules():
    assert result_notes(6.0, "scaled", 100.0, 500.0, 1e-3, 1.0) == []
    assert "beta = 1 makes sharpness outweigh" in result_notes(1.005, "scaled", 1.0, 5.0,
                                                                1.0, 1.0)[0]
    assert "nearly uniform" in result_notes(1.005, "auto", 5.0, 5.0, 1.0, 1.0)[0]
    assert result_notes(1.005, "auto", 5.0, 5.0, 0.5, 1.0) == []
    assert "lambda_scale" in result_notes(1.0, "scaled", 1.0, 5.0, 0.0, 1.0)[0]
    assert "descriptors" in result_notes(1.0, "fixed", 1.0, None, 0.0, 0.0)[0]
    assert "beta" in result_notes(1.0, "auto", 0.0, 0.0, float("inf"), 1.0)[0]


@pytest.mark.data
def test_faust_pose_with_the_same_counts_is_refused(shared_data):
    from softmaps.patches import Patches

    d = shared_data / "faust_r5k" / "meshes"
    m10, m15 = load_mesh(d / "tr_reg_010.off"), load_mesh(d / "tr_reg_015.off")
    assert (m10.n_vertices, m10.n_faces) == (m15.n_vertices, m15.n_faces)
    one = Patches(labels=np.zeros(m10.n_vertices, np.int64), centers=np.array([0]),
                  areas=np.array([1.0]), edges=np.zeros((0, 2), np.int64), lengths=np.zeros(0))
    sm = SoftMap(A=np.ones((1, 1)), lambda_=0.0, mode="auto", beta=0.0, E_phi=0.0, E_cont=0.0,
                 E_s=1.0, source_patches=one, target_patches=one, phi=np.zeros((1, 1)),
                 source_n_vertices=m10.n_vertices, source_n_faces=m10.n_faces,
                 target_n_vertices=m10.n_vertices, target_n_faces=m10.n_faces,
                 metadata=dict(source_digest=mesh_digest(m10), target_digest=mesh_digest(m10)))
    sm.check_meshes(m10, m10)
    with pytest.raises(MapFileError, match="tr_reg_015.off is not the target mesh"):
        sm.check_meshes(m10, m15, target_name="tr_reg_015.off")
