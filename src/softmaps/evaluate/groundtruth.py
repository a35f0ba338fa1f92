"""Ground-truth correspondences: reading files, pairing lists, following mesh validation.

Ground truth is a list of point pairs ``(x_m, y_m)``: source vertex, target vertex. ``.vts``
files (SHREC / TOSCA / FAUST) hold one 1-based vertex index per line; point-map files one
0-based target vertex per source vertex.
"""
from __future__ import annotations

import os
import warnings
from typing import TYPE_CHECKING

import numpy as np

from .._files import decode_text, read_regular_file, show_path
from ..errors import ParameterError
from ..validate import check_int

if TYPE_CHECKING:
    from ..mesh import Mesh

__all__ = ["read_vts", "read_map", "gt_pairs", "to_mesh_indices", "check_pairs"]


def _read_ids(path: str | os.PathLike, what: str) -> tuple[np.ndarray, np.ndarray]:
    """The integers of a one-integer-per-line file, and the line number of each.

    Blank lines are skipped. Raises :class:`ParameterError` naming the file and, where it
    helps, the line.
    """
    where = show_path(path)
    text = decode_text(read_regular_file(path, what=what, error=ParameterError))
    tokens, lines = [], []
    for no, line in enumerate(text.splitlines(), 1):
        t = line.split()
        if not t:
            continue
        if len(t) != 1:
            raise ParameterError(f"{where}, line {no}: each line of a {what} holds one "
                                 f"integer, found {len(t)} values")
        tokens.append(t[0])
        lines.append(no)
    if not tokens:
        raise ParameterError(f"{where}: {what} is empty")
    try:
        return np.array(tokens, dtype=np.int64), np.asarray(lines)
    except (ValueError, OverflowError):
        pass
    for t, no in zip(tokens, lines):
        shown = repr(t if len(t) <= 24 else t[:24] + "...")
        try:
            v = int(t)
        except ValueError:
            raise ParameterError(f"{where}, line {no}: {what} lines must be integers, "
                                 f"found {shown}") from None
        if not -2**63 <= v < 2**63:
            raise ParameterError(f"{where}, line {no}: vertex index {shown} is out of range")
    return np.array([int(t) for t in tokens], dtype=np.int64), np.asarray(lines)


def _check_range(idx: np.ndarray, lines: np.ndarray, lo: int, hi: int | None, where: str,
                 hint: str) -> None:
    bad = (idx < lo) if hi is None else (idx < lo) | (idx > hi)
    if bad.any():
        i = int(np.argmax(bad))
        raise ParameterError(f"{where}, line {int(lines[i])}: vertex index {int(idx[i])} out of "
                             f"range {lo}..{hi if hi is not None else 'n'}{hint}")


def read_vts(path: str | os.PathLike, n_vertices: int | None = None) -> np.ndarray:
    """Read a ``.vts`` file (one 1-based vertex index per line) as 0-based indices.

    Parameters
    ----------
    path : str or os.PathLike
        The file (SHREC / TOSCA / FAUST ground-truth convention); blank lines are skipped.
    n_vertices : int, optional
        Vertex count of the mesh the file belongs to; indices above it are refused.

    Returns
    -------
    (m,) int64
        0-based vertex ids.

    Raises
    ------
    ParameterError
        Missing or unreadable file, not a regular file, empty file, a line that is not one
        integer, or an index outside ``[1, n_vertices]``; the message names the file and the
        line.
    """
    if n_vertices is not None:
        n_vertices = check_int("n_vertices", n_vertices, 1)
    idx, lines = _read_ids(path, "ground-truth file")
    _check_range(idx, lines, 1, n_vertices, show_path(path),
                 "; is it the ground truth of this mesh?")
    return idx - 1


