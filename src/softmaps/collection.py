"""Soft maps between all pairs of a shape collection, on Dask, into a resumable store (§5.2).

:func:`compute_collection` preprocesses every shape once (one task per shape, cached in the
store), computes the soft map of every requested ordered pair (one task per pair, taking the two
shapes' futures as inputs, so a shape travels to a worker once rather than once per pair),
writes each map to the store as soon as it arrives, and finally computes the collection bases
(:func:`softmaps.analysis.collection_bases`) into ``bases.npz``.

The work runs on ``dask.distributed``: an embedded local cluster sized to this machine by
default, or an existing cluster given by its scheduler address. Dask is imported only when a
collection is computed (it is an optional dependency: ``pip install "dask[distributed]"``).

The store (:mod:`softmaps.collection_store`) is fault tolerant: each map is written atomically
with a key hashing its inputs and parameters, so killing a run loses at most the pairs in flight,
rerunning computes only what is missing or stale, and concurrent runs on one store split the
pairs between them through per-pair locks.

Direction: the map of pair ``(s, t)`` has the source ``s``'s patches as rows (axis 0).
"""
from __future__ import annotations

import logging
import os
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from . import __version__
from ._progress import Progress, ProgressLike
from .collection_store import (SHAPE_FORMAT, STORE_FORMAT, Store, StoreError, check_name,
                               compact_shape, digest, file_sha256)
from .errors import ParameterError, SoftmapsError
from .gemd import DEFAULT_GARBAGE_FACTOR
from .mesh import SUPPORTED_FORMATS, Mesh
from .program import DEFAULT_BETA
from .softmap import DEFAULT_SOLVER

__all__ = ["compute_collection", "CollectionResult", "SchedulerError", "StoreError",
           "read_pairs", "load_collection_maps"]


class SchedulerError(SoftmapsError, ConnectionError):
    """The Dask scheduler cannot be reached, or has no workers."""


# -- inputs ---------------------------------------------------------------------------------
@dataclass
class _Input:
    name: str
    source: str            # path or "<mesh>" for a Mesh object
    sha256: str | None     # of the file's bytes (or of V, F for a Mesh)
    payload: object        # (file name, bytes) or a Mesh
    error: str | None = None


def _expand_shapes(shapes: Iterable) -> list:
    out = []
    for s in shapes:
        if isinstance(s, (str, os.PathLike)) and Path(s).is_dir():
            found = sorted(p for p in Path(s).iterdir()
                           if p.is_file() and p.suffix.lower() in SUPPORTED_FORMATS)
            if not found:
                raise ParameterError(f"no mesh files ({', '.join(SUPPORTED_FORMATS)}) in {s}")
            out.extend(found)
        else:
            out.append(s)
    return out


def _read_inputs(shapes: Sequence) -> list[_Input]:
    inputs, seen = [], {}
    for s in _expand_shapes(shapes):
        if isinstance(s, Mesh):
            name = check_name(Path(s.name).stem or "mesh")
            h = file_sha256(np.ascontiguousarray(s.V).tobytes()
                            + np.ascontiguousarray(s.F, dtype=np.int64).tobytes())
            inp = _Input(name, "<mesh>", h, s)
        elif isinstance(s, (str, os.PathLike)):
            path = Path(s)
            name = check_name(path.stem)
            try:
                data = path.read_bytes()
                inp = _Input(name, str(path), file_sha256(data), (path.name, data))
            except OSError as exc:
                inp = _Input(name, str(path), None, None,
                             error=f"cannot read {path}: {exc.strerror or exc}")
        else:
            raise ParameterError(f"a shape is a mesh file path or a Mesh, got {type(s).__name__}")
        if name in seen:
            raise ParameterError(f"two shapes are named {name!r} ({seen[name]} and "
                                 f"{inp.source}); shape names (file stems) must be unique")
        seen[name] = inp.source
        inputs.append(inp)
    if len(inputs) < 1:
        raise ParameterError("no shapes given")
    return inputs


