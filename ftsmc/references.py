"""Reference trajectories ``(x1d, x2d, dx2d/dt)`` for tracking (Eq. 2).

Each reference is a small object with a scalar ``sample(t) -> (r, r_dot, r_ddot)`` used inside
the control loop and a vectorised ``arrays(t)`` for plots and metrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .params import Options, param
from .validation import choice

__all__ = ["REFERENCES", "Constant", "Reference", "Sinusoid", "make_reference"]

# Bounds in units of x1 (rad or m on a bench; a reference beyond 1000 is a typo).
_X1 = {"low": -1e3, "high": 1e3}


class Reference(Options):
    """Base: ``sample(t)`` returns ``(x1d, x2d, x2d')`` at time ``t`` [s]. A reference's
    constructor arguments are declared fields (:mod:`ftsmc.params`), checked at construction
    and the scenario's ``reference`` keys."""

    PARAM_PREFIX = "reference."

    def sample(self, t: float) -> tuple[float, float, float]:
        raise NotImplementedError

    def arrays(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        out = np.array([self.sample(float(ti)) for ti in t.ravel()]).reshape(*t.shape, 3)
        return out[..., 0], out[..., 1], out[..., 2]


@dataclass(frozen=True)
class Sinusoid(Reference):
    """``x1d = offset + amplitude sin(omega t + phase)`` [x1 units, rad/s, rad]."""

    amplitude: float = param(1.0, "sinusoid amplitude (units of x1)", **_X1)
    omega_rad_s: float = param(1.0, "sinusoid frequency", "rad/s", low=0.0, high=1e4)
    phase_rad: float = param(0.0, "sinusoid phase", "rad", low=-1e3, high=1e3)
    offset: float = param(0.0, "sinusoid offset (units of x1)", **_X1)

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

    value: float = param(0.0, "constant value (units of x1)", **_X1)

    def sample(self, t):
        return self.value, 0.0, 0.0

    def arrays(self, t):
        t = np.asarray(t, dtype=float)
        return np.full_like(t, self.value), np.zeros_like(t), np.zeros_like(t)


#: name -> class of every reference (the scenario's ``reference.kind``).
REFERENCES: dict[str, type[Reference]] = {"sinusoid": Sinusoid, "constant": Constant}


def make_reference(kind: str, **options) -> Reference:
    """Build a reference by name: ``"sinusoid"`` or ``"constant"``."""
    kinds = REFERENCES
    choice("reference.kind", kind, kinds)
    try:
        return kinds[kind](**options)
    except TypeError as exc:
        raise ConfigError("reference", f"options of {kind!r}: {exc}", options) from None
