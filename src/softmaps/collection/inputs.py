"""Inputs of a collection: the shapes (files, folders of files, meshes) and the pairs to map."""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

from ..errors import ParameterError, StoreError
from ..mesh import SUPPORTED_FORMATS, Mesh
from .keys import bytes_sha256, mesh_sha256

__all__ = ["ShapeInput", "check_name", "expand_shapes", "read_inputs", "read_pairs"]

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")


def check_name(name: str) -> str:
    """A shape name that can be a file name in a store.

    Parameters
    ----------
    name : str
        Letters, digits and ``._+-``, not starting with a dot, at most 200 characters.

    Returns
    -------
    str
        ``name``.

    Raises
    ------
    StoreError
    """
    if not isinstance(name, str) or not _NAME.match(name) or len(name) > 200:
        raise StoreError(f"shape name {name!r} cannot be used in a store (use letters, digits "
                         "and ._+- only; rename the file)")
    return name


@dataclass(frozen=True)
class ShapeInput:
    """One shape of a collection, read on the driver.

    Attributes
    ----------
    name : str
        The shape's name in the store (the file stem, or the mesh's name).
    source : str
        The file's path, or ``"<mesh>"`` for a :class:`~softmaps.mesh.Mesh` given as an object.
    sha256 : str or None
        Hash of the file's bytes (of ``V`` and ``F`` for a mesh); None when unreadable.
    payload : tuple (str, bytes) or Mesh or None
        What a worker preprocesses: the file's name and bytes (the workers need not see the
        driver's file system), or the mesh; None when unreadable.
    error : str or None
        Why the file could not be read.
    """

    name: str
    source: str
    sha256: str | None
    payload: object
    error: str | None = None


def expand_shapes(shapes: Iterable) -> list:
    """Replace every folder in ``shapes`` by its mesh files (sorted by name).

    Parameters
    ----------
    shapes : iterable of path-like or Mesh

    Returns
    -------
    list of path-like or Mesh

    Raises
    ------
    ParameterError
        A folder holds no mesh file of a supported format.
    """
    out = []
    for s in shapes:
        if isinstance(s, (str, os.PathLike)) and Path(s).is_dir():
            found = sorted(p for p in Path(s).iterdir()
                           if p.is_file() and p.suffix.lower() in SUPPORTED_FORMATS)
            if not found:
                raise ParameterError(f"no mesh files ({', '.join(SUPPORTED_FORMATS)}) in {s}")
            out.extend(found)
        else:
            out.append(s)
    return out


def _read_one(s) -> ShapeInput:
    if isinstance(s, Mesh):
        return ShapeInput(check_name(Path(s.name).stem or "mesh"), "<mesh>", mesh_sha256(s), s)
    if not isinstance(s, (str, os.PathLike)):
        raise ParameterError(f"a shape is a mesh file path or a Mesh, got {type(s).__name__}")
    path = Path(s)
    name = check_name(path.stem)
    try:
        data = path.read_bytes()
    except OSError as exc:  # recorded as this shape's failure; the others go on
        return ShapeInput(name, str(path), None, None,
                          error=f"cannot read {path}: {exc.strerror or exc}")
    return ShapeInput(name, str(path), bytes_sha256(data), (path.name, data))


def read_inputs(shapes: Sequence) -> list[ShapeInput]:
    """Read every shape's bytes and hash them.

    Parameters
    ----------
    shapes : sequence of path-like or Mesh
        Mesh files, folders of mesh files (see :func:`expand_shapes`) or meshes.

    Returns
    -------
    list of ShapeInput
        In the given order; an unreadable file has ``error`` set instead of raising.

    Raises
    ------
    ParameterError
        No shapes, two shapes with one name, or an argument that is neither a path nor a mesh.
    StoreError
        A name that cannot be a file name in the store.
    """
    inputs, seen = [], {}
    for s in expand_shapes(shapes):
        inp = _read_one(s)
        if inp.name in seen:
            raise ParameterError(f"two shapes are named {inp.name!r} ({seen[inp.name]} and "
                                 f"{inp.source}); shape names (file stems) must be unique")
        seen[inp.name] = inp.source
        inputs.append(inp)
    if not inputs:
        raise ParameterError("no shapes given")
    return inputs


def _read_pairs_file(path: Path) -> list[tuple[str, str]]:
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise ParameterError(f"cannot read the pairs file {path}: "
                             f"{exc.strerror or exc}") from None
    pairs = []
    for i, line in enumerate(lines, 1):
        words = line.split("#", 1)[0].replace(",", " ").split()
        if not words:
            continue
        if len(words) != 2:
            raise ParameterError(f"{path}:{i}: expected 'source target', got "
                                 f"{' '.join(words)!r}")
        pairs.append((Path(words[0]).stem, Path(words[1]).stem))
    return pairs


def read_pairs(spec, names: Sequence[str], include_self: bool = False) -> list[tuple[str, str]]:
    """The ordered pairs to compute.

    Parameters
    ----------
    spec : "all", sequence of (str, str), or path-like
        ``"all"``: every ordered pair of distinct shapes (plus the self maps when
        ``include_self``); a sequence of ``(source, target)`` names; or the path of a text
        file with one ``source target`` pair per line (names or file names, whose stems are
        taken; ``#`` starts a comment; commas or whitespace separate).
    names : sequence of str
        The shapes' names.
    include_self : bool
        With ``"all"``, include ``(s, s)`` for every shape.

    Returns
    -------
    list of (str, str)
        Unique pairs in the given order; the map of ``(s, t)`` has ``s``'s patches as rows.

    Raises
    ------
    ParameterError
        Unreadable or malformed pairs file, an unknown name, or no pairs.
    """
    names = list(names)
    if isinstance(spec, str) and spec == "all":
        return [(s, t) for s in names for t in names if include_self or s != t]
    if isinstance(spec, (str, os.PathLike)):
        pairs, where = _read_pairs_file(Path(spec)), str(spec)
    else:
        pairs, where = [(str(s), str(t)) for s, t in spec], "pairs"
    known = set(names)
    for pair in pairs:
        for n in pair:
            if n not in known:
                raise ParameterError(f"{where}: unknown shape {n!r} (shapes: "
                                     f"{', '.join(names)})")
    out = list(dict.fromkeys(pairs))  # unique, in order
    if not out:
        raise ParameterError(f"{where}: no pairs to compute")
    return out
