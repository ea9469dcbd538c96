"""Tests of ftsmc.metrics against closed-form integrals and exact rational references.

Tolerances are discretisation bounds, not guesses. For the linear interpolant ``e_hat`` of a
smooth ``e`` sampled with largest step ``h``, ``|e_hat - e| <= h^2 max|e''| / 8`` pointwise, so
``| int |e_hat| - int |e| | <= int |e_hat - e| <= T h^2 max|e''| / 8`` even across sign changes,
and with the weight ``tau <= T``: ITAE error ``<= (T^2 / 2) h^2 max|e''| / 8``. The trapezoidal
rule on a smooth ``f`` errs by at most ``T h^2 max|f''| / 12``. Piecewise-linear data are checked
for exact (or few-ulp) equality with a :class:`fractions.Fraction` computation written
independently of the module (split at zeros, integrate polynomials).
"""

from __future__ import annotations

import math
import time
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ftsmc.errors import ConfigError
from ftsmc.metrics import (
    ChatteringIndex,
    chattering,
    iae,
    isv,
    itae,
    max_abs,
    reaching_time,
    settling_time,
    summarize,
)

SUMMARY_KEYS = {
    "iae_e1",
    "iae_e2",
    "itae_e1",
    "itae_e2",
    "isv",
    "max_abs_u",
    "reaching_time",
    "settling_time",
    "chattering_tv_per_s",
    "chattering_hf_share",
}


# --------------------------------------------------------------------------------------------
# exact references (independent of the module's formulas)


def _exact_pieces(t, x):
    """Yield (p, q, alpha, beta) with x_hat(tau) = alpha + beta tau of one sign on [p, q]."""
    for t0, t1, a, b in zip(t[:-1], t[1:], x[:-1], x[1:], strict=True):
        t0, t1, a, b = (Fraction(v) for v in (t0, t1, a, b))
        beta = (b - a) / (t1 - t0)
        alpha = a - beta * t0
        if a * b < 0:
            tz = t0 + (t1 - t0) * a / (a - b)
            yield t0, tz, alpha, beta
            yield tz, t1, alpha, beta
        else:
            yield t0, t1, alpha, beta


def _sign_on(p, q, alpha, beta):
    mid = alpha + beta * (p + q) / 2
    return 1 if mid >= 0 else -1


def exact_iae(t, x):
    total = Fraction(0)
    for p, q, alpha, beta in _exact_pieces(t, x):
        total += _sign_on(p, q, alpha, beta) * (alpha * (q - p) + beta * (q * q - p * p) / 2)
    return total


def exact_itae(t, x, origin=0):
    origin = Fraction(origin)
    total = Fraction(0)
    for p, q, alpha, beta in _exact_pieces(t, x):
        # int (tau - origin) (alpha + beta tau) dtau
        c0, c1, c2 = -origin * alpha, alpha - origin * beta, beta
        val = c0 * (q - p) + c1 * (q**2 - p**2) / 2 + c2 * (q**3 - p**3) / 3
        total += _sign_on(p, q, alpha, beta) * val
    return total


def exact_isv_linear(t, x):
    total = Fraction(0)
    for t0, t1, a, b in zip(t[:-1], t[1:], x[:-1], x[1:], strict=True):
        t0, t1, a, b = (Fraction(v) for v in (t0, t1, a, b))
        total += (t1 - t0) * (a * a + a * b + b * b) / 3
    return total


# Dyadic data: every crossing fraction |a| / (|a| + |b|) and every area is a short binary
# fraction, so the float computation is exact and IAE can be compared with ``==``.
PL_T = np.array([0.0, 0.5, 1.0, 2.0, 2.25, 3.0, 5.0, 5.5])
PL_E = np.array([1.0, -3.0, 1.0, -1.0, -1.0, 0.0, 1.5, -0.5])


# --------------------------------------------------------------------------------------------
# validation


def _raises(parameter, fragment, func, *args, **kwargs):
    with pytest.raises(ConfigError) as info:
        func(*args, **kwargs)
    assert info.value.parameter == parameter
    message = str(info.value)
    assert message.startswith(f"{parameter} must satisfy ")
    assert fragment in message, message
    return info.value


T3 = np.array([0.0, 1.0, 2.0])
X3 = np.array([1.0, 2.0, 3.0])


