"""The analytic plants' options: one frozen dataclass per plant whose fields are its
``plant_options`` (:class:`ftsmc.params.Param` declarations, checked at construction).

The TRUE model's parameters are the core models' own declarations
(:class:`ftsmc.models.VanDerPolModel`, :class:`~ftsmc.models.DuffingModel`,
:class:`~ftsmc.models.CartPoleParameters`); the timing and the guard are the shared ones of
:mod:`ftsmc.envs.plant_params`. The scenario schema's tables of these plants are generated from
these classes, so the library and ``--set`` refuse the same values with the same sentence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ftsmc.models import CartPoleParameters, DuffingModel, VanDerPolModel, check_input_gain
from ftsmc.params import Options, Param, param, params_of

from .plant_params import (
    CONTROL_TIMESTEP_S,
    DURATION_S,
    FORCE_LIMIT_N,
    PHYSICS_SUBSTEPS,
    SOFT_RAIL_LIMIT_M,
    THETA0,
    THETA_DOT0,
    X0,
    X_DOT0,
)

__all__ = ["ANALYTIC_OPTIONS", "DuffingOptions", "PendulumOptions", "VdpOptions"]

_VDP, _DUFFING, _CART_POLE = (params_of(m) for m in (VanDerPolModel, DuffingModel,
                                                      CartPoleParameters))
#: The input limit of a plant of form (1) (no unit of its own: the unit of ``u``).
U_LIMIT = Param("input magnitude limit of the plant", low=0.0, low_open=True, high=1e6,
                allow_inf=True, default=math.inf)


def _state2(default: tuple[float, float]) -> Any:
    return param(default, "initial state (x1, x2)", kind="vector", length=2, low=-1e3, high=1e3)


def _disturbance(default: str) -> Any:
    return param(default, "matched disturbance (see below)", kind="disturbance")


@dataclass(frozen=True)
class VdpOptions(Options):
    """:class:`~ftsmc.envs.analytic.VanDerPolPlant`: the paper's Example 1 by default."""

    x0: tuple[float, float] = _state2((1.5, 4.0))
    disturbance: Any = _disturbance("paper-vdp")
    mu: float = _VDP["mu"].field()
    stiffness: float = _VDP["stiffness"].field()
    control_timestep_s: float = CONTROL_TIMESTEP_S.field()
    physics_substeps: int = PHYSICS_SUBSTEPS.field()
    duration_s: float | None = DURATION_S.field()
    u_limit: float = U_LIMIT.field()


@dataclass(frozen=True)
class DuffingOptions(Options):
    """:class:`~ftsmc.envs.analytic.DuffingPlant`."""

    x0: tuple[float, float] = _state2((1.0, 0.0))
    disturbance: Any = _disturbance("none")
    delta: float = _DUFFING["delta"].field()
    linear_stiffness: float = _DUFFING["linear_stiffness"].field()
    cubic_stiffness: float = _DUFFING["cubic_stiffness"].field()
    input_gain: float = _DUFFING["input_gain"].field()
    control_timestep_s: float = CONTROL_TIMESTEP_S.field()
    physics_substeps: int = PHYSICS_SUBSTEPS.field()
    duration_s: float | None = DURATION_S.field()
    u_limit: float = U_LIMIT.field()

    def check(self) -> None:
        check_input_gain("plant_options.input_gain", self.input_gain)


@dataclass(frozen=True)
class PendulumOptions(Options):
    """:class:`~ftsmc.envs.analytic.ReducedPendulumPlant`: the paper's Example 2 by default,
    an unlimited rail and no force limit."""

    # The paper's x(0) = [0.5, -1] for the pole, a centred cart at rest.
    theta0: float = THETA0.field(default=0.5)
    theta_dot0: float = THETA_DOT0.field(default=-1.0)
    x0: float = X0.field()
    x_dot0: float = X_DOT0.field()
    disturbance: Any = _disturbance("paper-pendulum")
    cart_mass_kg: float = _CART_POLE["cart_mass_kg"].field()
    pole_mass_kg: float = _CART_POLE["pole_mass_kg"].field()
    pole_length_m: float = _CART_POLE["pole_length_m"].field()
    gravity_m_s2: float = _CART_POLE["gravity_m_s2"].field()
    force_limit_n: float = FORCE_LIMIT_N.field(default=math.inf)
    soft_rail_limit_m: float = SOFT_RAIL_LIMIT_M.field(default=math.inf)
    control_timestep_s: float = CONTROL_TIMESTEP_S.field()
    physics_substeps: int = PHYSICS_SUBSTEPS.field()
    duration_s: float | None = DURATION_S.field()

    @property
    def cart_pole(self) -> CartPoleParameters:
        """The TRUE cart-pole parameters."""
        return CartPoleParameters(self.cart_mass_kg, self.pole_mass_kg, self.pole_length_m,
                                  self.gravity_m_s2)


#: Plant name -> its options class.
ANALYTIC_OPTIONS = {"vdp": VdpOptions, "duffing": DuffingOptions, "pendulum": PendulumOptions}
