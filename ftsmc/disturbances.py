"""Disturbance library: ``d(t, x1, x2, u)`` of form (1), in units of ``dx2/dt``.

Every disturbance is a callable object ``d(t, x1, x2, u) -> float`` evaluated by the plant's
integrator (at every Runge-Kutta stage, with the held command ``u``), so it is deterministic given
its construction arguments. Seeded noise is piecewise constant over ``hold_s`` intervals so every
stage inside one interval sees the same sample.

The paper's disturbances:

* :class:`PaperVdpDisturbance`: ``0.3 sin(0.2 pi sqrt(t + 1)) + 0.2 sin(0.1 pi t)`` (Example 1).
* :class:`PaperPendulumDisturbance`: ``0.3 cos(x1) + 0.2 cos(pi t) + 0.1 sin(1.5 t) u``
  (Example 2). Its ``u`` term perturbs the input gain; no algebraic loop since ``u`` depends on
  the state only (paper note 16).
* :class:`Triangle` and :class:`Square`: the robustness runs, defined by the paper on
  ``[0, 4)`` and ``[0, 2)`` only and extended periodically here (paper note 12).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError
from .params import Options, Param, param

__all__ = [
    "DISTURBANCES",
    "Disturbance",
    "Impulse",
    "NoDisturbance",
    "PaperPendulumDisturbance",
    "PaperVdpDisturbance",
    "Square",
    "Step",
    "Sum",
    "Triangle",
    "WhiteNoise",
    "make_disturbance",
]


class Disturbance(Options):
    """Base class: ``__call__(t, x1, x2, u)`` [units of dx2/dt]. A disturbance's constructor
    arguments are declared fields (:mod:`ftsmc.params`), checked at construction and the
    scenario's disturbance-spec keys."""

    PARAM_PREFIX = "disturbance."

    def __call__(self, t: float, x1: float, x2: float, u: float) -> float:
        raise NotImplementedError

    def __add__(self, other: Disturbance) -> Sum:
        return Sum((self, other))


# Shared declarations (the field default is each class's own). Bounds are a bench's: a day, an
# amplitude of 1e4 units of x2'.
_AMPLITUDE = Param("amplitude (units of x2' for the analytic plants)", low=-1e4, high=1e4)
_PERIOD = Param("period", "s", low=0.0, low_open=True, high=86_400.0)
_TIME = Param("instant", "s", low=0.0, high=86_400.0)


@dataclass(frozen=True)
class NoDisturbance(Disturbance):
    """``d = 0``."""

    def __call__(self, t, x1, x2, u):
        return 0.0


@dataclass(frozen=True)
class PaperVdpDisturbance(Disturbance):
    """Example 1: ``d(t) = 0.3 sin(0.2 pi sqrt(t + 1)) + 0.2 sin(0.1 pi t)``."""

    def __call__(self, t, x1, x2, u):
        return (0.3 * math.sin(0.2 * math.pi * math.sqrt(t + 1.0))
                + 0.2 * math.sin(0.1 * math.pi * t))


@dataclass(frozen=True)
class PaperPendulumDisturbance(Disturbance):
    """Example 2: ``d(x, t) = 0.3 cos(x1) + 0.2 cos(pi t) + 0.1 sin(1.5 t) u``."""

    def __call__(self, t, x1, x2, u):
        return 0.3 * math.cos(x1) + 0.2 * math.cos(math.pi * t) + 0.1 * math.sin(1.5 * t) * u


@dataclass(frozen=True)
class Triangle(Disturbance):
    """Paper's triangle wave, periodic: ``-a (tau - T/4) / (T/4)`` on ``[0, T/2)``, then
    ``a (tau - 3T/4) / (T/4)`` on ``[T/2, T)``, ``tau = t mod T``.

    Defaults ``amplitude = 0.5``, ``period_s = 4`` give exactly the paper's
    ``-0.5 (t - 1)`` on ``[0, 2)`` and ``0.5 (t - 3)`` on ``[2, 4)``.
    """

    amplitude: float = _AMPLITUDE.field(0.5)
    period_s: float = _PERIOD.field(4.0)

    def __call__(self, t, x1, x2, u):
        q = self.period_s / 4.0
        tau = t % self.period_s
        if tau < 2.0 * q:
            return -self.amplitude * (tau - q) / q
        return self.amplitude * (tau - 3.0 * q) / q


