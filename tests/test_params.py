"""Parameter checks (softmaps.validate) and the map parameters (softmaps.params.MapParams)."""
import dataclasses

import numpy as np
import pytest

from softmaps import ParameterError
from softmaps.params import DEFAULT_PATCHES, PAPER_RECIPE, MapParams, resolve_params
from softmaps.validate import (check_bool, check_choice, check_float, check_int,
                               check_positive, check_seed, check_threads, check_time_limit)


def test_check_int():
    assert check_int("n", 3, 2) == 3
    assert type(check_int("n", np.int32(3), 2)) is int
    assert check_int("n", 5, 2, 5) == 5
    for bad in (True, 3.0, "3", None, 1, 6):
        with pytest.raises(ParameterError, match="^n must be an integer"):
            check_int("n", bad, 2, 5)


def test_check_float_bounds():
    assert check_float("x", 1) == 1.0 and type(check_float("x", np.float32(0.5))) is float
    assert check_float("x", 0.0, low=0.0) == 0.0
    with pytest.raises(ParameterError, match=r"x must be > 0"):
        check_float("x", 0.0, low=0.0, low_open=True)
    with pytest.raises(ParameterError, match=r"x must be in \(0, 1\]"):
        check_float("x", 1.5, low=0.0, high=1.0, low_open=True)
    with pytest.raises(ParameterError, match=r"x must be < 1"):
        check_float("x", 1.0, high=1.0, high_open=True)
    for bad in (True, "1", None, [1.0], float("nan"), float("inf")):
        with pytest.raises(ParameterError, match="^x must be"):
            check_float("x", bad)
    assert check_positive("y", 2) == 2.0
    with pytest.raises(ParameterError, match="y must be > 0"):
        check_positive("y", 0)


def test_other_checks():
    assert check_choice("solver", "fast", ("fast", "highs")) == "fast"
    with pytest.raises(ParameterError, match="unknown solver 'x'; choose from 'fast'"):
        check_choice("solver", "x", ("fast",))
    with pytest.raises(ParameterError, match="unknown solver"):
        check_choice("solver", ["fast"], {"fast"})  # unhashable
    assert check_time_limit(1) == 1.0
    for bad in (0, -1, float("inf"), "10"):
        with pytest.raises(ParameterError, match="time_limit"):
            check_time_limit(bad)
    assert check_seed(np.int64(7)) == 7
    with pytest.raises(ParameterError, match="seed"):
        check_seed(-1)
    assert check_bool("b", np.bool_(True)) is True
    with pytest.raises(ParameterError, match="b must be True or False"):
        check_bool("b", 1)
    assert check_threads(None) is None and check_threads(2) == 2
    with pytest.raises(ParameterError, match="n_threads"):
        check_threads(0)


def test_defaults_and_modes():
    p = MapParams()
    assert p.solver == "fast" and p.lambda_scale == 0.2 and p.n_threads == 1
    assert p.mode == "scaled" and p.resolved_patches() == DEFAULT_PATCHES["fast"] == 80
    assert MapParams(solver="highs").resolved_patches() == 30
    assert MapParams(n_patches=12, solver="highs").resolved_patches() == 12
    assert MapParams(lam=3).mode == "fixed" and MapParams(lam=3).lam == 3.0
    assert MapParams(lambda_scale=1).mode == "auto"
    assert set(p.as_dict()) == {f.name for f in dataclasses.fields(MapParams)}


def test_canonical_types_and_immutability():
    p = MapParams(n_patches=np.int64(12), seed=np.int32(3), beta=0, keep_largest=np.bool_(True))
    assert type(p.n_patches) is int and type(p.seed) is int and type(p.beta) is float
    assert p.keep_largest is True
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.beta = 1.0
    assert p == MapParams(n_patches=12, seed=3, beta=0.0, keep_largest=True)
    assert hash(p) == hash(MapParams(n_patches=12, seed=3, beta=0.0, keep_largest=True))


