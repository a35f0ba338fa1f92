import os
from pathlib import Path

import numpy as np
import pytest

import softmaps

REPO = Path(__file__).resolve().parents[1]


def data_dir() -> Path | None:
    """The shared development data: $SOFTMAPS_DATA, else ../shared/data beside the checkout."""
    env = os.environ.get("SOFTMAPS_DATA")
    path = Path(env) if env else REPO.parent / "shared" / "data"
    return path if (path / "faust_r5k" / "meshes").is_dir() else None


@pytest.fixture(scope="session")
def shared_data() -> Path:
    path = data_dir()
    if path is None:
        pytest.skip("shared data (../shared/data or $SOFTMAPS_DATA) is not available")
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