@pytest.mark.parametrize("func", [iae, itae, isv])
def test_integrals_reject_bad_signals(func):
    _raises("e" if func is not isv else "u", "len(", func, T3, X3[:2])
    err = _raises("e" if func is not isv else "u", "first bad index 1", func, T3, [0, np.nan, 1])
    assert math.isnan(err.value)
    _raises("e" if func is not isv else "u", "got inf", func, T3, [0, 1, np.inf])
    _raises("t", "len(t) >= 2, got 1", func, [0.0], [1.0])
    _raises("t", "fails at k=1), got (1.0, 1.0)", func, [0.0, 1.0, 1.0], X3)
    _raises("t", "fails at k=0), got (2.0, 1.0)", func, [2.0, 1.0, 3.0], X3)
    _raises("t", "t.ndim == 1, got (3, 1)", func, T3[:, None], X3)
    _raises("t", "every sample finite", func, [0.0, np.nan, 2.0], X3)
    _raises("t", "a real-valued 1-D array", func, ["a", "b"], [1.0, 2.0])
    _raises("t", "a real-valued 1-D array", func, [0j, 1j], [1.0, 2.0])


def test_windows_and_options_are_validated():
    _raises("t_start", "t[0] = 0.0 <= t_start < t[-1] = 2.0, got -0.5", iae, T3, X3, t_start=-0.5)
    _raises("t_start", "got 2.0", iae, T3, X3, t_start=2.0)
    _raises("t_end", "t_start = 1.0 < t_end <= t[-1] = 2.0, got 1.0", iae, T3, X3, t_start=1.0,
            t_end=1.0)
    _raises("t_end", "got 3.0", isv, T3, X3, t_end=3.0)
    _raises("t_origin", "t_origin <= window start 1.0, got 1.5", itae, T3, X3, t_start=1.0,
            t_origin=1.5)
    _raises("method", "method in ('trapezoid', 'linear', 'zoh'), got 'simpson'", isv, T3, X3,
            method="simpson")
    _raises("band", "0 <= band < inf, got -0.1", reaching_time, T3, X3, -0.1)
    _raises("band", "got nan", reaching_time, T3, X3, float("nan"))
    _raises("tolerance", "0 < tolerance < inf, got 0.0", settling_time, T3, X3, 0.0)
    _raises("reference", "reference != 0 and finite, got 0.0", settling_time, T3, X3, 0.1,
            reference=0.0)
    _raises("u", "len(u) >= 1, got 0", max_abs, [])
    t = np.arange(0.0, 1.0, 0.01)  # fs = 100 Hz: Nyquist 50 Hz is not above a 50 Hz cutoff
    _raises("cutoff_hz", "Nyquist frequency 50 Hz", chattering, t, np.sin(t), 50.0)
    _raises("cutoff_hz", "0 < cutoff_hz < inf, got -1.0", chattering, t, np.sin(t), -1.0)
    z = np.zeros_like(t)
    _raises("isv_method", "got 'rk4'", summarize, t, z, z, z, z, isv_method="rk4")
    _raises("s", "len(s) == len(t) = 100, got 99", summarize, t, z, z, z, z[1:])
    _raises("settling_reference", "got 0", summarize, t, z, z, z, z, settling_reference=0,
            cutoff_hz=10.0)


# --------------------------------------------------------------------------------------------
# IAE and ITAE


@pytest.mark.parametrize("n", [1000, 4001])
def test_iae_itae_of_sine_over_one_period(n):
    # int_0^{2pi} |sin| = 4; int_0^{2pi} t |sin t| dt = pi + 3 pi = 4 pi (by parts:
    # int t sin t = sin t - t cos t). n = 1000 puts the zero at pi inside a segment.
    t = np.linspace(0.0, 2.0 * np.pi, n)
    h = t[1] - t[0]
    e = np.sin(t)
    assert abs(iae(t, e) - 4.0) <= 2.0 * np.pi * h**2 / 8.0
    assert abs(itae(t, e) - 4.0 * np.pi) <= (2.0 * np.pi) ** 2 / 2.0 * h**2 / 8.0


