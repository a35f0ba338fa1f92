"""softmaps: soft maps between surfaces (Solomon, Nguyen, Butscher, Ben-Chen, Guibas, SGP 2012).

A soft map is a probability matrix ``A`` (source patches x target patches) found by a convex
program that trades descriptor agreement against continuity measured by a generalised Earth
Mover's Distance. Quick start::

    import softmaps
    src, tgt = softmaps.example_pair()
    m = softmaps.soft_map(src, tgt, n_patches=20)
    print(m.summary())

The pipeline's stages have a module each (``mesh``, ``spectral``, ``descriptors``,
``patches``, ``preprocess``, ``program``, ``solvers``, ``pipeline``); ``params`` holds every
parameter of a map (:class:`MapParams`). ``softmaps.analysis``, ``evaluate``, ``transfer``,
``viz``, ``collection`` and ``sweep`` are attributes of the package, imported on first use.
"""
from __future__ import annotations

__version__ = "0.1.0"

from .errors import (MapFileError, MeshError, OutputError, ParameterError, SchedulerError,
                     SoftmapsError, SolverError, StoreError)
from .examples import example_pair, example_shape
from .mesh import Mesh, load_mesh, make_mesh
from .patches import Patches, compute_patches
from .preprocess import Shape, descriptor_distances, preprocess
from .program import Program
from .params import MapParams
from .pipeline import build_program, soft_map
from .softmap import SoftMap

#: Submodules reachable as attributes of the package, imported on first use: they pull in
#: plotting, HiGHS or Dask, which ``import softmaps`` does not need.
_LAZY_SUBMODULES = ("analysis", "evaluate", "transfer", "viz", "collection", "sweep",
                    "solvers", "params", "pipeline", "validate", "npz", "helper")

__all__ = [
    "__version__", "SoftmapsError", "MeshError", "ParameterError", "SolverError",
    "MapFileError", "OutputError", "StoreError", "SchedulerError", "Mesh", "load_mesh",
    "make_mesh", "example_pair", "example_shape", "Patches", "compute_patches", "Shape",
    "preprocess", "descriptor_distances", "Program", "MapParams", "SoftMap", "build_program",
    "soft_map",
]


def __getattr__(name: str):
    if name in _LAZY_SUBMODULES:
        import importlib

        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY_SUBMODULES))
