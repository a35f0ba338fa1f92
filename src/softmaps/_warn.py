"""Where a warning of the package points: the first frame outside it."""
from __future__ import annotations

import os
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))


def user_level() -> int:
    """The ``stacklevel``, for a ``warnings.warn`` in the calling function, of the first
    frame outside this package (the user's call), however deep inside it the warning is
    raised.

    Returns
    -------
    int
    """
    frame, level = sys._getframe(1), 1
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(_HERE):
        frame, level = frame.f_back, level + 1
    return level