@pytest.mark.parametrize("half_periods", [1, 3, 8])
def test_itae_of_sine_over_half_periods(half_periods):
    # Half period k contributes int_{(k-1)pi}^{k pi} t |sin t| dt = (2k - 1) pi; the sum is m^2 pi.
    T = half_periods * np.pi
    t = np.linspace(0.0, T, 200 * half_periods + 7)
    h = t[1] - t[0]
    assert abs(iae(t, np.sin(t)) - 2.0 * half_periods) <= T * h**2 / 8.0
    assert abs(itae(t, np.sin(t)) - half_periods**2 * np.pi) <= T**2 / 2.0 * h**2 / 8.0


def test_iae_is_second_order_across_zero_crossings():
    # Halving h must divide the error by ~4 (the crossings cost no lower-order term).
    errors = []
    for n in (301, 601, 1201):
        t = np.linspace(0.0, 7.3, n)  # crossings at k pi, never on a sample
        errors.append(abs(iae(t, np.sin(t)) - (4.0 + (1.0 - np.cos(7.3 - 2 * np.pi)))))
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(3.6 < r < 4.4 for r in ratios), ratios


@pytest.mark.parametrize("c", [2.5, -0.75])
def test_constant_error(c):
    rng = np.random.default_rng(0)
    t = np.concatenate(([0.0], np.sort(rng.uniform(0.0, 3.0, 50)), [3.0]))
    e = np.full(t.size, c)
    # The interpolant is exact, so only rounding remains.
    assert iae(t, e) == pytest.approx(abs(c) * 3.0, rel=1e-14)
    assert itae(t, e) == pytest.approx(abs(c) * 9.0 / 2.0, rel=1e-14)
    # Weight measured from t[0] by default (record starting at 1 s), or from an explicit origin.
    assert itae(t + 1.0, e) == pytest.approx(abs(c) * 4.5, rel=1e-13)
    assert itae(t + 1.0, e, t_origin=0.0) == pytest.approx(abs(c) * (16.0 - 1.0) / 2, rel=1e-13)


def test_exponential_decay_on_nonuniform_grid():
    rng = np.random.default_rng(1)
    T = 6.0
    t = np.concatenate(([0.0], np.sort(rng.uniform(0.0, T, 3000)), [T]))
    h = np.diff(t).max()
    e = np.exp(-t)  # max |e''| = 1
    assert abs(iae(t, e) - (1.0 - np.exp(-T))) <= T * h**2 / 8.0
    assert abs(itae(t, e) - (1.0 - (1.0 + T) * np.exp(-T))) <= T**2 / 2.0 * h**2 / 8.0
    assert iae(t, -e) == iae(t, e)


def test_piecewise_linear_with_zero_crossings_is_exact():
    assert iae(PL_T, PL_E) == float(exact_iae(PL_T, PL_E))
    # By hand: triangles and trapezoids .625 + .625 + .5 + .25 + .375 + 1.5 + .3125.
    assert float(exact_iae(PL_T, PL_E)) == 4.1875
    ref = float(exact_itae(PL_T, PL_E))
    assert itae(PL_T, PL_E) == pytest.approx(ref, rel=4 * np.finfo(float).eps)
    ref_shift = float(exact_itae(PL_T + 1.0, PL_E, origin=0))
    assert itae(PL_T + 1.0, PL_E, t_origin=0.0) == pytest.approx(ref_shift, rel=1e-15)


def test_windowed_integral_equals_integral_of_windowed_signal():
    # Window edges off the sample grid: compare with the exact integral of the cut interpolant.
    a, b = 0.3, 5.2
    inner = PL_T[(PL_T > a) & (PL_T < b)]
    tw = np.concatenate(([a], inner, [b]))
    ew = np.interp(tw, PL_T, PL_E)
    assert iae(PL_T, PL_E, t_start=a, t_end=b) == pytest.approx(float(exact_iae(tw, ew)), 1e-15)
    assert itae(PL_T, PL_E, t_start=a, t_end=b) == pytest.approx(
        float(exact_itae(tw, ew, origin=0)), rel=1e-15
    )


# --------------------------------------------------------------------------------------------
# ISV


