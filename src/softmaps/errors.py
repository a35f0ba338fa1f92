"""Exception types of the package.

Every error that bad input can cause is a :class:`SoftmapsError`; the command line prints its
message on one line and exits with code 2.
"""
from __future__ import annotations


class SoftmapsError(Exception):
    """Base class of every error raised on bad input or failed computation."""


class MeshError(SoftmapsError, ValueError):
    """A mesh file or array cannot be used (unreadable, malformed, empty, disconnected...)."""


class ParameterError(SoftmapsError, ValueError):
    """A parameter is out of range or of the wrong kind."""


class SolverError(SoftmapsError, RuntimeError):
    """A solver failed, stalled or ran out of time without a usable answer."""


class MapFileError(SoftmapsError, ValueError):
    """A soft-map file is corrupt, foreign, or does not match the meshes given."""


class OutputError(SoftmapsError, OSError):
    """An output path cannot be written."""


class StoreError(SoftmapsError, ValueError):
    """A collection store is unusable: not a store, another format, or other parameters."""


class SchedulerError(SoftmapsError, ConnectionError):
    """The Dask scheduler cannot be reached, or has no workers."""
