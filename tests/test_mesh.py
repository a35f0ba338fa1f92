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
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    with pytest.raises(MeshError, match="unknown mesh format"):
        load_mesh(tmp_path / "x.xyz")
    (tmp_path / "bad.off").write_text("this is not an OFF file\n")
    with pytest.raises(MeshError):
        load_mesh(tmp_path / "bad.off")
    (tmp_path / "empty.obj").write_text("# nothing\n")
    with pytest.raises(MeshError, match="no vertices|no faces"):
        load_mesh(tmp_path / "empty.obj")
    (tmp_path / "lines.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\n")
    # A file of lines only has no triangles to make a surface of.
    with pytest.raises(MeshError, match="no vertices|no faces"):
        load_mesh(tmp_path / "lines.obj")


def test_cli_bad_input_is_one_line_exit_2(tmp_path, capsys):
    (tmp_path / "ok.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    code = main(["map", str(tmp_path / "missing.off"), str(tmp_path / "ok.off"), "-q",
                 "-o", str(tmp_path / "m.npz")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("softmaps: error:") and "not found" in err[0]
    assert not (tmp_path / "m.npz").exists()
