"""A minimal progress display for long steps (stage messages with elapsed time, on stderr)."""
from __future__ import annotations

import sys
import time
from typing import Callable, Optional, Union

ProgressLike = Union[bool, Callable[[str], None], None]


class Progress:
    """Call with a message to report a stage; silent when disabled.

    Each message is prefixed with the seconds elapsed since construction.

    Parameters
    ----------
    target : bool or callable
        True: print to stderr; a callable: called with each message; False or None: silent.
    """

    def __init__(self, target: ProgressLike = False) -> None:
        self._t0 = time.perf_counter()
        if callable(target):
            self._emit: Optional[Callable[[str], None]] = target
        elif target:
            self._emit = lambda msg: print(msg, file=sys.stderr, flush=True)
        else:
            self._emit = None

    def __call__(self, message: str) -> None:
        if self._emit is not None:
            self._emit(f"[{time.perf_counter() - self._t0:7.1f} s] {message}")

    @property
    def enabled(self) -> bool:
        """Whether messages go anywhere."""
        return self._emit is not None

    def solver_callback(self, label: str, every: float = 2.0):
        """A ``Solver.solve(callback=)`` that reports the bounds at most every ``every`` s.

        Parameters
        ----------
        label : str
            What is being solved (starts each message).
        every : float
            Least seconds between two messages.

        Returns
        -------
        callable or None
            None when this display is silent (the solver then skips the call).
        """
        if self._emit is None:
            return None
        last = [time.perf_counter()]

        def callback(check) -> None:
            now = time.perf_counter()
            if now - last[0] < every:
                return
            last[0] = now
            self(f"  {label}: iteration {check.iteration}, bounds [{check.lower:.6g}, "
                 f"{check.upper:.6g}], gap {check.gap:.1e}")

        return callback