@pytest.mark.parametrize("kw, name", [
    (dict(n_patches=1), "n_patches"), (dict(n_patches=2.0), "n_patches"),
    (dict(lam=-1.0), "lambda"), (dict(lam=float("nan")), "lambda"),
    (dict(lambda_scale=0), "lambda_scale"), (dict(lambda_scale=1.5), "lambda_scale"),
    (dict(lambda_scale="x"), "lambda_scale"), (dict(beta=-1e-3), "beta"),
    (dict(beta=1.5), "beta"), (dict(beta=1e308), "beta"), (dict(lam=float("inf")), "lambda"),
    (dict(solver="cplex"), "solver"), (dict(seed=-1), "seed"), (dict(seed=1.0), "seed"),
    (dict(garbage_factor=0.5), "garbage_factor"), (dict(n_eigs=2), "n_eigs"),
    (dict(descriptor="sift"), "descriptor"), (dict(n_descriptor=1), "n_descriptor"),
    (dict(n_descriptor=1001), "n_descriptor"), (dict(n_descriptor=10**20), "n_descriptor"),
    (dict(phi_mode="max"), "phi_mode"), (dict(keep_largest="yes"), "keep_largest"),
    (dict(time_limit=0), "time_limit"), (dict(n_threads=0), "n_threads"),
    (dict(n_threads=True), "n_threads"),
])
def test_bad_values_name_the_parameter(kw, name):
    with pytest.raises(ParameterError, match=name) as info:
        MapParams(**kw)
    assert "\n" not in str(info.value)


def test_beta_bound():
    from softmaps.params import MAX_BETA

    assert MapParams(beta=MAX_BETA).beta == MAX_BETA == 1.0 and MapParams(beta=0).beta == 0.0
    with pytest.raises(ParameterError, match=r"^beta must be in \[0, 1\], got 1\.5$"):
        MapParams(beta=1.5)


def test_replace_revalidates():
    p = MapParams(n_patches=20)
    q = p.replace(beta=0.0)
    assert q.beta == 0.0 and q.n_patches == 20 and p.beta == 1e-3
    with pytest.raises(ParameterError, match="beta"):
        p.replace(beta=-1.0)


def test_paper_recipe():
    p = MapParams.paper(n_patches=20)
    assert p.mode == "auto" and p.n_patches == 20
    assert {k: getattr(p, k) for k in PAPER_RECIPE} == PAPER_RECIPE
    assert MapParams.paper(phi_mode="mean", lambda_scale=None).phi_mode == "mean"
    with pytest.raises(ParameterError, match="phi_mode"):
        MapParams.paper(phi_mode="energy")
    with pytest.raises(ParameterError, match="lambda_scale"):
        MapParams.paper(lambda_scale=0.5)
    with pytest.raises(ParameterError, match="lam"):
        MapParams.paper(lam=2.0)


def test_cache_key():
    key = MapParams(n_patches=20).cache_key()
    assert key == dict(n_patches=20, n_eigs=100, descriptor="wks", seed=0, keep_largest=False,
                       lam=None, lambda_scale=0.2, beta=1e-3, garbage_factor=10.0,
                       phi_mode="mean", solver="fast")
    # The default resolves the patch count; lambda_scale does not count for a fixed lambda.
    assert MapParams().cache_key()["n_patches"] == 80
    fixed = MapParams(lam=2.0, lambda_scale=0.5).cache_key()
    assert fixed["lam"] == 2.0 and fixed["lambda_scale"] is None
    # Time limit and threads do not change the optimum; the descriptor size does.
    assert MapParams(time_limit=5, n_threads=None).cache_key() == MapParams().cache_key()
    assert MapParams(n_descriptor=50).cache_key()["n_descriptor"] == 50


@pytest.mark.parametrize("func", ["softmaps.pipeline.soft_map",
                                  "softmaps.collection.compute_collection"])
def test_keyword_defaults_are_those_of_map_params(func):
    import importlib
    import inspect

    module, name = func.rsplit(".", 1)
    sig = inspect.signature(getattr(importlib.import_module(module), name))
    default = MapParams()
    fields = [f.name for f in dataclasses.fields(MapParams) if f.name in sig.parameters]
    assert len(fields) >= 13  # every map parameter (n_threads: soft_map only)
    assert {k: sig.parameters[k].default for k in fields} == \
        {k: getattr(default, k) for k in fields}


def test_resolve_params():
    p = MapParams(beta=0.0)
    assert resolve_params(p, dict(beta=1e-3, n_eigs=100)) is p  # keywords at the defaults
    assert resolve_params(None, dict(beta=0.0)) == p
    with pytest.raises(ParameterError, match=r"not both \(n_eigs, seed\)"):
        resolve_params(p, dict(n_eigs=50, seed=1, beta=1e-3))
    with pytest.raises(ParameterError, match="params must be a MapParams, got dict"):
        resolve_params(dict(beta=0.0), {})
