"""From two surfaces to a :class:`~softmaps.softmap.SoftMap`: :func:`soft_map` (paper §4).

The stages: preprocess each surface (:func:`softmaps.preprocess.preprocess`), build the program
from the two shapes (:func:`build_program`), solve it (the automatic program for ``lambda*``,
then the fixed-lambda program unless the automatic map is wanted), and collect the result.
"""
from __future__ import annotations

import os
import platform
import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .helper import Helper, Kept
from ._io import check_writable
from ._progress import Progress, ProgressLike
from ._threads import usable_cores
from ._warn import user_level
from .errors import ParameterError
from .gemd import DEFAULT_GARBAGE_FACTOR
from .mesh import MeshLike
from .params import (DEFAULT_GEODESIC_WEIGHT, DEFAULT_LAMBDA_SCALE, DEFAULT_N_DESCRIPTOR,
                     DEFAULT_N_EIGS, DEFAULT_PHI_MODE, DEFAULT_REFINE, DEFAULT_REFINE_METHOD,
                     DEFAULT_REFINE_WEIGHT, DEFAULT_SOLVER, DEFAULT_TIME_LIMIT, MapParams,
                     resolve_params)
from .preprocess import Shape, descriptor_distances, preprocess
from .program import DEFAULT_BETA, Energies, Program, check_partial, make_graph
from .softmap import SoftMap, mesh_digest
from .solvers import SolverResult, make_solver
from .solvers.highs import DELEGATED

__all__ = ["soft_map", "build_program", "map_from_solution", "result_notes", "LAMBDA_STAR_TOL",
           "SEED_TOL", "ROUND_SEED_TOL", "UNIFORM_TOL", "FLATTENING_BETA", "NEAR_UNIFORM",
           "HELPER_SPECTRAL_CORES"]

#: Relative gap to which lambda* is found before a scaled solve: the rule needs lambda* only
#: to about a percent, and the automatic program's last digits are its slowest.
LAMBDA_STAR_TOL = 1e-2
#: Relative gap of the unrefined map's fixed solve (fast solver) when a spectral refinement
#: round follows: that map only seeds the round's ZoomOut, whose point maps are discrete, so
#: its last digits rarely reach the refined map, and they cost most of the solve's
#: iterations (on 13 FAUST and TOSCA pairs at 80 patches the set means of the refined maps'
#: measures are within 0.001 of those from a seed solved to 1e-3, ``docs/method.md`` §8). When the
#: round is not solved the map is the answer, and its solve goes on to the solver's
#: tolerance (:meth:`softmaps.solvers.admm.Run.solve`).
SEED_TOL = 1e-2
#: The same for a refinement round's map that seeds a further spectral round (a partial
#: map's consistency round and first spectral round; ``refine >= 2``).
ROUND_SEED_TOL = 1e-3
#: A map whose sharpness relative to the uniform map (``N1 N2 ||A||^2``, 1 for the uniform map
#: and above it for any other) is within this of 1 is reported as uniform.
UNIFORM_TOL = 1e-6
#: Sharpness weight from which the sharpness term outweighs the spread of the descriptor
#: distances (``beta`` weighs ``std(Phi)`` times the relative sharpness, see
#: :mod:`softmaps.program`)...
FLATTENING_BETA = 1.0
#: ... and within which of uniform (relative sharpness ``1 + NEAR_UNIFORM``) a map it gave is
#: reported as flattened by it.
NEAR_UNIFORM = 1e-2
#: Usable cores from which a helper process (:mod:`softmaps.helper`) also finds a spectral
#: round's inputs; below it the helper only preprocesses the target.
HELPER_SPECTRAL_CORES = 2
_UNSET = object()


def build_program(source: Shape, target: Shape, *, beta: float = DEFAULT_BETA,
                  garbage_factor: float = DEFAULT_GARBAGE_FACTOR,
                  phi_mode: str = DEFAULT_PHI_MODE,
                  geodesic_weight: float = DEFAULT_GEODESIC_WEIGHT) -> Program:
    """The soft-map program of two preprocessed shapes.

    Parameters
    ----------
    source, target : Shape
        Preprocessed surfaces with ``N1`` and ``N2`` patches.
    beta : float
        Relative sharpness weight, ``>= 0``.
    garbage_factor : float
        Garbage cost as a multiple of the longest patch-graph edge, ``>= 1``.
    phi_mode : {"mean", "energy"}
        Descriptor distance (see :func:`softmaps.preprocess.descriptor_distances`).
    geodesic_weight : float
        Weight of the geodesic term of a combined ``phi_mode``, ``>= 0``.

    Returns
    -------
    Program
        Descriptor distances ``(N1, N2)`` and the two patch graphs.
    """
    g1 = make_graph(source.patches.n_patches, source.patches.edges, source.patches.lengths,
                    garbage_factor)
    g2 = make_graph(target.patches.n_patches, target.patches.edges, target.patches.lengths,
                    garbage_factor)
    return Program(descriptor_distances(source, target, phi_mode,
                                        geodesic_weight=geodesic_weight), g1, g2, beta)


