"""A second Python process for the pieces of a map that depend on its inputs alone.

Much of one map's work before and beside its solves depends only on the two surfaces: the
target's preprocessing, the descriptor functional maps and ZoomOut point maps of a spectral
refinement round, the source's self-symmetry. Most of it holds the GIL (ARPACK's Python
loop, small NumPy calls), so threads cannot run it beside the main thread's work; a process
can. :class:`Helper` starts one interpreter (``sys.executable``, the parent's ``sys.path``,
environment and working directory as they are at the start) that imports the package while
the parent is busy, then runs calls of module-level functions sent to it, one at a time, in
the order submitted.

Nothing a map computes depends on the helper: a call gives the value the function gives in
the parent (the same code on the same inputs). When the helper cannot run a call (it failed
to start, died, or raised anything but the package's own errors, say an import error or a
memory error), :meth:`Pending.result` computes it in the parent instead; an error of the
package (:class:`~softmaps.errors.SoftmapsError`, such as a degenerate mesh) is raised as
the function would raise it. Warnings the call emits in the helper are emitted again in the
parent, from the place that emitted them, when its result is taken, so the parent's warning
filters decide which are shown.

Messages are a 16-byte header (length, call number) and a pickle, on the child's stdin and
stdout (its print output goes to stderr). The child ends when its stdin closes or its
parent goes away, and :meth:`Helper.close` ends it at once.
"""
from __future__ import annotations

import importlib
import os
import pickle
import queue
import struct
import subprocess
import sys
import threading
import time
import warnings
import weakref
from collections.abc import Callable
from typing import Any

__all__ = ["Helper", "Kept", "Pending"]

#: Modules the child imports before its first call (the parent goes on meanwhile): what a
#: shape's preprocessing needs, a map's first call.
WARM_MODULES = ("softmaps.preprocess", "potpourri3d", "robust_laplacian", "scipy.sparse.linalg")
#: Modules it imports once its first call is answered (a spectral round's inputs need them),
#: so that they do not delay that call.
LATER_MODULES = ("softmaps.fmap", "softmaps.refine", "scipy.spatial")


def _import_all(names) -> None:
    for name in names:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 - a call that needs it reports the failure
            pass

# (Ctrl-C reaches the whole process group: the parent handles it and ends the child)
_BOOTSTRAP = ("import signal; signal.signal(signal.SIGINT, signal.SIG_IGN); "
              "import pickle, struct, sys; "
              "n = struct.unpack('<Q', sys.stdin.buffer.read(8))[0]; "
              "sys.path[:] = pickle.loads(sys.stdin.buffer.read(n)); "
              "from softmaps.helper import serve; serve()")
_HEADER = struct.Struct("<QQ")          # payload length, call number
_PATHS = struct.Struct("<Q")


class _Ref:
    """What a :class:`Kept` is in the child: the call number whose value it stands for."""

    __slots__ = ("tid", "release")

    def __init__(self, tid: int, release: bool) -> None:
        self.tid, self.release = tid, release


class Kept:
    """An argument that stands for the value of an earlier call submitted with ``keep=True``:
    the child uses its own copy, so that value is not sent back to it.

    Parameters
    ----------
    pending : Pending
        The earlier call.
    release : bool
        The child may forget the value once this call has it (its last use).
    """

    __slots__ = ("pending", "release")

    def __init__(self, pending: "Pending", release: bool = False) -> None:
        if not isinstance(pending, Pending):
            raise TypeError("Kept stands for a Pending of an earlier call")
        self.pending, self.release = pending, bool(release)

    def __reduce__(self):
        return (_Ref, (self.pending._tid, self.release))


def _frame(tid: int, obj) -> bytes:
    """The message of call ``tid`` carrying ``obj`` (pickling errors propagate)."""
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return _HEADER.pack(len(data), tid) + data


def _write(stream, tid: int, obj) -> None:
    stream.write(_frame(tid, obj))
    stream.flush()


