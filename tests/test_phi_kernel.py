"""The compiled sweep of Phi against the NumPy path and a brute-force sum."""
from __future__ import annotations

import numpy as np
import pytest

from softmaps.descriptors import patch_distance_matrix

numba = pytest.importorskip("numba")


def brute_force(d1, l1, d2, l2):
    N1, N2 = l1.max() + 1, l2.max() + 1
    out = np.zeros((N1, N2))
    for i in range(N1):
        for j in range(N2):
            a, b = d1[l1 == i], d2[l2 == j]
            out[i, j] = np.abs(a[:, None, :] - b[None, :, :]).sum() / (len(a) * len(b))
    return out


@pytest.mark.parametrize("ties", [False, True])
def test_compiled_phi_matches_numpy_and_brute_force(monkeypatch, ties):
    from softmaps import _numba_phi

    rng = np.random.default_rng(3)
    d1, d2 = rng.random((60, 4)), rng.random((50, 4))
    if ties:   # repeated values across and within the two shapes
        d1, d2 = np.round(d1 * 4) / 4, np.round(d2 * 4) / 4
    l1 = np.concatenate([np.arange(7), rng.integers(0, 7, 53)])
    l2 = np.concatenate([np.arange(5), rng.integers(0, 5, 45)])
    ref = brute_force(d1, l1, d2, l2)
    fast = _numba_phi.patch_l1_distances(d1, l1, d2, l2, 7, 5)
    monkeypatch.setenv("SOFTMAPS_NO_NUMBA", "1")
    plain = patch_distance_matrix(d1, l1, d2, l2)
    np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(plain, ref, rtol=1e-12, atol=1e-14)
