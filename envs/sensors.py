"""Measurement chain shared by the MuJoCo rig and the hardware adapter.

Small, backend-free pieces (numpy and math only, no simulator, no serial port):

* :class:`EncoderQuantizer` -- encoder counts <-> SI units (and, in simulation, value -> counts).
* :class:`CountsVelocityEstimator` -- velocity from successive (quantised) positions: a
  backward difference followed by a first-order low-pass filter (``lowpass``), or a
  critically damped alpha-beta observer (``observer``), both one step of
  :func:`alpha_beta_step` on floats or arrays. The hardware adapter uses the same class on the
  counts it reads and :class:`MeasurementChain` the same step over ``N`` rigs, so simulated,
  batched and real velocity estimates share one implementation.
* :class:`MeasurementNoise` -- additive Gaussian noise from a seeded ``numpy`` Generator.
* :class:`DelayLine` -- a delay of exactly ``k`` samples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ftsmc.errors import ConfigError

from .plant_params import VELOCITY_ESTIMATOR

__all__ = ["NOISE_BLOCK", "VELOCITY_ESTIMATORS", "CountsVelocityEstimator", "DelayLine",
           "EncoderQuantizer", "MeasurementChain", "MeasurementNoise", "alpha_beta_step",
           "velocity_gains"]

#: Velocity estimators from counts: ``lowpass`` (backward difference + first-order low-pass,
#: the default) and ``observer`` (critically damped alpha-beta observer, :func:`velocity_gains`).
VELOCITY_ESTIMATORS: tuple[str, ...] = VELOCITY_ESTIMATOR.options  # declared once, there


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


def velocity_gains(dt_s: float, cutoff_hz: float | None,
                   estimator: str = "lowpass") -> tuple[float, float]:
    """Gains ``(g_p, g_v)`` of :func:`alpha_beta_step` for one estimator.

    * ``lowpass``: ``g_p = 1`` (the position estimate is the measured one) and ``g_v = 1 -
      exp(-2 pi f_c dt)``: the backward difference through the zero-order-hold discretisation of
      ``1 / (1 + s / (2 pi f_c))``.
    * ``observer``: the alpha-beta observer of the constant-velocity model (the steady-state
      Kalman filter of a white-acceleration model has this form) with both poles of its error
      dynamics ``z^2 - (2 - g_p - g_v) z + (1 - g_p)`` at ``r = exp(-2 pi f_c dt)``: ``g_p = 1
      - r^2``, ``g_v = (1 - r)^2``. Continuous-time it is the high-gain observer ``p' = v + 2w
      (y - p)``, ``v' = w^2 (y - p)`` with ``w = 2 pi f_c``: the velocity estimate is
      ``w^2 / (s + w)^2`` of the true velocity, so quantisation noise above ``f_c`` is
      attenuated by 40 dB per decade, where the low-pass of a difference passes it at the
      constant gain ``2 pi f_c``.

    ``cutoff_hz=None`` gives ``(1, 1)`` for both: the raw backward difference.
    """
    dt_s = _positive_finite("dt_s", dt_s)
    if estimator not in VELOCITY_ESTIMATORS:
        raise ConfigError("velocity_estimator", "one of " + ", ".join(VELOCITY_ESTIMATORS),
                          estimator)
    if cutoff_hz is None:
        return 1.0, 1.0
    pole = math.exp(-2.0 * math.pi * _positive_finite("velocity_cutoff_hz", cutoff_hz) * dt_s)
    if estimator == "lowpass":
        return 1.0, 1.0 - pole
    return 1.0 - pole * pole, (1.0 - pole) ** 2


def alpha_beta_step(measured, position, velocity, gain_position, gain_velocity, dt_s, inv_dt):
    """One step of the velocity estimators (floats, or ``(N,)`` arrays rig by rig).

    ``measured`` is this sample's position, ``(position, velocity)`` the estimate after the
    previous one. With the residual ``r = (measured - position) / dt - velocity`` (the
    innovation over ``dt``), ``velocity + g_v r`` and ``g_p measured + (1 - g_p) (position +
    dt velocity)`` are the new estimate. For ``g_p = 1`` that is the low-pass of the backward
    difference, ``v + a ((y_k - y_{k-1}) / dt - v)``, and the position is the measured one
    exactly (so the low-pass keeps the numbers it always had, bit for bit). Returns
    ``(position, velocity)``.
    """
    new_velocity = velocity + gain_velocity * ((measured - position) * inv_dt - velocity)
    if gain_position is None:  # every rig a low-pass: no prediction to blend
        return measured, new_velocity
    predicted = position + dt_s * velocity
    return predicted + gain_position * (measured - predicted), new_velocity


class CountsVelocityEstimator:
    """Velocity from sampled positions: a backward difference + first-order low-pass, or a
    critically damped alpha-beta observer (:func:`velocity_gains`, :func:`alpha_beta_step`).

    Low-pass: ``v_raw[k] = (p[k] - p[k-1]) / dt`` and ``v[k] = v[k-1] + a (v_raw[k] - v[k-1])``
    with ``a = 1 - exp(-2 pi f_c dt)`` (the zero-order-hold discretisation of ``1 / (1 + s / (2
    pi f_c))``). With ``cutoff_hz=None`` the raw backward difference is returned.

    Parameters
    ----------
    dt_s : float
        Sample period [s], > 0.
    cutoff_hz : float or None
        Low-pass cut-off frequency, or the observer's double pole [Hz], > 0, or ``None`` for
        the raw difference.
    estimator : {"lowpass", "observer"}
        Which of the two (:data:`VELOCITY_ESTIMATORS`).

    Notes
    -----
    The low-pass delays the estimate by about ``1 / (2 pi f_c)`` plus half a sample, the
    observer by ``2 / (2 pi f_c)`` (a ramp's lag); the raw difference of a quantised position is
    a multiple of ``step / dt`` (e.g. 1.5 rad/s for 4096 counts per revolution at 1 kHz), which
    is why a filter is needed at all.
    """

    def __init__(self, dt_s: float, cutoff_hz: float | None = None,
                 estimator: str = "lowpass"):
        self.dt_s = _positive_finite("dt_s", dt_s)
        self.estimator = estimator
        self.gain_position, self.alpha = velocity_gains(self.dt_s, cutoff_hz, estimator)
        self.cutoff_hz = None if cutoff_hz is None else float(cutoff_hz)
        self._blend = None if self.gain_position == 1.0 else self.gain_position
        self._inv_dt = 1.0 / self.dt_s
        self._position = 0.0
        self._velocity = 0.0

    def reset(self, position: float, velocity: float = 0.0) -> None:
        """Start from ``position`` [rad or m] with estimate ``velocity`` [per s]."""
        self._position = float(position)
        self._velocity = float(velocity)

    def update(self, position: float) -> float:
        """Feed the next sample ``position``; returns the velocity estimate [per s]."""
        self._position, self._velocity = alpha_beta_step(
            position, self._position, self._velocity, self._blend, self.alpha, self.dt_s,
            self._inv_dt)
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

    @property
    def index(self) -> int:
        """Where the next :meth:`push` writes."""
        return self._index

    def load(self, buffer: list, index: int) -> None:
        """The line's state: its ``steps + 1`` slots as stored and the next write's slot (a
        native loop's periods written back)."""
        if len(buffer) != self.steps + 1:
            raise ValueError(f"a delay line of {self.steps} steps has {self.steps + 1} slots, "
                             f"got {len(buffer)}")
        self._buffer, self._index = list(buffer), int(index)

    def slots(self) -> list:
        """The line's slots as stored (not oldest first: :meth:`samples` is)."""
        return list(self._buffer)

    def samples(self) -> list:
        """The last ``steps + 1`` values pushed (or given to :meth:`reset`), oldest first (the
        next :meth:`push` overwrites the first and returns the second)."""
        i = self._index
        return self._buffer[i:] + self._buffer[:i]


#: Noise samples drawn per refill of a rig's block (the same stream as one draw per step).
NOISE_BLOCK = 1024


class MeasurementChain:
    """True state -> what ``N`` rigs' sensors report, in this order: position noise, encoder
    quantisation, velocity (the engine's or from the measured positions), velocity noise,
    delay.

    One implementation for one rig and for ``N``: the values are four floats for ``N = 1`` (the
    single env's hot path, where numpy's per-call cost would dominate) and four arrays of shape
    ``(N,)`` otherwise, through the same arithmetic -- :class:`EncoderQuantizer`'s,
    :class:`CountsVelocityEstimator`'s, :class:`MeasurementNoise`'s, :class:`DelayLine` -- so a
    single env and rig ``i`` of a batch report the same numbers bit for bit. Each rig has its own
    noise generator (``default_rng(seed)``), drawn in blocks of :data:`NOISE_BLOCK` steps (the
    same stream as one draw per step).

    Parameters
    ----------
    dt_s : float
        Sample (control) period [s].
    options : sequence of ftsmc.envs.rig_options.SensorOptions
        One per rig (validated there).
    """

    def __init__(self, dt_s: float, options: Sequence):
        options = list(options)
        self.n = n = len(options)
        self._scalar = n == 1
        self._dt = _positive_finite("dt_s", dt_s)
        self._inv_dt = 1.0 / self._dt
        self._est = None  # the velocity estimates [theta, x, theta', x'] where there are any
        self._configure(options)
        self._rngs = [np.random.default_rng(o.seed) for o in options]
        self._block = np.zeros((n, NOISE_BLOCK, 4))
        self._index = NOISE_BLOCK
        self._columns = np.arange(n)

    def _configure(self, options: list) -> None:
        """The chain's fixed parts (encoders, estimators, noise levels, delays) of ``options``,
        one per rig; the state (generators, estimates, delay history) is the caller's."""
        dt_s = self._dt
        self._pole = _Quantisation([
            EncoderQuantizer.rotary(o.pole_counts_per_rev, "pole_counts_per_rev")
            if o.pole_counts_per_rev is not None else None for o in options], self._scalar)
        self._cart = _Quantisation([
            EncoderQuantizer.linear(o.cart_counts_per_m, "cart_counts_per_m")
            if o.cart_counts_per_m is not None else None for o in options], self._scalar)
        vel = [CountsVelocityEstimator(dt_s, o.velocity_cutoff_hz, o.velocity_estimator)
               if o.velocity_from_counts else None for o in options]
        self._vel = _Mask([e is not None for e in vel])
        self._alpha = _values([e.alpha if e else 1.0 for e in vel], self._scalar)
        # Rigs whose position estimate is the observer's (g_p < 1); the others keep the
        # measured position exactly, so a low-pass rig reads the same in any batch.
        self._observer = _Mask([e is not None and e.gain_position < 1.0 for e in vel])
        self._gain_position = _values([e.gain_position if e else 1.0 for e in vel],
                                      self._scalar) if self._observer.any else None
        self._noise_std = np.array([o.noise_std for o in options], dtype=np.float64)
        self._noisy = _Mask((self._noise_std > 0).any(axis=1).tolist())
        delays = [o.measurement_delay_steps for o in options]
        self._delay = np.array(delays, dtype=np.int64)
        #: The compiled sample (:meth:`_compile`, at the first :meth:`measure` after this).
        self._compiled = _PENDING
        self.kernel_status = "not built yet"
        # Equal delays (always so for one rig): one DelayLine of whole samples.
        self._line = DelayLine(delays[0]) if len(set(delays)) == 1 else None
        #: True when every rig's observation is the true state.
        self.plain = all(o.plain for o in options)

    def reset(self, theta, theta_dot, x, x_dot) -> tuple:
        """Measurement of the initial state (four floats or ``(N,)`` arrays); the estimators
        and the delay line start there (the noise stream goes on)."""
        nz = self._draw()
        theta, x = self._positions(theta, x, nz)
        if self._vel.any:
            self._est = [theta, x, theta_dot, x_dot]
        sample = self._velocity_noise(theta, theta_dot, x, x_dot, nz)
        if self._line is not None:
            self._line.reset(sample)
        else:
            self._history = np.repeat(np.stack(sample)[None], int(self._delay.max()) + 1, axis=0)
            self._pushes = 0
        return sample

    def measure(self, theta, theta_dot, x, x_dot) -> tuple:
        """Measurement of the state after one more control period."""
        sample = self._sample_now((theta, theta_dot, x, x_dot), None)
        if self._line is not None:
            return self._line.push(sample)
        return tuple(self._pushed(sample).T)

    def measure_rows(self, state: np.ndarray) -> np.ndarray:
        """:meth:`measure` of ``N > 1`` rigs' true state given as one ``(4, N)`` array, the
        measurement returned as one ``(4, N)`` array: the batch's form, which spares a tuple of
        rows each way (and the kernel's copies of its arguments row by row)."""
        sample = self._sample_now(None, state)
        if self._line is not None:
            value = self._line.push(sample)  # a tuple where it was pushed by reset()
            return value if isinstance(value, np.ndarray) else np.stack(value)
        return self._pushed(sample).T

    def _sample_now(self, args: tuple | None, rows: np.ndarray | None):
        """This period's sample before the delay, of the state as four ``args`` or as the
        ``(4, N)`` ``rows``; the estimates go on from it."""
        nz = self._draw()
        compiled = self._compiled
        if compiled is _PENDING:
            compiled = self._compile()
        if compiled is None:
            sample, est = self._sample(*(args if rows is None else rows), nz, self._est)
        elif rows is None:
            sample, est = compiled.step(*args, nz, self._est)
        else:
            sample, est = compiled.step_rows(rows, nz, self._est)
        if est is not None:
            self._est = est
        return sample

    def _pushed(self, sample) -> np.ndarray:
        """The delay history after ``sample`` (per-rig delays): each rig's delayed sample,
        ``(N, 4)``."""
        depth = self._history.shape[0]
        self._pushes += 1
        self._history[self._pushes % depth] = sample
        return self._history[(self._pushes - self._delay) % depth, :, self._columns]

    def _sample(self, theta, theta_dot, x, x_dot, nz, est) -> tuple:
        """This period's sample before the delay, and the velocity estimates after it (None
        without any): noise, quantisation, velocity, velocity noise. Floats, ``(N,)`` arrays
        or the traced values of :class:`~ftsmc.envs.sensor_kernel.CompiledSample`."""
        theta, x = self._positions(theta, x, nz)
        if self._vel.any:
            pos_theta, pos_x, vel_theta, vel_x = est
            step = (self._gain_position, self._alpha, self._dt, self._inv_dt)
            # CountsVelocityEstimator.update, rig by rig: the low-pass or the observer.
            pos_theta, vel_theta = alpha_beta_step(theta, pos_theta, vel_theta, *step)
            pos_x, vel_x = alpha_beta_step(x, pos_x, vel_x, *step)
            if self._gain_position is not None and not self._observer.all:
                pos_theta = self._observer.pick(pos_theta, theta)
                pos_x = self._observer.pick(pos_x, x)
            est = [pos_theta, pos_x, vel_theta, vel_x]
            if self._vel.all:
                theta_dot, x_dot = vel_theta, vel_x
            else:
                theta_dot = self._vel.pick(vel_theta, theta_dot)
                x_dot = self._vel.pick(vel_x, x_dot)
        else:
            est = None
        return self._velocity_noise(theta, theta_dot, x, x_dot, nz), est

    def refill_noise(self) -> None:
        """Draw the next :data:`NOISE_BLOCK` steps of noise of every noisy rig (in place: a
        view of :attr:`noise_rows` sees them); the next step reads the first."""
        for i in np.flatnonzero(self._noisy.mask):
            self._block[i] = self._noise_std[i] * self._rngs[i].standard_normal(
                (NOISE_BLOCK, 4))
        if self._scalar:
            # Python floats for the one-rig path: indexing a list costs less than numpy.
            self._rows = self._block[0].tolist()
        self._index = 0

    @property
    def noise_rows(self) -> np.ndarray:
        """The first rig's drawn noise ``(NOISE_BLOCK, 4)`` [theta, theta', x, x'], the array
        itself (:meth:`refill_noise` writes into it)."""
        return self._block[0]

    @property
    def noise_index(self) -> int:
        """The row of :attr:`noise_rows` the next step reads (``NOISE_BLOCK``: a refill is
        due first)."""
        return self._index

    @noise_index.setter
    def noise_index(self, index: int) -> None:
        self._index = int(index)

    @property
    def noise_block(self) -> np.ndarray:
        """Every rig's drawn noise ``(N, NOISE_BLOCK, 4)``, the array itself."""
        return self._block

    def delay_ring(self) -> tuple[np.ndarray, int, np.ndarray] | None:
        """Where the rigs' delays differ: ``(history, pushes, delays)``, the samples ``(depth,
        4, N)`` (the array itself; slot ``pushes % depth`` the newest), the samples pushed
        since the reset and each rig's delay [periods]; ``None`` where they are equal
        (:attr:`delay_line`)."""
        return None if self._line is not None else (self._history, self._pushes, self._delay)

    def set_pushes(self, pushes: int) -> None:
        """The ring's count after pushes written into it by a loop in C."""
        self._pushes = int(pushes)

    def sample_kernel(self):
        """The compiled sample this chain measures with (built at the first measurement), or
        ``None`` (:attr:`kernel_status` says why)."""
        return self._compile() if self._compiled is _PENDING else self._compiled

    @property
    def delay_line(self) -> DelayLine | None:
        """The rigs' delay line where their delays are equal (always so for one rig)."""
        return self._line

    @property
    def estimates(self) -> list | None:
        """The velocity estimators' state ``[theta, x, theta', x']`` after the last sample
        (``None`` without estimators)."""
        return self._est

    @estimates.setter
    def estimates(self, values) -> None:
        self._est = list(values)

    def compiled_sample(self):
        """This chain's sample before the delay, traced and compiled for its ``N`` rigs
        (``N > 1``: one rig's arithmetic is on floats, which does not trace); its C function
        runs any number of rigs up to ``N`` with the same floats. Raises as
        :func:`ftsmc.compiled.kernel_or_reason`'s factories do."""
        from .sensor_kernel import CompiledSample

        return CompiledSample(self.n, self._sample, self._noisy.any, self._vel.any)

    def _compile(self):
        """The compiled :meth:`_sample` of ``N > 1`` rigs
        (:class:`~ftsmc.envs.sensor_kernel.CompiledSample`), or None (one rig: floats; no
        compiler; ``kernel_status`` says why)."""
        if self._scalar:
            self._compiled, self.kernel_status = None, "one rig: Python floats"
        else:
            from ftsmc.compiled import kernel_or_reason

            from .sensor_kernel import CompiledSample

            self._compiled, self.kernel_status = kernel_or_reason(
                CompiledSample, self.n, self._sample, self._noisy.any, self._vel.any)
        return self._compiled

    def restart(self, ids: Sequence[int], options: Sequence, state: np.ndarray,
                fresh: Sequence[bool]) -> np.ndarray:
        """Start rigs ``ids`` afresh while the others go on, as each rig's own one-rig chain
        would: what a vector env's autoreset needs.

        ``options`` are the ``N`` rigs' sensor options after the restart (the others' unchanged),
        ``state`` the ``(4, N)`` true states (theta, theta_dot, x, x_dot; only the columns of
        ``ids`` are read), ``fresh[k]`` whether rig ``ids[k]`` was rebuilt (a new noise generator
        from its options' seed, as a new rig's) or is the same rig reset (its noise stream goes
        on, as :meth:`reset`'s does). The estimators and the delay line of ``ids`` start at their
        measurement, which is returned as ``(4, len(ids))``.
        """
        ids = [int(i) for i in ids]
        if self._scalar:
            self._configure(list(options))
            if fresh[0]:
                self._rngs, self._index = [np.random.default_rng(options[0].seed)], NOISE_BLOCK
            return np.array(self.reset(*(float(v) for v in state[:, 0])))[:, None]
        history = self._history_oldest_first()
        had_estimates = self._vel.any
        self._configure(list(options))
        nz = self._restart_noise(ids, options, fresh)
        theta, theta_dot, x, x_dot = (np.asarray(v, dtype=np.float64) for v in state)
        theta, x = self._positions(theta, x, nz)
        if self._vel.any:
            fresh_estimates = [theta, x, theta_dot, x_dot]
            if not had_estimates:
                self._est = [a.copy() for a in fresh_estimates]
            else:
                self._est = [a.copy() for a in self._est]
                for a, b in zip(self._est, fresh_estimates, strict=True):
                    a[ids] = b[ids]
        sample = np.stack(self._velocity_noise(theta, theta_dot, x, x_dot, nz))
        self._restart_history(history, ids, sample)
        return sample[:, ids]

    def _restart_noise(self, ids: list[int], options: Sequence, fresh: Sequence[bool]):
        """The noise of the restarted rigs' first measurement, ``(4, N)`` (``None`` when no rig
        is noisy); their block rows from the next one on hold the draws after it, so each
        stream stays the one its own chain draws one row per step."""
        if not self._noisy.any:
            return None
        nz = np.zeros((self.n, 4))
        k = self._index
        left = NOISE_BLOCK - k  # rows of the current block the next steps still read
        for i, new in zip(ids, fresh, strict=True):
            if new:
                self._rngs[i] = np.random.default_rng(options[i].seed)
            if not self._noisy.mask[i]:
                continue
            std, rng = self._noise_std[i], self._rngs[i]
            if new:
                draws = std * rng.standard_normal((1 + left, 4))
                nz[i], self._block[i, k:] = draws[0], draws[1:]
            elif left:
                nz[i] = self._block[i, k]
                self._block[i, k:-1] = self._block[i, k + 1:]
                self._block[i, -1] = std * rng.standard_normal((1, 4))[0]
            else:
                nz[i] = std * rng.standard_normal((1, 4))[0]
        return nz.T

    def _history_oldest_first(self) -> np.ndarray | None:
        """The delay line's samples, ``(depth, 4, N)`` oldest first (``None`` without delay)."""
        if self._line is not None:
            if self._line.steps == 0:
                return None
            return np.array([np.stack(v) for v in self._line.samples()])
        depth = self._history.shape[0]
        order = (self._pushes + 1 + np.arange(depth)) % depth
        return self._history[order]

    def _restart_history(self, history: np.ndarray | None, ids: list[int],
                         sample: np.ndarray) -> None:
        """The delay history laid out again for the new delays, ``ids`` filled with their
        first measurement (as :meth:`reset` fills a rig's line)."""
        depth = int(self._delay.max()) + 1
        if depth == 1:
            return  # no rig delays: the line returns what it is given
        self._line = None
        new = np.repeat(sample[None], depth, axis=0)
        if history is not None:
            old = history[-depth:]
            new[depth - old.shape[0]:] = old
            new[:depth - old.shape[0]] = old[0]
        new[:, :, ids] = sample[None, :, ids]
        self._history, self._pushes = new, depth - 1

    def _draw(self):
        """This step's noise: four floats or four ``(N,)`` arrays; ``None`` when no rig is
        noisy."""
        if not self._noisy.any:
            return None
        if self._index == NOISE_BLOCK:
            self.refill_noise()
        k = self._index
        self._index += 1
        return self._rows[k] if self._scalar else self._block[:, k].T

    def _positions(self, theta, x, nz):
        if nz is not None:
            if self._noisy.all:
                theta, x = theta + nz[0], x + nz[2]
            else:
                theta = self._noisy.pick(theta + nz[0], theta)
                x = self._noisy.pick(x + nz[2], x)
        return self._pole.apply(theta), self._cart.apply(x)

    def _velocity_noise(self, theta, theta_dot, x, x_dot, nz) -> tuple:
        if nz is not None:
            if self._noisy.all:
                theta_dot, x_dot = theta_dot + nz[1], x_dot + nz[3]
            else:
                theta_dot = self._noisy.pick(theta_dot + nz[1], theta_dot)
                x_dot = self._noisy.pick(x_dot + nz[3], x_dot)
        return theta, theta_dot, x, x_dot


#: A compiled sample not built yet.
_PENDING = object()


def _values(values: list[float], scalar: bool):
    return values[0] if scalar else np.array(values, dtype=np.float64)


class _Mask:
    """Which rigs have a piece of the chain; :meth:`pick` takes the piece's value there."""

    def __init__(self, mask: list[bool]):
        self.mask = np.array(mask, dtype=bool)
        self.any = bool(self.mask.any())
        self.all = bool(self.mask.all())

    def pick(self, with_piece, without):
        if self.all:
            return with_piece
        if not self.any:
            return without
        return np.where(self.mask, with_piece, without)


class _Quantisation:
    """:meth:`EncoderQuantizer.quantize` rig by rig (``None``: not quantised), on a float
    (one rig) or an array."""

    def __init__(self, encoders: Sequence[EncoderQuantizer | None], scalar: bool):
        self.present = _Mask([e is not None for e in encoders])
        self.counts_per_unit = _values([e.counts_per_unit if e else 1.0 for e in encoders],
                                       scalar)
        self.step = _values([e.step if e else 1.0 for e in encoders], scalar)
        self.floor = math.floor if scalar else np.floor

    def apply(self, value):
        if not self.present.any:
            return value
        if self.present.all:
            return self.floor(value * self.counts_per_unit + 0.5) * self.step
        return self.present.pick(self.floor(value * self.counts_per_unit + 0.5) * self.step,
                                 value)
