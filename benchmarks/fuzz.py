"""Fuzz the command line: mutated mesh files, damaged and hostile map files, bad parameters.

Each case writes one generated input (a small mesh in OFF, OBJ, PLY or STL with bytes flipped,
the file truncated, lines deleted, duplicated or swapped, a number replaced; a soft-map file
written by ``softmaps map`` and then damaged or given hostile entries; a bad option value; a
special file) and runs one ``softmaps`` command on it. A case is judged by its exit code, its
stderr and the files it left:

- ``ok`` (exit 0), ``warned`` (exit 0 with a ``warning:`` line on an input known to be corrupt),
  ``refused`` (exit 2 with one ``softmaps: error:`` line), ``usage`` (argparse's exit 2);
- failures: ``traceback`` (an exception escaped or a traceback was printed), ``internal``
  (exit 1: an internal error), ``crash`` (killed by a signal or another exit code), ``hang``
  (past the time limit), ``noisy`` (an error that is not one line), ``wrote`` (a file left
  behind by a failed command), ``accepted`` (exit 0 without a warning on an input that
  contradicts itself: a count that does not match the data, a line of the wrong arity, a
  non-numeric or non-finite coordinate, an index out of range, a truncated file, a damaged or
  hostile map file, meshes that are not the map's), ``rejected`` (exit 2 on a valid input).

Which mutated files contradict themselves is decided by a strict reading of the three text
formats (:func:`well_formed`); a file it cannot decide on (an unusual header, an inline
comment) may pass or be refused.

    python benchmarks/fuzz.py --cases 1000 [--seed 0] [--timeout 60] [--jobs 2]
        [--out benchmarks/results/fuzz.json]
    python benchmarks/fuzz.py --seed 0 --case 17 --keep DIR   # write one case's files, run it

Every case runs in a subprocess (``python -m softmaps.cli.main``) with a time limit, so that a
hang is caught; ``tests/test_fuzz.py`` runs a few hundred cases of the same generator
in-process. The summary (counts by outcome and by kind, and every failure with the files and
the command that reproduce it) goes to ``--out``.
"""
from __future__ import annotations

import argparse
import base64
import contextlib
import io
import json
import math
import os
import struct
import subprocess
import sys
import tempfile
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from softmaps.params import DESCRIPTORS, PHI_MODES
from softmaps.solvers import SOLVERS

HERE = Path(__file__).resolve().parent
#: Options of a map computed in a fraction of a second on the seed meshes.
QUICK_MAP = ("-n", "4", "-q", "--solver", "highs", "--beta", "0", "--n-eigs", "8",
             "--n-descriptor", "4")
QUICK_PRE = ("-n", "4", "--n-eigs", "8", "--n-descriptor", "4")
#: Outcomes that are defects.
FAILURES = ("traceback", "internal", "crash", "hang", "noisy", "wrote", "accepted", "rejected")
#: Share of each kind of case.
KINDS = {"mesh": 0.45, "map": 0.3, "param": 0.17, "special": 0.08}
#: Seed file of each mesh format.
MESH_FILES = {"off": "a.off", "obj": "a.obj", "ply": "a.ply", "plyb": "a_bin.ply",
              "stl": "a.stl"}
#: Replacement tokens: non-finite, huge, out-of-range, malformed.
TOKENS = ("nan", "inf", "-inf", "1e308", "-1e308", "1e400", "0", "-1", "2", "255", "256",
          "4294967296", "99999999999999999999", "1.5", "x", "0x10", "1e-320", "", "3.0")
LINES = ("", "# comment", "3 0 1 2", "0 0 0", "v 0 0 0", "f 1 2 3", "garbage",
         "1e308 1e308 1e308", "4 0 1 2 3")


@dataclass(frozen=True)
class Case:
    """One generated command and the input files it reads.

    Attributes
    ----------
    kind : {"mesh", "map", "param", "special"}
    label : str
        What was generated, for the report.
    argv : tuple of str
        Arguments of ``softmaps``; ``{dir}`` stands for the case's folder, ``{seeds}`` for the
        folder of the unmodified inputs.
    files : dict of str to bytes
        Files written into the case's folder before the run.
    expect : {"refuse", "accept", "any"}
        ``"refuse"``: the input is corrupt (exit 2, or exit 0 with a warning); ``"accept"``:
        it is valid (exit 0); ``"any"``: exit 0 or 2.
    setup : str or None
        A special file the runner makes: ``"fifo"``, ``"loop"`` (a symbolic link to itself),
        ``"folder"``.
    subprocess_only : bool
        Unsafe in-process (may block or take a lot of memory when the check is missing).
    """

    kind: str
    label: str
    argv: tuple
    files: dict = field(default_factory=dict)
    expect: str = "any"
    setup: str | None = None
    subprocess_only: bool = False

    def resolve(self, folder: Path, seeds: Path) -> list[str]:
        """The arguments with the folders filled in."""
        return [a.replace("{dir}", str(folder)).replace("{seeds}", str(seeds))
                for a in self.argv]

    def prepare(self, folder: Path) -> None:
        """Write the case's files (and its special file) into ``folder``."""
        folder.mkdir(parents=True, exist_ok=True)
        for name, data in self.files.items():
            (folder / name).write_bytes(data)
        if self.setup == "fifo":
            os.mkfifo(folder / "fifo.off")
        elif self.setup == "loop":
            os.symlink(folder / "loop.off", folder / "loop.off")
        elif self.setup == "folder":
            (folder / "folder.off").mkdir()