def _read(stream) -> tuple[int, bytes] | None:
    """The next message's call number and payload, or None at the end of the stream."""
    head = stream.read(_HEADER.size)
    if len(head) < _HEADER.size:
        return None
    n, tid = _HEADER.unpack(head)
    data = stream.read(n)
    if len(data) < n:
        return None
    return tid, data


def _watch_parent(parent: int) -> None:
    """End the child when its parent has gone (killed before it could close the pipe)."""
    while True:
        time.sleep(0.5)
        if os.getppid() != parent:
            os._exit(0)


def _module_of(filename: str) -> str | None:
    """The dotted name of the loaded module whose file is ``filename`` (for warnings)."""
    for name, mod in list(sys.modules.items()):
        if getattr(mod, "__file__", None) == filename:
            return name
    return None


def _caught(records) -> list[tuple]:
    return [(w.category, str(w.message), w.filename, w.lineno, _module_of(w.filename))
            for w in records]


def serve() -> None:
    """The child's loop: run each call received on stdin, answer on stdout, until stdin
    closes or the parent goes away."""
    rfile = sys.stdin.buffer
    wfile = os.fdopen(os.dup(1), "wb")
    # anything the libraries print goes to stderr, never into the answers
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()
    _import_all(WARM_MODULES)
    later = LATER_MODULES
    kept: dict[int, Any] = {}

    def value_of(v):
        return kept[v.tid] if isinstance(v, _Ref) else v

    try:
        while True:
            msg = _read(rfile)
            if msg is None:
                # the parent has closed: leave without the interpreter's teardown, which it
                # would otherwise wait for
                sys.stderr.flush()
                os._exit(0)
            tid, data = msg
            t = time.perf_counter()
            caught: list = []
            try:
                module, name, args, kwargs, keep = pickle.loads(data)
                fn = getattr(importlib.import_module(module), name)
                refs = [v for v in (*args, *kwargs.values()) if isinstance(v, _Ref)]
                args = tuple(value_of(a) for a in args)
                kwargs = {k: value_of(v) for k, v in kwargs.items()}
                for r in refs:
                    if r.release:
                        kept.pop(r.tid, None)
                with warnings.catch_warnings(record=True) as records:
                    warnings.simplefilter("always")
                    try:
                        value = fn(*args, **kwargs)
                    finally:
                        caught = _caught(records)
                if keep:
                    kept[tid] = value
                reply = ("ok", value, caught, time.perf_counter() - t)
            except Exception as exc:  # noqa: BLE001 - sent to the parent
                reply = ("error", exc, caught, time.perf_counter() - t)
            try:
                _write(wfile, tid, reply)
            except (pickle.PicklingError, TypeError, AttributeError, ValueError):
                _write(wfile, tid, ("error", None, caught, time.perf_counter() - t))
            if later:
                _import_all(later)
                later = ()
    except (KeyboardInterrupt, BrokenPipeError):
        pass                        # the parent is going away
    finally:
        try:
            wfile.close()
        except OSError:
            pass


def _nothing(value) -> None:
    """A call that only releases the kept value it is given (:meth:`Helper.forget`)."""
    return None


