"""Point maps read off a soft map (SoftMap.point_map)."""
from __future__ import annotations

import numpy as np
import pytest

import softmaps
from softmaps.errors import MapFileError, ParameterError
from softmaps.patches import GeodesicSolver


@pytest.fixture(scope="module")
def self_map():
    shape = softmaps.example_shape()
    S = softmaps.preprocess(shape, 16)
    return softmaps.soft_map(S, S), S


def test_argmax_sends_each_patch_to_its_most_probable_centre(self_map):
    m, S = self_map
    f = m.point_map()
    assert f.shape == (m.source_n_vertices,) and f.dtype.kind == "i"
    best = np.argmax(m.A, axis=1)
    for i in range(m.shape[0]):
        assert np.all(f[S.patches.labels == i] == S.patches.centers[best[i]])
    b = m.point_map("backward")
    assert b.shape == (m.target_n_vertices,) and 0 <= b.min() and b.max() < m.source_n_vertices


def test_frechet_mean_of_a_self_map_stays_near_home(self_map):
    # on a self-map the Frechet point of a vertex lies within about a patch of the vertex
    # itself, or of its mirror image (the example figure is left-right symmetric)
    m, S = self_map
    f = m.point_map(method="frechet", mesh=S.mesh)
    solver = GeodesicSolver(S.mesh)
    radius = np.sqrt(1.0 / m.shape[0])      # unit-area surface, N patches
    sample = np.arange(0, S.mesh.n_vertices, 97)
    from scipy.spatial import cKDTree

    V = S.mesh.V
    _, mirror = cKDTree(V).query(V * [-1.0, 1.0, 1.0])
    errs = [min(solver.distance(int(v))[f[v]], solver.distance(int(mirror[v]))[f[v]])
            for v in sample]
    assert np.median(errs) < radius


def test_bad_requests_are_refused(self_map, pair):
    m, S = self_map
    with pytest.raises(ParameterError, match="direction"):
        m.point_map("sideways")
    with pytest.raises(ParameterError, match="method"):
        m.point_map(method="median")
    with pytest.raises(ParameterError, match="needs the mesh"):
        m.point_map(method="frechet")
    V, F = S.mesh.V[:-1], S.mesh.F[np.all(S.mesh.F < len(S.mesh.V) - 1, axis=1)]
    with pytest.raises((MapFileError, softmaps.MeshError)):
        m.point_map(method="frechet", mesh=(V, F))