def map_from_solution(program: Program, result: SolverResult,
                      lam: float | None) -> tuple[np.ndarray, float, Energies]:
    """Normalised map, the lambda it stands for, and its energies.

    For the automatic form, ``lambda* = -<Phi - mean Phi, A> / max GEMD(A)`` (equal to minus the
    LP optimum when ``beta = 0``, and well defined for ``beta > 0``).

    Parameters
    ----------
    program : Program
    result : SolverResult
        A solve of ``program``; its ``A`` is ``(N1, N2)``.
    lam : float or None
        The weight solved at, or None for the automatic form.

    Returns
    -------
    P : (N1, N2) float64
        Probability matrix (the uniform map when the solution has no mass).
    lam : float
        ``lam``, or ``lambda*`` for the automatic form.
    energies : Energies
        ``E_phi``, ``E_cont`` and ``E_s`` of ``P`` (see :meth:`Program.energies`; with the
        solver's :attr:`~softmaps.solvers.SolverResult.edge_bounds`, only the edges that can
        attain ``E_cont`` are evaluated).
    """
    A = np.maximum(result.A, 0.0)
    total = A.sum()
    if not np.isfinite(total) or total <= 0:
        # An all-zero sharpest solution means the uniform map is optimal (lambda* = 0).
        P = np.full(program.shape, 1.0 / (program.shape[0] * program.shape[1]))
        e = program.energies(P)
        return P, 0.0 if lam is None else lam, e
    P = A / total
    bounds = None
    if result.edge_bounds is not None and np.min(result.A) >= 0:
        # bounds of the GEMDs of the solver's A scale with it
        bounds = tuple(b / total for b in result.edge_bounds)
    e = program.energies(P, bounds)
    if lam is None:
        phit = program.phi - program.phi.mean()
        lam = 0.0 if e.E_cont <= 0 else float(-(phit * P).sum() / e.E_cont)
    return P, lam, e


@dataclass(frozen=True)
class _Solution:
    """What :func:`_solve` hands back to :func:`soft_map`."""

    P: np.ndarray
    lam: float
    lambda_star: float | None
    mode: str
    energies: Energies
    result: SolverResult
    solves: list[dict]
    solve_seconds: float
    energy_seconds: float
    #: the fast solver's Run of a fixed solve stopped at a seed tolerance (see :func:`_finish`)
    run: object = None

    @property
    def status(self) -> str:
        """The first status short of optimal among the solves, else ``"optimal"``."""
        return next((s["status"] for s in self.solves if s["status"] != "optimal"), "optimal")

    @property
    def gap(self) -> float | None:
        """The certified gap of the first solve short of optimal, else of the last solve
        (the program whose optimiser is the map; the coarse lambda* solve of a scaled map
        is deliberately stopped early and reports its gap in ``metadata["solves"]``)."""
        short = [s for s in self.solves if s["status"] != "optimal"]
        return (short or self.solves)[-1 if not short else 0]["gap"]


def _resolve_params(params: MapParams | None, given: dict, threads) -> MapParams:
    if threads is not _UNSET:
        warnings.warn("soft_map(threads=...) is deprecated; use n_threads=...",
                      DeprecationWarning, stacklevel=3)
        if given["n_threads"] != MapParams().n_threads and given["n_threads"] != threads:
            raise ParameterError("give n_threads or its deprecated alias threads, not both")
        given = dict(given, n_threads=threads)
    return resolve_params(params, given)


def _load_compiled() -> None:
    """Load the compiled descriptor sweep now (Numba's start-up, about half a second, is
    paid once per process): for time that would otherwise be spent waiting."""
    from .descriptors import _compiled_phi, patch_distance_matrix

    if _compiled_phi() is not None:
        x, labels = np.zeros((2, 2)), np.arange(2)
        patch_distance_matrix(x, labels, x, labels)


def _preprocess_pair(source, target, params: MapParams, report: Progress,
                     helper=None, source_ready=None) -> tuple[Shape, Shape, dict, object]:
    """Both shapes (the given Shapes as they are), the seconds spent preprocessing and, with
    a :class:`~softmaps.helper.Helper`, the :class:`~softmaps.helper.Pending` of the
    target's preprocessing (kept in the helper; None without one): the target's runs there
    while the source's runs here. ``source_ready(source, pending)`` is called with the source
    Shape and that Pending as soon as the source is ready and before the target is waited
    for (only when the target is preprocessed in the helper)."""
    n_patches = params.resolved_patches()
    options = params.preprocess_options()
    what = (f"spectrum ({params.n_eigs} eigenpairs), {params.descriptor.upper()}, "
            f"{n_patches} patches")
    pending = None
    if helper is not None and not isinstance(target, Shape):
        report(f"preprocessing target: {what} (in a helper process)")
        if isinstance(target, (str, os.PathLike)):
            # (the helper keeps the working directory it started in)
            target = os.path.abspath(target)
        pending = helper.submit(preprocess, target, n_patches, keep=True, **options)
    shapes, timings = [], {}
    for side, obj in (("source", source), ("target", target)):
        if isinstance(obj, Shape):
            shapes.append(obj)
            continue
        if side == "target" and pending is not None:
            if source_ready is not None:
                source_ready(shapes[0], pending)
            if not isinstance(source, Shape):
                # (needed next, by the descriptor distances)
                _load_compiled()
            shapes.append(pending.result())
            timings["preprocess_target"] = float(pending.seconds)
            continue
        report(f"preprocessing {side}: {what}")
        t = time.perf_counter()
        shapes.append(preprocess(obj, n_patches, **options))
        timings[f"preprocess_{side}"] = time.perf_counter() - t
    return shapes[0], shapes[1], timings, pending