class _Channel:
    """The parent's side of the pipes, shared by a :class:`Helper` and its two threads (which
    hold this, not the Helper, so that a dropped Helper can be collected and end its child)."""

    def __init__(self, proc: subprocess.Popen | None) -> None:
        self.proc = proc
        self.cond = threading.Condition()
        self.replies: dict[int, tuple] = {}
        self.broken = proc is None
        self.outbox: queue.SimpleQueue = queue.SimpleQueue()
        self.dropped: set[int] = set()     # calls whose Pending is gone: answers not kept

    def read_answers(self, stream) -> None:
        while True:
            try:
                msg = _read(stream)
            except (OSError, ValueError):
                msg = None
            if msg is None:
                with self.cond:
                    self.broken = True
                    self.cond.notify_all()
                return
            tid, data = msg
            try:
                reply = pickle.loads(data)
            except Exception:  # noqa: BLE001 - an answer that does not unpickle
                reply = ("error", None, [], 0.0)
            with self.cond:
                if tid in self.dropped:
                    self.dropped.discard(tid)
                else:
                    self.replies[tid] = reply
                self.cond.notify_all()

    def write_calls(self, stream) -> None:
        while True:
            data = self.outbox.get()
            if data is None:
                break
            try:
                stream.write(data)
                stream.flush()
            except (OSError, ValueError):
                break                   # the child is gone: its calls are answered here
        try:
            stream.close()
        except (OSError, ValueError):
            pass

    def reply(self, tid: int) -> tuple | None:
        """The child's answer to call ``tid``, or None when it cannot give one."""
        with self.cond:
            while tid not in self.replies and not self.broken:
                self.cond.wait()
            return self.replies.pop(tid, None)

    def drop(self, tid: int) -> None:
        """Call ``tid``'s answer is not wanted (its Pending was collected)."""
        with self.cond:
            if self.replies.pop(tid, None) is None and not self.broken:
                self.dropped.add(tid)

    def stop(self) -> None:
        """End the child at once (a closed helper's work is not wanted, and it writes no
        files), reap it and close its pipes; the threads blocked on them then return."""
        proc, self.proc = self.proc, None
        self.outbox.put(None)
        if proc is not None:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
            for stream in (proc.stdin, proc.stdout):
                try:
                    stream.close()
                except (OSError, ValueError):
                    pass
        with self.cond:
            self.broken = True
            self.cond.notify_all()


