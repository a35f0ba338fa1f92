"""Mesh and ground-truth files checked against their own structure (softmaps.mesh_files)."""
import os
import random
import re
import stat
import sys
import time
import warnings

import numpy as np
import pytest

from softmaps import MeshError, ParameterError, load_mesh
from softmaps._files import show_path
from softmaps.evaluate import read_map, read_vts
from softmaps.mesh_files import read_mesh_file
from conftest import icosphere

TRI = "OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 2 3\n"


def one_line_error(exc, path, match, fn=read_mesh_file, *args):
    """``fn(path, *args)`` raises ``exc`` matching ``match``, on one line naming ``path``."""
    with pytest.raises(exc, match=match) as info:
        fn(path, *args)
    msg = str(info.value)
    assert "\n" not in msg and show_path(path) in msg, msg
    return msg


def write(tmp_path, name, data):
    path = tmp_path / name
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    return path


def ply_bytes(fmt, V, faces, count="uchar", index="int", extra_header=""):
    head = (f"ply\nformat {fmt} 1.0\nelement vertex {len(V)}\nproperty float x\n"
            f"property float y\nproperty float z\n{extra_header}element face {len(faces)}\n"
            f"property list {count} {index} vertex_indices\nend_header\n")
    if fmt == "ascii":
        body = "".join(" ".join(map(str, v)) + "\n" for v in V)
        body += "".join(f"{len(f)} " + " ".join(map(str, f)) + "\n" for f in faces)
        return (head + body).encode()
    e = "<" if fmt == "binary_little_endian" else ">"
    code = {"uchar": "u1", "int": "i4", "uint": "u4", "ushort": "u2"}
    body = np.asarray(V, dtype=e + "f4").tobytes()
    for f in faces:
        body += np.array([len(f)], e + code[count]).tobytes()
        body += np.array(f, e + code[index]).tobytes()
    return head.encode() + body


# --- valid files --------------------------------------------------------------------------


@pytest.mark.parametrize("name, kw", [("a.off", {}), ("a.obj", {}),
                                      ("a.ply", {"encoding": "binary"}),
                                      ("b.ply", {"encoding": "ascii"})])
def test_files_read_as_trimesh_reads_them(tmp_path, name, kw):
    import trimesh

    V, F = icosphere(2)
    path = tmp_path / name
    trimesh.Trimesh(V * 3.0, F, process=False).export(path, **kw)
    Vr, Fr = read_mesh_file(path)
    ref = trimesh.load(path, process=False, force="mesh", maintain_order=True)
    np.testing.assert_array_equal(Vr, ref.vertices)
    np.testing.assert_array_equal(Fr, F)


@pytest.mark.parametrize("file_type", ["stl", "stl_ascii"])
def test_stl_corners_are_welded_in_order_of_appearance(tmp_path, file_type):
    import trimesh

    V, F = icosphere(2)
    path = tmp_path / "a.stl"
    trimesh.Trimesh(V, F, process=False).export(path, file_type=file_type)
    Vr, Fr = read_mesh_file(path)
    assert Vr.shape == V.shape and Fr.shape == F.shape
    np.testing.assert_allclose(Vr[Fr], V[F], atol=1e-6)  # float32 coordinates
    first = np.unique(Fr.ravel(), return_index=True)[1]
    assert (np.diff(first) > 0).all()  # vertex k first appears before vertex k + 1


@pytest.mark.data
def test_faust_meshes_read_as_trimesh_reads_them(shared_data):
    import trimesh

    for name in ("tr_reg_000.off", "tr_reg_005.off"):
        path = shared_data / "faust_r5k" / "meshes" / name
        V, F = read_mesh_file(path)
        ref = trimesh.load(path, process=False, force="mesh")
        np.testing.assert_array_equal(V, ref.vertices)
        np.testing.assert_array_equal(F, ref.faces)


