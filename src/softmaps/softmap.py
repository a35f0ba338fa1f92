"""The :class:`SoftMap` result and its ``.npz`` file format.

Direction: the source surface indexes rows (axis 0), the target columns. ``A[i, j]`` is the
probability of the pair (source patch ``U_i``, target patch ``V_j``); row ``i`` normalised is the
forward soft map of ``U_i``, column ``j`` normalised the backward soft map of ``V_j``.

The pipeline that computes a map, :func:`softmaps.pipeline.soft_map`, is importable from here
too, as are the parameter defaults of :mod:`softmaps.params`.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import MapFileError, ParameterError
from .npz import read_npz, write_npz
from .params import (DEFAULT_LAMBDA_SCALE, DEFAULT_PATCHES, DEFAULT_PHI_MODE,  # noqa: F401
                     DEFAULT_SOLVER, MODES, PAPER_RECIPE)
from .patches import Patches

if TYPE_CHECKING:
    from .mesh import MeshLike

__all__ = ["SoftMap", "FORMAT"]

#: Layout name stored in the metadata of every soft-map file.
FORMAT = "softmaps.softmap/1"
_REQUIRED = ("A", "source_labels", "target_labels", "source_centers", "target_centers",
             "lambda_", "source_n_vertices", "source_n_faces", "target_n_vertices",
             "target_n_faces")
#: Names of :mod:`softmaps.pipeline` importable from this module.
_PIPELINE = ("soft_map", "build_program", "map_from_solution", "LAMBDA_STAR_TOL")


@dataclass(frozen=True, eq=False)
class SoftMap:
    """A soft correspondence between two patch-decomposed surfaces.

    Attributes
    ----------
    A : (N1, N2) float64
        Probability matrix, ``A >= 0``, ``A.sum() == 1``; rows are source patches.
    lambda_ : float
        Continuity weight of the map: ``lambda*`` for the automatic program, else the weight
        the fixed-lambda program was solved at.
    mode : {"auto", "scaled", "fixed"}
        ``"auto"``: the automatic program's map (lambda = lambda*, the paper's recipe);
        ``"scaled"``: the fixed program at ``lambda_scale * lambda*``; ``"fixed"``: at a
        given lambda.
    beta : float
        Relative sharpness weight (see :mod:`softmaps.program`).
    E_phi, E_cont, E_s : float
        Descriptor energy ``<Phi, A>``, continuity (max exact GEMD over both graphs' edges)
        and sharpness ``||A||_F^2``.
    source_patches, target_patches : Patches
        Patches of the source (``N1``) and target (``N2``) surfaces.
    phi : (N1, N2) float64
        Descriptor distances used.
    source_n_vertices, source_n_faces, target_n_vertices, target_n_faces : int
        Sizes of the meshes the map was computed on.
    solver : str
        Solver that produced the map.
    status : str
        ``"optimal"``, or how the solver stopped short (``"time_limit"``, ``"max_iter"``...).
    gap : float or None
        Certified relative optimality gap, where the solver gives one.
    timings : dict of str to float
        Seconds per step.
    metadata : dict
        Parameters, versions, mesh names (JSON-serialisable).
    lambda_star : float or None
        ``lambda*`` of the automatic program where it was solved (modes auto and scaled).
    """

    A: np.ndarray
    lambda_: float
    mode: str
    beta: float
    E_phi: float
    E_cont: float
    E_s: float
    source_patches: Patches
    target_patches: Patches
    phi: np.ndarray
    source_n_vertices: int
    source_n_faces: int
    target_n_vertices: int
    target_n_faces: int
    solver: str = "unknown"
    status: str = "optimal"
    gap: float | None = None
    timings: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    lambda_star: float | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """``(N1, N2)``: source and target patch counts."""
        return self.A.shape

    @property
    def forward(self) -> np.ndarray:
        """Row-normalised ``A``, ``(N1, N2)``: row i is the distribution over target patches
        of ``U_i``."""
        from .analysis import normalise_rows

        return normalise_rows(self.A)

    @property
    def backward(self) -> np.ndarray:
        """Column-normalised ``A``, transposed, ``(N2, N1)``: row j is the distribution over
        source patches of ``V_j``."""
        from .analysis import normalise_rows

        return normalise_rows(self.A.T)

    def point_map(self, direction: str = "forward", method: str = "argmax",
                  mesh: "MeshLike | None" = None) -> np.ndarray:
        """A vertex-to-vertex map read off the soft map.

        ``"argmax"``: every vertex goes to the centre of the most probable patch of its
        patch's distribution. ``"frechet"``: to the vertex minimising the expected squared
        geodesic distance to the patch centres under that distribution (a geodesic Frechet
        mean: it lands between the candidates when the map hesitates between neighbours,
        and on one of them when it hesitates between far-apart places such as the two sides
        of a symmetric shape).

        Parameters
        ----------
        direction : {"forward", "backward"}
            ``"forward"``: a target vertex for every source vertex; ``"backward"``: a source
            vertex for every target vertex.
        method : {"argmax", "frechet"}
        mesh : Mesh, path or (V, F), optional
            The surface mapped onto (the target for ``"forward"``), the one the map was
            computed on; needed by ``"frechet"`` for its geodesic distances.

        Returns
        -------
        (n,) int64
            0-based vertex ids on the other surface, one per vertex of this side.

        Raises
        ------
        ParameterError
            Unknown direction or method, ``"frechet"`` without a mesh.
        MapFileError
            ``mesh`` does not match the map's vertex count.
        """
        from .evaluate.pointmaps import argmax_point_map, expected_point_map
        from .validate import check_choice

        check_choice("direction", direction, ("forward", "backward"))
        check_choice("point-map method", method, ("argmax", "frechet"))
        fwd = direction == "forward"
        A = self.A if fwd else self.A.T
        here, there = ((self.source_patches, self.target_patches) if fwd
                       else (self.target_patches, self.source_patches))
        if method == "argmax":
            return argmax_point_map(A, here.labels, there.centers)
        if mesh is None:
            raise ParameterError("the 'frechet' point map needs the mesh mapped onto "
                                 f"(the {'target' if fwd else 'source'})")
        from .mesh import as_mesh
        from .patches import GeodesicSolver

        m = as_mesh(mesh)
        n = self.target_n_vertices if fwd else self.source_n_vertices
        if m.n_vertices != n:
            raise MapFileError(f"{m.name} has {m.n_vertices} vertices; the map's "
                               f"{'target' if fwd else 'source'} has {n}")
        solver = GeodesicSolver(m)
        dists = np.stack([solver.distance(int(c)) for c in there.centers])
        return expected_point_map(A, here.labels, dists)

    @property
    def sharpness_ratio(self) -> float:
        """``N1 N2 ||A||^2``: sharpness relative to the uniform map (1 = uniform)."""
        return float(self.A.size * self.E_s)

    def summary(self) -> str:
        """A few lines for people: sizes, lambda, energies, solver and times.

        Returns
        -------
        str
        """
        N1, N2 = self.shape
        t = ", ".join(f"{k} {v:.2f} s" for k, v in self.timings.items())
        gap = "" if self.gap is None else f", gap {self.gap:.1e}"
        lam = "lambda*" if self.mode == "auto" else "lambda"
        scaled = ""
        if self.mode == "scaled" and self.lambda_star:
            scaled = f" ({self.lambda_ / self.lambda_star:.3g} x lambda* {self.lambda_star:.6g})"
        return "\n".join([
            f"patches     {N1} (source, {self.source_n_vertices} vertices) x "
            f"{N2} (target, {self.target_n_vertices} vertices)",
            f"{lam:<11} {self.lambda_:.6g}{scaled}   beta {self.beta:g}",
            f"energies    E_phi {self.E_phi:.6g}   E_cont {self.E_cont:.6g}   "
            f"E_s {self.E_s:.4g} ({self.sharpness_ratio:.2f} x uniform)",
            f"solver      {self.solver}: {self.status}{gap}",
            f"times       {t}",
        ])

    # -- persistence -------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write the map to one ``.npz`` file, atomically (temporary file, then rename).

        The file holds plain arrays readable without this package: ``A``, ``source_labels``,
        ``target_labels``, ``source_centers``, ``target_centers``, ``lambda_``, vertex and face
        counts, patch graphs, ``phi``, energies, and ``metadata`` (a JSON string).

        Parameters
        ----------
        path : path-like
            Output file, ending in ``.npz``.

        Returns
        -------
        Path
        """
        arrays = dict(A=self.A, lambda_=np.float64(self.lambda_), phi=self.phi,
                      E_phi=np.float64(self.E_phi), E_cont=np.float64(self.E_cont),
                      E_s=np.float64(self.E_s), beta=np.float64(self.beta),
                      lambda_star=np.float64(np.nan if self.lambda_star is None
                                             else self.lambda_star),
                      source_n_vertices=np.int64(self.source_n_vertices),
                      source_n_faces=np.int64(self.source_n_faces),
                      target_n_vertices=np.int64(self.target_n_vertices),
                      target_n_faces=np.int64(self.target_n_faces))
        for side, p in (("source", self.source_patches), ("target", self.target_patches)):
            arrays.update({f"{side}_labels": p.labels, f"{side}_centers": p.centers,
                           f"{side}_areas": p.areas, f"{side}_edges": p.edges,
                           f"{side}_lengths": p.lengths})
        meta = dict(self.metadata, format=FORMAT, mode=self.mode, solver=self.solver,
                    status=str(self.status), gap=self.gap, timings=self.timings)
        return write_npz(path, arrays, meta, format=FORMAT)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SoftMap":
        """Read a map written by :meth:`save`, checking every entry.

        Parameters
        ----------
        path : path-like

        Returns
        -------
        SoftMap

        Raises
        ------
        MapFileError
            Missing, corrupt or foreign file, or inconsistent contents.
        """
        data, meta = read_npz(path, format=FORMAT, required=_REQUIRED, what="soft-map file")
        return _Reader(Path(path), data, meta).soft_map()


class _Reader:
    """Checks the entries of a soft-map file while turning them into a :class:`SoftMap`."""

    def __init__(self, path: Path, data: dict, meta: dict) -> None:
        self.path, self.data, self.meta = path, data, meta

    def fail(self, what: str) -> MapFileError:
        return MapFileError(f"{self.path}: {what}")

    def array(self, name: str, kinds: str, ndim: int, default=None) -> np.ndarray:
        a = self.data.get(name, default)
        if not isinstance(a, np.ndarray) or a.dtype.kind not in kinds or a.ndim != ndim:
            raise self.fail(f"{name} is not a {ndim}-d {'integer' if kinds == 'iu' else 'real'}"
                            " array")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise self.fail(f"{name} has non-finite values")
        return a

    def scalar(self, name: str, *, integer: bool = False, finite: bool = True):
        a = self.data.get(name, np.array(np.nan))
        kinds = "iu" if integer else "iuf"
        if not isinstance(a, np.ndarray) or a.shape != () or a.dtype.kind not in kinds:
            raise self.fail(f"{name} is not a {'integer' if integer else 'real'} scalar")
        if integer:
            if int(a) < 0:
                raise self.fail(f"{name} must be >= 0, got {int(a)}")
            return int(a)
        if finite and not np.isfinite(a):
            raise self.fail(f"{name} must be finite, got {float(a)}")
        return float(a)

    def probability_matrix(self) -> np.ndarray:
        A = self.array("A", "f", 2).astype(np.float64)
        if A.size == 0 or (A < 0).any() or abs(A.sum() - 1) > 1e-6:
            raise self.fail("A is not a probability matrix")
        return A

    def patches(self, side: str, N: int, n: int) -> Patches:
        labels = self.array(f"{side}_labels", "iu", 1).astype(np.int64)
        centers = self.array(f"{side}_centers", "iu", 1).astype(np.int64)
        if labels.shape != (n,) or centers.shape != (N,) or (
                n and (labels.min() < 0 or labels.max() >= N)):
            raise self.fail(f"{side} patch labels do not match A")
        if N and (centers.min() < 0 or centers.max() >= n):
            raise self.fail(f"{side} patch centres are not vertices of the mesh")
        areas = self.array(f"{side}_areas", "iuf", 1, np.zeros(N)).astype(np.float64)
        edges = self.array(f"{side}_edges", "iu", 2, np.zeros((0, 2), np.int64))
        lengths = self.array(f"{side}_lengths", "iuf", 1, np.zeros(0)).astype(np.float64)
        if areas.shape != (N,) or (areas < 0).any():
            raise self.fail(f"{side} patch areas do not match A")
        if edges.shape[1:] != (2,) or lengths.shape != (len(edges),) or (lengths < 0).any() or (
                len(edges) and (edges.min() < 0 or edges.max() >= N)):
            raise self.fail(f"{side} patch graph does not match A")
        return Patches(labels=labels, centers=centers, areas=areas,
                       edges=edges.astype(np.int64), lengths=lengths)

    def metadata_fields(self) -> dict[str, Any]:
        meta = self.meta
        mode = meta.get("mode", "auto")
        if mode not in MODES:
            raise self.fail(f"unknown mode {mode!r}")
        solver, status = meta.get("solver", "unknown"), meta.get("status", "unknown")
        gap, timings = meta.get("gap"), meta.get("timings", {})
        if not isinstance(solver, str) or not isinstance(status, str):
            raise self.fail("solver and status must be strings")
        if gap is not None and (isinstance(gap, bool) or not isinstance(gap, (int, float))):
            raise self.fail("gap must be a number")
        if not isinstance(timings, dict) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in timings.values()):
            raise self.fail("timings must map steps to seconds")
        return dict(mode=mode, solver=solver, status=status, gap=gap, timings=timings)

    def soft_map(self) -> SoftMap:
        A = self.probability_matrix()
        n1 = self.scalar("source_n_vertices", integer=True)
        n2 = self.scalar("target_n_vertices", integer=True)
        phi = self.data.get("phi")
        phi = np.full(A.shape, np.nan) if phi is None else self.array("phi", "f", 2)
        if phi.shape != A.shape:
            raise self.fail("phi does not match A")
        lam_star = self.scalar("lambda_star", finite=False)
        return SoftMap(
            A=A, lambda_=self.scalar("lambda_"), beta=self.scalar("beta", finite=False),
            E_phi=self.scalar("E_phi", finite=False), E_cont=self.scalar("E_cont", finite=False),
            E_s=self.scalar("E_s", finite=False),
            source_patches=self.patches("source", A.shape[0], n1),
            target_patches=self.patches("target", A.shape[1], n2), phi=phi.astype(np.float64),
            source_n_vertices=n1, source_n_faces=self.scalar("source_n_faces", integer=True),
            target_n_vertices=n2, target_n_faces=self.scalar("target_n_faces", integer=True),
            metadata=self.meta, lambda_star=None if not np.isfinite(lam_star) else lam_star,
            **self.metadata_fields())


def __getattr__(name: str):
    # The pipeline imports this module; its names are resolved here on first use.
    if name in _PIPELINE:
        from . import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
