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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ParameterError
from .gemd import DEFAULT_GARBAGE_FACTOR
from .program import DEFAULT_BETA, Graph, Program, check_partial, make_graph, with_node_garbage

__all__ = ["PartialProgram", "build_partial_program", "boundary_vertices", "cut_distances",
           "cut_costs", "MIN_CUT_COST"]

#: Smallest disposal cost at a cut patch, relative to the graph's garbage cost: keeps the
#: weights of the solver's disposal variables within a bounded ratio.
MIN_CUT_COST = 1e-3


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


def cut_costs(shape, graph: Graph) -> np.ndarray | None:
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
    mean = np.bincount(labels, weights=w * dist, minlength=n) / np.bincount(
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
    """

    program: Program
    phi: np.ndarray
    weights: np.ndarray
    partial: str
    n_cut: int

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
        P = np.asarray(P, dtype=np.float64)
        n = len(self.weights)
        if self.partial == "source":
            return (n * self.weights)[:, None] * P
        return P * (n * self.weights)[None, :]


def build_partial_program(source, target, partial: str, *, beta: float = DEFAULT_BETA,
                          garbage_factor: float = DEFAULT_GARBAGE_FACTOR,
                          phi_mode: str = "mean", **phi_options) -> PartialProgram:
    """The program of a partial source (or target) mapped to a whole shape.

    Parameters
    ----------
    source, target : Shape
        Preprocessed surfaces with ``N1`` and ``N2`` patches.
    partial : {"source", "target"}
        Which of the two is partial.
    beta, garbage_factor, phi_mode
        As in :func:`softmaps.pipeline.build_program`.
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
    g1 = make_graph(source.patches.n_patches, source.patches.edges, source.patches.lengths,
                    garbage_factor)
    g2 = make_graph(target.patches.n_patches, target.patches.edges, target.patches.lengths,
                    garbage_factor)
    phi = descriptor_distances(source, target, phi_mode, **phi_options)
    shape, graph = (source, g1) if partial == "source" else (target, g2)
    areas = np.asarray(shape.patches.areas, dtype=np.float64)
    weights = areas / areas.sum()
    costs = cut_costs(shape, graph)
    graph = with_node_garbage(graph, costs)
    n = len(weights)
    if partial == "source":
        g1, cost = graph, (n * weights)[:, None] * phi
    else:
        g2, cost = graph, phi * (n * weights)[None, :]
    n_cut = 0 if costs is None else int((costs < graph.garbage).sum())
    return PartialProgram(Program(cost, g1, g2, beta, partial=partial), phi, weights, partial,
                          n_cut)