def test_isv_of_cosine():
    omega, T = 3.0, 5.3  # not a whole number of periods, so the trapezoid is not spectral
    exact = T / 2.0 + np.sin(2.0 * omega * T) / (4.0 * omega)
    t = np.linspace(0.0, T, 2001)
    h = t[1] - t[0]
    u = np.cos(omega * t)
    # (u^2)'' = -2 omega^2 cos(2 omega t): trapezoid error <= T h^2 (2 omega^2) / 12.
    assert abs(isv(t, u) - exact) <= T * h**2 * omega**2 / 6.0
    # |u_hat^2 - u^2| <= |u_hat - u| |u_hat + u| <= (h^2 omega^2 / 8) * 2.
    assert abs(isv(t, u, method="linear") - exact) <= T * h**2 * omega**2 / 4.0
    # Left rectangles: error <= T h max|(u^2)'| / 2 = T h omega / 2.
    assert abs(isv(t, u, method="zoh") - exact) <= T * h * omega / 2.0


def test_isv_exact_cases():
    assert isv(PL_T, PL_E, method="linear") == pytest.approx(
        float(exact_isv_linear(PL_T, PL_E)), rel=4 * np.finfo(float).eps
    )
    # zoh: a held command u[k] on [t[k], t[k+1]) integrates to sum u[k]^2 h[k] exactly.
    held = sum(Fraction(PL_E[k]) ** 2 * (Fraction(PL_T[k + 1]) - Fraction(PL_T[k]))
               for k in range(PL_T.size - 1))
    assert isv(PL_T, PL_E, method="zoh") == float(held)
    # zoh window: starts inside [0.5, 1.0) where -3 is held, ends inside [2.25, 3.0) (-1 held).
    assert isv(PL_T, PL_E, method="zoh", t_start=0.75, t_end=2.5) == (
        9.0 * 0.25 + 1.0 * 1.0 + 1.0 * 0.25 + 1.0 * 0.25
    )
    # trapezoid window: the edges interpolate u^2 (the trapezoid's own interpolant).
    assert isv(PL_T, PL_E, t_start=0.25, t_end=0.5) == 0.25 * (5.0 + 9.0) / 2
    t = np.linspace(0.0, 2.0, 11)
    for method in ("trapezoid", "linear", "zoh"):
        assert isv(t, np.full(11, -3.0), method=method) == pytest.approx(18.0, rel=1e-14)


# --------------------------------------------------------------------------------------------
# reaching and settling times


@pytest.mark.parametrize("band", [0.5, 0.05, 1e-3])
def test_reaching_time_of_exponential(band):
    t = np.linspace(0.0, 10.0, 2001)
    h = t[1] - t[0]
    s = np.exp(-t)
    exact = math.log(1.0 / band)
    late = reaching_time(t, s, band) - exact
    # The chord of a convex function lies above it, so the interpolated entry is late, by at most
    # (h^2 max s'' / 8) / min|s'| over the segment = h^2 e^h / 8.
    assert 0.0 <= late <= h**2 * math.exp(h) / 8.0
    sampled = reaching_time(t, s, band, interpolate=False)
    assert sampled - h < exact <= sampled and sampled in t
    assert settling_time(t, -s, band) == reaching_time(t, s, band)
    # Relative criterion: 2 % of a 2.5 amplitude is a band of 0.05.
    assert settling_time(t, s, 0.02, reference=-2.5) == pytest.approx(
        reaching_time(t, s, 0.05), rel=1e-15
    )


def test_reaching_time_conventions():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    # Entering the band on a segment that also changes sign: s_hat = 1 - 1.005 tau reaches +0.01.
    assert reaching_time(t[:2], [1.0, -0.005], 0.01) == pytest.approx(0.99 / 1.005, rel=1e-15)
    assert reaching_time(t, [0.0, 0.01, -0.01, 0.0], 0.01) == 0.0  # in the band from the start
    assert reaching_time(t, [1.0, 0.0, 0.0, 1.0], 0.1) == math.inf  # leaves again at the end
    assert settling_time(t, [1.0, 1.0, 1.0, 1.0], 0.1) == math.inf
    # Leaving and re-entering: only the last entry counts.
    assert reaching_time(t, [1.0, 0.0, 1.0, 0.0], 0.5) == 2.5
    # Window: judged on [0.5, 1.5] only, and times stay on the clock of t.
    assert reaching_time(t, [1.0, 0.0, 1.0, 0.0], 0.5, t_end=1.5) == 0.5
    assert reaching_time(t + 10.0, [1.0, 0.0, 1.0, 0.0], 0.5, t_start=10.6, t_end=11.4) == 10.6