def _warn_stops(stops: list[tuple[str, SolverResult]]) -> None:
    """One warning for every solve of a map that stopped short of its tolerance."""
    if stops:
        parts = [f"{r.status} on the {what}" + ("" if r.gap is None else f" (gap {r.gap:.2e})")
                 for what, r in stops]
        warnings.warn("solver stopped with status " + " and ".join(parts), RuntimeWarning,
                      stacklevel=user_level())


def _solve_record(form: str, result: SolverResult, tol: float | None = None) -> dict:
    """One solve of a map as JSON-serialisable metadata (``tol``: a solve stopped at a
    tolerance of its own, :data:`SEED_TOL` or :data:`ROUND_SEED_TOL`)."""
    record = dict(form=form, status=str(result.status),
                  gap=None if result.gap is None else float(result.gap),
                  iterations=int(result.iterations), seconds=float(result.seconds))
    if tol is not None:
        record["tol"] = float(tol)
    return record


def _solve(program: Program, params: MapParams, report: Progress,
           fixed_tol: float | None = None) -> _Solution:
    """The automatic program for ``lambda*`` (modes auto, scaled), then the fixed program
    (modes scaled, fixed), within one time limit, by one solver object (set up once).
    ``fixed_tol``: the fast solver's fixed solve stops at this gap, and can go on
    (:func:`_finish`)."""
    name, mode, lam = params.solver, params.mode, params.lam
    N1, N2 = program.shape
    # the condition on which solve_highs hands the program to Clarabel
    delegated = name == "highs" and params.beta > 0 and np.std(program.phi) > 0
    via = f" ({DELEGATED})" if delegated else ""
    options = {"n_threads": params.n_threads} if name == "fast" else {}
    t = time.perf_counter()
    solver = make_solver(program, name, time_limit=params.time_limit, **options)
    setup_time = time.perf_counter() - t
    lam_star, solve_time, energy_time, stops, solves = None, setup_time, 0.0, [], []
    run = None
    if lam is None:
        report(f"solving the automatic-lambda program ({N1} x {N2} patches) with {name}{via}"
               + ("" if mode == "auto" else " for lambda*"))
        # lambda* is needed to about a percent only before a scaled solve
        coarse = {"tol": LAMBDA_STAR_TOL} if name == "fast" and mode == "scaled" else {}
        if name == "fast":
            coarse["callback"] = report.solver_callback("automatic program")
        result = solver.solve(None, **coarse)
        solve_time += result.seconds
        solves.append(_solve_record("automatic", result))
        if result.status != "optimal":
            stops.append(("automatic program", result))
        t = time.perf_counter()
        P, lam_star, e = map_from_solution(program, result, None)
        energy_time = time.perf_counter() - t
        if mode == "scaled" and lam_star <= 0:
            report("lambda* = 0: the uniform map is optimal at every lambda; returning it")
            mode = "auto"
        if mode == "scaled":
            lam = params.lambda_scale * lam_star
            report(f"lambda* = {lam_star:.6g}; solving the fixed program at "
                   f"{params.lambda_scale:g} x lambda* = {lam:.6g}")
    if mode != "auto":
        if mode == "fixed":
            report(f"solving the fixed-lambda program ({N1} x {N2} patches) with {name}{via}")
        # at least a second, even when the automatic solve used up the time limit
        limits = dict(time_limit=max(params.time_limit - solve_time, 1.0),
                      callback=report.solver_callback("fixed program"))
        if fixed_tol is not None and name == "fast":
            run = solver.start(lam)
            result = run.solve(tol=fixed_tol, **limits)
            if result.status != "optimal":
                run = None
        else:
            run, fixed_tol = None, None
            result = solver.solve(lam, **limits)
        solve_time += result.seconds
        solves.append(_solve_record("fixed", result, fixed_tol))
        if result.status != "optimal":
            stops.append(("fixed program", result))
        t = time.perf_counter()
        P, _, e = map_from_solution(program, result, lam)
        energy_time = time.perf_counter() - t
    _warn_stops(stops)
    return _Solution(P=P, lam=lam_star if mode == "auto" else lam, lambda_star=lam_star,
                     mode=mode, energies=e, result=result, solves=solves,
                     solve_seconds=solve_time,
                     energy_seconds=energy_time, run=run)


def _finish(program: Program, sol: _Solution, params: MapParams,
            report: Progress) -> _Solution:
    """``sol`` with its fixed solve, stopped at a seed tolerance, gone on to the solver's."""
    if sol.run is None:
        return sol
    report("solving the map on to the solver's tolerance (it is the answer)")
    before = sol.result.seconds
    result = sol.run.solve(time_limit=max(params.time_limit - sol.solve_seconds, 1.0),
                           callback=report.solver_callback("fixed program"))
    t = time.perf_counter()
    P, _, e = map_from_solution(program, result, sol.lam)
    energy_time = time.perf_counter() - t
    if result.status != "optimal":
        _warn_stops([("fixed program", result)])
    return replace(sol, P=P, energies=e, result=result,
                   solves=sol.solves[:-1] + [_solve_record("fixed", result)],
                   solve_seconds=sol.solve_seconds + result.seconds - before,
                   energy_seconds=sol.energy_seconds + energy_time, run=None)


