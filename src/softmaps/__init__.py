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
parameter of a map (:class:`MapParams`). The public names and the submodules (``analysis``,
``evaluate``, ``transfer``, ``viz``, ``collection``, ``sweep`` and the stages) are attributes
of the package, each imported on first use: ``import softmaps`` alone imports no NumPy.
"""
from __future__ import annotations

__version__ = "0.1.0"

import importlib
import sys
import types
from typing import TYPE_CHECKING

from .errors import (MapFileError, MeshError, OutputError, ParameterError, SchedulerError,
                     SoftmapsError, SolverError, StoreError)

#: The public names of the package and the submodules that define them, imported on first
#: use: ``import softmaps`` then costs no NumPy or SciPy import, so the command line (its
#: ``--help``, its helper process) starts at once.
_LAZY_NAMES = {
    "example_pair": "examples", "example_shape": "examples",
    "Mesh": "mesh", "load_mesh": "mesh", "make_mesh": "mesh",
    "Patches": "patches", "compute_patches": "patches",
    "Shape": "preprocess", "descriptor_distances": "preprocess", "preprocess": "preprocess",
    "Program": "program", "MapParams": "params",
    "build_program": "pipeline", "soft_map": "pipeline", "SoftMap": "softmap",
}

if TYPE_CHECKING:  # (for type checkers and editors; at run time see __getattr__)
    from .examples import example_pair, example_shape
    from .mesh import Mesh, load_mesh, make_mesh
    from .params import MapParams
    from .patches import Patches, compute_patches
    from .pipeline import build_program, soft_map
    from .preprocess import Shape, descriptor_distances, preprocess
    from .program import Program
    from .softmap import SoftMap

#: Submodules listed by ``dir(softmaps)``; these and the others are imported on first use
#: as attributes of the package (some pull in plotting, HiGHS or Dask).
_LAZY_SUBMODULES = ("analysis", "evaluate", "transfer", "viz", "collection", "sweep",
                    "solvers", "params", "pipeline", "validate", "npz", "helper")

__all__ = [
    "__version__", "SoftmapsError", "MeshError", "ParameterError", "SolverError",
    "MapFileError", "OutputError", "StoreError", "SchedulerError", "Mesh", "load_mesh",
    "make_mesh", "example_pair", "example_shape", "Patches", "compute_patches", "Shape",
    "preprocess", "descriptor_distances", "Program", "MapParams", "SoftMap", "build_program",
    "soft_map",
]


class _Package(types.ModuleType):
    """The package's module type: ``softmaps.preprocess`` stays the function when the
    submodule of that name is imported (the import binds the submodule on its package)."""

    def __setattr__(self, name: str, value) -> None:
        if name == "preprocess" and isinstance(value, types.ModuleType):
            value = value.preprocess
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


def __getattr__(name: str):
    module = _LAZY_NAMES.get(name)
    if module is not None:
        value = getattr(importlib.import_module(f".{module}", __name__), name)
        globals()[name] = value
        return value
    if not name.startswith("__"):
        # any submodule, as an import of the package made most of them reachable
        try:
            return importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{name}":
                raise
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY_NAMES) | set(_LAZY_SUBMODULES))
