"""One validation layer for every parameter a user can set (scenarios, plant options, gains,
calibration files, CLI flags).

Each checker takes the parameter's dotted name, checks the value and returns it normalised, or
raises :class:`ftsmc.errors.ConfigError` naming the parameter, the constraint and the value::

    >>> positive("plant_options.duration_s", 0)
    Traceback (most recent call last):
    ...
    ftsmc.errors.ConfigError: plant_options.duration_s must satisfy 0 < duration_s, got 0

Booleans are never numbers here (``True`` is not 1 N), strings are never booleans (``"no"`` is
not false), and a float with a fraction is never an integer (1.5 encoder counts per revolution).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from numbers import Integral, Real

from .errors import ConfigError

__all__ = ["boolean", "choice", "integer", "nonnegative", "positive", "real", "text", "vector"]


def _short(name: str) -> str:
    return name.rsplit(".", 1)[-1]


def _bounds_text(name: str, low: float, high: float, low_open: bool, high_open: bool) -> str:
    short = _short(name)
    lo = f"{low:g} {'<' if low_open else '<='} " if low > -math.inf else ""
    hi = f" {'<' if high_open else '<='} {high:g}" if high < math.inf else ""
    if not lo and not hi:
        return f"{short} finite"
    return f"{lo}{short}{hi}"


def real(name: str, value: object, *, low: float = -math.inf, high: float = math.inf,
         low_open: bool = False, high_open: bool = False, allow_inf: bool = False) -> float:
    """A real number in ``[low, high]`` (``(low, ...`` with ``low_open``), finite unless
    ``allow_inf``; returned as ``float``. With ``allow_inf``, ``+inf`` ("no limit") passes
    whatever ``high`` is: the bound applies to finite values."""
    # The constraint's text only where it is raised: formatting it for every value checked
    # made a check 1.32 us instead of 0.47 us here, and a sweep's scenario build makes 145.
    if type(value) is float:  # the common case, without the ABC check below (0.2 us)
        v = value
    elif isinstance(value, bool) or not isinstance(value, Real):
        raise _refusal(name, value, low, high, low_open, high_open, allow_inf, ", a real number")
    else:
        try:
            v = float(value)
        except (OverflowError, ValueError) as exc:  # a huge int, an exotic Real
            raise _refusal(name, value, low, high, low_open, high_open, allow_inf,
                           ", a real number") from exc
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise _refusal(name, value, low, high, low_open, high_open, allow_inf, ", finite")
    if allow_inf and v == math.inf:
        return v
    if v < low or v > high or (low_open and v == low) or (high_open and v == high):
        raise _refusal(name, value, low, high, low_open, high_open, allow_inf)
    return v


def _refusal(name: str, value: object, low: float, high: float, low_open: bool,
             high_open: bool, allow_inf: bool, what: str = "") -> ConfigError:
    """The error :func:`real` raises for ``value``: its constraint, then ``what`` more."""
    text = _bounds_text(name, low, high, low_open, high_open)
    return ConfigError(name, text + (" (inf allowed)" if allow_inf else "") + what, value)


def positive(name: str, value: object, *, high: float = math.inf,
             allow_inf: bool = False) -> float:
    """A real number ``0 < value <= high`` (strictly positive)."""
    return real(name, value, low=0.0, high=high, low_open=True,
                high_open=high == math.inf and not allow_inf, allow_inf=allow_inf)


def nonnegative(name: str, value: object, *, high: float = math.inf) -> float:
    """A finite real number ``0 <= value <= high``."""
    return real(name, value, low=0.0, high=high)


def integer(name: str, value: object, *, low: int | None = None,
            high: int | None = None) -> int:
    """An integer in ``[low, high]``; bools and floats (even ``2.0``) are refused."""
    lo = "" if low is None else f"{low} <= "
    hi = "" if high is None else f" <= {high}"
    constraint = f"{lo}{_short(name)}{hi}, an integer" if (lo or hi) else "an integer"
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ConfigError(name, constraint, value)
    v = int(value)
    if (low is not None and v < low) or (high is not None and v > high):
        raise ConfigError(name, constraint, value)
    return v


def boolean(name: str, value: object) -> bool:
    """``True`` or ``False`` and nothing else (no strings, no 0/1)."""
    if not isinstance(value, bool):
        raise ConfigError(name, "true or false", value)
    return value


def choice(name: str, value: object, options: Iterable[object]) -> object:
    """One of ``options``."""
    options = tuple(options)
    try:
        ok = value in options
    except TypeError:  # an unhashable value against a set-like container
        ok = False
    if not ok:
        raise ConfigError(name, f"one of {', '.join(map(repr, options))}", value)
    return value


def text(name: str, value: object, *, pattern_doc: str | None = None,
         allowed: str | None = None) -> str:
    """A non-empty string; with ``allowed``, made only of those characters."""
    if not isinstance(value, str) or not value:
        raise ConfigError(name, "a non-empty string", value)
    if allowed is not None and any(c not in allowed for c in value):
        raise ConfigError(name, pattern_doc or f"only the characters {allowed!r}", value)
    return value


def vector(name: str, value: object, length: int, **bounds) -> tuple[float, ...]:
    """A sequence of exactly ``length`` real numbers, each checked by :func:`real`."""
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ConfigError(name, f"a list of {length} numbers", value)
    if len(value) != length:
        raise ConfigError(name, f"a list of {length} numbers", value)
    return tuple(real(f"{name}[{i}]", v, **bounds) for i, v in enumerate(value))
