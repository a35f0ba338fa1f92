"""Read access by key for result types that used to be plain dicts.

Kept for one release so that ``result["E_av"]`` keeps working while callers move to
``result.E_av``; each use emits a :class:`DeprecationWarning`.
"""
from __future__ import annotations

import dataclasses
import warnings


class KeyAccess:
    """Mixin for dataclasses: ``obj[name]`` returns the field ``name``, with a warning."""

    def __getitem__(self, key: str):
        if key not in {f.name for f in dataclasses.fields(self)}:
            raise KeyError(key)
        warnings.warn(f"{type(self).__name__}[{key!r}] is deprecated; use the attribute .{key}",
                      DeprecationWarning, stacklevel=2)
        return getattr(self, key)
