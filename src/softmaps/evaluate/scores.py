"""Scores of a soft map that need only ``A``, the patch labels and ground-truth pairs.

- :func:`validation_score` / :func:`validation_scores`: Eq. (5) of the paper,
  ``mean 0.5 (A_kl / max_j A_kj + A_kl / max_i A_il)``; the uniform map scores exactly 1, so
  it is reported beside the sharpness and the expected geodesic error.
- :func:`scaled_sharpness`: ``E_S`` scaled so that a patch-to-patch permutation map scores 1;
  :func:`sharpness_ratio`: sharpness relative to the uniform map.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .._legacy import KeyAccess
from ..errors import ParameterError
from .groundtruth import check_pairs

__all__ = ["ValidationScores", "validation_score", "validation_scores", "scaled_sharpness",
           "sharpness_ratio"]


@dataclass(frozen=True, eq=False)
class ValidationScores(KeyAccess):
    """Eq. (5) over several ground-truth maps (:func:`validation_scores`).

    Attributes
    ----------
    E_av : float
        Mean of the scores.
    E_max : float
        Largest score.
    scores : tuple of float
        One score per ground-truth map, in the order given.

    Notes
    -----
    ``scores["E_av"]`` (the former dict access) still works for one release and emits a
    :class:`DeprecationWarning`; use the attributes.
    """

    E_av: float
    E_max: float
    scores: tuple[float, ...]


def validation_score(A: np.ndarray, source_labels: np.ndarray, target_labels: np.ndarray,
                     pairs: np.ndarray) -> float:
    """The validation score of Eq. (5) of the paper for one ground-truth map.

    With ``k`` the source patch of ``x_m`` and ``l`` the target patch of ``y_m``::

        E = mean_m 0.5 (A_kl / max_j A_kj + A_kl / max_i A_il)

    Parameters
    ----------
    A : (N1, N2) float64
        The soft map.
    source_labels : (n1,) int64
        Patch of every source vertex.
    target_labels : (n2,) int64
        Patch of every target vertex.
    pairs : (m, 2) int64
        Ground-truth pairs ``(x_m, y_m)``.

    Returns
    -------
    float
        In ``[0, 1]``, higher is better; the uniform map and any patch-to-patch permutation
        that follows the ground truth both score 1, so read it beside the sharpness.

    Raises
    ------
    ParameterError
        ``pairs`` is not a non-empty ``(m, 2)`` array of vertices in range.
    """
    A = np.asarray(A, dtype=np.float64)
    pairs = check_pairs(pairs, len(source_labels), len(target_labels))
    k = source_labels[pairs[:, 0]]
    l = target_labels[pairs[:, 1]]
    row_max = A.max(axis=1)
    col_max = A.max(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = 0.5 * (A[k, l] / row_max[k] + A[k, l] / col_max[l])
    return float(np.nan_to_num(s).mean())


def validation_scores(A: np.ndarray, source_labels: np.ndarray, target_labels: np.ndarray,
                      pairs_list: Sequence[np.ndarray]) -> ValidationScores:
    """``E_av`` and ``E_max`` of Table 1: mean and max of Eq. (5) over ground-truth maps.

    Parameters
    ----------
    A : (N1, N2) float64
        The soft map.
    source_labels : (n1,) int64
        Patch of every source vertex.
    target_labels : (n2,) int64
        Patch of every target vertex.
    pairs_list : sequence of (m, 2) int64
        Ground-truth maps, e.g. the direct one and its left-right symmetric twin.

    Returns
    -------
    ValidationScores

    Raises
    ------
    ParameterError
        ``pairs_list`` is empty, or one of its maps is bad (see :func:`validation_score`).
    """
    scores = [validation_score(A, source_labels, target_labels, p) for p in pairs_list]
    if not scores:
        raise ParameterError("give at least one ground-truth map")
    return ValidationScores(E_av=float(np.mean(scores)), E_max=float(np.max(scores)),
                            scores=tuple(scores))


def scaled_sharpness(A: np.ndarray) -> float:
    """Scaled sharpness ``min(N1, N2) ||A||_F^2`` (Table 1's ``E_S``).

    Parameters
    ----------
    A : (N1, N2) float64
        A probability matrix.

    Returns
    -------
    float
        1 for a patch-to-patch permutation map, ``1 / max(N1, N2)`` for the uniform map.
    """
    A = np.asarray(A, dtype=np.float64)
    return float(min(A.shape) * (A**2).sum())


def sharpness_ratio(A: np.ndarray) -> float:
    """Sharpness relative to the uniform map, ``N1 N2 ||A||_F^2``.

    Parameters
    ----------
    A : (N1, N2) float64
        A probability matrix.

    Returns
    -------
    float
        1 for the uniform map, ``N`` for an ``N x N`` permutation map.
    """
    A = np.asarray(A, dtype=np.float64)
    return float(A.size * (A**2).sum())