def test_off_variants_are_read(tmp_path):
    base = read_mesh_file(write(tmp_path, "a.off", TRI))
    variants = {
        "comments.off": "# made by hand\nOFF\n# counts\n4 2 0\n\n0 0 0\n1 0 0 # x\n0 1 0\n"
                        "0 0 1\n3 0 1 2\n3 0 2 3\n",
        "inline.off": "OFF 4 2 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 2 3\n",
        "two_counts.off": "OFF\n4 2\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 2 3\n",
        "colour.off": "COFF\n4 2 0\n0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n0 1 0 0 0 255 255\n"
                      "0 0 1 9 9 9 255\n3 0 1 2 1 0 0\n3 0 2 3 0.5 0.5 0.5 1\n",
        "normals.off": "NOFF\n4 2 0\n0 0 0 0 0 1\n1 0 0 0 0 1\n0 1 0 0 0 1\n0 0 1 0 0 1\n"
                       "3 0 1 2\n3 0 2 3\n",
        "crlf.off": TRI.replace("\n", "\r\n"),
    }
    for name, text in variants.items():
        V, F = read_mesh_file(write(tmp_path, name, text))
        np.testing.assert_array_equal(V, base[0])
        np.testing.assert_array_equal(F, base[1])


def test_polygons_are_fan_triangulated_in_file_order(tmp_path):
    V, F = read_mesh_file(write(tmp_path, "p.off", "OFF\n5 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n"
                                                   "2 2 0\n4 0 1 2 3\n3 1 4 2\n"))
    np.testing.assert_array_equal(F, [[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    pb = ply_bytes("binary_little_endian", V, [[0, 1, 2, 3], [1, 4, 2]])  # mixed list lengths
    np.testing.assert_array_equal(read_mesh_file(write(tmp_path, "p.ply", pb))[1], F)


def test_obj_indices_and_corner_forms(tmp_path):
    text = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvn 0 0 1\n"
            "f 1/1/1 2/2/1 3/3/1\nf 1//1 3//1 4//1\nf -4/-3 -2/-1 -1/-2\n")
    V, F = read_mesh_file(write(tmp_path, "a.obj", text))
    assert len(V) == 4  # the file's vertices, in the file's order (no texture-seam split)
    np.testing.assert_array_equal(F, [[0, 1, 2], [0, 2, 3], [0, 2, 3]])
    V, F = read_mesh_file(write(tmp_path, "b.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 9 9 9\n"
                                                  "f 1 2 3\no x\ng y\nusemtl m\ns 1\nl 1 4\n"))
    assert len(V) == 4  # an unreferenced vertex keeps its place (validation drops it later)


def test_ply_big_endian_and_other_elements(tmp_path):
    V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    faces = [[0, 1, 2], [0, 2, 3]]
    ref = read_mesh_file(write(tmp_path, "a.ply", ply_bytes("ascii", V, faces)))
    extra = "element material 0\nproperty uchar red\n"
    for fmt in ("binary_big_endian", "binary_little_endian", "ascii"):
        path = write(tmp_path, f"{fmt}.ply", ply_bytes(fmt, V, faces, extra_header=extra))
        Vr, Fr = read_mesh_file(path)
        np.testing.assert_array_equal(Vr, ref[0])
        np.testing.assert_array_equal(Fr, ref[1])


# --- structure rules, one test per rule ---------------------------------------------------


def test_off_counts_must_equal_the_data(tmp_path):
    cases = {
        "fewer_faces.off": (TRI.replace("4 2 0", "4 1 0"), r"line 8: data after the 1 faces"),
        "more_faces.off": (TRI.replace("4 2 0", "4 3 0"), "ends after 2 of the 3 faces"),
        "more_vertices.off": (TRI.replace("4 2 0", "5 2 0"), r"line 7: vertex 4 has 4 values"),
        "fewer_vertices.off": (TRI.replace("4 2 0", "3 2 0"), "line 6: face with 0 corners"),
        "truncated.off": (TRI[:TRI.index("0 0 1")], "ends after 3 of the 4 vertices"),
        "cut_in_line.off": (TRI[:30], "line 6: vertex 3 has 1 values, expected 3"),
        "cut_faces.off": (TRI[:-8], "ends after 1 of the 2 faces"),
        "no_counts.off": ("OFF\n", "without vertex and face counts"),
        "bad_counts.off": ("OFF\n4 2 0 7\n", "counts line holds 4 values"),
        "no_header.off": ("4 2 0\n0 0 0\n", "does not begin with an OFF header"),
    }
    for name, (text, match) in cases.items():
        one_line_error(MeshError, write(tmp_path, name, text), match)


def test_off_deleted_bytes_in_the_vertex_block_are_refused(tmp_path):
    import trimesh

    V, F = icosphere(3)
    path = tmp_path / "s.off"
    trimesh.Trimesh(V, F, process=False).export(path)
    data = path.read_bytes()
    start = data.index(b"\n", 2000)
    one_line_error(MeshError, write(tmp_path, "cut.off", data[:start] + data[start + 390:]),
                   r"line \d+: vertex \d+ has 4 values, expected 3")


def test_off_vertex_lines_hold_three_finite_numbers(tmp_path):
    cases = {
        "two.off": (TRI.replace("1 0 0\n", "1 0\n"), "line 4: vertex 1 has 2 values"),
        "four.off": (TRI.replace("1 0 0\n", "1 0 0 7\n"), "line 4: vertex 1 has 4 values"),
        "word.off": (TRI.replace("1 0 0\n", "1 x 0\n"),
                     "line 4: coordinate value 'x' is not a number"),
        "nan.off": (TRI.replace("1 0 0\n", "1 nan 0\n"),
                    "line 4: coordinate value 'nan' is not finite"),
        "inf.off": (TRI.replace("1 0 0\n", "1e999 0 0\n"), "line 4: .* is not finite"),
        "colour_short.off": (TRI.replace("OFF", "COFF"), "vertex 0 has 3 values, expected 6 or 7"),
    }
    for name, (text, match) in cases.items():
        one_line_error(MeshError, write(tmp_path, name, text), match)


def test_off_face_lines_hold_their_declared_arity(tmp_path):
    cases = {
        "arity2.off": ("3 0 1 2\n3 0 2 3", "2 0 1\n3 0 2 3", "line 7: face with 2 corners"),
        "arity0.off": ("3 0 1 2\n3 0 2 3", "0\n3 0 2 3", "line 7: face with 0 corners"),
        "arity-1.off": ("3 0 1 2\n3 0 2 3", "-1 0 1 2\n3 0 2 3", "face with -1 corners"),
        "short.off": ("3 0 2 3", "4 0 2 3", "line 8: face declares 4 corners but lists 3"),
        "extra.off": ("3 0 2 3", "3 0 2 3 1 1", "line 8: face has 2 values after its 3 corners"),
        "range.off": ("3 0 2 3", "3 0 2 4", "line 8: vertex index 4 out of range 0..3"),
        "negative.off": ("3 0 2 3", "3 0 -2 3", "line 8: vertex index -2 out of range"),
        "float.off": ("3 0 2 3", "3 0 2.0 3", "line 8: vertex index '2.0' is not an integer"),
        "huge.off": ("3 0 2 3", "3 0 99999999999999999999 3", "line 8: vertex index 9+ out of"),
    }
    for name, (old, new, match) in cases.items():
        one_line_error(MeshError, write(tmp_path, name, TRI.replace(old, new)), match)


def test_off_unsupported_kinds_are_named(tmp_path):
    one_line_error(MeshError, write(tmp_path, "b.off", "OFF BINARY\n"), "binary OFF")
    one_line_error(MeshError, write(tmp_path, "c.off", "4OFF\n1 0 0\n"), "4OFF")
    one_line_error(MeshError, write(tmp_path, "d.off", TRI.replace("1 0 0", "1\x1d0 0")),
                   r"line 4: control character")


def test_obj_rules(tmp_path):
    head = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
    cases = {
        "index0.obj": (head + "f 0 1 2\n", r"line 4: vertex index 0 \(OBJ indices start at 1\)"),
        "range.obj": (head + "f 1 2 4\n", r"line 4: vertex index 4 out of range 1\.\.3"),
        "relative.obj": (head + "f -1 -2 -4\n", "line 4: relative vertex index -4 reaches"),
        "two.obj": (head + "f 1 2\n", "line 4: face with 2 corners"),
        "coords.obj": ("v 0 0\n" + head + "f 1 2 3\n", "line 1: vertex has 2 values"),
        "nan.obj": (head.replace("v 1 0 0", "v 1 nan 0") + "f 1 2 3\n", "line 2: .* not finite"),
        "corner.obj": (head + "f 1/1/1/1 2 3\n", "line 4: corner '1/1/1/1' is not"),
        "empty_v.obj": (head + "f /1 2 3\n", "line 4: corner '/1' is not"),
        "vt.obj": (head + "vt 0 0\nf 1/1 2/2 3/1\n", "texture coordinate index 2 out of range"),
        "word.obj": (head + "f 1 2 x\n", "line 4: vertex index 'x' is not an integer"),
        "statement.obj": (head + "q 1 2 3\nf 1 2 3\n", "line 4: unknown OBJ statement 'q'"),
    }
    for name, (text, match) in cases.items():
        one_line_error(MeshError, write(tmp_path, name, text), match)


def test_ply_rules(tmp_path):
    V = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    le = "binary_little_endian"
    good = ply_bytes(le, V, [[0, 1, 2]])
    cases = {
        "list0.ply": (ply_bytes(le, V, [[]]), "face 0: face with 0 corners"),
        "list2.ply": (ply_bytes(le, V, [[0, 1]]), "face 0: face with 2 corners"),
        "list255.ply": (good[:-13] + bytes([255]) + good[-12:], "ends inside element 'face'"),
        "truncated.ply": (good[:-1], "ends inside element 'face'"),
        "short_vertices.ply": (good.replace(b"vertex 3", b"vertex 30"),
                               "ends inside element 'vertex'"),
        "extra.ply": (good + b"\0\0", "2 bytes after the last element"),
        "range.ply": (ply_bytes(le, V, [[0, 1, 3]]), "face 0: vertex index 3 out of range 0..2"),
        "no_x.ply": (good.replace(b"property float x\n", b"property float w\n"),
                     "no scalar property 'x'"),
        "format.ply": (good.replace(b"binary_little_endian", b"binary_middle_endian"),
                       "unknown PLY format"),
        "twice.ply": (good.replace(b"element face", b"element vertex 0\nelement face"),
                      "element 'vertex' appears twice"),
        "no_end.ply": (good.replace(b"end_header", b"end_head"), "no 'ply' ... 'end_header'"),
        "ascii_rows.ply": (ply_bytes("ascii", V, [[0, 1, 2]]).replace(b"face 1", b"face 2"),
                           "ends after 1 of the 2 rows of element 'face'"),
        "ascii_arity.ply": (ply_bytes("ascii", V, [[0, 1, 2]]).replace(b"\n3 0 1 2", b"\n4 0 1 2"),
                            "line 13: list 'vertex_indices' declares 4 values but the row holds 3"),
        "ascii_nan.ply": (ply_bytes("ascii", V, [[0, 1, 2]]).replace(b"1 0 0", b"1 nan 0"),
                          "line 11: coordinate value 'nan' is not finite"),
    }
    for name, (data, match) in cases.items():
        one_line_error(MeshError, write(tmp_path, name, data), match)


def test_stl_rules(tmp_path):
    record = np.zeros(1, [("n", "<f4", 3), ("c", "<f4", (3, 3)), ("a", "<u2")])
    record["c"] = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    good = bytes(80) + (1).to_bytes(4, "little") + record.tobytes()
    assert read_mesh_file(write(tmp_path, "ok.stl", good))[1].tolist() == [[0, 1, 2]]
    nan = record.copy()
    nan["c"][0, 1, 1] = np.nan
    text = ("solid s\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
            "vertex 0 1 0\nendloop\nendfacet\nendsolid s\n")
    cases = {
        "count.stl": (good[:80] + (2).to_bytes(4, "little") + good[84:],
                      r"declares 2 triangles \(184 bytes\), the file has 134"),
        "cut.stl": (good[:-1], "declares 1 triangles"),
        "nan.stl": (good[:84] + nan.tobytes(), "triangle 0 has a coordinate that is not finite"),
        "empty.stl": (bytes(80) + bytes(4), r"no faces \(an STL file holds triangles"),
        "short.stl": (b"abc", "is not an STL file"),
        "four.stl": (text.replace("endloop", "vertex 1 1 0\nendloop"),
                     r"line 7: expected endloop \(a facet has 3 vertices\)"),
        "open.stl": (text.replace("endsolid s\n", ""), "ends before 'endsolid'"),
        "word.stl": (text.replace("vertex 1 0 0", "vertex 1 y 0"), "line 5: coordinate value 'y'"),
    }
    for name, (data, match) in cases.items():
        one_line_error(MeshError, write(tmp_path, name, data), match)


def test_faceless_files_are_point_clouds(tmp_path):
    V = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    files = {"p.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\n", "l.obj": "v 0 0 0\nv 1 0 0\nl 1 2\n",
             "p.off": "OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n",
             "p.ply": ply_bytes("ascii", V, []).replace(b"element face 0\nproperty list uchar "
                                                         b"int vertex_indices\n", b""),
             "f.ply": ply_bytes("binary_little_endian", V, [])}
    for name, data in files.items():
        Vr, Fr = read_mesh_file(write(tmp_path, name, data))
        assert Fr.shape == (0, 3)
        np.testing.assert_array_equal(Vr, V[:2] if name == "l.obj" else V)
    one_line_error(MeshError, write(tmp_path, "e.obj", "# nothing\n"), "has no vertices")


def test_latin1_and_utf8_text_is_read_without_charset_guessing(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "charset_normalizer", None)  # an import would fail
    monkeypatch.setitem(sys.modules, "chardet", None)
    latin = TRI.replace("OFF\n", "OFF\n# r\xe9sum\xe9 \xb0C\n").encode("latin-1")
    utf8 = ("\ufeff" + TRI.replace("OFF\n", "OFF\n# r\xe9sum\xe9\n")).encode("utf-8")
    obj = "# caf\xe9\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n".encode("latin-1")
    for name, data in (("l.off", latin), ("u.off", utf8), ("l.obj", obj)):
        assert load_mesh(write(tmp_path, name, data)).n_faces >= 1


# --- only regular files -------------------------------------------------------------------


def test_only_regular_files_are_read(tmp_path):
    fifo = tmp_path / "pipe.off"
    os.mkfifo(fifo)
    start = time.monotonic()
    one_line_error(MeshError, fifo, r"is a FIFO \(named pipe\), not a regular file")
    assert time.monotonic() - start < 5  # refused, not waited on
    zero = tmp_path / "zero.off"
    zero.symlink_to("/dev/zero")
    one_line_error(MeshError, zero, "is a device, not a regular file")
    (tmp_path / "dir.off").mkdir()
    one_line_error(MeshError, tmp_path / "dir.off", "is a folder, not a regular file")
    one_line_error(MeshError, tmp_path / ("x" * 300 + ".off"), "file name too long")
    one_line_error(MeshError, tmp_path / "missing.off", "mesh file not found")
    one_line_error(MeshError, write(tmp_path, "empty.off", ""), "file is empty")
    one_line_error(MeshError, write(tmp_path, "blank.off", "\n  \n"), "file is empty")
    one_line_error(MeshError, str(tmp_path / "nul\0.off"), "cannot read mesh file")
    odd = tmp_path / "new\nline.off"
    msg = one_line_error(MeshError, odd, "not found")
    assert "new\\nline.off" in msg


def test_unreadable_folder_is_a_mesh_error(tmp_path, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir()
    write(locked, "a.off", TRI)
    if os.geteuid() != 0:  # root reads through any permission
        locked.chmod(0)
        try:
            one_line_error(MeshError, locked / "a.off", "Permission denied")
        finally:
            locked.chmod(stat.S_IRWXU)

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(os, "open", denied)
    one_line_error(MeshError, locked / "a.off", "cannot read mesh file .*: Permission denied")


# --- ground truth -------------------------------------------------------------------------


def test_ground_truth_files_are_checked_line_by_line(tmp_path):
    assert read_vts(write(tmp_path, "ok.vts", "1\n\n3\n"), 3).tolist() == [0, 2]
    cases = {
        "huge.vts": ("1\n99999999999999999999\n", r"line 2: vertex index '9+' is out of range"),
        "negative.vts": ("1\n-3\n", r"line 2: vertex index -3 out of range 1\.\.5"),
        "zero.vts": ("0\n", "line 1: vertex index 0 out of range"),
        "high.vts": ("1\n6\n", "line 2: vertex index 6 out of range 1..5"),
        "float.vts": ("1\n2.5\n", "line 2: ground-truth file lines must be integers"),
        "two.vts": ("1 2\n", "line 1: each line of a ground-truth file holds one integer"),
        "empty.vts": ("", "ground-truth file is empty"),
        "blank.vts": ("\n \n", "ground-truth file is empty"),
        "garbage.vts": (bytes(range(256)) * 2, "line [0-9]+:"),
    }
    for name, (data, match) in cases.items():
        one_line_error(ParameterError, write(tmp_path, name, data), match, read_vts, 5)
    one_line_error(ParameterError, tmp_path, "is a folder", read_vts)
    one_line_error(ParameterError, tmp_path / "none.vts", "not found", read_vts)


def test_point_map_files_are_checked(tmp_path):
    path = write(tmp_path, "a.map", "0\n2\n1\n")
    assert read_map(path, 3, 3).tolist() == [0, 2, 1]
    one_line_error(ParameterError, path, r"3 lines, expected one per source vertex \(4\)",
                   read_map, 4, 3)
    one_line_error(ParameterError, path, r"line 2: vertex index 2 out of range 0\.\.1",
                   read_map, 3, 2)
    one_line_error(ParameterError, write(tmp_path, "b.map", "0\nx\n1\n"),
                   "line 2: point-map file lines must be integers", read_map, 3, 3)


# --- seeded mutation fuzz -----------------------------------------------------------------

_NUMBERS = [b"0", b"-1", b"1", b"2", b"3", b"4", b"255", b"99999999999999999999", b"1e5", b"nan"]


def _mutate(data: bytes, rng: random.Random) -> bytes:
    if not data:
        return b"x"
    kind = rng.randrange(8)
    i = rng.randrange(len(data))
    lines = data.split(b"\n")
    j = rng.randrange(len(lines))
    if kind == 0:  # byte flip
        return data[:i] + bytes([rng.randrange(256)]) + data[i + 1:]
    if kind == 1:  # truncation
        return data[:i]
    if kind == 2:  # line deletion
        return b"\n".join(lines[:j] + lines[j + 1:])
    if kind == 3:  # line duplication
        return b"\n".join(lines[:j + 1] + lines[j:])
    if kind == 4:  # a count, an arity or an index replaced
        ints = list(re.finditer(rb"(?<![\d.eE+-])-?\d+(?![\d.eE])", data))
        if ints:
            m = rng.choice(ints)
            return data[:m.start()] + rng.choice(_NUMBERS) + data[m.end():]
        return data
    if kind == 5:  # a run of bytes deleted
        return data[:i] + data[i + rng.randrange(1, 400):]
    if kind == 6:  # garbage inserted
        return data[:i] + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 9))) + data[i:]
    word = rng.choice([0, 1, 2, 255, 2**31 - 1, 2**32 - 1]).to_bytes(4, "little")
    return data[:i] + word + data[i + 4:]  # a binary count or index replaced


