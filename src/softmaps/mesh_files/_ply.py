"""PLY files, ASCII and binary (see :mod:`softmaps.mesh_files` for the rules)."""
from __future__ import annotations

import re
import struct

import numpy as np

from .._files import decode_text
from ._common import Faces, data_lines, fail, floats, show_token, to_int


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}
_PLY_FORMATS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}
_FACE_LISTS = ("vertex_indices", "vertex_index")


class _Element:
    """A PLY element: name, row count, and properties ``(name, type, count type or None)``."""

    def __init__(self, name: str, count: int) -> None:
        self.name, self.count = name, count
        self.props: list[tuple[str, str, str | None]] = []

    @property
    def has_lists(self) -> bool:
        return any(p[2] is not None for p in self.props)


def _ply_header(data: bytes, where: str) -> tuple[str, list[_Element], int, int]:
    """Format, elements, byte offset of the data, and the number of header lines."""
    end = re.search(rb"(?:^|\n)end_header[ \t]*(\r?\n|$)", data)
    if not data.startswith(b"ply") or end is None:
        raise fail(where, "is not a PLY file (no 'ply' ... 'end_header' header)")
    lines = decode_text(data[:end.start()]).replace("\r", "").split("\n")
    fmt, elements, names = None, [], set()
    for no, line in enumerate(lines, 1):
        t, at = line.split(), f"line {no}"
        if no == 1:
            if t != ["ply"]:
                raise fail(where, "is not a PLY file (first line is not 'ply')", at)
        elif not t or t[0] in ("comment", "obj_info"):
            continue
        elif t[0] == "format":
            if len(t) != 3 or t[1] not in _PLY_FORMATS or t[2] != "1.0":
                raise fail(where, f"unknown PLY format {' '.join(t[1:])!r}", at)
            fmt = t[1]
        elif t[0] == "element":
            count = to_int(t[2], where, at, "element count") if len(t) == 3 else -1
            if count < 0:
                raise fail(where, "an element line is 'element <name> <count>'", at)
            if any(e.name == t[1] for e in elements):
                raise fail(where, f"element {t[1]!r} appears twice", at)
            elements.append(_Element(t[1], count))
            names = set()
        elif t[0] == "property":
            if not elements:
                raise fail(where, "property before any element", at)
            if len(t) == 3 and t[1] in _PLY_TYPES:
                prop = (t[2], _PLY_TYPES[t[1]], None)
            elif (len(t) == 5 and t[1] == "list" and t[2] in _PLY_TYPES and t[3] in _PLY_TYPES
                  and _PLY_TYPES[t[2]][0] in "iu"):
                prop = (t[4], _PLY_TYPES[t[3]], _PLY_TYPES[t[2]])
            else:
                raise fail(where, f"bad property line {line.strip()!r}", at)
            if prop[0] in names:
                raise fail(where, f"property {prop[0]!r} appears twice", at)
            names.add(prop[0])
            elements[-1].props.append(prop)
        else:
            raise fail(where, f"unknown PLY header line {show_token(line.strip())}", at)
    if fmt is None:
        raise fail(where, "PLY header has no format line")
    return fmt, elements, end.end(), len(lines) + 1


def _ply_find(elements: list[_Element], where: str) -> tuple[_Element, _Element | None]:
    """The vertex element (with scalar x, y, z) and the face element, if any, checked."""
    by_name = {e.name: e for e in elements}
    vert, face = by_name.get("vertex"), by_name.get("face")
    if vert is None:
        raise fail(where, "PLY file has no 'vertex' element")
    props = {p[0]: p for p in vert.props}
    for axis in "xyz":
        if axis not in props or props[axis][2] is not None:
            raise fail(where, f"PLY vertex element has no scalar property {axis!r}")
    if vert.has_lists:
        raise fail(where, "PLY vertex elements with list properties are not supported")
    if face is not None and not any(p[0] in _FACE_LISTS and p[2] is not None for p in face.props):
        raise fail(where, "PLY face element has no list property 'vertex_indices'")
    return vert, face


def read_ply(data: bytes, where: str) -> tuple[np.ndarray, Faces]:
    """Vertices ``(n, 3) float64`` and faces of a PLY file's bytes; ``where`` names it."""
    fmt, elements, offset, n_header = _ply_header(data, where)
    vert, face = _ply_find(elements, where)
    faces = Faces("line" if fmt == "ascii" else "face")
    if fmt == "ascii":
        V = _ply_ascii(data[offset:], n_header, elements, vert, face, faces, where)
    else:
        V = _ply_binary(data, offset, _PLY_FORMATS[fmt], elements, vert, face, faces, where)
    return V, faces


