"""Mesh and point-cloud files, read and checked against their own structure.

OFF, OBJ, PLY (ASCII and binary) and STL (ASCII and binary) meshes, and XYZ text and NumPy
``.npy`` point clouds, are parsed here. The checks need
every count, line and index of the file, and the file's vertex order must be kept exactly
(ground-truth correspondences are vertex indices); general mesh readers merge, split or drop
vertices (OBJ texture seams, unreferenced vertices, material groups) and accept files that
contradict their own headers, so the parse that checks a file is also the one that reads it.

Rules for every format: the counts a file declares (OFF header, PLY elements, binary STL
triangle count) equal its data, and data missing (a truncated file) or left over after the
declared end is an error; every vertex has three finite coordinates; every face has at least
three corners and every index is in range. Polygons are fan-triangulated in file order. Any
failure is a :class:`~softmaps.errors.MeshError` with one line naming the file, and the line
(text formats) or the face (binary formats) where it helps.

Format details:

- **OFF**: header keyword ``[ST][C][N]OFF``; the optional prefixes declare columns after the
  three coordinates of each vertex line: normals (``N``, 3 values), a colour (``C``, 3 or 4
  values), texture coordinates (``ST``, 2 values), read and ignored. The counts ``vertices
  faces [edges]`` follow on the keyword's line or the next. A face line is ``k i_1 ... i_k``
  (0-based), optionally followed by a face colour of 3 or 4 values. ``#`` starts a comment.
  Binary OFF and 4-D / n-D OFF are refused.
- **OBJ**: ``v x y z``, optionally followed by a weight, by three colour values, or both;
  ``f`` corners ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn``, 1-based, negative indices counting
  back from the last vertex read; index 0 is invalid. Line and point elements (``l``, ``p``),
  groups, materials and the other statements of the format are ignored; a statement the format
  does not define is an error.
- **PLY**: a ``vertex`` element with scalar ``x``, ``y``, ``z`` and a ``face`` element with a
  list ``vertex_indices`` (or ``vertex_index``); other elements and properties are read (their
  sizes count) and ignored. ASCII PLY holds one element row per line.
- **Point clouds**: an OFF, OBJ or PLY file with vertices and no faces (an OFF face count of
  0, an OBJ without ``f`` statements, a PLY without a ``face`` element or with zero faces) is
  a point cloud: :func:`read_mesh_file` returns its vertices with an empty ``(0, 3)`` face
  array. An STL file always holds triangles.
- **XYZ** (``.xyz``, ``.txt``): one point per line, whitespace-separated; every line holds the
  same number of values, at least three: ``x y z``, then optional further columns (normals,
  colours, intensities...) that must be numbers and are ignored. ``#`` starts a comment.
- **NPY** (``.npy``): one NumPy array of shape ``(n, 3)`` of integers or floating-point
  numbers, every coordinate finite; pickled objects are never loaded.
- **STL**: binary when the file size is ``84 + 50 n`` for the triangle count ``n`` in its
  header, else ASCII (``solid`` ... ``endsolid``, three vertices per facet). Corners with equal
  coordinates are welded into one vertex, numbered in order of first appearance.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .._files import read_regular_file, show_path
from ..errors import MeshError
from ._common import fan_triangulate
from ._ply import read_ply
from ._points import read_npy, read_xyz
from ._stl import read_stl
from ._text import read_obj, read_off

__all__ = ["SUPPORTED_FORMATS", "POINT_CLOUD_FORMATS", "INPUT_FORMATS", "read_mesh_file",
           "fan_triangulate"]

#: Suffixes of the mesh formats (a face-less OFF, OBJ or PLY file is read as a point cloud).
SUPPORTED_FORMATS = (".off", ".obj", ".ply", ".stl")
#: Suffixes of the formats that hold only points.
POINT_CLOUD_FORMATS = (".xyz", ".txt", ".npy")
#: Every suffix :func:`read_mesh_file` reads.
INPUT_FORMATS = SUPPORTED_FORMATS + POINT_CLOUD_FORMATS

_READERS = {".off": read_off, ".obj": read_obj, ".ply": read_ply, ".stl": read_stl}
_POINT_READERS = {".xyz": read_xyz, ".txt": read_xyz, ".npy": read_npy}


def read_mesh_file(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read and check a mesh (OFF, OBJ, PLY, STL) or point-cloud (XYZ, NPY) file.

    Parameters
    ----------
    path : str or os.PathLike
        A regular file; the format follows the suffix (:data:`INPUT_FORMATS`).

    Returns
    -------
    V : (n, 3) float64
        Vertex positions in file order (STL: welded corners in order of first appearance).
    F : (m, 3) int64
        Triangles, 0-based; polygons fan-triangulated in file order. ``(0, 3)`` for a point
        cloud (an XYZ or NPY file, or an OFF, OBJ or PLY file without faces).

    Raises
    ------
    MeshError
        The path is not a readable regular file, has an unknown suffix, or the file breaks a
        rule of its format (see the module documentation); also for a file with no vertices
        (and for an STL file with no triangles).
    """
    where = show_path(path)
    ext = Path(path).suffix.lower()
    if ext not in INPUT_FORMATS:
        raise MeshError(f"unknown mesh format {ext or '(no extension)'!r} for {where}; "
                        f"supported: {', '.join(INPUT_FORMATS)}")
    data = read_regular_file(path, what="mesh file", error=MeshError)
    if not data.strip():
        raise MeshError(f"{where}: file is empty")
    if ext in _POINT_READERS:
        V = _POINT_READERS[ext](data, where)
        if len(V) == 0:
            raise MeshError(f"{where}: point cloud has no points")
        return V, np.zeros((0, 3), dtype=np.int64)
    V, faces = _READERS[ext](data, where)
    if len(V) == 0:
        raise MeshError(f"{where}: mesh has no vertices")
    F = faces.triangles(len(V), where)
    return V, F.reshape(-1, 3)
