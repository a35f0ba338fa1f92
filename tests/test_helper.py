"""The helper process: calls give what they give in the parent, failures fall back."""
import os
import signal
import warnings

import numpy as np
import pytest

import softmaps
from softmaps.helper import Helper, Kept
from softmaps.errors import MeshError, ParameterError


@pytest.fixture(scope="module")
def helper():
    with Helper() as h:
        yield h


def test_calls_run_in_the_child_in_order_with_kept_values(helper):
    a = helper.submit(np.arange, 5, keep=True)
    total = helper.submit(np.sum, Kept(a))
    pid = helper.submit(os.getpid)
    assert total.result() == 10 and np.array_equal(a.result(), np.arange(5))
    assert pid.result() != os.getpid()
    assert a.remote and total.remote and pid.remote
    assert total.seconds is not None and total.seconds >= 0


def test_package_errors_come_back_others_are_computed_here(helper, tmp_path):
    missing = helper.submit(softmaps.load_mesh, str(tmp_path / "none.off"))
    with pytest.raises(MeshError, match="not found"):
        missing.result()
    assert missing.remote
    # an error that is not the package's is not trusted: the call runs here and raises here
    bad = helper.submit(int, "x")
    with pytest.raises(ValueError):
        bad.result()
    assert not bad.remote
    # not sent by name: computed here when taken
    local = helper.submit(lambda: 3)
    assert local.result() == 3 and not local.remote
    assert helper.alive


def test_warnings_of_the_child_are_emitted_again_through_the_filters(helper):
    pending = helper.submit(warnings.warn, "from the child", UserWarning)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pending.result()
        pending.result()            # once, however often the result is taken
    assert pending.remote
    assert [(w.category, str(w.message)) for w in caught] == [(UserWarning, "from the child")]
    # the parent's filters decide, as for a warning raised here
    quiet = helper.submit(warnings.warn, "hidden", UserWarning)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("ignore", UserWarning)
        quiet.result()
    assert caught == []
    # a warning turned into an error leaves a result that can still be taken
    loud = helper.submit(warnings.warn, "an error here", UserWarning)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        with pytest.raises(UserWarning):
            loud.result()
    assert loud.result() is None


def test_a_killed_child_leaves_the_work_to_the_parent():
    h = Helper()
    try:
        pid = h.submit(os.getpid).result()
        kept = h.submit(np.arange, 4, keep=True)
        assert kept.result().sum() == 6
        os.kill(pid, signal.SIGKILL)
        after = h.submit(np.sum, Kept(kept))
        assert after.result() == 6 and not after.remote   # Kept resolved from the parent's copy
        assert not h.alive
    finally:
        h.close()


def test_close_ends_the_child_and_pending_calls_run_here():
    h = Helper()
    pending = h.submit(np.sum, np.ones((300, 300)))
    h.close()
    h.close()  # twice is harmless
    assert not h.alive
    assert pending.result() == 90000.0 and not pending.remote


@pytest.mark.parametrize("cores", [1, 2], ids=["target only", "spectral inputs too"])
def test_soft_map_with_a_helper_is_the_same_map(monkeypatch, cores):
    import softmaps.pipeline as pipeline

    src, tgt = softmaps.example_pair(resolution=0.08)
    plain = softmaps.soft_map(src, tgt, n_patches=12, n_threads=2)
    monkeypatch.setattr(pipeline, "usable_cores", lambda: cores)
    sent = []
    original = Helper.submit

    def submit(self, fn, *args, **kwargs):
        sent.append(fn.__name__)
        return original(self, fn, *args, **kwargs)

    monkeypatch.setattr(Helper, "submit", submit)
    from softmaps.helper import Pending

    taken = Pending.result

    def result(self):
        sent.append(f"result of {self._fn.__name__}")
        return taken(self)

    monkeypatch.setattr(Pending, "result", result)
    with Helper() as h:
        helped = softmaps.soft_map(src, tgt, n_patches=12, n_threads=2, helper=h)
    assert sent[0] == "preprocess"
    assert ("spectral_inputs" in sent) is (cores >= pipeline.HELPER_SPECTRAL_CORES)
    if cores >= pipeline.HELPER_SPECTRAL_CORES:
        # sent with the source, to run next in the child, before the target is waited for
        assert sent.index("spectral_inputs") < sent.index("result of preprocess")
    assert "refine" in helped.metadata and len(helped.metadata["refine"]["rounds"]) == 2
    np.testing.assert_array_equal(helped.A, plain.A)
    assert [s["iterations"] for s in helped.metadata["solves"]] == \
        [s["iterations"] for s in plain.metadata["solves"]]
    assert helped.timings["preprocess_target"] > 0


