"""Nominal models (f, b) of second-order plants of the paper's form (1).

Form (1): ``x1' = x2``, ``x2' = f(x, t) + b(x, t) u + d(x, t)``. The controller only ever sees a
:class:`NominalModel`; any plant of form (1) is controlled by writing one, with no controller
change (see :class:`DuffingModel`, a plant the paper never uses).

Each model offers a scalar fast path ``f_b(x1, x2, t) -> (f, b)`` (plain floats, used inside the
control loop) and a vectorised ``f(x1, x2, t)`` / ``b(x1, x2, t)`` pair that accepts numpy arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from .errors import ConfigError
from .params import param, validate

__all__ = [
    "CartPoleParameters",
    "DuffingModel",
    "NominalModel",
    "ReducedPendulumConstants",
    "ReducedPendulumModel",
    "VanDerPolModel",
]


@runtime_checkable
class NominalModel(Protocol):
    """Nominal drift ``f(x, t)`` and input gain ``b(x, t)`` of form (1)."""

    def f_b(self, x1: float, x2: float, t: float) -> tuple[float, float]:
        """Scalar ``(f, b)`` at state ``(x1, x2)`` and time ``t`` [s]."""
        ...

    def f(self, x1, x2, t):
        """Drift ``f`` (numpy broadcasting)."""
        ...

    def b(self, x1, x2, t):
        """Input gain ``b`` (numpy broadcasting)."""
        ...


@dataclass(frozen=True)
class VanDerPolModel:
    """Forced Van der Pol circuit, Eq. (39): ``f = -a x1 + mu (1 - x1^2) x2``, ``b = 1``.

    The paper uses ``mu = 3`` and ``a = 2`` (Eq. 38).
    """

    mu: float = param(3.0, "damping mu", low=-1e3, high=1e3)
    stiffness: float = param(2.0, "stiffness", low=-1e3, high=1e3)

    def __post_init__(self):
        validate(self, prefix="vdp.")

    def f_b(self, x1: float, x2: float, t: float) -> tuple[float, float]:
        return -self.stiffness * x1 + self.mu * (1.0 - x1 * x1) * x2, 1.0

    def f(self, x1, x2, t):
        return -self.stiffness * x1 + self.mu * (1.0 - np.square(x1)) * x2

    def b(self, x1, x2, t):
        return np.ones_like(np.asarray(x1, dtype=float))


@dataclass(frozen=True)
class CartPoleParameters:
    """Physical parameters of the cart and the uniform rod (SI units).

    ``pole_length_m`` is the FULL rod length l_p (centre of mass at l_p / 2, inertia
    m_p l_p^2 / 12 about it); with these conventions Eq. (42) is the exact frictionless theta
    dynamics (paper note 13). Paper values: l_p = 0.5 m, m_p = 0.1 kg, m_c = 1 kg, g = 9.8 m/s^2.
    """

    cart_mass_kg: float = param(1.0, "cart mass", "kg", low=1e-3, high=1e3)
    pole_mass_kg: float = param(0.1, "pole mass", "kg", low=1e-4, high=1e3)
    pole_length_m: float = param(0.5, "pole length (full rod)", "m", low=1e-3, high=100.0)
    gravity_m_s2: float = param(9.8, "gravity", "m/s^2", low=0.0, low_open=True, high=100.0)

    def __post_init__(self):
        validate(self, prefix="plant.")

    @property
    def total_mass_kg(self) -> float:
        """m_c + m_p [kg]."""
        return self.cart_mass_kg + self.pole_mass_kg

    @property
    def half_length_m(self) -> float:
        """Distance pivot to the rod's centre of mass, l_p / 2 [m]."""
        return 0.5 * self.pole_length_m

    @property
    def pole_inertia_pivot_kgm2(self) -> float:
        """The uniform rod's moment of inertia about the pivot, m_p l_p^2 / 3 [kg m^2]."""
        return self.pole_mass_kg * self.pole_length_m**2 / 3.0

    def cart_acceleration(self, theta, theta_dot, theta_ddot, force_n):
        """Cart acceleration [m/s^2] of the full frictionless cart-pole equations.

        With theta counter-clockwise positive (tip toward -x, see :mod:`ftsmc.envs.interface`), the
        rod's centre of mass is at ``x - L sin(theta)``, so the cart equation reads
        ``M x'' - m L cos(theta) theta'' + m L theta'^2 sin(theta) = F``.
        """
        m, L = self.pole_mass_kg, self.half_length_m
        return (
            force_n + m * L * (np.cos(theta) * theta_ddot - np.square(theta_dot) * np.sin(theta))
        ) / self.total_mass_kg


