"""The two array namespaces the control laws are written against, once: :data:`SCALAR` (Python
floats, :mod:`math` and the builtins: one controller, the hot path of a single run and of the
hardware loop) and :class:`ArrayOps` (numpy arrays of shape ``(N,)``: the batch engine).

A law step written with these names (``xp.where`` for a branch, ``xp.tanh_n`` for its tanh
arguments, ...) computes the same floats either way, operation for operation: the arithmetic
``+ - * /`` is IEEE in both, and the elementary functions of :class:`ArrayOps` default to
:class:`ftsmc.elementary.Exact`, bit for bit :mod:`math`'s (``exact=False``: numpy's SIMD
ufuncs, within an ulp). A branch is ``where(cond, a, b)`` with both sides evaluated, so a law
written this way computes the discarded side too; on floats that is a few tens of ns.

Controller core: numpy and math only.
"""

from __future__ import annotations

import math

import numpy as np

from .elementary import Exact, Fast, sgn_array

__all__ = ["SCALAR", "ArrayOps", "ScalarOps"]


def _where(cond, a, b):
    return a if cond else b


def _sgn(v):
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


def _power(a, p):
    try:
        return a**p
    except OverflowError:  # float ** raises where * (and numpy) would give inf
        return math.inf


def _pow2(a1, p1, a2, p2):
    return _power(a1, p1), _power(a2, p2)


def _pow3(a1, p1, a2, p2, a3, p3):
    return _power(a1, p1), _power(a2, p2), _power(a3, p3)


def _tanh_n(*args):
    return tuple(map(math.tanh, args))


def _mod(a, b):
    return a % b


def _isnan(v):
    return v != v


def _not(v):
    return not v


def _clip(v, low, high):
    return low if v < low else (high if v > high else v)


def _count(v):
    return 1 if v else 0


def _all(v):
    return bool(v)


class ScalarOps:
    """Python floats: builtins and :mod:`math` (``where`` is a conditional expression)."""

    name = "scalar"
    where = staticmethod(_where)
    abs = staticmethod(abs)
    minimum = staticmethod(min)
    maximum = staticmethod(max)
    sign = staticmethod(_sgn)  # sgn(0) = 0
    sign_nan = staticmethod(_sgn)
    power = staticmethod(_power)
    pow2 = staticmethod(_pow2)
    pow3 = staticmethod(_pow3)
    tanh = staticmethod(math.tanh)
    tanh_n = staticmethod(_tanh_n)
    cosh = staticmethod(math.cosh)
    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    mod = staticmethod(_mod)  # Python's float %: the sign of the divisor, as numpy's mod
    isnan = staticmethod(_isnan)
    isfinite = staticmethod(math.isfinite)
    logical_not = staticmethod(_not)
    clip = staticmethod(_clip)
    count = staticmethod(_count)
    all = staticmethod(_all)


#: The namespace of one controller on floats.
SCALAR = ScalarOps()


def _rows(*values, like=None):
    """``values`` (arrays of one shape, or numbers) as the rows of one new array (row writes:
    a quarter of ``np.stack``'s cost at N = 256)."""
    out = np.empty((len(values), *np.shape(values[0] if like is None else like)))
    for row, value in enumerate(values):
        out[row] = value
    return out


class ArrayOps:
    """numpy arrays of shape ``(N,)``; ``exact`` picks :class:`~ftsmc.elementary.Exact`
    (bit for bit :data:`SCALAR`) or :class:`~ftsmc.elementary.Fast` (numpy's SIMD ufuncs).

    ``pow3`` and ``tanh_n`` stack their arguments into one ``(k, N)`` call: at the batch sizes
    of a study a numpy call costs more than the arithmetic it does.
    """

    name = "array"
    where = staticmethod(np.where)
    abs = staticmethod(np.abs)
    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)
    sign = staticmethod(sgn_array)
    #: sgn where a nan argument may give nan (not 0): only where a nan factor follows anyway.
    sign_nan = staticmethod(np.sign)
    isnan = staticmethod(np.isnan)
    isfinite = staticmethod(np.isfinite)
    # numpy's sin, cos and mod are the C library's bit for bit (ftsmc/elementary.py)
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    mod = staticmethod(np.mod)
    logical_not = staticmethod(np.logical_not)
    count = staticmethod(np.count_nonzero)

    @staticmethod
    def all(v) -> bool:
        """Whether every element is true (a count: several times cheaper than ``.all()``)."""
        return np.count_nonzero(v) == np.size(v)

    def __init__(self, exact: bool = True):
        fn = Exact if exact else Fast
        self.exact = bool(exact)
        self._fn = fn
        self.tanh = fn.tanh
        self.cosh = fn.cosh

    def power(self, a, p):
        return self._fn.power(np.asarray(a, dtype=float), p)

    def pow2(self, a1, p1, a2, p2):
        powers = self._fn.power(_rows(a1, a2), _rows(p1, p2, like=a1))
        return powers[0], powers[1]

    def pow3(self, a1, p1, a2, p2, a3, p3):
        powers = self._fn.power(_rows(a1, a2, a3), _rows(p1, p2, p3, like=a1))
        return powers[0], powers[1], powers[2]

    def tanh_n(self, *args):
        return tuple(self._fn.tanh(_rows(*args)))

    @staticmethod
    def clip(v, low, high):
        """``low if v < low else (high if v > high else v)``, element by element."""
        return np.where(v < low, low, np.where(v > high, high, v))