# --------------------------------------------------------------------------------------------
# max |u| and chattering


def test_max_abs():
    assert max_abs([0.5, -7.25, 3.0]) == 7.25
    assert max_abs(np.array([-0.0])) == 0.0


FS = 1000.0
T_CH = np.arange(0.0, 2.0, 1.0 / FS)


def test_total_variation_of_sinusoid():
    amplitude, f = 1.5, 7.0
    # Whole numbers of periods (14 and 21), peaks off the sample grid.
    for t in (np.linspace(0.0, 2.0, 2001), np.arange(0.0, 3.0 + 1e-12, 1.0 / 4096.0)):
        tv = chattering(t, amplitude * np.sin(2 * np.pi * f * t)).tv_per_s
        # Samples never overshoot the peaks: TV is low by at most a fraction (2 pi f h)^2 / 8.
        h = t[1] - t[0]
        exact = 4.0 * amplitude * f
        assert 0.0 <= exact - tv <= exact * (2 * np.pi * f * h) ** 2 / 8.0
    # Bang-bang at the sampling rate: |du| = 2 U per step, exactly.
    u = 3.0 * (-1.0) ** np.arange(T_CH.size)
    result = chattering(T_CH, u)
    assert isinstance(result, ChatteringIndex)
    assert result.tv_per_s == pytest.approx(6.0 * (T_CH.size - 1) / (T_CH[-1] - T_CH[0]), 1e-14)
    # All its energy is at 500 Hz; the mirror extension repeats the last sample (a phase slip),
    # which spreads ~5e-5 of it over the spectrum, mostly near 500 Hz.
    assert result.hf_share > 1.0 - 1e-3


def test_hf_share_of_tones():
    below = chattering(T_CH, np.sin(2 * np.pi * 5.0 * T_CH + 0.3)).hf_share
    # Predicted end-kink leakage (f / fc)^2 / (2 pi fc T) = 1.6e-5; assert a bound 6x above it.
    assert 0.0 <= below < 1e-4
    above = chattering(T_CH, np.sin(2 * np.pi * 200.0 * T_CH + 0.3)).hf_share
    assert 1.0 - 1e-3 < above <= 1.0
    # Powers 1/2 and 0.5^2/2: share 0.2; leakage of either tone across 50 Hz is < 1e-3.
    mixed = np.sin(2 * np.pi * 10.0 * T_CH) + 0.5 * np.sin(2 * np.pi * 200.0 * T_CH)
    assert chattering(T_CH, mixed).hf_share == pytest.approx(0.2, abs=1e-3)
    # The cutoff is a parameter: the same 200 Hz tone is "slow" for a 300 Hz cutoff.
    assert chattering(T_CH, mixed, cutoff_hz=300.0).hf_share < 1e-3
    flat = chattering(T_CH, np.full(T_CH.size, 4.0))
    assert flat == ChatteringIndex(0.0, 0.0)


def test_hf_share_counts_an_initial_transient_in_full():
    # A large decaying transient plus small chatter. The transient and the 200 Hz tone are
    # nearly orthogonal over the record, so the share is chatter power / total variance; every
    # sample must weigh the same for the transient at the record start to be counted in full.
    slow = 10.0 * np.exp(-T_CH)
    fast = 0.1 * np.sin(2 * np.pi * 200.0 * T_CH)
    expected = np.mean(fast**2) / np.var(slow + fast)
    assert chattering(T_CH, slow + fast).hf_share == pytest.approx(expected, rel=1e-2)


def test_hf_share_on_nonuniform_time():
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.8e-4, 1.2e-4, 20000))  # ~10 kHz with jitter
    above = chattering(t, np.sin(2 * np.pi * 200.0 * t)).hf_share
    below = chattering(t, np.sin(2 * np.pi * 5.0 * t)).hf_share
    assert above > 1.0 - 1e-3 and below < 1e-4


# --------------------------------------------------------------------------------------------
# summary


def _run_like_signals(n=20000, duration=20.0):
    t = np.linspace(0.0, duration, n)
    e1 = 0.5 * np.exp(-2.0 * t) * np.cos(3.0 * t)
    e2 = np.gradient(e1, t)
    u = 5.0 * np.sin(t) + 0.2 * np.sign(np.sin(2 * np.pi * 120.0 * t))
    s = e2 + 2.0 * e1
    return t, e1, e2, u, s


