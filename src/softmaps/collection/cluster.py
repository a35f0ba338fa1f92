"""Where a collection runs: an embedded local Dask cluster, an existing scheduler, or serially.

Dask is an optional dependency (``pip install "dask[distributed]"``), imported only here and
only when a collection is computed on a cluster. ``scheduler="serial"`` runs every task in
the calling process, one at a time, without Dask (:class:`SerialClient`): for small
collections, and for tests of the store.
"""
from __future__ import annotations

import logging
import os
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator

from ..errors import ParameterError, SchedulerError

__all__ = ["import_distributed", "Connection", "connect", "total_threads", "SerialClient",
           "SERIAL"]

#: The ``scheduler`` value that runs every task in the calling process.
SERIAL = "serial"


def import_distributed():
    """The ``distributed`` module.

    Returns
    -------
    module

    Raises
    ------
    ParameterError
        Dask is not installed (the message says how to install it).
    """
    try:
        import distributed
    except ImportError:
        raise ParameterError('collections run on Dask: pip install "dask[distributed]"') from None
    return distributed


@dataclass(frozen=True)
class Connection:
    """A client on a cluster.

    Attributes
    ----------
    client : distributed.Client or SerialClient
    description : str
        Where the work runs, for the run's summary.
    startup : float
        Seconds the cluster took to start or to answer.
    as_completed : callable
        Makes an empty ``as_completed`` iterator of the client's futures (``add(future)``,
        ``next()``).
    """

    client: object
    description: str
    startup: float
    as_completed: Callable[[], object]


class _Done:
    """A task run by :class:`SerialClient`: its result, or the exception it raised."""

    def __init__(self, key: str, value=None, error: Exception | None = None) -> None:
        self.key, self._value, self._error = key, value, error
        self.status = "finished" if error is None else "error"

    def result(self):
        if self._error is not None:
            raise self._error
        return self._value

    def exception(self) -> Exception | None:
        return self._error

    def release(self) -> None:
        self._value = None


class _InOrder:
    """``as_completed`` of :class:`SerialClient`: its futures in the order they were added."""

    def __init__(self) -> None:
        self._queue: deque = deque()

    def add(self, fut: _Done) -> None:
        self._queue.append(fut)

    def __iter__(self):
        return self

    def __next__(self) -> _Done:
        if not self._queue:
            raise StopIteration
        return self._queue.popleft()


class SerialClient:
    """The part of ``distributed.Client`` a collection run uses, running tasks in-process.

    A task runs when it is submitted, one at a time; its exception (any ``Exception``) is
    kept in its future, as on a cluster, and futures given as arguments stand for their
    results.
    """

    _count = 0

    def submit(self, fn, *args, key: str | None = None, **_ignored) -> _Done:
        """Run ``fn(*args)`` now.

        Parameters
        ----------
        fn : callable
        *args
            Arguments; futures of this client are replaced by their results.
        key : str, optional
            The task's name.

        Returns
        -------
        future
            ``status`` ``"finished"`` or ``"error"``, ``result()``, ``exception()``.
        """
        SerialClient._count += 1
        key = key or f"task-{SerialClient._count}"
        args = tuple(a.result() if isinstance(a, _Done) else a for a in args)
        try:
            return _Done(key, fn(*args))
        except Exception as exc:  # a task's failure is its future's, as on a cluster
            return _Done(key, error=exc)

    def scatter(self, obj, **_ignored) -> _Done:
        """A future holding ``obj``.

        Parameters
        ----------
        obj : object

        Returns
        -------
        future
        """
        SerialClient._count += 1
        return _Done(f"data-{SerialClient._count}", obj)

    def nthreads(self) -> dict:
        """One thread.

        Returns
        -------
        dict
        """
        return {"serial": 1}

    def cancel(self, futures) -> None:
        """Nothing runs in the background: nothing to cancel.

        Parameters
        ----------
        futures : list
        """

    def close(self) -> None:
        """Nothing to close."""


def _local(distributed, n_workers: int | None, verbose: bool):
    n = n_workers or os.cpu_count() or 1
    cluster = None
    try:
        cluster = distributed.LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True,
            dashboard_address=":0",  # no fixed port
            # a failed task is reported by the run in one line; Dask's own log of it (with
            # the traceback) is shown only on request
            silence_logs=logging.WARNING if verbose else logging.CRITICAL + 1)
        client = distributed.Client(cluster)
    except Exception as exc:  # whatever stops a local cluster from starting
        if cluster is not None:
            cluster.close()
        msg = str(exc).strip().splitlines()
        raise SchedulerError(f"the local Dask cluster of {n} workers did not start "
                             f"({msg[0] if msg else type(exc).__name__}); try fewer "
                             "--workers, or --scheduler serial") from None
    return client, cluster, f"local, {n} workers x 1 thread"


def _remote(distributed, address: str, timeout: float):
    try:
        client = distributed.Client(address, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise SchedulerError(f"cannot reach the Dask scheduler at {address} within "
                             f"{timeout:g} s ({msg}); start one with 'dask scheduler' or "
                             "leave out --scheduler for a local cluster") from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (TimeoutError, OSError):
        client.close()
        raise SchedulerError(f"the Dask scheduler at {address} has no workers (waited "
                             f"{timeout:g} s); start some with 'dask worker {address}'") from None
    nthreads = client.nthreads()
    return client, f"{address}, {len(nthreads)} workers, {sum(nthreads.values())} threads"


@contextmanager
def connect(scheduler, n_workers: int | None, timeout: float,
            verbose: bool = False) -> Iterator[Connection]:
    """Start or reach a cluster for the duration of a ``with`` block.

    Parameters
    ----------
    scheduler : None, str or distributed.Client
        None: start a local cluster of ``n_workers`` single-threaded worker processes;
        ``"serial"``: run every task in this process, without Dask; an address
        (``tcp://host:port``): connect to that scheduler; a client: use it (it is left open).
    n_workers : int or None
        Workers of a local cluster, ``>= 1`` (None: one per CPU).
    timeout : float
        Seconds to wait for the scheduler and for its first worker.
    verbose : bool
        Show the log of a local cluster (a failed task's traceback, worker warnings);
        otherwise it is silent.

    Yields
    ------
    Connection
        The local cluster or the connection is closed on leaving the block.

    Raises
    ------
    SchedulerError
        The local cluster does not start, or the scheduler cannot be reached or has no
        workers.
    ParameterError
        Dask is not installed.
    """
    if isinstance(scheduler, str) and scheduler == SERIAL:
        yield Connection(SerialClient(), "serial (this process, one task at a time)", 0.0,
                         _InOrder)
        return
    distributed = import_distributed()
    t = time.perf_counter()
    cluster = None
    if scheduler is None:
        client, cluster, what = _local(distributed, n_workers, verbose)
    elif isinstance(scheduler, distributed.Client):
        client, what = scheduler, f"client {scheduler.scheduler.address}"
    else:
        client, what = _remote(distributed, str(scheduler), timeout)
    try:
        yield Connection(client, what, time.perf_counter() - t, distributed.as_completed)
    finally:
        if client is not scheduler:  # a client given by the caller stays open
            client.close()
        if cluster is not None:
            cluster.close()


def total_threads(client, default: int) -> int:
    """Threads of the cluster's workers (at least 1).

    Parameters
    ----------
    client : distributed.Client
    default : int
        Returned when the scheduler does not answer (a connection being lost shows up at the
        next result instead).

    Returns
    -------
    int
    """
    try:
        return max(1, sum(client.nthreads().values()))
    except (OSError, TimeoutError):  # CommClosedError is an OSError
        return default
