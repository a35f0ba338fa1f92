"""The run of a collection: :func:`compute_collection`.

A run hashes every input, finds in the store the pairs whose maps are missing, stale or
damaged, computes them on a cluster (see :mod:`softmaps.collection.schedule` for the loop), and
finally computes the collection bases. Every file of the store found unusable on the way is
recomputed and said, in the progress and in the result's ``notes``.
"""
from __future__ import annotations

import os
import time
from typing import Sequence

from .._progress import Progress, ProgressLike
from ..gemd import DEFAULT_GARBAGE_FACTOR
from ..params import (DEFAULT_LAMBDA_SCALE, DEFAULT_N_DESCRIPTOR, DEFAULT_N_EIGS,
                      DEFAULT_PHI_MODE, DEFAULT_SOLVER, DEFAULT_TIME_LIMIT, MapParams,
                      resolve_params)
from ..program import DEFAULT_BETA
from ..validate import check_bool, check_int, check_positive
from .cluster import connect
from .inputs import read_inputs, read_pairs
from .keys import cache_params
from .outputs import compute_bases
from .result import CollectionResult
from .schedule import Run
from .store import Store

__all__ = ["compute_collection"]


# -- the whole run ----------------------------------------------------------------------------
def compute_collection(
    shapes: Sequence,
    store: str | os.PathLike,
    n_patches: int | None = None,
    *,
    pairs="all",
    include_self: bool = False,
    scheduler=None,
    n_workers: int | None = None,
    solver: str = DEFAULT_SOLVER,
    seed: int = 0,
    lam: float | None = None,
    lambda_scale: float = DEFAULT_LAMBDA_SCALE,
    beta: float = DEFAULT_BETA,
    garbage_factor: float = DEFAULT_GARBAGE_FACTOR,
    n_eigs: int = DEFAULT_N_EIGS,
    descriptor: str = "wks",
    n_descriptor: int = DEFAULT_N_DESCRIPTOR,
    phi_mode: str = DEFAULT_PHI_MODE,
    keep_largest: bool = False,
    time_limit: float = DEFAULT_TIME_LIMIT,
    params: MapParams | None = None,
    recompute: bool = False,
    connect_timeout: float = 5.0,
    bases: bool = True,
    dry_run: bool = False,
    progress: ProgressLike = False,
    verbose: bool = False,
) -> CollectionResult:
    """Soft maps of the requested ordered pairs of ``shapes``, computed on Dask into ``store``.

    Parameters
    ----------
    shapes : sequence of path-like or Mesh
        Mesh files, folders of mesh files, or meshes. Each shape is named by its file stem
        (unique); a shape that cannot be read or fails validation is reported, recorded in
        the store and skipped with its pairs.
    store : path-like
        Store folder (created if absent). Results already there with the same inputs and
        parameters are reused; a store made with other parameters is refused unless
        ``recompute``.
    n_patches : int, optional
        Patches per shape (default: the solver's, see
        :meth:`softmaps.params.MapParams.resolved_patches`).
    pairs : "all", sequence of (str, str), or path-like
        See :func:`~softmaps.collection.read_pairs`. The map of pair ``(s, t)`` has the
        source ``s``'s patches as rows.
    include_self : bool
        With ``pairs="all"``, also compute the self maps (left out of the bases anyway).
    scheduler : str or distributed.Client, optional
        Address of a running Dask scheduler (``tcp://host:port``) or a client; None starts a
        local cluster of ``n_workers`` single-threaded worker processes; ``"serial"`` runs
        every task in this process, one at a time, without Dask.
    n_workers : int, optional
        Workers of the local cluster, ``>= 1`` (default: one per CPU).
    solver, seed, lam, lambda_scale, beta, garbage_factor, n_eigs, descriptor, n_descriptor,
    phi_mode, keep_largest, time_limit
        As in :class:`softmaps.params.MapParams`.
    params : MapParams, optional
        All of the above (and ``n_patches``) in one object; the keywords must then be left at
        their defaults. Its ``n_threads`` is not used: the pair tasks run the fast solver on
        one thread each. The refinement (``refine``, ``refine_method``, ``refine_weight``)
        is set here only; by default a map gets the rounds :func:`softmaps.soft_map` would
        give it (one spectral round at a lambda that follows lambda*), three to four times the
        unrefined map's cost, and ``refine=0`` keeps the maps unrefined.
    recompute : bool
        Accept a store made with other parameters (or another format): its results are
        recomputed with the new ones, file by file.
    connect_timeout : float
        Seconds to wait for the scheduler and for its first worker, ``> 0``.
    bases : bool
        Compute the collection bases into ``bases.npz`` at the end.
    dry_run : bool
        Only find what is current and what would be computed (``result.pending``); start no
        cluster and write nothing.
    progress : bool or callable
        Progress lines (pairs done, rate, time left, files of the store found unusable) on
        stderr, or to a callable.
    verbose : bool
        Show the local cluster's own log (a failed task's traceback); by default a failure
        is one line of the progress and of the result.

    Returns
    -------
    CollectionResult

    Raises
    ------
    SchedulerError
        Unreachable scheduler, or a local cluster that does not start (before any work is
        done).
    StoreError
        The store is foreign, of another format, or made with other parameters (checked
        again under the store's lock before anything is written), or holds a symbolic link
        where it writes into a folder or takes a lock.
    ParameterError
        Bad parameters, unknown solver, unknown shapes in ``pairs``, or both ``params`` and
        a map keyword away from its default.
    """
    t_start = time.perf_counter()
    report = Progress(progress)
    params = resolve_params(params, dict(
        n_patches=n_patches, solver=solver, seed=seed, lam=lam, lambda_scale=lambda_scale,
        beta=beta, garbage_factor=garbage_factor, n_eigs=n_eigs, descriptor=descriptor,
        n_descriptor=n_descriptor, phi_mode=phi_mode, keep_largest=keep_largest,
        time_limit=time_limit))
    # one solver thread per task: the cluster's workers are its parallelism; the pair tasks
    # recompute what a spectral round needs from the compact shapes
    params = params.replace(n_patches=params.resolved_patches(), n_threads=1,
                            refine=params.resolved_refine(True, True))
    if n_workers is not None:
        n_workers = check_int("n_workers", n_workers, 1)
    connect_timeout = check_positive("connect_timeout", connect_timeout)
    for name, flag in (("include_self", include_self), ("recompute", recompute),
                       ("bases", bases), ("dry_run", dry_run), ("verbose", verbose)):
        check_bool(name, flag)
    pre, prog = cache_params(params)
    key = dict(pre, **prog)

    inputs = read_inputs(shapes)
    names = [i.name for i in inputs]
    wanted = read_pairs(pairs, names, include_self)
    st = Store(store)
    st.check_compatible(key, recompute=recompute)  # refuse before any work
    run = Run(st, inputs, wanted, params, pre, prog, report)
    run.prepare()  # what is current, what is missing (no cluster needed)
    pending = list(run.pending)
    startup, cluster, bases_path = 0.0, "none (dry run)", None
    if not dry_run and run.pending:
        with connect(scheduler, n_workers, connect_timeout, verbose) as conn:
            startup, cluster = conn.startup, conn.description
            run.open_store(key, recompute)
            report(f"cluster {cluster} (ready in {startup:.1f} s)")
            run.run(conn)
    elif not dry_run:
        cluster = "none needed"
        run.open_store(key, recompute)
        run.record_failures()
    if bases and not dry_run:
        bases_path = compute_bases(st, run.maps, key, report)
    return CollectionResult(
        store=st.root, shapes=[n for n in names if n not in run.failed],
        failed_shapes=dict(run.failed), pairs=wanted, computed=run.computed,
        reused=run.reused, failed_pairs=run.failed_pairs, skipped_pairs=run.skipped_pairs,
        elapsed=time.perf_counter() - t_start, timings=dict(run.timings, startup=startup),
        bases=bases_path, cluster=cluster, pending=pending, notes=list(run.notes))