# --- seed inputs ---------------------------------------------------------------------------


def _put(zf: zipfile.ZipFile, name: str, data) -> None:
    """``zf.writestr`` with a fixed timestamp, so that a case's bytes do not depend on the
    second at which it is generated."""
    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
    zf.writestr(info, data, compress_type=zf.compression)

def seed_meshes() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An icosphere (42 vertices, 80 faces) and the same sphere stretched into an ellipsoid.

    Returns
    -------
    V, W : (42, 3) float64
    F : (80, 3) int64
    """
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=1)
    V, F = np.asarray(s.vertices, dtype=float), np.asarray(s.faces, dtype=np.int64)
    return V, V * [1.0, 0.8, 1.2], F


def mesh_bytes(fmt: str, V: np.ndarray, F: np.ndarray, digits: int = 6) -> bytes:
    """A mesh written in ``fmt`` (``"off"``, ``"obj"``, ``"ply"``, ``"plyb"``, ``"stl"``), text
    coordinates with ``digits`` significant digits."""
    xyz = [" ".join(f"{x:.{digits}g}" for x in v) for v in V]
    if fmt == "off":
        lines = ["OFF", f"{len(V)} {len(F)} 0"] + xyz
        lines += ["3 " + " ".join(map(str, f)) for f in F]
    elif fmt == "obj":
        lines = ["v " + v for v in xyz]
        lines += ["f " + " ".join(str(i + 1) for i in f) for f in F]
    elif fmt == "ply":
        lines = _ply_header("ascii", len(V), len(F)) + xyz
        lines += ["3 " + " ".join(map(str, f)) for f in F]
    elif fmt == "plyb":
        head = "\n".join(_ply_header("binary_little_endian", len(V), len(F))) + "\n"
        body = V.astype("<f4").tobytes() + b"".join(
            struct.pack("<B3i", 3, *map(int, f)) for f in F)
        return head.encode() + body
    elif fmt == "stl":
        tri = V[F].astype("<f4")
        normal = np.zeros((len(F), 3), "<f4")
        out = [b"softmaps fuzz".ljust(80, b"\0"), struct.pack("<I", len(F))]
        out += [normal[i].tobytes() + tri[i].tobytes() + b"\0\0" for i in range(len(F))]
        return b"".join(out)
    else:
        raise ValueError(fmt)
    return ("\n".join(lines) + "\n").encode()


def _ply_header(encoding: str, nv: int, nf: int) -> list[str]:
    return ["ply", f"format {encoding} 1.0", f"element vertex {nv}", "property float x",
            "property float y", "property float z", f"element face {nf}",
            "property list uchar int vertex_indices", "end_header"]


def make_seeds(folder: Path) -> dict[str, bytes]:
    """Write the unmodified inputs into ``folder`` and compute the one map of the campaign.

    Parameters
    ----------
    folder : Path
        Receives ``a.<fmt>`` for every format, ``b.off``, ``map.npz`` (``a.off`` to ``b.off``,
        4 patches) and ``gt.vts``.

    Returns
    -------
    dict of str to bytes
        Every file written, by name.
    """
    from softmaps.cli.main import main

    V, W, F = seed_meshes()
    seeds = {name: mesh_bytes(fmt, V, F) for fmt, name in MESH_FILES.items()}
    seeds["b.off"] = mesh_bytes("off", W, F)
    seeds["gt.vts"] = b"1\n5\n9\n20\n"
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in seeds.items():
        (folder / name).write_bytes(data)
    with contextlib.redirect_stdout(io.StringIO()):
        rc = main(["map", str(folder / "a.off"), str(folder / "b.off"), "-o",
                   str(folder / "map.npz"), *QUICK_MAP])
    if rc != 0:
        raise RuntimeError(f"the seed map could not be computed (exit {rc})")
    seeds["map.npz"] = (folder / "map.npz").read_bytes()
    return seeds


# --- a strict reading of the text formats ----------------------------------------------------

def _is_float(tok: str) -> bool | None:
    if "_" in tok:  # Python's float() accepts 1_0; a mesh reader need not
        return None
    try:
        return math.isfinite(float(tok))
    except ValueError:
        return False


def _index(tok: str, low: int, high: int) -> bool | None:
    try:
        i = int(tok)
    except ValueError:
        return None if _is_float(tok) else False
    return low <= i < high


def _all(results) -> bool | None:
    results = list(results)
    if False in results:
        return False
    return None if None in results else True


def _content(text: str) -> list[list[str]] | None:
    """Token lists of the non-blank, non-comment lines; None where the text is unusual."""
    if any(ord(c) < 32 and c not in "\n\r\t" for c in text) or "\r" in text.replace("\r\n", ""):
        return None
    rows = []
    for line in text.split("\n"):
        if line.lstrip().startswith("#") or not line.strip():
            continue
        if "#" in line:
            return None  # an inline comment: readers differ
        rows.append(line.split())
    return rows


def _faces(rows, nv: int, base: int) -> bool | None:
    """Face lines ``k i1 .. ik`` (``base`` 0) with k >= 3 and indices in range."""
    out = []
    for r in rows:
        try:
            k = int(r[0])
        except ValueError:
            return False
        if k < 3 or len(r) != k + 1:
            return False
        out.append(_all(_index(t, base, nv + base) for t in r[1:]))
    return _all(out)


def well_formed(fmt: str, data: bytes) -> bool | None:
    """Whether a mesh file agrees with itself, read strictly.

    Parameters
    ----------
    fmt : {"off", "obj", "ply"}
    data : bytes

    Returns
    -------
    bool or None
        True: every count matches the data, every vertex line holds 3 finite numbers and every
        face line its arity of in-range indices (at least one face). False: it does not.
        None: undecided (an unusual header or line, or no faces: a point cloud, which the
        package accepts or refuses by the rules of point clouds).
    """
    rows = _content(data.decode("latin-1"))
    if rows is None:
        return None
    if fmt == "obj":
        return _obj_ok(rows)
    if fmt == "off":
        if not rows or rows[0] != ["OFF"]:
            return None
        if len(rows) < 2 or len(rows[1]) != 3:
            return False
        try:
            nv, nf, _ = map(int, rows[1])
        except ValueError:
            return False
        body = rows[2:]
    else:
        lines = [" ".join(r) for r in rows]
        if "end_header" not in lines:
            return False
        end = lines.index("end_header")
        try:
            expected = _ply_header("ascii", int(rows[2][2]), int(rows[6][2]))
        except (IndexError, ValueError):
            return None
        if lines[:end + 1] != expected:
            return None
        nv, nf, body = int(rows[2][2]), int(rows[6][2]), rows[end + 1:]
    if nv <= 0 or nf < 0 or len(body) != nv + nf:
        return False
    verts = _all(len(r) == 3 and _all(_is_float(t) for t in r) for r in body[:nv])
    if nf == 0:  # a point cloud
        return False if verts is False else None
    return _all([verts, _faces(body[nv:], nv, 0)])


def _obj_ok(rows) -> bool | None:
    nv = sum(r[0] == "v" for r in rows)
    out, faces = [], 0
    for r in rows:
        if r[0] == "v":
            out.append(None if len(r) in (5, 7) else
                       len(r) == 4 and _all(_is_float(t) for t in r[1:]))
        elif r[0] == "f":
            faces += 1
            if any("/" in t or t.startswith("-") for t in r[1:]):
                out.append(None)
            else:
                out.append(len(r) >= 4 and _all(_index(t, 1, nv + 1) for t in r[1:]))
        else:
            out.append(None)  # another statement: readers may skip it
    if nv == 0:
        return False
    if faces == 0:  # a point cloud
        return False if _all(out) is False else None
    return _all(out)


# --- mutations -------------------------------------------------------------------------------

def flip(rng: np.random.Generator, data: bytes) -> tuple[bytes, str]:
    """One byte flipped (one bit, or replaced by a random byte)."""
    b = bytearray(data)
    i = int(rng.integers(len(b)))
    old = b[i]
    b[i] = old ^ (1 << int(rng.integers(8))) if rng.random() < 0.5 else int(rng.integers(256))
    if b[i] == old:
        b[i] ^= 0x80
    return bytes(b), f"byte {i} {old:#04x} -> {b[i]:#04x}"


def truncate(rng: np.random.Generator, data: bytes) -> tuple[bytes, str]:
    """The file cut short at a random position."""
    n = int(rng.integers(len(data)))
    return data[:n], f"truncated to {n} of {len(data)} bytes"


def edit_lines(rng: np.random.Generator, data: bytes) -> tuple[bytes, str]:
    """A text file with one line deleted, duplicated, swapped, inserted or with a token
    replaced."""
    lines = data.decode("latin-1").split("\n")[:-1]
    i, j = (int(x) for x in rng.integers(len(lines), size=2))
    how = rng.choice(["delete", "duplicate", "swap", "insert", "token", "token"])
    if how == "delete":
        what = f"line {i + 1} deleted ({lines.pop(i)!r})"
    elif how == "duplicate":
        lines.insert(i, lines[i])
        what = f"line {i + 1} duplicated ({lines[i]!r})"
    elif how == "swap":
        lines[i], lines[j] = lines[j], lines[i]
        what = f"lines {i + 1} and {j + 1} swapped"
    elif how == "insert":
        new = str(rng.choice(LINES))
        lines.insert(i, new)
        what = f"line {new!r} inserted before line {i + 1}"
    else:
        toks = lines[i].split(" ")
        k = int(rng.integers(len(toks)))
        old, toks[k] = toks[k], str(rng.choice(TOKENS))
        lines[i] = " ".join(toks)
        what = f"line {i + 1} token {k + 1} {old!r} -> {toks[k]!r}"
    return ("\n".join(lines) + "\n").encode("latin-1"), what


def binary_count(rng: np.random.Generator, fmt: str, data: bytes) -> tuple[bytes, str]:
    """The face (STL) or vertex/face (binary PLY) count changed."""
    delta = int(rng.choice([-1, 1, 7, -40, 2**31]))
    if fmt == "stl":
        n = struct.unpack_from("<I", data, 80)[0]
        new = (n + delta) % 2**32
        return data[:80] + struct.pack("<I", new) + data[84:], f"triangle count {n} -> {new}"
    head, _, body = data.partition(b"end_header\n")
    lines = head.decode().split("\n")
    k = int(rng.choice([2, 6]))
    words = lines[k].split(" ")
    old = int(words[2])
    words[2] = str(old + delta)
    lines[k] = " ".join(words)
    return "\n".join(lines).encode() + b"end_header\n" + body, f"{lines[k]!r} (was {old})"


def mesh_case(rng: np.random.Generator, seeds: dict) -> Case:
    """A seed mesh mutated, run through ``preprocess`` or ``map``."""
    fmt = str(rng.choice(list(MESH_FILES)))
    data = seeds[MESH_FILES[fmt]]
    text = fmt in ("off", "obj", "ply")
    r = rng.random()
    if r < 0.3:
        new, what = flip(rng, data)
    elif r < 0.5:
        new, what = truncate(rng, data)
    elif text:
        new, what = edit_lines(rng, data)
    else:
        new, what = binary_count(rng, fmt, data)
    if text:
        ok = well_formed(fmt, new)
        expect = "refuse" if ok is False else "any"
    else:  # a binary file cut short or whose count changed cannot be read as it claims
        expect = "any" if r < 0.3 else "refuse"
    name = "m." + ("ply" if fmt == "plyb" else fmt)
    if rng.random() < 0.5:
        argv = ("preprocess", f"{{dir}}/{name}", *QUICK_PRE)
    else:
        argv = ("map", f"{{dir}}/{name}", "{seeds}/b.off", "-o", "{dir}/out.npz", *QUICK_MAP)
    return Case("mesh", f"{fmt}: {what}", argv, {name: new}, expect)


# --- map files -------------------------------------------------------------------------------

def npz_bytes(arrays: dict, *, pickle: bool = False) -> bytes:
    """A ``.npz`` of ``arrays`` (compressed, as ``SoftMap.save`` writes)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, a in arrays.items():
            member = io.BytesIO()
            np.save(member, a, allow_pickle=pickle)
            _put(zf, name + ".npy", member.getvalue())
    return buf.getvalue()