def test_summarize_matches_the_individual_metrics():
    t, e1, e2, u, s = _run_like_signals()
    out = summarize(t, e1, e2, u, s, reaching_band=0.01, settling_tolerance=0.02,
                    settling_reference=0.5)
    assert set(out) == SUMMARY_KEYS
    assert all(type(v) is float for v in out.values())
    tv, hf = chattering(t, u)
    assert out == {
        "iae_e1": iae(t, e1),
        "iae_e2": iae(t, e2),
        "itae_e1": itae(t, e1),
        "itae_e2": itae(t, e2),
        "isv": isv(t, u),
        "max_abs_u": max_abs(u),
        "reaching_time": reaching_time(t, s, 0.01),
        "settling_time": settling_time(t, e1, 0.02, reference=0.5),
        "chattering_tv_per_s": tv,
        "chattering_hf_share": hf,
    }
    # Square wave chatter of amplitude 0.2 on top of a 5 N sinusoid: share ~ 0.04 / (12.5 + 0.04)
    # less the square wave's own harmonics (all above 50 Hz, so none are lost).
    assert out["chattering_hf_share"] == pytest.approx(0.04 / (np.var(5 * np.sin(t)) + 0.04),
                                                       rel=2e-2)


def test_summarize_window_and_zoh():
    t, e1, e2, u, s = _run_like_signals(n=5000, duration=5.0)
    kw = {"t_start": 1.0, "t_end": 4.0, "isv_method": "zoh", "t_origin": 0.0}
    out = summarize(t, e1, e2, u, s, **kw)
    assert out["isv"] == isv(t, u, method="zoh", t_start=1.0, t_end=4.0)
    assert out["itae_e2"] == itae(t, e2, t_origin=0.0, t_start=1.0, t_end=4.0)
    assert out["iae_e1"] == iae(t, e1, t_start=1.0, t_end=4.0)
    assert out["reaching_time"] == reaching_time(t, s, 0.01, t_start=1.0, t_end=4.0)
    assert out["chattering_tv_per_s"] == chattering(t, u, t_start=1.0, t_end=4.0).tv_per_s


# --------------------------------------------------------------------------------------------
# properties


@st.composite
def sampled(draw, min_size=2, max_size=40):
    n = draw(st.integers(min_size, max_size))
    steps = draw(st.lists(st.floats(1e-3, 1.0), min_size=n - 1, max_size=n - 1))
    t0 = draw(st.floats(-10.0, 10.0))
    t = t0 + np.concatenate(([0.0], np.cumsum(steps)))
    x = np.array(draw(st.lists(st.floats(-1e3, 1e3), min_size=n, max_size=n)))
    return t, x


def _bounds(t, x, extra=0):
    """Rounding allowances for IAE, ITAE and ISV: ``1e-12 * samples * |largest possible value|``
    (each of the n terms is rounded to a few ulps of itself; the sum adds n such errors)."""
    n = t.size + extra
    span, peak = t[-1] - t[0], np.abs(x).max()
    return 1e-12 * n * span * peak, 1e-12 * n * span**2 * peak, 1e-12 * n * span * peak**2


@settings(max_examples=150, deadline=None)
@given(sampled())
def test_iae_bounds(data):
    t, e = data
    tol_iae, _, tol_isv = _bounds(t, e)
    value = iae(t, e)
    assert value >= abs(np.trapezoid(e, t)) - tol_iae  # |int e| <= int |e|
    assert value <= (t[-1] - t[0]) * np.abs(e).max() + tol_iae
    assert isv(t, e, method="linear") <= isv(t, e) + tol_isv  # trapezoid - linear >= 0


@settings(max_examples=150, deadline=None)
@given(sampled(), st.floats(-100.0, 100.0).filter(lambda c: abs(c) > 1e-3))
def test_homogeneity(data, c):
    t, e = data
    assert iae(t, c * e) == pytest.approx(abs(c) * iae(t, e), rel=1e-12, abs=1e-300)
    assert itae(t, c * e) == pytest.approx(abs(c) * itae(t, e), rel=1e-12, abs=1e-300)
    for method in ("trapezoid", "linear", "zoh"):
        assert isv(t, c * e, method=method) == pytest.approx(
            c * c * isv(t, e, method=method), rel=1e-12, abs=1e-300
        )