class Pending:
    """The value of a call submitted to a :class:`Helper`, taken with :meth:`result` (from
    any thread, any number of times)."""

    def __init__(self, channel: _Channel | None, tid: int | None, fn: Callable, args: tuple,
                 kwargs: dict) -> None:
        self._channel, self._tid = channel, tid
        self._fn, self._args, self._kwargs = fn, args, kwargs
        self._lock = threading.Lock()
        self._done = False
        self._value: Any = None
        self._error: BaseException | None = None
        #: Seconds the call took where it ran; None until :meth:`result` returns.
        self.seconds: float | None = None
        #: Whether the value came from the helper process (else it was computed here); known
        #: once :meth:`result` has returned.
        self.remote = False
        self._unwanted = None
        if channel is not None and tid is not None:
            # an answer never taken is not kept (a reused helper's calls that failed early)
            self._unwanted = weakref.finalize(self, channel.drop, tid)

    def _local(self) -> None:
        t = time.perf_counter()
        args = tuple(a.pending.result() if isinstance(a, Kept) else a for a in self._args)
        kwargs = {k: v.pending.result() if isinstance(v, Kept) else v
                  for k, v in self._kwargs.items()}
        try:
            self._value = self._fn(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - raised again by result()
            self._error = exc
        self.seconds = time.perf_counter() - t

    def result(self) -> Any:
        """The call's value: the helper's, or computed here when the helper could not run it.

        Returns
        -------
        object

        Raises
        ------
        Exception
            What the function raises (a :class:`~softmaps.errors.SoftmapsError` raised in the
            helper is raised here as it was).
        """
        caught: list = []
        with self._lock:
            if not self._done:
                from .errors import SoftmapsError

                reply = None if self._tid is None else self._channel.reply(self._tid)
                if self._unwanted is not None:
                    self._unwanted.detach()
                if reply is not None and reply[0] == "ok":
                    _, self._value, caught, self.seconds = reply
                    self.remote = True
                elif reply is not None and isinstance(reply[1], SoftmapsError):
                    _, self._error, caught, self.seconds = reply
                    self.remote = True
                else:
                    self._local()
                self._done = True
                self._args = self._kwargs = ()
        # (after the state is settled: a warning turned into an error by the caller's
        # filters leaves a result that can still be taken)
        for category, message, filename, lineno, module in caught:
            warnings.warn_explicit(message, category, filename, lineno, module=module)
        if self._error is not None:
            raise self._error
        return self._value


class Helper:
    """A second Python process that runs module-level functions for this one.

    The child starts at once and imports :data:`WARM_MODULES` while the caller goes on (and
    :data:`LATER_MODULES` after its first call); it has the environment and working
    directory of this process at that moment. Calls run
    one at a time, in the order submitted; :meth:`submit` sends the arguments (pickled) and
    returns at once, :meth:`Pending.result` waits for the value. Close it with
    :meth:`close` or a ``with`` block; a helper that is dropped, or whose parent exits or is
    killed, ends too.

    Examples
    --------
    >>> import numpy as np
    >>> from softmaps.helper import Helper, Kept
    >>> with Helper() as helper:
    ...     a = helper.submit(np.arange, 4, keep=True)
    ...     total = helper.submit(np.sum, Kept(a))
    ...     print(a.result(), total.result())
    [0 1 2 3] 6
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()          # submissions, in order
        self._next = 0
        proc = None
        try:
            proc = subprocess.Popen([sys.executable, "-c", _BOOTSTRAP],
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    close_fds=True)
            paths = pickle.dumps(list(sys.path), protocol=pickle.HIGHEST_PROTOCOL)
            proc.stdin.write(_PATHS.pack(len(paths)) + paths)
            proc.stdin.flush()
        except (OSError, ValueError, TypeError):  # no usable interpreter (embedded Python)
            if proc is not None:
                _Channel(proc).stop()
            proc = None
        self._channel = channel = _Channel(proc)
        if proc is not None:
            # Answers are read as they come, so that the child never waits on a full pipe
            # while this process writes the next call's arguments; calls are written by a
            # thread of their own, since the child reads its first one only once it has
            # imported the package.
            threading.Thread(target=channel.read_answers, args=(proc.stdout,),
                             daemon=True).start()
            threading.Thread(target=channel.write_calls, args=(proc.stdin,),
                             daemon=True).start()
        self._finalizer = weakref.finalize(self, channel.stop)

    @property
    def alive(self) -> bool:
        """Whether the child is running (calls submitted now go to it)."""
        proc = self._channel.proc
        return proc is not None and proc.poll() is None and not self._channel.broken

    def submit(self, fn: Callable, *args, keep: bool = False, **kwargs) -> Pending:
        """Run ``fn(*args, **kwargs)`` in the helper.

        Parameters
        ----------
        fn : callable
            A module-level function (it is sent by name).
        *args, **kwargs
            Its arguments, pickled; a :class:`Kept` stands for an earlier kept value.
        keep : bool
            Keep the value in the helper, for later calls' :class:`Kept` (until one of them
            releases it).

        Returns
        -------
        Pending
            Computed here when taken, if it cannot go to the helper: ``fn`` is not found by
            name, an argument does not pickle, or a :class:`Kept` stands for a value the
            helper does not hold.
        """
        module, name = getattr(fn, "__module__", None), getattr(fn, "__qualname__", "")
        refs = [v for v in (*args, *kwargs.values()) if isinstance(v, Kept)]
        sendable = (bool(module and name) and "." not in name and "<" not in name
                    and all(r.pending._tid is not None and r.pending._channel is self._channel
                            for r in refs))
        tid = None
        with self._lock:
            if sendable and self.alive:
                try:
                    message = _frame(self._next, (module, name, args, kwargs, bool(keep)))
                except (pickle.PicklingError, TypeError, AttributeError, ValueError):
                    pass                # (computed here when taken)
                else:
                    tid, self._next = self._next, self._next + 1
                    self._channel.outbox.put(message)
        return Pending(self._channel, tid, fn, args, kwargs)

    def forget(self, pending: Pending) -> None:
        """Let the child drop the value it keeps of ``pending`` (a call submitted with
        ``keep=True`` that no later call is to use).

        Parameters
        ----------
        pending : Pending
        """
        self.submit(_nothing, Kept(pending, release=True))

    def close(self) -> None:
        """End the child (calls still pending are then computed here when taken)."""
        with self._lock:
            self._finalizer()

    def __enter__(self) -> "Helper":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