def read_pairs(spec, names: Sequence[str], include_self: bool = False) -> list[tuple[str, str]]:
    """The ordered pairs to compute.

    ``spec`` is ``"all"`` (every ordered pair of distinct shapes, plus self maps when
    ``include_self``), a list of ``(source, target)`` names, or the path of a text file with one
    ``source target`` pair per line (names are file stems; ``#`` starts a comment; commas or
    whitespace separate).
    """
    names = list(names)
    if isinstance(spec, str) and spec == "all":
        return [(s, t) for s in names for t in names if include_self or s != t]
    if isinstance(spec, (str, os.PathLike)):
        path = Path(spec)
        try:
            lines = path.read_text().splitlines()
        except OSError as exc:
            raise ParameterError(f"cannot read the pairs file {path}: "
                                 f"{exc.strerror or exc}") from None
        pairs = []
        for i, line in enumerate(lines, 1):
            line = line.split("#", 1)[0].replace(",", " ").split()
            if not line:
                continue
            if len(line) != 2:
                raise ParameterError(f"{path}:{i}: expected 'source target', got "
                                     f"{' '.join(line)!r}")
            pairs.append((Path(line[0]).stem, Path(line[1]).stem))
        where = str(path)
    else:
        pairs = [(str(s), str(t)) for s, t in spec]
        where = "pairs"
    known = set(names)
    for s, t in pairs:
        for n in (s, t):
            if n not in known:
                raise ParameterError(f"{where}: unknown shape {n!r} (shapes: "
                                     f"{', '.join(names)})")
    out = list(dict.fromkeys(pairs))  # unique, in order
    if not out:
        raise ParameterError(f"{where}: no pairs to compute")
    return out


# -- worker tasks (module-level so that workers import them by name) ------------------------
def _preprocess_task(payload, pre: dict):
    """Preprocess one shape on a worker; returns the compact Shape."""
    from .preprocess import preprocess

    kw = dict(n_eigs=pre["n_eigs"], descriptor=pre["descriptor"], seed=pre["seed"],
              keep_largest=pre["keep_largest"])
    t = time.perf_counter()
    if isinstance(payload, Mesh):
        shape = preprocess(payload, pre["n_patches"], **kw)
    else:
        fname, data = payload
        with tempfile.TemporaryDirectory(prefix="softmaps-") as d:
            path = Path(d) / fname
            path.write_bytes(data)
            shape = preprocess(path, pre["n_patches"], **kw)
    shape = compact_shape(shape)
    shape.timings["total"] = time.perf_counter() - t
    return shape


def _pair_task(source, target, prog: dict, seed: int, time_limit: float):
    """Solve one pair on a worker; returns the SoftMap."""
    import warnings

    from .softmap import soft_map

    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the status travels in the result
        sm = soft_map(source, target, lam=prog["lam"], beta=prog["beta"],
                        lambda_scale=prog.get("lambda_scale") or 1.0,
                        solver=prog["solver"], seed=seed,
                        garbage_factor=prog["garbage_factor"], phi_mode=prog["phi_mode"],
                        time_limit=time_limit)
    sm.timings["task"] = time.perf_counter() - t
    return sm


