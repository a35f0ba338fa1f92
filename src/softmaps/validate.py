"""Checks of parameter values: the one place where the package validates its parameters.

Each check returns the value in its canonical Python type (``int``, ``float``, ``bool``) or
raises :class:`~softmaps.errors.ParameterError` with a one-line message that names the
parameter. Booleans are refused where a number is expected (``True`` is an ``int`` to Python,
never a meaningful patch count), and strings are refused everywhere a number is expected.
"""
from __future__ import annotations

import math
import warnings
import numbers
from collections.abc import Collection
from typing import Any

import numpy as np

from .errors import ParameterError

__all__ = ["check_int", "check_float", "check_positive", "check_choice", "check_time_limit",
           "check_seed", "check_bool", "check_threads", "check_rounds", "renamed"]


def _is_int(value: Any) -> bool:
    return isinstance(value, (numbers.Integral, np.integer)) and not isinstance(
        value, (bool, np.bool_))


def check_int(name: str, value: Any, low: int, high: int | None = None) -> int:
    """An integer in ``[low, high]``.

    Parameters
    ----------
    name : str
        Parameter name used in the message.
    value : int
        Python or NumPy integer; ``bool`` and floats (even integral ones) are refused.
    low : int
        Smallest allowed value.
    high : int, optional
        Largest allowed value (no bound when None).

    Returns
    -------
    int
    """
    if not _is_int(value):
        raise ParameterError(f"{name} must be an integer, got {value!r}")
    value = int(value)
    if value < low or (high is not None and value > high):
        bound = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ParameterError(f"{name} must be an integer {bound}, got {value}")
    return value


def check_rounds(name: str, value: Any, high: int) -> int:
    """A number of rounds: an integer in ``[0, high]`` (``bool`` and floats refused).

    Parameters
    ----------
    name : str
        Parameter name used in the message.
    value : int
    high : int
        Most rounds allowed.

    Returns
    -------
    int
    """
    if not _is_int(value):
        raise ParameterError(f"{name} must be a whole number of rounds, got {value!r}")
    return check_int(name, value, 0, high)


def check_float(name: str, value: Any, *, low: float | None = None, high: float | None = None,
                low_open: bool = False, high_open: bool = False) -> float:
    """A finite real number, optionally bounded.

    Parameters
    ----------
    name : str
        Parameter name used in the message.
    value : float
        Python or NumPy real number; ``bool``, strings and non-finite values are refused.
    low, high : float, optional
        Bounds (none when None).
    low_open, high_open : bool
        Exclude the bound itself (``value > low`` instead of ``value >= low``).

    Returns
    -------
    float
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.number)):
        raise ParameterError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ParameterError(f"{name} must be finite, got {value}")
    below = low is not None and (value <= low if low_open else value < low)
    above = high is not None and (value >= high if high_open else value > high)
    if below or above:
        if low is not None and high is not None:
            bound = f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        elif low is not None:
            bound = f"{'>' if low_open else '>='} {low:g}"
        else:
            bound = f"{'<' if high_open else '<='} {high:g}"
        raise ParameterError(f"{name} must be {bound}, got {value:g}")
    return value


def check_positive(name: str, value: Any) -> float:
    """A finite number ``> 0`` (see :func:`check_float`).

    Parameters
    ----------
    name : str
    value : float

    Returns
    -------
    float
    """
    return check_float(name, value, low=0.0, low_open=True)


def check_choice(name: str, value: Any, choices: Collection) -> Any:
    """One of ``choices``.

    Parameters
    ----------
    name : str
        Parameter name used in the message.
    value : object
    choices : collection
        Allowed values.

    Returns
    -------
    object
        ``value`` itself.
    """
    try:
        ok = value in choices
    except TypeError:  # an unhashable value tested against a set
        ok = False
    if not ok:
        listed = ", ".join(repr(c) for c in choices)
        raise ParameterError(f"unknown {name} {value!r}; choose from {listed}")
    return value


def check_time_limit(value: Any) -> float:
    """A time limit in seconds: a finite number ``> 0``.

    Parameters
    ----------
    value : float

    Returns
    -------
    float
    """
    return check_positive("time_limit", value)


def check_seed(value: Any) -> int:
    """A random seed: an integer ``>= 0``.

    Parameters
    ----------
    value : int

    Returns
    -------
    int
    """
    return check_int("seed", value, 0)


def check_bool(name: str, value: Any) -> bool:
    """A boolean (Python or NumPy ``bool``; ``0`` / ``1`` are refused).

    Parameters
    ----------
    name : str
    value : bool

    Returns
    -------
    bool
    """
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def check_threads(value: Any) -> int | None:
    """A thread count: None (let the callee choose) or an integer ``>= 1``.

    Parameters
    ----------
    value : int or None

    Returns
    -------
    int or None
    """
    return None if value is None else check_int("n_threads", value, 1)


def renamed(func: str, new: str, new_value: Any, old: str, old_value: Any, default: Any,
            *, stacklevel: int = 3) -> Any:
    """The value of a parameter that also goes by a deprecated ``old`` keyword.

    ``old_value`` None means the old keyword was not given. Given, it emits a
    :class:`DeprecationWarning` and is used, unless ``new`` was also given another value.

    Parameters
    ----------
    func : str
        Name of the function, for the messages.
    new, old : str
        Current and deprecated keyword names.
    new_value, old_value : object
        Their values in the call (``old_value`` None when not given).
    default : object
        Default value of ``new``.
    stacklevel : int
        Passed to :func:`warnings.warn` (3: the caller of ``func``).

    Returns
    -------
    object
    """
    if old_value is None:
        return new_value
    warnings.warn(f"{func}({old}=...) is deprecated; use {new}=...", DeprecationWarning,
                  stacklevel=stacklevel)
    if not (new_value is default or new_value == default) and new_value != old_value:
        raise ParameterError(f"give {new} or its deprecated alias {old}, not both")
    return old_value
