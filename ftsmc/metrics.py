"""Performance indices over sampled signals: the paper's IAE, ITAE, ISV (end of Section III),
reaching and settling times, peak control and a chattering index.

Every function takes 1-D arrays sampled at the instants ``t`` [s] (strictly increasing, possibly
non-uniform) and treats them as the piecewise-linear interpolant of the samples, unless stated
otherwise. The integrals are then computed *exactly* for that interpolant, so they are exact for
piecewise-linear signals and second-order accurate (error ``O(h^2)``) for smooth ones. In
particular ``|e|`` has a kink wherever ``e`` changes sign; each segment with a sign change is split
at the interpolant's zero so that no area is lost there.

Conventions (the same in every function):

* Bad input raises :class:`ftsmc.errors.ConfigError` naming the parameter, the constraint and the
  value: wrong shape, mismatched lengths, fewer than 2 samples, a non-finite sample,
  non-increasing time, a window outside the record.
* No function returns NaN. A reaching or settling time that does not occur before the end of the
  record is ``math.inf`` (it is later than anything measured, compares as such, and cannot be
  mistaken for a number). Times are instants on the clock of ``t``, not durations from ``t[0]``.
* ``t_start`` / ``t_end`` restrict a metric to ``[t_start, t_end]`` (``t[0] <= t_start < t_end
  <= t[-1]``); the signal is interpolated at the window edges, so windowed integrals add up:
  ``iae(t, e, t_end=m) + iae(t, e, t_start=m) == iae(t, e)`` up to rounding.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .errors import ConfigError

__all__ = [
    "ChatteringIndex",
    "chattering",
    "iae",
    "isv",
    "itae",
    "max_abs",
    "reaching_time",
    "settling_time",
    "summarize",
]

#: Default chattering cutoff [Hz]; see :func:`chattering` for why 50 Hz.
DEFAULT_CUTOFF_HZ = 50.0

_ISV_METHODS = ("trapezoid", "linear", "zoh")


class ChatteringIndex(NamedTuple):
    """Result of :func:`chattering`."""

    tv_per_s: float
    """Total variation of ``u`` per second, ``sum |u[k+1] - u[k]| / duration`` [unit of u / s]."""
    hf_share: float
    """Share of the (mean-removed) power of ``u`` above the cutoff frequency, in ``[0, 1]``."""


# --------------------------------------------------------------------------------------------
# validation


def _scalar(name: str, value: object, constraint: str, ok) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigError(name, constraint, value) from None
    if not (math.isfinite(x) and ok(x)):
        raise ConfigError(name, constraint, value)
    return x


def _array(name: str, x: object) -> np.ndarray:
    try:
        a = np.asarray(x)
        if np.iscomplexobj(a):
            raise TypeError
        a = a.astype(float, copy=False)
    except (TypeError, ValueError):
        raise ConfigError(name, "a real-valued 1-D array", type(x).__name__) from None
    if a.ndim != 1:
        raise ConfigError(name, f"{name}.ndim == 1", a.shape)
    finite = np.isfinite(a)
    if not finite.all():
        k = int(np.argmin(finite))
        raise ConfigError(name, f"every sample finite (first bad index {k})", float(a[k]))
    return a


def _time(t: object) -> np.ndarray:
    t = _array("t", t)
    if t.size < 2:
        raise ConfigError("t", "len(t) >= 2", t.size)
    bad = np.flatnonzero(np.diff(t) <= 0.0)
    if bad.size:
        k = int(bad[0])
        raise ConfigError(
            "t", f"t[k+1] > t[k] for all k (fails at k={k})", (float(t[k]), float(t[k + 1]))
        )
    return t


def _signal(name: str, x: object, t: np.ndarray) -> np.ndarray:
    a = _array(name, x)
    if a.size != t.size:
        raise ConfigError(name, f"len({name}) == len(t) = {t.size}", a.size)
    return a


def _bounds(t: np.ndarray, t_start, t_end) -> tuple[float, float]:
    t0, t1 = float(t[0]), float(t[-1])
    a = t0 if t_start is None else _scalar(
        "t_start", t_start, f"t[0] = {t0} <= t_start < t[-1] = {t1}", lambda v: t0 <= v < t1
    )
    b = t1 if t_end is None else _scalar(
        "t_end", t_end, f"t_start = {a} < t_end <= t[-1] = {t1}", lambda v: a < v <= t1
    )
    return a, b


def _window(t: np.ndarray, signals: tuple[np.ndarray, ...], t_start, t_end, hold=False):
    """Restrict ``t`` and ``signals`` to ``[t_start, t_end]``, adding interpolated edge samples.

    With ``hold`` the edge values are the previous sample (zero-order hold) instead of the
    linear interpolant.
    """
    if t_start is None and t_end is None:
        return t, signals
    a, b = _bounds(t, t_start, t_end)
    i0 = int(np.searchsorted(t, a, side="right"))  # first sample strictly inside
    i1 = int(np.searchsorted(t, b, side="left"))  # first sample at or after the end
    tw = np.concatenate(([a], t[i0:i1], [b]))
    out = []
    for x in signals:
        if hold:
            xa, xb = x[i0 - 1], x[int(np.searchsorted(t, b, side="right")) - 1]
        else:
            xa, xb = np.interp(a, t, x), np.interp(b, t, x)
        out.append(np.concatenate(([xa], x[i0:i1], [xb])))
    return tw, tuple(out)


def _origin(t_origin, t_first: float, window_start: float) -> float:
    if t_origin is None:
        return t_first
    return _scalar(
        "t_origin", t_origin, f"t_origin <= window start {window_start}",
        lambda v: v <= window_start,
    )


# --------------------------------------------------------------------------------------------
# integrals (I)-(III)


def _abs_segments(e: np.ndarray):
    """Per-segment ``|a|``, ``|b|`` and the mask and zero fraction of segments that change sign."""
    a, b = e[:-1], e[1:]
    aa, ab = np.abs(a), np.abs(b)
    cross = np.sign(a) * np.sign(b) < 0
    # Where the sign changes, aa + ab > 0; elsewhere the fraction is unused.
    frac = np.divide(aa, aa + ab, out=np.zeros_like(aa), where=cross)
    return aa, ab, cross, frac


def _iae(t: np.ndarray, e: np.ndarray) -> float:
    h = np.diff(t)
    aa, ab, cross, frac = _abs_segments(e)
    # Two triangles of heights |a|, |b| on bases frac*h and (1-frac)*h.
    split = frac * aa + (1.0 - frac) * ab
    return float(0.5 * np.sum(h * np.where(cross, split, aa + ab)))


def _itae(t: np.ndarray, e: np.ndarray, origin: float) -> float:
    h = np.diff(t)
    w = t - origin
    w0, w1 = w[:-1], w[1:]
    aa, ab, cross, frac = _abs_segments(e)
    # int over a segment of tau * (linear from p to q) = h (w0 (2p + q) + w1 (p + 2q)) / 6.
    whole = h * (w0 * (2.0 * aa + ab) + w1 * (aa + 2.0 * ab))
    h1 = frac * h
    wc = w0 + h1
    split = h1 * aa * (2.0 * w0 + wc) + (h - h1) * ab * (wc + 2.0 * w1)
    return float(np.sum(np.where(cross, split, whole)) / 6.0)


def _isv(t: np.ndarray, u: np.ndarray, method: str, t_start, t_end) -> float:
    if method == "trapezoid":
        # The trapezoid integrates the linear interpolant of u^2, so window edges interpolate
        # u^2 too; then windowed values add up exactly like the other methods.
        t, (u2,) = _window(t, (u * u,), t_start, t_end)
        return float(0.5 * np.sum(np.diff(t) * (u2[:-1] + u2[1:])))
    t, (u,) = _window(t, (u,), t_start, t_end, hold=method == "zoh")
    h = np.diff(t)
    a, b = u[:-1], u[1:]
    if method == "linear":
        return float(np.sum(h * (a * a + a * b + b * b)) / 3.0)
    return float(np.sum(h * a * a))  # zoh


def iae(t, e, *, t_start: float | None = None, t_end: float | None = None) -> float:
    """Integral of the absolute error, index (I): ``J^1 = int |e(tau)| dtau``.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample instants [s], strictly increasing, ``n >= 2``.
    e : array_like, shape (n,)
        Error samples [unit of e].
    t_start, t_end : float, optional
        Integration window [s]; default the whole record.

    Returns
    -------
    float
        IAE [unit of e * s]: the exact integral of ``|e_hat|`` where ``e_hat`` is the linear
        interpolant of the samples (the trapezoidal rule, with segments that change sign split at
        their zero). For a smooth ``e`` the error is at most ``T h^2 max|e''| / 8``.
    """
    t = _time(t)
    e = _signal("e", e, t)
    t, (e,) = _window(t, (e,), t_start, t_end)
    return _iae(t, e)


def itae(
    t,
    e,
    *,
    t_origin: float | None = None,
    t_start: float | None = None,
    t_end: float | None = None,
) -> float:
    """Integral of time-multiplied absolute error, index (II): ``J^2 = int tau |e(tau)| dtau``.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample instants [s], strictly increasing, ``n >= 2``.
    e : array_like, shape (n,)
        Error samples [unit of e].
    t_origin : float, optional
        Instant [s] from which the weight ``tau`` is measured; the weight is ``t - t_origin``.
        Default ``t[0]`` (of the full record, not of the window), which is the paper's ``tau``
        when the record starts at 0. Must be ``<= `` the window start so weights are ``>= 0``.
    t_start, t_end : float, optional
        Integration window [s]; default the whole record.

    Returns
    -------
    float
        ITAE [unit of e * s^2]: the exact integral of ``(tau - t_origin) |e_hat(tau)|`` for the
        linear interpolant ``e_hat`` (per segment a quadratic, integrated in closed form, split
        at sign changes). For a smooth ``e`` the error is at most ``(T^2 / 2) h^2 max|e''| / 8``
        (with ``t_origin = t[0]``).
    """
    t = _time(t)
    e = _signal("e", e, t)
    t_full0 = float(t[0])
    t, (e,) = _window(t, (e,), t_start, t_end)
    return _itae(t, e, _origin(t_origin, t_full0, t[0]))


def isv(
    t,
    u,
    *,
    method: str = "trapezoid",
    t_start: float | None = None,
    t_end: float | None = None,
) -> float:
    """Integral of the squared control, index (III): ``J^3 = int u(tau)^2 dtau``.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample instants [s], strictly increasing, ``n >= 2``.
    u : array_like, shape (n,)
        Control samples [N for the cart-pole].
    method : {"trapezoid", "linear", "zoh"}
        How ``u`` is taken between samples:

        * ``"trapezoid"`` (default): the trapezoidal rule on ``u^2`` (what ``numpy.trapezoid``
          gives; window edges interpolate ``u^2`` linearly); error
          ``<= T h^2 max|(u^2)''| / 12`` for smooth ``u``.
        * ``"linear"``: exact integral of the square of the linear interpolant of ``u``
          (``h (a^2 + a b + b^2) / 3`` per segment), exact for piecewise-linear ``u`` and
          unchanged by inserting samples on it. It is ``<=`` the trapezoid value by
          ``sum h (a - b)^2 / 6``, which matters for a chattering ``u``.
        * ``"zoh"``: ``sum u[k]^2 (t[k+1] - t[k])``, exact for a command held constant between
          samples (what a sampled-data controller actually applies).
    t_start, t_end : float, optional
        Integration window [s]; default the whole record.

    Returns
    -------
    float
        ISV [unit of u^2 * s].
    """
    if method not in _ISV_METHODS:
        raise ConfigError("method", f"method in {_ISV_METHODS}", method)
    t = _time(t)
    u = _signal("u", u, t)
    return _isv(t, u, method, t_start, t_end)


# --------------------------------------------------------------------------------------------
# times


def _last_exit(t: np.ndarray, x: np.ndarray, band: float, interpolate: bool) -> float:
    """First instant after which ``|x_hat| <= band`` until the end of the record."""
    outside = np.flatnonzero(np.abs(x) > band)
    if outside.size == 0:
        return float(t[0])
    k = int(outside[-1])
    if k == t.size - 1:
        return math.inf
    if not interpolate:
        return float(t[k + 1])
    # |x_hat| falls from |a| > band to |b| <= band over the segment and reaches band once, at
    # x_hat = sign(a) band, whether or not x changes sign there (|x_hat| is convex on it).
    a, b = float(x[k]), float(x[k + 1])
    frac = (a - math.copysign(band, a)) / (a - b)
    return float(t[k] + frac * (t[k + 1] - t[k]))


def reaching_time(
    t,
    s,
    band: float,
    *,
    interpolate: bool = True,
    t_start: float | None = None,
    t_end: float | None = None,
) -> float:
    """Reaching time of the sliding variable: the first instant after which ``|s| <= band``
    holds until the end of the record (or window).

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample instants [s], strictly increasing, ``n >= 2``.
    s : array_like, shape (n,)
        Sliding variable samples [unit of s].
    band : float
        Half-width of the boundary band [unit of s], ``0 <= band < inf``.
    interpolate : bool
        If true (default), the instant where the linear interpolant last enters the band;
        otherwise the first sample of the final in-band run.
    t_start, t_end : float, optional
        Window [s]; default the whole record.

    Returns
    -------
    float
        The instant [s] on the clock of ``t``: ``t[0]`` (or ``t_start``) if ``|s|`` is in the band
        from the start, ``math.inf`` if the last sample is outside the band (never reached
        within the record). For a smooth ``s`` the interpolated instant is late by at most
        ``h^2 max|s''| / (8 min|s'|)`` over the entering segment.
    """
    t = _time(t)
    s = _signal("s", s, t)
    band = _scalar("band", band, "0 <= band < inf", lambda v: v >= 0.0)
    t, (s,) = _window(t, (s,), t_start, t_end)
    return _last_exit(t, s, band, interpolate)


def settling_time(
    t,
    e,
    tolerance: float,
    *,
    reference: float | None = None,
    interpolate: bool = True,
    t_start: float | None = None,
    t_end: float | None = None,
) -> float:
    """Settling time: the first instant after which ``|e|`` stays within the tolerance band
    until the end of the record (or window).

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample instants [s], strictly increasing, ``n >= 2``.
    e : array_like, shape (n,)
        Error samples [unit of e].
    tolerance : float
        ``0 < tolerance < inf``. Absolute band half-width [unit of e] when ``reference`` is
        None; otherwise a fraction of ``|reference|`` (e.g. ``0.02`` for the 2 % criterion).
    reference : float, optional
        Reference amplitude [unit of e], nonzero (e.g. ``0.5`` rad for ``x_d = 0.5 sin t``).
        The band is then ``tolerance * |reference|``.
    interpolate : bool
        As in :func:`reaching_time`.
    t_start, t_end : float, optional
        Window [s]; default the whole record.

    Returns
    -------
    float
        The instant [s] on the clock of ``t``; ``t[0]`` if already settled, ``math.inf`` if not
        settled at the end of the record.
    """
    t = _time(t)
    e = _signal("e", e, t)
    band = _scalar("tolerance", tolerance, "0 < tolerance < inf", lambda v: v > 0.0)
    if reference is not None:
        ref = _scalar("reference", reference, "reference != 0 and finite", lambda v: v != 0.0)
        band *= abs(ref)
    t, (e,) = _window(t, (e,), t_start, t_end)
    return _last_exit(t, e, band, interpolate)


# --------------------------------------------------------------------------------------------
# control effort and chattering


def max_abs(u) -> float:
    """Peak magnitude ``max_k |u[k]|`` [unit of u] of a non-empty 1-D finite array.

    The linear interpolant peaks at a sample, so no time axis is needed.
    """
    u = _array("u", u)
    if u.size == 0:
        raise ConfigError("u", "len(u) >= 1", 0)
    return float(np.max(np.abs(u)))


def _hf_share(t: np.ndarray, u: np.ndarray, cutoff_hz: float) -> float:
    n = t.size
    duration = float(t[-1] - t[0])
    fs = (n - 1) / duration
    if not cutoff_hz < 0.5 * fs:
        raise ConfigError(
            "cutoff_hz", f"0 < cutoff_hz < Nyquist frequency {0.5 * fs:g} Hz of u's sampling",
            cutoff_hz,
        )
    h = np.diff(t)
    if np.ptp(h) > 1e-9 * h.mean():
        # Non-uniform: resample the linear interpolant on n uniform instants (same mean rate).
        u = np.interp(np.linspace(t[0], t[-1], n), t, u)
    x = u - u.mean()
    # Plain FFT of the even (mirror) extension [x, reversed x], i.e. a DCT-II. The extension is
    # continuous at the record ends (a plain FFT would see the jump x[-1] -> x[0] as broadband
    # power), the partition of energy between bins is exact (Parseval), and every sample weighs
    # the same, so a large initial transient is counted in full (a Hann-windowed Welch estimate
    # down-weights the record ends and overstated the share by 2x on such signals). Bin k of
    # the 2n-point spectrum is at k fs / (2n) Hz.
    spectrum = np.fft.rfft(np.concatenate((x, x[::-1])))
    power = spectrum.real**2 + spectrum.imag**2
    freqs = np.fft.rfftfreq(2 * n, d=1.0 / fs)
    total = float(power.sum())
    if total == 0.0:
        return 0.0  # u is constant: no fluctuating power, no chattering.
    return float(power[freqs > cutoff_hz].sum() / total)


def chattering(
    t,
    u,
    cutoff_hz: float = DEFAULT_CUTOFF_HZ,
    *,
    t_start: float | None = None,
    t_end: float | None = None,
) -> ChatteringIndex:
    """Chattering index of a control signal: total variation rate and high-frequency share.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample instants [s], strictly increasing, ``n >= 2``.
    u : array_like, shape (n,)
        Control samples [N for the cart-pole].
    cutoff_hz : float
        Frequency [Hz] above which power counts as chattering, ``0 < cutoff_hz < fs / 2`` where
        ``fs = (n - 1) / (t[-1] - t[0])`` is the mean sampling rate (so logs need ``fs > 100`` Hz
        for the default). The default 50 Hz (314 rad/s) is well above the closed-loop bandwidth
        of the paper's plants: the references are ``x_d = 0.5 sin t`` (pendulum, 0.16 Hz) and
        ``x_1d = 2 sin 5t`` (Van der Pol, 0.8 Hz; its cubic damping adds harmonics at 15 and
        25 rad/s, under 4 Hz), the disturbances are at most ``pi`` rad/s, and the surface and
        reaching gains (``c1, c2, gamma, kappa`` of order 0.3-15) give error dynamics of a
        few rad/s. A tracking control therefore has essentially no energy above 50 Hz; what is
        there comes from switching of the discontinuous term or noise amplification (and, on
        hardware, is what excites unmodelled belt and motor dynamics).
    t_start, t_end : float, optional
        Window [s]; default the whole record.

    Returns
    -------
    ChatteringIndex
        ``tv_per_s`` [unit of u / s]: ``sum |u[k+1] - u[k]| / (t[-1] - t[0])``; a sinusoid of
        amplitude A and frequency f gives ``4 A f`` (the sampled value is low by at most a
        fraction ``(2 pi f h)^2 / 8``). ``hf_share`` [-]: share in ``[0, 1]`` of the energy of
        ``u - mean(u)`` above ``cutoff_hz``, from a plain FFT of its even extension (a DCT-II)
        on a uniform grid of ``n`` points (``u`` is resampled linearly if ``t`` is
        non-uniform); ``0.0`` when ``u`` is constant. The even extension has kinks at the record
        ends, so a pure tone of frequency ``f`` below the cutoff still leaks a share of order
        ``(f / cutoff_hz)^2 / (2 pi cutoff_hz T)`` past it (about 1e-5 for 5 Hz over 2 s).
    """
    t = _time(t)
    u = _signal("u", u, t)
    cutoff = _scalar("cutoff_hz", cutoff_hz, "0 < cutoff_hz < inf", lambda v: v > 0.0)
    t, (u,) = _window(t, (u,), t_start, t_end)
    return _chattering(t, u, cutoff)


def _chattering(t: np.ndarray, u: np.ndarray, cutoff: float) -> ChatteringIndex:
    tv = float(np.sum(np.abs(np.diff(u))) / (t[-1] - t[0]))
    return ChatteringIndex(tv, _hf_share(t, u, cutoff))


# --------------------------------------------------------------------------------------------
# summary


def summarize(
    t,
    e1,
    e2,
    u,
    s,
    *,
    reaching_band: float = 1e-2,
    settling_tolerance: float = 1e-2,
    settling_reference: float | None = None,
    cutoff_hz: float = DEFAULT_CUTOFF_HZ,
    isv_method: str = "trapezoid",
    t_origin: float | None = None,
    t_start: float | None = None,
    t_end: float | None = None,
) -> dict[str, float]:
    """All indices of one run, as used by the runner and the reproduction of Tables 1-2.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample instants [s], strictly increasing, ``n >= 2``.
    e1, e2 : array_like, shape (n,)
        Tracking errors ``e1 = x1 - x1d`` and ``e2 = x2 - x2d`` (units of x1, x2; [rad] and
        [rad/s] for the pendulum, whose units are quoted below).
    u : array_like, shape (n,)
        Control [N].
    s : array_like, shape (n,)
        Sliding variable, Eq. (4) [unit of s].
    reaching_band : float
        Band for :func:`reaching_time` of ``s`` [unit of s].
    settling_tolerance, settling_reference : float
        Tolerance for :func:`settling_time` of ``e1``: absolute [rad] if no reference is given,
        else relative to ``|settling_reference|``.
    cutoff_hz : float
        Chattering cutoff [Hz], see :func:`chattering`.
    isv_method : str
        See :func:`isv`.
    t_origin : float, optional
        ITAE weight origin [s], see :func:`itae`.
    t_start, t_end : float, optional
        Window [s] applied to every index; default the whole record.

    Returns
    -------
    dict[str, float]
        ``iae_e1`` [rad s], ``iae_e2`` [rad], ``itae_e1`` [rad s^2], ``itae_e2`` [rad s]
        (indices I, II), ``isv`` [N^2 s] (III), ``max_abs_u`` [N], ``reaching_time`` [s] (of
        ``s``), ``settling_time`` [s] (of ``e1``), both instants on the clock of ``t`` and
        ``math.inf`` if not reached, ``chattering_tv_per_s`` [N/s], ``chattering_hf_share`` [-].
    """
    if isv_method not in _ISV_METHODS:
        raise ConfigError("isv_method", f"isv_method in {_ISV_METHODS}", isv_method)
    t = _time(t)
    e1, e2, u, s = (_signal(name, x, t) for name, x in (("e1", e1), ("e2", e2), ("u", u),
                                                         ("s", s)))
    band, tol, cutoff = _summary_bands(reaching_band, settling_tolerance, settling_reference,
                                       cutoff_hz)
    return _indices(t, e1, e2, u, s, band=band, tol=tol, cutoff=cutoff, isv_method=isv_method,
                    t_origin=t_origin, t_start=t_start, t_end=t_end)


def _summary_bands(reaching_band, settling_tolerance, settling_reference, cutoff_hz
                   ) -> tuple[float, float, float]:
    """The checked thresholds of :func:`summarize`: reaching band [unit of s], absolute settling
    band [unit of e1] and chattering cutoff [Hz]."""
    band = _scalar("reaching_band", reaching_band, "0 <= reaching_band < inf", lambda v: v >= 0)
    tol = _scalar(
        "settling_tolerance", settling_tolerance, "0 < settling_tolerance < inf", lambda v: v > 0
    )
    if settling_reference is not None:
        tol *= abs(
            _scalar("settling_reference", settling_reference, "settling_reference != 0 and finite",
                    lambda v: v != 0.0)
        )
    cutoff = _scalar("cutoff_hz", cutoff_hz, "0 < cutoff_hz < inf", lambda v: v > 0.0)
    return band, tol, cutoff


def _indices(t: np.ndarray, e1: np.ndarray, e2: np.ndarray, u: np.ndarray, s: np.ndarray, *,
             band: float, tol: float, cutoff: float, isv_method: str, t_origin, t_start, t_end
             ) -> dict[str, float]:
    """The indices of :func:`summarize` from checked signals and thresholds."""
    t_full0 = float(t[0])
    # The ISV windows itself: its trapezoid rule interpolates u^2, not u, at the window edges.
    isv_value = _isv(t, u, isv_method, t_start, t_end)
    t, (e1, e2, u, s) = _window(t, (e1, e2, u, s), t_start, t_end)
    # The ITAE weight starts at the full record's t[0], not the window's (see itae).
    origin = _origin(t_origin, t_full0, t[0])

    tv, hf = _chattering(t, u, cutoff)
    return {
        "iae_e1": _iae(t, e1),
        "iae_e2": _iae(t, e2),
        "itae_e1": _itae(t, e1, origin),
        "itae_e2": _itae(t, e2, origin),
        "isv": isv_value,
        "max_abs_u": float(np.max(np.abs(u))),
        "reaching_time": _last_exit(t, s, band, True),
        "settling_time": _last_exit(t, e1, tol, True),
        "chattering_tv_per_s": tv,
        "chattering_hf_share": hf,
    }
