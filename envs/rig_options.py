"""The MuJoCo rig's options: frozen, validated dataclasses whose fields are ``plant_options``.

``ftsmc.envs.make("mujoco", **plant_options)`` hands every keyword to
:meth:`MujocoOptions.from_kwargs`, which routes it by name to one of four groups:

* :class:`RigOptions` -- what is built into the MuJoCo model and the guard: timing, integrator,
  rail, force and rate limits, friction, damping, armature, actuator lag, the TRUE plant's
  perturbation scales, the MJCF file;
* :class:`SensorOptions` -- the measurement chain (:mod:`ftsmc.envs.sensors`): encoders, velocity
from
  counts, Gaussian noise, delay, and the noise seed;
* :class:`DisturbanceOptions` -- the paper's theta-channel disturbance and the forces on the cart
  and the pole;
* :class:`EpisodeOptions` -- the initial state and the run's duration.

Each field is checked at construction with :mod:`ftsmc.validation`; a violation raises
:class:`ftsmc.errors.ConfigError` naming the option, the constraint and the value. Finite values
have physical upper bounds (a mass scale of ``1e300`` or a delay of ``10**13`` steps is a typo,
not an experiment): :data:`LIMITS` lists them.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

from ftsmc import validation as v
from ftsmc.errors import ConfigError

from .sensors import VELOCITY_ESTIMATORS

__all__ = ["INTEGRATOR_NAMES", "LIMITS", "RAILS", "DisturbanceOptions", "EpisodeOptions",
           "MujocoOptions", "RigOptions", "SensorOptions"]

#: Rail variants: ``finite`` has end stops (joint limits) at +-rail_half_travel_m; ``unlimited``
#: has none (paper-faithful tracking, paper note 15).
RAILS: tuple[str, ...] = ("finite", "unlimited")
#: MuJoCo integrators offered, by their MJCF names (:data:`ftsmc.envs.rig_physics.INTEGRATORS`).
INTEGRATOR_NAMES: tuple[str, ...] = ("Euler", "implicit", "implicitfast", "RK4")
#: Default distance [m] of the soft rail limit inside the end stop.
SOFT_LIMIT_MARGIN_M = 0.05

#: Upper bound of every bounded option, in the option's unit. Mass and length scales also have
#: the lower bound ``1 / bound``.
LIMITS: dict[str, float] = {
    "control_timestep_s": 1.0,
    "physics_substeps": 10_000,
    "rail_half_travel_m": 50.0,
    "force_limit_n": 1e5,
    "rate_limit_n_per_s": 1e9,
    "cart_friction_n": 1e3,
    "cart_damping_ns_m": 1e4,
    "pivot_damping_nms_rad": 1e2,
    "cart_armature_kg": 1e3,
    "pivot_armature_kgm2": 1e2,
    "actuator_time_constant_s": 10.0,
    "cart_mass_scale": 1e3,
    "pole_mass_scale": 1e3,
    "pole_length_scale": 1e3,
    "friction_scale": 1e3,
    "damping_scale": 1e3,
    "pole_counts_per_rev": 2**31,
    "cart_counts_per_m": 1e9,
    "velocity_cutoff_hz": 1e6,
    "theta_noise_std_rad": 10.0,
    "theta_dot_noise_std_rad_s": 1e3,
    "x_noise_std_m": 10.0,
    "x_dot_noise_std_m_s": 1e3,
    "measurement_delay_steps": 10_000,
    "seed": 2**63 - 1,
    "theta0": 1e3,
    "x0": 1e3,
    # The initial rates reach MuJoCo's divergence check (1e10) on purpose in the tests.
    "theta_dot0": 1e12,
    "x_dot0": 1e12,
    "duration_s": 1e7,
    "disturbance_force_n": 1e5,
}


def _limit_or_inf(name: str, value: object) -> float:
    """``0 < value <= LIMITS[name]`` or exactly ``inf`` (no limit)."""
    try:
        x = v.real(name, value, low=0.0, low_open=True, allow_inf=True)
        return x if math.isinf(x) else v.positive(name, x, high=LIMITS[name])
    except ConfigError:
        raise ConfigError(name, f"0 < {name} <= {LIMITS[name]:g} or inf", value) from None


def _scale(name: str, value: object) -> float:
    bound = LIMITS[name]
    return v.real(name, value, low=1.0 / bound, high=bound)


class _Validated:
    """Frozen dataclass helpers: set a normalised field, and the fields as a dict."""

    def _set(self, name: str, value: object) -> None:
        object.__setattr__(self, name, value)

    def as_dict(self) -> dict[str, Any]:
        """The fields by name (the ``plant_options`` they came from, normalised)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


