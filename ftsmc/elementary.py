"""The elementary functions of the batch laws (:mod:`ftsmc.batch`): :class:`Exact`, bit for bit
the scalar laws' ``math.tanh``, ``math.cosh`` and ``float.__pow__``, and :class:`Fast`, numpy's
SIMD ufuncs (equal within an ulp or so).

Controller core: numpy and math only.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["IGNORE_FP_ERRORS", "LIBM_COSH", "LIBM_FLOAT_POWER", "LIBM_POWER", "LIBM_TANH_BY_EXPM1",
           "Exact", "Fast", "saturate_array", "sgn_array", "stack_floats"]

#: ``np.errstate`` of a batch step: overflow and nan are the scalar code's own results there
#: (it computes them without warnings), not errors.
IGNORE_FP_ERRORS = {"over": "ignore", "invalid": "ignore", "divide": "ignore"}


def _safe_pow(x: float, y: float) -> float:
    """``x ** y``, with ``inf`` where Python raises on an overflow (as numpy gives)."""
    try:
        return x**y
    except OverflowError:
        return math.inf


def _baseline_loop_only(name: str) -> bool:
    """Whether numpy's float64 loops of the ufunc ``name`` are all its baseline loop on this CPU
    (no SIMD variant dispatched); False where numpy (< 2.2) cannot say."""
    try:
        from numpy.lib.introspect import opt_func_info
    except ImportError:  # pragma: no cover - numpy < 2.2 cannot say
        return False
    loops = opt_func_info(func_name=f"^{name}$", signature="^d+$").get(name, {})
    return bool(loops) and all(v["current"].startswith("baseline") for v in loops.values())


def _numpy_calls_libm(name: str, numpy_fn, python_fn) -> bool:
    """Whether numpy's float64 loop of the ufunc ``name`` is, on this CPU, its baseline loop
    (no SIMD variant dispatched), which for ``cosh`` and ``power`` calls the C library's
    function element by element as :mod:`math` and ``float.__pow__`` do; also checked on a
    sample of arguments (``numpy_fn`` and ``python_fn`` of the same array)."""
    return _baseline_loop_only(name) and bool(np.array_equal(numpy_fn(_PROBE),
                                                             python_fn(_PROBE)))


_PROBE = np.linspace(0.0, 40.0, 1001)
_PROBE_EXPONENTS = np.linspace(0.1, 3.0, _PROBE.size)
#: numpy's own loops are the C library's here: used by :class:`Exact` (same bits, no Python
#: call per element).
LIBM_COSH = _numpy_calls_libm("cosh", np.cosh,
                              lambda x: np.array([math.cosh(v) for v in x.tolist()]))
LIBM_POWER = _numpy_calls_libm(
    "power", lambda x: np.power(x, _PROBE_EXPONENTS),
    lambda x: np.array([a**b for a, b in zip(x.tolist(), _PROBE_EXPONENTS.tolist(),
                                             strict=True)]))


def _float_power_is_libm() -> bool:
    """Whether ``np.float_power`` equals ``float.__pow__`` bit for bit on a probe of ordinary
    arguments and of the special ones (0, nan, inf, exponents 0 and 2). numpy gives its
    ``float_power`` no SIMD loop: each element is the C library's ``pow``, as Python's is,
    where ``np.power``'s loop is numpy's own vector code on CPUs with AVX-512."""
    rng = np.random.default_rng(20261224)
    bases = np.concatenate([_PROBE, 10.0 ** rng.uniform(-300.0, 300.0, 2_000),
                            [0.0, 5e-324, 1.0, math.inf, math.nan]])
    exponents = np.concatenate([_PROBE_EXPONENTS, rng.uniform(0.05, 4.0, 2_000),
                                [0.5, 2.0, 0.0, 2.0, 0.7]])
    with np.errstate(**IGNORE_FP_ERRORS):
        got = np.float_power(bases, exponents)
    want = np.array([_safe_pow(a, b) for a, b in zip(bases.tolist(), exponents.tolist(),
                                                      strict=True)])
    return bool(np.array_equal(got, want, equal_nan=True))


#: ``np.float_power`` is the C library's ``pow`` element by element here: :class:`Exact`'s
#: ``power`` then costs one numpy call instead of one Python call per element (a sixth of the
#: time at the batch sizes of a study). ``None`` until the first exact ``power`` that needs it
#: checks it (:func:`_float_power_is_exact`; a single run never needs it).
LIBM_FLOAT_POWER: bool | None = None


def _float_power_is_exact() -> bool:
    """:data:`LIBM_FLOAT_POWER`, probed at the first call."""
    global LIBM_FLOAT_POWER
    if LIBM_FLOAT_POWER is None:
        LIBM_FLOAT_POWER = _float_power_is_libm()
    return LIBM_FLOAT_POWER


def _expm1_numpy(t: np.ndarray) -> None:
    np.expm1(t, out=t)


def _expm1_by_complex(t: np.ndarray) -> None:
    """``expm1`` in place by numpy's complex ``expm1`` of ``t + 0j``, whose real part is the C
    library's ``expm1(t) * cos(0) - 2 sin(0)^2``, that is ``expm1(t)`` exactly: numpy's complex
    loops call the C library element by element where its real one is vector code."""
    z = t.astype(complex)
    np.expm1(z, out=z)
    t[...] = z.real


def _tanh_by_expm1(x: np.ndarray, expm1=_expm1_numpy) -> np.ndarray:
    """``tanh`` by the C library's own algorithm (fdlibm's ``s_tanh.c``, which glibc keeps),
    written with numpy's ``expm1``: for ``|x| >= 22`` it is ``+-1``; for ``1 <= |x| < 22``
    ``1 - 2 / (expm1(2|x|) + 2)``; below ``-t / (t + 2)`` with ``t = expm1(-2|x|)``; for
    ``|x| < 2**-55`` it is ``x``. Bit for bit ``math.tanh`` where ``expm1`` (in place: numpy's
    real one, or its complex one) is the C library's and the C library computes ``tanh`` this
    way: both are checked once (:data:`LIBM_TANH_BY_EXPM1` at import,
    :func:`_tanh_by_complex_expm1_is_exact` at the first use)."""
    # |x| capped at 25: past 22 the branches below give 1.0 exactly (2 / (t + 2) < 2**-54), as
    # the library's own branch does, inf and overflow included; nan stays nan. Tiny |x| gives
    # |x| exactly (2|x| / 2), as the library's x (1 + x) does.
    # (Written in place: at the batch sizes of a study a numpy call costs mostly its overhead,
    # and a fresh array for each intermediate adds to it.)
    a = np.abs(x)
    np.minimum(a, 25.0, out=a)
    # 2|x| for |x| >= 1, else -2|x|: the sign of |x| - 1 (+0.0 at 1 picks the first branch)
    t = a + a
    np.copysign(t, a - 1.0, out=t)
    expm1(t)
    t2 = t + 2.0
    z = np.divide(t, t2)
    np.negative(z, out=z)
    np.divide(2.0, t2, out=t2)  # 1 - 2 / (t + 2) where |x| >= 1
    np.subtract(1.0, t2, out=t2)
    np.copyto(z, t2, where=a >= 1.0)
    return np.copysign(z, x, out=z)


def _tanh_probe() -> np.ndarray:
    """Arguments in every branch of the algorithm and at its edges, both signs."""
    edges = np.array([0.0, 5e-324, 2.0**-1030, 2.0**-56, 2.0**-55, 2.0**-54, 0.5, 1.0 - 2.0**-53,
                      1.0, 1.0 + 2.0**-52, 19.0, 21.999999999999996, 22.0, 25.0, 30.0, 1e300,
                      math.inf])
    rng = np.random.default_rng(20261217)
    body = np.concatenate([np.linspace(0.0, 25.0, 5_001), 10.0 ** rng.uniform(-320.0, 1.5, 5_000),
                           rng.uniform(0.0, 2.0, 5_000)])
    magnitudes = np.concatenate([edges, body])
    return np.concatenate([magnitudes, -magnitudes])


def _tanh_by_expm1_is_exact(expm1=_expm1_numpy) -> bool:
    probe = _tanh_probe()
    got = _tanh_by_expm1(probe, expm1)
    want = np.array([math.tanh(v) for v in probe.tolist()])
    return bool(np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want)))


#: ``tanh`` by :func:`_tanh_by_expm1` equals ``math.tanh`` here (numpy's ``expm1`` is the C
#: library's and the probe of every branch agrees): :class:`Exact` then takes ~10 array calls
#: instead of one Python call per element, about a quarter of a batch law's step at N = 256.
LIBM_TANH_BY_EXPM1 = _baseline_loop_only("expm1") and _tanh_by_expm1_is_exact()
#: The same with numpy's complex ``expm1`` (:func:`_expm1_by_complex`): ``None`` until the
#: first exact ``tanh`` that needs it checks it (the probe costs a few ms: a single run never
#: needs it).
LIBM_TANH_BY_COMPLEX_EXPM1: bool | None = None


def _tanh_by_complex_expm1_is_exact() -> bool:
    """:data:`LIBM_TANH_BY_COMPLEX_EXPM1`, probed at the first call."""
    global LIBM_TANH_BY_COMPLEX_EXPM1
    if LIBM_TANH_BY_COMPLEX_EXPM1 is None:
        LIBM_TANH_BY_COMPLEX_EXPM1 = _tanh_by_expm1_is_exact(_expm1_by_complex)
    return LIBM_TANH_BY_COMPLEX_EXPM1


def _exact_map(fn, x: np.ndarray) -> np.ndarray:
    """``fn`` (a scalar :mod:`math` function) on every element of ``x``, any shape."""
    return np.fromiter(map(fn, x.ravel().tolist()), float, count=x.size).reshape(x.shape)


class Exact:
    """The elementary functions of the scalar laws, with the scalar laws' bits: Python's own
    ``math.tanh``, ``math.cosh`` and ``float.__pow__`` element by element, or a numpy ufunc
    where it runs the same C library function element by element: the real ufunc itself
    (:func:`_numpy_calls_libm`), ``float_power`` for ``pow`` (:data:`LIBM_FLOAT_POWER`), the
    complex ``expm1`` for ``tanh``'s (:func:`_expm1_by_complex`). Each is checked on a probe
    before it is used.

    numpy's SIMD ``tanh``, ``cosh`` and ``power`` differ from the C library's by an ulp in a few
    per cent of the arguments (and differently in SIMD lanes and in the tail of an array, so a
    result would depend on which other instances share the batch). An ulp is enough for a
    closed loop with Coulomb friction to drift apart within seconds; with these, a batch is
    bit-for-bit the scalar loop whatever its size. (``sin``, ``cos``, ``floor`` and ``mod`` of
    numpy already agree with the C library's bit for bit.)
    """

    @staticmethod
    def tanh(x: np.ndarray) -> np.ndarray:
        if LIBM_TANH_BY_EXPM1:
            return _tanh_by_expm1(x)
        if _tanh_by_complex_expm1_is_exact():  # three rows at N = 256: 26 us, against 35 us
            return _tanh_by_expm1(x, _expm1_by_complex)
        return _exact_map(math.tanh, x)

    @staticmethod
    def cosh(x: np.ndarray) -> np.ndarray:
        return np.cosh(x) if LIBM_COSH else _exact_map(math.cosh, x)

    @staticmethod
    def power(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``a ** b`` for ``a >= 0`` (or nan); overflow gives ``inf`` as in numpy."""
        if LIBM_POWER:
            return np.power(a, b)
        if _float_power_is_exact():
            return np.float_power(a, b)
        # (b broadcast only where it is not a's shape already: broadcast_to costs 3.5 us a
        # call, two calls a batch law step)
        exps = b if b.__class__ is np.ndarray and b.shape == a.shape else \
            np.broadcast_to(b, a.shape)
        base, exps = a.ravel().tolist(), exps.ravel().tolist()
        try:
            out = np.fromiter(map(pow, base, exps), float, count=a.size)
        except OverflowError:  # float ** raises where numpy gives inf
            out = np.array([_safe_pow(x, y) for x, y in zip(base, exps, strict=True)])
        return out.reshape(a.shape)


class Fast:
    """numpy's ufuncs (SIMD): faster, equal to :class:`Exact` within an ulp or so."""

    tanh = staticmethod(np.tanh)
    cosh = staticmethod(np.cosh)

    power = staticmethod(np.power)


def stack_floats(values) -> np.ndarray:
    """One float per controller, stacked into an ``(N,)`` array."""
    return np.array([float(v) for v in values], dtype=float)


def sgn_array(v: np.ndarray) -> np.ndarray:
    """:func:`ftsmc.controller.sgn` on arrays (``sgn(0) = sgn(nan) = 0``)."""
    return np.where(v > 0.0, 1.0, np.where(v < 0.0, -1.0, 0.0))


def saturate_array(v: np.ndarray) -> np.ndarray:
    """:func:`ftsmc.controller.saturate` on arrays (nan passes, as in the scalar one)."""
    return np.where(v > 1.0, 1.0, np.where(v < -1.0, -1.0, v))