# -- result ---------------------------------------------------------------------------------
@dataclass
class CollectionResult:
    """Outcome of :func:`compute_collection`.

    Attributes
    ----------
    store : Path
    shapes : list of str
        Shapes preprocessed or found cached.
    failed_shapes : dict name -> message
    pairs : list of (source, target)
        Every requested pair.
    computed, reused : list of (source, target)
        Pairs computed by this run, and pairs found current in the store (or finished by a
        concurrent run).
    failed_pairs, skipped_pairs : dict (source, target) -> message
        Pairs whose solve failed, and pairs left out because one of their shapes failed.
    elapsed : float
        Seconds of the whole run.
    timings : dict
        ``preprocess`` and ``solve``: summed task seconds (on the workers) of this run;
        ``startup``: cluster start or connection.
    bases : Path or None
        ``bases.npz`` when collection bases were computed.
    cluster : str
        Where the work ran.
    pending : list of (source, target)
        Pairs that were missing or stale when the run began (what a dry run would compute).
    """

    store: Path
    shapes: list = field(default_factory=list)
    failed_shapes: dict = field(default_factory=dict)
    pairs: list = field(default_factory=list)
    computed: list = field(default_factory=list)
    reused: list = field(default_factory=list)
    failed_pairs: dict = field(default_factory=dict)
    skipped_pairs: dict = field(default_factory=dict)
    elapsed: float = 0.0
    timings: dict = field(default_factory=dict)
    bases: Path | None = None
    cluster: str = ""
    pending: list = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """Every requested pair has a current map in the store."""
        return len(self.computed) + len(self.reused) == len(self.pairs)

    def summary(self) -> str:
        n = len(self.pairs)
        if self.cluster.startswith("none (dry run)"):
            lines = [f"store       {self.store}",
                     f"shapes      {len(self.shapes)} readable, {len(self.failed_shapes)} not",
                     f"pairs       {n} requested: {len(self.reused)} current, "
                     f"{len(self.pending)} to compute, {len(self.skipped_pairs)} skipped"]
            lines += [f"to compute  {s} -> {t}" for s, t in self.pending[:20]]
            if len(self.pending) > 20:
                lines.append(f"            ... and {len(self.pending) - 20} more")
            return "\n".join(lines)
        rate = len(self.computed) / self.elapsed * 60 if self.elapsed > 0 else 0.0
        lines = [
            f"store       {self.store}",
            f"cluster     {self.cluster}",
            f"shapes      {len(self.shapes)} ok, {len(self.failed_shapes)} failed",
            f"pairs       {n} requested: {len(self.computed)} computed, {len(self.reused)} "
            f"already current, {len(self.failed_pairs)} failed, {len(self.skipped_pairs)} "
            "skipped",
            f"time        {self.elapsed:.1f} s ({rate:.1f} pairs/min computed): cluster start "
            f"{self.timings.get('startup', 0):.1f} s; summed task time: preprocessing "
            f"{self.timings.get('preprocess', 0):.1f} s, pairs {self.timings.get('solve', 0):.1f} s",
        ]
        for name, msg in self.failed_shapes.items():
            lines.append(f"failed      shape {name}: {msg}")
        for (s, t), msg in list(self.failed_pairs.items())[:10]:
            lines.append(f"failed      pair {s} -> {t}: {msg}")
        if self.bases is not None:
            lines.append(f"bases       {self.bases}")
        return "\n".join(lines)


# -- cluster --------------------------------------------------------------------------------
def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise ParameterError('collections run on Dask: pip install "dask[distributed]"') from None
    return distributed


def _connect(scheduler, n_workers: int | None, timeout: float):
    """``(client, cluster or None, description)``."""
    distributed = _import_distributed()
    if scheduler is None:
        n = n_workers or os.cpu_count() or 1
        if n < 1:
            raise ParameterError(f"number of workers must be >= 1, got {n}")
        cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           dashboard_address=":0",  # no fixed port
                                           silence_logs=logging.ERROR)
        client = distributed.Client(cluster)
        return client, cluster, f"local, {n} workers x 1 thread"
    if isinstance(scheduler, distributed.Client):
        return scheduler, None, f"client {scheduler.scheduler.address}"
    address = str(scheduler)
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
    return client, None, (f"{address}, {len(nthreads)} workers, "
                          f"{sum(nthreads.values())} threads")