#: RigOptions fields whose default is the value written in the MJCF.
_FILE_VALUED = ("cart_friction_n", "cart_damping_ns_m", "pivot_damping_nms_rad")


@functools.lru_cache(maxsize=32)
def _file_values(model_xml: str | None) -> dict[str, float]:
    from .rig_file import xml_defaults  # loads MuJoCo: on first use, not at import

    return xml_defaults(model_xml)


@dataclass(frozen=True)
class RigOptions(_Validated):
    """The model and the guard (see :class:`ftsmc.envs.mujoco_rig.MujocoCartPendulum` for each
    option's meaning). ``None`` for ``soft_rail_limit_m`` resolves to
    :attr:`soft_limit_m`; ``model_xml`` replaces ``models/cart_pendulum.xml``."""

    control_timestep_s: float = 1e-3
    physics_substeps: int = 1
    integrator: str = "Euler"
    rail: str = "finite"
    rail_half_travel_m: float = 0.5
    soft_rail_limit_m: float | None = None
    force_limit_n: float = 20.0
    rate_limit_n_per_s: float = math.inf
    nonfinite: str = "raise"
    cart_friction_n: float | None = None
    cart_damping_ns_m: float | None = None
    pivot_damping_nms_rad: float | None = None
    cart_armature_kg: float = 0.0
    pivot_armature_kgm2: float = 0.0
    actuator_time_constant_s: float = 0.0
    cart_mass_scale: float = 1.0
    pole_mass_scale: float = 1.0
    pole_length_scale: float = 1.0
    friction_scale: float = 1.0
    damping_scale: float = 1.0
    scene: bool = False
    model_xml: str | None = None

    def __post_init__(self):
        s = self._set
        dt = v.positive("control_timestep_s", self.control_timestep_s,
                        high=LIMITS["control_timestep_s"])
        s("control_timestep_s", dt)
        s("physics_substeps", v.integer("physics_substeps", self.physics_substeps, low=1,
                                        high=LIMITS["physics_substeps"]))
        v.choice("integrator", self.integrator, INTEGRATOR_NAMES)
        v.choice("rail", self.rail, RAILS)
        v.choice("nonfinite", self.nonfinite, ("raise", "stop"))
        v.boolean("scene", self.scene)
        half = v.positive("rail_half_travel_m", self.rail_half_travel_m,
                          high=LIMITS["rail_half_travel_m"])
        s("rail_half_travel_m", half)
        if self.soft_rail_limit_m is not None:
            soft = v.positive("soft_rail_limit_m", self.soft_rail_limit_m, allow_inf=True)
            if self.rail == "finite" and not soft < half:
                raise ConfigError("soft_rail_limit_m",
                                  f"soft_rail_limit_m < rail_half_travel_m = {half:g}",
                                  self.soft_rail_limit_m)
            s("soft_rail_limit_m", soft)
        for name in ("force_limit_n", "rate_limit_n_per_s"):
            s(name, _limit_or_inf(name, getattr(self, name)))
        for name in ("cart_friction_n", "cart_damping_ns_m", "pivot_damping_nms_rad",
                     "cart_armature_kg", "pivot_armature_kgm2", "actuator_time_constant_s"):
            if getattr(self, name) is not None:
                s(name, v.nonnegative(name, getattr(self, name), high=LIMITS[name]))
        for name in ("cart_mass_scale", "pole_mass_scale", "pole_length_scale"):
            s(name, _scale(name, getattr(self, name)))
        for name in ("friction_scale", "damping_scale"):
            s(name, v.nonnegative(name, getattr(self, name), high=LIMITS[name]))
        if self.model_xml is not None:
            path = v.text("model_xml", os.fspath(self.model_xml)
                          if isinstance(self.model_xml, os.PathLike) else self.model_xml)
            if not os.path.isfile(path):
                raise ConfigError("model_xml", "the path of an existing MJCF file", path)
            from .rig_file import check_model_file  # loads MuJoCo: on first use

            check_model_file(path)
            s("model_xml", path)
        # Friction and damping left unset are the model file's own (a calibrated rig.xml keeps
        # its identified values; the stock file gives 0.1 N, 0.1 N s/m, 1e-4 N m s/rad).
        unset = [n for n in _FILE_VALUED if getattr(self, n) is None]
        if unset:
            written = _file_values(self.model_xml)
            for name in unset:
                s(name, written[name])

    @property
    def physics_timestep_s(self) -> float:
        """MuJoCo's step [s]: the control period over the substeps."""
        return self.control_timestep_s / self.physics_substeps

    @property
    def soft_limit_m(self) -> float:
        """The guard's soft rail limit [m]: ``soft_rail_limit_m``, or by default 5 cm inside the
        end stops (at least half the travel) on the finite rail, ``inf`` on the unlimited one."""
        if self.soft_rail_limit_m is not None:
            return self.soft_rail_limit_m
        if self.rail != "finite":
            return math.inf
        half = self.rail_half_travel_m
        return max(half - SOFT_LIMIT_MARGIN_M, 0.5 * half)

    @property
    def friction_n(self) -> float:
        """The cart's Coulomb friction in the model [N] (scaled)."""
        return self.cart_friction_n * self.friction_scale

    @property
    def cart_damping_model_ns_m(self) -> float:
        """The cart's viscous damping in the model [N s/m] (scaled)."""
        return self.cart_damping_ns_m * self.damping_scale

    @property
    def pivot_damping_model_nms_rad(self) -> float:
        """The pivot's viscous damping in the model [N m s/rad] (scaled)."""
        return self.pivot_damping_nms_rad * self.damping_scale


