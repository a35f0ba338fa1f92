"""OFF and OBJ files (see :mod:`softmaps.mesh_files` for the rules)."""
from __future__ import annotations

import re

import numpy as np

from .._files import decode_text
from ._common import Faces, data_lines, fail, floats, show_token, to_int


_OFF_KEYWORD = re.compile(r"(ST)?(C)?(N)?(4)?(n)?OFF")


def read_off(data: bytes, where: str) -> tuple[np.ndarray, Faces]:
    """Vertices ``(n, 3) float64`` and faces of an OFF file's bytes; ``where`` names it."""
    lines = data_lines(decode_text(data), where)
    if not lines:
        raise fail(where, "holds only comments")
    no, tok = lines[0]
    kw = _OFF_KEYWORD.fullmatch(tok[0])
    if kw is None:
        raise fail(where, f"does not begin with an OFF header (found {show_token(tok[0])})",
                   "line 1")
    st, colour, normal, four, ndim = kw.groups()
    if four or ndim:
        raise fail(where, f"{tok[0]} (other than 3-D) is not supported", f"line {no}")
    counts, body = tok[1:], 1
    if counts[:1] == ["BINARY"]:
        raise fail(where, "binary OFF is not supported", f"line {no}")
    if not counts:
        if len(lines) < 2:
            raise fail(where, "ends after the OFF keyword, without vertex and face counts")
        no, counts = lines[1]
        body = 2
    if len(counts) not in (2, 3):
        raise fail(where, f"the counts line holds {len(counts)} values, expected "
                          "'vertices faces edges'", f"line {no}")
    nv, nf = (to_int(t, where, f"line {no}", "count") for t in counts[:2])
    if nv < 0 or nf < 0:
        raise fail(where, "negative vertex or face count", f"line {no}")
    base = 3 + (3 if normal else 0) + (2 if st else 0)
    widths = {base + 3, base + 4} if colour else {base}

    vlines = lines[body:body + nv]
    for i, (no, t) in enumerate(vlines):
        if len(t) not in widths:
            raise fail(where, f"vertex {i} has {len(t)} values, expected "
                              f"{' or '.join(map(str, sorted(widths)))}", f"line {no}")
    if len(vlines) < nv:
        raise fail(where, f"ends after {len(vlines)} of the {nv} vertices the header declares")
    V = floats([t[:3] for _, t in vlines], [n for n, _ in vlines], where, "coordinate")
    if nv == 0:
        V = np.zeros((0, 3))

    faces = Faces("line")
    flines = lines[body + nv:body + nv + nf]
    if flines and all(len(t) == 4 and t[0] == "3" for _, t in flines):  # plain triangles
        faces.add_rows([t[1:] for _, t in flines], [no for no, _ in flines])
        flines_left = []
    else:
        flines_left = flines
    for no, t in flines_left:
        k = to_int(t[0], where, f"line {no}", "face corner count")
        at = f"line {no}"
        if k < 3:
            raise fail(where, f"face with {k} corners (at least 3 are needed)", at)
        extra = len(t) - 1 - k
        if extra < 0:
            raise fail(where, f"face declares {k} corners but lists {len(t) - 1}", at)
        if extra not in (0, 3, 4):
            raise fail(where, f"face has {extra} values after its {k} corners "
                              "(a face colour has 3 or 4)", at)
        faces.add(t[1:k + 1], no)
    if len(flines) < nf:
        raise fail(where, f"ends after {len(flines)} of the {nf} faces the header declares")
    if len(lines) > body + nv + nf:
        raise fail(where, f"data after the {nf} faces the header declares",
                   f"line {lines[body + nv + nf][0]}")
    return V, faces


_OBJ_STATEMENTS = frozenset(
    "v vt vn vp f l p o g s mg usemtl mtllib maplib usemap cstype deg bmat step curv curv2 "
    "surf parm trim hole scrv sp end con bevel c_interp d_interp lod shadow_obj trace_obj "
    "ctech stech".split())


def _obj_ref(t: str, defined: int, what: str, where: str, at: str) -> int:
    """0-based index of an OBJ reference; positive ones are range-checked by the caller."""
    i = to_int(t, where, at, f"{what} index")
    if i == 0:
        raise fail(where, f"{what} index 0 (OBJ indices start at 1)", at)
    if i < 0:
        if defined + i < 0:
            raise fail(where, f"relative {what} index {i} reaches before the first {what} "
                              f"({defined} defined so far)", at)
        return defined + i
    return i - 1


def read_obj(data: bytes, where: str) -> tuple[np.ndarray, Faces]:
    """Vertices ``(n, 3) float64`` and faces of an OBJ file's bytes; ``where`` names it."""
    vrows, vlines = [], []
    n_ref = {"texture coordinate": 0, "normal": 0}
    top_ref = {"texture coordinate": (0, 0), "normal": (0, 0)}  # (largest index, its line)
    faces = Faces("line", base=1)
    for no, tok in data_lines(decode_text(data), where):
        kw = tok[0]
        if kw == "v":
            if len(tok) - 1 not in (3, 4, 6, 7):
                raise fail(where, f"vertex has {len(tok) - 1} values, expected 3 coordinates "
                                  "(optionally a weight and/or 3 colour values)", f"line {no}")
            vrows.append(tok[1:4])
            vlines.append(no)
        elif kw in ("vt", "vn"):
            n_ref["texture coordinate" if kw == "vt" else "normal"] += 1
        elif kw == "f":
            at = f"line {no}"
            if len(tok) < 4:
                raise fail(where, f"face with {len(tok) - 1} corners (at least 3 are needed)", at)
            corners = []
            for c in tok[1:]:
                parts = c.split("/")
                if len(parts) > 3 or not parts[0]:
                    raise fail(where, f"corner {show_token(c)} is not v, v/vt, v//vn or "
                                      "v/vt/vn", at)
                corners.append(_obj_ref(parts[0], len(vrows), "vertex", where, at))
                for part, what in zip(parts[1:], n_ref):
                    if part:
                        i = _obj_ref(part, n_ref[what], what, where, at)
                        if i >= top_ref[what][0]:
                            top_ref[what] = (i + 1, no)
            faces.add(corners, no)
        elif kw not in _OBJ_STATEMENTS:
            raise fail(where, f"unknown OBJ statement {show_token(kw)}", f"line {no}")
    for what, (top, no) in top_ref.items():
        if top > n_ref[what]:
            raise fail(where, f"{what} index {top} out of range 1..{n_ref[what]}", f"line {no}")
    V = floats(vrows, vlines, where, "coordinate") if vrows else np.zeros((0, 3))
    return V, faces
