import warnings

import numpy as np
import pytest

from softmaps import MeshError, ParameterError, load_mesh, make_mesh
from softmaps.cli.main import main
from softmaps.mesh import face_areas, normalize_area, validate_mesh
from conftest import icosphere


@pytest.mark.parametrize("ext", ["off", "obj", "ply", "stl"])
def test_formats_load_and_normalise(tmp_path, ext):
    import trimesh

    V, F = icosphere(2)
    path = tmp_path / f"sphere.{ext}"
    trimesh.Trimesh(V * 3.0, F, process=False).export(path)
    m = load_mesh(path)
    assert m.n_vertices == len(V)  # STL corners are welded back together
    assert m.n_faces == len(F)
    assert m.area == pytest.approx(1.0, rel=1e-12)
    # Some formats store float32 coordinates.
    assert m.scale == pytest.approx(1.0 / np.sqrt(face_areas(V * 3.0, F).sum()), rel=1e-6)


def test_vertex_order_is_kept(tmp_path):
    V, F = icosphere(1)
    path = tmp_path / "s.off"
    import trimesh

    trimesh.Trimesh(V, F, process=False).export(path)
    m = load_mesh(path)
    np.testing.assert_allclose(m.V / m.scale, V, atol=1e-6)
    np.testing.assert_array_equal(m.F, F)


def test_polygons_are_triangulated(tmp_path):
    path = tmp_path / "cube.off"
    path.write_text("OFF\n8 6 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n1 0 1\n1 1 1\n0 1 1\n"
                    "4 0 3 2 1\n4 4 5 6 7\n4 0 1 5 4\n4 1 2 6 5\n4 2 3 7 6\n4 3 0 4 7\n")
    m = load_mesh(path)
    assert m.n_faces == 12 and m.area == pytest.approx(1.0)
    quads = np.array([[0, 1, 2, 3]])
    assert make_mesh(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.]]), quads).n_faces == 2


def _bad(V, F, match, **kw):
    with pytest.raises(MeshError, match=match):
        make_mesh(V, F, **kw)


def test_bad_arrays():
    V, F = icosphere(1)
    _bad(np.zeros((0, 3)), F, "no vertices")
    _bad(V, np.zeros((0, 3), int), "no faces")
    _bad(V, F[:, :2], "at least 3")
    Vn = V.copy()
    Vn[3, 1] = np.nan
    _bad(Vn, F, "NaN or infinite")
    Vi = V.copy()
    Vi[0, 0] = np.inf
    _bad(Vi, F, "NaN or infinite")
    Fo = F.copy()
    Fo[0, 0] = len(V)
    _bad(V, Fo, "out of range")
    Fneg = F.copy()
    Fneg[1, 2] = -1
    _bad(V, Fneg, "out of range")
    _bad(V[:, :2], F, r"shape \(n, 3\)")
    _bad(V, F + 0.5, "not integers")
    _bad(np.zeros_like(V), F, "degenerate")


def test_components_error_and_keep_largest():
    V, F = icosphere(1)
    V2 = np.concatenate([V, V * 0.5 + 5.0])
    F2 = np.concatenate([F, F + len(V)])
    _bad(V2, F2, "2 connected components")
    with pytest.raises(ParameterError, match="keep_largest"):
        make_mesh(V2, F2, keep_largest="yes")
    with pytest.warns(UserWarning, match="largest of 2"):
        m = make_mesh(V2, F2, keep_largest=True)
    assert m.n_vertices == len(V)
    np.testing.assert_array_equal(m.original_index, np.arange(len(V)))


def test_degenerate_and_unreferenced_are_removed_with_warning():
    V, F = icosphere(1)
    Vx = np.concatenate([V, [[9.0, 9.0, 9.0]]])
    Fx = np.concatenate([F, [[0, 0, 1]]])
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        m = make_mesh(Vx, Fx)
    msgs = " ".join(str(w.message) for w in rec)
    assert "1 degenerate faces" in msgs and "1 unreferenced vertices" in msgs
    assert m.n_vertices == len(V) and m.n_faces == len(F)