@dataclass(frozen=True)
class SensorOptions(_Validated):
    """The measurement chain: position noise, encoders, velocity from counts, velocity noise,
    delay (in that order, :class:`ftsmc.envs.sensors.MeasurementChain`). Every piece off by
    default."""

    pole_counts_per_rev: int | None = None
    cart_counts_per_m: float | None = None
    velocity_from_counts: bool = False
    velocity_cutoff_hz: float | None = 50.0
    velocity_estimator: str = "lowpass"
    theta_noise_std_rad: float = 0.0
    theta_dot_noise_std_rad_s: float = 0.0
    x_noise_std_m: float = 0.0
    x_dot_noise_std_m_s: float = 0.0
    measurement_delay_steps: int = 0
    seed: int | None = None

    #: Names of the four noise options, in the observation's channel order.
    NOISE_NAMES = ("theta_noise_std_rad", "theta_dot_noise_std_rad_s", "x_noise_std_m",
                   "x_dot_noise_std_m_s")

    def __post_init__(self):
        s = self._set
        if self.pole_counts_per_rev is not None:
            s("pole_counts_per_rev", v.integer("pole_counts_per_rev", self.pole_counts_per_rev,
                                               low=1, high=LIMITS["pole_counts_per_rev"]))
        if self.cart_counts_per_m is not None:
            s("cart_counts_per_m", v.positive("cart_counts_per_m", self.cart_counts_per_m,
                                              high=LIMITS["cart_counts_per_m"]))
        v.boolean("velocity_from_counts", self.velocity_from_counts)
        if self.velocity_cutoff_hz is not None:
            s("velocity_cutoff_hz", v.positive("velocity_cutoff_hz", self.velocity_cutoff_hz,
                                               high=LIMITS["velocity_cutoff_hz"]))
        v.choice("velocity_estimator", self.velocity_estimator, VELOCITY_ESTIMATORS)
        for name in self.NOISE_NAMES:
            s(name, v.nonnegative(name, getattr(self, name), high=LIMITS[name]))
        s("measurement_delay_steps", v.integer(
            "measurement_delay_steps", self.measurement_delay_steps, low=0,
            high=LIMITS["measurement_delay_steps"]))
        if self.seed is not None:
            s("seed", v.integer("seed", self.seed, low=0, high=LIMITS["seed"]))

    @property
    def noise_std(self) -> tuple[float, float, float, float]:
        """Noise standard deviations of (theta, theta_dot, x, x_dot)."""
        return tuple(getattr(self, name) for name in self.NOISE_NAMES)

    @property
    def plain(self) -> bool:
        """True when the observation is the true state (every imperfection off)."""
        return (self.pole_counts_per_rev is None and self.cart_counts_per_m is None
                and not self.velocity_from_counts and not any(self.noise_std)
                and self.measurement_delay_steps == 0)


