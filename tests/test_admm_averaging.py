"""Window averages of the ADMM iterates as candidates of the certificate."""
from __future__ import annotations

import numpy as np
import pytest

from softmaps.errors import ParameterError
from softmaps.solvers.admm import Solver, solve_fast
from softmaps.solvers.admm.acceleration import WindowAverage

from test_fast_solver import check_feasible, procedural, rel


@pytest.fixture(scope="module")
def qp():
    return procedural((3, 4), (3, 3), beta=1e-3, seed=2)


@pytest.mark.parametrize("window", [1, 2, 5, 6])
def test_window_average_is_the_mean_of_the_last_window(window):
    rng = np.random.default_rng(0)
    pushes = [dict(a=rng.normal(size=(3, 4)), b=rng.normal(size=5)) for _ in range(23)]
    copies = [{k: v.copy() for k, v in p.items()} for p in pushes]
    avg = WindowAverage(window)
    ready = []
    for k, parts in enumerate(pushes):
        out = avg.push(parts)
        if out is None:
            continue
        ready.append(k)
        last = pushes[k - window + 1: k + 1]
        assert len(last) == window
        for name in ("a", "b"):
            assert np.allclose(out[name], np.mean([p[name] for p in last], axis=0),
                               rtol=1e-13, atol=1e-15)
    # two sums staggered by half a window: a fresh window after every half window
    half = max(1, window // 2)
    expect = sorted({k for k in range(len(pushes))
                     if (k + 1) % window == 0 or (k >= half and (k + 1 - half) % window == 0)})
    assert ready == expect
    assert all(np.array_equal(p[k], c[k]) for p, c in zip(pushes, copies) for k in p)


def test_window_average_off():
    avg = WindowAverage(0)
    assert all(avg.push(dict(a=np.ones(2))) is None for _ in range(10))


def test_average_window_is_validated(qp):
    for bad in (-1, 1.5, "3"):
        with pytest.raises(ParameterError, match="average_window"):
            Solver(qp, average_window=bad)


@pytest.mark.parametrize("lam", [pytest.param(None, marks=pytest.mark.slow), 0.05])
def test_averaged_candidates_keep_the_certificate_exact(qp, lam):
    # frequent averages (windows of 2 checks of 5 iterations) often give the best bounds;
    # whatever wins, the map attains the certified upper bound and the bounds agree with a
    # solve without averages
    res = solve_fast(qp, lam, average_window=2, check_every=5)
    check_feasible(qp, res, lam)
    plain = solve_fast(qp, lam, average_window=0, check_every=5)
    check_feasible(qp, plain, lam)
    assert res.info["lower"] <= plain.objective * (1 + 1e-12) + 1e-12
    assert plain.info["lower"] <= res.objective * (1 + 1e-12) + 1e-12
    assert rel(res.objective, plain.objective) <= 2e-4


def test_averages_are_deterministic(qp):
    with pytest.warns(RuntimeWarning, match="max_iter"):
        a = solve_fast(qp, 0.05, average_window=2, check_every=5, max_iter=300)
    with pytest.warns(RuntimeWarning, match="max_iter"):
        b = solve_fast(qp, 0.05, average_window=2, check_every=5, max_iter=300)
    assert np.array_equal(a.A, b.A) and a.objective == b.objective