def _refine(program: Program, sol: _Solution, s1: Shape, s2: Shape, params: MapParams,
            report: Progress, partial=None,
            prepared=None) -> tuple[Program, _Solution, dict, list[str]]:
    """``params.refine`` rounds of :func:`softmaps.refine.refine_rounds` after the map ``sol``
    of ``program`` (of the :class:`~softmaps.partial.PartialProgram` ``partial``, when
    given): the last round's program and solution (its solves and seconds those of every
    round), the refinement's metadata and its notes."""
    from .refine import SPECTRAL_DISTORTION_LIMIT, refine_rounds
    from .solvers.admm.blas import blas_threads

    lam0, beta_f = sol.lam, program.beta_fixed
    # Rounds choose lambda from their own lambda*: a fixed lambda is in the units of the
    # original Phi, not of the rounds' normalised one.
    scale = params.lambda_scale if params.lam is None else DEFAULT_LAMBDA_SCALE

    def original(P: np.ndarray, E_cont: float) -> float:
        # the terms of Program.energies, with the continuity energy the solve measured (the
        # rounds keep the original patch graphs)
        E_phi, E_s = float((program.phi * P).sum()), float((P**2).sum())
        return float(E_phi + lam0 * E_cont + beta_f * E_s)

    def record(s: _Solution) -> dict:
        return dict(objective=float(s.result.objective),
                    gap=None if s.gap is None else float(s.gap), status=s.status,
                    lam=float(s.lam), lambda_star=s.lambda_star, E_cont=float(s.energies.E_cont))

    def solve(prog: Program, factor: float, seed: bool):
        s = _solve(prog, params.replace(lam=None, lambda_scale=factor * scale), report,
                   fixed_tol=ROUND_SEED_TOL if seed else None)
        return s.P, s, record(s)

    def finish(prog: Program, s: _Solution):
        if s.run is None:
            return None
        s = _finish(prog, s, params, report)
        return s.P, s, record(s)

    # One BLAS thread: the rounds' dense work (ZoomOut's searches and least squares, the
    # descriptor functional maps) is small, and a second BLAS thread made the round about 1.5
    # times slower on a quiet 2-core machine and several times slower on a busy one; its
    # independent pieces run side by side in the map's threads instead.
    with blas_threads(1):
        rounds, skipped = refine_rounds(program, sol, sol.P, s1, s2, params.refine, solve,
                                        weight=params.refine_weight,
                                        original_objective=original,
                                        E_cont=sol.energies.E_cont,
                                        method=params.refine_method, report=report,
                                        partial=partial, finish=finish,
                                        n_threads=params.n_threads, prepared=prepared)
    sol = rounds[0].solution
    records = [dict(record(sol), **rounds[0].record)] + [r.record for r in rounds[1:]]
    records[0]["seconds"] = float(sol.solve_seconds)
    solves = list(sol.solves)
    for r in rounds[1:]:
        solves += [dict(s, round=r.record["round"]) for s in r.solution.solves]
    last = rounds[-1]
    final = replace(last.solution, solves=solves,
                    solve_seconds=sum(r.solution.solve_seconds for r in rounds),
                    energy_seconds=sum(r.solution.energy_seconds for r in rounds))
    notes = [f"refinement round {rec['round']} raised the cycle error (a ground-truth-free "
             f"check) from {prev['cycle_error']:.4g} to {rec['cycle_error']:.4g}; the map of "
             f"the last round is returned"
             for prev, rec in zip(records, records[1:]) if rec["worse"]]
    notes += [f"refinement round {rec['round']} was not solved: its ZoomOut point map distorts "
              f"distances between patch centres by {rec['distortion']:.3f} (more than "
              f"{SPECTRAL_DISTORTION_LIMIT:g}: the surfaces are too far from isometric for the "
              f"spectral evidence); the map of round {rec['round'] - 1} is returned"
              for rec in skipped]
    meta = dict(method=params.refine_method, weight=params.refine_weight, rounds=records,
                skipped=skipped)
    return last.program, final, meta, notes