def _face_list_name(face: _Element) -> str:
    """Name of the face element's list of vertex indices."""
    return next(p[0] for p in face.props if p[0] in _FACE_LISTS and p[2] is not None)


def _ply_ascii(body: bytes, n_header: int, elements: list[_Element], vert: _Element,
               face: _Element | None, faces: Faces, where: str) -> np.ndarray:
    """Vertices ``(n, 3) float64`` of an ASCII body (one row per line); fills ``faces``."""
    rows = data_lines(decode_text(body), where, comment=None, first=n_header + 1)
    pos, V = 0, None
    for el in elements:
        block = rows[pos:pos + el.count]
        if len(block) < el.count:
            raise fail(where, f"ends after {len(block)} of the {el.count} rows of element "
                              f"'{el.name}' the header declares")
        lines = [no for no, _ in block]
        if not el.has_lists:
            width = len(el.props)
            for no, (_, t) in zip(lines, block):
                if len(t) != width:
                    raise fail(where, f"'{el.name}' row has {len(t)} values, expected {width}",
                               f"line {no}")
            toks = [t for _, t in block]
            if el is vert and el.count:
                names = [p[0] for p in el.props]
                order = [names.index(a) for a in "xyz"]
                V = floats([[t[c] for c in order] for t in toks], lines, where, "coordinate")
                V = _as_declared(V, [el.props[c][1] for c in order], lines, where)
            floats(toks, lines, where, f"'{el.name}'", finite=False)
        else:
            target = _face_list_name(el) if el is face else None
            for no, (_, t) in zip(lines, block):
                _ply_ascii_row(t, el, target, faces, where, f"line {no}", no)
        pos += el.count
    if pos < len(rows):
        raise fail(where, "data after the last element the header declares",
                   f"line {rows[pos][0]}")
    return V if V is not None else np.zeros((0, 3))


def _as_declared(V: np.ndarray, types: list[str], lines: list[int], where: str) -> np.ndarray:
    """ASCII coordinates held to their declared type, as binary PLY holds them."""
    out = np.empty_like(V)
    for j, code in enumerate(types):
        col = V[:, j]
        if code[0] == "f":
            with np.errstate(over="ignore"):
                out[:, j] = col.astype(code)
            if code == "f4" and not np.isfinite(out[:, j]).all():
                row = int(np.argmax(~np.isfinite(out[:, j])))
                raise fail(where, "coordinate outside the float32 range its property declares",
                           f"line {lines[row]}")
        else:
            info = np.iinfo(code)
            bad = (col != np.round(col)) | (col < info.min) | (col > info.max)
            if bad.any():
                raise fail(where, f"coordinate is not a {code} integer as its property declares",
                           f"line {lines[int(np.argmax(bad))]}")
            out[:, j] = col
    return out


def _ply_ascii_row(t: list[str], el: _Element, target: str | None, faces: Faces, where: str,
                   at: str, no: int) -> None:
    """Walk one ASCII row of an element with lists; the face list goes into ``faces``."""
    i = 0
    for name, _, ctype in el.props:
        if i >= len(t):
            raise fail(where, f"'{el.name}' row ends before property {name!r}", at)
        if ctype is None:
            i += 1
            continue
        c = to_int(t[i], where, at, "list length")
        if c < 0:
            raise fail(where, f"negative list length {c}", at)
        if i + 1 + c > len(t):
            raise fail(where, f"list {name!r} declares {c} values but the row holds "
                              f"{len(t) - i - 1}", at)
        if name == target:
            if c < 3:
                raise fail(where, f"face with {c} corners (at least 3 are needed)", at)
            faces.add(t[i + 1:i + 1 + c], no)
        i += 1 + c
    if i != len(t):
        raise fail(where, f"'{el.name}' row has {len(t) - i} values after its last property", at)


def _ply_binary(data: bytes, offset: int, endian: str, elements: list[_Element],
                vert: _Element, face: _Element | None, faces: Faces, where: str) -> np.ndarray:
    """Vertices ``(n, 3) float64`` of a binary body starting at ``offset``; fills ``faces``."""
    V = None
    for el in elements:
        if el.has_lists:
            target = _face_list_name(el) if el is face else None
            offset = _ply_list_rows(data, offset, endian, el, target, faces, where)
            continue
        if not el.props:  # rows of no bytes
            continue
        dt = np.dtype([(f"s{i}", endian + p[1]) for i, p in enumerate(el.props)])
        need = el.count * dt.itemsize
        if len(data) - offset < need:
            raise fail(where, f"ends inside element '{el.name}': {el.count} rows need "
                              f"{need} bytes, {len(data) - offset} are left")
        arr = np.frombuffer(data, dt, el.count, offset)
        offset += need
        if el is vert:
            names = [p[0] for p in el.props]
            with np.errstate(invalid="ignore"):  # signalling NaNs are refused just below
                V = np.stack([arr[f"s{names.index(a)}"].astype(np.float64) for a in "xyz"],
                             axis=1)
            bad = ~np.isfinite(V).all(axis=1)
            if bad.any():
                raise fail(where, f"vertex {int(np.argmax(bad))} has a coordinate that is "
                                  "not finite")
    if offset != len(data):
        raise fail(where, f"{len(data) - offset} bytes after the last element the header declares")
    return V if V is not None else np.zeros((0, 3))


