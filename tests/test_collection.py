"""Collections on Dask: remote scheduler, kill-and-resume, bad input, the report.

Small on purpose (three procedural shapes plus a broken one, 8 patches, 30 eigenpairs) so the
module runs in about a minute on two cores. Every cluster process started here is killed in a
``finally``.
"""
from __future__ import annotations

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

pytest.importorskip("distributed")

import softmaps
from softmaps.cli.example import write_off
from softmaps.cli.main import main
from softmaps.collection import (Store, compute_collection, load_bases, load_collection_maps,
                                 read_pairs)
from softmaps.errors import ParameterError, SchedulerError, StoreError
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


def _args(files, store, *extra) -> list[str]:
    return (["collection", *map(str, files), "--store", str(store), "-n", str(N),
             "--eigs", str(EIGS), "-q", *extra])


@pytest.fixture(scope="module")
def reference(shape_files, tmp_path_factory):
    """An uninterrupted run on the embedded local cluster (the broken shape included)."""
    store = tmp_path_factory.mktemp("ref") / "store"
    res = compute_collection(shape_files, store, N, n_eigs=EIGS, n_workers=2)
    return store, res


def _maps(store) -> dict:
    return {k: sm.A for k, sm in load_collection_maps(store)[0].items()}


def _files(store) -> dict:
    d = Path(store) / "maps"
    return {(p.parent.name, p.stem): p for p in d.glob("*/*.npz") if not p.name.startswith(".")}


# -- the local run, bad shape ---------------------------------------------------------------
def test_local_run_skips_and_records_the_bad_shape(reference):
    store, res = reference
    assert sorted(res.computed) == sorted(PAIRS) and not res.failed_pairs
    assert set(res.failed_shapes) == {"broken"} and "connected components" in res.failed_shapes["broken"]
    assert len(res.skipped_pairs) == 6 and all("broken" in p for p in res.skipped_pairs)
    assert not res.complete  # the broken shape's pairs are missing
    rec = json.loads((store / "failures" / "shapes" / "broken.json").read_text())
    assert "connected components" in rec["error"] and rec["sha256"]
    assert sorted(_files(store)) == sorted(PAIRS)
    for (s, t), A in _maps(store).items():
        assert A.shape == (N, N) and abs(A.sum() - 1) < 1e-9 and (A >= 0).all()
    # Bases of the three good shapes, uniform vector first.
    from softmaps.collection import load_bases

    bases, meta = load_bases(res.bases)
    assert sorted(bases) == list(GOOD)
    v = bases["figure_a"].vectors
    assert np.allclose(v.T @ v, np.eye(v.shape[1]), atol=1e-10)
    assert np.allclose(v[:, 0], 1 / np.sqrt(N))
    index = json.loads((store / "index.json").read_text())
    assert sorted(index["maps"]) == sorted(f"{s}/{t}" for s, t in PAIRS)


def test_rerun_computes_nothing_and_starts_no_cluster(reference, shape_files):
    store, _ = reference
    before = {k: p.stat().st_mtime_ns for k, p in _files(store).items()}
    res = compute_collection(shape_files[:3], store, N, n_eigs=EIGS)
    assert res.cluster == "none needed" and not res.computed
    assert sorted(res.reused) == sorted(PAIRS) and res.complete
    assert {k: p.stat().st_mtime_ns for k, p in _files(store).items()} == before


# -- a real scheduler and two workers as separate processes --------------------------------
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


# -- SIGKILL part way, then resume ----------------------------------------------------------
def test_killed_run_resumes_without_recomputing(reference, shape_files, tmp_path):
    ref_store, _ = reference
    store = tmp_path / "store"
    cmd = [sys.executable, "-m", "softmaps.cli.main", *_args(shape_files[:3], store, "--workers", "1")]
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


# -- refusals and staleness -----------------------------------------------------------------
def test_unreachable_scheduler_is_one_line_before_any_work(shape_files, tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    store = tmp_path / "store"
    t = time.perf_counter()
    rc = main(_args(shape_files, store, "--scheduler", f"tcp://127.0.0.1:{port}",
                    "--connect-timeout", "1"))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and time.perf_counter() - t < 20
    assert len(err) == 1 and "cannot reach the Dask scheduler" in err[0]
    assert not store.exists()
    with pytest.raises(SchedulerError):
        compute_collection(shape_files[:2], store, N, n_eigs=EIGS,
                           scheduler=f"tcp://127.0.0.1:{port}", connect_timeout=0.5)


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
    assert sorted(res.pending) == sorted(PAIRS)
    assert (store / "store.json").read_bytes() == meta  # a dry run writes nothing


def test_incompatible_or_foreign_store_is_refused(reference, shape_files, tmp_path):
    store, _ = reference
    old = tmp_path / "old"
    shutil.copytree(store, old)
    meta = json.loads((old / "store.json").read_text())
    meta["format"] = "softmaps.collection/0"
    (old / "store.json").write_text(json.dumps(meta))
    with pytest.raises(StoreError, match="format.*another --store.*--recompute"):
        compute_collection(shape_files[:3], old, N, n_eigs=EIGS, dry_run=True)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(StoreError, match="not a collection store"):
        compute_collection(shape_files[:3], foreign, N, n_eigs=EIGS, recompute=True,
                           dry_run=True)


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


def test_pairs_file_and_names(shape_files, tmp_path):
    names = list(GOOD)
    assert read_pairs("all", names) == PAIRS
    assert len(read_pairs("all", names, include_self=True)) == 9
    f = tmp_path / "pairs.txt"
    f.write_text("# two pairs\nfigure_a figure_b\nfigure_b.off, figure_c  # comment\n\n"
                 "figure_a figure_b\n")
    assert read_pairs(f, names) == [("figure_a", "figure_b"), ("figure_b", "figure_c")]
    f.write_text("figure_a nobody\n")
    with pytest.raises(ParameterError, match="unknown shape 'nobody'"):
        read_pairs(f, names)
    f.write_text("figure_a\n")
    with pytest.raises(ParameterError, match="expected 'source target'"):
        read_pairs(f, names)
    with pytest.raises(ParameterError, match="two shapes are named"):
        compute_collection([shape_files[0], shape_files[0]], tmp_path / "s", N, dry_run=True)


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


# -- the report -----------------------------------------------------------------------------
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
    for name in ("pairs.csv", "summary.txt", "basis_errors.csv", "basis_errors.png",
                 "scores_boxplot.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0
    assert (out / "basis_errors.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import csv

    rows = list(csv.DictReader((out / "pairs.csv").open()))
    assert len(rows) == 6
    scored = {(r["source"], r["target"]): r for r in rows if r["E_av"] != "nan"}
    assert sorted(scored) == [("figure_a", "figure_c"), ("figure_c", "figure_a")]
    for r in scored.values():
        assert 0 < float(r["E_av"]) <= 1
    E = list(csv.reader((out / "basis_errors.csv").open()))
    assert E[0][1:] == list(GOOD) and len(E) == 4
    off = [float(E[i][j]) for i in range(1, 4) for j in range(1, 4) if i != j]
    assert all(0 <= e < 1 for e in off)
    assert E[1][1] == ""  # no self maps computed
