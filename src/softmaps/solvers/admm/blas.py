"""Limit the BLAS thread count for the duration of a solve (through threadpoolctl).

The fast solver's dense products are small (the eigenbasis transforms ``(N/2, N) @ (N, N)``, and
on the NumPy path ``(E, N) @ (N, N)``, with N <= a few hundred). A
threaded OpenBLAS wakes its worker threads for each of them; on a machine whose cores are busy
that synchronisation costs far more than the product (``docs/performance.md``).
:func:`blas_threads` limits the BLAS pools with :mod:`threadpoolctl` and restores them on
exit.

The setting is process-wide: other threads of the process that call BLAS during the solve see
it too.
"""
from __future__ import annotations

import contextlib


@contextlib.contextmanager
def blas_threads(n: int | None):
    """Run the body with at most ``n`` BLAS threads (``None``: leave the setting alone).

    Parameters
    ----------
    n : int or None
        Largest number of BLAS threads in the body.

    Yields
    ------
    None
    """
    if n is None:
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=int(n), user_api="blas"):
        yield