def test_validate_and_normalise_results_are_named():
    V, F = icosphere(1)
    # Vertex 0 unreferenced: every later vertex moves down by one.
    Vx = np.concatenate([[[7.0, 7.0, 7.0]], V])
    with pytest.warns(UserWarning, match="unreferenced"):
        res = validate_mesh(Vx, F + 1)
    np.testing.assert_array_equal(res.kept, np.arange(1, len(V) + 1))
    np.testing.assert_array_equal(res.F, F)
    np.testing.assert_array_equal(res.V, V)
    Vn, s = normalize_area(res.V * 2.0, res.F)
    assert s == pytest.approx(0.5 / np.sqrt(face_areas(V, F).sum()))
    assert face_areas(Vn, res.F).sum() == pytest.approx(1.0)
    assert normalize_area(V, F).scale == pytest.approx(s * 2.0)


def test_file_errors(tmp_path):
    with pytest.raises(MeshError, match="not found"):
        load_mesh(tmp_path / "missing.off")
    (tmp_path / "x.xyzw").write_text("1 2 3\n")
    with pytest.raises(MeshError, match="unknown mesh format"):
        load_mesh(tmp_path / "x.xyzw")
    (tmp_path / "bad.off").write_text("this is not an OFF file\n")
    with pytest.raises(MeshError):
        load_mesh(tmp_path / "bad.off")
    (tmp_path / "empty.obj").write_text("# nothing\n")
    with pytest.raises(MeshError, match="no vertices|no faces"):
        load_mesh(tmp_path / "empty.obj")
    (tmp_path / "lines.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\n")
    # A file of lines only is a point cloud (of far too few points here).
    with pytest.raises(MeshError, match="point cloud has 3 points"):
        load_mesh(tmp_path / "lines.obj")


