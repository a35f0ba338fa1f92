"""Soft maps of a partial shape (a scan of one side, a missing limb) to a whole one.

A partial shape is mapped with the program of ``docs/method.md`` ("Partial shapes"): the
partial side's marginal is tied to its patch areas and the whole side's is free, so whole
regions of the whole side can receive no mass, and mass that leaves the partial side does so
cheaply at its cut.

For ``partial="source"`` the map is the joint ``A = diag(a) Q`` of the source's area
fractions ``a`` (``(N1,)``, summing to 1) and a forward kernel ``Q`` whose rows are
distributions. The solved variable is ``F = Q / N1`` (every row sums to ``1 / N1``): its
continuity compares forward distributions whatever the patch areas (comparing rows of ``A``
itself would charge the garbage cost for every difference of area between neighbouring
patches), and its descriptor term is ``<Phi, A> = <diag(N1 a) Phi, F>``. The program is
:class:`~softmaps.program.Program` with ``partial="source"`` and that scaled ``Phi``.
``partial="target"`` is the same with columns.

The partial side's patch graph disposes of mass at each patch holding cut (boundary)
vertices at the cost of that patch's mean geodesic distance to the cut (at least
:data:`MIN_CUT_COST` times the garbage cost), and at the garbage cost elsewhere
(:func:`cut_costs`): a target patch whose preimage would lie beyond the cut can then lose
its mass at the cut instead of paying the garbage cost there.

Both surfaces are rescaled to unit area when they are read, which would blow the partial side
up to the whole one's size and shift every spectral quantity. The partial side is therefore
put back at its true size, area ``a`` (:func:`partial_area`: the ratio of the two inputs'
areas, which share their units, or given): its descriptor is evaluated at that scale on the
whole side's energies or times (:func:`partial_descriptors`), and its patch graph, cut
distances and geodesic quantiles are scaled by ``sqrt(a)``.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np

from ._warn import user_level
from .errors import ParameterError
from .gemd import DEFAULT_GARBAGE_FACTOR
from .program import DEFAULT_BETA, Graph, Program, check_partial, make_graph, with_node_garbage

__all__ = ["PartialProgram", "build_partial_program", "boundary_vertices", "cut_distances",
           "cut_costs", "check_partial_area", "partial_area", "partial_descriptors",
           "fit_partial_area", "MIN_CUT_COST", "PARTIAL_LAMBDA_FACTOR",
           "MAX_PARTIAL_AREA"]

#: Smallest disposal cost at a cut patch, relative to the graph's garbage cost: keeps the
#: weights of the solver's disposal variables within a bounded ratio.
MIN_CUT_COST = 1e-3

#: A partial map solves at this factor times ``lambda_scale`` times its ``lambda*``: the
#: whole side's continuity term charges the edge where its covered region ends, which
#: spreads mass over the removed region unless lambda is smaller than for whole maps.
PARTIAL_LAMBDA_FACTOR = 0.125

#: Largest area of the partial side relative to the whole one: a scan of a larger individual
#: can exceed 1 a little; much more means the two inputs are in different units.
MAX_PARTIAL_AREA = 1.5

#: Range and grid of :func:`fit_partial_area`.
FIT_AREA_RANGE = (0.05, MAX_PARTIAL_AREA)
FIT_AREA_STEPS = 49

#: :func:`partial_area` warns when the inputs' area ratio and the descriptor fit differ by
#: more than this factor.
AREA_DISAGREEMENT = 1.3


def check_partial_area(area: float | str | None) -> float | str | None:
    """A partial side's relative area: None, ``"fit"``, or a number in ``(0, MAX_PARTIAL_AREA]``.

    Raises
    ------
    ParameterError
        Anything else.
    """
    from .validate import check_float

    if area is None or (isinstance(area, str) and area == "fit"):
        return area
    if isinstance(area, str):
        try:
            area = float(area)
        except ValueError:
            raise ParameterError(f"partial_area must be a number or 'fit', got {area!r}") from None
    return check_float("partial_area", area, low=0.0, high=MAX_PARTIAL_AREA, low_open=True)


def partial_area(part, whole, area: float | str | None = None) -> tuple[float, dict]:
    """Area of the partial surface as a fraction of the whole one's.

    Parameters
    ----------
    part, whole : Shape
        The partial and the whole surface, preprocessed (each rescaled to unit area; its
        :attr:`Mesh.scale <softmaps.mesh.Mesh.scale>` records by how much).
    area : float, "fit" or None
        The fraction, if known. ``"fit"``: :func:`fit_partial_area`, from the descriptors
        alone. None: the ratio of the two input surfaces' areas,
        ``(scale_whole / scale_part)^2``, which assumes both inputs are in the same units (a
        scan and a template of one object, two meshes of one dataset); a warning says when it
        differs from the fit by more than :data:`AREA_DISAGREEMENT` times, as inputs in
        different units would.

    Returns
    -------
    area : float
        In ``(0, MAX_PARTIAL_AREA]``.
    facts : dict
        ``source`` (``"given"``, ``"fit"`` or ``"units"``) and, unless given, ``fit`` and
        ``units`` (the two estimates; ``units`` None when out of range).

    Raises
    ------
    ParameterError
        ``area`` is not a number in that range nor ``"fit"``, or (None) the inputs' areas give
        a ratio outside the range.
    """
    area = check_partial_area(area)
    if area is not None and area != "fit":
        return float(area), dict(source="given")
    units = (float(whole.mesh.scale) / float(part.mesh.scale)) ** 2
    units_ok = bool(np.isfinite(units) and 0.0 < units <= MAX_PARTIAL_AREA)
    fit = fit_partial_area(part, whole)
    facts = dict(source="fit" if area == "fit" else "units", fit=fit,
                 units=units if units_ok else None)
    if area == "fit":
        return fit, facts
    if not units_ok:
        raise ParameterError(
            f"the partial surface's input area is {units:.3g} times the whole one's; if the two "
            f"are in different units, give partial_area (its fraction of the whole, in "
            f"(0, {MAX_PARTIAL_AREA:g}], or 'fit' to estimate it from the descriptors; the fit "
            f"gives {fit:.3g})")
    if max(units / fit, fit / units) > AREA_DISAGREEMENT:
        warnings.warn(
            f"the partial surface's area relative to the whole one is {units:.3g} by the inputs' "
            f"units but {fit:.3g} by its descriptors; if the inputs are in different units, "
            f"give partial_area ('fit' uses the descriptors' estimate)", RuntimeWarning,
            stacklevel=user_level())
    return units, facts


def partial_descriptors(part, whole, area: float) -> np.ndarray:
    """The partial side's point descriptor, comparable with the whole side's.

    The partial surface's eigenpairs, scaled to area ``area`` (eigenvalues ``/ area``,
    eigenfunctions ``/ sqrt(area)``), evaluated on the whole surface's log-energies (WKS) or
    times (HKS), times ``area``; the whole surface's own descriptor is unchanged. The factor
    puts both on the whole side's normalisation: a band's normaliser counts the eigenvalues
    in it, about proportional to the area (Weyl's law), while the numerator at a point is
    local, so without it every partial signature would be about ``1 / area`` times its whole
    counterpart.

    Parameters
    ----------
    part, whole : Shape
        Preprocessed surfaces with the same descriptor parameters; ``part`` with eigenpairs.
    area : float
        Area of the partial surface relative to the whole one (:func:`partial_area`).

    Returns
    -------
    (n_part, K) float64

    Raises
    ------
    ParameterError
        A shape without eigenpairs or with a different descriptor kind or size.
    """
    from .descriptors import hks_at, hks_times, wks_at, wks_energies

    _check_descriptors(part, whole)
    pw = whole.params
    n = pw["n_descriptor"]
    if pw["descriptor"] == "wks":
        e, sigma = wks_energies(whole.spectrum, n, pw["wks_variance"])
        return area * wks_at(part.spectrum, e, sigma, area=area)
    return area * hks_at(part.spectrum, hks_times(whole.spectrum, n), area=area)


def _whole_weights(whole):
    """``evals -> (k, K)`` band weights on the whole side's WKS energies or HKS times."""
    from .descriptors import hks_times, hks_weights, wks_energies, wks_weights

    pw = whole.params
    if pw["descriptor"] == "wks":
        e, sigma = wks_energies(whole.spectrum, pw["n_descriptor"], pw["wks_variance"])
        return lambda evals: wks_weights(evals, e, sigma)
    t = hks_times(whole.spectrum, pw["n_descriptor"])
    return lambda evals: hks_weights(evals, t)


def _check_descriptors(part, whole) -> None:
    keys = ("descriptor", "n_descriptor", "wks_variance")
    pp, pw = part.params, whole.params
    if any(pp.get(k) != pw.get(k) for k in keys) or pp.get("descriptor") is None:
        raise ParameterError("a partial map needs both surfaces preprocessed with the same "
                             "descriptor, n_descriptor and wks_variance")
    for shape in (part, whole):
        if shape.spectrum is None or np.size(shape.spectrum.evecs) == 0:
            raise ParameterError(f"a partial map needs the eigenpairs of {shape.mesh.name}")


def fit_partial_area(part, whole, *, low: float = FIT_AREA_RANGE[0],
                     high: float = FIT_AREA_RANGE[1], steps: int = FIT_AREA_STEPS) -> float:
    """The partial side's relative area that best fits its descriptor to the whole side's.

    For each area ``a`` on a log grid over ``[low, high]``, every partial patch's mean
    descriptor (:func:`partial_descriptors` at ``a``) is compared with its nearest whole
    patch's (L1); the area with the least area-weighted mean of these nearest distances wins,
    refined by a parabola through its neighbours in ``log a``. Only a wrong size mismatches
    every patch at once, so the fit needs no correspondence and no ground truth.

    Parameters
    ----------
    part, whole : Shape
        Preprocessed surfaces with eigenpairs and the same descriptor parameters.
    low, high : float
        Range searched, ``0 < low < high``.
    steps : int
        Grid points, ``>= 3``.

    Returns
    -------
    float
        In ``[low, high]``.
    """
    from .descriptors import _positive_spectrum
    from .transfer import patch_means

    _check_descriptors(part, whole)
    weights_at = _whole_weights(whole)
    lam, phi = _positive_spectrum(part.spectrum)
    # patch means of phi_k^2: the descriptor is linear in them
    sq = patch_means(phi**2, part.patches.labels, part.mesh.vertex_areas())
    ref = patch_means(whole.descriptor, whole.patches.labels, whole.mesh.vertex_areas())
    w = np.asarray(part.patches.areas, dtype=np.float64)
    w = w / w.sum()
    grid = np.geomspace(low, high, steps)
    score = np.empty(steps)
    for i, a in enumerate(grid):
        W = weights_at(lam / a)
        mean = (sq @ W) / W.sum(axis=0)  # area * (phi^2 / area) cancels
        score[i] = w @ np.abs(mean[:, None, :] - ref[None]).sum(-1).min(axis=1)
    k = int(np.argmin(score))
    if 0 < k < steps - 1:
        y0, y1, y2 = score[k - 1:k + 2]
        den = y0 - 2 * y1 + y2
        if den > 0:
            step = np.log(grid[1] / grid[0])
            return float(np.clip(grid[k] * np.exp(0.5 * step * (y0 - y2) / den), low, high))
    return float(grid[k])


def boundary_vertices(F: np.ndarray, n: int) -> np.ndarray:
    """Vertices on the boundary of a triangle mesh (on an edge with one triangle).

    Parameters
    ----------
    F : (m, 3) int64
        Triangles.
    n : int
        Number of vertices.

    Returns
    -------
    (b,) int64
        Sorted boundary vertex ids (empty for a closed mesh).
    """
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    key, counts = np.unique(e[:, 0] * np.int64(n) + e[:, 1], return_counts=True)
    once = key[counts == 1]
    return np.unique(np.concatenate([once // n, once % n])).astype(np.int64)


def cut_distances(shape) -> np.ndarray | None:
    """Geodesic distance of every vertex to the boundary of a shape's mesh.

    Parameters
    ----------
    shape : Shape
        A preprocessed triangle mesh (:func:`softmaps.preprocess.preprocess`).

    Returns
    -------
    (n,) float64 or None
        Heat-method distance to the nearest boundary vertex (intrinsic-Delaunay, as the
        package's other geodesics); None for a closed mesh or a point cloud.
    """
    mesh = shape.mesh
    if getattr(mesh, "is_point_cloud", False):
        return None
    bnd = boundary_vertices(np.asarray(mesh.F), mesh.n_vertices)
    if len(bnd) == 0:
        return None
    import potpourri3d as pp3d

    solver = pp3d.MeshHeatMethodDistanceSolver(mesh.V, mesh.F, use_robust=True)
    return np.maximum(np.asarray(solver.compute_distance_multisource(bnd), dtype=float), 0.0)


def cut_costs(shape, graph: Graph, length: float = 1.0) -> np.ndarray | None:
    """Disposal cost of each patch of a partial shape: cheap at its cut.

    A patch holding boundary vertices disposes of mass at the area-weighted mean distance of
    its vertices to the boundary (at least :data:`MIN_CUT_COST` times ``graph.garbage``), any
    other patch at ``graph.garbage``; mass inside reaches the cut through the graph's edges.

    Parameters
    ----------
    shape : Shape
        The partial shape, ``N`` patches.
    graph : Graph
        Its patch graph.
    length : float
        Factor of the shape's distances in the graph's units (``sqrt`` of the partial side's
        relative area, :func:`partial_area`).

    Returns
    -------
    (N,) float64 or None
        The costs; None when the mesh has no boundary (the graph keeps one garbage cost).
    """
    dist = cut_distances(shape)
    if dist is None:
        return None
    labels = shape.patches.labels
    n = graph.n
    w = shape.mesh.vertex_areas()
    mean = length * np.bincount(labels, weights=w * dist, minlength=n) / np.bincount(
        labels, weights=w, minlength=n)
    bnd = boundary_vertices(np.asarray(shape.mesh.F), shape.mesh.n_vertices)
    on_cut = np.zeros(n, dtype=bool)
    on_cut[np.unique(labels[bnd])] = True
    costs = np.full(n, graph.garbage)
    costs[on_cut] = np.clip(mean[on_cut], MIN_CUT_COST * graph.garbage, graph.garbage)
    return costs


@dataclass(frozen=True, eq=False)
class PartialProgram:
    """The program of a partial shape and what turns its solution into the joint map.

    Attributes
    ----------
    program : Program
        The solved program (``program.partial`` set, ``program.phi`` the cost of ``F``).
    phi : (N1, N2) float64
        The descriptor distances of the patches (the cost of the joint map ``A``).
    weights : (N,) float64
        Area fractions of the partial side's patches (sum 1).
    partial : {"source", "target"}
        The partial side.
    n_cut : int
        Patches of the partial side holding boundary vertices (0: closed mesh).
    area : float
        Area of the partial side relative to the whole one (:func:`partial_area`).
    area_facts : dict
        How it was found (:func:`partial_area`).
    """

    program: Program
    phi: np.ndarray
    weights: np.ndarray
    partial: str
    n_cut: int
    area: float = 1.0
    area_facts: dict | None = None

    def joint(self, P: np.ndarray) -> np.ndarray:
        """The joint map of a solution: rows (columns) scaled to the area fractions.

        Parameters
        ----------
        P : (N1, N2) float64
            A solution normalised to sum 1, every row (column) summing to ``1 / N``.

        Returns
        -------
        (N1, N2) float64
            ``A = diag(N1 a) P`` (``P diag(N2 b)`` for a partial target): ``A >= 0``, its rows
            (columns) sum to the area fractions, and it sums to 1.
        """
        return _area_scaled(np.asarray(P, dtype=np.float64), self.weights, self.partial)

    def cost(self, phi: np.ndarray) -> np.ndarray:
        """The program's cost ``Phi'`` of a patch distance ``phi`` between the two shapes.

        Parameters
        ----------
        phi : (N1, N2) float
            A distance whose pairing with the joint map is the descriptor term.

        Returns
        -------
        (N1, N2) float64
            ``diag(N1 a) phi`` (``phi diag(N2 b)`` for a partial target): ``<Phi', P> =
            <phi, A>``.
        """
        return _area_scaled(np.asarray(phi, dtype=np.float64), self.weights, self.partial)


def _area_scaled(M: np.ndarray, weights: np.ndarray, partial: str) -> np.ndarray:
    """``M`` with the partial side's lines times ``N`` times their area fractions."""
    n = len(weights)
    if partial == "source":
        return (n * weights)[:, None] * M
    return M * (n * weights)[None, :]


def build_partial_program(source, target, partial: str, *, beta: float = DEFAULT_BETA,
                          garbage_factor: float = DEFAULT_GARBAGE_FACTOR,
                          phi_mode: str = "mean", area: float | str | None = None,
                          **phi_options) -> PartialProgram:
    """The program of a partial source (or target) mapped to a whole shape.

    Parameters
    ----------
    source, target : Shape
        Preprocessed surfaces with ``N1`` and ``N2`` patches.
    partial : {"source", "target"}
        Which of the two is partial.
    beta, garbage_factor, phi_mode
        As in :func:`softmaps.pipeline.build_program`.
    area : float, "fit" or None
        Area of the partial surface relative to the whole one (:func:`partial_area`; None:
        from the inputs' units).
    **phi_options
        Further keywords of :func:`softmaps.preprocess.descriptor_distances` (e.g.
        ``geodesic_weight``).

    Returns
    -------
    PartialProgram

    Raises
    ------
    ParameterError
        ``partial`` is not ``"source"`` or ``"target"``, or a bad parameter.
    """
    from .preprocess import descriptor_distances

    if check_partial(partial) is None:
        raise ParameterError("partial must be 'source' or 'target' for a partial program")
    part, whole = (source, target) if partial == "source" else (target, source)
    area, area_facts = partial_area(part, whole, area)
    # the partial side at its true size: descriptor on the whole side's energies, and lengths
    # (graph, cut distances, geodesic quantiles) scaled by sqrt(area)
    length = float(np.sqrt(area))
    scaled = replace(part, descriptor=partial_descriptors(part, whole, area))
    if "geodesic" in phi_mode:
        scaled = replace(scaled, distance_quantiles=length * part.geodesic_quantiles())
    src, tgt = (scaled, target) if partial == "source" else (source, scaled)
    p1, p2 = src.patches, tgt.patches
    l1 = p1.lengths * (length if partial == "source" else 1.0)
    l2 = p2.lengths * (length if partial == "target" else 1.0)
    g1 = make_graph(p1.n_patches, p1.edges, l1, garbage_factor)
    g2 = make_graph(p2.n_patches, p2.edges, l2, garbage_factor)
    phi = descriptor_distances(src, tgt, phi_mode, **phi_options)
    graph = g1 if partial == "source" else g2
    areas = np.asarray(part.patches.areas, dtype=np.float64)
    weights = areas / areas.sum()
    costs = cut_costs(part, graph, length)
    graph = with_node_garbage(graph, costs)
    g1, g2 = (graph, g2) if partial == "source" else (g1, graph)
    n_cut = 0 if costs is None else int((costs < graph.garbage).sum())
    program = Program(_area_scaled(phi, weights, partial), g1, g2, beta, partial=partial)
    return PartialProgram(program, phi, weights, partial, n_cut, area, area_facts)