_STRUCT_CODES = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I"}


def _ply_row_layout(data: bytes, offset: int, endian: str, el: _Element, where: str,
                    row: int) -> tuple[int, list[int], list[int]]:
    """Byte size of the row at ``offset``, and the length and item offset of each list."""
    pos, lengths, items = offset, [], []
    for _, itype, ctype in el.props:
        if ctype is None:
            pos += int(itype[1])
            continue
        if pos + int(ctype[1]) > len(data):
            raise fail(where, f"ends inside element '{el.name}' (row {row} of {el.count})")
        c = struct.unpack_from(endian + _STRUCT_CODES[ctype], data, pos)[0]
        if c < 0:
            raise fail(where, f"negative list length {c} in element '{el.name}' (row {row})")
        pos += int(ctype[1])
        lengths.append(c)
        items.append(pos)
        pos += c * int(itype[1])
    if pos > len(data):
        raise fail(where, f"ends inside element '{el.name}' (row {row} of {el.count})")
    return pos - offset, lengths, items


def _list_dtype(el: _Element, endian: str, lengths: list[int]) -> np.dtype:
    """Row dtype of an element whose lists all have the given ``lengths``."""
    fields, li = [], 0
    for i, (_, itype, ctype) in enumerate(el.props):
        if ctype is None:
            fields.append((f"s{i}", endian + itype))
        else:
            fields.append((f"c{i}", endian + ctype))
            fields.append((f"l{i}", endian + itype, (lengths[li],)))
            li += 1
    return np.dtype(fields)


def _ply_list_rows(data: bytes, offset: int, endian: str, el: _Element, target: str | None,
                   faces: Faces, where: str) -> int:
    """Read an element with list properties; returns the offset after it."""
    if el.count == 0:
        return offset
    lists = [i for i, p in enumerate(el.props) if p[2] is not None]
    ti = [el.props[i][0] for i in lists].index(target) if target is not None else None
    size, lengths, _ = _ply_row_layout(data, offset, endian, el, where, 0)
    # Fast path: every row has the first row's list lengths (a pure triangle or quad mesh).
    if el.count * size <= len(data) - offset:
        arr = np.frombuffer(data, _list_dtype(el, endian, lengths), el.count, offset)
        if all((arr[f"c{i}"] == c).all() for i, c in zip(lists, lengths)):
            if ti is not None:
                if lengths[ti] < 3:
                    raise fail(where, f"face with {lengths[ti]} corners (at least 3 are needed)",
                               "face 0")
                rows = np.arange(el.count)
                faces.add_array(arr[f"l{lists[ti]}"].astype(np.int64), rows, rows)
            return offset + el.count * size
    # Mixed list lengths: walk the rows one by one.
    starts, counts = [], []
    for row in range(el.count):
        size, lengths, items = _ply_row_layout(data, offset, endian, el, where, row)
        if ti is not None:
            if lengths[ti] < 3:
                raise fail(where, f"face with {lengths[ti]} corners (at least 3 are needed)",
                           f"face {row}")
            starts.append(items[ti])
            counts.append(lengths[ti])
        offset += size
    if ti is not None:
        itype = np.dtype(endian + el.props[lists[ti]][1])
        _gather_faces(data, np.asarray(starts), np.asarray(counts), itype, faces)
    return offset


def _gather_faces(data: bytes, starts: np.ndarray, counts: np.ndarray, itype: np.dtype,
                  faces: Faces) -> None:
    """Face lists of ``counts[i]`` items of type ``itype`` at byte ``starts[i]``."""
    raw = np.frombuffer(data, np.uint8)
    for c in np.unique(counts):
        rows = np.flatnonzero(counts == c)
        byte = starts[rows, None] + np.arange(int(c) * itype.itemsize)
        P = raw[byte].copy().view(itype).reshape(len(rows), int(c)).astype(np.int64)
        faces.add_array(P, rows, rows)
