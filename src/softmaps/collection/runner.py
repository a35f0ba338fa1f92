"""The run of a collection: what is current, what to compute, and the loop that schedules it.

A run hashes every input, reads the store to find the pairs whose maps are missing or stale,
preprocesses the shapes they need (one task per shape, unless cached), submits the pairs whose
two shapes are ready (one task per pair, taking the shapes' futures as inputs, so a shape
travels to a worker once rather than once per pair), writes each map to the store as soon as it
arrives, and finally computes the collection bases. A pair is claimed in the store before it is
submitted, so concurrent runs on one store split the pairs between them.
"""
from __future__ import annotations

import os
import time
import uuid
from typing import Sequence

import numpy as np

from .. import __version__
from .._progress import Progress, ProgressLike
from ..errors import SoftmapsError
from ..gemd import DEFAULT_GARBAGE_FACTOR
from ..params import (DEFAULT_LAMBDA_SCALE, DEFAULT_N_DESCRIPTOR, DEFAULT_N_EIGS,
                      DEFAULT_PHI_MODE, DEFAULT_SOLVER, DEFAULT_TIME_LIMIT, MapParams,
                      resolve_params)
from ..program import DEFAULT_BETA
from ..validate import check_bool, check_int, check_positive
from .cluster import connect, import_distributed, total_threads
from .inputs import read_inputs, read_pairs
from .keys import cache_params, pair_key, shape_key
from .records import clear_failure, record_failure, update_index
from .result import CollectionResult
from .outputs import compute_bases
from .store import Store
from .tasks import pair_task, preprocess_task

__all__ = ["compute_collection"]

#: Seconds between two looks at the cluster's size (workers may come and go).
_RESIZE_EVERY = 10.0
#: Seconds between two looks at the pairs another run holds.
_DEFERRED_POLL = 0.5