def _fmt_time(s: float) -> str:
    if not np.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else (
        f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")


def _first_line(exc: BaseException) -> str:
    msg = str(exc).strip().splitlines()
    text = msg[0] if msg else ""
    return f"{type(exc).__name__}: {text}" if not isinstance(exc, SoftmapsError) else text


# -- the run --------------------------------------------------------------------------------
def collection_params(*, n_patches, n_eigs, descriptor, seed, keep_largest, lam, beta,
                      garbage_factor, phi_mode, solver, lambda_scale=1.0) -> tuple[dict, dict]:
    """The preprocessing and program parameters a stored result depends on."""
    pre = dict(n_patches=int(n_patches), n_eigs=int(n_eigs), descriptor=str(descriptor),
               seed=int(seed), keep_largest=bool(keep_largest))
    prog = dict(lam=None if lam is None else float(lam),
                lambda_scale=None if lam is not None else float(lambda_scale), beta=float(beta),
                garbage_factor=float(garbage_factor), phi_mode=str(phi_mode),
                solver=str(solver))
    return pre, prog


def shape_key(inp_sha: str, source: str, pre: dict) -> str:
    ext = Path(source).suffix.lower() if source != "<mesh>" else "<mesh>"
    return digest(dict(format=SHAPE_FORMAT, input=inp_sha, ext=ext, params=pre))


def pair_key(source_key: str, target_key: str, prog: dict) -> str:
    return digest(dict(format=STORE_FORMAT, source=source_key, target=target_key, params=prog))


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
    lambda_scale: float | None = None,
    beta: float = DEFAULT_BETA,
    garbage_factor: float = DEFAULT_GARBAGE_FACTOR,
    n_eigs: int = 100,
    descriptor: str = "wks",
    phi_mode: str | None = None,
    keep_largest: bool = False,
    time_limit: float = 600.0,
    recompute: bool = False,
    connect_timeout: float = 5.0,
    bases: bool = True,
    dry_run: bool = False,
    progress: ProgressLike = False,
) -> CollectionResult:
    """Soft maps of the requested ordered pairs of ``shapes``, computed on Dask into ``store``.

    Parameters
    ----------
    shapes : sequence of mesh paths (or folders of meshes) or Mesh objects
        Each shape is named by its file stem (unique); a shape that cannot be read or fails
        validation is reported, recorded in the store and skipped with its pairs.
    store : path
        Store folder (created if absent). Results already there with the same inputs and
        parameters are reused; a store made with other parameters is refused unless
        ``recompute``.
    n_patches : int, optional
        Patches per shape (default: the solver's default, see ``softmap.DEFAULT_PATCHES``).
    pairs : "all", list of (source, target) names, or path of a pairs file
        See :func:`read_pairs`. Each pair ``(s, t)`` is the map from ``s`` (rows) to ``t``.
    include_self : bool
        With ``pairs="all"``, also compute the self maps (left out of the bases anyway).
    scheduler : str or distributed.Client, optional
        Address of a running Dask scheduler (``tcp://host:port``); None starts a local cluster
        of ``n_workers`` single-threaded worker processes (default: one per CPU).
    solver, seed, lam, lambda_scale, beta, garbage_factor, n_eigs, descriptor, phi_mode,
    keep_largest, time_limit
        As in :func:`softmaps.soft_map` (None: its defaults).
    recompute : bool
        Accept a store made with other parameters (or another format): its results are
        recomputed with the new ones, file by file.
    connect_timeout : float
        Seconds to wait for the scheduler (and for its first worker).
    bases : bool
        Compute the collection bases into ``bases.npz`` at the end.
    dry_run : bool
        Only find what is current and what would be computed (``result.pending``); start
        no cluster and write nothing.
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
        Bad parameters, unknown solver, unknown shapes in ``pairs``.
    """
    from .softmap import (DEFAULT_LAMBDA_SCALE, DEFAULT_PATCHES, DEFAULT_PHI_MODE,
                          check_map_parameters)

    t_start = time.perf_counter()
    report = Progress(progress)
    lambda_scale = DEFAULT_LAMBDA_SCALE if lambda_scale is None else lambda_scale
    phi_mode = DEFAULT_PHI_MODE if phi_mode is None else phi_mode
    lam = check_map_parameters(solver=solver, lam=lam, beta=beta,
                               garbage_factor=garbage_factor, phi_mode=phi_mode,
                               lambda_scale=lambda_scale)
    if not (np.isfinite(time_limit) and time_limit > 0):
        raise ParameterError(f"time limit must be > 0, got {time_limit}")
    from .preprocess import DESCRIPTORS, check_int

    if descriptor not in DESCRIPTORS:
        raise ParameterError(f"unknown descriptor {descriptor!r}; choose from {DESCRIPTORS}")
    if n_patches is None:
        n_patches = DEFAULT_PATCHES.get(solver, 80)
    n_patches = check_int("number of patches", n_patches, 2)
    n_eigs = check_int("number of eigenpairs", n_eigs, 3)
    pre, prog = collection_params(n_patches=n_patches, n_eigs=n_eigs, descriptor=descriptor,
                                  seed=seed, keep_largest=keep_largest, lam=lam, beta=beta,
                                  garbage_factor=garbage_factor, phi_mode=phi_mode,
                                  solver=solver, lambda_scale=lambda_scale)
    params = dict(pre, **prog)

    inputs = _read_inputs(shapes)
    names = [i.name for i in inputs]
    wanted = read_pairs(pairs, names, include_self)
    st = Store(store)
    st.check_compatible(params, recompute=recompute)  # refuse before any work

    result = CollectionResult(store=st.root, pairs=wanted)
    result.timings = dict(startup=0.0, preprocess=0.0, solve=0.0)
    run = _Run(st, inputs, wanted, pre, prog, seed, time_limit, result, report)
    run.prepare()  # what is current, what is missing (no cluster needed)
    result.pending = list(run.pending)
    if dry_run:
        result.shapes = [n for n in names if n not in result.failed_shapes]
        result.cluster = "none (dry run)"
        result.elapsed = time.perf_counter() - t_start
        return result
    if run.pending:
        t = time.perf_counter()
        client, cluster, result.cluster = _connect(scheduler, n_workers, connect_timeout)
        result.timings["startup"] = time.perf_counter() - t
        try:
            st.initialise(params)
            report(f"cluster {result.cluster} (ready in {result.timings['startup']:.1f} s)")
            run.run(client)
        finally:
            if cluster is not None:
                client.close()
                cluster.close()
            elif not hasattr(scheduler, "submit"):  # a Client given by the caller stays open
                client.close()
    else:
        result.cluster = "none needed"
        st.initialise(params)
        run.record_failures()
    result.shapes = [n for n in names if n not in result.failed_shapes]
    if bases:
        result.bases = _save_bases(st, run.maps, pre, prog, report)
    result.elapsed = time.perf_counter() - t_start
    return result


