"""Reference trajectories ``(x1d, x2d, dx2d/dt)`` for tracking (Eq. 2).

Each reference is a small object with a scalar ``sample(t) -> (r, r_dot, r_ddot)`` used inside
the control loop and a vectorised ``arrays(t)`` for plots and metrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .validation import choice, real

__all__ = ["Constant", "Reference", "Sinusoid", "make_reference"]


class Reference:
    """Base: ``sample(t)`` returns ``(x1d, x2d, x2d')`` at time ``t`` [s]."""

    def sample(self, t: float) -> tuple[float, float, float]:
        raise NotImplementedError

    def arrays(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        out = np.array([self.sample(float(ti)) for ti in t.ravel()]).reshape(*t.shape, 3)
        return out[..., 0], out[..., 1], out[..., 2]


@dataclass(frozen=True)
class Sinusoid(Reference):
    """``x1d = offset + amplitude sin(omega t + phase)`` [x1 units, rad/s, rad]."""

    amplitude: float = 1.0
    omega_rad_s: float = 1.0
    phase_rad: float = 0.0
    offset: float = 0.0

    def __post_init__(self):
        for name in ("amplitude", "omega_rad_s", "phase_rad", "offset"):
            object.__setattr__(self, name, real(f"reference.{name}", getattr(self, name)))

    def sample(self, t):
        a, w = self.amplitude, self.omega_rad_s
        arg = w * t + self.phase_rad
        sn = math.sin(arg)
        return self.offset + a * sn, a * w * math.cos(arg), -a * w * w * sn

    def arrays(self, t):
        t = np.asarray(t, dtype=float)
        a, w = self.amplitude, self.omega_rad_s
        arg = w * t + self.phase_rad
        return self.offset + a * np.sin(arg), a * w * np.cos(arg), -a * w * w * np.sin(arg)


@dataclass(frozen=True)
class Constant(Reference):
    """``x1d = value``, ``x2d = 0``: regulation (balance)."""

    value: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "value", real("reference.value", self.value))

    def sample(self, t):
        return self.value, 0.0, 0.0

    def arrays(self, t):
        t = np.asarray(t, dtype=float)
        return np.full_like(t, self.value), np.zeros_like(t), np.zeros_like(t)


def make_reference(kind: str, **options) -> Reference:
    """Build a reference by name: ``"sinusoid"`` or ``"constant"``."""
    kinds = {"sinusoid": Sinusoid, "constant": Constant}
    choice("reference.kind", kind, kinds)
    try:
        return kinds[kind](**options)
    except TypeError as exc:
        raise ConfigError("reference", f"options of {kind!r}: {exc}", options) from None
