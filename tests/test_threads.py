"""Pieces of work side by side in threads (softmaps._threads)."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from softmaps._threads import Beside, side_by_side, workers


def test_workers_are_the_budget_capped_by_the_tasks():
    assert workers(1, 5) == 1
    assert workers(2, 5) == 2
    assert workers(4, 3) == 3
    assert workers(2, 0) == 1
    assert 1 <= workers(None, 2) <= 2


@pytest.mark.parametrize("n_threads", [1, 2, None])
def test_side_by_side_returns_the_results_in_the_tasks_order(n_threads):
    rng = np.random.default_rng(0)
    mats = [rng.standard_normal((200, 200)) for _ in range(5)]
    tasks = [lambda M=M: np.linalg.solve(M @ M.T + np.eye(200), M[:, 0]) for M in mats]
    got = side_by_side(tasks, n_threads)
    for M, x in zip(mats, got):
        np.testing.assert_array_equal(x, np.linalg.solve(M @ M.T + np.eye(200), M[:, 0]))


def test_side_by_side_runs_in_other_threads_only_with_a_budget():
    def name():
        return threading.current_thread() is threading.main_thread()

    assert side_by_side([name, name], 1) == [True, True]
    assert side_by_side([name, name], 2) == [False, False]


def test_side_by_side_raises_the_first_failing_tasks_error_after_running_all():
    ran = []

    def ok():
        ran.append(1)
        return 1

    def bad(msg):
        def f():
            raise ValueError(msg)
        return f

    for n in (1, 2):
        ran.clear()
        with pytest.raises(ValueError, match="first"):
            side_by_side([ok, bad("first"), bad("second"), ok], n)
        if n == 2:
            assert len(ran) == 2


def test_beside_without_a_spare_thread_runs_the_task_when_asked_and_once():
    calls = []

    def task():
        calls.append(threading.current_thread() is threading.main_thread())
        return 42

    b = Beside(task, 1)
    assert calls == []
    assert b.result() == 42 and b.result() == 42
    assert calls == [True]
    b.wait()
    never = Beside(task, 1)
    never.wait()
    assert calls == [True]


def test_beside_with_a_spare_thread_starts_at_once_and_keeps_its_error():
    started = threading.Event()

    def task():
        started.set()
        return threading.current_thread() is threading.main_thread()

    b = Beside(task, 2)
    assert started.wait(10)
    assert b.result() is False

    def bad():
        raise KeyError("boom")

    e = Beside(bad, 2)
    e.wait()
    with pytest.raises(KeyError, match="boom"):
        e.result()
    with pytest.raises(KeyError, match="boom"):
        Beside(bad, 1).result()
