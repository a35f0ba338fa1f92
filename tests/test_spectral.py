import numpy as np
import pytest

from softmaps import make_mesh
from softmaps.spectral import spectrum
from conftest import icosphere


def test_unit_sphere_spectrum_matches_l_l_plus_1():
    m = make_mesh(*icosphere(4))
    spec = spectrum(m.V, m.F, 40)
    # Unit area: a sphere of radius r = 1/sqrt(4 pi) has eigenvalues l (l + 1) / r^2.
    scaled = spec.evals * m.area / (4 * np.pi)
    k = 0
    for l in range(6):
        block = scaled[k:k + 2 * l + 1]
        assert block == pytest.approx(l * (l + 1), abs=0.02 * max(1, l * (l + 1)))
        k += 2 * l + 1
    # The next eigenvalue starts the l = 6 block, clearly above l = 5.
    assert scaled[k - 1] < 35 and scaled[k] > 38


def test_eigenvectors_are_mass_orthonormal_and_deterministic():
    m = make_mesh(*icosphere(3))
    a = spectrum(m.V, m.F, 20)
    b = spectrum(m.V, m.F, 20)
    G = a.evecs.T @ (a.mass[:, None] * a.evecs)
    np.testing.assert_allclose(G, np.eye(20), atol=1e-8)
    np.testing.assert_array_equal(a.evecs, b.evecs)


def test_n_eigs_checked_and_deprecated_k():
    from softmaps import ParameterError

    m = make_mesh(*icosphere(2))
    with pytest.warns(DeprecationWarning, match=r"spectrum\(k=\.\.\.\)"):
        old = spectrum(m.V, m.F, k=8)
    np.testing.assert_array_equal(old.evals, spectrum(m.V, m.F, n_eigs=8).evals)
    assert old.evecs.shape == (m.n_vertices, 8)
    for bad in (0, 2.0, True, m.n_vertices - 1):
        with pytest.raises(ParameterError, match="n_eigs"):
            spectrum(m.V, m.F, bad)
