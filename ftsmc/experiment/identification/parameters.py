"""What ``ftsmc identify`` fits: the rig's physical parameters, its motor map and its delay.

Each parameter has a unit, a starting value (the project's nominal rig, ``models/README.md``),
bounds and the way it enters the model:

* the MJCF (:func:`apply_physical`): cart mass, pole mass and FULL pole length (the pole kept a
  uniform rod: centre of mass ``l/2``, inertia ``m l^2 / 12``, the convention of Eq. 42 and
  paper note 13), cart viscous damping and Coulomb friction (``frictionloss``), pivot damping;
* the force the motor really applies for a logged command ``F`` (:func:`actuator_force`):
  ``g sign(F) max(|F| - d, 0) + b`` with gain ``g``, dead band ``d`` [N] and offset ``b`` [N];
* the delay of the measurement chain ``delay_s``: the observation at ``t`` is the state at
  ``t - delay_s``, so the logged force acts on the observed trajectory ``delay_s`` later.

Why the pole is a rod: a cart-pendulum's motion depends on the pole only through ``m l_c`` and
its inertia about the pivot ``J``, two numbers for three unknowns (mass, centre of mass,
inertia). With the rod assumption ``l_c = l/2`` and ``J = m l^2 / 3`` both mass and length
follow; the identified centre of mass and inertia are reported from them.

Why the gain is frozen by default: scaling the motor gain and every mass and friction by the
same factor gives the same motion, so a gain can only be fitted against a known mass
(``known_cart_mass_kg``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

__all__ = ["PARAMETERS", "FitParameter", "actuator_force", "apply_physical",
           "derived_quantities"]


@dataclass(frozen=True)
class FitParameter:
    """One identified quantity: name, unit, start value, bounds, meaning."""

    name: str
    unit: str
    start: float
    low: float
    high: float
    meaning: str


#: Every parameter ``ftsmc identify`` can fit, in the order of the parameter vector.
PARAMETERS: tuple[FitParameter, ...] = (
    FitParameter("cart_mass_kg", "kg", 1.0, 0.2, 10.0, "cart mass m_c"),
    FitParameter("pole_mass_kg", "kg", 0.1, 0.01, 2.0, "pole mass m_p (uniform rod)"),
    FitParameter("pole_length_m", "m", 0.5, 0.1, 2.0, "FULL pole length l_p (uniform rod)"),
    FitParameter("cart_damping_ns_m", "N s/m", 0.1, 0.0, 20.0, "cart viscous damping"),
    FitParameter("cart_friction_n", "N", 0.1, 0.0, 10.0,
                 "cart Coulomb friction (MJCF frictionloss)"),
    FitParameter("pivot_damping_nms_rad", "N m s/rad", 1e-4, 0.0, 0.05, "pivot viscous damping"),
    FitParameter("force_gain", "1", 1.0, 0.3, 3.0,
                 "applied force per commanded newton beyond the dead band"),
    FitParameter("force_offset_n", "N", 0.0, -3.0, 3.0, "force offset of the motor driver"),
    FitParameter("force_deadband_n", "N", 0.02, 0.0, 3.0,
                 "dead band of the motor driver, in commanded newtons"),
    FitParameter("delay_s", "s", 0.0, 0.0, 0.03, "delay of the measurement chain"),
)
BY_NAME = {p.name: p for p in PARAMETERS}


def apply_physical(spec: mujoco.MjSpec, values: dict[str, float]) -> mujoco.MjSpec:
    """Write the physical parameters among ``values`` into ``spec`` (in place) and return it.

    The pole stays a uniform rod (see the module docstring); the cart's inertia is scaled with
    its mass (it does not act on a slide joint, but must stay consistent and positive).
    """
    if "cart_mass_kg" in values:
        cart = spec.body("cart")
        cart.inertia = np.asarray(cart.inertia) * (values["cart_mass_kg"] / cart.mass)
        cart.mass = values["cart_mass_kg"]
    pole, rod = spec.body("pole"), spec.geom("pole")
    m = values.get("pole_mass_kg", pole.mass)
    length = values.get("pole_length_m", 2.0 * float(pole.ipos[2]))
    radius = float(rod.size[0])
    pole.mass = m
    pole.ipos = [0.0, 0.0, 0.5 * length]
    transverse = m * length * length / 12.0
    pole.inertia = [transverse, transverse, 0.5 * m * radius * radius]
    rod.fromto = [0.0, 0.0, 0.0, 0.0, 0.0, length]
    slider, hinge = spec.joint("slider"), spec.joint("hinge")
    if "cart_damping_ns_m" in values:
        slider.damping = [values["cart_damping_ns_m"], 0.0, 0.0]
    if "cart_friction_n" in values:
        slider.frictionloss = values["cart_friction_n"]
    if "pivot_damping_nms_rad" in values:
        hinge.damping = [values["pivot_damping_nms_rad"], 0.0, 0.0]
    return spec


def actuator_force(command_n: np.ndarray, gain: float, offset_n: float,
                   deadband_n: float) -> np.ndarray:
    """Force [N] the motor applies for the logged command [N]: ``g sign(F) max(|F|-d, 0) + b``."""
    magnitude = np.maximum(np.abs(command_n) - deadband_n, 0.0)
    return gain * np.sign(command_n) * magnitude + offset_n


def derived_quantities(values: dict[str, float]) -> dict[str, float]:
    """Quantities that follow from the fitted ones (rod pole): centre of mass [m from the
    pivot], inertia about it and about the pivot [kg m^2], total mass [kg], the hanging
    pendulum's natural frequency [rad/s] with g = 9.8 m/s^2 (cart held)."""
    m, length = values["pole_mass_kg"], values["pole_length_m"]
    return {
        "pole_com_m": 0.5 * length,
        "pole_inertia_com_kgm2": m * length * length / 12.0,
        "pole_inertia_pivot_kgm2": m * length * length / 3.0,
        "total_mass_kg": values["cart_mass_kg"] + m,
        "hanging_frequency_rad_s": math.sqrt(1.5 * 9.8 / length),
    }