def result_notes(sharpness_ratio: float, mode: str, lam: float, lambda_star: float | None,
                 beta: float, phi_std: float) -> list[str]:
    """What is worth saying about a map that carries little or no correspondence.

    Parameters
    ----------
    sharpness_ratio : float
        ``N1 N2 ||A||^2`` of the map (1 for the uniform map).
    mode : {"auto", "scaled", "fixed"}
        How the map was chosen (see :class:`~softmaps.softmap.SoftMap`).
    lam : float
        The continuity weight of the map.
    lambda_star : float or None
        ``lambda*`` where the automatic program was solved.
    beta : float
        The relative sharpness weight.
    phi_std : float
        Standard deviation of the descriptor distances (0: they do not tell patches apart).

    Returns
    -------
    list of str
        One sentence per finding, saying what happened and what to change: ``lambda* = 0``
        (the uniform map is optimal at every lambda), a uniform map (within
        :data:`UNIFORM_TOL`), or a map within :data:`NEAR_UNIFORM` of uniform at a ``beta`` of
        at least :data:`FLATTENING_BETA`. Empty for an informative map.
    """
    flat = sharpness_ratio - 1 <= UNIFORM_TOL
    big_beta = not beta < FLATTENING_BETA  # also for a NaN or infinite beta
    by_beta = (f"beta = {beta:g} makes sharpness outweigh descriptor agreement; use a smaller "
               "beta (--beta, default 1e-3)")
    by_phi = ("the descriptors do not tell the patches apart; check that the meshes are the "
              "ones meant, or try another descriptor or more eigenpairs")
    if lambda_star is not None and lambda_star <= 0:
        cause = by_beta if big_beta else by_phi
        return [f"lambda* = 0: the uniform map is optimal at every lambda and is what was "
                f"returned; {cause}"]
    if flat:
        if big_beta:
            cause = by_beta
        elif not phi_std > 0:
            cause = by_phi
        elif mode == "fixed":
            cause = (f"lambda = {lam:g} is at or above lambda*, where continuity outweighs "
                     "the descriptors; use a smaller lambda (--lambda), or leave lambda out to "
                     "have it chosen from lambda*")
        else:
            cause = ("the continuity weight chosen from lambda* leaves nothing to the "
                     "descriptors; use a smaller lambda_scale (--lambda-scale)")
        return [f"the map is uniform (sharpness {sharpness_ratio:.6f} x uniform) and carries "
                f"no correspondence; {cause}"]
    if big_beta and sharpness_ratio - 1 <= NEAR_UNIFORM:
        return [f"the map is nearly uniform (sharpness {sharpness_ratio:.4g} x uniform); "
                + by_beta]
    return []


def _versions() -> dict:
    import scipy

    from . import __version__

    return dict(softmaps=__version__, numpy=np.__version__, scipy=scipy.__version__,
                python=platform.python_version())


def _metadata(s1: Shape, s2: Shape, params: MapParams, sol: _Solution,
              notes: list[str]) -> dict:
    """Parameters (the seed among them, once), versions, mesh names and digests, solver
    extras and the notes on the result."""
    N1, N2 = sol.P.shape
    fixed = sol.mode == "fixed"
    used = dict(n_patches=[N1, N2], lam=sol.lam if fixed else None,
                lambda_scale=None if fixed else params.lambda_scale, beta=params.beta,
                solver=params.solver, seed=s1.params.get("seed", params.seed),
                garbage_factor=params.garbage_factor, n_eigs=s1.params.get("n_eigs"),
                descriptor=s1.params.get("descriptor"),
                n_descriptor=s1.params.get("n_descriptor"), phi_mode=params.phi_mode)
    if "+" in params.phi_mode:
        used["geodesic_weight"] = params.geodesic_weight
    if params.refine:
        used.update(refine=params.refine, refine_method=params.refine_method,
                    refine_weight=params.refine_weight)
    info = {k: v for k, v in sol.result.info.items()
            if isinstance(v, (int, float, str, type(None)))}
    return dict(params=used, versions=_versions(), source=s1.mesh.name, target=s2.mesh.name,
                source_digest=mesh_digest(s1.mesh), target_digest=mesh_digest(s2.mesh),
                solver_info=info, solves=sol.solves, notes=notes)