@dataclass(frozen=True)
class Square(Disturbance):
    """Paper's square wave, periodic: ``+a`` on ``[0, T/2)``, ``-a`` on ``[T/2, T)``.

    Defaults ``amplitude = 0.5``, ``period_s = 2`` are the paper's.
    """

    amplitude: float = _AMPLITUDE.field(0.5)
    period_s: float = _PERIOD.field(2.0)

    def __call__(self, t, x1, x2, u):
        return self.amplitude if (t % self.period_s) < 0.5 * self.period_s else -self.amplitude


@dataclass(frozen=True)
class Step(Disturbance):
    """``amplitude`` for ``t >= time_s``, else 0."""

    amplitude: float = _AMPLITUDE.field(1.0)
    time_s: float = _TIME.field(1.0)

    def __call__(self, t, x1, x2, u):
        return self.amplitude if t >= self.time_s else 0.0


@dataclass(frozen=True)
class Impulse(Disturbance):
    """Rectangular pulse of height ``amplitude`` on ``[time_s, time_s + width_s)``.

    Its integral is ``amplitude * width_s`` (the velocity kick, in units of x2).
    """

    amplitude: float = _AMPLITUDE.field(10.0)
    time_s: float = _TIME.field(1.0)
    width_s: float = param(0.01, "pulse width", "s", low=0.0, low_open=True, high=3600.0)

    def __call__(self, t, x1, x2, u):
        return self.amplitude if self.time_s <= t < self.time_s + self.width_s else 0.0


@dataclass(frozen=True)
class WhiteNoise(Disturbance):
    """Seeded band-limited white noise: N(0, std^2) samples held for ``hold_s`` each.

    Sample ``k`` covers ``[k hold_s, (k + 1) hold_s)``; samples are drawn from
    ``numpy.random.default_rng(seed)`` in blocks, so the value at any ``t`` is a pure function of
    ``(seed, std, hold_s, t)``.
    """

    std: float = param(0.1, "standard deviation", low=0.0, high=1e4)
    hold_s: float = param(0.001, "sample-and-hold period", "s", low=0.0, low_open=True,
                          high=3600.0)
    seed: int = param(0, "seed (default: the scenario's)", kind="integer", low=0,
                      high=2**63 - 1)
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    #: Samples drawn at a time: block ``b`` holds samples ``b * BLOCK_SAMPLES`` onwards.
    BLOCK_SAMPLES = 4096

    def samples_block(self, b: int) -> np.ndarray:
        """Block ``b`` of the samples (:data:`BLOCK_SAMPLES` of them), drawn once and kept."""
        block = self._cache.get(b)
        if block is None:
            rng = np.random.default_rng([int(self.seed), b])
            block = rng.standard_normal(self.BLOCK_SAMPLES) * self.std
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[b] = block
        return block

    def __call__(self, t, x1, x2, u):
        k = int(math.floor(t / self.hold_s + 1e-9))
        if k < 0:
            return 0.0
        b, i = divmod(k, self.BLOCK_SAMPLES)
        return float(self.samples_block(b)[i])


@dataclass(frozen=True)
class Sum(Disturbance):
    """Sum of disturbances."""

    terms: tuple = ()

    def __call__(self, t, x1, x2, u):
        return sum(d(t, x1, x2, u) for d in self.terms)


#: name -> class of every disturbance.
DISTURBANCES: dict[str, type[Disturbance]] = {
    "none": NoDisturbance,
    "paper-vdp": PaperVdpDisturbance,
    "paper-pendulum": PaperPendulumDisturbance,
    "triangle": Triangle,
    "square": Square,
    "step": Step,
    "impulse": Impulse,
    "noise": WhiteNoise,
}


def make_disturbance(spec) -> Disturbance:
    """Build a disturbance from a name, a ``{"kind": name, **options}`` dict, a list of those
    (summed) or a :class:`Disturbance` (returned as is)."""
    if isinstance(spec, Disturbance):
        return spec
    if isinstance(spec, str):
        spec = {"kind": spec}
    if isinstance(spec, (list, tuple)):
        return Sum(tuple(make_disturbance(s) for s in spec))
    if not isinstance(spec, dict) or "kind" not in spec:
        raise ConfigError("disturbance", "a name, a {kind = ...} table or a list of them", spec)
    options = dict(spec)
    kind = options.pop("kind")
    if not isinstance(kind, str) or kind not in DISTURBANCES:  # a list kind is no name either
        raise ConfigError("disturbance.kind", f"one of {', '.join(DISTURBANCES)}", kind)
    try:
        return DISTURBANCES[kind](**options)
    except TypeError as exc:
        raise ConfigError("disturbance", f"options of {kind!r} ({exc})", options) from None