def test_soft_map_helper_argument_is_checked():
    src, tgt = softmaps.example_pair(resolution=0.08)
    with pytest.raises(ParameterError, match="helper must be"):
        softmaps.soft_map(src, tgt, n_patches=12, helper="yes")


def test_cli_helper_choice():
    import argparse

    from softmaps.cli.map import use_helper
    from softmaps._threads import usable_cores

    ns = argparse.Namespace
    assert use_helper(ns(helper=True, n_threads=1)) is True
    assert use_helper(ns(helper=False, n_threads=None)) is False
    assert use_helper(ns(helper=None, n_threads=1)) is False
    assert use_helper(ns(helper=None, n_threads=None)) is (usable_cores() >= 2)


def test_the_child_ignores_ctrl_c(helper):
    pid = helper.submit(os.getpid).result()
    os.kill(pid, signal.SIGINT)
    later = helper.submit(np.sum, np.arange(3))
    assert later.result() == 3 and later.remote and helper.alive


def test_cli_map_is_the_same_with_and_without_the_helper(tmp_path, capsys):
    from softmaps.cli.example import write_off
    from softmaps.cli.main import main
    from softmaps.softmap import SoftMap

    paths = []
    for m in softmaps.example_pair(resolution=0.08):
        paths.append(str(tmp_path / f"{m.name}.off"))
        write_off(paths[-1], m.V, m.F)
    outs = []
    for flag in ("--helper", "--no-helper"):
        out = tmp_path / f"map{flag}.npz"
        assert main(["map", *paths, "-o", str(out), "-n", "12", "-q", flag]) == 0
        outs.append(SoftMap.load(out))
    capsys.readouterr()
    np.testing.assert_array_equal(outs[0].A, outs[1].A)
    assert outs[0].metadata["solves"] == [dict(s, seconds=t["seconds"]) for s, t in
                                          zip(outs[1].metadata["solves"],
                                              outs[0].metadata["solves"])]


def test_kept_values_belong_to_their_call(helper):
    first = helper.submit(np.arange, 3, keep=True)
    second = helper.submit(np.arange, 5, keep=True)
    # not sent (a lambda): computed here, and a call on it cannot use a value of the child
    local = helper.submit(lambda: np.arange(7))
    assert helper.submit(np.sum, Kept(first)).result() == 3
    on_local = helper.submit(np.sum, Kept(local))
    assert on_local.result() == 21 and not on_local.remote
    last = helper.submit(np.sum, Kept(second, release=True))
    assert last.result() == 10 and last.remote
    # released: the child no longer has it, the parent computes the call from its own copy
    again = helper.submit(np.sum, Kept(second))
    assert again.result() == 10 and not again.remote
    helper.forget(first)
    assert helper.submit(os.getpid).result() != os.getpid() and helper.alive