def _check_output(output) -> Path | None:
    if output is None:
        return None
    output = check_writable(output)
    if output.suffix != ".npz":
        raise ParameterError(f"soft-map files end in .npz, got {output.name}")
    return output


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
    n_eigs: int = DEFAULT_N_EIGS,
    descriptor: str = "wks",
    n_descriptor: int = DEFAULT_N_DESCRIPTOR,
    phi_mode: str = DEFAULT_PHI_MODE,
    keep_largest: bool = False,
    time_limit: float = DEFAULT_TIME_LIMIT,
    n_threads: int | None = 1,
    geodesic_weight: float = DEFAULT_GEODESIC_WEIGHT,
    refine: int = DEFAULT_REFINE,
    refine_method: str = DEFAULT_REFINE_METHOD,
    refine_weight: float = DEFAULT_REFINE_WEIGHT,
    partial: str | None = None,
    partial_area: float | str | None = None,
    params: MapParams | None = None,
    progress: ProgressLike = False,
    output: str | os.PathLike | None = None,
    helper: bool | Helper = False,
    threads=_UNSET,
) -> SoftMap:
    """Compute the soft map from ``source`` to ``target`` (paper §4).

    The map parameters are those of :class:`~softmaps.params.MapParams`, given either as
    keywords or as one ``params`` object.

    Parameters
    ----------
    source, target : Mesh, path, (V, F) pair, or preprocessed Shape
        Rows of the result are source patches. Shapes are used as they are (their patches,
        eigenpairs and descriptors), the preprocessing parameters then do not apply.
    n_patches : int, optional
        Patches per surface (default: the solver's, see
        :data:`softmaps.params.DEFAULT_PATCHES`).
    lam : float, optional
        Continuity weight of program (4). None (default): chosen from ``lambda*``, the largest
        weight before the map turns uniform, found by the automatic program (Appendix A):
        ``lam = lambda_scale * lambda*``.
    lambda_scale : float
        In ``(0, 1]``, used when ``lam`` is None. 1 returns the automatic program's map (the
        paper's recipe, :data:`softmaps.params.PAPER_RECIPE`); the default 0.2 solves the
        fixed program at a fifth of lambda*, which gives sharper maps with a lower expected
        geodesic error (see docs/quality.md).
    beta : float
        Relative sharpness tie-breaker, ``>= 0`` (see :mod:`softmaps.program`).
    solver : {"fast", "highs", "clarabel"}
        ``"fast"`` (default: structured first-order solver with a certified gap),
        ``"highs"`` (reference, exact) or ``"clarabel"``.
    seed : int
        Seed of the farthest-point sampling (the only randomness).
    garbage_factor : float
        Garbage cost as a multiple of the longest patch-graph edge, ``>= 1`` (paper: 10).
    n_eigs, descriptor, n_descriptor, keep_largest
        Passed to :func:`softmaps.preprocess.preprocess`.
    phi_mode : {"mean", "energy"}
        Descriptor distance: the paper's mean L1 difference, or the energy distance (see
        :func:`softmaps.preprocess.descriptor_distances`).
    time_limit : float
        Solver time limit in seconds, shared by the solves of the map: the fixed-lambda
        solve gets what the automatic solve left, but at least one second, so a map may
        take up to a second longer than the limit.
    n_threads : int or None
        Threads of the fast solver and of a spectral refinement round's independent pieces
        (None: as many as they can use; the map does not depend on it). Default 1, for
        callers that run several maps at once.
    geodesic_weight : float
        Weight of the geodesic term of a combined ``phi_mode`` (``"mean+geodesic"``,
        ``"energy+geodesic"``), ``>= 0``.
    refine : int or None
        Refinement rounds ``K >= 0`` (:mod:`softmaps.refine`): each solves the program on the
        same patch graphs again with a ``Phi`` that adds a distance derived from the previous
        map (lambda from the round's own ``lambda*``; :func:`softmaps.refine.round_settings`).
        0 returns the unrefined map. None (default): one round
        (:data:`softmaps.params.AUTO_REFINE`) for a map at a lambda from ``lambda*`` between
        shapes that carry what the method needs (a partial map:
        :data:`~softmaps.params.AUTO_PARTIAL_REFINE` rounds, the first a consistency round;
        one round with ``refine_method="consistency"``), none for a fixed ``lam`` or compact
        shapes
        (:meth:`MapParams.resolved_refine <softmaps.params.MapParams.resolved_refine>`); the
        rounds run are in ``metadata["params"]["refine"]``. The time limit applies to each
        round.
    refine_method : {"consistency", "spectral"}
        How a round derives that distance: the map's geodesic consistency along the patch
        graphs, or its functional map refined by ZoomOut (:mod:`softmaps.fmap`), modulo the
        source's intrinsic symmetry. "spectral" needs shapes from :func:`preprocess`.
    refine_weight : float
        Weight ``>= 0`` of that distance against the original ``Phi``.
    partial : {None, "source", "target"}
        Which surface is a partial shape (a scan of one side, a missing limb), mapped to the
        whole other one (``docs/method.md``, "Partial shapes"; :mod:`softmaps.partial`): the
        partial side's marginal is its patch areas (``"source"``: row ``i`` of ``A`` sums to
        the area fraction of source patch ``i``), the whole side's is free, and mass leaves
        the partial side cheaply at its cut; lambda follows ``lambda*`` at
        :data:`~softmaps.partial.PARTIAL_LAMBDA_FACTOR` times ``lambda_scale``. None
        (default): both are whole. Not a
        :class:`~softmaps.params.MapParams` field; it applies with ``params`` too. A partial
        map's first refinement round is a consistency round on the joint map, whatever
        ``refine_method`` says, its later ones of ``refine_method`` through the partial
        side's point map (:func:`softmaps.refine.refine_rounds`); its ``phi`` and
        ``E_phi`` are those of the partial program's descriptor distance, refined or not.
        Partial maps need shapes with eigenpairs (not a collection's compact shapes).
    partial_area : float, "fit" or None
        With ``partial``: the partial surface's area as a fraction of the whole one's, in
        ``(0, 1.5]``; the partial side is mapped at that size (its descriptor and distances
        rescaled, :func:`softmaps.partial.partial_area`). None (default): the ratio of the
        two inputs' areas, which assumes they are in the same units (a warning says when
        the descriptors disagree); ``"fit"``: estimated from the descriptors.
    params : MapParams, optional
        All of the above in one object; the keywords must then be left at their defaults.
    progress : bool or callable
        Report stages on stderr (True) or to a callable taking a message.
    output : path, optional
        Also save the result there (checked for writability before any computation).
    helper : bool or softmaps.helper.Helper
        Run the pieces of the map that depend on its inputs alone in a second Python
        process (:mod:`softmaps.helper`): the target's preprocessing beside the source's
        and, with at least :data:`HELPER_SPECTRAL_CORES` usable cores, a spectral refinement
        round's descriptor point maps and the source's self-symmetry beside the descriptor
        distances and the first solves. True starts one
        for this call (the process imports the package, about half a second of another
        core) and ends it on return; a ``Helper`` is used as it is and left running, for a
        caller that starts it early or maps several pairs one after another. The map is the
        same either way; what the helper cannot run is computed here. Default False.
    threads : int or None
        Deprecated alias of ``n_threads``.

    Returns
    -------
    SoftMap
        ``A`` is ``(N1, N2)``, source patches by target patches. Its ``status`` and ``gap``
        cover every solve of the map: the first solve short of optimal, if any, gives both;
        else ``"optimal"`` and the gap of the last solve (the program the map solves);
        ``metadata["solves"]`` holds each solve's form, status, gap, iterations and
        seconds; ``metadata["source_digest"]`` and ``["target_digest"]`` the
        :func:`~softmaps.softmap.mesh_digest` of the two meshes as used; ``metadata["notes"]``
        (also :attr:`SoftMap.notes`) the findings of :func:`result_notes`. A refined map
        (``refine > 0``) is the last round's: its ``phi``, lambda and energies are those of
        that round's program, ``metadata["solves"]`` lists the solves of every round (those
        of refinement rounds with their ``round``; with the fast solver, a map that only
        seeds a spectral round is solved to :data:`SEED_TOL` (a round's map:
        :data:`ROUND_SEED_TOL`) only, and its record says so with ``tol``, unless the round
        is not solved and that map is returned), and
        ``metadata["refine"]`` holds the
        method, the weight and one record per round, round 0 the unrefined map: seconds,
        certified objective and gap, lambda, sharpness (``N1 N2 ||A||^2``), the cycle error
        and the original program's objective at the map (both ground-truth free, see
        :mod:`softmaps.refine`), ``worse`` (the cycle error rose) and, for spectral rounds,
        the ZoomOut map's ``distortion``; a worse round is also named in the notes.
        ``metadata["refine"]["skipped"]`` lists the spectral round whose distortion
        exceeded :data:`softmaps.refine.SPECTRAL_DISTORTION_LIMIT` (not solved; the rounds
        stop there and the notes say so).

    Raises
    ------
    ParameterError
        A parameter out of range (see :class:`~softmaps.params.MapParams`); for a partial
        map, also a ``partial_area`` out of range, inputs whose area ratio is outside
        ``(0, 1.5]`` without one, or a shape without eigenpairs.
    OutputError
        ``output`` cannot be written.

    Warns
    -----
    RuntimeWarning
        Once, when a solve stops before its tolerance (time limit, iteration limit); the
        map's ``status`` says so too. Once more when the result carries little or no
        correspondence (a uniform map, ``lambda* = 0``, a flattening ``beta``: see
        :func:`result_notes`), with what to change; the map's notes say so too. For a
        partial map, when the inputs' area ratio and the descriptor fit disagree
        (:func:`softmaps.partial.partial_area`).
    """
    given = dict(n_patches=n_patches, lam=lam, lambda_scale=lambda_scale, beta=beta,
                 solver=solver, seed=seed, garbage_factor=garbage_factor, n_eigs=n_eigs,
                 descriptor=descriptor, n_descriptor=n_descriptor, phi_mode=phi_mode,
                 keep_largest=keep_largest, time_limit=time_limit, n_threads=n_threads,
                 geodesic_weight=geodesic_weight, refine=refine, refine_method=refine_method,
                 refine_weight=refine_weight)
    params = _resolve_params(params, given, threads)
    partial = check_partial(partial)
    if partial is None and partial_area is not None:
        raise ParameterError("partial_area applies to a partial map only (give partial)")
    if partial_area is not None:
        from .partial import check_partial_area

        partial_area = check_partial_area(partial_area)
    output = _check_output(output)
    report = Progress(progress)
    own = helper is True
    helper = _check_helper(helper)
    try:
        return _compute(source, target, params, partial, partial_area, output, report, helper)
    finally:
        if own and helper is not None:
            helper.close()