@settings(max_examples=150, deadline=None)
@given(sampled(), st.lists(st.floats(0.0, 1.0), min_size=1, max_size=20))
def test_sample_insertion_on_the_interpolant_changes_nothing(data, where):
    t, e = data
    extra = t[0] + np.array(where) * (t[-1] - t[0])
    t2 = np.unique(np.concatenate((t, extra)))
    e2 = np.interp(t2, t, e)
    tol_iae, tol_itae, tol_isv = _bounds(t, e, extra=len(where))
    assert iae(t2, e2) == pytest.approx(iae(t, e), abs=tol_iae)
    assert itae(t2, e2) == pytest.approx(itae(t, e), abs=tol_itae)
    assert isv(t2, e2, method="linear") == pytest.approx(isv(t, e, method="linear"), abs=tol_isv)
    duration = t[-1] - t[0]
    assert chattering(t2, e2, cutoff_hz=1e-3).tv_per_s == pytest.approx(
        chattering(t, e, cutoff_hz=1e-3).tv_per_s, abs=tol_iae / duration**2
    )


@settings(max_examples=150, deadline=None)
@given(sampled(), st.floats(0.0, 1.0))
def test_windows_add_up(data, where):
    t, e = data
    m = t[0] + where * (t[-1] - t[0])
    if not t[0] < m < t[-1]:
        return
    tol_iae, tol_itae, tol_isv = _bounds(t, e, extra=2)
    cases = [(iae, {}, tol_iae), (itae, {}, tol_itae)] + [
        (isv, {"method": method}, tol_isv) for method in ("trapezoid", "linear", "zoh")
    ]
    for func, kwargs, tol in cases:
        whole = func(t, e, **kwargs)
        parts = func(t, e, t_end=m, **kwargs) + func(t, e, t_start=m, **kwargs)
        assert parts == pytest.approx(whole, abs=tol), func.__name__


@settings(max_examples=150, deadline=None)
@given(sampled(), st.floats(0.0, 1e3))
def test_reaching_time_definition(data, band):
    t, s = data
    rt = reaching_time(t, s, band)
    if rt == math.inf:
        assert abs(s[-1]) > band
        return
    assert t[0] <= rt <= t[-1]
    assert np.all(np.abs(s[t > rt]) <= band)
    if rt > t[0]:
        # The interpolant is on the band edge at the entry instant, and outside just before it.
        # Rounding of the entry instant, times the steepest slope, bounds the miss.
        slope = np.abs(np.diff(s) / np.diff(t)).max()
        miss = 1e-13 * ((1.0 + np.abs(t).max()) * slope + np.abs(s).max())
        assert abs(np.interp(rt, t, s)) == pytest.approx(band, abs=miss)
        assert np.any(np.abs(s[t <= rt]) > band)


@settings(max_examples=100, deadline=None)
@given(sampled(min_size=8))
def test_hf_share_is_a_share(data):
    t, u = data
    fs = (t.size - 1) / (t[-1] - t[0])
    hf = chattering(t, u, cutoff_hz=0.25 * fs).hf_share
    assert 0.0 <= hf <= 1.0


# --------------------------------------------------------------------------------------------
# benchmark (not collected: run ``python tests/test_metrics.py``)


def benchmark_summarize(repeats: int = 200) -> None:
    """Print the time of one 20,000-sample summary and its ratio to one ``np.trapezoid``."""
    t, e1, e2, u, s = _run_like_signals()
    summarize(t, e1, e2, u, s)
    start = time.perf_counter()
    for _ in range(repeats):
        summarize(t, e1, e2, u, s)
    per_summary = (time.perf_counter() - start) / repeats
    start = time.perf_counter()
    for _ in range(repeats):
        np.trapezoid(np.abs(e1), t)
    per_trapz = (time.perf_counter() - start) / repeats
    print(f"summarize, 20k samples: {per_summary * 1e3:.2f} ms "
          f"({per_summary / per_trapz:.0f}x one np.trapezoid of |e1|)")


if __name__ == "__main__":
    benchmark_summarize()
