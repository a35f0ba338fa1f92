"""Content digests of arrays and a small thread-safe memo keyed by them.

A result that depends only on the values of some arrays (a surface's self-symmetry, the
eigenvectors a collection's pair task recomputes) is remembered under the digest of those
values, so equal inputs held in other array objects (a shape shipped to a worker again, a copy)
find it too.
"""
from __future__ import annotations

import hashlib
import json
import threading
from collections import OrderedDict
from typing import Any, Mapping

import numpy as np

__all__ = ["arrays_sha256", "Memo"]


def arrays_sha256(arrays: Mapping[str, Any]) -> str:
    """Content checksum of named arrays: names, dtypes, shapes and bytes, in name order.

    Parameters
    ----------
    arrays : mapping of str to array_like

    Returns
    -------
    str
        64 hexadecimal digits; equal for arrays written to an ``.npz`` file and read back.
    """
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.asarray(arrays[name])
        h.update(json.dumps([name, a.dtype.str, list(a.shape)]).encode())
        h.update(a.tobytes(order="C"))
    return h.hexdigest()


class Memo:
    """The values of the keys used last, safe to share between threads.

    Two threads that miss the same key both compute its value (the computation runs outside
    the lock); the second one's value is kept.
    """

    def __init__(self) -> None:
        self._items: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._items)

    def get(self, key: str):
        """The value of ``key`` (now the most recently used), or None."""
        with self._lock:
            value = self._items.get(key)
            if value is not None:
                self._items.move_to_end(key)
            return value

    def put(self, key: str, value, keep: int) -> None:
        """Remember ``value`` under ``key``, keeping the ``keep`` most recently used."""
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > keep:
                self._items.popitem(last=False)
