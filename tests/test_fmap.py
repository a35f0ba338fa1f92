"""Functional maps from soft maps, ZoomOut, and the intrinsic self-symmetry (softmaps.fmap)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist

import softmaps
from softmaps.errors import ParameterError
from softmaps.fmap import (fmap_from_soft_map, nearest_rows, patch_integrals, self_symmetry,
                           symmetry_signs, zoomout)


@pytest.fixture(scope="module")
def figure():
    return softmaps.preprocess(softmaps.example_shape("a", 0.08), 30, n_eigs=30)


def test_nearest_rows_is_the_exhaustive_nearest_neighbour():
    rng = np.random.default_rng(3)
    ref, query = rng.normal(size=(300, 7)), rng.normal(size=(250, 7))
    want = cdist(query, ref).argmin(axis=1)
    np.testing.assert_array_equal(nearest_rows(query, ref, chunk=64), want)
    np.testing.assert_array_equal(nearest_rows(ref[::3], ref), np.arange(0, 300, 3))


def test_patch_integrals_sum_to_the_integrals_over_the_surface(figure):
    sp = figure.spectrum
    I = patch_integrals(sp, figure.patches, 5)
    np.testing.assert_allclose(I.sum(axis=0), sp.mass @ sp.evecs[:, :5], atol=1e-12)
    # the constant eigenfunction integrates to area / sqrt(area) over the whole surface
    assert abs(I[:, 0].sum()) == pytest.approx(np.sqrt(sp.mass.sum()), rel=1e-6)


def test_identity_soft_map_gives_a_near_identity_functional_map(figure):
    a = figure.patches.areas
    C = fmap_from_soft_map(np.diag(a / a.sum()), (figure.spectrum, figure.patches),
                           (figure.spectrum, figure.patches), k=6)
    # patch means keep the smooth eigenfunctions: C is the Gram matrix of their projections
    # onto patch-wise constants, close to the identity at low frequency
    assert np.abs(C - np.eye(6)).max() < 0.1
    # the product of the patch areas sends every function to its mean: only the (nearly)
    # constant first eigenfunction survives
    U = np.outer(a, a) / a.sum() ** 2
    Cu = fmap_from_soft_map(U, (figure.spectrum, figure.patches),
                            (figure.spectrum, figure.patches), k=6)
    assert abs(abs(Cu[0, 0]) - 1.0) < 1e-3 and np.abs(Cu[1:, :]).max() < 1e-3


def test_zoomout_of_the_identity_is_the_identity(figure):
    z = zoomout(np.eye(10), figure.spectrum, figure.spectrum, k_end=30, step=5, samples=500)
    n = figure.mesh.n_vertices
    np.testing.assert_array_equal(z.backward, np.arange(n))
    np.testing.assert_allclose(z.C, np.eye(30), atol=1e-8)


@pytest.mark.parametrize("C, message", [(np.eye(3)[:2], "square"), (np.eye(40), "at most"),
                                        (np.full((4, 4), np.nan), "non-finite")])
def test_zoomout_refuses_bad_functional_maps(figure, C, message):
    with pytest.raises(ParameterError, match=message):
        zoomout(C, figure.spectrum, figure.spectrum)


def test_self_symmetry_of_the_figure_is_its_mirror(figure):
    """The figure is built left-right symmetric, so its intrinsic symmetry is the reflection
    x -> -x: checked against the embedding, which the spectral construction never sees."""
    s = symmetry_signs(figure.spectrum, figure.descriptor)
    assert s[0] == 1.0 and (s < 0).sum() >= 3 and (s > 0).sum() >= 3
    V = figure.mesh.V
    sigma = self_symmetry(figure.spectrum, figure.descriptor)
    mirrored = V * [-1.0, 1.0, 1.0]
    err = np.linalg.norm(V[sigma] - mirrored, axis=1)
    moved = np.linalg.norm(V[sigma] - V, axis=1)
    limbs = np.abs(V[:, 0]) > 0.1
    # limb vertices land near their mirror images, far from where they started
    assert np.median(err[limbs]) < 0.25 * np.median(moved[limbs])
