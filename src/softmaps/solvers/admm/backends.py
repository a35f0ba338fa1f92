"""Array backends of the fast solver (NumPy by default; PyTorch / CuPy through the array API).

:func:`get_backend` returns a :class:`Backend`: the array namespace ``xp`` the ADMM loop runs
in, the device, and the conversions at the CPU boundaries (the exact GEMDs, SciPy, the one-time
eigendecompositions stay on NumPy).

The NumPy backend uses the ``numpy`` module itself as ``xp`` and keeps SciPy sparse
matrices for the incidence products: results are bit-identical to the NumPy-only solver.
Other backends need the optional ``array-api-compat`` package (``pip install softmaps[gpu]``),
imported only here and only when such a backend is requested; they use dense incidence
matrices on the device.
"""
from __future__ import annotations

import contextlib

import numpy as np
import scipy.sparse as sp

from ...errors import ParameterError

BACKENDS = ("numpy", "torch", "cupy", "array_api_strict")


class Backend:
    """Array namespace, device and CPU conversions of one solve.

    Parameters
    ----------
    name : str
        Backend name (one of ``BACKENDS``).
    xp : module
        Array namespace (``numpy`` itself for the NumPy backend).
    device : object, optional
        Device of the arrays (None: the library's default).
    """

    def __init__(self, name: str, xp, device=None):
        self.name = name
        self.xp = xp
        self.device = device
        self.is_numpy = name == "numpy"

    @contextlib.contextmanager
    def cpu_threads(self, n: int | None):
        """Limit PyTorch's intra-op CPU threads to ``n`` for the body.

        Like :func:`~softmaps.solvers.admm.blas.blas_threads` for OpenBLAS: the loop's
        products are small, and many threads on a busy machine cost more than they save. A
        no-op for the other backends and for ``n = None``.

        Parameters
        ----------
        n : int or None
            Largest number of threads in the body.

        Yields
        ------
        None
        """
        if n is None or self.name != "torch":
            yield
            return
        import torch

        old = torch.get_num_threads()
        torch.set_num_threads(int(n))
        try:
            yield
        finally:
            torch.set_num_threads(old)

    # --- conversions at the CPU boundary
    def asarray(self, x):
        """NumPy array (or SciPy sparse matrix, made dense) -> backend array (float64).

        Parameters
        ----------
        x : numpy.ndarray or scipy.sparse matrix
            Host data.

        Returns
        -------
        array
            ``x`` itself on the NumPy backend, else a float64 copy on the device.
        """
        if self.is_numpy:
            return x
        if sp.issparse(x):
            x = x.toarray()
        x = np.ascontiguousarray(x, dtype=np.float64)
        if self.device is None:
            return self.xp.asarray(x, dtype=self.xp.float64)
        return self.xp.asarray(x, dtype=self.xp.float64, device=self.device)

    def to_numpy(self, x):
        """Backend array -> NumPy array (``None`` and NumPy arrays pass through).

        Parameters
        ----------
        x : array or None
            Backend data.

        Returns
        -------
        numpy.ndarray or None
        """
        if x is None or self.is_numpy or isinstance(x, np.ndarray):
            return x
        if self.name == "torch":
            return x.detach().cpu().numpy()
        if self.name == "cupy":
            return x.get()
        return np.from_dlpack(x)

    # --- helpers whose NumPy form must stay the original expression
    def copy(self, x):
        """A copy of the backend array ``x``.

        Parameters
        ----------
        x : array

        Returns
        -------
        array
        """
        if self.is_numpy:
            return x.copy()
        return self.xp.asarray(x, copy=True)

    def relu(self, x):
        """``max(x, 0)`` elementwise.

        Parameters
        ----------
        x : array

        Returns
        -------
        array, shaped like ``x``
        """
        if self.is_numpy:
            return np.maximum(x, 0.0)
        return self.xp.clip(x, min=0.0)

    def norm(self, x):
        """Euclidean norm of a vector, as a Python float (no BLAS on NumPy).

        Parameters
        ----------
        x : (n,) array

        Returns
        -------
        float
        """
        if self.is_numpy:
            return float(np.sqrt(np.einsum("i,i->", x, x)))
        return float(self.xp.sqrt(self.xp.sum(x * x)))


def get_backend(backend: str = "numpy", device=None) -> Backend:
    """The :class:`Backend` named ``backend`` on ``device``.

    Parameters
    ----------
    backend : {"numpy", "torch", "cupy", "array_api_strict"}
        Array library (None: NumPy).
    device : str, optional
        Device, e.g. ``"cuda"``; None: the library's default (NumPy: only ``"cpu"``).

    Returns
    -------
    Backend

    Raises
    ------
    ParameterError
        An unknown backend, a device other than the CPU for NumPy, or a backend whose
        optional packages are not installed.
    """
    if backend is None or backend == "numpy":
        if device not in (None, "cpu"):
            raise ParameterError(f"the numpy backend runs on the CPU, not on {device!r}")
        return Backend("numpy", np)
    if backend not in BACKENDS:
        raise ParameterError(f"unknown array backend {backend!r}; choose from "
                             f"{', '.join(BACKENDS)}")
    import importlib

    try:
        if backend == "array_api_strict":
            xp = importlib.import_module("array_api_strict")
        else:
            lib = importlib.import_module(backend)
            xp = importlib.import_module(f"array_api_compat.{backend}")
    except ImportError as exc:
        raise ParameterError(
            f"array backend {backend!r} needs the optional packages of softmaps[gpu] "
            f"(array-api-compat and {backend}): {exc}") from exc
    if backend == "torch" and device is not None:
        device = lib.device(device)
    return Backend(backend, xp, device)