def read_map(path: str | os.PathLike, n_source: int, n_target: int) -> np.ndarray:
    """Read a point-to-point map file: line k holds the 0-based target vertex of source vertex k.

    Parameters
    ----------
    path : str or os.PathLike
        The file; blank lines are skipped.
    n_source, n_target : int
        Vertex counts of the source and target meshes.

    Returns
    -------
    (n_source,) int64
        Target vertex of every source vertex.

    Raises
    ------
    ParameterError
        Missing or unreadable file, not a regular file, empty file, a line that is not one
        integer, a line count other than ``n_source``, or a target out of range; the message
        names the file (and the line where there is one).
    """
    n_source = check_int("n_source", n_source, 1)
    n_target = check_int("n_target", n_target, 1)
    idx, lines = _read_ids(path, "point-map file")
    where = show_path(path)
    if len(idx) != n_source:
        raise ParameterError(f"{where}: {len(idx)} lines, expected one per source vertex "
                             f"({n_source})")
    _check_range(idx, lines, 0, n_target - 1, where, " (target mesh vertices)")
    return idx


def gt_pairs(source_idx: np.ndarray, target_idx: np.ndarray) -> np.ndarray:
    """Pair up two aligned index lists (e.g. two :func:`read_vts` results).

    Parameters
    ----------
    source_idx, target_idx : (m,) int64
        Entry ``i`` of both lists is one ground-truth correspondence.

    Returns
    -------
    (m, 2) int64
        Rows ``(source vertex, target vertex)``.

    Raises
    ------
    ParameterError
        The lists are not 1-d or differ in length.
    """
    source_idx, target_idx = np.asarray(source_idx), np.asarray(target_idx)
    if source_idx.shape != target_idx.shape or source_idx.ndim != 1:
        raise ParameterError(
            f"ground-truth lists differ in length ({len(source_idx)} vs {len(target_idx)})")
    return np.stack([source_idx, target_idx], axis=1)


def to_mesh_indices(pairs: np.ndarray, source_mesh: Mesh, target_mesh: Mesh) -> np.ndarray:
    """Map file vertex ids to the ids of validated meshes (validation may drop vertices).

    Parameters
    ----------
    pairs : (m, 2) int64
        Ground-truth pairs in the vertex numbering of the files.
    source_mesh, target_mesh : Mesh
        The validated meshes (their ``original_index`` relates the two numberings).

    Returns
    -------
    (m', 2) int64
        The pairs whose both vertices were kept, in the meshes' numbering; a
        :class:`UserWarning` says how many were dropped.
    """
    out = []
    for col, mesh in ((0, source_mesh), (1, target_mesh)):
        inv = np.full(int(mesh.original_index.max()) + 1, -1, dtype=np.int64)
        inv[mesh.original_index] = np.arange(mesh.n_vertices)
        ids = pairs[:, col]
        mapped = np.where(ids < len(inv), inv[np.minimum(ids, len(inv) - 1)], -1)
        out.append(mapped)
    res = np.stack(out, axis=1)
    keep = (res >= 0).all(axis=1)
    if not keep.all():
        warnings.warn(f"{int((~keep).sum())} ground-truth pairs refer to removed vertices",
                      stacklevel=2)
    return res[keep]


def check_pairs(pairs: np.ndarray, n1: int, n2: int) -> np.ndarray:
    """Check ground-truth pairs against the vertex counts of two meshes.

    Parameters
    ----------
    pairs : (m, 2) array_like of int
        Pairs ``(source vertex, target vertex)``.
    n1, n2 : int
        Vertex counts of the source and target meshes.

    Returns
    -------
    (m, 2) int64

    Raises
    ------
    ParameterError
        Not a non-empty ``(m, 2)`` array, or a vertex out of range.
    """
    pairs = np.asarray(pairs, dtype=np.int64)
    if pairs.ndim != 2 or pairs.shape[1] != 2 or len(pairs) == 0:
        raise ParameterError("ground truth must be a non-empty (m, 2) array of vertex pairs")
    if pairs.min() < 0 or pairs[:, 0].max() >= n1 or pairs[:, 1].max() >= n2:
        raise ParameterError(f"ground-truth vertex out of range (meshes have {n1} and {n2} vertices)")
    return pairs
