"""Every parameter of a soft map, its default and its check, in one dataclass.

:class:`MapParams` is what :func:`softmaps.soft_map`, the command line and the collection
runner validate their parameters through; constructing one is the validation.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from .errors import ParameterError
from .gemd import DEFAULT_GARBAGE_FACTOR
from .descriptors_geodesic import DEFAULT_GEODESIC_WEIGHT
from .program import DEFAULT_BETA
from .solvers import DEFAULT_SOLVER, SOLVERS
from .validate import (check_bool, check_choice, check_float, check_int, check_rounds,
                       check_seed, check_threads, check_time_limit)

__all__ = ["MapParams", "resolve_params", "DEFAULT_PATCHES", "DEFAULT_SOLVER",
           "DEFAULT_LAMBDA_SCALE", "DEFAULT_PHI_MODE", "DEFAULT_N_DESCRIPTOR", "DEFAULT_N_EIGS",
           "DEFAULT_TIME_LIMIT", "DESCRIPTORS", "PHI_MODES", "PAPER_RECIPE", "MODES", "MAX_BETA",
           "MAX_N_DESCRIPTOR", "DEFAULT_REFINE", "AUTO_REFINE", "AUTO_PARTIAL_REFINE",
           "DEFAULT_REFINE_METHOD",
           "DEFAULT_REFINE_WEIGHT", "REFINE_METHODS", "MAX_REFINE", "DEFAULT_GEODESIC_WEIGHT",
           "program_key_of"]

#: Patches per surface by default for each solver: the reference solvers are exact but slow
#: (see docs/performance.md); the structured solver does the paper's 80.
DEFAULT_PATCHES = {"highs": 30, "clarabel": 30, "fast": 80}
#: Default lambda as a multiple of lambda* (chosen in ``benchmarks/study_quality.py``; see
#: docs/quality.md). 1 is the paper's automatic map.
DEFAULT_LAMBDA_SCALE = 0.2
#: Default descriptor distance (see :func:`softmaps.preprocess.descriptor_distances`).
DEFAULT_PHI_MODE = "mean"
#: The paper's recipe (§4 and Appendix A): lambda = lambda*, Phi the mean L1 WKS difference,
#: no refinement.
PAPER_RECIPE = dict(lambda_scale=1.0, phi_mode="mean", descriptor="wks", refine=0)
#: How lambda is chosen: the automatic program's map, a multiple of lambda*, or given.
MODES = ("auto", "scaled", "fixed")
#: Point descriptors: wave and heat kernel signatures.
DESCRIPTORS = ("wks", "hks")
#: Patch descriptor distances: the paper's mean L1 difference, or the energy distance.
PHI_MODES = ("mean", "energy", "geodesic", "mean+geodesic", "energy+geodesic")
#: Descriptor size by default; left out of :meth:`MapParams.cache_key` at this value.
DEFAULT_N_DESCRIPTOR = 100
#: Largest descriptor size: ten times the default, a (vertices, n_descriptor) array per mesh.
MAX_N_DESCRIPTOR = 1000
#: Laplace-Beltrami eigenpairs by default.
DEFAULT_N_EIGS = 100
#: Solver time limit in seconds by default, shared by the solves of one map.
DEFAULT_TIME_LIMIT = 600.0
#: Largest sharpness weight ``beta``. Its term is ``beta * std(Phi)`` times the sharpness
#: relative to the uniform map, so at ``beta`` = 1 it outweighs the descriptor term and the map
#: is already close to uniform (docs/quality.md studies 1e-4 to 1e-1); larger values would
#: only flatten it further.
MAX_BETA = 1.0
#: Refinement rounds by default: None is automatic, :data:`AUTO_REFINE` rounds where the
#: shapes allow the method (:meth:`MapParams.resolved_refine`), else 0, the unrefined map
#: (see :mod:`softmaps.refine`).
DEFAULT_REFINE = None
#: Rounds of an automatic refinement (chosen in ``benchmarks/table1.py``; docs/quality.md,
#: study 6: the first spectral round does most of the good, at 2.2-2.7 times the time of the
#: unrefined map).
AUTO_REFINE = 1
#: Rounds of an automatic refinement of a partial map where the shapes allow the spectral
#: method: its first round is a consistency round, the others spectral rounds
#: (:func:`softmaps.refine.round_method`; docs/quality.md, "Partial shapes": the second
#: spectral round still lowers the error on the TOSCA pairs).
AUTO_PARTIAL_REFINE = 3
#: Ways of refining a soft map from itself (see :mod:`softmaps.refine`).
REFINE_METHODS = ("consistency", "spectral")
#: Refinement method by default (docs/quality.md, study 6: the spectral rounds lower the
#: error on near-isometric pairs at 80 patches where the consistency rounds do not).
DEFAULT_REFINE_METHOD = "spectral"
#: Weight of a refinement round's distance against the mean-normalised original ``Phi``
#: (times the method's factor, :func:`softmaps.refine.round_settings`).
DEFAULT_REFINE_WEIGHT = 1.0
#: Most refinement rounds: each is a full solve, and the maps settle within a few.
MAX_REFINE = 20


def program_key_of(values: dict) -> dict:
    """:meth:`MapParams.program_key` of parameter values given as a dict.

    Parameters
    ----------
    values : dict
        Field names of :class:`MapParams` and their values (a store's ``params``); missing
        entries read as None.

    Returns
    -------
    dict
        The program key: the entries a map depends on given its two preprocessed shapes.
    """
    lam, phi_mode = values.get("lam"), values.get("phi_mode")
    key = dict(lam=lam, lambda_scale=None if lam is not None else values.get("lambda_scale"),
               beta=values.get("beta"), garbage_factor=values.get("garbage_factor"),
               phi_mode=phi_mode, solver=values.get("solver"))
    weight = values.get("geodesic_weight")
    if isinstance(phi_mode, str) and "+" in phi_mode and weight is not None and \
            weight != DEFAULT_GEODESIC_WEIGHT:
        key["geodesic_weight"] = weight
    if values.get("refine"):
        key.update(refine=values.get("refine"), refine_method=values.get("refine_method"),
                   refine_weight=values.get("refine_weight"))
    return key


@dataclass(frozen=True)
class MapParams:
    """Parameters of one soft map (paper §4), validated on construction.

    Parameters
    ----------
    n_patches : int or None
        Farthest-point patches per surface, ``>= 2``. None: the solver's default
        (:data:`DEFAULT_PATCHES`, see :meth:`resolved_patches`).
    lam : float or None
        Continuity weight of the fixed-lambda program, ``>= 0``. None: chosen from
        ``lambda*`` of the automatic program (Appendix A) as ``lambda_scale * lambda*``.
    lambda_scale : float
        In ``(0, 1]``, used when ``lam`` is None. 1 is the automatic program's own map (the
        paper's recipe); the default 0.2 solves the fixed program at a fifth of lambda*,
        which gives markedly sharper maps with a lower expected geodesic error.
    beta : float
        Relative sharpness tie-breaker in ``[0, MAX_BETA]`` = ``[0, 1]`` (see
        :mod:`softmaps.program`). The map spreads out as ``beta`` grows: 0.1 spreads it over
        several patches, and near 1 it is close to the uniform map.
    solver : {"fast", "highs", "clarabel"}
        ``"fast"``: the structured first-order solver with a certified gap; ``"highs"`` (exact
        reference) or ``"clarabel"``.
    seed : int
        Seed of the farthest-point sampling, ``>= 0`` (the pipeline's only randomness).
    garbage_factor : float
        Garbage cost as a multiple of the longest patch-graph edge, ``>= 1`` (paper: 10).
    n_eigs : int
        Laplace-Beltrami eigenpairs, ``>= 3``.
    descriptor : {"wks", "hks"}
        Point descriptor.
    n_descriptor : int
        Descriptor size (WKS energies or HKS times), in ``[2, MAX_N_DESCRIPTOR]`` =
        ``[2, 1000]``.
    phi_mode : {"mean", "energy"}
        Patch descriptor distance: the paper's mean L1 difference or the energy distance (see
        :func:`softmaps.preprocess.descriptor_distances`).
    keep_largest : bool
        Keep the largest connected component of a multi-component mesh.
    time_limit : float
        Solver time limit in seconds, ``> 0``, shared by the solves of one map.
    n_threads : int or None
        Threads of the fast solver and of a spectral refinement round's independent pieces
        (``>= 1``; None: as many as they can use). The map does not depend on it.
    geodesic_weight : float
        Weight ``>= 0`` of the geodesic-distribution distance in the combined ``phi_mode``
        values (``"mean+geodesic"``, ``"energy+geodesic"``); ignored by the others.
    refine : int or None
        Refinement rounds, in ``[0, MAX_REFINE]``: each solves the program again with a
        ``Phi`` that adds a distance derived from the previous map (:mod:`softmaps.refine`).
        0: the unrefined map. None (default): automatic, :data:`AUTO_REFINE` rounds where the
        map allows them (lambda from ``lambda*``; shapes with eigenvectors for the spectral
        method), :data:`AUTO_PARTIAL_REFINE` for a partial map (whose first round is a
        consistency round; one round with ``refine_method="consistency"`` or when the shapes
        do not allow the spectral method; :meth:`resolved_refine`), else 0.
    refine_method : {"consistency", "spectral"}
        How a round derives that distance (:data:`REFINE_METHODS`): the geodesic consistency
        of the map along the patch graphs, or the map's functional map refined by ZoomOut,
        taken modulo the source's intrinsic symmetry.
    refine_weight : float
        Weight ``>= 0`` of that distance against the original ``Phi``, both divided by their
        means; a spectral round multiplies it by
        :data:`softmaps.refine.SPECTRAL_WEIGHT_FACTOR`.
    """

    n_patches: int | None = None
    lam: float | None = None
    lambda_scale: float = DEFAULT_LAMBDA_SCALE
    beta: float = DEFAULT_BETA
    solver: str = DEFAULT_SOLVER
    seed: int = 0
    garbage_factor: float = DEFAULT_GARBAGE_FACTOR
    n_eigs: int = DEFAULT_N_EIGS
    descriptor: str = "wks"
    n_descriptor: int = DEFAULT_N_DESCRIPTOR
    phi_mode: str = DEFAULT_PHI_MODE
    keep_largest: bool = False
    time_limit: float = DEFAULT_TIME_LIMIT
    n_threads: int | None = 1
    geodesic_weight: float = DEFAULT_GEODESIC_WEIGHT
    refine: int | None = DEFAULT_REFINE
    refine_method: str = DEFAULT_REFINE_METHOD
    refine_weight: float = DEFAULT_REFINE_WEIGHT

    def __post_init__(self) -> None:
        checked = dict(
            n_patches=None if self.n_patches is None
            else check_int("n_patches", self.n_patches, 2),
            lam=None if self.lam is None else check_float("lambda", self.lam, low=0.0),
            lambda_scale=check_float("lambda_scale", self.lambda_scale, low=0.0, high=1.0,
                                     low_open=True),
            beta=check_float("beta", self.beta, low=0.0, high=MAX_BETA),
            solver=check_choice("solver", self.solver, SOLVERS),
            seed=check_seed(self.seed),
            garbage_factor=check_float("garbage_factor", self.garbage_factor, low=1.0),
            n_eigs=check_int("n_eigs", self.n_eigs, 3),
            descriptor=check_choice("descriptor", self.descriptor, DESCRIPTORS),
            n_descriptor=check_int("n_descriptor", self.n_descriptor, 2, MAX_N_DESCRIPTOR),
            phi_mode=check_choice("phi_mode", self.phi_mode, PHI_MODES),
            keep_largest=check_bool("keep_largest", self.keep_largest),
            time_limit=check_time_limit(self.time_limit),
            n_threads=check_threads(self.n_threads),
            geodesic_weight=check_float("geodesic_weight", self.geodesic_weight, low=0.0),
            refine=None if self.refine is None
            else check_rounds("refine", self.refine, MAX_REFINE),
            refine_method=check_choice("refine_method", self.refine_method, REFINE_METHODS),
            refine_weight=check_float("refine_weight", self.refine_weight, low=0.0),
        )
        # Store the canonical types (a NumPy integer becomes int, 1 becomes 1.0 ...).
        for name, value in checked.items():
            object.__setattr__(self, name, value)

    @classmethod
    def paper(cls, **overrides: Any) -> "MapParams":
        """The paper's recipe (:data:`PAPER_RECIPE`) with other parameters as given.

        Parameters
        ----------
        **overrides
            Any field except ``lam``; a recipe field may only be given its recipe value.

        Returns
        -------
        MapParams
        """
        if overrides.get("lam") is not None:
            raise ParameterError("the paper's recipe chooses lambda = lambda*; lam cannot be set")
        for name, value in PAPER_RECIPE.items():
            if name in overrides and overrides[name] is not None and overrides[name] != value:
                raise ParameterError(f"the paper's recipe uses {name} = {value!r}, "
                                     f"not {overrides[name]!r}")
        kwargs = {k: v for k, v in overrides.items() if k not in PAPER_RECIPE}
        return cls(**kwargs, **PAPER_RECIPE)

    @property
    def mode(self) -> str:
        """How lambda is chosen: ``"fixed"`` (``lam`` given), ``"auto"`` (``lambda_scale``
        1: the automatic program's map) or ``"scaled"``."""
        if self.lam is not None:
            return "fixed"
        return "auto" if self.lambda_scale == 1.0 else "scaled"

    def resolved_patches(self) -> int:
        """``n_patches``, or the solver's default (:data:`DEFAULT_PATCHES`) when None.

        Returns
        -------
        int
        """
        return DEFAULT_PATCHES[self.solver] if self.n_patches is None else self.n_patches

    def replace(self, **changes: Any) -> "MapParams":
        """A copy with ``changes`` applied (and checked).

        Returns
        -------
        MapParams
        """
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict:
        """The fields as a plain dict (JSON-serialisable).

        Returns
        -------
        dict
        """
        return dataclasses.asdict(self)

    def preprocess_options(self) -> dict:
        """Keywords of :func:`softmaps.preprocess.preprocess` besides ``n_patches``.

        Returns
        -------
        dict
        """
        return dict(n_eigs=self.n_eigs, descriptor=self.descriptor,
                    n_descriptor=self.n_descriptor, seed=self.seed,
                    keep_largest=self.keep_largest)

    def resolved_refine(self, whole: bool, spectral_ok: bool) -> int:
        """The refinement rounds of a map: :attr:`refine`, or the automatic choice.

        Parameters
        ----------
        whole : bool
            Both surfaces are whole (a partial map's first round is a consistency round,
            :func:`softmaps.refine.round_method`).
        spectral_ok : bool
            Both shapes carry what the spectral method needs (eigenvectors and centre
            distances; a collection's pair tasks recompute both for its compact shapes).

        Returns
        -------
        int
            :attr:`refine` when given; else, for a map at a lambda that follows ``lambda*``,
            :data:`AUTO_REFINE` for a whole map whose method the shapes allow,
            :data:`AUTO_PARTIAL_REFINE` for a partial map with the spectral method and shapes
            that allow it, 1 for a partial map otherwise; 0 for a fixed ``lam`` (it asks for
            that one program: a round's ``Phi`` has other units) or a whole map whose method
            the shapes do not allow.
        """
        if self.refine is not None:
            return self.refine
        if self.lam is not None:
            return 0
        spectral = self.refine_method == "spectral"
        if not whole:
            return AUTO_PARTIAL_REFINE if spectral and spectral_ok else 1
        return AUTO_REFINE if spectral_ok or not spectral else 0

    def preprocess_key(self) -> dict:
        """The parameters a preprocessed shape depends on, for cache keys.

        ``n_descriptor`` is included only when it differs from its default, so that a map of
        the default descriptor size has the key of store format ``softmaps.collection/1``.

        Returns
        -------
        dict
        """
        key = dict(n_patches=self.resolved_patches(), n_eigs=self.n_eigs,
                   descriptor=self.descriptor, seed=self.seed, keep_largest=self.keep_largest)
        if self.n_descriptor != DEFAULT_N_DESCRIPTOR:
            key["n_descriptor"] = self.n_descriptor
        return key

    def program_key(self) -> dict:
        """The parameters a map depends on given its two preprocessed shapes.

        ``time_limit`` and ``n_threads`` are left out: they change how long a solve may take,
        not the optimum it converges to. ``geodesic_weight`` is included only where a combined
        ``phi_mode`` uses it and it differs from its default, and the refinement parameters only
        for a refined map (``refine > 0``), so that other maps keep their earlier keys.

        Returns
        -------
        dict
        """
        return program_key_of({f.name: getattr(self, f.name) for f in dataclasses.fields(self)})

    def cache_key(self) -> dict:
        """:meth:`preprocess_key` and :meth:`program_key` together: what a stored map of a
        collection is keyed by.

        Returns
        -------
        dict
        """
        return dict(self.preprocess_key(), **self.program_key())


def resolve_params(params: MapParams | None, keywords: dict) -> MapParams:
    """The parameters of a call that takes them as keywords or as one ``params`` object.

    Parameters
    ----------
    params : MapParams or None
        The object, or None when the keywords are the parameters.
    keywords : dict
        The call's keyword values by :class:`MapParams` field name; with ``params`` given,
        each must be at the :class:`MapParams` default.

    Returns
    -------
    MapParams

    Raises
    ------
    ParameterError
        A bad value, ``params`` not a MapParams, or both ``params`` and a keyword away from
        its default.
    """
    if params is None:
        return MapParams(**keywords)
    if not isinstance(params, MapParams):
        raise ParameterError(f"params must be a MapParams, got {type(params).__name__}")
    default = MapParams()
    changed = [k for k, v in keywords.items()
               if not (v is getattr(default, k) or v == getattr(default, k))]
    if changed:
        raise ParameterError("give the map parameters as params= or as keywords, not both "
                             f"({', '.join(changed)})")
    return params