def test_cli_bad_input_is_one_line_exit_2(tmp_path, capsys):
    (tmp_path / "ok.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    code = main(["map", str(tmp_path / "missing.off"), str(tmp_path / "ok.off"), "-q",
                 "-o", str(tmp_path / "m.npz")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("softmaps: error:") and "not found" in err[0]
    assert not (tmp_path / "m.npz").exists()


def _one_line(exc_info, name):
    msg = str(exc_info.value)
    assert "\n" not in msg and name in msg, msg


@pytest.mark.parametrize("factor", [1e150, 1e-150, 1e300, 1e-300])
def test_huge_and_tiny_meshes_are_measured_without_overflow(factor):
    V, F = icosphere(2)
    ref = make_mesh(V, F)
    m = make_mesh(V * factor, F)
    assert m.n_faces == ref.n_faces  # no face is "degenerate" because of the scale
    np.testing.assert_allclose(m.V, ref.V, rtol=0, atol=1e-14)
    assert m.scale * factor == pytest.approx(ref.scale, rel=1e-12)


def test_power_of_two_scale_and_translation_are_exact():
    V, F = icosphere(2)
    ref = make_mesh(V, F)
    np.testing.assert_array_equal(make_mesh(V * 2.0**600, F).V, ref.V)
    # Coordinates on a binary grid: a translation by 1e12 (or 2**40) is exact, and so is the
    # centring, so the mesh (and everything computed from it) is bit for bit the same.
    Vg = np.round(V * 2**12) / 2**8
    grid = make_mesh(Vg, F)
    for offset in (1e12, -(2.0**40), np.array([3e11, -7e11, 1e12])):
        moved = make_mesh(Vg + offset, F)
        np.testing.assert_array_equal(moved.V, grid.V)
        assert moved.scale == grid.scale
        np.testing.assert_array_equal(moved.center, grid.center + offset)
    # Off the grid, a 1e12 offset rounds the input itself (to ~1e-4); the mesh follows it.
    np.testing.assert_allclose(make_mesh(V + 1e12, F).V, ref.V, atol=1e-3)


def test_translated_meshes_give_the_same_map():
    import softmaps

    V, F = icosphere(2)
    Vg = np.round(V * 2**12) / 2**8
    kw = dict(n_patches=6, n_eigs=20)
    a = softmaps.soft_map((Vg, F), (Vg[:, [1, 0, 2]], F), **kw)
    b = softmaps.soft_map((Vg + 1e12, F), (Vg[:, [1, 0, 2]] - 1e12, F), **kw)
    np.testing.assert_array_equal(a.A, b.A)


def test_center_and_scale_give_back_the_input():
    V, F = icosphere(2)
    V = V * 3.0 + [10.0, -4.0, 0.5]
    m = make_mesh(V, F)
    np.testing.assert_allclose(m.V / m.scale + m.center, V, atol=1e-12)
    np.testing.assert_allclose(m.center, (V.min(0) + V.max(0)) / 2)
    lo, hi = m.V.min(0), m.V.max(0)
    np.testing.assert_allclose(lo + hi, 0.0, atol=1e-15)  # the box is centred


def test_coordinates_at_the_float_limits():
    V, F = icosphere(2)
    Vx = V.copy()
    Vx[:, 0] = 1e308  # a flat, doubly covered disc once centred
    with pytest.warns(UserWarning, match="degenerate faces"):  # the rim's edge-on faces
        m = make_mesh(Vx, F)
    assert np.isfinite(m.V).all() and (m.V[:, 0] == 0).all()
    assert m.area == pytest.approx(1.0, rel=1e-12)
    m = make_mesh(V * 1.7e308, F)  # extent beyond the float range, centre at the origin
    np.testing.assert_allclose(m.V, make_mesh(V, F).V, atol=1e-14)
    with pytest.raises(MeshError, match="too large or too small to rescale") as info:
        make_mesh(V * 1e-320, F, name="subnormal")
    _one_line(info, "subnormal")


def test_trimesh_objects_are_accepted_as_meshes():
    import trimesh

    import softmaps
    from softmaps.mesh import as_mesh

    V, F = icosphere(2)
    tm = trimesh.Trimesh(V * 2.0, F, process=False)
    m = as_mesh(tm, name="sphere")
    ref = make_mesh(V * 2.0, F)
    np.testing.assert_array_equal(m.V, ref.V)
    np.testing.assert_array_equal(m.F, ref.F)
    assert m.name == "sphere"
    assert softmaps.preprocess(tm, 6, n_eigs=20).mesh.n_vertices == len(V)
    with pytest.raises(MeshError, match="trimesh.Scene") as info:
        as_mesh(trimesh.Scene([tm]), name="scene")
    _one_line(info, "scene")
    assert as_mesh(trimesh.PointCloud(V)).kind == "points"  # see tests/test_pointcloud.py
    with pytest.raises(MeshError, match="trimesh.Trimesh, got int"):
        as_mesh(3)


def test_array_input_kinds():
    V, F = icosphere(1)
    _bad(V, np.zeros((0, 3), int), r"no faces \(a point cloud: pass the \(n, 3\) array")
    _bad(V.astype(complex), F, "real-valued")
    _bad(V.astype(str), F, "real-valued")
    _bad(V, F.astype(str), "not integers")
    _bad(V, F.astype(bool), "not integers")


def test_validation_errors_of_files_name_the_path(tmp_path):
    import trimesh

    V, F = icosphere(1)
    two = trimesh.Trimesh(np.concatenate([V, V + 5.0]), np.concatenate([F, F + len(V)]),
                          process=False)
    path = tmp_path / "two.off"
    two.export(path)
    with pytest.raises(MeshError, match="2 connected components") as info:
        load_mesh(path)
    _one_line(info, str(path))
    with pytest.warns(UserWarning, match="largest of 2"):
        assert load_mesh(path, keep_largest=True).name == "two.off"
