"""One collection run, driver side: what is current, what to compute, and the event loop.

A run hashes every input, reads the store to find the pairs whose maps are missing, stale or
damaged, preprocesses the shapes they need (one task per shape, unless cached), submits the
pairs whose two shapes are ready (one task per pair, taking the shapes' futures as inputs, so
a shape travels to a worker once rather than once per pair), and writes each map to the store
as soon as it arrives. A pair is claimed in the store before it is submitted, so concurrent
runs on one store split the pairs between them. Every file found unusable on the way is said
(:attr:`Run.notes`) and recomputed.
"""
from __future__ import annotations

import time
import uuid

import numpy as np

from .. import __version__
from ..errors import SoftmapsError
from .cluster import total_threads
from .files import file_signature
from .index import index_entry, sync_index, update_index
from .keys import pair_key, shape_key
from .records import clear_failure, record_failure
from .store import Store
from .tasks import pair_task, preprocess_task

__all__ = ["Run"]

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


class Run:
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
    ``skipped_pairs``, ``failed`` (shapes), ``timings``, ``maps`` (the current ``A`` of
    every pair, ``(N1, N2)``) and ``notes`` (the files found unusable and what was done)
    hold the outcome.
    """

    def __init__(self, store: Store, inputs, wanted, params, pre: dict, prog: dict,
                 report) -> None:
        self.st, self.params, self.pre, self.prog, self.report = store, params, pre, prog, report
        self.inputs = {i.name: i for i in inputs}
        self.wanted = wanted
        self.client = None
        self.ac = None                        # as_completed of the run
        self.keys: dict[str, str] = {}        # shape name -> shape key
        self.shape_futs: dict = {}            # shape name -> future of its compact Shape
        self.ready: set[str] = set()
        self.failed: dict[str, str] = {}      # shape name -> why
        self.maps: dict[tuple[str, str], np.ndarray] = {}
        self.checked: dict = {}               # (s, t) -> Loaded: the map files read
        self.claims: dict[tuple[str, str], int] = {}
        self.pending: list[tuple[str, str]] = []   # to compute, not submitted
        self.deferred: list[tuple[str, str]] = []  # locked by another run
        self.tasks: dict = {}                 # future key -> ("shape", name) | ("pair", s, t)
        self.futures: dict = {}
        self.computed: list[tuple[str, str]] = []
        self.reused: list[tuple[str, str]] = []
        self.failed_pairs: dict[tuple[str, str], str] = {}
        self.skipped_pairs: dict[tuple[str, str], str] = {}
        self.notes: list[str] = []
        self.timings = dict(preprocess=0.0, solve=0.0)
        self.t_pairs: float | None = None
        self.n_todo = 0
        self.nthreads = 1
        self.t_threads = 0.0

    def pkey(self, s: str, t: str) -> str:
        """Key of the map ``s -> t``."""
        return pair_key(self.keys[s], self.keys[t], self.prog)

    def note(self, line: str) -> None:
        """Report a repair (or a file found unusable) and keep it for the result."""
        if line not in self.notes:
            self.notes.append(line)
            self.report(line)

    # -- before the cluster ----------------------------------------------------------------
    def read_map(self, s: str, t: str):
        """The current map ``s -> t`` or None; a damaged file is said (it is recomputed)."""
        loaded = self.st.read_map(s, t, self.pkey(s, t))
        self.checked[(s, t)] = loaded
        if loaded.damaged:
            self.note(f"map {s} -> {t} {loaded.problem}; recomputed")
        return loaded.value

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
            sm = self.read_map(s, t)
            if sm is not None:
                self.reuse(s, t, sm)
            else:
                self.pending.append((s, t))

    def open_store(self, key: dict, recompute: bool) -> None:
        """Create or re-check the store under its lock; repair the manifest from the files.

        Parameters
        ----------
        key : dict
            The store's parameters.
        recompute : bool
            See :meth:`Store.initialise <softmaps.collection.store.Store.initialise>`.
        """
        for line in self.st.initialise(key, recompute=recompute):
            self.note(line)
        for line in sync_index(self.st, self.checked):
            self.note(line)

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
    def run(self, conn) -> None:
        """Compute the pending pairs on a connection's cluster; releases every claim on exit.

        Parameters
        ----------
        conn : Connection
            See :func:`softmaps.collection.cluster.connect`.
        """
        self.client = conn.client
        self.ac = conn.as_completed()
        self.record_failures()
        self.start_shapes()
        self.nthreads = total_threads(self.client, 1)
        self.t_threads = time.monotonic()
        try:
            self.loop()
        finally:
            self.release_all()
        for s, t in self.pending + self.deferred:  # cannot happen; never lose a pair silently
            self.failed_pairs[(s, t)] = "not computed (its shapes never became ready)"
        if self.computed:
            for line in sync_index(self.st, self.checked):
                self.note(line)

    def start_shapes(self) -> None:
        """Scatter the cached shapes the pending pairs need; submit the others' preprocessing."""
        needed = {n for pair in self.pending for n in pair} - set(self.failed)
        cached = 0
        for name in sorted(needed):
            loaded = self.st.read_shape(name, self.keys[name])
            if loaded.damaged:
                self.note(f"cached shape {name} {loaded.problem}; preprocessed again")
            if loaded.value is not None:
                self.shape_futs[name] = self.client.scatter(loaded.value, hash=False)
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
        sm = self.read_map(s, t)  # another run may have finished it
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
            sm = self.st.write_map(s, t, fut.result(), self.pkey(s, t), self.provenance(s, t))
            # indexed under the claim: a map file whose pair is not claimed is indexed, or
            # was left by a run killed in between
            sig = file_signature(self.st.map_path(s, t))
            update_index(self.st, {(s, t): index_entry(self.st, s, t, sm, sig)})
        finally:
            Store.release(fd)
        self.maps[(s, t)] = sm.A
        self.computed.append((s, t))
        task = float(sm.timings.get("task", sm.timings.get("solve", 0.0)))
        self.timings["solve"] += task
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
