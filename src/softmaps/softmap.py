"""The :class:`SoftMap` result and its ``.npz`` file format.

Direction: the source surface indexes rows (axis 0), the target columns. ``A[i, j]`` is the
probability of the pair (source patch ``U_i``, target patch ``V_j``); row ``i`` normalised is the
forward soft map of ``U_i``, column ``j`` normalised the backward soft map of ``V_j``.

The pipeline that computes a map, :func:`softmaps.pipeline.soft_map`, is importable from here
too, as are the parameter defaults of :mod:`softmaps.params`.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import MapFileError, ParameterError
from ._files import show_path
from .npz import read_npz, write_npz
from .params import (DEFAULT_LAMBDA_SCALE, DEFAULT_PATCHES, DEFAULT_PHI_MODE,  # noqa: F401
                     DEFAULT_SOLVER, MODES, PAPER_RECIPE)
from .patches import Patches

if TYPE_CHECKING:
    from .mesh import Mesh, MeshLike

__all__ = ["SoftMap", "FORMAT", "mesh_digest"]

#: Layout name stored in the metadata of every soft-map file.
FORMAT = "softmaps.softmap/1"
_REQUIRED = ("A", "source_labels", "target_labels", "source_centers", "target_centers",
             "lambda_", "source_n_vertices", "source_n_faces", "target_n_vertices",
             "target_n_faces")
#: Names of :mod:`softmaps.pipeline` importable from this module.
_PIPELINE = ("soft_map", "build_program", "map_from_solution", "LAMBDA_STAR_TOL")


def mesh_digest(mesh: "MeshLike") -> str:
    """SHA-256 digest of a mesh's content, as a map records it for each of its two meshes.

    The digest covers the mesh as the pipeline uses it (validated, cleaned and normalised by
    :func:`softmaps.mesh.load_mesh`): a line ``"softmaps.mesh/1 n m"`` with the vertex and
    face counts, then the bytes of ``V`` as little-endian float64 and of ``F`` as
    little-endian int64, both in C order. Two meshes with the same counts but other
    coordinates or connectivity get different digests.

    Parameters
    ----------
    mesh : Mesh, path or (V, F)
        Turned into a :class:`~softmaps.mesh.Mesh` by :func:`softmaps.mesh.as_mesh` first.

    Returns
    -------
    str
        64 lowercase hexadecimal digits.
    """
    from .mesh import as_mesh

    m = as_mesh(mesh)
    V = np.ascontiguousarray(m.V, dtype="<f8")
    F = np.ascontiguousarray(m.F, dtype="<i8")
    h = hashlib.sha256(f"softmaps.mesh/1 {len(V)} {len(F)}\n".encode("ascii"))
    h.update(V.tobytes())
    h.update(F.tobytes())
    return h.hexdigest()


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
        Relative sharpness weight the map was solved at (see :mod:`softmaps.program`): the
        parameter's, or for a refined map its last round's (at least
        :data:`softmaps.refine.SPECTRAL_BETA` in a spectral round).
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
                  mesh: "MeshLike | None" = None, *,
                  allow_other_mesh: bool = False) -> np.ndarray:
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
            computed on; needed by ``"frechet"`` for its geodesic distances. Checked with
            :meth:`check_meshes`.
        allow_other_mesh : bool, default False
            See :meth:`check_meshes`.

        Returns
        -------
        (n,) int64
            0-based vertex ids on the other surface, one per vertex of this side.

        Raises
        ------
        ParameterError
            Unknown direction or method, ``"frechet"`` without a mesh.
        MapFileError
            ``mesh`` is not the mesh the map was computed on (see :meth:`check_meshes`).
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
        side = "target" if fwd else "source"
        self.check_meshes(**{side: m, f"{side}_name": m.name}, allow_other_mesh=allow_other_mesh)
        solver = GeodesicSolver(m)
        dists = np.stack([solver.distance(int(c)) for c in there.centers])
        return expected_point_map(A, here.labels, dists)

    @property
    def sharpness_ratio(self) -> float:
        """``N1 N2 ||A||^2``: sharpness relative to the uniform map (1 = uniform)."""
        return float(self.A.size * self.E_s)

    @property
    def source_digest(self) -> str | None:
        """:func:`mesh_digest` of the source mesh the map was computed on (None in files
        written before maps recorded it)."""
        return self.metadata.get("source_digest")

    @property
    def target_digest(self) -> str | None:
        """:func:`mesh_digest` of the target mesh (None in files written before maps
        recorded it)."""
        return self.metadata.get("target_digest")

    @property
    def notes(self) -> list[str]:
        """What the pipeline found worth saying about the result (a uniform map, lambda* = 0,
        a sharpness weight that flattens the map...); empty when nothing."""
        return list(self.metadata.get("notes", []))

    def check_meshes(self, source: "Mesh | None" = None, target: "Mesh | None" = None, *,
                     source_name: str = "source mesh", target_name: str = "target mesh",
                     allow_other_mesh: bool = False) -> None:
        """Raise :class:`MapFileError` unless the meshes given are those the map was computed on.

        A map records the :func:`mesh_digest` of both its meshes; a mesh whose digest differs
        is refused even when its vertex and face counts are the same (another pose of the same
        template, for instance). Maps without digests are checked by their counts only.

        Parameters
        ----------
        source, target : Mesh, optional
            The meshes to check (either may be left out).
        source_name, target_name : str
            How the meshes are named in the message.
        allow_other_mesh : bool, default False
            Skip the digest comparison, keeping the count check: the map is then used on a
            mesh it was not computed on, and its patches, probabilities and any scores or
            pictures made from them describe the other mesh's vertices only by their ids.

        Raises
        ------
        MapFileError
            A count or digest differs (the message says which side, or that source and target
            look swapped).
        """
        given = {"source": source, "target": target}
        names = {"source": source_name, "target": target_name}

        def problem(side: str, mesh: "Mesh", as_side: str) -> str | None:
            nv, nf = (getattr(self, f"{as_side}_n_vertices"), getattr(self, f"{as_side}_n_faces"))
            labels = getattr(self, f"{as_side}_patches").labels
            if (nv, nf, len(labels)) != (mesh.n_vertices, mesh.n_faces, mesh.n_vertices):
                return (f"the soft map does not match the {side} mesh: it was computed on "
                        f"{nv} vertices / {nf} faces, {names[side]} has {mesh.n_vertices} "
                        f"vertices / {mesh.n_faces} faces")
            stored = getattr(self, f"{as_side}_digest")
            if stored is None or allow_other_mesh:
                return None
            digest = mesh_digest(mesh)
            if digest != stored:
                return (f"{names[side]} is not the {side} mesh the map was computed on (digest "
                        f"{digest[:12]}, the map's {stored[:12]}); allow_other_mesh "
                        "(--allow-other-mesh) uses it anyway")
            return None

        found = {side: problem(side, m, side) for side, m in given.items() if m is not None}
        bad = [side for side, why in found.items() if why is not None]
        if not bad:
            return
        if (source is not None and target is not None and problem("source", source, "target")
                is None and problem("target", target, "source") is None):
            raise MapFileError("the soft map does not match the meshes: source and target look "
                               "swapped (give the source mesh first)")
        raise MapFileError(found[bad[0]])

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
            *(f"note        {n}" for n in self.notes),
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
            Missing path or not a regular file, corrupt or foreign file, entries too large for
            the file (see :mod:`softmaps.npz`), or contents of the wrong dtype, shape or range
            (labels, centres and graph edges within their patches and vertices, centres
            distinct, areas and lengths finite and non-negative, scalars being scalars,
            metadata fields of the right types). The message is one line naming the file.
        """
        from ._mapfile import MapFileReader

        data, meta = read_npz(path, format=FORMAT, required=_REQUIRED, what="soft-map file")
        return cls(**MapFileReader(show_path(path), data, meta).fields())


def __getattr__(name: str):
    # The pipeline imports this module; its names are resolved here on first use.
    if name in _PIPELINE:
        from . import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
