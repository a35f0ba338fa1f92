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