def test_result_from_two_threads():
    import threading

    with Helper() as h:
        pending = h.submit(np.sum, np.arange(10))
        got = []
        threads = [threading.Thread(target=lambda: got.append(pending.result()))
                   for _ in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(10)
        assert got == [45, 45]


def _ends(pid: int, seconds: float = 5.0) -> bool:
    """Whether process ``pid`` is gone within ``seconds``."""
    import time

    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


def test_a_dropped_helper_ends_its_child():
    import gc

    h = Helper()
    pid = h.submit(os.getpid).result()
    del h
    gc.collect()
    assert _ends(pid), "the child of a dropped helper is still running"


def test_the_child_ends_when_its_parent_is_killed():
    import subprocess
    import sys

    code = ("import os, sys, time; from softmaps.helper import Helper; h = Helper(); "
            "print(h.submit(os.getpid).result(), flush=True); "
            "h.submit(time.sleep, 30); time.sleep(30)")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    parent.kill()
    parent.wait()
    gone = _ends(child)
    if not gone:
        os.kill(child, signal.SIGKILL)
    assert gone, "the helper outlived its killed parent"


def test_relative_target_paths_are_read_where_the_caller_is(tmp_path, monkeypatch):
    from softmaps.cli.example import write_off

    src, tgt = softmaps.example_pair(resolution=0.08)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    write_off(tmp_path / "a" / "t.off", tgt.V, tgt.F)
    write_off(tmp_path / "b" / "t.off", src.V, src.F)     # another mesh, the same name
    monkeypatch.chdir(tmp_path / "a")
    with Helper() as h:
        monkeypatch.chdir(tmp_path / "b")
        helped = softmaps.soft_map(src, "t.off", n_patches=12, refine=0, helper=h)
    plain = softmaps.soft_map(src, "t.off", n_patches=12, refine=0)
    np.testing.assert_array_equal(helped.A, plain.A)


@pytest.mark.parametrize("argv, wanted", [
    (["map", "a.off", "b.off"], None),
    (["-v", "map", "a.off", "b.off", "--threads", "4"], None),
    (["map", "a.off", "b.off", "--helper", "--threads", "1"], True),
    (["map", "a.off", "b.off", "--no-helper"], False),
    (["map", "a.off", "b.off", "--threads", "1"], False),
    (["map", "a.off", "b.off", "--threads=1"], False),
    (["map", "-h"], False),
    (["preprocess", "a.off"], False),
    (["map", "a.off", "b.off", "--threads", "x"], False),
    ([], False),
])
def test_the_map_command_starts_its_helper_before_parsing(monkeypatch, argv, wanted):
    from softmaps import _threads
    from softmaps.cli import _early

    for cores in (1, 2):
        monkeypatch.setattr(_threads, "usable_cores", lambda: cores)
        assert _early.wanted(argv) is (cores >= 2 if wanted is None else wanted)


def test_an_early_helper_is_taken_by_the_map_or_ended(monkeypatch, tmp_path, capsys):
    from softmaps import _threads
    from softmaps.cli import _early
    from softmaps.cli.example import write_off
    from softmaps.cli.main import main

    monkeypatch.setattr(_threads, "usable_cores", lambda: 2)
    started, closed, used = [], [], []
    real_start, real_close = Helper.__init__, Helper.close

    def init(self, *a, **k):
        started.append(self)
        real_start(self, *a, **k)

    def close(self):
        closed.append(self)
        real_close(self)

    monkeypatch.setattr(Helper, "__init__", init)
    monkeypatch.setattr(Helper, "close", close)
    import softmaps.pipeline as pipeline
    real_soft_map = pipeline.soft_map

    def soft_map(*a, helper=False, **k):
        used.append(helper)
        return real_soft_map(*a, helper=helper, **k)

    monkeypatch.setattr(pipeline, "soft_map", soft_map)
    paths = []
    for m in softmaps.example_pair(resolution=0.08):
        paths.append(str(tmp_path / f"{m.name}.off"))
        write_off(paths[-1], m.V, m.F)
    assert main(["map", *paths, "-o", str(tmp_path / "m.npz"), "-n", "12", "-q"]) == 0
    # one helper, started before the parser and used by the map, then ended
    assert len(started) == 1 and used == started and started[0] in closed
    assert not started[0].alive and _early.take() is None
    # a usage error after an early start: the helper is ended all the same
    started.clear()
    with pytest.raises(SystemExit):
        main(["map", *paths, "--patches", "many"])
    assert len(started) == 1 and started[0] in closed and not started[0].alive
    capsys.readouterr()
