"""One call from a mesh to everything the soft-map program needs about it."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .descriptors import (DESCRIPTORS, PHI_MODES, energy_distance_matrix, hks,
                          patch_distance_matrix, patch_self_distances, wks)
from .descriptors_geodesic import (DEFAULT_GEODESIC_WEIGHT, combine_distances, distance_quantiles,
                                   quantile_distance_matrix)
from .errors import ParameterError
from .mesh import Mesh, MeshLike, as_mesh
from .params import DEFAULT_N_DESCRIPTOR, DEFAULT_N_EIGS
from .patches import (GeodesicSolver, Patches, farthest_point_sampling, mirror_symmetry,
                      patches_from_samples)
from .spectral import Spectrum, eigenpairs, spectrum
from .validate import check_bool, check_choice, check_float, check_int, check_seed, renamed


@dataclass(frozen=True, eq=False)
class Shape:
    """A preprocessed surface.

    Attributes
    ----------
    mesh : Mesh
        Unit-area mesh or point cloud (``mesh.kind == "points"``).
    spectrum : Spectrum
        Low Laplace-Beltrami eigenpairs.
    descriptor : (n, K) float64
        Per-vertex descriptor (WKS or HKS).
    patches : Patches
        Farthest-point Voronoi patches and their adjacency graph.
    center_distances : (N, n) float64
        Geodesic distance from every patch centre to every vertex (``(N, 0)`` in a compact
        shape that does not carry them).
    params : dict
        Parameters used.
    timings : dict
        Seconds per step.
    distance_quantiles : (N, M) float64 or None
        Area-weighted quantile function of the geodesic distances from each patch centre
        (:func:`softmaps.descriptors_geodesic.distance_quantiles`), the patch descriptor of the
        geodesic ``phi_mode`` values; None when not computed (it is then derived from
        ``center_distances`` where needed).
    """

    mesh: Mesh
    spectrum: Spectrum
    descriptor: np.ndarray
    patches: Patches
    center_distances: np.ndarray
    params: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    distance_quantiles: np.ndarray | None = None

    def geodesic_quantiles(self) -> np.ndarray:
        """:attr:`distance_quantiles`, computed from :attr:`center_distances` when absent.

        Returns
        -------
        (N, M) float64

        Raises
        ------
        ParameterError
            The shape carries neither (a compact shape without its centre distances).
        """
        # getattr: a Shape pickled before the field existed has no such attribute
        stored = getattr(self, "distance_quantiles", None)
        if stored is not None:
            return stored
        if self.center_distances.shape != (self.patches.n_patches, self.mesh.n_vertices):
            raise ParameterError(
                f"shape {self.mesh.name} carries no geodesic distances from its patch centres: "
                "the geodesic descriptor distances need a shape made by preprocess()")
        return distance_quantiles(self.center_distances, self.mesh.vertex_areas())


def surface_spectrum(mesh: Mesh, n_eigs: int) -> Spectrum:
    """The ``n_eigs`` smallest Laplace-Beltrami eigenpairs of a surface, as in preprocess.

    What :func:`preprocess` computes for a mesh or a point cloud.

    Parameters
    ----------
    mesh : Mesh
        A validated mesh or point cloud (:func:`softmaps.mesh.as_mesh`).
    n_eigs : int
        Number of eigenpairs, ``>= 1``.

    Returns
    -------
    Spectrum
    """
    if mesh.is_point_cloud:
        # the operator make_point_cloud built, else (a cloud made otherwise) built from V
        ops = getattr(mesh, "point_laplacian", None)
        if ops is not None:
            return eigenpairs(*ops, n_eigs)
        return spectrum(mesh.V, mesh.F, n_eigs, n_neighbors=mesh.n_neighbors)
    return spectrum(mesh.V, mesh.F, n_eigs)


def preprocess(
    mesh: MeshLike,
    n_patches: int = 80,
    *,
    n_eigs: int = DEFAULT_N_EIGS,
    descriptor: str = "wks",
    n_descriptor: int = DEFAULT_N_DESCRIPTOR,
    wks_variance: float = 6.0,
    seed: int = 0,
    keep_largest: bool = False,
) -> Shape:
    """Spectrum, descriptors, patches and patch graph of one surface.

    Parameters
    ----------
    mesh : Mesh, path, (V, F), or (n, 3) array of points
        The surface; rescaled to unit area. A point cloud (an ``(n, 3)`` array, a face-less
        file, or a :class:`Mesh` of ``kind == "points"``) gets the point-cloud Laplacian
        (with its ``n_neighbors``), point-cloud geodesics and the k-nearest-neighbour graph
        (see :mod:`softmaps.pointcloud`).
    n_patches : int
        Number of farthest-point patches ``N``, ``>= 2`` and at most the vertex count.
    n_eigs : int
        Number of Laplace-Beltrami eigenpairs, ``>= 3``.
    descriptor : {"wks", "hks"}
        Point descriptor.
    n_descriptor : int
        Number of energies (WKS) or times (HKS), ``>= 2``.
    wks_variance : float
        WKS band width in sampling steps, ``> 0``.
    seed : int
        Seed of the farthest-point sampling, ``>= 0``.
    keep_largest : bool
        Keep the largest connected component of a multi-component mesh.

    Returns
    -------
    Shape
        ``descriptor`` ``(n, n_descriptor)``, ``center_distances`` ``(N, n)``,
        ``distance_quantiles`` ``(N, M)``.
    """
    check_choice("descriptor", descriptor, DESCRIPTORS)
    n_patches = check_int("n_patches", n_patches, 2)
    n_eigs = check_int("n_eigs", n_eigs, 3)
    n_descriptor = check_int("n_descriptor", n_descriptor, 2)
    seed = check_seed(seed)
    mesh = as_mesh(mesh, keep_largest=check_bool("keep_largest", keep_largest))
    if n_patches > mesh.n_vertices:
        what = "point" if mesh.is_point_cloud else "vertex"
        raise ParameterError(
            f"number of patches ({n_patches}) exceeds the {what} count of {mesh.name} "
            f"({mesh.n_vertices})"
        )
    timings = {}
    t = time.perf_counter()
    spec = surface_spectrum(mesh, n_eigs)
    timings["spectrum"] = time.perf_counter() - t
    t = time.perf_counter()
    if descriptor == "wks":
        desc = wks(spec, n_descriptor, wks_variance)
    else:
        desc = hks(spec, n_descriptor)
    timings["descriptor"] = time.perf_counter() - t
    t = time.perf_counter()
    solver = GeodesicSolver(mesh)
    # an exactly mirror-symmetric surface gets a mirror-symmetric layout
    centers, dists = farthest_point_sampling(solver, n_patches, seed=seed,
                                             symmetry=mirror_symmetry(mesh))
    patches = patches_from_samples(mesh, centers, dists)
    timings["patches"] = time.perf_counter() - t
    t = time.perf_counter()
    quantiles = distance_quantiles(dists, mesh.vertex_areas())
    timings["distance_quantiles"] = time.perf_counter() - t
    params = dict(n_patches=n_patches, n_eigs=n_eigs, descriptor=descriptor,
                  n_descriptor=n_descriptor, wks_variance=wks_variance, seed=seed)
    return Shape(mesh=mesh, spectrum=spec, descriptor=desc, patches=patches,
                 center_distances=dists, params=params, timings=timings,
                 distance_quantiles=quantiles)


def descriptor_distances(source: Shape, target: Shape, phi_mode: str = "mean", *,
                         geodesic_weight: float = DEFAULT_GEODESIC_WEIGHT,
                         mode: str | None = None) -> np.ndarray:
    """Descriptor distances ``Phi`` between the patches of two shapes.

    Parameters
    ----------
    source, target : Shape
        Preprocessed shapes with ``N1`` and ``N2`` patches and descriptors of one kind.
    phi_mode : {"mean", "energy", "geodesic", "mean+geodesic", "energy+geodesic"}
        ``"mean"`` (the paper's): mean L1 descriptor difference over all vertex pairs
        (:func:`softmaps.descriptors.patch_distance_matrix`). ``"energy"``: that minus half
        of each patch's own mean difference (the energy distance,
        :func:`softmaps.descriptors.energy_distance_matrix`), zero between identical patches.
        ``"geodesic"``: ``Phi^geo``, the 1-D Wasserstein distance between the area-weighted
        distributions of geodesic distances from the two patch centres to the rest of their
        unit-area surfaces (:mod:`softmaps.descriptors_geodesic`); it ignores the point
        descriptor. ``"mean+geodesic"`` and ``"energy+geodesic"``:
        ``Phi / mean(Phi) + geodesic_weight * Phi^geo / mean(Phi^geo)`` with ``Phi`` the
        ``"mean"`` or ``"energy"`` distance and the means over all patch pairs.
    geodesic_weight : float
        Weight ``w >= 0`` of ``Phi^geo`` in the combined modes; ignored by the others.
    mode : str, optional
        Deprecated alias of ``phi_mode``.

    Returns
    -------
    (N1, N2) float64

    Raises
    ------
    ParameterError
        An unknown ``phi_mode``, a negative ``geodesic_weight``, or a geodesic mode for a
        shape without geodesic distances (see :meth:`Shape.geodesic_quantiles`).
    """
    phi_mode = renamed("descriptor_distances", "phi_mode", phi_mode, "mode", mode, "mean")
    check_choice("phi_mode", phi_mode, PHI_MODES)
    base, _, geo = phi_mode.partition("+")
    geodesic_weight = check_float("geodesic_weight", geodesic_weight, low=0.0)
    if base == "geodesic":
        return quantile_distance_matrix(source.geodesic_quantiles(), target.geodesic_quantiles())
    phi = patch_distance_matrix(source.descriptor, source.patches.labels,
                                target.descriptor, target.patches.labels)
    if base == "energy":
        phi = energy_distance_matrix(
            phi, patch_self_distances(source.descriptor, source.patches.labels),
            patch_self_distances(target.descriptor, target.patches.labels))
    if geo:
        phi = combine_distances(phi, quantile_distance_matrix(source.geodesic_quantiles(),
                                                              target.geodesic_quantiles()),
                                geodesic_weight)
    return phi