def _format_seconds(s: float) -> str:
    """``"1h02m"``, ``"3m05s"``, ``"42s"``, or ``"?"`` when not finite."""
    if not np.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else (
        f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")


def _first_line(exc: BaseException) -> str:
    """One-line message of a task's error (prefixed by its type unless it is the package's)."""
    msg = str(exc).strip().splitlines()
    text = msg[0] if msg else ""
    return text if isinstance(exc, SoftmapsError) else f"{type(exc).__name__}: {text}"


class _Run:
    """One collection run, driver side: its bookkeeping and its event loop.

    Parameters
    ----------
    store : Store
    inputs : list of ShapeInput
    wanted : list of (str, str)
        The requested pairs.
    params : MapParams
        With ``n_patches`` resolved.
    pre, prog : dict
        The preprocessing and program parts of the cache key (see
        :func:`softmaps.collection.keys.cache_params`).
    report : callable
        Takes one progress line.

    Notes
    -----
    After :meth:`prepare` and :meth:`run`, ``computed``, ``reused``, ``failed_pairs``,
    ``skipped_pairs``, ``failed`` (shapes), ``timings`` and ``maps`` (the current ``A`` of
    every pair, ``(N1, N2)``) hold the outcome.
    """

    def __init__(self, store: Store, inputs, wanted, params, pre: dict, prog: dict,
                 report) -> None:
        self.st, self.params, self.pre, self.prog, self.report = store, params, pre, prog, report
        self.inputs = {i.name: i for i in inputs}
        self.wanted = wanted
        self.client = None
        self.ac = None                        # distributed.as_completed of the run
        self.keys: dict[str, str] = {}        # shape name -> shape key
        self.shape_futs: dict = {}            # shape name -> future of its compact Shape
        self.ready: set[str] = set()
        self.failed: dict[str, str] = {}      # shape name -> why
        self.maps: dict[tuple[str, str], np.ndarray] = {}
        self.claims: dict[tuple[str, str], int] = {}
        self.pending: list[tuple[str, str]] = []   # to compute, not submitted
        self.deferred: list[tuple[str, str]] = []  # locked by another run
        self.tasks: dict = {}                 # future key -> ("shape", name) | ("pair", s, t)
        self.futures: dict = {}
        self.computed: list[tuple[str, str]] = []
        self.reused: list[tuple[str, str]] = []
        self.failed_pairs: dict[tuple[str, str], str] = {}
        self.skipped_pairs: dict[tuple[str, str], str] = {}
        self.timings = dict(preprocess=0.0, solve=0.0)
        self.t_pairs: float | None = None
        self.n_todo = 0
        self.nthreads = 1
        self.t_threads = 0.0

    def pkey(self, s: str, t: str) -> str:
        """Key of the map ``s -> t``."""
        return pair_key(self.keys[s], self.keys[t], self.prog)

    # -- before the cluster ----------------------------------------------------------------
    def prepare(self) -> None:
        """Keys of the inputs and the pairs still to compute (reads the store, writes nothing)."""
        for name, inp in self.inputs.items():
            if inp.error is not None:
                self.failed[name] = inp.error
            else:
                self.keys[name] = shape_key(inp.sha256, inp.source, self.pre)
        for s, t in self.wanted:
            if s in self.failed or t in self.failed:
                self.skip(s, t)
                continue
            sm = self.st.load_map(s, t, self.pkey(s, t))
            if sm is not None:
                self.reuse(s, t, sm)
            else:
                self.pending.append((s, t))

    def record_failures(self) -> None:
        """Write the failure records of the shapes that could not be read."""
        for name, msg in list(self.failed.items()):
            self.fail_shape(name, msg)

    # -- bookkeeping -----------------------------------------------------------------------
    def reuse(self, s: str, t: str, sm) -> None:
        """Count ``s -> t`` as current, with its stored map."""
        self.reused.append((s, t))
        self.maps[(s, t)] = sm.A

    def fail_shape(self, name: str, msg: str) -> None:
        """Record and report the failure of a shape (its pairs are skipped)."""
        self.failed[name] = msg
        inp = self.inputs[name]
        record_failure(self.st, name, dict(error=msg, input=inp.source, sha256=inp.sha256,
                                           params=self.pre))
        self.report(f"shape {name} FAILED and is skipped: {msg}")

    def skip(self, s: str, t: str) -> None:
        """Leave out a pair one of whose shapes failed."""
        bad = s if s in self.failed else t
        self.skipped_pairs[(s, t)] = f"shape {bad} failed"

    def in_flight(self) -> int:
        """Pairs submitted and not yet done."""
        return sum(1 for w in self.tasks.values() if w[0] == "pair")

    def window(self) -> int:
        """How many pairs may be in flight: enough to keep every worker thread busy."""
        if time.monotonic() - self.t_threads > _RESIZE_EVERY:
            self.nthreads = total_threads(self.client, self.nthreads)
            self.t_threads = time.monotonic()
        return 2 * self.nthreads + 1

    def track(self, fut, what) -> None:
        """Wait for ``fut``, a shape's or a pair's task."""
        self.tasks[fut.key] = what
        self.futures[fut.key] = fut
        self.ac.add(fut)

    # -- on the cluster --------------------------------------------------------------------
    def run(self, client) -> None:
        """Compute the pending pairs on ``client``'s cluster; releases every claim on exit."""
        self.client = client
        self.ac = import_distributed().as_completed()
        self.record_failures()
        self.start_shapes()
        self.nthreads = total_threads(client, 1)
        self.t_threads = time.monotonic()
        try:
            self.loop()
        finally:
            self.release_all()
        for s, t in self.pending + self.deferred:  # cannot happen; never lose a pair silently
            self.failed_pairs[(s, t)] = "not computed (its shapes never became ready)"
        if self.computed:
            update_index(self.st, {})  # drop entries of vanished files

    def start_shapes(self) -> None:
        """Scatter the cached shapes the pending pairs need; submit the others' preprocessing."""
        needed = {n for pair in self.pending for n in pair} - set(self.failed)
        cached = 0
        for name in sorted(needed):
            shape = self.st.load_shape(name, self.keys[name])
            if shape is not None:
                self.shape_futs[name] = self.client.scatter(shape, hash=False)
                self.ready.add(name)
                clear_failure(self.st, name)
                cached += 1
            else:
                fut = self.client.submit(preprocess_task, self.inputs[name].payload,
                                         self.params, key=f"preprocess-{name}-{uuid.uuid4().hex[:8]}",
                                         pure=False, priority=10)
                self.track(fut, ("shape", name))
        self.n_todo = len(self.pending)
        self.report(f"{len(self.inputs)} shapes ({cached} cached, {len(needed) - cached} to "
                    f"preprocess), {len(self.wanted)} pairs ({len(self.reused)} current in "
                    f"the store, {len(self.pending)} to compute)")

    def release_all(self) -> None:
        """Drop this run's claims and cancel what is still on the cluster."""
        for fd in self.claims.values():
            Store.release(fd)
        self.claims.clear()
        left = list(self.futures.values()) + list(self.shape_futs.values())
        if left:
            try:
                self.client.cancel(left)
            except (OSError, TimeoutError):  # the scheduler is gone: nothing left to cancel
                pass

    def fill(self) -> None:
        """Submit pairs whose shapes are ready, up to the window, claiming each."""
        keep = []
        for s, t in self.pending:
            if s in self.failed or t in self.failed:
                self.skip(s, t)
            elif self.in_flight() >= self.window() or not (s in self.ready and t in self.ready):
                keep.append((s, t))
            else:
                self.submit_pair(s, t)
        self.pending = keep

    def submit_pair(self, s: str, t: str) -> None:
        """Claim ``s -> t`` and submit its task, unless another run holds or finished it."""
        fd = self.st.claim(s, t)
        if fd is None:
            self.deferred.append((s, t))
            return
        sm = self.st.load_map(s, t, self.pkey(s, t))  # another run may have finished it
        if sm is not None:
            Store.release(fd)
            self.reuse(s, t, sm)
            self.n_todo -= 1
            return
        self.claims[(s, t)] = fd
        if self.t_pairs is None:
            self.t_pairs = time.perf_counter()
        fut = self.client.submit(pair_task, self.shape_futs[s], self.shape_futs[t], self.params,
                                 key=f"softmap-{s}-{t}-{uuid.uuid4().hex[:8]}", pure=False)
        self.track(fut, ("pair", s, t))

    def retry_deferred(self) -> None:
        """Put the pairs held by other runs back in the queue (their claims may be free)."""
        self.pending.extend(self.deferred)
        self.deferred = []

    def loop(self) -> None:
        """Until every pair is done: fill the window, wait for a result, handle it."""
        waiting_msg = False
        while True:
            self.fill()
            if not self.futures:
                if not self.deferred:
                    return
                if not waiting_msg:
                    self.report(f"waiting for {len(self.deferred)} pairs being computed by "
                                "another run on this store")
                    waiting_msg = True
                time.sleep(_DEFERRED_POLL)
                self.retry_deferred()
                continue
            fut = next(self.ac)
            what = self.tasks.pop(fut.key)
            self.futures.pop(fut.key, None)
            if what[0] == "shape":
                self.shape_done(what[1], fut)
            else:
                self.pair_done(what[1], what[2], fut)
                fut.release()
            self.retry_deferred()

    def shape_done(self, name: str, fut) -> None:
        """Cache a preprocessed shape (or record its failure); its pairs may go."""
        if fut.status != "finished":
            exc = fut.exception()
            fut.release()
            self.fail_shape(name, _first_line(exc))
            return
        shape = fut.result()
        inp = self.inputs[name]
        self.st.save_shape(name, shape, self.keys[name],
                           dict(input=inp.source, sha256=inp.sha256, softmaps=__version__))
        clear_failure(self.st, name)
        self.shape_futs[name] = fut  # stays on the cluster as the input of its pairs
        self.ready.add(name)
        secs = float(shape.timings.get("total", 0.0))
        self.timings["preprocess"] += secs
        self.report(f"shape {name} preprocessed ({shape.mesh.n_vertices} vertices, "
                    f"{shape.patches.n_patches} patches, {secs:.1f} s)")

    def pair_done(self, s: str, t: str, fut) -> None:
        """Store a computed map and its index entry (or record its failure); drop the claim."""
        fd = self.claims.pop((s, t), None)
        try:
            if fut.status != "finished":
                msg = _first_line(fut.exception())
                self.failed_pairs[(s, t)] = msg
                record_failure(self.st, (s, t), dict(error=msg, key=self.pkey(s, t),
                                                     params=self.prog))
                self.report(f"pair {s} -> {t} FAILED: {msg}")
                return
            sm = fut.result()
            path = self.st.save_map(s, t, sm, self.pkey(s, t), self.provenance(s, t))
        finally:
            Store.release(fd)
        self.maps[(s, t)] = sm.A
        self.computed.append((s, t))
        solve = float(sm.timings.get("solve", 0.0))
        task = float(sm.timings.get("task", solve))
        self.timings["solve"] += task
        update_index(self.st, {(s, t): dict(
            file=str(path.relative_to(self.st.root)), key=self.pkey(s, t), lambda_=sm.lambda_,
            E_s=sm.E_s, sharpness_ratio=sm.sharpness_ratio, status=sm.status,
            solver=sm.solver, solve_s=solve, time=time.time())})
        self.report_pair(s, t, task, sm.status)

    def provenance(self, s: str, t: str) -> dict:
        """What a stored map records of its inputs and parameters."""
        def side(name):  # the input a shape was read from
            inp = self.inputs[name]
            return dict(path=inp.source, sha256=inp.sha256, key=self.keys[name])

        return dict(params=dict(self.pre, **self.prog), time_limit=self.params.time_limit,
                    source_input=side(s), target_input=side(t))

    def report_pair(self, s: str, t: str, task: float, status: str) -> None:
        """The progress line of a finished pair: count, rate, time left."""
        done = len(self.computed)
        elapsed = time.perf_counter() - (self.t_pairs or time.perf_counter())
        rate = done / elapsed if elapsed > 0 else float("nan")
        left = max(self.n_todo - done - len(self.failed_pairs), 0)
        note = "" if status == "optimal" else f", {status}"
        self.report(f"pair {s} -> {t} done ({task:.1f} s{note}) | {done}/{self.n_todo} "
                    f"pairs, {rate * 60:.1f} pairs/min, ~{_format_seconds(left / rate)} left")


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
        local cluster of ``n_workers`` single-threaded worker processes.
    n_workers : int, optional
        Workers of the local cluster, ``>= 1`` (default: one per CPU).
    solver, seed, lam, lambda_scale, beta, garbage_factor, n_eigs, descriptor, n_descriptor,
    phi_mode, keep_largest, time_limit
        As in :class:`softmaps.params.MapParams`.
    params : MapParams, optional
        All of the above (and ``n_patches``) in one object; the keywords must then be left at
        their defaults. Its ``n_threads`` is not used: the pair tasks run the fast solver on
        one thread each.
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
        Progress lines (pairs done, rate, time left) on stderr, or to a callable.

    Returns
    -------
    CollectionResult

    Raises
    ------
    SchedulerError
        Unreachable scheduler (before any work is done).
    StoreError
        The store is foreign, of another format, or made with other parameters.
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
    # one solver thread per task: the cluster's workers are its parallelism
    params = params.replace(n_patches=params.resolved_patches(), n_threads=1)
    if n_workers is not None:
        n_workers = check_int("n_workers", n_workers, 1)
    connect_timeout = check_positive("connect_timeout", connect_timeout)
    for name, flag in (("include_self", include_self), ("recompute", recompute),
                       ("bases", bases), ("dry_run", dry_run)):
        check_bool(name, flag)
    pre, prog = cache_params(params)
    key = dict(pre, **prog)

    inputs = read_inputs(shapes)
    names = [i.name for i in inputs]
    wanted = read_pairs(pairs, names, include_self)
    st = Store(store)
    st.check_compatible(key, recompute=recompute)  # refuse before any work
    run = _Run(st, inputs, wanted, params, pre, prog, report)
    run.prepare()  # what is current, what is missing (no cluster needed)
    pending = list(run.pending)
    startup, cluster, bases_path = 0.0, "none (dry run)", None
    if not dry_run and run.pending:
        with connect(scheduler, n_workers, connect_timeout) as conn:
            startup, cluster = conn.startup, conn.description
            st.initialise(key)
            report(f"cluster {cluster} (ready in {startup:.1f} s)")
            run.run(conn.client)
    elif not dry_run:
        cluster = "none needed"
        st.initialise(key)
        run.record_failures()
    if bases and not dry_run:
        bases_path = compute_bases(st, run.maps, key, report)
    return CollectionResult(
        store=st.root, shapes=[n for n in names if n not in run.failed],
        failed_shapes=dict(run.failed), pairs=wanted, computed=run.computed,
        reused=run.reused, failed_pairs=run.failed_pairs, skipped_pairs=run.skipped_pairs,
        elapsed=time.perf_counter() - t_start, timings=dict(run.timings, startup=startup),
        bases=bases_path, cluster=cluster, pending=pending)
