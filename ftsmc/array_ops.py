"""The array namespace of the control laws written once (:mod:`ftsmc.law_ops` for the float one):
numpy arrays of shape ``(N,)``, the batch engine's.

Controller core: numpy and math only.
"""

from __future__ import annotations

import numpy as np

from .elementary import Exact, Fast, sgn_array

__all__ = ["ArrayOps"]


def _rows(*values, like=None):
    """``values`` (arrays of one shape, or numbers) as the rows of one new array (row writes:
    a quarter of ``np.stack``'s cost at N = 256)."""
    first = values[0] if like is None else like
    shape = first.shape if first.__class__ is np.ndarray else np.shape(first)
    out = np.empty((len(values), *shape))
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
        return np.count_nonzero(v) == (v.size if v.__class__ is np.ndarray else np.size(v))

    def __init__(self, exact: bool = True):
        fn = Exact if exact else Fast
        self.exact = bool(exact)
        self._fn = fn
        self.tanh = fn.tanh
        self.cosh = fn.cosh
        self._kept_exponents = None

    def power(self, a, p):
        return self._fn.power(np.asarray(a, dtype=float), p)

    def pow2(self, a1, p1, a2, p2):
        powers = self._fn.power(_rows(a1, a2), self._exponent_rows(p1, p2, like=a1))
        return powers[0], powers[1]

    def _exponent_rows(self, *exponents, like):
        """:func:`_rows` of ``exponents``, kept while they are the same objects (a law's
        constant exponents, step after step); the kept ones are held, so no new object can
        take an old one's identity."""
        kept = self._kept_exponents
        if kept is not None and len(kept[0]) == len(exponents) and kept[1] == np.shape(like) \
                and all(a is b for a, b in zip(kept[0], exponents, strict=True)):
            return kept[2]
        rows = _rows(*exponents, like=like)
        rows.flags.writeable = False
        self._kept_exponents = (exponents, np.shape(like), rows)
        return rows

    def pow3(self, a1, p1, a2, p2, a3, p3):
        powers = self._fn.power(_rows(a1, a2, a3), _rows(p1, p2, p3, like=a1))
        return powers[0], powers[1], powers[2]

    def tanh_n(self, *args):
        return tuple(self._fn.tanh(_rows(*args)))

    @staticmethod
    def clip(v, low, high):
        """``low if v < low else (high if v > high else v)``, element by element."""
        return np.where(v < low, low, np.where(v > high, high, v))