def _wants_spectral_inputs(helper, params: MapParams, partial, s1: Shape,
                           s2: Shape | None) -> bool:
    """Whether the helper finds the spectral rounds' inputs (``s2`` None: a target still
    being preprocessed there, taken to carry the spectral data as preprocess makes it)."""
    # (on two cores this work slows the first solves while it runs, and the map still
    # ends sooner in most runs: docs/performance.md, the helper process)
    if helper is None or partial is not None or usable_cores() < HELPER_SPECTRAL_CORES:
        return False
    from .refine import has_spectral_data, round_method

    spectral = has_spectral_data(s1) and (s2 is None or has_spectral_data(s2))
    rounds = params.refine if params.refine is not None else \
        params.resolved_refine(True, spectral)
    return bool(rounds and spectral and any(
        round_method(params.refine_method, False, r) == "spectral"
        for r in range(1, rounds + 1)))


def _submit_spectral_inputs(helper, s1: Shape, s2: Shape | None, target_pending):
    """The helper's :func:`~softmaps.refine.spectral_inputs` of the pair, beside the
    descriptor distances and the first solves (the target as the helper keeps it, when it
    preprocessed it: its last use there)."""
    from .refine import spectral_inputs

    return helper.submit(spectral_inputs, s1, s2 if target_pending is None
                         else Kept(target_pending, release=True))


