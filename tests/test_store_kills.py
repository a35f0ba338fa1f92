"""A collection store survives a kill after any of its writes.

A tiny collection (three shapes of about 400 vertices, 6 patches, run serially) is killed
right after its k-th file write, for k = 1, 2, ... until a run makes fewer writes than k,
through the store's testing hook (``SOFTMAPS_TEST_ABORT_AFTER_WRITES``: ``os._exit`` after
the k-th write). After each kill a run without the hook must reuse every map written, compute
the others, repair what the kill left (a map written but not indexed), and end with every pair
once, usable, equal to an uninterrupted run's, and indexed as it is; a third run then finds
nothing to do or repair.

The killed runs are forked, one per k, from a helper process that has imported the package
once and never solved anything (so it holds no solver threads when it forks); the reruns run
in this process.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from softmaps.collection import Store, compute_collection, load_bases
from softmaps.collection.files import ABORT_AFTER_WRITES, ABORT_EXIT_CODE
from softmaps.collection.index import read_index
from softmaps.collection.keys import maps_digest
from test_collection import TINY, TINY_PAIRS, _files, _maps, check_store, write_tiny_shapes

#: Writes of an uninterrupted run: store.json, 3 shapes, 6 maps and their index entries,
#: the bases.
WRITES = 1 + 3 + 2 * 6 + 1

#: Forks one killed run per line ``k store`` read on stdin; prints each run's exit status.
_FORKER = r"""
import json, os, sys, traceback
import ot, softmaps.pipeline, softmaps.preprocess, softmaps.solvers.highs  # imported once
from softmaps.collection import compute_collection
from softmaps.collection.files import ABORT_AFTER_WRITES

shapes, params = json.loads(sys.argv[1])
for line in sys.stdin:
    k, store = line.split(maxsplit=1)
    pid = os.fork()
    if pid == 0:
        os.environ[ABORT_AFTER_WRITES] = k
        try:
            compute_collection(shapes, store.strip(), scheduler="serial", **params)
        except BaseException:
            traceback.print_exc()
            os._exit(1)
        os._exit(0)
    print(os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]), flush=True)
"""


@pytest.mark.slow
def test_a_kill_after_any_write_leaves_a_store_the_next_run_completes(tmp_path):
    files = write_tiny_shapes(tmp_path)
    clean = tmp_path / "clean"
    assert compute_collection(files, clean, scheduler="serial", **TINY).complete
    maps = _maps(clean)
    env = {k: v for k, v in os.environ.items() if k != ABORT_AFTER_WRITES}
    forker = subprocess.Popen(
        [sys.executable, "-c", _FORKER, json.dumps([[str(f) for f in files], TINY])],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        env=dict(env, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1"))
    stranded_seen = 0
    try:
        k = 0
        while True:
            k += 1
            store = tmp_path / f"killed_{k}"
            forker.stdin.write(f"{k} {store}\n")
            forker.stdin.flush()
            rc = int(forker.stdout.readline())
            if rc == 0:  # the run made fewer than k writes: every point was tried
                break
            assert rc == ABORT_EXIT_CODE, f"the run killed at write {k} failed"
            written = set(_files(store))
            indexed = set(read_index(Store(store)))
            stranded = written - indexed  # maps written, then killed before their entry
            stranded_seen += bool(stranded)

            res = compute_collection(files, store, scheduler="serial", **TINY)
            assert res.complete and not res.failed_pairs, (k, res.summary())
            assert set(res.reused) == written and set(res.computed) == set(TINY_PAIRS) - written
            if stranded:
                assert any(f"({len(stranded)} map file not indexed)" in n
                           for n in res.notes), (k, res.notes)
            check_store(store, maps)
            bases, meta = load_bases(store / "bases.npz")
            assert meta["maps_digest"] == maps_digest(TINY_PAIRS) and len(bases) == 3

            again = compute_collection(files, store, scheduler="serial", **TINY)
            assert not again.computed and not again.notes, (k, again.notes)
        assert k - 1 == WRITES  # every write went through the hook
        assert stranded_seen == 6  # once per map: killed between its file and its entry
    finally:
        forker.stdin.close()
        try:
            forker.wait(30)
        except subprocess.TimeoutExpired:
            forker.kill()
            forker.wait(10)


def test_the_hook_is_off_unless_set_to_a_positive_count(tmp_path, monkeypatch):
    from softmaps.collection.files import write_json

    for value in ("", "0", "-3", "x"):
        monkeypatch.setenv(ABORT_AFTER_WRITES, value)
        write_json(tmp_path / "a.json", {"value": value})  # did not exit
        assert json.loads((tmp_path / "a.json").read_text()) == {"value": value}
    code = ("import sys; from pathlib import Path; "
            "from softmaps.collection.files import write_json; "
            "[write_json(Path(sys.argv[1]) / f'{i}.json', i) for i in range(5)]")
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path)],
                          env=dict(os.environ, **{ABORT_AFTER_WRITES: "2"}))
    assert proc.returncode == ABORT_EXIT_CODE
    assert sorted(p.name for p in tmp_path.glob("[0-9].json")) == ["0.json", "1.json"]
    for i in range(2):
        assert json.loads((tmp_path / f"{i}.json").read_text()) == i