ForceSource = Callable[[float], float]


def _force(name: str, value: object) -> float | ForceSource:
    if callable(value):
        return value
    bound = LIMITS["disturbance_force_n"]
    return v.real(name, value, low=-bound, high=bound)


@dataclass(frozen=True)
class DisturbanceOptions(_Validated):
    """Disturbances: the paper's theta-channel ``d(t, theta, theta_dot, u)`` [rad/s^2] (a
    :func:`ftsmc.disturbances.make_disturbance` spec) and forces on the cart [N], at the pole's
    centre of mass [N] and about the hinge [N m], each a constant or ``f(t)``."""

    disturbance: Any = "none"
    disturbance_cart_force_n: float | ForceSource = 0.0
    disturbance_pole_force_n: float | ForceSource = 0.0
    disturbance_pole_torque_nm: float | ForceSource = 0.0

    FORCE_NAMES = ("disturbance_cart_force_n", "disturbance_pole_force_n",
                   "disturbance_pole_torque_nm")

    def __post_init__(self):
        from ftsmc.disturbances import make_disturbance

        make_disturbance(self.disturbance)  # validates the spec (raises naming it)
        for name in self.FORCE_NAMES:
            self._set(name, _force(name, getattr(self, name)))

    def source(self, name: str) -> ForceSource | None:
        """The force option ``name`` as ``f(t)``, ``None`` when it is identically zero."""
        value = getattr(self, name)
        if callable(value):
            return value
        return None if value == 0.0 else (lambda t, c=value: c)


@dataclass(frozen=True)
class EpisodeOptions(_Validated):
    """Initial state [rad, rad/s, m, m/s] and duration [s] (``None`` = never ends)."""

    theta0: float = 0.0
    theta_dot0: float = 0.0
    x0: float = 0.0
    x_dot0: float = 0.0
    duration_s: float | None = None

    def __post_init__(self):
        for name in ("theta0", "theta_dot0", "x0", "x_dot0"):
            bound = LIMITS[name]
            self._set(name, v.real(name, getattr(self, name), low=-bound, high=bound))
        if self.duration_s is not None:
            self._set("duration_s", v.positive("duration_s", self.duration_s,
                                               high=LIMITS["duration_s"]))

    @property
    def initial_state(self) -> tuple[float, float, float, float]:
        """(theta0, theta_dot0, x0, x_dot0)."""
        return self.theta0, self.theta_dot0, self.x0, self.x_dot0


_GROUPS = (RigOptions, SensorOptions, DisturbanceOptions, EpisodeOptions)


@dataclass(frozen=True)
class MujocoOptions:
    """Every option of the rig, in its four groups."""

    rig: RigOptions = RigOptions()
    sensors: SensorOptions = SensorOptions()
    disturbances: DisturbanceOptions = DisturbanceOptions()
    episode: EpisodeOptions = EpisodeOptions()

    def __post_init__(self):
        soft = self.rig.soft_limit_m
        if not abs(self.episode.x0) < soft:
            raise ConfigError("x0", f"|x0| < soft_rail_limit_m = {soft:g}", self.episode.x0)

    @classmethod
    def from_kwargs(cls, **plant_options: Any) -> MujocoOptions:
        """Route each ``plant_options`` keyword to its group; unknown names raise
        :class:`~ftsmc.errors.ConfigError` listing the valid ones."""
        unknown = sorted(set(plant_options) - set(option_names()))
        if unknown:
            raise ConfigError(", ".join(unknown), "an option of the MuJoCo rig ("
                              + ", ".join(option_names()) + ")", plant_options[unknown[0]])
        groups = []
        for group in _GROUPS:
            names = {f.name for f in fields(group)}
            groups.append(group(**{k: x for k, x in plant_options.items() if k in names}))
        return cls(*groups)

    def as_kwargs(self) -> dict[str, Any]:
        """The ``plant_options`` that rebuild these options."""
        out: dict[str, Any] = {}
        for group in (self.rig, self.sensors, self.disturbances, self.episode):
            out.update(group.as_dict())
        return out


def option_names() -> list[str]:
    """Every ``plant_options`` name of the rig, group by group in declaration order."""
    return [f.name for group in _GROUPS for f in fields(group)]


def option_defaults() -> dict[str, Any]:
    """Every option's default, by name."""
    return {f.name: f.default for group in _GROUPS for f in fields(group)}