def _declared(name: str, data: bytes, V: np.ndarray, F: np.ndarray) -> None:
    """What an accepted file says about itself agrees with what was read."""
    text = data.decode("latin-1")
    if name.endswith(".off"):
        head = [ln.split("#")[0].split() for ln in text.split("\n")]
        head = [t for t in head if t]
        counts = head[0][1:] or head[1]
        assert int(counts[0]) == len(V)
        arities = [int(t[0]) for t in head[-int(counts[1]):]] if int(counts[1]) else []
        assert sum(k - 2 for k in arities) == len(F)
    elif name.endswith(".obj"):
        rows = [ln.split("#")[0].split() for ln in text.split("\n")]
        assert sum(1 for t in rows if t[:1] == ["v"]) == len(V)
        assert sum(len(t) - 3 for t in rows if t[:1] == ["f"]) == len(F)
    elif name.endswith(".ply"):
        assert int(re.search(r"element vertex (\d+)", text).group(1)) == len(V)
        assert int(re.search(r"element face (\d+)", text).group(1)) <= len(F)
    elif name.endswith(".stl") and b"\0" in data:
        assert int.from_bytes(data[80:84], "little") == len(F) and len(data) == 84 + 50 * len(F)
    elif name.endswith(".stl"):
        assert len(re.findall(r"(?im)^\s*facet normal", text)) == len(F)