class _Run:
    """The event loop of one collection run (driver side)."""

    def __init__(self, st: Store, inputs, wanted, pre, prog, seed, time_limit,
                 result: CollectionResult, report) -> None:
        self.st, self.client, self.pre, self.prog = st, None, pre, prog
        self.seed, self.time_limit, self.res, self.report = seed, time_limit, result, report
        self.inputs = {i.name: i for i in inputs}
        self.wanted = wanted
        self.keys: dict[str, str] = {}        # shape name -> shape key
        self.shape_futs: dict = {}            # shape name -> future of its compact Shape
        self.ready: set[str] = set()
        self.failed: dict[str, str] = {}
        self.maps: dict[tuple[str, str], np.ndarray] = {}   # current A of each pair
        self.claims: dict[tuple[str, str], int] = {}
        self.pending: list[tuple[str, str]] = []   # to compute, not submitted
        self.deferred: list[tuple[str, str]] = []  # locked by another run
        self.tasks: dict = {}                       # future key -> ("shape", name) | ("pair", s, t)
        self.futures: dict = {}
        self.t_pairs: float | None = None
        self.n_todo = 0

    def pkey(self, s: str, t: str) -> str:
        return pair_key(self.keys[s], self.keys[t], self.prog)

    # -- setup -----------------------------------------------------------------------------
    def prepare(self) -> None:
        """Keys of the inputs and the pairs still to compute (reads the store, writes nothing)."""
        for name, inp in self.inputs.items():
            if inp.error is not None:
                self.failed[name] = self.res.failed_shapes[name] = inp.error
                continue
            self.keys[name] = shape_key(inp.sha256, inp.source, self.pre)
        self.check_store()

    def record_failures(self) -> None:
        for name in list(self.failed):
            self.fail_shape(name, self.failed[name])

    def run(self, client) -> None:
        distributed = _import_distributed()
        self.client = client
        self.ac = distributed.as_completed()
        self.record_failures()
        needed = {n for pair in self.pending for n in pair} - set(self.failed)
        cached = 0
        for name in sorted(needed):
            shape = self.st.load_shape(name, self.keys[name])
            if shape is not None:
                self.shape_futs[name] = self.client.scatter(shape, hash=False)
                self.ready.add(name)
                self.st.clear_shape_failure(name)
                cached += 1
            else:
                inp = self.inputs[name]
                fut = self.client.submit(_preprocess_task, inp.payload, self.pre,
                                         key=f"preprocess-{name}-{uuid.uuid4().hex[:8]}",
                                         pure=False, priority=10)
                self.track(fut, ("shape", name))
        self.n_todo = len(self.pending)
        self.report(f"{len(self.inputs)} shapes ({cached} cached, {len(needed) - cached} to "
                    f"preprocess), {len(self.wanted)} pairs ({len(self.res.reused)} current in "
                    f"the store, {len(self.pending)} to compute)")
        self.nthreads = max(1, sum(self.client.nthreads().values()))
        self.t_threads = time.monotonic()
        try:
            self.loop()
        finally:
            for fd in self.claims.values():
                Store.release(fd)
            self.claims.clear()
            pending = list(self.futures.values()) + list(self.shape_futs.values())
            if pending:
                try:
                    self.client.cancel(pending)
                except Exception:
                    pass
        for s, t in self.pending + self.deferred:  # cannot happen; never lose a pair silently
            self.res.failed_pairs[(s, t)] = "not computed (its shapes never became ready)"
        if self.res.computed:
            self.st.update_index({})  # drop entries of vanished files

    def check_store(self) -> None:
        for s, t in self.wanted:
            if s in self.failed or t in self.failed:
                self.skip(s, t)
                continue
            sm = self.st.load_map(s, t, self.pkey(s, t))
            if sm is not None:
                self.res.reused.append((s, t))
                self.maps[(s, t)] = sm.A
            else:
                self.pending.append((s, t))

    def track(self, fut, what) -> None:
        self.tasks[fut.key] = what
        self.futures[fut.key] = fut
        self.ac.add(fut)

    # -- bookkeeping -----------------------------------------------------------------------
    def fail_shape(self, name: str, msg: str) -> None:
        self.failed[name] = msg
        self.res.failed_shapes[name] = msg
        inp = self.inputs[name]
        self.st.record_shape_failure(name, dict(error=msg, input=inp.source,
                                                sha256=inp.sha256, params=self.pre))
        self.report(f"shape {name} FAILED and is skipped: {msg}")

    def skip(self, s: str, t: str) -> None:
        bad = s if s in self.failed else t
        self.res.skipped_pairs[(s, t)] = f"shape {bad} failed"

    def in_flight(self) -> int:
        return sum(1 for w in self.tasks.values() if w[0] == "pair")

    def window(self) -> int:
        if time.monotonic() - self.t_threads > 10:  # workers may come and go
            try:
                self.nthreads = max(1, sum(self.client.nthreads().values()))
            except Exception:
                pass
            self.t_threads = time.monotonic()
        return 2 * self.nthreads + 1

    def fill(self) -> None:
        """Submit pairs whose shapes are ready, up to the window, claiming each."""
        keep = []
        for s, t in self.pending:
            if s in self.failed or t in self.failed:
                self.skip(s, t)
                continue
            if self.in_flight() >= self.window() or not (s in self.ready and t in self.ready):
                keep.append((s, t))
                continue
            self.submit_pair(s, t)
        self.pending = keep

    def submit_pair(self, s: str, t: str) -> None:
        fd = self.st.claim(s, t)
        if fd is None:
            self.deferred.append((s, t))
            return
        # Another run may have finished it since we looked.
        sm = self.st.load_map(s, t, self.pkey(s, t))
        if sm is not None:
            Store.release(fd)
            self.res.reused.append((s, t))
            self.maps[(s, t)] = sm.A
            self.n_todo -= 1
            return
        self.claims[(s, t)] = fd
        if self.t_pairs is None:
            self.t_pairs = time.perf_counter()
        fut = self.client.submit(_pair_task, self.shape_futs[s], self.shape_futs[t], self.prog,
                                 self.seed, self.time_limit,
                                 key=f"softmap-{s}-{t}-{uuid.uuid4().hex[:8]}", pure=False)
        self.track(fut, ("pair", s, t))

    def retry_deferred(self) -> None:
        if self.deferred:
            self.pending.extend(self.deferred)
            self.deferred = []

    # -- loop ------------------------------------------------------------------------------
    def loop(self) -> None:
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
                time.sleep(0.5)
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
        if fut.status != "finished":
            exc = fut.exception()
            fut.release()
            self.fail_shape(name, _first_line(exc))
            return
        shape = fut.result()
        inp = self.inputs[name]
        self.st.save_shape(name, shape, self.keys[name],
                           dict(input=inp.source, sha256=inp.sha256, softmaps=__version__))
        self.st.clear_shape_failure(name)
        self.shape_futs[name] = fut  # stays on the cluster as the input of its pairs
        self.futures.pop(fut.key, None)
        self.ready.add(name)
        secs = float(shape.timings.get("total", 0.0))
        self.res.timings["preprocess"] += secs
        self.report(f"shape {name} preprocessed ({shape.mesh.n_vertices} vertices, "
                    f"{shape.patches.n_patches} patches, {secs:.1f} s)")

    def pair_done(self, s: str, t: str, fut) -> None:
        fd = self.claims.pop((s, t), None)
        try:
            if fut.status != "finished":
                msg = _first_line(fut.exception())
                self.res.failed_pairs[(s, t)] = msg
                self.st.record_map_failure(s, t, dict(error=msg, key=self.pkey(s, t),
                                                      params=self.prog))
                self.report(f"pair {s} -> {t} FAILED: {msg}")
                return
            sm = fut.result()
            key = self.pkey(s, t)
            info = dict(params=dict(self.pre, **self.prog), time_limit=self.time_limit,
                        source_input=dict(path=self.inputs[s].source,
                                          sha256=self.inputs[s].sha256, key=self.keys[s]),
                        target_input=dict(path=self.inputs[t].source,
                                          sha256=self.inputs[t].sha256, key=self.keys[t]))
            path = self.st.save_map(s, t, sm, key, info)
        finally:
            Store.release(fd)
        self.maps[(s, t)] = sm.A
        self.res.computed.append((s, t))
        solve = float(sm.timings.get("solve", 0.0))
        task = float(sm.timings.get("task", solve))
        self.res.timings["solve"] += task
        self.st.update_index({(s, t): dict(
            file=str(path.relative_to(self.st.root)), key=key, lambda_=sm.lambda_,
            E_s=sm.E_s, sharpness_ratio=sm.sharpness_ratio, status=sm.status,
            solver=sm.solver, solve_s=solve, time=time.time())})
        done = len(self.res.computed)
        elapsed = time.perf_counter() - (self.t_pairs or time.perf_counter())
        rate = done / elapsed if elapsed > 0 else float("nan")
        left = max(self.n_todo - done - len(self.res.failed_pairs), 0)
        status = "" if sm.status == "optimal" else f", {sm.status}"
        self.report(f"pair {s} -> {t} done ({task:.1f} s{status}) | {done}/{self.n_todo} "
                    f"pairs, {rate * 60:.1f} pairs/min, ~{_fmt_time(left / rate)} left")


