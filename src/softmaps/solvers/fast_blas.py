"""Limit the BLAS thread count of NumPy's OpenBLAS for the duration of a solve.

The fast solver's dense products are small (``(E, N) @ (N, N)`` with N <= a few hundred). A
threaded OpenBLAS wakes its worker threads for each of them; on a machine whose cores are busy
that synchronisation dominates: measured on a loaded 2-core machine, ``(199, 80) @ (80, 80)``
took 8.1 ms with the default threads and 0.07 ms with one thread (a threaded ``ddot`` of 10k
entries: 4 ms). The context manager :func:`blas_threads` sets the OpenBLAS thread count through
its C API (found with :mod:`ctypes` among the libraries loaded into the process) and restores it
on exit. It is a no-op where no OpenBLAS is found (another BLAS, another platform).

The setting is process-wide: other threads of the process that call BLAS during the solve see
it too.
"""
from __future__ import annotations

import contextlib
import ctypes
import os

_PAIRS = (
    ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
    ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
    ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
    ("openblas_set_num_threads", "openblas_get_num_threads"),
)

_cache: list | None = None


def _loaded_openblas() -> list:
    """``(set, get)`` C functions of every OpenBLAS loaded into this process (cached)."""
    global _cache
    if _cache is not None:
        return _cache
    import numpy  # noqa: F401  (make sure NumPy's BLAS is loaded)

    found = []
    paths = []
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                parts = line.split()
                if len(parts) >= 6 and "openblas" in os.path.basename(parts[-1]).lower():
                    if parts[-1] not in paths:
                        paths.append(parts[-1])
    except OSError:
        paths = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for set_name, get_name in _PAIRS:
            setter = getattr(lib, set_name, None)
            getter = getattr(lib, get_name, None)
            if setter is not None and getter is not None:
                setter.argtypes = [ctypes.c_int]
                setter.restype = None
                getter.argtypes = []
                getter.restype = ctypes.c_int
                found.append((setter, getter))
                break
    _cache = found
    return found


@contextlib.contextmanager
def blas_threads(n: int | None):
    """Run the body with ``n`` OpenBLAS threads (``None``: leave the setting alone)."""
    if n is None:
        yield
        return
    libs = _loaded_openblas()
    old = []
    for setter, getter in libs:
        try:
            old.append(int(getter()))
            setter(int(n))
        except Exception:  # noqa: BLE001 - a foreign library: never fail the solve over it
            old.append(None)
    try:
        yield
    finally:
        for (setter, _), k in zip(libs, old):
            if k is not None:
                setter(k)
