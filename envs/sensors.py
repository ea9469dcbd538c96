"""Measurement chain shared by the MuJoCo rig and the hardware adapter.

Small, backend-free pieces (numpy and math only, no simulator, no serial port):

* :class:`EncoderQuantizer` -- encoder counts <-> SI units (and, in simulation, value -> counts).
* :class:`CountsVelocityEstimator` -- velocity from successive (quantised) positions: a
  backward difference followed by a first-order low-pass filter. The hardware adapter uses the
  same class on the counts it reads, so simulated and real velocity estimates share one
  implementation.
* :class:`MeasurementNoise` -- additive Gaussian noise from a seeded ``numpy`` Generator.
* :class:`DelayLine` -- a delay of exactly ``k`` samples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ftsmc.errors import ConfigError

__all__ = ["CountsVelocityEstimator", "DelayLine", "EncoderQuantizer", "MeasurementNoise"]


def _positive_finite(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(name, f"0 < {name} < inf (a number)", value)
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(name, f"0 < {name} < inf", value)
    return float(value)


class EncoderQuantizer:
    """An incremental encoder: positions are integer multiples of one count.

    Parameters
    ----------
    counts_per_unit : float
        Counts per SI unit of the measured quantity [counts/rad or counts/m], > 0.
    name : str
        Parameter name used in error messages.

    Notes
    -----
    :meth:`counts` rounds to the nearest count, so the quantisation error lies in
    ``[-step/2, +step/2)`` and has zero mean, as for an encoder whose zero sits in the middle of
    a count. A real counter truncates at its edges instead; the difference is a constant offset
    of half a count.
    """

    def __init__(self, counts_per_unit: float, name: str = "counts_per_unit"):
        self.counts_per_unit = _positive_finite(name, counts_per_unit)
        #: One count in SI units [rad or m].
        self.step = 1.0 / self.counts_per_unit

    @classmethod
    def rotary(cls, counts_per_rev: float, name: str = "counts_per_rev") -> EncoderQuantizer:
        """Rotary encoder with ``counts_per_rev`` counts per revolution (after quadrature)."""
        return cls(_positive_finite(name, counts_per_rev) / (2.0 * math.pi), name=name)

    @classmethod
    def linear(cls, counts_per_m: float, name: str = "counts_per_m") -> EncoderQuantizer:
        """Linear encoder (or belt encoder) with ``counts_per_m`` counts per metre."""
        return cls(counts_per_m, name=name)

    def counts(self, value: float) -> int:
        """Count that the encoder shows at ``value`` [rad or m] (nearest integer)."""
        return math.floor(value * self.counts_per_unit + 0.5)

    def to_units(self, counts: int) -> float:
        """Position [rad or m] of an encoder reading ``counts``."""
        return counts * self.step

    def quantize(self, value: float) -> float:
        """``value`` [rad or m] as the encoder reports it, an integer number of steps."""
        return self.to_units(self.counts(value))

    def __repr__(self) -> str:
        return f"EncoderQuantizer(counts_per_unit={self.counts_per_unit!r})"


class CountsVelocityEstimator:
    """Velocity from sampled positions: backward difference + first-order low-pass.

    ``v_raw[k] = (p[k] - p[k-1]) / dt`` and ``v[k] = v[k-1] + a (v_raw[k] - v[k-1])`` with
    ``a = 1 - exp(-2 pi f_c dt)`` (the zero-order-hold discretisation of ``1 / (1 + s / (2 pi
    f_c))``). With ``cutoff_hz=None`` the raw backward difference is returned.

    Parameters
    ----------
    dt_s : float
        Sample period [s], > 0.
    cutoff_hz : float or None
        Low-pass cut-off frequency [Hz], > 0, or ``None`` for no filter.

    Notes
    -----
    The filter delays the estimate by about ``1 / (2 pi f_c)`` plus half a sample; the raw
    difference of a quantised position is a multiple of ``step / dt`` (e.g. 1.5 rad/s for 4096
    counts per revolution at 1 kHz), which is why a filter is needed at all.
    """

    def __init__(self, dt_s: float, cutoff_hz: float | None = None):
        self.dt_s = _positive_finite("dt_s", dt_s)
        if cutoff_hz is None:
            self.cutoff_hz = None
            self.alpha = 1.0
        else:
            self.cutoff_hz = _positive_finite("velocity_cutoff_hz", cutoff_hz)
            self.alpha = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * self.dt_s)
        self._inv_dt = 1.0 / self.dt_s
        self._position = 0.0
        self._velocity = 0.0

    def reset(self, position: float, velocity: float = 0.0) -> None:
        """Start from ``position`` [rad or m] with estimate ``velocity`` [per s]."""
        self._position = float(position)
        self._velocity = float(velocity)

    def update(self, position: float) -> float:
        """Feed the next sample ``position``; returns the velocity estimate [per s]."""
        raw = (position - self._position) * self._inv_dt
        self._position = position
        self._velocity += self.alpha * (raw - self._velocity)
        return self._velocity

    @property
    def velocity(self) -> float:
        """The latest estimate [per s]."""
        return self._velocity


class MeasurementNoise:
    """Additive zero-mean Gaussian noise, one standard deviation per channel.

    Parameters
    ----------
    std : sequence of float
        Standard deviation of each channel, in the channel's unit, each >= 0.
    rng : numpy.random.Generator or int or None
        The generator (or a seed for :func:`numpy.random.default_rng`). A seed makes the noise
        sequence reproducible bit for bit.
    names : sequence of str, optional
        Channel names for error messages.
    """

    def __init__(
        self,
        std: Sequence[float],
        rng: np.random.Generator | int | None = None,
        names: Sequence[str] | None = None,
    ):
        std = list(std)
        names = list(names) if names is not None else [f"std[{i}]" for i in range(len(std))]
        for name, s in zip(names, std, strict=True):
            if isinstance(s, bool) or not isinstance(s, (int, float)) or not (
                math.isfinite(s) and s >= 0
            ):
                raise ConfigError(name, f"0 <= {name} < inf", s)
        self.std = np.asarray(std, dtype=np.float64)
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        #: True if any channel has a positive standard deviation.
        self.active = bool(np.any(self.std > 0))

    def sample(self) -> np.ndarray:
        """One noise vector (shape ``(n,)``), drawn for every channel."""
        return self.std * self.rng.standard_normal(self.std.shape[0])

    def add(self, values: Sequence[float]) -> np.ndarray:
        """``values`` plus one noise vector."""
        return np.asarray(values, dtype=np.float64) + self.sample()


class DelayLine:
    """Delay of exactly ``steps`` samples: :meth:`push` returns the sample pushed ``steps`` ago.

    Before ``steps`` samples have been pushed it returns the value given to :meth:`reset` (the
    system is taken to have rested there).
    """

    def __init__(self, steps: int):
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise ConfigError("measurement_delay_steps", "an integer >= 0", steps)
        self.steps = steps
        self._buffer: list = [None] * (steps + 1)
        self._index = 0

    def reset(self, value) -> None:
        """Fill the line with ``value``."""
        self._buffer = [value] * (self.steps + 1)
        self._index = 0

    def push(self, value):
        """Insert ``value``; return the value inserted ``steps`` pushes earlier."""
        if self.steps == 0:
            return value
        self._buffer[self._index] = value
        self._index = (self._index + 1) % (self.steps + 1)
        return self._buffer[self._index]
