import numpy as np
import pytest

from softmaps import ParameterError
from softmaps.analysis import (collection_bases, low_rank, low_rank_errors, map_bases,
                               normalise_rows, project, projection_errors, to_probability,
                               untangle)


@pytest.fixture
def A():
    rng = np.random.default_rng(0)
    M = rng.random((14, 11)) ** 3
    return M / M.sum()


def test_basis_orthonormal_with_uniform(A):
    b = map_bases(A)
    for basis, N in ((b.source, 14), (b.target, 11)):
        V = basis.vectors
        np.testing.assert_allclose(V.T @ V, np.eye(V.shape[1]), atol=1e-12)
        np.testing.assert_allclose(V[:, 0], 1 / np.sqrt(N))
        assert (np.diff(basis.singular_values) <= 1e-15).all()


def test_full_basis_reproduces_and_errors_decrease(A):
    b = map_bases(A)
    np.testing.assert_allclose(project(A, b.source.vectors, b.target.vectors), A, atol=1e-14)
    ks, errs = low_rank_errors(A)
    assert (np.diff(errs) <= 1e-12).all()
    assert errs[-1] < 1e-12 and errs[0] > 0.1
    # k = 1 keeps only the uniform part: the uniform map with A's total mass.
    np.testing.assert_allclose(low_rank(A, 1), np.full(A.shape, A.sum() / A.size), atol=1e-15)
    some = low_rank_errors(A, ks=[3, 5])
    assert some.ks.tolist() == [3, 5]
    assert some.errors[0] == pytest.approx(np.linalg.norm(A - low_rank(A, 3)) / np.linalg.norm(A))
    np.testing.assert_allclose(some.errors, errs[[2, 4]])


def test_k_larger_than_rank_is_an_error():
    A = np.outer([1.0, 2.0, 3.0], [1.0, 1.0, 2.0, 0.5])
    b = map_bases(A / A.sum())
    with pytest.raises(ParameterError, match="exceeds"):
        b.source.first(b.source.size + 1)
    with pytest.raises(ParameterError, match="exceeds"):
        low_rank_errors(A, ks=[50])
    with pytest.raises(ParameterError, match="integer"):
        low_rank(A, 1.5)
    with pytest.raises(ParameterError, match="k must be"):
        untangle(b.source, 0)


def test_normalise_and_clip():
    A = np.array([[1.0, 3.0], [0.0, 0.0]])
    np.testing.assert_allclose(normalise_rows(A), [[0.25, 0.75], [0.5, 0.5]])
    np.testing.assert_allclose(to_probability(np.array([[-1.0, 1.0], [3.0, 0.0]])),
                               [[0.0, 0.25], [0.75, 0.0]])
    with pytest.raises(ParameterError, match="no positive mass"):
        to_probability(-A)


def test_untangled_basis_spans_the_same_space(A):
    b = map_bases(A).source
    U = untangle(b, 6)
    V = b.first(6)
    np.testing.assert_allclose(U.T @ U, np.eye(6), atol=1e-10)
    np.testing.assert_allclose(V @ (V.T @ U), U, atol=1e-10)
    # More localised: larger sum of fourth powers (the varimax criterion).
    assert (U**4).sum() >= (V**4).sum() - 1e-12


def test_collection_bases_and_errors():
    rng = np.random.default_rng(1)
    sizes = {"a": 8, "b": 9, "c": 7}
    maps = {}
    for s in sizes:
        for t in sizes:
            M = rng.random((sizes[s], sizes[t]))
            maps[(s, t)] = M / M.sum()
    bases = collection_bases(maps)
    assert set(bases) == set(sizes)
    # Each basis spans the columns of the shape's outgoing non-self maps.
    Va = bases["a"].vectors
    for t in ("b", "c"):
        np.testing.assert_allclose(Va @ (Va.T @ maps[("a", t)]), maps[("a", t)], atol=1e-12)
    res = projection_errors({k: v for k, v in maps.items() if k[0] != k[1]}, bases)
    names, E = res
    assert res.names == names == ["a", "b", "c"] and res.errors is E
    assert np.isnan(np.diag(E)).all()  # no self maps given
    off = ~np.eye(3, dtype=bool)
    assert np.nanmax(E[off]) < 1e-10
    _, E3 = projection_errors(maps, bases, k=2)
    assert (E3[off] > 0.01).all()
    # k = 2 keeps the uniform vector and the leading direction of each shape.
    two = collection_bases(maps, k=2)
    assert all(b.size == 2 and len(b.singular_values) == 1 for b in two.values())
    np.testing.assert_allclose(two["a"].vectors, Va[:, :2])
    with pytest.raises(ParameterError, match="at least two"):
        collection_bases({("a", "a"): maps[("a", "a")]})