def _check_helper(helper):
    """The :class:`~softmaps.helper.Helper` a map uses, or None (``True``: a new one)."""
    if helper is None or helper is False:
        return None
    if helper is True:
        return Helper()
    if isinstance(helper, Helper):
        return helper
    raise ParameterError(f"helper must be True, False or a softmaps.helper.Helper, got "
                         f"{type(helper).__name__}")


def _compute(source, target, params: MapParams, partial, partial_area, output,
             report: Progress, helper) -> SoftMap:
    """The body of :func:`soft_map`, its inputs checked."""
    early = []

    def source_ready(s1, pending):
        # The target the helper is preprocessing will carry the spectral data (preprocess
        # computes it): its spectral inputs go to the helper now, to run right after the
        # target there, while this process loads the compiled sweep and waits.
        if _wants_spectral_inputs(helper, params, partial, s1, None):
            early.append(_submit_spectral_inputs(helper, s1, None, pending))

    s1, s2, timings, target_pending = _preprocess_pair(source, target, params, report, helper,
                                                       source_ready)
    if params.refine is None:
        from .refine import has_spectral_data

        params = params.replace(refine=params.resolved_refine(
            partial is None, has_spectral_data(s1) and has_spectral_data(s2)))
    prepared = None
    if _wants_spectral_inputs(helper, params, partial, s1, s2):
        prepared = early[0] if early else _submit_spectral_inputs(helper, s1, s2,
                                                                  target_pending)
    elif target_pending is not None and not early:
        helper.forget(target_pending)
    t = time.perf_counter()
    if partial is None:
        program = build_program(s1, s2, beta=params.beta, garbage_factor=params.garbage_factor,
                                phi_mode=params.phi_mode, geodesic_weight=params.geodesic_weight)
    else:
        from .partial import build_partial_program

        part = build_partial_program(s1, s2, partial, beta=params.beta,
                                     garbage_factor=params.garbage_factor,
                                     phi_mode=params.phi_mode, area=partial_area,
                                     geodesic_weight=params.geodesic_weight)
        program = part.program
    timings["phi"] = time.perf_counter() - t
    solve_params = params
    if partial is not None:
        from .partial import PARTIAL_LAMBDA_FACTOR

        # (a fixed lambda is the caller's and stays as given)
        solve_params = params.replace(lambda_scale=PARTIAL_LAMBDA_FACTOR * params.lambda_scale)
    seed_tol = None
    if params.refine and partial is None:
        from .refine import round_method

        if round_method(params.refine_method, False, 1) == "spectral":
            # the map only seeds the round (solved on if it is not; fast solver only)
            seed_tol = SEED_TOL
    sol = _solve(program, solve_params, report, fixed_tol=seed_tol)
    refined, refine_notes = None, []
    if params.refine:
        t = time.perf_counter()
        program, sol, refined, refine_notes = _refine(program, sol, s1, s2, params, report,
                                                      part if partial is not None else None,
                                                      prepared)
        timings["refine"] = time.perf_counter() - t
    timings.update(energies=sol.energy_seconds, solve=sol.solve_seconds)
    e, res = sol.energies, sol.result
    notes = result_notes(sol.P.size * e.E_s, sol.mode, sol.lam, sol.lambda_star, params.beta,
                         float(np.std(program.phi))) + refine_notes
    if notes:
        warnings.warn(" ".join(notes), RuntimeWarning, stacklevel=user_level())
    A_map, phi_map, E_phi, E_s = sol.P, program.phi, e.E_phi, e.E_s
    if partial is not None:
        # the joint map of the area-normalised solution, and the descriptor distance of the
        # partial program (unrefined: E_phi = <Phi', F> = <Phi, A>; a round's Phi'' has other
        # units, so a refined map's E_phi is recomputed with Phi)
        A_map, phi_map = part.joint(sol.P), part.phi
        E_s = float((A_map**2).sum())
        if refined is not None:
            E_phi = float((phi_map * A_map).sum())
    sm = SoftMap(A=A_map, lambda_=float(sol.lam), mode=sol.mode, lambda_star=sol.lambda_star,
                 beta=float(program.beta), E_phi=E_phi, E_cont=e.E_cont, E_s=E_s,
                 source_patches=s1.patches, target_patches=s2.patches, phi=phi_map,
                 source_n_vertices=s1.mesh.n_vertices, source_n_faces=s1.mesh.n_faces,
                 target_n_vertices=s2.mesh.n_vertices, target_n_faces=s2.mesh.n_faces,
                 solver=res.solver, status=sol.status, gap=sol.gap, timings=timings,
                 metadata=_metadata(s1, s2, params, sol, notes))
    if refined is not None:
        sm.metadata["refine"] = refined
    if partial is not None:
        sm.metadata["params"]["partial"] = partial
        sm.metadata["partial"] = dict(side=partial, cut_patches=part.n_cut, area=part.area,
                                      lambda_factor=None if params.lam is not None
                                      else PARTIAL_LAMBDA_FACTOR,
                                      **{f"area_{k}": v for k, v in part.area_facts.items()})
    if output is not None:
        sm.save(output)
        report(f"wrote {output}")
    return sm