# -- bases ----------------------------------------------------------------------------------
def _save_bases(st: Store, current: dict, pre, prog, report) -> Path | None:
    """Collection bases from the run's current maps ``{(s, t): A}`` into ``bases.npz`` (§5.2);
    self maps are left out."""
    maps = {k: A for k, A in sorted(current.items()) if k[0] != k[1]}
    if not maps:
        return None
    try:
        from .analysis import collection_bases
    except ImportError:
        report("collection bases skipped: softmaps.analysis is not available")
        return None
    try:
        bases = collection_bases(maps, skip_missing=True)
    except SoftmapsError as exc:
        report(f"collection bases skipped: {exc}")
        return None
    import json

    from ._io import atomic_path

    names = sorted(bases)
    arrays = {}
    for i, n in enumerate(names):
        arrays[f"vectors_{i}"] = bases[n].vectors
        arrays[f"singular_values_{i}"] = bases[n].singular_values
    meta = dict(format="softmaps.collection.bases/1", names=names,
                pairs=[f"{s}/{t}" for s, t in sorted(maps)],
                maps_digest=digest(sorted(f"{s}/{t}" for s, t in maps)),
                params=dict(pre, **prog))
    arrays["metadata"] = np.array(json.dumps(meta))
    with atomic_path(st.bases_path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
    report(f"collection bases of {len(names)} shapes from {len(maps)} maps -> {st.bases_path}")
    return st.bases_path


def load_bases(path: str | os.PathLike) -> tuple[dict, dict]:
    """``({name: Basis}, metadata)`` from a ``bases.npz`` written by a collection run."""
    import json

    from .analysis import Basis

    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["metadata"]))
        bases = {n: Basis(vectors=z[f"vectors_{i}"], singular_values=z[f"singular_values_{i}"])
                 for i, n in enumerate(meta["names"])}
    return bases, meta


