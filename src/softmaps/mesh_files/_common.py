"""What the mesh file readers share: tokenised lines, checked numbers, gathered faces."""
from __future__ import annotations

import math
import re
from collections import defaultdict

import numpy as np

from ..errors import MeshError


def fan_triangulate(groups: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Fan-triangulate polygons given in groups of equal corner count, keeping face order.

    Parameters
    ----------
    groups : list of ((m_k,) int64, (m_k, k) int64)
        For each corner count ``k >= 3``: the position of every polygon in the face list, and
        its corners.

    Returns
    -------
    (sum(m_k * (k - 2)), 3) int64
        Polygon ``(i_0, ..., i_{k-1})`` becomes ``(i_0, i_j, i_{j+1})`` for ``j = 1..k-2``;
        triangles appear in the order of their polygons.
    """
    if len(groups) == 1 and groups[0][1].shape[1] == 3:
        order, P = groups[0]
        return P[np.argsort(order, kind="stable")].astype(np.int64, copy=False)
    keys, tris = [], []
    for order, P in groups:
        for j in range(1, P.shape[1] - 1):
            tris.append(P[:, [0, j, j + 1]])
            keys.append(order)
    if not tris:
        return np.zeros((0, 3), dtype=np.int64)
    idx = np.argsort(np.concatenate(keys), kind="stable")  # stable: j order within a polygon
    return np.concatenate(tris).astype(np.int64, copy=False)[idx]


def fail(where: str, msg: str, at: str | None = None) -> MeshError:
    """The one-line error ``"<file>[, <at>]: <msg>"``; ``at`` is ``"line 12"`` or ``"face 3"``."""
    return MeshError(f"{where}, {at}: {msg}" if at else f"{where}: {msg}")


def show_token(t: str) -> str:
    """A file's token quoted for a message, cut to 24 characters."""
    return repr(t if len(t) <= 24 else t[:24] + "...")


_CONTROL = re.compile(r"[\x00-\x08\x0e-\x1f\x7f]")


def data_lines(text: str, where: str, comment: str | None = "#",
               first: int = 1) -> list[tuple[int, list[str]]]:
    r"""``(line number, tokens)`` of every line holding data (comments and blanks dropped).

    Control characters other than whitespace are refused: Python would split on some of them
    (``\x1c`` to ``\x1f``), which no text mesh format allows.
    """
    bad = _CONTROL.search(text)
    if bad:
        no = text.count("\n", 0, bad.start()) + first
        raise fail(where, f"control character {bad.group()!r} (not a text file?)", f"line {no}")
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if comment is not None and comment in text:
        tokens = [line.split(comment, 1)[0].split() for line in lines]
    else:
        tokens = [line.split() for line in lines]
    return [(no, t) for no, t in enumerate(tokens, first) if t]


def floats(rows: list[list[str]], lines: list[int], where: str, what: str,
            finite: bool = True) -> np.ndarray:
    """Rows of number tokens as an ``(n, k)`` float64 array; the first bad token is reported."""
    try:
        out = np.array(rows, dtype=np.float64)
    except (ValueError, OverflowError):
        out = None
    if out is not None and (not finite or np.isfinite(out).all()):
        return out
    for row, no in zip(rows, lines):
        for t in row:
            try:
                x = float(t)
            except ValueError:
                raise fail(where, f"{what} value {show_token(t)} is not a number",
                           f"line {no}") from None
            if finite and not math.isfinite(x):
                raise fail(where, f"{what} value {show_token(t)} is not finite", f"line {no}")
    return np.array([[float(t) for t in row] for row in rows], dtype=np.float64)


def to_int(t: str, where: str, at: str, what: str) -> int:
    """``int(t)``, or the one-line error saying that ``what`` is not an integer."""
    try:
        return int(t)
    except ValueError:
        raise fail(where, f"{what} {show_token(t)} is not an integer", at) from None


class Faces:
    """Polygons gathered by corner count, with where each came from (for messages)."""

    def __init__(self, at_kind: str, base: int = 0) -> None:
        self.at_kind = at_kind  # "line" (text formats) or "face" (binary formats)
        self.base = base  # first index in the file's numbering (messages only)
        self.groups: dict[int, list] = defaultdict(lambda: [[], [], []])
        self.n = 0

    def add(self, corners: list, at: int) -> None:
        """One polygon: its corners (tokens or ints) and its line or face number."""
        g = self.groups[len(corners)]
        g[0].append(self.n)
        g[1].append(corners)
        g[2].append(at)
        self.n += 1

    def add_rows(self, rows: list[list[str]], at: list[int]) -> None:
        """Polygons of equal corner count given as tokens, with their line numbers."""
        g = self.groups[len(rows[0])]
        g[0].extend(range(self.n, self.n + len(rows)))
        g[1].extend(rows)
        g[2].extend(at)
        self.n += len(rows)

    def add_array(self, P: np.ndarray, order: np.ndarray, at: np.ndarray) -> None:
        """Polygons ``P`` ``(m, k) int64``, their places in the face list and numbers ``(m,)``."""
        g = self.groups[P.shape[1]]
        g[0].append(order)
        g[1].append(P)
        g[2].append(at)
        self.n += len(P)

    def triangles(self, n_vertices: int, where: str) -> np.ndarray:
        """Every polygon checked against ``n_vertices`` and fan-triangulated, ``(t, 3) int64``.

        The first index out of range in file order is reported.
        """
        groups, worst = [], None  # worst: (place, index) of the first index out of range
        for order, rows, at in self.groups.values():
            if rows and isinstance(rows[0], np.ndarray):
                order, P, at = np.concatenate(order), np.concatenate(rows), np.concatenate(at)
            else:
                order, at = np.asarray(order, dtype=np.int64), np.asarray(at)
                P = self._parse(rows, at, where, n_vertices)
            out = (P < 0) | (P >= n_vertices)
            bad = out.any(axis=1)
            if bad.any():
                r = int(np.argmin(np.where(bad, at, np.iinfo(np.int64).max)))
                if worst is None or at[r] < worst[0]:
                    worst = (int(at[r]), int(P[r][out[r]][0]))
            groups.append((order, P))
        if worst is not None:
            raise self._out_of_range(worst[1], n_vertices, worst[0], where)
        return fan_triangulate(groups)

    def _out_of_range(self, v: int, n_vertices: int, at: int, where: str) -> MeshError:
        b = self.base  # messages count as the file does
        return fail(where, f"vertex index {v + b} out of range {b}..{n_vertices - 1 + b}",
                    f"{self.at_kind} {at}")

    def _parse(self, rows: list, at: np.ndarray, where: str, n_vertices: int) -> np.ndarray:
        try:
            return np.array(rows, dtype=np.int64)
        except (ValueError, OverflowError):
            pass
        for row, no in zip(rows, at):
            for t in row:
                v = t if isinstance(t, int) else to_int(t, where, f"{self.at_kind} {no}",
                                                      "vertex index")
                if not 0 <= v < n_vertices:
                    raise self._out_of_range(v, n_vertices, no, where)
        return np.array([[int(t) for t in row] for row in rows], dtype=np.int64)
