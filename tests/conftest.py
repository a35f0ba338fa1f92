import os
from pathlib import Path

import numpy as np
import pytest

import softmaps

REPO = Path(__file__).resolve().parents[1]


def data_dir() -> Path | None:
    """The FAUST/TOSCA development data: $SOFTMAPS_DATA, else the data folder beside the checkout."""
    env = os.environ.get("SOFTMAPS_DATA")
    path = Path(env) if env else REPO.parent / "shared" / "data"
    return path if (path / "faust_r5k" / "meshes").is_dir() else None


@pytest.fixture(scope="session")
def shared_data() -> Path:
    path = data_dir()
    if path is None:
        pytest.skip("the FAUST/TOSCA development data ($SOFTMAPS_DATA) is not available")
    return path


@pytest.fixture(scope="session")
def pair():
    return softmaps.example_pair()


@pytest.fixture(scope="session")
def shapes10(pair):
    return tuple(softmaps.preprocess(m, 10) for m in pair)


@pytest.fixture(scope="session")
def program10(shapes10):
    return softmaps.build_program(*shapes10, beta=0.0)


def icosphere(subdivisions: int = 3):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(s.vertices), np.asarray(s.faces)


from scipy.spatial import cKDTree  # noqa: E402

from softmaps.patches import GeodesicSolver, patches_from_samples  # noqa: E402


def mirror_map(V):
    d, idx = cKDTree(V).query(V * [-1.0, 1.0, 1.0])
    assert d.max() < 1e-6
    assert (idx[idx] == np.arange(len(V))).all()
    return idx


def symmetric_patches(mesh, n_pairs):
    sigma = mirror_map(mesh.V)
    solver = GeodesicSolver(mesh)
    centers, rows = [], []
    nearest = solver.distance(int(np.argmax(mesh.V[:, 2])))
    for _ in range(n_pairs):
        cand = np.where(mesh.V[:, 0] > 0, nearest, -1.0)
        c = int(np.argmax(cand))
        d = solver.distance(c)
        centers += [c, int(sigma[c])]
        rows += [d, d[sigma]]  # distance from the mirror centre, exactly mirrored
        nearest = np.minimum(nearest, np.minimum(d, d[sigma]))
    centers = np.array(centers)
    perm = np.arange(len(centers)) ^ 1  # patch 2k <-> 2k + 1
    return patches_from_samples(mesh, centers, np.array(rows)), perm, sigma
