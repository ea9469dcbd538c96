"""The two array namespaces the control laws are written against, once: :data:`SCALAR` (Python
floats, :mod:`math` and the builtins: one controller, the hot path of a single run and of the
hardware loop) and :class:`ftsmc.array_ops.ArrayOps` (numpy arrays of shape ``(N,)``: the
batch engine; a module of its own, so that a single run does not import the batch's
elementary functions and their checks at import).

A law step written with these names (``xp.where`` for a branch, ``xp.tanh_n`` for its tanh
arguments, ...) computes the same floats either way, operation for operation: the arithmetic
``+ - * /`` is IEEE in both, and the elementary functions of
:class:`~ftsmc.array_ops.ArrayOps` default to :class:`ftsmc.elementary.Exact`, bit for bit
:mod:`math`'s (``exact=False``: numpy's SIMD
ufuncs, within an ulp). A branch is ``where(cond, a, b)`` with both sides evaluated, so a law
written this way computes the discarded side too; on floats that is a few tens of ns.

Controller core: the standard library only.
"""

from __future__ import annotations

import math

__all__ = ["SCALAR", "ScalarOps"]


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