def seed_arrays(seeds: dict) -> dict[str, np.ndarray]:
    """The entries of the seed map."""
    with np.load(io.BytesIO(seeds["map.npz"]), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


#: Entries whose values cannot be negative (names or name endings).
NONNEGATIVE = ("A", "lambda_", "beta", "_areas", "_lengths", "_n_vertices", "_n_faces")
#: Entries a map file may leave out (older files), and those where NaN means "absent".
OPTIONAL = ("phi", "E_phi", "E_cont", "E_s", "beta", "lambda_star", "_areas", "_edges",
            "_lengths")
NAN_ABSENT = ("lambda_star", "beta", "E_phi", "E_cont", "E_s")


def _named(name: str, names: tuple) -> bool:
    return name in names or any(n.startswith("_") and name.endswith(n) for n in names)


def hostile_entry(rng: np.random.Generator, arrays: dict) -> tuple[dict, str, str]:
    """One entry of the map replaced by a hostile value; returns (arrays, label, expect)."""
    arrays = dict(arrays)
    names = [k for k in arrays if k != "metadata"]
    name = str(rng.choice(names))
    a = arrays[name]
    how = str(rng.choice(["drop", "strings", "complex", "structured", "nonfinite", "shape",
                          "empty", "range", "bool", "float32", "scale"]))
    expect, detail = "refuse", ""
    if how == "drop":
        del arrays[name]
        expect = "any" if _named(name, OPTIONAL) else "refuse"
    elif how == "strings":
        arrays[name] = np.full(a.shape, "x")
    elif how == "complex":
        arrays[name] = a.astype(complex) + 1j
    elif how == "structured":
        arrays[name] = np.zeros(a.shape, dtype=[("a", "f8"), ("b", "i4")])
    elif how == "nonfinite":
        b = a.astype(float).copy()
        value = rng.choice([np.nan, np.inf, -np.inf])
        b.flat[int(rng.integers(b.size))] = value
        arrays[name], detail = b, f"{value}"
        expect = "any" if np.isnan(value) and name in NAN_ABSENT else "refuse"
    elif how == "shape":
        arrays[name] = a.reshape(a.shape + (1,)) if rng.random() < 0.5 else a.ravel()[:-1]
        detail = f"{a.shape} -> {arrays[name].shape}"
    elif how == "empty":
        arrays[name] = a.ravel()[:0]
    elif how == "range":
        if a.dtype.kind not in "iu" or a.ndim == 0:
            b = a.astype(float) * -1.0 - 1.0  # negative counts, areas, lengths, energies
            arrays[name] = b.astype(a.dtype)
            expect = "refuse" if _named(name, NONNEGATIVE) else "any"
        else:
            b, at = a.copy(), int(rng.integers(a.size))
            b.flat[at] = rng.choice([-1, 10**12])
            arrays[name], detail = b, f"element {at} = {b.flat[at]}"
    elif how == "bool":
        arrays[name] = a.astype(bool)
    elif how == "float32":
        arrays[name] = a.astype(np.float32)
        expect = "any"
    else:
        factor = float(rng.choice([2.0, 1e300, 0.0]))
        arrays[name], detail, expect = a * factor, f"x {factor:g}", "any"
    return arrays, f"entry {name}: {how}{' ' + detail if detail else ''}", expect


#: Metadata strings that are not the metadata of a map.
BAD_METADATA = ("[]", "3", "null", '"x"', "{", "{}", '{"format": "softmaps.softmap/999"}',
                "[" * 100000 + "]" * 100000)


def bad_metadata(rng: np.random.Generator, arrays: dict) -> tuple[dict, str]:
    """The metadata entry replaced by something that is not a map's metadata."""
    arrays = dict(arrays)
    text = str(arrays["metadata"])
    others = {"two strings": np.array([text, text]), "bytes": np.array(b"\xff\xfe{}"),
              "uint8 codes": np.frombuffer(text.encode(), np.uint8),
              "missing": None}
    i = int(rng.integers(len(BAD_METADATA) + len(others)))
    if i >= len(BAD_METADATA):
        what = list(others)[i - len(BAD_METADATA)]
        if others[what] is None:
            del arrays["metadata"]
        else:
            arrays["metadata"] = others[what]
        return arrays, f"metadata: {what}"
    text = BAD_METADATA[i]
    arrays["metadata"] = np.array(text)
    return arrays, f"metadata: {text[:40]!r}{'...' if len(text) > 40 else ''}"


def huge_header() -> bytes:
    """A map whose ``A`` entry claims 10^13 float64 elements (and holds none)."""
    head = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        head, {"descr": "<f8", "fortran_order": False, "shape": (10**13,)})
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        _put(zf, "A.npy", head.getvalue())
    return buf.getvalue()


