"""Transfer of functions and segmentations through a soft map, by expectation (paper §7).

``direction="forward"`` pushes data from the source surface to the target: the value on target
patch ``V_j`` is the expectation over the backward soft map of ``V_j`` (column ``j`` of ``A``,
normalised), i.e. over the source patches that correspond to it. ``"backward"`` pushes target
data to the source through the rows of ``A``.

The per-vertex transfers accept the input surface as ``mesh``: it is then checked to be the
mesh the map was computed on (:meth:`~softmaps.softmap.SoftMap.check_meshes`, by content), and
its vertex areas weigh the patch means unless ``weights`` are given.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from .errors import ParameterError
from .validate import check_choice, check_int

if TYPE_CHECKING:
    from .mesh import MeshLike
    from .softmap import SoftMap

#: The two directions of transfer.
DIRECTIONS = ("forward", "backward")


class SegmentationTransfer(NamedTuple):
    """Result of :func:`transfer_segmentation`; unpacks as ``labels, probabilities``.

    Attributes
    ----------
    labels : (n_out,) int64
        Most probable label at every output vertex.
    probabilities : (n_out, L) float64
        Expected indicator of every label at every output vertex (rows sum to 1).
    """

    labels: np.ndarray
    probabilities: np.ndarray


def _conditional(sm, direction: str) -> np.ndarray:
    """``(N_out, N_in)`` row-stochastic matrix taking input-side patch values to output patches."""
    check_choice("direction", direction, DIRECTIONS)
    if direction == "forward":
        return sm.backward  # (N2, N1): row j = distribution of V_j over source patches
    return sm.forward  # (N1, N2): row i = distribution of U_i over target patches


def _sides(sm, direction):
    check_choice("direction", direction, DIRECTIONS)
    if direction == "forward":
        return sm.source_patches, sm.target_patches
    return sm.target_patches, sm.source_patches


def _input_weights(sm, direction: str, weights, mesh, allow_other_mesh: bool):
    """``weights``, or the vertex areas of ``mesh`` once it is checked to be the input side."""
    if mesh is None:
        return weights
    from .mesh import as_mesh

    side = "source" if direction == "forward" else "target"
    m = as_mesh(mesh)
    sm.check_meshes(**{side: m, f"{side}_name": m.name}, allow_other_mesh=allow_other_mesh)
    return m.vertex_areas() if weights is None else weights


def transfer_patch_function(sm: SoftMap, values: np.ndarray,
                            direction: str = "forward") -> np.ndarray:
    """Expected value of a per-patch function on the other surface.

    Parameters
    ----------
    sm : SoftMap
        The map.
    values : (N_in,) or (N_in, c) float64
        One value (or ``c`` values) per patch of the input surface: the source for
        ``"forward"``, the target for ``"backward"``.
    direction : {"forward", "backward"}, default "forward"
        See the module notes.

    Returns
    -------
    (N_out,) or (N_out, c) float64
        Expectation of ``values`` under the distribution of each output patch.

    Raises
    ------
    ParameterError
        Unknown direction, or not one value per input patch.
    """
    C = _conditional(sm, direction)
    values = np.asarray(values, dtype=np.float64)
    if values.shape[0] != C.shape[1]:
        raise ParameterError(f"expected {C.shape[1]} patch values, got {values.shape[0]}")
    return C @ values


def patch_means(values: np.ndarray, labels: np.ndarray,
                weights: np.ndarray | None = None) -> np.ndarray:
    """(Weighted) mean of a per-vertex function over each patch.

    Parameters
    ----------
    values : (n,) or (n, c) float64
        Per-vertex values.
    labels : (n,) int64
        Patch of every vertex, ``0 .. N-1``, every patch present.
    weights : (n,) float64, optional
        Vertex weights (e.g. vertex areas); equal weights when None.

    Returns
    -------
    (N,) or (N, c) float64

    Raises
    ------
    ParameterError
        Not one value per vertex.
    """
    values = np.asarray(values, dtype=np.float64)
    labels = np.asarray(labels)
    if values.shape[0] != len(labels):
        raise ParameterError(f"expected {len(labels)} vertex values, got {values.shape[0]}")
    w = np.ones(len(labels)) if weights is None else np.asarray(weights, dtype=np.float64)
    N = int(labels.max()) + 1
    num = np.zeros((N,) + values.shape[1:])
    np.add.at(num, labels, values * w.reshape((-1,) + (1,) * (values.ndim - 1)))
    den = np.bincount(labels, weights=w, minlength=N)
    return num / den.reshape((-1,) + (1,) * (values.ndim - 1))


def transfer_vertex_function(sm: SoftMap, values: np.ndarray, direction: str = "forward",
                             weights: np.ndarray | None = None, *,
                             mesh: MeshLike | None = None,
                             allow_other_mesh: bool = False) -> np.ndarray:
    """Per-vertex function to per-vertex function on the other surface.

    The input is averaged over each patch (weighted by ``weights``, e.g. vertex areas), pushed
    through the soft map, and read back per vertex (constant on each output patch).

    Parameters
    ----------
    sm : SoftMap
        The map.
    values : (n_in,) or (n_in, c) float64
        One value (or ``c`` values) per vertex of the input surface.
    direction : {"forward", "backward"}, default "forward"
        See the module notes.
    weights : (n_in,) float64, optional
        Vertex weights of the patch means (default: the vertex areas of ``mesh`` where it
        is given, else equal weights).
    mesh : Mesh, path or (V, F), optional
        The input surface, checked to be the one the map was computed on.
    allow_other_mesh : bool, default False
        Accept a ``mesh`` of the right size whose content differs from the map's (see
        :meth:`~softmaps.softmap.SoftMap.check_meshes` for what that risks).

    Returns
    -------
    (n_out,) or (n_out, c) float64

    Raises
    ------
    ParameterError
        Unknown direction, or not one value per input vertex.
    MapFileError
        ``mesh`` is not the mesh the map was computed on.
    """
    src, dst = _sides(sm, direction)
    weights = _input_weights(sm, direction, weights, mesh, allow_other_mesh)
    pm = patch_means(values, src.labels, weights)
    return transfer_patch_function(sm, pm, direction)[dst.labels]


def transfer_segmentation(sm: SoftMap, labels: np.ndarray, direction: str = "forward",
                          weights: np.ndarray | None = None,
                          n_labels: int | None = None, *, mesh: MeshLike | None = None,
                          allow_other_mesh: bool = False) -> SegmentationTransfer:
    """Segmentation (one integer label per vertex) to the other surface.

    Each patch's label distribution (weighted share of its vertices per label) is pushed
    through the map; each output vertex takes the label of highest expected indicator.

    Parameters
    ----------
    sm : SoftMap
        The map.
    labels : (n_in,) int64
        Non-negative segment label of every vertex of the input surface.
    direction : {"forward", "backward"}, default "forward"
        See the module notes.
    weights : (n_in,) float64, optional
        Vertex weights of the label shares (default: the vertex areas of ``mesh`` where it
        is given, else equal weights).
    n_labels : int, optional
        Number of labels ``L`` (default ``labels.max() + 1``).
    mesh : Mesh, path or (V, F), optional
        The input surface, checked to be the one the map was computed on.
    allow_other_mesh : bool, default False
        See :func:`transfer_vertex_function`.

    Returns
    -------
    SegmentationTransfer
        ``(labels, probabilities)``: ``(n_out,) int64`` and ``(n_out, L) float64``.

    Raises
    ------
    ParameterError
        Labels that are not non-negative integers one per vertex, ``n_labels`` not above the
        largest label, or an unknown direction.
    MapFileError
        ``mesh`` is not the mesh the map was computed on.
    """
    labels = np.asarray(labels)
    if (labels.ndim != 1 or labels.size == 0 or not np.issubdtype(labels.dtype, np.integer)
            or labels.min() < 0):
        raise ParameterError("segmentation labels must be non-negative integers, one per vertex")
    L = (int(labels.max()) + 1 if n_labels is None
         else check_int("n_labels", n_labels, int(labels.max()) + 1))
    onehot = np.zeros((len(labels), L))
    onehot[np.arange(len(labels)), labels] = 1.0
    prob = transfer_vertex_function(sm, onehot, direction, weights, mesh=mesh,
                                    allow_other_mesh=allow_other_mesh)
    return SegmentationTransfer(np.argmax(prob, axis=1).astype(np.int64), prob)