def load_collection_maps(store: str | os.PathLike) -> tuple[dict, dict, dict]:
    """Current maps of a store: ``({(s, t): SoftMap}, {name: shape metadata}, stale)``.

    A map is current when its key matches the cached shapes' keys and the store's parameters;
    ``stale`` maps ``(s, t)`` to the reason one was left out.
    """
    st = Store(store)
    meta = st.read_meta()
    if meta is None:
        raise StoreError(f"{st.root} is not a collection store (no store.json)")
    if meta.get("format") != STORE_FORMAT:
        raise StoreError(f"{st.root} is a store of format {meta.get('format')!r}; this version "
                         f"reads {STORE_FORMAT!r}")
    params = meta.get("params", {})
    prog = {k: params.get(k) for k in ("lam", "lambda_scale", "beta", "garbage_factor",
                                       "phi_mode", "solver")}
    shapes = {n: st.shape_info(n) for n in st.shape_names()}
    shapes = {n: m for n, m in shapes.items() if m}
    maps, stale = {}, {}
    for s, t in st.stored_pairs():
        if s not in shapes or t not in shapes:
            stale[(s, t)] = "its shapes are not in the store"
            continue
        sm = st.load_map(s, t)
        if sm is None:
            stale[(s, t)] = "unreadable map file"
            continue
        if sm.metadata["collection"].get("key") != pair_key(shapes[s]["key"], shapes[t]["key"],
                                                            prog):
            stale[(s, t)] = "computed from other inputs or parameters"
            continue
        maps[(s, t)] = sm
    return maps, shapes, stale
