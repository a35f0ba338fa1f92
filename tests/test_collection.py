"""Collections: inputs, keys, the store (fast), and runs on Dask (slow).

The Dask runs are small on purpose (three procedural shapes plus a broken one, 8 patches, 30
eigenpairs): a remote scheduler, kill-and-resume, staleness, refusals and the report. Every
cluster process started here is killed in a ``finally``. The store's defences (damaged files,
parameters under the lock, links) are tested on a tiny collection run serially (three shapes
of about 400 vertices, 6 patches, the HiGHS solver: a map in a few hundredths of a second).
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import softmaps
from softmaps.cli.example import write_off
from softmaps.cli.main import main
from softmaps.collection import (CollectionResult, Store, compute_collection, load_bases,
                                 load_collection_maps, read_pairs)
from softmaps.collection.cluster import total_threads
from softmaps.collection.files import file_signature
from softmaps.collection.inputs import read_inputs
from softmaps.collection.keys import cache_params, digest, pair_key, shape_key
from softmaps.collection.records import (clear_failure, failures, read_index, record_failure,
                                         update_index)
from softmaps.collection.outputs import save_bases
from softmaps.collection.shapes import compact_shape
from softmaps.errors import ParameterError, SchedulerError, StoreError
from softmaps.params import MapParams
from softmaps.softmap import SoftMap

N = 8
EIGS = 30
GOOD = ("figure_a", "figure_b", "figure_c")
PAIRS = [(s, t) for s in GOOD for t in GOOD if s != t]
ENV = dict(os.environ, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")


def _two_tetrahedra(path: Path) -> None:
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    write_off(path, np.vstack([V, V + 5.0]), np.vstack([F, F + 4]))


@pytest.fixture(scope="module")
def shape_files(tmp_path_factory) -> list[Path]:
    """figure_a, figure_b, figure_c (a bent copy of a: same vertices) and broken.off."""
    d = tmp_path_factory.mktemp("shapes")
    a, b = softmaps.example_shape("a"), softmaps.example_shape("b")
    write_off(d / "figure_a.off", a.V, a.F)
    write_off(d / "figure_b.off", b.V, b.F)
    V = a.V.copy()
    V[:, 0] += 0.05 * np.sin(3 * V[:, 2])
    V[:, 1] += 0.03 * V[:, 2] ** 2
    write_off(d / "figure_c.off", V, a.F)
    _two_tetrahedra(d / "broken.off")  # two components: fails validation
    gt = d / "gt"
    gt.mkdir()
    ids = "\n".join(str(i) for i in range(1, a.n_vertices + 1)) + "\n"
    (gt / "figure_a.vts").write_text(ids)
    (gt / "figure_c.vts").write_text(ids)
    return [d / f"{n}.off" for n in GOOD + ("broken",)]


#: The tiny collection: its parameters and the names of its shapes.
TINY = dict(n_patches=6, n_eigs=20, solver="highs")
TINY_NAMES = ("ta", "tb", "tc")
TINY_PAIRS = [(s, t) for s in TINY_NAMES for t in TINY_NAMES if s != t]


def write_tiny_shapes(folder: Path) -> list[Path]:
    """Three small closed shapes: the example figure in both poses, and a bent copy of the first.

    Parameters
    ----------
    folder : Path

    Returns
    -------
    list of Path
        ``ta.off``, ``tb.off``, ``tc.off``.
    """
    a, b = softmaps.example_shape("a", 0.1), softmaps.example_shape("b", 0.1)
    V = a.V.copy()
    V[:, 0] += 0.05 * V[:, 2] ** 2
    for name, (V_, F) in zip(TINY_NAMES, ((a.V, a.F), (b.V, b.F), (V, a.F))):
        write_off(folder / f"{name}.off", V_, F)
    return [folder / f"{n}.off" for n in TINY_NAMES]


def check_store(store, maps: dict | None = None) -> None:
    """Every tiny pair has one usable map file (equal to ``maps``), indexed as it is."""
    st = Store(store)
    files = _files(store)
    assert sorted(files) == sorted(TINY_PAIRS)
    assert not [p for p in (Path(store) / "maps").rglob(".*")]  # no temporary left
    index = read_index(st)
    assert sorted(index) == sorted(TINY_PAIRS)
    for (s, t), path in files.items():
        sm = st.read_map(s, t).value
        assert sm is not None, st.read_map(s, t).problem
        info = sm.metadata["collection"]
        entry = index[(s, t)]
        assert entry["key"] == info["key"] and entry["checksum"] == info["checksum"]
        assert entry["stat"] == file_signature(path)
        if maps is not None:
            np.testing.assert_allclose(sm.A, maps[(s, t)], rtol=0, atol=1e-12)


def _args(files, store, *extra) -> list[str]:
    return (["collection", *map(str, files), "--store", str(store), "-n", str(N),
             "--eigs", str(EIGS), "-q", *extra])


@pytest.fixture(scope="module")
def reference(shape_files, tmp_path_factory):
    """An uninterrupted run on the embedded local cluster (the broken shape included)."""
    pytest.importorskip("distributed")
    store = tmp_path_factory.mktemp("ref") / "store"
    res = compute_collection(shape_files, store, N, n_eigs=EIGS, n_workers=2)
    return store, res


def _maps(store) -> dict:
    return {k: sm.A for k, sm in load_collection_maps(store)[0].items()}


def _files(store) -> dict:
    d = Path(store) / "maps"
    return {(p.parent.name, p.stem): p for p in d.glob("*/*.npz") if not p.name.startswith(".")}


def _one_line_error(capsys, argv) -> str:
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    return err[0]


# -- keys (fast) ------------------------------------------------------------------------------
# Digests of the keys in the current store format: existing stores stay valid
# only while these do not change.
DEFAULT_PARAMS_DIGEST = "a26fc55cad494dce80d190cc600569a202be577587666058dba1142c037af84c"
DEFAULT_SHAPE_KEY = "df7d029746886eae8f66bbe590c81c98c7cfb82e931866e8e48b7358432e61f3"
DEFAULT_PAIR_KEY = "e73bf65860ae60c02c1cdc61df6f9c9ae8ce3cec275a21ad50d1af03edcf7c51"
FIXED_PARAMS_DIGEST = "e9a30779e9c405f550cf8558e74ee641b18b7960407d7a697646e1e56bc54472"
FIXED_PAIR_KEY = "19ffc990bd7b1938266558f8c24668310e5d8e4db045470621f6cbc2c7eec705"


def test_cache_keys_of_the_default_parameters_are_stable():
    params = MapParams()
    pre, prog = cache_params(params.replace(n_patches=params.resolved_patches()))
    assert pre == dict(n_patches=80, n_eigs=100, descriptor="wks", seed=0, keep_largest=False)
    assert prog == dict(lam=None, lambda_scale=0.2, beta=0.001, garbage_factor=10.0,
                        phi_mode="mean", solver="fast")
    assert digest(dict(pre, **prog)) == DEFAULT_PARAMS_DIGEST
    sk = shape_key("0" * 64, "x/a.off", pre)
    assert sk == DEFAULT_SHAPE_KEY
    assert pair_key(sk, shape_key("1" * 64, "b.OBJ", pre), prog) == DEFAULT_PAIR_KEY


def test_cache_keys_of_a_fixed_lambda_are_stable_and_ignore_the_time_limit():
    params = MapParams(n_patches=30, solver="highs", seed=3, lam=0.5, beta=0.0,
                       garbage_factor=4.0, n_eigs=50, descriptor="hks", keep_largest=True)
    pre, prog = cache_params(params)
    assert prog["lambda_scale"] is None and prog["lam"] == 0.5
    assert digest(dict(pre, **prog)) == FIXED_PARAMS_DIGEST
    sk = shape_key("0" * 64, "<mesh>", pre)
    assert pair_key(sk, sk, prog) == FIXED_PAIR_KEY
    assert cache_params(params.replace(time_limit=5.0)) == (pre, prog)
    assert cache_params(params.replace(seed=4))[0] != pre
    assert cache_params(params.replace(beta=1e-3))[1] != prog
    # The key depends on the input's suffix (it selects the reader), not on its folder.
    assert shape_key("0" * 64, "a/x.off", pre) == shape_key("0" * 64, "b/y.OFF", pre)
    assert shape_key("0" * 64, "a/x.off", pre) != shape_key("0" * 64, "a/x.obj", pre)


# -- inputs (fast) ----------------------------------------------------------------------------
def test_pairs_file_and_names(shape_files, tmp_path):
    names = list(GOOD)
    assert read_pairs("all", names) == PAIRS
    assert len(read_pairs("all", names, include_self=True)) == 9
    assert read_pairs([("figure_b", "figure_a")], names) == [("figure_b", "figure_a")]
    f = tmp_path / "pairs.txt"
    f.write_text("# two pairs\nfigure_a figure_b\nfigure_b.off, figure_c  # comment\n\n"
                 "figure_a figure_b\n")
    assert read_pairs(f, names) == [("figure_a", "figure_b"), ("figure_b", "figure_c")]
    f.write_text("figure_a nobody\n")
    with pytest.raises(ParameterError, match="unknown shape 'nobody'"):
        read_pairs(f, names)
    f.write_text("figure_a\n")
    with pytest.raises(ParameterError, match=r"pairs.txt:1: expected 'source target'"):
        read_pairs(f, names)
    f.write_text("# nothing\n")
    with pytest.raises(ParameterError, match="no pairs to compute"):
        read_pairs(f, names)
    with pytest.raises(ParameterError, match="cannot read the pairs file"):
        read_pairs(tmp_path / "absent.txt", names)
    with pytest.raises(ParameterError, match="two shapes are named"):
        compute_collection([shape_files[0], shape_files[0]], tmp_path / "s", N, dry_run=True)


def test_inputs_folders_meshes_and_unreadable_files(shape_files, tmp_path):
    folder = shape_files[0].parent
    inputs = read_inputs([folder])
    assert [i.name for i in inputs] == sorted(GOOD + ("broken",))
    assert all(i.error is None and len(i.sha256) == 64 for i in inputs)
    assert inputs[1].payload[1] == shape_files[0].read_bytes()  # figure_a, sorted after broken
    missing = read_inputs([tmp_path / "gone.off"])[0]
    assert missing.error.startswith("cannot read") and missing.sha256 is None
    mesh = softmaps.example_shape("a")
    m = read_inputs([mesh])[0]
    assert m.source == "<mesh>" and m.payload is mesh
    assert m.sha256 == read_inputs([dataclasses.replace(mesh)])[0].sha256
    (tmp_path / "empty").mkdir()
    with pytest.raises(ParameterError, match="no mesh files"):
        read_inputs([tmp_path / "empty"])
    with pytest.raises(ParameterError, match="a shape is a mesh file path or a Mesh"):
        read_inputs([42])
    with pytest.raises(ParameterError, match="no shapes given"):
        read_inputs([])
    with pytest.raises(StoreError, match="cannot be used in a store"):
        read_inputs([tmp_path / "bad name!.off"])


@pytest.mark.parametrize("extra, message", [
    (("--connect-timeout", "nan"), "--connect-timeout must be finite"),
    (("--connect-timeout", "-1"), "--connect-timeout must be > 0"),
    (("--time-limit", "0"), "--time-limit must be > 0"),
    (("--workers", "0"), "--workers must be an integer >= 1"),
    (("--solver", "nope"), "unknown solver 'nope'"),
])
def test_bad_parameters_are_one_line_before_any_work(shape_files, tmp_path, capsys, extra,
                                                     message):
    store = tmp_path / "store"
    err = _one_line_error(capsys, _args(shape_files, store, *extra))
    assert message in err
    assert not store.exists()


def test_result_is_frozen():
    res = CollectionResult(store=Path("s"), pairs=[("a", "b")], reused=[("a", "b")])
    assert res.complete and not res.dry_run
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.elapsed = 1.0


def test_cluster_size_falls_back_when_the_scheduler_does_not_answer():
    class Gone:
        def nthreads(self):
            raise OSError("connection closed")

    class Two:
        def nthreads(self):
            return {"w0": 1, "w1": 1}

    assert total_threads(Gone(), 5) == 5
    assert total_threads(Two(), 5) == 2


def test_importing_the_package_loads_no_dask_or_matplotlib():
    code = ("import sys, softmaps.collection; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('dask', 'distributed', 'matplotlib')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=ENV, check=True).stdout
    assert out.strip() == "[]"


# -- the store (fast) -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_shape():
    return compact_shape(softmaps.preprocess(softmaps.example_shape("a"), N, n_eigs=EIGS))


def test_cached_shape_round_trip_key_and_damage(small_shape, tmp_path):
    st = Store(tmp_path / "store")
    st.initialise({"x": 1})
    assert small_shape.spectrum.evecs.shape == (small_shape.mesh.n_vertices, 0)
    st.save_shape("a", small_shape, "k1", dict(input="a.off"))
    back = st.load_shape("a", "k1")
    np.testing.assert_array_equal(back.mesh.V, small_shape.mesh.V)
    np.testing.assert_array_equal(back.patches.labels, small_shape.patches.labels)
    np.testing.assert_array_equal(back.descriptor, small_shape.descriptor)
    assert back.patches.n_patches == N and back.mesh.name == small_shape.mesh.name
    assert st.shape_info("a")["input"] == "a.off" and st.shape_names() == ["a"]
    assert st.load_shape("a", "k2") is None  # another key: stale
    assert st.load_shape("b", "k1") is None  # absent
    (st.root / "shapes" / "a.npz").write_bytes(b"not a zip")
    assert st.load_shape("a", "k1") is None and st.shape_info("a") is None


def test_bases_round_trip_and_damage(tmp_path):
    from softmaps.analysis import Basis

    st = Store(tmp_path / "store")
    st.initialise({"x": 1})
    rng = np.random.default_rng(0)
    bases = {n: Basis(vectors=np.linalg.qr(rng.normal(size=(6, 3)))[0],
                      singular_values=np.array([2.0, 1.0])) for n in ("b", "a")}
    path = save_bases(st, bases, dict(pairs=["a/b", "b/a"]))
    back, meta = load_bases(path)
    assert sorted(back) == ["a", "b"] and meta["names"] == ["a", "b"]
    np.testing.assert_array_equal(back["b"].vectors, bases["b"].vectors)
    path.write_bytes(b"garbage")
    with pytest.raises(StoreError, match="not a readable .npz"):
        load_bases(path)


def test_store_refusals_are_store_errors(tmp_path):
    st = Store(tmp_path / "store")
    assert st.read_meta() is None and st.check_compatible({"n_patches": 8}) is None
    st.initialise({"n_patches": 8, "solver": "fast"})
    assert st.check_compatible({"n_patches": 8, "solver": "fast"})["params"]["n_patches"] == 8
    with pytest.raises(StoreError, match=r"other parameters \(n_patches 8 -> 10\)"):
        st.check_compatible({"n_patches": 10, "solver": "fast"})
    with pytest.raises(StoreError, match="solver 'fast' -> \\(unset\\)"):
        st.check_compatible({"n_patches": 8})
    assert st.check_compatible({"n_patches": 10}, recompute=True) is not None
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    for recompute in (False, True):
        with pytest.raises(StoreError, match="not a collection store"):
            Store(foreign).check_compatible({}, recompute=recompute)
    # A damaged store.json with no map to protect: recovered, then rewritten under the lock.
    st.meta_path.write_text("{broken")
    meta = st.check_compatible({"n_patches": 8})
    assert meta["recovered"] == "store.json is not valid JSON" and meta["params"] is None
    assert st.initialise({"n_patches": 8}) == ["store.json is not valid JSON; rewritten"]
    assert json.loads(st.meta_path.read_text())["params"] == {"n_patches": 8}
    assert st.initialise({"n_patches": 8}) == []  # current: not rewritten


def test_failure_records_and_index(tmp_path):
    st = Store(tmp_path / "store")
    st.initialise({"x": 1})
    record_failure(st, "a", dict(error="bad mesh"))
    record_failure(st, ("b", "c"), dict(error="stalled"))
    fails = failures(st)
    assert fails["shapes"]["a"]["error"] == "bad mesh"
    assert fails["maps"][("b", "c")]["error"] == "stalled"
    assert fails["maps"][("b", "c")]["source"] == "b" and fails["shapes"]["a"]["name"] == "a"
    clear_failure(st, "a")
    clear_failure(st, ("b", "c"))
    clear_failure(st, ("b", "c"))  # twice: nothing to remove
    assert failures(st) == {"shapes": {}, "maps": {}}
    (st.root / "maps" / "b").mkdir(parents=True)
    (st.root / "maps" / "b" / "c.npz").write_bytes(b"")
    update_index(st, {("b", "c"): dict(status="optimal"), ("x", "y"): dict(status="optimal")})
    assert read_index(st) == {("b", "c"): dict(status="optimal")}  # x/y has no file


def test_old_temporaries_are_cleaned(tmp_path):
    st = Store(tmp_path / "store")
    st.initialise({"x": 1})
    old, fresh = st.root / "maps" / ".a.npz.tmp1", st.root / "maps" / ".b.npz.tmp2"
    old.write_bytes(b"x")
    fresh.write_bytes(b"x")
    os.utime(old, (time.time() - 3600, time.time() - 3600))
    assert st.clean_temporaries() == 1
    assert not old.exists() and fresh.exists() and (st.root / ".lock").exists()


def test_claims_are_exclusive_and_die_with_their_process(tmp_path):
    st = Store(tmp_path / "store")
    st.initialise({"x": 1})
    fd = st.claim("a", "b")
    assert fd is not None and st.claim("a", "b") is None
    assert st.claim("b", "a") is not None
    Store.release(fd)
    fd = st.claim("a", "b")
    assert fd is not None
    Store.release(fd)
    code = ("import sys, time; from softmaps.collection import Store; "
            f"s = Store({str(st.root)!r}); assert s.claim('a', 'b') is not None; "
            "print('held', flush=True); time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, env=ENV)
    try:
        assert p.stdout.readline().strip() == b"held"
        assert st.claim("a", "b") is None
        p.kill()
        p.wait(10)
        fd = st.claim("a", "b")
        assert fd is not None
        Store.release(fd)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)


def test_unreachable_scheduler_is_one_line_before_any_work(shape_files, tmp_path, capsys):
    pytest.importorskip("distributed")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    store = tmp_path / "store"
    t = time.perf_counter()
    err = _one_line_error(capsys, _args(shape_files, store, "--scheduler",
                                        f"tcp://127.0.0.1:{port}", "--connect-timeout", "1"))
    assert time.perf_counter() - t < 20 and "cannot reach the Dask scheduler" in err
    assert not store.exists()
    with pytest.raises(SchedulerError):
        compute_collection(shape_files[:2], store, N, n_eigs=EIGS,
                           scheduler=f"tcp://127.0.0.1:{port}", connect_timeout=0.5)


# -- the local run, bad shape (slow) ----------------------------------------------------------
@pytest.mark.slow
def test_local_run_skips_and_records_the_bad_shape(reference):
    store, res = reference
    assert sorted(res.computed) == sorted(PAIRS) and not res.failed_pairs
    assert set(res.failed_shapes) == {"broken"}
    assert "connected components" in res.failed_shapes["broken"]
    assert len(res.skipped_pairs) == 6 and all("broken" in p for p in res.skipped_pairs)
    assert not res.complete  # the broken shape's pairs are missing
    assert res.shapes == list(GOOD) and res.timings["solve"] > 0
    rec = json.loads((store / "failures" / "shapes" / "broken.json").read_text())
    assert "connected components" in rec["error"] and rec["sha256"]
    assert sorted(_files(store)) == sorted(PAIRS)
    for (s, t), A in _maps(store).items():
        assert A.shape == (N, N) and abs(A.sum() - 1) < 1e-9 and (A >= 0).all()
    # Bases of the three good shapes, uniform vector first.
    bases, meta = load_bases(res.bases)
    assert sorted(bases) == list(GOOD) and meta["pairs"] == [f"{s}/{t}" for s, t in PAIRS]
    v = bases["figure_a"].vectors
    assert np.allclose(v.T @ v, np.eye(v.shape[1]), atol=1e-10)
    assert np.allclose(v[:, 0], 1 / np.sqrt(N))
    index = json.loads((store / "index.json").read_text())
    assert sorted(index["maps"]) == sorted(f"{s}/{t}" for s, t in PAIRS)
    assert "figure_a -> figure_b" not in res.summary() and "failed      shape broken" in \
        res.summary()


@pytest.mark.slow
def test_rerun_computes_nothing_and_starts_no_cluster(reference, shape_files):
    store, _ = reference
    before = {k: p.stat().st_mtime_ns for k, p in _files(store).items()}
    res = compute_collection(shape_files[:3], store, N, n_eigs=EIGS)
    assert res.cluster == "none needed" and not res.computed
    assert sorted(res.reused) == sorted(PAIRS) and res.complete
    assert {k: p.stat().st_mtime_ns for k, p in _files(store).items()} == before


# -- a real scheduler and two workers as separate processes (slow) ----------------------------
def _kill(procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 5
    for p in procs:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


@pytest.mark.slow
def test_remote_scheduler_matches_local_run(reference, shape_files, tmp_path):
    ref_store, _ = reference
    sched_file = tmp_path / "scheduler.json"
    procs = []
    try:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
             "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV))
        deadline = time.monotonic() + 30
        while not sched_file.exists() and time.monotonic() < deadline:
            assert procs[0].poll() is None, "scheduler exited"
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for i in range(2):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                 "--nworkers", "1", "--no-dashboard", "--name", f"w{i}"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV))
        store = tmp_path / "store"
        rc = main(_args(shape_files, store, "--scheduler", address, "--connect-timeout", "30"))
        assert rc == 1  # the broken shape's pairs are missing
        remote, local = _maps(store), _maps(ref_store)
        assert sorted(remote) == sorted(local) == sorted(PAIRS)
        for k in local:
            np.testing.assert_allclose(remote[k], local[k], rtol=0, atol=1e-12)
        assert (store / "failures" / "shapes" / "broken.json").is_file()
    finally:
        _kill(procs[1:])
        _kill(procs[:1])


# -- SIGKILL part way, then resume (slow) -----------------------------------------------------
@pytest.mark.slow
def test_killed_run_resumes_without_recomputing(reference, shape_files, tmp_path):
    ref_store, _ = reference
    store = tmp_path / "store"
    cmd = [sys.executable, "-m", "softmaps.cli.main",
           *_args(shape_files[:3], store, "--workers", "1")]
    log = tmp_path / "killed.log"
    with open(log, "wb") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=fh, env=ENV, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not _files(store) and time.monotonic() < deadline:
            assert proc.poll() is None, log.read_text()[-3000:]
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its local cluster, at once
        proc.wait(10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    done = _files(store)
    assert 1 <= len(done) < len(PAIRS), ("the run was not interrupted part way: "
                                         + log.read_text()[-3000:])
    stamp = {k: (p.stat().st_ino, p.stat().st_mtime_ns) for k, p in done.items()}
    for p in done.values():
        SoftMap.load(p)  # what was written before the kill is complete

    res = compute_collection(shape_files[:3], store, N, n_eigs=EIGS, n_workers=2)
    assert res.complete and not res.failed_pairs
    assert sorted(res.reused) == sorted(done)
    assert sorted(res.computed) == sorted(set(PAIRS) - set(done))
    files = _files(store)
    assert sorted(files) == sorted(PAIRS)  # each pair exactly once
    assert {k: (files[k].stat().st_ino, files[k].stat().st_mtime_ns) for k in done} == stamp
    got, ref = _maps(store), _maps(ref_store)
    for k in PAIRS:
        np.testing.assert_allclose(got[k], ref[k], rtol=0, atol=1e-12)
    index = json.loads((store / "index.json").read_text())
    assert sorted(index["maps"]) == sorted(f"{s}/{t}" for s, t in PAIRS)


# -- refusals and staleness of a computed store (slow: they use the reference run) ------------
@pytest.mark.slow
def test_other_parameters_are_refused(reference, shape_files, capsys):
    store, _ = reference
    meta = (store / "store.json").read_bytes()
    rc = main(["collection", *map(str, shape_files[:3]), "--store", str(store), "-n", "10",
               "--eigs", str(EIGS), "-q"])
    err = capsys.readouterr().err
    assert rc == 2 and "other parameters" in err and "n_patches 8 -> 10" in err
    assert "--recompute" in err and "another --store" in err
    with pytest.raises(StoreError, match="solver"):
        compute_collection(shape_files[:3], store, N, n_eigs=EIGS, solver="clarabel",
                           dry_run=True)
    assert (store / "store.json").read_bytes() == meta
    # With --recompute the dry run accepts it and plans every pair afresh.
    res = compute_collection(shape_files[:3], store, 10, n_eigs=EIGS, recompute=True,
                             dry_run=True)
    assert sorted(res.pending) == sorted(PAIRS) and res.dry_run
    assert "to compute  figure_a -> figure_b" in res.summary()
    assert (store / "store.json").read_bytes() == meta  # a dry run writes nothing


@pytest.mark.slow
def test_params_object_is_the_keywords(reference, shape_files):
    store, _ = reference
    # the same parameters as one object: every pair is current
    res = compute_collection(shape_files[:3], store, params=MapParams(n_patches=N, n_eigs=EIGS),
                             dry_run=True)
    assert not res.pending and sorted(res.reused) == sorted(PAIRS)
    with pytest.raises(StoreError, match="beta"):
        compute_collection(shape_files[:3], store, dry_run=True,
                           params=MapParams(n_patches=N, n_eigs=EIGS, beta=0.0))


def test_params_object_or_keywords_not_both(shape_files, tmp_path):
    store = tmp_path / "store"
    with pytest.raises(ParameterError, match=r"not both \(n_eigs\)"):
        compute_collection(shape_files[:3], store, params=MapParams(), n_eigs=EIGS,
                           dry_run=True)
    with pytest.raises(ParameterError, match="params must be a MapParams"):
        compute_collection(shape_files[:3], store, params=dict(n_eigs=EIGS), dry_run=True)
    assert not store.exists()


@pytest.mark.slow
def test_incompatible_or_foreign_store_is_refused(reference, shape_files, tmp_path):
    store, _ = reference
    old = tmp_path / "old"
    shutil.copytree(store, old)
    meta = json.loads((old / "store.json").read_text())
    meta["format"] = "softmaps.collection/0"
    (old / "store.json").write_text(json.dumps(meta))
    with pytest.raises(StoreError, match="format.*another --store.*--recompute"):
        compute_collection(shape_files[:3], old, N, n_eigs=EIGS, dry_run=True)
    with pytest.raises(StoreError, match="format 'softmaps.collection/0'"):
        load_collection_maps(old)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(StoreError, match="not a collection store"):
        compute_collection(shape_files[:3], foreign, N, n_eigs=EIGS, recompute=True,
                           dry_run=True)


@pytest.mark.slow
def test_changed_input_file_makes_its_maps_stale(reference, shape_files, tmp_path):
    store, _ = reference
    copy = tmp_path / "store"
    shutil.copytree(store, copy)
    moved = tmp_path / "in"
    moved.mkdir()
    files = []
    for f in shape_files[:3]:
        shutil.copy(f, moved / f.name)
        files.append(moved / f.name)
    res = compute_collection(files, copy, N, n_eigs=EIGS, dry_run=True)
    assert not res.pending  # same bytes elsewhere: still current
    with open(files[1], "a") as fh:
        fh.write("\n")  # same mesh, other bytes: the results no longer prove their inputs
    res = compute_collection(files, copy, N, n_eigs=EIGS, dry_run=True)
    assert sorted(res.pending) == sorted(p for p in PAIRS if "figure_b" in p)
    assert sorted(res.reused) == [("figure_a", "figure_c"), ("figure_c", "figure_a")]


# -- the report ---------------------------------------------------------------------------------
def _png(path: Path):
    """The decoded PNG (rows, columns, channels) of a figure file."""
    from PIL import Image

    with Image.open(path) as im:
        assert im.format == "PNG"
        return np.asarray(im.convert("RGB"))


def _drawn(img) -> float:
    """Fraction of pixels that are not the white background."""
    return float((img < 250).any(axis=2).mean())


def test_report_figures_have_their_size_and_content(tmp_path):
    pytest.importorskip("matplotlib")
    from softmaps.viz.report import plot_basis_errors, plot_score_boxes

    rng = np.random.default_rng(1)
    box = {"maps": {"E_av": rng.uniform(0.2, 0.6, 6), "E_s": rng.uniform(0.1, 0.5, 6)},
           "k=5": {"E_av": rng.uniform(0.3, 0.7, 6), "E_s": rng.uniform(0.0, 0.2, 6)}}
    img = _png(plot_score_boxes(box, tmp_path / "boxes.png", "title"))
    assert img.shape[:2] == (462, 1100) and 0.01 < _drawn(img) < 0.5
    no_gt = {lb: dict(d, E_av=np.array([])) for lb, d in box.items()}
    assert _png(plot_score_boxes(no_gt, tmp_path / "one.png")).shape[:2] == (462, 605)
    E = np.array([[np.nan, 0.1, 0.2], [0.05, np.nan, 0.3], [0.2, 0.25, np.nan]])
    img = _png(plot_basis_errors(["a", "b", "c"], E, 4, tmp_path / "errors.png"))
    assert img.shape[:2] == (445, 577)
    # Each cell is a block of its error's colour (0.1 of the 0-25 % scale: viridis(0.4)).
    from matplotlib import colormaps

    cell = np.array(colormaps["viridis"](0.1 / 0.25)[:3]) * 255
    assert (np.abs(img - cell).sum(axis=2) < 12).sum() > 2000
    with pytest.raises(ParameterError, match="figure files end in"):
        plot_score_boxes(box, tmp_path / "boxes.txt")


@pytest.mark.slow
def test_report_with_ground_truth(reference, shape_files, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    store, _ = reference
    out = tmp_path / "report"
    gt = shape_files[0].parent / "gt"
    rc = main(["collection-report", "--store", str(store), "--gt-dir", str(gt),
               "--out", str(out), "-k", "4", "--ks", "2,4"])
    text = capsys.readouterr().out
    assert rc == 0 and "figure_a" in text and "E_av" in text
    assert "shape broken failed" in text
    assert (out / "summary.txt").read_text().startswith(text.splitlines()[0])
    boxes = _png(out / "scores_boxplot.png")
    assert boxes.shape[:2] == (462, 1100) and _drawn(boxes) > 0.01  # with ground truth: 2 panels
    errors = _png(out / "basis_errors.png")
    assert errors.shape[:2] == (445, 577) and _drawn(errors) > 0.05
    import csv

    rows = list(csv.DictReader((out / "pairs.csv").read_text().splitlines()))
    assert len(rows) == 6
    scored = {(r["source"], r["target"]): r for r in rows if r["E_av"] != "nan"}
    assert sorted(scored) == [("figure_a", "figure_c"), ("figure_c", "figure_a")]
    for r in scored.values():
        assert 0 < float(r["E_av"]) <= 1
    E = list(csv.reader((out / "basis_errors.csv").read_text().splitlines()))
    assert E[0][1:] == list(GOOD) and len(E) == 4
    off = [float(E[i][j]) for i in range(1, 4) for j in range(1, 4) if i != j]
    assert all(0 <= e < 1 for e in off)
    assert E[1][1] == ""  # no self maps computed
    err = _one_line_error(capsys, ["collection-report", "--store", str(store), "-k", "0"])
    assert "k must be an integer >= 1" in err


# -- the tiny collection, run serially: damaged files, parameters, links -------------------------
@pytest.fixture(scope="module")
def tiny_files(tmp_path_factory) -> list[Path]:
    return write_tiny_shapes(tmp_path_factory.mktemp("tiny"))


@pytest.fixture(scope="module")
def tiny_store(tiny_files, tmp_path_factory):
    """A complete store of the tiny collection, and its maps."""
    store = tmp_path_factory.mktemp("tiny_store") / "store"
    res = compute_collection(tiny_files, store, scheduler="serial", **TINY)
    assert res.complete and res.cluster.startswith("serial") and not res.notes
    check_store(store)
    return store, _maps(store)


def _copy(store, tmp_path) -> Path:
    dest = tmp_path / "copy"
    shutil.copytree(store, dest, symlinks=True)
    return dest


def _flip_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def _rewrite_map_A(path: Path) -> None:
    """The same file with the rows of A reversed: valid, but not what its checksum says."""
    sm = SoftMap.load(path)
    dataclasses.replace(sm, A=sm.A[::-1].copy()).save(path)


def _rewrite_shape_labels(path: Path) -> None:
    from softmaps.npz import read_npz, write_npz

    arrays, meta = read_npz(path, format=meta_format(path))
    arrays["labels"] = arrays["labels"][::-1].copy()
    write_npz(path, arrays, meta, format=meta["format"])


def meta_format(path: Path) -> str:
    """The ``format`` of an ``.npz`` file of the package."""
    with np.load(path) as z:
        return json.loads(str(z["metadata"]))["format"]


def _edit_index(store: Path, edit) -> None:
    index = json.loads((store / "index.json").read_text())
    edit(index["maps"])
    (store / "index.json").write_text(json.dumps(index))


def _link_map(store: Path) -> None:
    path = store / "maps" / "ta" / "tb.npz"
    outside = store.parent / "outside.npz"
    shutil.copy(path, outside)
    path.unlink()
    path.symlink_to(outside)


# (what to damage, text of the note, the pairs the next run computes)
DAMAGES = {
    "byte flipped in a map": (lambda d: _flip_byte(d / "maps" / "ta" / "tb.npz"),
                              "map ta -> tb is not a readable .npz file", [("ta", "tb")]),
    "truncated map": (lambda d: os.truncate(d / "maps" / "tc" / "ta.npz", 300),
                      "map tc -> ta is not a readable .npz file", [("tc", "ta")]),
    "map of another pair": (
        lambda d: shutil.copy(d / "maps" / "tb" / "ta.npz", d / "maps" / "ta" / "tb.npz"),
        "map ta -> tb holds the map 'tb' -> 'ta'", [("ta", "tb")]),
    "map contents changed": (lambda d: _rewrite_map_A(d / "maps" / "tb" / "tc.npz"),
                             "map tb -> tc its contents do not match their checksum",
                             [("tb", "tc")]),
    "map replaced by a link": (_link_map, "map ta -> tb is a symbolic link", [("ta", "tb")]),
    "garbage shape": (lambda d: ((d / "shapes" / "tc.npz").write_bytes(b"PK\x03\x04"),
                                 (d / "maps" / "ta" / "tc.npz").unlink()),
                      "cached shape tc is not a readable .npz file", [("ta", "tc")]),
    "shape arrays changed": (lambda d: (_rewrite_shape_labels(d / "shapes" / "tb.npz"),
                                        (d / "maps" / "tb" / "ta.npz").unlink()),
                             "cached shape tb its arrays do not match their checksum",
                             [("tb", "ta")]),
    "garbage index": (lambda d: (d / "index.json").write_text("{"),
                      "index.json is not valid JSON; rebuilt", []),
    "map not indexed": (lambda d: _edit_index(d, lambda m: m.pop("tb/tc")),
                        "index.json disagreed with the map files (1 map file not indexed)", []),
    "entry without a map": (lambda d: _edit_index(d, lambda m: m.update({"tb/zz": {}})),
                            "(1 entry without a usable file)", []),
    "garbage store.json": (lambda d: (d / "store.json").write_text("[]"),
                           "store.json is not a store description; rewritten", []),
    "store.json deleted": (lambda d: (d / "store.json").unlink(),
                           "store.json is missing; rewritten", []),
    "garbage failure record": (
        lambda d: ((d / "failures" / "maps" / "ta").mkdir(parents=True),
                   (d / "failures" / "maps" / "ta" / "tb.json").write_text("[1]")),
        None, []),
    "garbage bases": (lambda d: (d / "bases.npz").write_bytes(b"junk"), None, []),
}


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_damaged_file_is_said_and_recomputed_never_fatal(tiny_store, tiny_files, tmp_path,
                                                           capsys, damage):
    store, maps = tiny_store
    copy = _copy(store, tmp_path)
    spoil, said, recomputed = DAMAGES[damage]
    spoil(copy)
    # The report keeps working on the damaged store (and writes nothing into it).
    rc = main(["collection-report", "--store", str(copy), "--out", str(tmp_path / "rep"),
               "--no-figures"])
    assert rc == 0, capsys.readouterr().err
    capsys.readouterr()
    lines = []
    res = compute_collection(tiny_files, copy, scheduler="serial", progress=lines.append,
                             **TINY)
    assert res.complete and not res.failed_pairs
    assert sorted(res.computed) == sorted(recomputed)
    if said is not None:
        assert any(said in n for n in res.notes), res.notes
        assert any(said in line for line in lines)  # in the progress too
        assert said in res.summary()
    check_store(copy, maps)
    if damage == "map replaced by a link":  # replaced, never written through
        assert not (copy / "maps" / "ta" / "tb.npz").is_symlink()
        assert (tmp_path / "outside.npz").read_bytes() == (store / "maps/ta/tb.npz").read_bytes()
    again = compute_collection(tiny_files, copy, scheduler="serial", **TINY)
    assert not again.computed and not again.notes  # repaired for good


def test_report_notes_the_damaged_files(tiny_store, tmp_path, capsys):
    store, _ = tiny_store
    copy = _copy(store, tmp_path)
    _flip_byte(copy / "maps" / "ta" / "tb.npz")
    (copy / "bases.npz").write_bytes(b"junk")
    (copy / "failures" / "shapes").mkdir(parents=True)
    (copy / "failures" / "shapes" / "ta.json").write_text('"not a record"')
    rc = main(["collection-report", "--store", str(copy), "--out", str(tmp_path / "rep"),
               "--no-figures"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "map ta -> tb is not a readable .npz file" in out
    assert "bases.npz is unusable" in out and "bases recomputed" in out
    assert "failure record failures/shapes/ta.json is not a failure record; ignored" in out
    rows = (tmp_path / "rep" / "pairs.csv").read_text().splitlines()
    assert len(rows) == 1 + 5  # the damaged map is left out


def test_report_checks_its_inputs_before_creating_its_folder(tiny_store, tmp_path, capsys):
    store, _ = tiny_store
    out = tmp_path / "rep"
    err = _one_line_error(capsys, ["collection-report", "--store", str(store), "--gt-dir",
                                   str(tmp_path / "nonexistent"), "--out", str(out)])
    assert "ground-truth folder not found" in err and not out.exists()
    err = _one_line_error(capsys, ["collection-report", "--store", str(tmp_path / "none"),
                                   "--out", str(out)])
    assert not out.exists()


def test_store_path_is_resolved_before_it_is_checked(tiny_store, tiny_files, tmp_path,
                                                    monkeypatch, capsys):
    store, _ = tiny_store
    copy = _copy(store, tmp_path)
    meta = (copy / "store.json").read_bytes()
    stamps = {k: p.stat().st_mtime_ns for k, p in _files(copy).items()}
    monkeypatch.chdir(tmp_path)
    argv = ["collection", *map(str, tiny_files), "--store", "nox/../copy", "-n", "7",
            "--eigs", "20", "--solver", "highs", "--scheduler", "serial", "-q"]
    assert "other parameters (n_patches 6 -> 7)" in _one_line_error(capsys, argv)
    with pytest.raises(StoreError, match="other parameters"):
        compute_collection(tiny_files, "nox/../copy", 7, n_eigs=20, solver="highs",
                           scheduler="serial")
    assert not (tmp_path / "nox").exists()
    assert (copy / "store.json").read_bytes() == meta
    assert {k: p.stat().st_mtime_ns for k, p in _files(copy).items()} == stamps
    assert Store("nox/../copy").root == copy.resolve()


def test_other_parameters_are_checked_again_under_the_lock(tmp_path):
    # Two runs on a new store: both pass the early check, the second to write is refused.
    first, second = Store(tmp_path / "s"), Store(tmp_path / "s")
    assert first.check_compatible({"n_patches": 10}) is None
    assert second.check_compatible({"n_patches": 11}) is None
    first.initialise({"n_patches": 10})
    with pytest.raises(StoreError, match=r"other parameters \(n_patches 10 -> 11\)"):
        second.initialise({"n_patches": 11})
    assert json.loads(first.meta_path.read_text())["params"] == {"n_patches": 10}
    second.initialise({"n_patches": 11}, recompute=True)  # asked for: rewritten
    assert json.loads(first.meta_path.read_text())["params"] == {"n_patches": 11}


def test_store_json_is_recovered_from_the_maps(tiny_store, tiny_files, tmp_path):
    store, _ = tiny_store
    copy = _copy(store, tmp_path)
    (copy / "store.json").unlink()
    # the maps still say which parameters they were computed with
    with pytest.raises(StoreError, match=r"n_patches 6 -> 7\) \(store.json is missing; the "
                                         "parameters of its newest map"):
        compute_collection(tiny_files, copy, 7, n_eigs=20, solver="highs", scheduler="serial")
    assert not (copy / "store.json").exists()
    (copy / "notes.txt").write_text("mine")  # not only a store's files: never taken over
    with pytest.raises(StoreError, match="not a collection store"):
        compute_collection(tiny_files, copy, scheduler="serial", **TINY)


@pytest.mark.parametrize("where", ["maps/ta", "shapes", "claims/ta/tb.lock", ".lock"])
def test_links_where_the_store_writes_a_folder_or_a_lock_are_refused(tiny_store, tiny_files,
                                                                      tmp_path, capsys, where):
    store, _ = tiny_store
    copy = _copy(store, tmp_path)
    elsewhere = tmp_path / "elsewhere"
    path = copy / where
    if path.is_dir():
        shutil.copytree(path, elsewhere)
        shutil.rmtree(path)
    else:
        elsewhere.write_bytes(b"")
        path.unlink()
    path.symlink_to(elsewhere)
    (copy / "maps" / "tb" / "ta.npz").unlink()  # something to compute
    before = sorted(p.name for p in elsewhere.rglob("*")) if elsewhere.is_dir() else None
    argv = ["collection", *map(str, tiny_files), "--store", str(copy), "-n", "6", "--eigs",
            "20", "--solver", "highs", "--scheduler", "serial", "-q"]
    err = _one_line_error(capsys, argv)
    assert f"{path} is a symbolic link" in err and "remove the link" in err
    if before is not None:
        assert sorted(p.name for p in elsewhere.rglob("*")) == before
    assert not (copy / "maps" / "tb" / "ta.npz").exists()


def test_a_failed_local_cluster_start_is_one_line(shape_files, tmp_path, capsys, monkeypatch):
    distributed = pytest.importorskip("distributed")

    def fail(*args, **kwargs):
        raise RuntimeError("Nanny failed to start.\nmore detail")

    monkeypatch.setattr(distributed, "LocalCluster", fail)
    store = tmp_path / "store"
    err = _one_line_error(capsys, _args(shape_files[:3], store))
    assert "local Dask cluster of" in err and "did not start (Nanny failed to start.)" in err
    assert not store.exists()
    with pytest.raises(SchedulerError, match="did not start"):
        compute_collection(shape_files[:3], store, N, n_eigs=EIGS, n_workers=1)


@pytest.mark.slow
def test_serial_run_matches_the_cluster_run(reference, shape_files, tmp_path):
    ref_store, _ = reference
    store = tmp_path / "store"
    pairs = [("figure_a", "figure_b"), ("figure_c", "figure_a")]
    res = compute_collection(shape_files[:3], store, N, n_eigs=EIGS, scheduler="serial",
                             pairs=pairs)
    assert res.complete and res.computed == pairs
    got, ref = _maps(store), _maps(ref_store)
    for k in pairs:
        np.testing.assert_allclose(got[k], ref[k], rtol=0, atol=1e-12)


@pytest.mark.slow
def test_two_runs_with_other_parameters_started_together(tiny_files, tmp_path):
    store = tmp_path / "store"
    procs = [subprocess.Popen(
        [sys.executable, "-m", "softmaps.cli.main", "collection", *map(str, tiny_files),
         "--store", str(store), "-n", n, "--eigs", "20", "--solver", "highs", "--scheduler",
         "serial", "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
        for n in ("6", "7")]
    outs = [p.communicate(timeout=120) for p in procs]
    rcs = sorted(p.returncode for p in procs)
    assert rcs == [0, 2], outs
    loser = [o for p, o in zip(procs, outs) if p.returncode == 2][0]
    assert "other parameters" in loser[1] and len(loser[1].strip().splitlines()) == 1
    winner = 6 if procs[0].returncode == 0 else 7
    assert json.loads((store / "store.json").read_text())["params"]["n_patches"] == winner
    for sm in load_collection_maps(store)[0].values():
        assert sm.A.shape == (winner, winner)  # none of the loser's maps
    assert len(_files(store)) == 6


@pytest.mark.slow
def test_worker_logs_are_quiet_unless_verbose(shape_files, tiny_files, tmp_path):
    pytest.importorskip("distributed")
    files = [shape_files[3], *tiny_files[:2]]  # the broken shape fails on a worker
    runs = {}
    for flag in ([], ["-v"]):
        store = tmp_path / f"store{len(flag)}"
        runs[bool(flag)] = subprocess.run(
            [sys.executable, "-m", "softmaps.cli.main", "collection", *map(str, files),
             "--store", str(store), "-n", "6", "--eigs", "20", "--solver", "highs",
             "--workers", "1", "-q", *flag], capture_output=True, text=True, env=ENV,
            timeout=300)
    quiet, verbose = runs[False], runs[True]
    assert quiet.returncode == verbose.returncode == 1  # the broken shape's pairs are missing
    assert "failed      shape broken" in quiet.stdout
    assert "Traceback" not in quiet.stderr and "Compute Failed" not in quiet.stderr, quiet.stderr
    assert "Compute Failed" in verbose.stderr  # the log is there to be silenced


def test_a_map_being_written_by_a_live_run_is_left_to_it(tiny_store, tmp_path):
    from softmaps.collection.index import sync_index

    store, _ = tiny_store
    copy = _copy(store, tmp_path)
    _edit_index(copy, lambda m: m.pop("ta/tb"))
    st = Store(copy)
    fd = st.claim("ta", "tb")  # as a live run between writing the map and its entry
    try:
        assert sync_index(st) == [] and ("ta", "tb") not in read_index(st)
    finally:
        Store.release(fd)
    assert sync_index(st) == ["index.json disagreed with the map files (1 map file not "
                              "indexed); rebuilt from the map files"]
    check_store(copy)