def zip_bomb(arrays: dict, n_bytes: int) -> bytes:
    """The map with ``A`` replaced by ``n_bytes`` of zeros, compressed (about 1000:1)."""
    buf = io.BytesIO(npz_bytes({k: v for k, v in arrays.items() if k != "A"}))
    head = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        head, {"descr": "<f8", "fortran_order": False, "shape": (n_bytes >> 20 << 17,)})
    with zipfile.ZipFile(buf, "a", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("A.npy", "w", force_zip64=True) as fh:
            fh.write(head.getvalue())
            chunk = bytes(1 << 20)
            for _ in range(n_bytes >> 20):
                fh.write(chunk)
    return buf.getvalue()


def map_case(rng: np.random.Generator, seeds: dict, *, bomb_bytes: int) -> Case:
    """The seed map damaged or made hostile, run through ``evaluate`` or ``view``."""
    data, arrays = seeds["map.npz"], seed_arrays(seeds)
    files, subprocess_only, meshes = {}, False, False
    src, tgt = "{seeds}/a.off", "{seeds}/b.off"
    r = rng.random()
    if r < 0.3:
        new, what = flip(rng, data)
        expect = "any"
    elif r < 0.45:
        new, what = truncate(rng, data)
        expect = "refuse"
    elif r < 0.7:
        arrays, what, expect = hostile_entry(rng, arrays)
        new = npz_bytes(arrays)
    elif r < 0.82:
        arrays, what = bad_metadata(rng, arrays)
        new, expect = npz_bytes(arrays), "refuse"
    elif r < 0.92:
        expect, new, meshes = "refuse", data, True
        V, W, F = seed_meshes()
        which = int(rng.integers(4))
        if which < 2:  # same counts, other coordinates: not the meshes of the map
            W = W.copy()
            W[int(rng.integers(len(W)))] += 1e-3
            files["other.off"] = mesh_bytes("off", W, F)
            tgt, what = "{dir}/other.off", "target mesh with one vertex moved by 1e-3"
        elif which == 2:
            src, tgt, what = tgt, src, "source and target swapped (same counts)"
        else:
            files["other.obj"] = mesh_bytes("obj", V[::-1].copy(), (len(V) - 1 - F))
            src, what = "{dir}/other.obj", "source with its vertices renumbered"
    else:
        which = int(rng.integers(5))
        what, new = ["a .npy renamed .npz", "an empty file", "a zip of a text file",
                     "an A entry claiming 10^13 elements", f"a zip bomb ({bomb_bytes:.0e} B)"][
            which], None
        if which == 0:
            buf = io.BytesIO()
            np.save(buf, arrays["A"])
            new = buf.getvalue()
        elif which == 1:
            new = b""
        elif which == 2:
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w") as zf:
                _put(zf, "A.txt", "not an array")
            new = buf.getvalue()
        elif which == 3:
            new = huge_header()
        else:
            new, subprocess_only = zip_bomb(arrays, bomb_bytes), bomb_bytes > 300 << 20
        expect = "refuse"
    files["m.npz"] = new
    if rng.random() < 0.5:
        argv = ("evaluate", "{dir}/m.npz", "--source-gt", "{seeds}/gt.vts", "--target-gt",
                "{seeds}/gt.vts")
        if meshes or rng.random() < 0.3:
            argv += ("--source", src, "--target", tgt)
    else:
        argv = ("view", "{dir}/m.npz", src, tgt, "-o", "{dir}/view.html")
    return Case("map", what, argv, files, expect, subprocess_only=subprocess_only)


# --- parameters ------------------------------------------------------------------------------

def _int_in(low: int, high: float = math.inf):
    def ok(text: str) -> bool:
        try:
            return low <= int(text) <= high
        except ValueError:
            return False
    return ok


def _float_in(low: float, high: float = math.inf, *, open_low: bool = False):
    def ok(text: str) -> bool:
        try:
            x = float(text)
        except ValueError:
            return False
        return math.isfinite(x) and (x > low if open_low else x >= low) and x <= high
    return ok


def _one_of(*choices: str):
    return lambda text: text in choices


PRE, MAP = ("preprocess", "{seeds}/a.off", *QUICK_PRE), \
    ("map", "{seeds}/a.off", "{seeds}/b.off", "-o", "{dir}/out.npz", *QUICK_MAP)
#: (command, option, valid value?, cheap to run when valid) of every option fuzzed.
OPTIONS = [
    (PRE, "--patches", _int_in(2), True), (PRE, "--seed", _int_in(0), True),
    (PRE, "--n-eigs", _int_in(3), True), (PRE, "--n-descriptor", _int_in(2, 1000), True),
    (PRE, "--descriptor", _one_of(*DESCRIPTORS), True),
    (PRE, "--phi-mode", _one_of(*PHI_MODES), True),
    (MAP, "--beta", _float_in(0.0, 1.0), False), (MAP, "--lambda", _float_in(0.0), False),
    (MAP, "--lambda-scale", _float_in(0.0, 1.0, open_low=True), False),
    (MAP, "--time-limit", _float_in(0.0, open_low=True), False),
    (MAP, "--garbage-factor", _float_in(1.0), False), (MAP, "--threads", _int_in(1), False),
    (MAP, "--solver", _one_of(*SOLVERS), False),
    (MAP, "--point-map-method", _one_of("argmax", "frechet"), False),
    (("collection", "{seeds}/a.off", "{seeds}/b.off", "--store", "{dir}/store", "--dry-run",
      "-q"), "--workers", _int_in(1), False),
    (("collection", "{seeds}/a.off", "{seeds}/b.off", "--store", "{dir}/store", "--dry-run",
      "-q"), "--connect-timeout", _float_in(0.0, open_low=True), False),
    (("view", "{seeds}/map.npz", "{seeds}/a.off", "{seeds}/b.off", "-o", "{dir}/v.html"),
     "--show", _int_in(0, 3), False),
]
VALUES = ("0", "-1", "-0", "1", "2", "nan", "NaN", "inf", "-inf", "1e308", "1e309", "-1e-300",
          "1.5", "abc", "", " ", "0x10", "1e3", "3.0", "9" * 25, "1_000", "+2", "4.",
          "99999999999999999999", "1e-320", "fast ", "WKS", "mean\n")


def param_value(rng: np.random.Generator) -> str:
    """A value from :data:`VALUES` or a random number of any magnitude (as text)."""
    r = rng.random()
    if r < 0.6:
        return str(rng.choice(VALUES))
    if r < 0.8:
        return str(int(rng.integers(-10, 10**int(rng.integers(1, 19)))))
    return f"{rng.normal():.4g}e{int(rng.integers(-330, 330))}"  # beyond float64 too


def param_case(rng: np.random.Generator, seeds: dict) -> Case:
    """One option given a fuzzed value; values a costly command accepts are redrawn."""
    cmd, option, valid, cheap = OPTIONS[int(rng.integers(len(OPTIONS)))]
    value = param_value(rng)
    for _ in range(50):
        if cheap or not valid(value):
            break
        value = param_value(rng)
    else:
        value = "nan"
    return Case("param", f"{cmd[0]} {option}={value!r}", (*cmd, f"{option}={value}"),
                expect="any" if valid(value) else "refuse")


# --- special files ---------------------------------------------------------------------------

def special_cases(seeds: dict) -> list[Case]:
    """Fixed cases: files that are not regular, odd encodings, extreme coordinates, bad
    ground truth."""
    V, W, F = seed_meshes()
    off = seeds["a.off"].decode()
    pre = lambda path: ("preprocess", path, *QUICK_PRE)  # noqa: E731
    ev = lambda gt: ("evaluate", "{seeds}/map.npz", "--source-gt", "{dir}/gt.vts",  # noqa: E731
                     "--target-gt", "{seeds}/gt.vts")
    return [
        Case("special", "missing file", pre("{dir}/none.off"), expect="refuse"),
        Case("special", "a folder", pre("{dir}/folder.off"), expect="refuse", setup="folder"),
        Case("special", "a link to itself", pre("{dir}/loop.off"), expect="refuse",
             setup="loop"),
        Case("special", "a FIFO", pre("{dir}/fifo.off"), expect="refuse", setup="fifo",
             subprocess_only=True),
        Case("special", "/dev/zero", pre("/dev/zero"), expect="refuse", subprocess_only=True),
        Case("special", "/dev/null", pre("/dev/null"), expect="refuse"),
        Case("special", "300-character file name", pre("{dir}/" + "x" * 300 + ".off"),
             expect="refuse"),
        Case("special", "empty OFF", pre("{dir}/e.off"), {"e.off": b""}, "refuse"),
        Case("special", "OFF header only", pre("{dir}/h.off"), {"h.off": b"OFF\n"}, "refuse"),
        Case("special", "unknown extension", pre("{dir}/m.abc"), {"m.abc": seeds["a.off"]},
             "refuse"),
        Case("special", "OFF text as XYZ", pre("{dir}/m.txt"), {"m.txt": seeds["a.off"]},
             "refuse"),
        Case("special", "Latin-1 comment", pre("{dir}/l.off"),
             {"l.off": off.replace("OFF\n", "OFF\n# caf\xe9 na\xefve\n").encode("latin-1")},
             "accept"),
        Case("special", "CRLF line ends", pre("{dir}/c.off"),
             {"c.off": off.replace("\n", "\r\n").encode()}, "accept"),
        Case("special", "CRLF OBJ", pre("{dir}/c.obj"),
             {"c.obj": seeds["a.obj"].replace(b"\n", b"\r\n")}, "accept"),
        Case("special", "tabs", pre("{dir}/t.off"), {"t.off": off.replace(" ", "\t").encode()},
             "accept"),
        Case("special", "OBJ without faces", pre("{dir}/v.obj"),
             {"v.obj": b"".join(l + b"\n" for l in seeds["a.obj"].split(b"\n")
                                if l.startswith(b"v "))}, "accept"),  # a point cloud
        Case("special", "PLY without faces", pre("{dir}/v.ply"),
             {"v.ply": mesh_bytes("ply", V, F[:0])}, "accept"),
        Case("special", "too few points", pre("{dir}/f.ply"),
             {"f.ply": mesh_bytes("ply", V[:20], F[:0])}, "refuse"),
        Case("special", "sphere scaled by 1e150", pre("{dir}/s.off"),
             {"s.off": mesh_bytes("off", V * 1e150, F)}, "accept"),
        Case("special", "sphere moved by 1e12", pre("{dir}/o.off"),
             {"o.off": mesh_bytes("off", V + 1e12, F, digits=17)}, "accept"),
        Case("special", "every x = 1e308", pre("{dir}/x.off"),
             {"x.off": mesh_bytes("off", np.column_stack([np.full(len(V), 1e308), V[:, 1:]]),
                                  F)}, "any"),
        Case("special", "self map of one file", ("map", "{seeds}/a.off", "{seeds}/a.off", "-o",
             "{dir}/self.npz", *QUICK_MAP), expect="accept"),
        Case("special", "-o equal to --html", ("map", "{seeds}/a.off", "{seeds}/b.off", "-o",
             "{dir}/same.npz", "--html", "{dir}/same.npz", *QUICK_MAP), expect="refuse"),
        Case("special", "view -o equal to the map", ("view", "{dir}/m.npz", "{seeds}/a.off",
             "{seeds}/b.off", "-o", "{dir}/m.npz"), {"m.npz": seeds["map.npz"]}, "refuse"),
        Case("special", "ground truth 10^20", ev("{dir}/gt.vts"),
             {"gt.vts": b"1\n5\n9\n99999999999999999999\n"}, "refuse"),
        Case("special", "ground truth 0 and -1", ev("{dir}/gt.vts"),
             {"gt.vts": b"1\n0\n-1\n20\n"}, "refuse"),
        Case("special", "ground truth nan", ev("{dir}/gt.vts"), {"gt.vts": b"1\nnan\n9\n20\n"},
             "refuse"),
        Case("special", "ground truth of another length", ev("{dir}/gt.vts"),
             {"gt.vts": b"1\n5\n"}, "refuse"),
        Case("special", "empty ground truth", ev("{dir}/gt.vts"), {"gt.vts": b""}, "refuse"),
    ]


# --- the campaign ----------------------------------------------------------------------------

def generate(seeds: dict, seed: int, index: int, *, bomb_bytes: int = 2 << 30) -> Case:
    """Case number ``index`` of the campaign ``seed`` (the same case every time).

    Parameters
    ----------
    seeds : dict of str to bytes
        The unmodified inputs (:func:`make_seeds`).
    seed, index : int
    bomb_bytes : int
        What a zip bomb expands to.

    Returns
    -------
    Case
    """
    rng = np.random.default_rng([seed, index])
    kind = rng.choice(list(KINDS), p=list(KINDS.values()))
    if kind == "mesh":
        return mesh_case(rng, seeds)
    if kind == "map":
        return map_case(rng, seeds, bomb_bytes=bomb_bytes)
    if kind == "param":
        return param_case(rng, seeds)
    specials = special_cases(seeds)
    return specials[int(rng.integers(len(specials)))]


def judge(case: Case, rc: int | None, err: str, new_files: list[str],
          escaped: str | None = None) -> str:
    """The outcome of one run (see the module notes).

    Parameters
    ----------
    case : Case
    rc : int or None
        Exit code; None when the run was stopped at its time limit.
    err : str
        Everything it printed on stderr.
    new_files : list of str
        Files in its folder that it did not start with.
    escaped : str or None
        The exception that escaped ``main()`` (in-process runs).

    Returns
    -------
    str
    """
    lines = [s for s in err.splitlines() if s.strip()]
    errors = [s for s in lines if not s.startswith("warning:")]
    if rc is None:
        return "hang"
    if escaped is not None or "Traceback (most recent call last)" in err:
        return "traceback"
    if rc == 1:
        return "internal"
    if rc not in (0, 2):
        return "crash"
    if rc == 2 and errors and errors[0].startswith("usage:"):
        return "usage" if ": error: " in errors[-1] and case.expect != "accept" else "noisy"
    if rc == 2 and (len(errors) != 1 or not errors[0].startswith("softmaps: error: ")):
        return "noisy"
    if rc != 0 and new_files:
        return "wrote"
    if rc == 0 and case.expect == "refuse":
        return "warned" if len(lines) > len(errors) else "accepted"
    if rc == 2 and case.expect == "accept":
        return "rejected"
    return "ok" if rc == 0 else "refused"


def listing(folder: Path) -> set[str]:
    """Every path under ``folder``, relative (links not followed)."""
    return {str(p.relative_to(folder)) for p in folder.rglob("*")} if folder.exists() else set()


def run_subprocess(case: Case, folder: Path, seeds: Path, timeout: float) -> dict:
    """Run one case in a fresh Python process; its record (outcome, exit code, stderr)."""
    case.prepare(folder)
    before = listing(folder)
    cmd = [sys.executable, "-m", "softmaps.cli.main", *case.resolve(folder, seeds)]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env,
                            start_new_session=True)
    try:
        _, err = proc.communicate(timeout=timeout)
        rc = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        _, err = proc.communicate()
        rc = None
    err = err.decode(errors="replace")
    new = sorted(listing(folder) - before)
    err = err.replace(str(folder), "{dir}").replace(str(seeds), "{seeds}")
    return dict(outcome=judge(case, rc, err, new), rc=rc, stderr=err[-2000:], new_files=new,
                seconds=round(time.perf_counter() - t, 2))


