"""The Dask cluster of a collection run: an embedded local one, or an existing scheduler.

Dask is an optional dependency (``pip install "dask[distributed]"``), imported only here and
only when a collection is computed.
"""
from __future__ import annotations

import logging
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator

from ..errors import ParameterError, SchedulerError

__all__ = ["import_distributed", "Connection", "connect", "total_threads"]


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
    client : distributed.Client
    description : str
        Where the work runs, for the run's summary.
    startup : float
        Seconds the cluster took to start or to answer.
    """

    client: object
    description: str
    startup: float


def _local(distributed, n_workers: int | None):
    n = n_workers or os.cpu_count() or 1
    cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                       dashboard_address=":0",  # no fixed port
                                       silence_logs=logging.ERROR)
    return distributed.Client(cluster), cluster, f"local, {n} workers x 1 thread"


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
def connect(scheduler, n_workers: int | None, timeout: float) -> Iterator[Connection]:
    """Start or reach a cluster for the duration of a ``with`` block.

    Parameters
    ----------
    scheduler : None, str or distributed.Client
        None: start a local cluster of ``n_workers`` single-threaded worker processes; an
        address (``tcp://host:port``): connect to that scheduler; a client: use it (it is
        left open).
    n_workers : int or None
        Workers of a local cluster, ``>= 1`` (None: one per CPU).
    timeout : float
        Seconds to wait for the scheduler and for its first worker.

    Yields
    ------
    Connection
        The local cluster or the connection is closed on leaving the block.

    Raises
    ------
    SchedulerError
        The scheduler cannot be reached or has no workers.
    ParameterError
        Dask is not installed.
    """
    distributed = import_distributed()
    t = time.perf_counter()
    cluster = None
    if scheduler is None:
        client, cluster, what = _local(distributed, n_workers)
    elif isinstance(scheduler, distributed.Client):
        client, what = scheduler, f"client {scheduler.scheduler.address}"
    else:
        client, what = _remote(distributed, str(scheduler), timeout)
    try:
        yield Connection(client, what, time.perf_counter() - t)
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
