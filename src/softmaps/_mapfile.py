"""The checks that turn the entries of a soft-map file into :class:`~softmaps.softmap.SoftMap`
fields.

:func:`softmaps.npz.read_npz` has already refused anything that is not a plain zip of plain
arrays within the size limits; here every entry is checked for its dtype, shape, range and
finiteness, and the metadata fields the map uses for their types.
"""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from .errors import MapFileError
from .params import MODES
from .patches import Patches

#: A mesh digest as stored in a map's metadata: 64 lowercase hexadecimal digits (SHA-256).
DIGEST_PATTERN = re.compile(r"[0-9a-f]{64}")
#: Metadata keys holding the digests of the two meshes.
DIGEST_KEYS = ("source_digest", "target_digest")


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


class MapFileReader:
    """Checks the entries of a soft-map file while turning them into :class:`SoftMap` fields.

    Parameters
    ----------
    path : str
        The file, as shown in messages.
    data : dict of str to ndarray
        The file's arrays (see :meth:`SoftMap.save`).
    meta : dict
        Its parsed metadata.
    """

    def __init__(self, path: str | Path, data: dict, meta: dict) -> None:
        self.path, self.data, self.meta = str(path), data, meta

    def fail(self, what: str) -> MapFileError:
        """The error naming the file and what is wrong with it."""
        return MapFileError(f"{self.path}: {what}")

    def array(self, name: str, kinds: str, ndim: int, default=None) -> np.ndarray:
        """Entry ``name``: an ``ndim``-d array of a dtype kind in ``kinds``, finite if real."""
        a = self.data.get(name, default)
        if not isinstance(a, np.ndarray) or a.dtype.kind not in kinds or a.ndim != ndim:
            raise self.fail(f"{name} is not a {ndim}-d {'integer' if kinds == 'iu' else 'real'}"
                            " array")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise self.fail(f"{name} has non-finite values")
        return a

    def scalar(self, name: str, *, integer: bool = False, finite: bool = True,
               low: float | None = None):
        """Entry ``name``: a 0-d number, finite (NaN too unless ``finite``), ``>= 0`` for
        integers and ``>= low`` when given."""
        a = self.data.get(name, np.array(np.nan))
        kinds = "iu" if integer else "iuf"
        if not isinstance(a, np.ndarray) or a.shape != () or a.dtype.kind not in kinds:
            raise self.fail(f"{name} is not a {'integer' if integer else 'real'} scalar")
        if integer:
            if int(a) < 0:
                raise self.fail(f"{name} must be >= 0, got {int(a)}")
            return int(a)
        value = float(a)
        if np.isnan(value) and not finite:  # NaN stands for "absent" in these entries
            return value
        if not np.isfinite(value):
            raise self.fail(f"{name} must be finite, got {value}")
        if low is not None and value < low:
            raise self.fail(f"{name} must be >= {low:g}, got {value}")
        return value

    def probability_matrix(self) -> np.ndarray:
        """``A``: a non-empty 2-d real array, non-negative, summing to 1."""
        A = self.array("A", "f", 2).astype(np.float64)
        if A.size == 0 or (A < 0).any() or abs(A.sum() - 1) > 1e-6:
            raise self.fail("A is not a probability matrix")
        return A

    def patches(self, side: str, N: int, n: int) -> Patches:
        """The patches of one side: ``N`` patches on a mesh of ``n`` vertices."""
        labels = self.array(f"{side}_labels", "iu", 1).astype(np.int64)
        centers = self.array(f"{side}_centers", "iu", 1).astype(np.int64)
        if labels.shape != (n,) or centers.shape != (N,) or (
                n and (labels.min() < 0 or labels.max() >= N)):
            raise self.fail(f"{side} patch labels do not match A")
        if N and (centers.min() < 0 or centers.max() >= n):
            raise self.fail(f"{side} patch centres are not vertices of the mesh")
        if len(np.unique(centers)) != N:
            raise self.fail(f"{side} patch centres are not distinct")
        if N and not (labels[centers] == np.arange(N)).all():
            raise self.fail(f"{side} patch centres do not lie in their own patches")
        areas = self.array(f"{side}_areas", "iuf", 1, np.zeros(N)).astype(np.float64)
        edges = self.array(f"{side}_edges", "iu", 2, np.zeros((0, 2), np.int64))
        lengths = self.array(f"{side}_lengths", "iuf", 1, np.zeros(0)).astype(np.float64)
        if areas.shape != (N,) or (areas < 0).any():
            raise self.fail(f"{side} patch areas do not match A")
        if edges.shape[1:] != (2,) or lengths.shape != (len(edges),) or (lengths < 0).any() or (
                len(edges) and (edges.min() < 0 or edges.max() >= N
                                or (edges[:, 0] >= edges[:, 1]).any())):
            raise self.fail(f"{side} patch graph does not match A")
        return Patches(labels=labels, centers=centers, areas=areas,
                       edges=edges.astype(np.int64), lengths=lengths)

    def metadata_fields(self) -> dict[str, Any]:
        """``mode``, ``solver``, ``status``, ``gap`` and ``timings``, checked; the digests and
        notes checked where present."""
        meta = self.meta
        mode = meta.get("mode", "auto")
        if mode not in MODES:
            raise self.fail(f"unknown mode {str(mode)[:40]!r}")
        solver, status = meta.get("solver", "unknown"), meta.get("status", "unknown")
        gap, timings = meta.get("gap"), meta.get("timings", {})
        if not isinstance(solver, str) or not isinstance(status, str):
            raise self.fail("solver and status must be strings")
        if gap is not None and not (_number(gap) and math.isfinite(gap) and gap >= 0):
            raise self.fail("gap must be a finite number >= 0")
        if not isinstance(timings, dict) or not all(
                _number(v) and math.isfinite(v) for v in timings.values()):
            raise self.fail("timings must map steps to seconds")
        for key in DIGEST_KEYS:
            digest = meta.get(key)
            if digest is not None and not (isinstance(digest, str)
                                           and DIGEST_PATTERN.fullmatch(digest)):
                raise self.fail(f"{key} is not a SHA-256 digest (64 hexadecimal digits)")
        notes = meta.get("notes", [])
        if not isinstance(notes, list) or not all(isinstance(n, str) for n in notes):
            raise self.fail("notes must be a list of strings")
        return dict(mode=mode, solver=solver, status=status, gap=gap, timings=timings)

    def fields(self) -> dict[str, Any]:
        """Every :class:`SoftMap` field, checked against each other."""
        A = self.probability_matrix()
        n1 = self.scalar("source_n_vertices", integer=True)
        n2 = self.scalar("target_n_vertices", integer=True)
        phi = self.data.get("phi")
        phi = np.full(A.shape, np.nan) if phi is None else self.array("phi", "f", 2)
        if phi.shape != A.shape:
            raise self.fail("phi does not match A")
        lam_star = self.scalar("lambda_star", finite=False, low=0.0)
        return dict(
            A=A, lambda_=self.scalar("lambda_", low=0.0),
            beta=self.scalar("beta", finite=False, low=0.0),
            E_phi=self.scalar("E_phi", finite=False), E_cont=self.scalar("E_cont", finite=False),
            E_s=self.scalar("E_s", finite=False),
            source_patches=self.patches("source", A.shape[0], n1),
            target_patches=self.patches("target", A.shape[1], n2), phi=phi.astype(np.float64),
            source_n_vertices=n1, source_n_faces=self.scalar("source_n_faces", integer=True),
            target_n_vertices=n2, target_n_faces=self.scalar("target_n_faces", integer=True),
            metadata=self.meta, lambda_star=None if not np.isfinite(lam_star) else lam_star,
            **self.metadata_fields())
