"""STL files, ASCII and binary (see :mod:`softmaps.mesh_files` for the rules)."""
from __future__ import annotations

import numpy as np

from .._files import decode_text
from ._common import Faces, data_lines, fail, floats, show_token


_STL_RECORD = np.dtype([("normal", "<f4", (3,)), ("corners", "<f4", (3, 3)), ("attr", "<u2")])


def read_stl(data: bytes, where: str) -> tuple[np.ndarray, Faces]:
    """Welded vertices ``(n, 3) float64`` and triangles of an STL file's bytes."""
    n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if n >= 0 and len(data) == 84 + 50 * n:
        with np.errstate(invalid="ignore"):  # signalling NaNs are refused just below
            C = np.frombuffer(data, _STL_RECORD, n, 84)["corners"].reshape(-1, 3).astype(float)
        bad = ~np.isfinite(C).all(axis=1)
        if bad.any():
            raise fail(where, f"triangle {int(np.argmax(bad)) // 3} has a coordinate that is "
                              "not finite")
    elif data.lstrip()[:5].lower() == b"solid" and b"\0" not in data:
        C = _stl_ascii(data, where)
    elif n >= 0:
        raise fail(where, f"binary STL header declares {n} triangles ({84 + 50 * n} bytes), "
                          f"the file has {len(data)} bytes")
    else:
        raise fail(where, f"is not an STL file ({len(data)} bytes, not 'solid' text)")
    if len(C) == 0:
        raise fail(where, "mesh has no faces (an STL file holds triangles, not a point cloud)")
    faces = Faces("face")
    # Weld equal corners (+0.0 makes -0.0 and 0.0 one vertex), numbered by first appearance.
    uniq, first, inv = np.unique(C + 0.0, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    P = rank[inv.ravel()].reshape(-1, 3).astype(np.int64)
    faces.add_array(P, np.arange(len(P)), np.arange(len(P)))
    return uniq[order], faces


def _stl_ascii(data: bytes, where: str) -> np.ndarray:
    """Corners ``(3 m, 3) float64`` of an ASCII STL, checked statement by statement."""
    wanted = {"start": "solid", "between": "solid or the end of the file",
              "solid": "facet normal or endsolid", "facet": "outer loop",
              "loop": "vertex x y z or endloop", "endloop": "endfacet"}
    rows, at, normals, nlines = [], [], [], []
    state, k = "start", 0
    for no, t in data_lines(decode_text(data), where, comment=None):
        low = [x.lower() for x in t]
        if state in ("start", "between") and low[0] == "solid":
            state = "solid"
        elif state == "solid" and low[:2] == ["facet", "normal"] and len(t) == 5:
            normals.append(t[2:])
            nlines.append(no)
            state = "facet"
        elif state == "solid" and low[0] == "endsolid":
            state = "between"
        elif state == "facet" and low == ["outer", "loop"]:
            state, k = "loop", 0
        elif state == "loop" and low[0] == "vertex" and len(t) == 4 and k < 3:
            rows.append(t[1:])
            at.append(no)
            k += 1
        elif state == "loop" and low == ["endloop"] and k == 3:
            state = "endloop"
        elif state == "endloop" and low == ["endfacet"]:
            state = "solid"
        else:
            expected = "endloop (a facet has 3 vertices)" if state == "loop" and k == 3 else \
                "vertex x y z (a facet has 3 vertices)" if state == "loop" else wanted[state]
            raise fail(where, f"expected {expected}, found {show_token(' '.join(t))}", f"line {no}")
    if state != "between":
        raise fail(where, f"ends before 'endsolid' (expected {wanted[state]})")
    if normals:
        floats(normals, nlines, where, "normal", finite=False)
    return floats(rows, at, where, "coordinate") if rows else np.zeros((0, 3))