def reproducer(case: Case, index: int, seed: int, record: dict) -> dict:
    """A failure as the report lists it: the command, its stderr, the input files."""
    files = {name: base64.b64encode(data).decode() for name, data in case.files.items()
             if len(data) <= 64 << 10}
    return dict(index=index, kind=case.kind, label=case.label, outcome=record["outcome"],
                rc=record["rc"], expect=case.expect, argv=list(case.argv),
                stderr=record["stderr"], new_files=record["new_files"], files_base64=files,
                setup=case.setup,
                rerun=f"python benchmarks/fuzz.py --seed {seed} --case {index} --keep DIR")


def campaign(n_cases: int, seed: int, timeout: float, jobs: int, work: Path) -> dict:
    """Run cases ``0 .. n_cases - 1`` and summarise them.

    Returns
    -------
    dict
        ``counts`` by outcome, ``by_kind``, ``failures`` (with :func:`reproducer` records),
        ``seconds``.
    """
    seeds_dir = work / "seeds"
    seeds = make_seeds(seeds_dir)
    cases = [generate(seeds, seed, i) for i in range(n_cases)]
    t = time.perf_counter()

    def one(i: int) -> dict:
        return run_subprocess(cases[i], work / f"case{i:05d}", seeds_dir, timeout)

    with ThreadPoolExecutor(jobs) as pool:
        records = list(pool.map(one, range(n_cases)))
    counts, by_kind, failures = {}, {}, []
    for i, (case, rec) in enumerate(zip(cases, records)):
        counts[rec["outcome"]] = counts.get(rec["outcome"], 0) + 1
        kind = by_kind.setdefault(case.kind, {})
        kind[rec["outcome"]] = kind.get(rec["outcome"], 0) + 1
        if rec["outcome"] in FAILURES:
            failures.append(reproducer(case, i, seed, rec))
    slowest = max(records, key=lambda r: r["seconds"])["seconds"] if records else 0.0
    return dict(cases=n_cases, seed=seed, timeout=timeout, counts=dict(sorted(counts.items())),
                by_kind=by_kind, n_failures=len(failures), seconds=round(time.perf_counter() - t),
                slowest_case_seconds=slowest, failures=failures)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=1000, help="number of cases (1000)")
    ap.add_argument("--seed", type=int, default=0, help="campaign seed (0)")
    ap.add_argument("--timeout", type=float, default=60.0,
                    help="seconds before a case counts as a hang (60)")
    ap.add_argument("--jobs", type=int, default=2, help="cases run at once (2)")
    ap.add_argument("--out", default=HERE / "results" / "fuzz.json", help="summary (JSON)")
    ap.add_argument("--case", type=int, default=None, help="run only this case")
    ap.add_argument("--keep", default=None, metavar="DIR",
                    help="with --case: write its files into DIR and keep them")
    args = ap.parse_args()
    if args.case is not None:
        work = Path(args.keep or tempfile.mkdtemp(prefix="softmaps-fuzz-"))
        seeds = make_seeds(work / "seeds")
        case = generate(seeds, args.seed, args.case)
        rec = run_subprocess(case, work / "case", work / "seeds", args.timeout)
        argv = " ".join(case.resolve(work / "case", work / "seeds"))
        print(f"{case.kind}: {case.label}\nsoftmaps {argv}\nexpect {case.expect}; outcome "
              f"{rec['outcome']} (exit {rec['rc']})\n{rec['stderr']}")
        return 0
    from table1 import write_atomic

    with tempfile.TemporaryDirectory(prefix="softmaps-fuzz-") as work:
        summary = campaign(args.cases, args.seed, args.timeout, args.jobs, Path(work))
    summary["command"] = "python benchmarks/fuzz.py " + " ".join(sys.argv[1:])
    write_atomic(Path(args.out), json.dumps(summary, indent=1) + "\n")
    print(json.dumps({k: summary[k] for k in ("cases", "counts", "n_failures", "seconds")}))
    for f in summary["failures"]:
        print(f"  {f['outcome']:9} case {f['index']:5}: {f['label']} -> "
              f"{f['stderr'].strip().splitlines()[-1] if f['stderr'].strip() else ''}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    sys.exit(main())
