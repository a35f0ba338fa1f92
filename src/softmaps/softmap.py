"""The :class:`SoftMap` result and :func:`soft_map`, the one-call pipeline.

Direction: the source surface indexes rows (axis 0), the target columns. ``A[i, j]`` is the
probability of the pair (source patch ``U_i``, target patch ``V_j``); row ``i`` normalised is the
forward soft map of ``U_i``, column ``j`` normalised the backward soft map of ``V_j``.
"""
from __future__ import annotations

import json
import os
import platform
import time
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from ._io import atomic_path, check_writable
from .analysis import normalise_rows
from ._progress import Progress, ProgressLike
from .errors import MapFileError, ParameterError
from .gemd import DEFAULT_GARBAGE_FACTOR
from .mesh import MeshLike
from .patches import Patches
from .preprocess import Shape, check_int, descriptor_distances, preprocess
from .program import DEFAULT_BETA, Program, check_lambda, make_graph
from .solvers import SOLVERS, SolverResult, solve

#: Patches per surface by default for each solver: the reference solvers are exact but slow
#: (HiGHS/Clarabel need about a minute at 30-40 patches; 80 is out of their reach), the
#: structured solver does the paper's 80 in well under a minute.
DEFAULT_PATCHES = {"highs": 30, "clarabel": 30, "fast": 80}
DEFAULT_SOLVER = "fast"
#: Default lambda as a multiple of lambda* (see :func:`soft_map`; chosen in
#: ``benchmarks/study_quality.py``). 1 is the paper's automatic map.
DEFAULT_LAMBDA_SCALE = 0.2
#: The paper's recipe (§4 and Appendix A): lambda = lambda*, Phi the mean L1 WKS difference.
PAPER_RECIPE = dict(lambda_scale=1.0, phi_mode="mean", descriptor="wks")
#: Relative gap to which lambda* is found before a scaled solve: the rule needs lambda* only
#: to about a percent, and the automatic program's last digits are its slowest.
LAMBDA_STAR_TOL = 1e-2
MODES = ("auto", "scaled", "fixed")
#: Default descriptor distance (see :func:`softmaps.preprocess.descriptor_distances`).
DEFAULT_PHI_MODE = "mean"
FORMAT = "softmaps.softmap/1"
_REQUIRED = ("A", "source_labels", "target_labels", "source_centers", "target_centers",
             "lambda_", "source_n_vertices", "source_n_faces", "target_n_vertices",
             "target_n_faces", "metadata")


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
    phi : (N1, N2) float64
        Descriptor distances used.
    source_n_vertices, source_n_faces, target_n_vertices, target_n_faces : int
    solver : str
    status : str
        ``"optimal"`` or ``"time_limit"``.
    gap : float or None
        Certified relative optimality gap, where the solver gives one.
    timings : dict
        Seconds per step.
    metadata : dict
        Parameters, versions and seed (JSON-serialisable).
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
        return self.A.shape

    @property
    def forward(self) -> np.ndarray:
        """Row-normalised ``A`` ``(N1, N2)``: row i is the distribution over target patches of U_i."""
        return normalise_rows(self.A)

    @property
    def backward(self) -> np.ndarray:
        """Column-normalised ``A``, transposed ``(N2, N1)``: row j is the distribution of V_j."""
        return normalise_rows(self.A.T)

    @property
    def sharpness_ratio(self) -> float:
        """``N1 N2 ||A||^2``: sharpness relative to the uniform map (1 = uniform)."""
        return float(self.A.size * self.E_s)

    def summary(self) -> str:
        """A few lines for people: sizes, lambda, energies, solver and times."""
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
        """
        path = Path(path)
        if path.suffix != ".npz":
            raise ParameterError(f"soft-map files end in .npz, got {path.name}")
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
                    status=self.status, gap=self.gap, timings=self.timings)
        arrays["metadata"] = np.array(json.dumps(meta))
        with atomic_path(path, suffix=".npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SoftMap":
        """Read a map written by :meth:`save`.

        Raises
        ------
        MapFileError
            Missing, corrupt or foreign file, or inconsistent contents.
        """
        path = Path(path)
        if not path.is_file():
            raise MapFileError(f"soft-map file not found: {path}")
        try:
            with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise MapFileError(f"{path} is not a readable .npz file: {exc}") from None
        missing = [k for k in _REQUIRED if k not in data]
        if missing:
            raise MapFileError(f"{path} is not a soft-map file (missing {', '.join(missing)})")
        try:
            meta = json.loads(str(data["metadata"]))
        except (json.JSONDecodeError, TypeError):
            raise MapFileError(f"{path}: metadata is not valid JSON") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise MapFileError(f"{path}: unknown soft-map format {meta.get('format')!r}")
        A = np.asarray(data["A"], dtype=np.float64)
        if A.ndim != 2 or not np.all(np.isfinite(A)) or (A < 0).any() or abs(A.sum() - 1) > 1e-6:
            raise MapFileError(f"{path}: A is not a probability matrix")

        def patches(side: str, N: int, n: int) -> Patches:
            p = Patches(labels=data[f"{side}_labels"].astype(np.int64),
                        centers=data[f"{side}_centers"].astype(np.int64),
                        areas=data.get(f"{side}_areas", np.zeros(N)),
                        edges=data.get(f"{side}_edges", np.zeros((0, 2), np.int64)),
                        lengths=data.get(f"{side}_lengths", np.zeros(0)))
            if p.labels.shape != (n,) or p.centers.shape != (N,) or (
                    len(p.labels) and (p.labels.min() < 0 or p.labels.max() >= N)):
                raise MapFileError(f"{path}: {side} patch labels do not match A")
            return p

        n1, n2 = int(data["source_n_vertices"]), int(data["target_n_vertices"])
        lam_star = float(data.get("lambda_star", np.nan))
        mode = meta.get("mode", "auto")
        if mode not in MODES:
            raise MapFileError(f"{path}: unknown mode {mode!r}")
        return cls(A=A, lambda_=float(data["lambda_"]), mode=mode,
                   beta=float(data.get("beta", np.nan)), E_phi=float(data.get("E_phi", np.nan)),
                   E_cont=float(data.get("E_cont", np.nan)), E_s=float(data.get("E_s", np.nan)),
                   source_patches=patches("source", A.shape[0], n1),
                   target_patches=patches("target", A.shape[1], n2),
                   phi=data.get("phi", np.full(A.shape, np.nan)),
                   source_n_vertices=n1, source_n_faces=int(data["source_n_faces"]),
                   target_n_vertices=n2, target_n_faces=int(data["target_n_faces"]),
                   solver=meta.get("solver", "unknown"), status=meta.get("status", "unknown"),
                   gap=meta.get("gap"), timings=meta.get("timings", {}), metadata=meta,
                   lambda_star=None if not np.isfinite(lam_star) else lam_star)


def build_program(source: Shape, target: Shape, *, beta: float = DEFAULT_BETA,
                  garbage_factor: float = DEFAULT_GARBAGE_FACTOR,
                  phi_mode: str = "mean") -> Program:
    """The soft-map program of two preprocessed shapes."""
    g1 = make_graph(source.patches.n_patches, source.patches.edges, source.patches.lengths,
                    garbage_factor)
    g2 = make_graph(target.patches.n_patches, target.patches.edges, target.patches.lengths,
                    garbage_factor)
    return Program(descriptor_distances(source, target, phi_mode), g1, g2, beta)


def map_from_solution(program: Program, result: SolverResult, lam: float | None) -> tuple:
    """Normalised map, the lambda it stands for, and its energies.

    For the automatic form, ``lambda* = -<Phi - mean Phi, A> / max GEMD(A)`` (equal to minus the
    LP optimum when ``beta = 0``, and well defined for ``beta > 0``).
    """
    A = np.maximum(result.A, 0.0)
    total = A.sum()
    if not np.isfinite(total) or total <= 0:
        # An all-zero sharpest solution means the uniform map is optimal (lambda* = 0).
        P = np.full(program.shape, 1.0 / (program.shape[0] * program.shape[1]))
        e = program.energies(P)
        return P, 0.0 if lam is None else lam, e
    P = A / total
    e = program.energies(P)
    if lam is None:
        phit = program.phi - program.phi.mean()
        lam = 0.0 if e["E_cont"] <= 0 else float(-(phit * P).sum() / e["E_cont"])
    return P, lam, e


def check_map_parameters(*, solver: str, lam, beta: float, garbage_factor: float,
                         phi_mode: str, lambda_scale: float = 1.0) -> float | None:
    """Validate the parameters of the soft-map program (one place for every caller).

    Returns ``lam`` as a float (or None for automatic lambda).
    """
    from .descriptors import PHI_MODES

    if solver not in SOLVERS:
        raise ParameterError(f"unknown solver {solver!r}; choose from {', '.join(SOLVERS)}")
    if lam is not None:
        lam = check_lambda(lam)
    if not np.isfinite(beta) or beta < 0:
        raise ParameterError(f"beta must be >= 0, got {beta}")
    if not np.isfinite(garbage_factor) or garbage_factor < 1:
        raise ParameterError(f"garbage factor must be >= 1, got {garbage_factor}")
    if phi_mode not in PHI_MODES:
        raise ParameterError(f"unknown Phi mode {phi_mode!r}; choose from {PHI_MODES}")
    check_lambda_scale(lambda_scale)
    return lam


def check_lambda_scale(scale) -> float:
    """``scale`` as a float in ``(0, 1]``, else a :class:`ParameterError`."""
    try:
        scale = float(scale)
    except (TypeError, ValueError):
        raise ParameterError(f"lambda scale must be a number, got {scale!r}") from None
    if not np.isfinite(scale) or not 0 < scale <= 1:
        raise ParameterError(
            f"lambda scale must be in (0, 1], got {scale} (above 1 the optimum is the uniform map)")
    return scale


def _check_status(result: SolverResult, what: str) -> None:
    if result.status != "optimal":
        warnings.warn(f"solver stopped with status {result.status} on the {what}"
                      + ("" if result.gap is None else f" (gap {result.gap:.2e})"), stacklevel=3)


def _versions() -> dict:
    import scipy

    return dict(softmaps=__version__, numpy=np.__version__, scipy=scipy.__version__,
                python=platform.python_version())


def soft_map(
    source: MeshLike | Shape,
    target: MeshLike | Shape,
    n_patches: int | None = None,
    *,
    lam: float | None = None,
    lambda_scale: float = DEFAULT_LAMBDA_SCALE,
    beta: float = DEFAULT_BETA,
    solver: str = DEFAULT_SOLVER,
    seed: int = 0,
    garbage_factor: float = DEFAULT_GARBAGE_FACTOR,
    n_eigs: int = 100,
    descriptor: str = "wks",
    phi_mode: str = DEFAULT_PHI_MODE,
    keep_largest: bool = False,
    time_limit: float = 600.0,
    threads: int | None = 1,
    progress: ProgressLike = False,
    output: str | os.PathLike | None = None,
) -> SoftMap:
    """Compute the soft map from ``source`` to ``target`` (paper §4).

    Parameters
    ----------
    source, target : Mesh, path, (V, F) pair, or preprocessed Shape
        Rows of the result are source patches.
    n_patches : int, optional
        Patches per surface (default: what the solver handles in reasonable time, see
        ``DEFAULT_PATCHES``). Ignored for Shapes, which carry their patches.
    lam : float, optional
        Continuity weight of program (4). None (default): chosen from ``lambda*``, the largest
        weight before the map turns uniform, found by the automatic program (Appendix A):
        ``lam = lambda_scale * lambda*``.
    lambda_scale : float
        In ``(0, 1]``, used when ``lam`` is None. 1 returns the automatic program's map (the
        paper's recipe, :data:`PAPER_RECIPE`); the default 0.2 solves the fixed program at a
        fifth of lambda*, which on the shared FAUST/TOSCA data gives maps several times
        sharper and with a fraction of the expected geodesic error (README, "Quality").
    beta : float
        Relative sharpness tie-breaker, ``>= 0`` (default 1e-3; see :mod:`softmaps.program`).
    solver : str
        ``"fast"`` (default: structured first-order solver with a certified gap of 1e-4),
        ``"highs"`` (reference, exact) or ``"clarabel"``.
    seed : int
        Seed of the farthest-point sampling (the only randomness).
    garbage_factor : float
        Garbage cost as a multiple of the longest patch-graph edge, ``>= 1`` (paper: 10).
    phi_mode : {"mean", "energy"}
        Descriptor distance: the paper's mean L1 difference, or the energy distance (see
        :func:`softmaps.preprocess.descriptor_distances`).
    n_eigs, descriptor, keep_largest
        Passed to :func:`softmaps.preprocess.preprocess`.
    time_limit : float
        Solver time limit in seconds.
    threads : int or None
        Threads of the fast solver (``n_threads`` of
        :func:`softmaps.solvers.fast.solve_fast`: it uses at most two; None: two when the
        process may use two cores or more). Default 1, for callers that run several maps at
        once.
    progress : bool or callable
        Report stages on stderr (True) or to a callable taking a message.
    output : path, optional
        Also save the result there (checked for writability before any computation).

    Returns
    -------
    SoftMap
    """
    lam = check_map_parameters(solver=solver, lam=lam, beta=beta,
                               garbage_factor=garbage_factor, phi_mode=phi_mode,
                               lambda_scale=lambda_scale)
    lambda_scale = float(lambda_scale)
    if threads is not None:
        threads = check_int("threads", threads, 1)
    if output is not None:
        output = check_writable(output)
        if output.suffix != ".npz":
            raise ParameterError(f"soft-map files end in .npz, got {output.name}")
    if n_patches is None:
        n_patches = DEFAULT_PATCHES.get(solver, 80)
    report = Progress(progress)
    timings: dict = {}
    shapes = []
    for side, obj in (("source", source), ("target", target)):
        if isinstance(obj, Shape):
            shapes.append(obj)
            continue
        report(f"preprocessing {side}: spectrum ({n_eigs} eigenpairs), {descriptor.upper()}, "
               f"{n_patches} patches")
        t = time.perf_counter()
        shapes.append(preprocess(obj, n_patches, n_eigs=n_eigs, descriptor=descriptor,
                                 seed=seed, keep_largest=keep_largest))
        timings[f"preprocess_{side}"] = time.perf_counter() - t
    s1, s2 = shapes
    t = time.perf_counter()
    program = build_program(s1, s2, beta=beta, garbage_factor=garbage_factor, phi_mode=phi_mode)
    timings["phi"] = time.perf_counter() - t
    N1, N2 = program.shape
    via = (" (a QP for beta > 0: solved by Clarabel, as HiGHS's QP solver stalls on it)"
           if solver == "highs" and beta > 0 else "")
    fast_opts = {"n_threads": threads} if solver == "fast" else {}
    lam_star = None
    mode = "fixed" if lam is not None else ("auto" if lambda_scale == 1.0 else "scaled")
    solve_time = 0.0
    if lam is None:
        report(f"solving the automatic-lambda program ({N1} x {N2} patches) with {solver}{via}"
               + ("" if mode == "auto" else " for lambda*"))
        opts = dict(fast_opts)
        if solver == "fast" and mode == "scaled":
            opts["tol"] = LAMBDA_STAR_TOL
        result = solve(program, None, solver=solver, time_limit=time_limit, **opts)
        solve_time += result.seconds
        _check_status(result, "automatic program")
        t = time.perf_counter()
        P, lam_star, e = map_from_solution(program, result, None)
        timings["energies"] = time.perf_counter() - t
        if mode == "scaled" and lam_star <= 0:
            report("lambda* = 0: the uniform map is optimal at every lambda; returning it")
            mode = "auto"
        if mode == "scaled":
            lam = lambda_scale * lam_star
            report(f"lambda* = {lam_star:.6g}; solving the fixed program at "
                   f"{lambda_scale:g} x lambda* = {lam:.6g}")
    if lam is not None:
        if mode == "fixed":
            report(f"solving the fixed-lambda program ({N1} x {N2} patches) with {solver}{via}")
        result = solve(program, lam, solver=solver,
                       time_limit=max(time_limit - solve_time, 1.0), **fast_opts)
        solve_time += result.seconds
        _check_status(result, "fixed program")
        t = time.perf_counter()
        P, _, e = map_from_solution(program, result, lam)
        timings["energies"] = time.perf_counter() - t
    timings["solve"] = solve_time
    lam_used = lam_star if mode == "auto" else lam
    meta = dict(params=dict(n_patches=[N1, N2], lam=None if mode != "fixed" else lam,
                            lambda_scale=None if mode == "fixed" else lambda_scale,
                            beta=beta, solver=solver, seed=seed,
                            garbage_factor=garbage_factor, n_eigs=s1.params.get("n_eigs"),
                            descriptor=s1.params.get("descriptor"), phi_mode=phi_mode),
                versions=_versions(), seed=seed,
                source=s1.mesh.name, target=s2.mesh.name,
                solver_info={k: v for k, v in result.info.items()
                             if isinstance(v, (int, float, str, type(None)))})
    sm = SoftMap(A=P, lambda_=float(lam_used), mode=mode, lambda_star=lam_star,
                 beta=float(beta), E_phi=e["E_phi"], E_cont=e["E_cont"], E_s=e["E_s"],
                 source_patches=s1.patches, target_patches=s2.patches, phi=program.phi,
                 source_n_vertices=s1.mesh.n_vertices, source_n_faces=s1.mesh.n_faces,
                 target_n_vertices=s2.mesh.n_vertices, target_n_faces=s2.mesh.n_faces,
                 solver=result.solver, status=result.status, gap=result.gap,
                 timings=timings, metadata=meta)
    if output is not None:
        sm.save(output)
        report(f"wrote {output}")
    return sm
