"""Former home of the ADMM solver, kept so that ``softmaps.solvers.fast.solve_fast`` imports.

The solver lives in :mod:`softmaps.solvers.admm`.
"""
from __future__ import annotations

from .admm import Settings, Solver, solve_fast

__all__ = ["solve_fast", "Solver", "Settings"]
