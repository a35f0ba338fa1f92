"""A built-in pair of shapes that needs no download.

A left-right symmetric articulated figure (torso, head with a nose, two arms, two legs with
feet) is written as a signed distance function, a smooth union of capsules, and meshed by
marching cubes (scikit-image). Two poses of the same figure make a near-isometric pair with a
genuine left-right ambiguity: the case soft maps are made for.
"""
from __future__ import annotations

import warnings

import numpy as np

from .mesh import Mesh, make_mesh
from .validate import check_choice, check_float

# Joint angles (degrees) of the two poses: arm abduction, elbow bend, leg abduction, knee bend.
POSES = {
    "a": dict(arm=25.0, elbow=10.0, leg=6.0, knee=0.0),
    "b": dict(arm=100.0, elbow=45.0, leg=18.0, knee=35.0),
}


def _capsule(p: np.ndarray, a: np.ndarray, b: np.ndarray, r: float) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1) - r


def _smooth_union(d1: np.ndarray, d2: np.ndarray, k: float) -> np.ndarray:
    h = np.clip(0.5 + 0.5 * (d2 - d1) / k, 0.0, 1.0)
    return d2 * (1 - h) + d1 * h - k * h * (1 - h)


def _limb(root: np.ndarray, side: float, abduct: float, bend: float, l1: float, l2: float,
          down: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint positions of a two-segment limb in the x-z plane (side = +1 right, -1 left)."""
    a = np.radians(abduct)
    base = -1.0 if down else 1.0
    d1 = np.array([side * np.sin(a), 0.0, base * np.cos(a)])
    b = np.radians(bend)
    # Elbows bend upward/inward in the frontal plane, knees bend forward.
    if down:
        d2 = np.array([d1[0] * np.cos(b), np.sin(b), d1[2] * np.cos(b)])
    else:
        rot = np.array([[np.cos(b), 0, -side * np.sin(b)], [0, 1, 0],
                        [side * np.sin(b), 0, np.cos(b)]])
        d2 = rot @ d1
    j1 = root + l1 * d1
    return root, j1, j1 + l2 * d2 / np.linalg.norm(d2)


def figure_sdf(points: np.ndarray, pose: str = "a") -> np.ndarray:
    """Signed distance (approximately) of the figure in ``pose``.

    Parameters
    ----------
    points : (k, 3) float
        Query points.
    pose : {"a", "b"}
        Pose of the figure (see :data:`POSES`).

    Returns
    -------
    (k,) float64
        Negative inside the figure, positive outside.
    """
    check_choice("pose", pose, tuple(POSES))
    q = POSES[pose]
    k = 0.06
    # Evaluating at (|x|, y, z) with the right-hand limbs only makes the field exactly
    # mirror-symmetric (smooth unions are not associative, so adding left and right limbs in
    # sequence would not be).
    points = np.column_stack([np.abs(points[:, 0]), points[:, 1], points[:, 2]])
    d = _capsule(points, np.array([0, 0, -0.25]), np.array([0, 0, 0.35]), 0.22)
    d = _smooth_union(d, _capsule(points, np.array([0, 0, 0.5]), np.array([0, 0, 0.7]), 0.08), k)
    d = _smooth_union(d, np.linalg.norm(points - np.array([0, 0, 0.78]), axis=1) - 0.17, k)
    d = _smooth_union(d, np.linalg.norm(points - np.array([0, 0.17, 0.78]), axis=1) - 0.05, 0.03)
    for side in (1.0,):
        s, e, h = _limb(np.array([side * 0.24, 0, 0.38]), side, q["arm"], q["elbow"],
                        0.38, 0.34, True)
        d = _smooth_union(d, _capsule(points, s, e, 0.075), k)
        d = _smooth_union(d, _capsule(points, e, h, 0.065), k)
        hip, kn, ft = _limb(np.array([side * 0.12, 0, -0.35]), side, q["leg"], -q["knee"],
                            0.45, 0.42, True)
        d = _smooth_union(d, _capsule(points, hip, kn, 0.095), k)
        d = _smooth_union(d, _capsule(points, kn, ft, 0.08), k)
        d = _smooth_union(d, _capsule(points, ft, ft + np.array([0, 0.14, 0]), 0.06), 0.04)
    return d


def example_shape(pose: str = "a", resolution: float = 0.04) -> Mesh:
    """The procedural figure in one pose, as a unit-area :class:`Mesh`.

    Parameters
    ----------
    pose : {"a", "b"}
        Arms low and legs straight ("a"), or arms raised and knees bent ("b").
    resolution : float
        Marching-cubes voxel size in the figure's units, in ``[0.005, 0.2]`` (0.04 gives
        about 3-4k vertices).

    Returns
    -------
    Mesh
        Closed, left-right mirror-symmetric in ``x`` (every vertex has a distinct twin).
    """
    from skimage.measure import marching_cubes

    resolution = check_float("resolution", resolution, low=0.005, high=0.2)
    half = np.array([1.5, 0.6, 1.8])
    # Even sample counts centred on 0 keep the grid, and so the mesh, mirror-symmetric in x,
    # with no vertex on the symmetry plane (every vertex has a distinct mirror twin).
    counts = 2 * np.ceil(half / resolution).astype(int)
    axes = [np.linspace(-h, h, c) for h, c in zip(half, counts)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    vol = figure_sdf(pts, pose).reshape(X.shape)
    spacing = tuple(float(a[1] - a[0]) for a in axes)
    V, F, _, _ = marching_cubes(vol, level=0.0, spacing=spacing, method="lewiner")
    V = V - half
    with warnings.catch_warnings():
        # Marching cubes leaves a few zero-area triangles; dropping them is expected here.
        warnings.simplefilter("ignore")
        return make_mesh(V, F, name=f"figure_{pose}")


def example_pair(resolution: float = 0.04) -> tuple[Mesh, Mesh]:
    """The built-in source/target pair: the figure in pose "a" and in pose "b".

    Parameters
    ----------
    resolution : float
        Marching-cubes voxel size (see :func:`example_shape`).

    Returns
    -------
    (Mesh, Mesh)
    """
    return example_shape("a", resolution), example_shape("b", resolution)
