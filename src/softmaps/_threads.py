"""Independent pieces of dense work side by side in threads.

NumPy's matrix products, least squares and large reductions release the GIL, so two such
pieces on two cores take about the time of one. Each piece computes exactly what it
computes alone (under the caller's BLAS limit its products stay in its own thread), so the
results do not depend on the number of threads.
"""
from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any


def usable_cores() -> int:
    """Cores this process may run on (its affinity mask where the OS has one).

    Returns
    -------
    int
        At least 1.
    """
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def workers(n_threads: int | None, n_tasks: int) -> int:
    """Threads for ``n_tasks`` pieces of work given a thread budget.

    Parameters
    ----------
    n_threads : int or None
        The budget (``>= 1``); None: the cores this process may run on
        (:func:`usable_cores`).
    n_tasks : int

    Returns
    -------
    int
        ``>= 1`` and at most ``n_tasks`` (1 when there is nothing to run).
    """
    budget = usable_cores() if n_threads is None else int(n_threads)
    return max(1, min(budget, n_tasks))


def side_by_side(tasks: Sequence[Callable[[], Any]], n_threads: int | None = 1) -> list:
    """The results of ``tasks``, in their order, up to ``n_threads`` of them at a time.

    Parameters
    ----------
    tasks : sequence of callables
        Functions of no arguments that share no mutable state.
    n_threads : int or None
        Thread budget (see :func:`workers`); 1 runs the tasks one after another in the
        calling thread.

    Returns
    -------
    list
        ``[task() for task in tasks]``.

    Raises
    ------
    Exception
        The first failing task's exception, in the tasks' order (the others are run to
        their end first).
    """
    n = workers(n_threads, len(tasks))
    if n == 1:
        return [task() for task in tasks]
    with ThreadPoolExecutor(max_workers=n) as pool:
        futures = [pool.submit(task) for task in tasks]
        return [f.result() for f in futures]


class Beside:
    """One piece of work started in a thread of its own when the budget allows it.

    ``Beside(task, n_threads)`` starts ``task`` in a daemon thread when ``n_threads`` leaves
    room for a second one (more than one thread, or None); :meth:`result` waits for it, or,
    when it was not started, runs it then in the calling thread. Either way the result is
    ``task()``, computed once; a result never asked for costs only the thread's time.

    Parameters
    ----------
    task : callable
        A function of no arguments.
    n_threads : int or None
        Thread budget of the caller (see :func:`workers`).
    """

    def __init__(self, task: Callable[[], Any], n_threads: int | None) -> None:
        self._task: Callable[[], Any] | None = task
        self._value: Any = None
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        if workers(n_threads, 2) > 1:
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()

    def _run(self) -> None:
        task, self._task = self._task, None
        try:
            self._value = task()
        except BaseException as exc:  # noqa: BLE001 - raised again by result()
            self._error = exc

    def wait(self) -> None:
        """Wait for a started task to end (its errors kept for :meth:`result`)."""
        if self._thread is not None:
            self._thread.join()

    def result(self) -> Any:
        """``task()``: waited for, or computed now.

        Returns
        -------
        object

        Raises
        ------
        Exception
            The task's exception.
        """
        self.wait()
        if self._thread is None and self._task is not None:
            self._run()
        if self._error is not None:
            raise self._error
        return self._value