class ReducedPendulumConstants(NamedTuple):
    """The constants of :meth:`ReducedPendulumModel.f_b` (Eq. 42), each computed once:
    ``f = (two_g_M sin x1 - m_l x2^2 sin x1 cos x1) / den`` and ``b = 2 cos x1 / den`` with
    ``den = l (four_thirds_M - m cos^2 x1)``."""

    two_g_M: float
    """2 g M [kg m/s^2]."""
    m_l: float
    """m_p l [kg m]."""
    l: float  # noqa: E741 - the paper's symbol
    """Full rod length l [m]."""
    four_thirds_M: float
    """4/3 M [kg]."""
    m: float
    """Pole mass m_p [kg]."""


class ReducedPendulumModel:
    """Reduced inverted pendulum, Eq. (42), with ``x1 = theta`` [rad], ``x2 = theta_dot`` [rad/s].

    ``f = (2 g M sin x1 - m l x2^2 sin x1 cos x1) / (l (4/3 M - m cos^2 x1))`` and
    ``b = 2 cos x1 / (l (4/3 M - m cos^2 x1))`` with M = m_c + m_p, l the full rod length and
    ``u`` the cart force [N] along +x (theta counter-clockwise positive, paper note 13).
    ``b`` vanishes at ``|x1| = pi/2`` (paper note 14): callers must never invert it there.
    """

    def __init__(self, params: CartPoleParameters | None = None):
        self.params = params if params is not None else CartPoleParameters()
        p = self.params
        self._M = p.total_mass_kg
        self._m = p.pole_mass_kg
        self._l = p.pole_length_m
        self._g = p.gravity_m_s2
        self._two_g_M = 2.0 * p.gravity_m_s2 * p.total_mass_kg
        self._m_l = p.pole_mass_kg * p.pole_length_m
        self._four_thirds_M = 4.0 / 3.0 * p.total_mass_kg

    def __repr__(self) -> str:
        return f"ReducedPendulumModel({self.params!r})"

    @property
    def f_b_constants(self) -> ReducedPendulumConstants:
        """The constants :meth:`f_b` computes with (read-only), so that a vectorised copy of
        Eq. (42) uses the very same floats."""
        return ReducedPendulumConstants(self._two_g_M, self._m_l, self._l, self._four_thirds_M,
                                        self._m)

    def f_b(self, x1: float, x2: float, t: float) -> tuple[float, float]:
        s = math.sin(x1)
        c = math.cos(x1)
        den = self._l * (self._four_thirds_M - self._m * c * c)
        return (self._two_g_M * s - self._m_l * x2 * x2 * s * c) / den, 2.0 * c / den

    def _den(self, x1):
        return self._l * (self._four_thirds_M - self._m * np.square(np.cos(x1)))

    def f(self, x1, x2, t):
        s, c = np.sin(x1), np.cos(x1)
        return (self._two_g_M * s - self._m_l * np.square(x2) * s * c) / self._den(x1)

    def b(self, x1, x2, t):
        return 2.0 * np.cos(x1) / self._den(x1)


def check_input_gain(name: str, input_gain: float) -> None:
    """Refuse a Duffing ``input_gain`` of 0: the input then never reaches the plant (``b = 0``
    in form (1)) and every law divides by ``b``."""
    if input_gain == 0.0:
        raise ConfigError(name, "input_gain != 0 (with 0 the input never reaches the plant)",
                          input_gain)


@dataclass(frozen=True)
class DuffingModel:
    """Forced Duffing oscillator ``x'' + delta x' + a x + beta x^3 = u / m``.

    Not in the paper: it exists to show that the laws drive a plant they have never seen.
    """

    delta: float = param(0.3, "damping", "1/s", low=-1e3, high=1e3)
    linear_stiffness: float = param(-1.0, "linear stiffness", "1/s^2", low=-1e3, high=1e3)
    cubic_stiffness: float = param(1.0, "cubic stiffness", low=-1e3, high=1e3)
    input_gain: float = param(2.0, "input gain", low=-1e3, high=1e3)

    def __post_init__(self):
        validate(self, prefix="duffing.")
        check_input_gain("duffing.input_gain", self.input_gain)

    def f_b(self, x1: float, x2: float, t: float) -> tuple[float, float]:
        return (
            -self.delta * x2 - self.linear_stiffness * x1 - self.cubic_stiffness * x1 * x1 * x1,
            self.input_gain,
        )

    def f(self, x1, x2, t):
        return -self.delta * x2 - self.linear_stiffness * x1 - self.cubic_stiffness * x1**3

    def b(self, x1, x2, t):
        return self.input_gain * np.ones_like(np.asarray(x1, dtype=float))
