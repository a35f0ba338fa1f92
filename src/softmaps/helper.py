"""A second Python process for the pieces of a map that depend on its inputs alone.

Much of one map's work before and beside its solves depends only on the two surfaces: the
target's preprocessing, the descriptor functional maps and ZoomOut point maps of a spectral
refinement round, the source's self-symmetry. Most of it holds the GIL (ARPACK's Python
loop, small NumPy calls), so threads cannot run it beside the main thread's work; a process
can. :class:`Helper` starts one interpreter (``sys.executable``, the parent's ``sys.path``)
that imports the package while the parent is busy, then runs calls of module-level
functions sent to it, one at a time, in the order submitted.

Nothing a map computes depends on the helper: a call gives the value the function gives in
the parent (the same code on the same inputs). When the helper cannot run a call (it failed
to start, died, or raised anything but the package's own errors, say an import error or a
memory error), :meth:`Pending.result` computes it in the parent instead; an error of the
package (:class:`~softmaps.errors.SoftmapsError`, such as a degenerate mesh) is raised as
the function would raise it. Warnings the call emits in the helper are emitted again in the
parent when its result is taken.

Messages are pickles behind an 8-byte length on the child's stdin and stdout (its print
output goes to stderr). The child ends when its stdin closes, so it never outlives its
parent, and :meth:`Helper.close` ends it at once.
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

#: Modules the child imports before its first call (the parent goes on meanwhile).
WARM_MODULES = ("softmaps.preprocess", "softmaps.fmap", "softmaps.refine", "potpourri3d",
                "robust_laplacian", "scipy.sparse.linalg", "scipy.spatial")

# (Ctrl-C reaches the whole process group: the parent handles it and ends the child)
_BOOTSTRAP = ("import signal; signal.signal(signal.SIGINT, signal.SIG_IGN); "
              "import pickle, struct, sys; "
              "n = struct.unpack('<Q', sys.stdin.buffer.read(8))[0]; "
              "sys.path[:] = pickle.loads(sys.stdin.buffer.read(n)); "
              "from softmaps.helper import serve; serve()")
_HEADER = struct.Struct("<Q")


class Kept:
    """An argument that stands for the value of an earlier call submitted with ``keep=key``:
    the child uses its own copy, so that value is not sent back to it."""

    __slots__ = ("key",)

    def __init__(self, key: str) -> None:
        self.key = key

    def __reduce__(self):
        return (Kept, (self.key,))


def _write(stream, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)))
    stream.write(data)
    stream.flush()


def _read(stream):
    """The next message, or None at the end of the stream."""
    head = stream.read(_HEADER.size)
    if len(head) < _HEADER.size:
        return None
    (n,) = _HEADER.unpack(head)
    data = stream.read(n)
    if len(data) < n:
        return None
    return pickle.loads(data)


def _resolve(args: tuple, kwargs: dict, lookup: Callable[[str], Any]) -> tuple[tuple, dict]:
    """``args`` and ``kwargs`` with every :class:`Kept` replaced by its value."""
    def one(v):
        return lookup(v.key) if isinstance(v, Kept) else v
    return tuple(one(a) for a in args), {k: one(v) for k, v in kwargs.items()}


def serve() -> None:
    """The child's loop: run each call received on stdin, answer on stdout, until stdin
    closes."""
    rfile = sys.stdin.buffer
    wfile = os.fdopen(os.dup(1), "wb")
    # anything the libraries print goes to stderr, never into the answers
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    for name in WARM_MODULES:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 - a call that needs it reports the failure
            pass
    kept: dict[str, Any] = {}
    try:
        while True:
            msg = _read(rfile)
            if msg is None:
                # the parent has closed: leave without the interpreter's teardown, which it
                # would otherwise wait for
                sys.stderr.flush()
                os._exit(0)
            tid, module, name, args, kwargs, keep = msg
            t = time.perf_counter()
            try:
                fn = getattr(importlib.import_module(module), name)
                args, kwargs = _resolve(args, kwargs, kept.__getitem__)
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    value = fn(*args, **kwargs)
                if keep is not None:
                    kept[keep] = value
                reply = ("ok", tid, value, [(w.category, str(w.message)) for w in caught],
                         time.perf_counter() - t)
            except Exception as exc:  # noqa: BLE001 - sent to the parent
                reply = ("error", tid, exc, [], time.perf_counter() - t)
            try:
                _write(wfile, reply)
            except (pickle.PicklingError, TypeError, AttributeError):
                _write(wfile, ("error", tid, None, [], time.perf_counter() - t))
    except (KeyboardInterrupt, BrokenPipeError):
        pass                        # the parent is going away
    finally:
        try:
            wfile.close()
        except OSError:
            pass


class Pending:
    """The value of a call submitted to a :class:`Helper`, taken with :meth:`result`."""

    def __init__(self, helper: "Helper", tid: int | None, fn: Callable, args: tuple,
                 kwargs: dict) -> None:
        self._helper, self._tid = helper, tid
        self._fn, self._args, self._kwargs = fn, args, kwargs
        self._done = False
        self._value: Any = None
        self._error: BaseException | None = None
        #: Seconds the call took where it ran; None until :meth:`result` returns.
        self.seconds: float | None = None
        #: Whether the value came from the helper process (else it was computed here); known
        #: once :meth:`result` has returned.
        self.remote = False

    def _local(self) -> None:
        t = time.perf_counter()
        args, kwargs = _resolve(self._args, self._kwargs, self._helper._local_value)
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
        if not self._done:
            reply = None if self._tid is None else self._helper._reply(self._tid)
            from .errors import SoftmapsError

            if reply is not None and reply[0] == "ok":
                _, _, self._value, caught, self.seconds = reply
                self.remote = True
                from ._warn import user_level

                for category, message in caught:
                    warnings.warn(message, category, stacklevel=user_level())
            elif reply is not None and isinstance(reply[2], SoftmapsError):
                self._error, self.seconds, self.remote = reply[2], reply[4], True
            else:
                self._local()
            self._done = True
            self._args = self._kwargs = None
        if self._error is not None:
            raise self._error
        return self._value


def _stop(proc: subprocess.Popen | None) -> None:
    """End the child at once (a closed helper's work is not wanted, and it writes no
    files), reap it and close its pipes; the threads blocked on them then return."""
    if proc is None:
        return
    if proc.poll() is None:
        proc.kill()
    proc.wait()
    for stream in (proc.stdin, proc.stdout):
        try:
            stream.close()
        except (OSError, ValueError):
            pass


class Helper:
    """A second Python process that runs module-level functions for this one.

    The child starts at once and imports :data:`WARM_MODULES` while the caller goes on.
    Calls run one at a time, in the order submitted; :meth:`submit` sends the arguments
    (pickled) and returns at once, :meth:`Pending.result` waits for the value. Close it
    with :meth:`close` or a ``with`` block; a helper that is dropped or outlives the parent
    ends too.

    Examples
    --------
    >>> import numpy as np
    >>> from softmaps.helper import Helper, Kept
    >>> with Helper() as helper:
    ...     a = helper.submit(np.arange, 4, keep="a")
    ...     total = helper.submit(np.sum, Kept("a"))
    ...     print(a.result(), total.result())
    [0 1 2 3] 6
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()          # submissions, in order
        self._cond = threading.Condition()     # answers, as the reader thread gets them
        self._outbox: queue.SimpleQueue = queue.SimpleQueue()
        self._next = 0
        self._replies: dict[int, tuple] = {}
        self._broken = False
        self._keys: dict[str, Pending] = {}
        self._proc: subprocess.Popen | None = None
        try:
            self._proc = subprocess.Popen([sys.executable, "-c", _BOOTSTRAP],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          close_fds=True)
            paths = pickle.dumps(list(sys.path), protocol=pickle.HIGHEST_PROTOCOL)
            self._proc.stdin.write(_HEADER.pack(len(paths)) + paths)
            self._proc.stdin.flush()
        except (OSError, ValueError, TypeError):  # no usable interpreter (embedded Python)
            _stop(self._proc)
            self._proc, self._broken = None, True
        else:
            # Answers are read as they come, so that the child never waits on a full pipe
            # while this process writes the next call's arguments.
            threading.Thread(target=self._read_answers, args=(self._proc.stdout,),
                             daemon=True).start()
            # and calls are written by a thread of their own: the child reads its first one
            # only once it has imported the package
            threading.Thread(target=self._write_calls, args=(self._proc.stdin,),
                             daemon=True).start()
        self._finalizer = weakref.finalize(self, _stop, self._proc)

    def _read_answers(self, stream) -> None:
        while True:
            try:
                msg = _read(stream)
            except Exception:  # noqa: BLE001 - a closed stream, an answer that does not unpickle
                msg = None
            with self._cond:
                if msg is None:
                    self._broken = True
                    self._cond.notify_all()
                    return
                self._replies[msg[1]] = msg
                self._cond.notify_all()

    @property
    def alive(self) -> bool:
        """Whether the child is running (calls submitted now go to it)."""
        return self._proc is not None and self._proc.poll() is None

    def submit(self, fn: Callable, *args, keep: str | None = None, **kwargs) -> Pending:
        """Run ``fn(*args, **kwargs)`` in the helper.

        Parameters
        ----------
        fn : callable
            A module-level function (it is sent by name).
        *args, **kwargs
            Its arguments, pickled; a :class:`Kept` stands for an earlier kept value.
        keep : str, optional
            Keep the value in the helper under this key, for later calls' :class:`Kept`.

        Returns
        -------
        Pending
        """
        module, name = getattr(fn, "__module__", None), getattr(fn, "__qualname__", "")
        tid = None
        if module and name and "." not in name and "<" not in name:
            with self._lock:
                if self.alive and not self._broken:
                    try:
                        data = pickle.dumps((self._next, module, name, args, kwargs, keep),
                                            protocol=pickle.HIGHEST_PROTOCOL)
                    except (pickle.PicklingError, TypeError, AttributeError):
                        pass                # (computed here when taken)
                    else:
                        tid, self._next = self._next, self._next + 1
                        self._outbox.put(_HEADER.pack(len(data)) + data)
        pending = Pending(self, tid, fn, args, kwargs)
        if keep is not None:
            self._keys[keep] = pending
        return pending

    def _write_calls(self, stream) -> None:
        while True:
            data = self._outbox.get()
            if data is None:
                break
            try:
                stream.write(data)
                stream.flush()
            except (OSError, ValueError):
                break                   # the child is gone: its calls are answered here
        try:
            stream.close()
        except OSError:
            pass

    def _reply(self, tid: int) -> tuple | None:
        """The child's answer to call ``tid``, or None when it cannot give one."""
        with self._cond:
            while tid not in self._replies and not self._broken:
                self._cond.wait()
            return self._replies.pop(tid, None)

    def _local_value(self, key: str) -> Any:
        return self._keys[key].result()

    def close(self) -> None:
        """End the child (calls still pending are then computed here when taken)."""
        with self._lock:
            proc, self._proc = self._proc, None
            self._outbox.put(None)
        _stop(proc)
        with self._cond:
            self._broken = True
            self._cond.notify_all()
        self._finalizer.detach()

    def __enter__(self) -> "Helper":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