def test_mutated_mesh_files_are_read_consistently_or_refused(tmp_path):
    import trimesh

    V, F = icosphere(1)
    mesh = trimesh.Trimesh(V, F, process=False)
    originals = {}
    for name, kw in (("a.off", {}), ("a.obj", {}), ("a.ply", {"encoding": "binary"}),
                     ("b.ply", {"encoding": "ascii"}), ("a.stl", {}),
                     ("b.stl", {"file_type": "stl_ascii"})):
        mesh.export(tmp_path / name, **kw)
        originals[name] = (tmp_path / name).read_bytes()
    rng = random.Random(20120716)
    outcomes = {"read": 0, "refused": 0}
    start = time.monotonic()
    for case in range(240):
        name = rng.choice(sorted(originals))
        data = _mutate(originals[name], rng)
        if rng.random() < 0.25:
            data = _mutate(data, rng)
        path = write(tmp_path, f"case{case}_{name}", data)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # nothing may slip through as a mere warning
            try:
                Vr, Fr = read_mesh_file(path)
            except MeshError as exc:
                assert "\n" not in str(exc) and str(path) in str(exc), (case, str(exc))
                outcomes["refused"] += 1
                continue
        assert Vr.dtype == np.float64 and Vr.ndim == 2 and Vr.shape[1] == 3
        assert np.isfinite(Vr).all()
        assert Fr.dtype == np.int64 and Fr.shape[1] == 3 and len(Fr) > 0
        assert Fr.min() >= 0 and Fr.max() < len(Vr)
        _declared(name, data, Vr, Fr)
        outcomes["read"] += 1
    assert time.monotonic() - start < 10
    # Both outcomes occur: the mutations are neither all harmless nor all fatal.
    assert outcomes["read"] >= 10 and outcomes["refused"] >= 100, outcomes
