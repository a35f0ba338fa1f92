"""Point-cloud files: XYZ text and NumPy ``.npy`` (see :mod:`softmaps.mesh_files` for the rules)."""
from __future__ import annotations

import io

import numpy as np

from .._files import decode_text
from ._common import data_lines, fail, floats


def read_xyz(data: bytes, where: str) -> np.ndarray:
    """Points ``(n, 3) float64`` of an XYZ text file's bytes; ``where`` names it.

    Every data line holds the same number of whitespace-separated values, at least three:
    ``x y z`` and then any further columns (normals, colours, intensities), which must be
    numbers and are ignored. ``#`` starts a comment.
    """
    lines = data_lines(decode_text(data), where)
    if not lines:
        raise fail(where, "holds no points (only comments or blank lines)")
    width = len(lines[0][1])
    for no, t in lines:
        if len(t) < 3:
            raise fail(where, f"point has {len(t)} values, expected x y z", f"line {no}")
        if len(t) != width:
            raise fail(where, f"point has {len(t)} values, the first point {width} (every "
                              "line holds the same columns)", f"line {no}")
    nos = [no for no, _ in lines]
    V = floats([t[:3] for _, t in lines], nos, where, "coordinate")
    if width > 3:
        floats([t[3:] for _, t in lines], nos, where, "extra column", finite=False)
    return V


def read_npy(data: bytes, where: str) -> np.ndarray:
    """Points ``(n, 3) float64`` of a NumPy ``.npy`` file's bytes; ``where`` names it.

    The file holds one real-valued (integer or floating-point) array of shape ``(n, 3)``;
    pickled objects are never loaded.
    """
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise fail(where, f"is not a readable NumPy .npy file ({reason[:80]})") from None
    if not isinstance(arr, np.ndarray):  # np.load gives an NpzFile for a .npz archive
        raise fail(where, "is an .npz archive, not one .npy array")
    if arr.dtype.kind not in "iuf":
        raise fail(where, f"holds an array of dtype {arr.dtype}, expected real numbers")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise fail(where, f"holds an array of shape {arr.shape}, expected (n, 3)")
    with np.errstate(invalid="ignore"):  # signalling NaNs are refused just below
        V = arr.astype(np.float64)
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        raise fail(where, f"{int(bad.sum())} points have a coordinate that is not finite "
                          f"(the first is row {int(np.argmax(bad))})")
    return V
