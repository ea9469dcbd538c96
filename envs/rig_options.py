"""The MuJoCo rig's options: frozen, validated dataclasses whose fields are ``plant_options``.

``ftsmc.envs.make("mujoco", **plant_options)`` hands every keyword to
:meth:`MujocoOptions.from_kwargs`, which routes it by name to one of four groups:

* :class:`RigOptions` -- what is built into the MuJoCo model and the guard: timing, integrator,
  rail, force and rate limits, friction, damping, armature, actuator lag, the TRUE plant's
  perturbation scales, the MJCF file;
* :class:`SensorOptions` -- the measurement chain (:mod:`ftsmc.envs.sensors`): encoders,
  velocity from counts, Gaussian noise, delay, and the noise seed;
* :class:`DisturbanceOptions` -- the paper's theta-channel disturbance and the forces on the cart
  and the pole;
* :class:`EpisodeOptions` -- the initial state and the run's duration.

Each option is declared once, as a field carrying its :class:`ftsmc.params.Param` (unit,
bounds, default, doc, hardware policy, whether Gymnasium's ``imperfections`` may set it); the
timing and guard options are the shared ones of :mod:`ftsmc.envs.plant_params`. The fields are
checked at construction (:func:`ftsmc.params.validate`); a violation raises
:class:`ftsmc.errors.ConfigError` naming the option, the constraint and the value. The scenario
schema (``plant_options`` of ``plant = "mujoco"``), ``docs/scenarios.md``, Gymnasium's
:data:`~ftsmc.envs.gym_env.IMPERFECTION_OPTIONS` and the hardware backend's option lists are
generated from these fields. Finite values have physical bounds (a mass scale of ``1e300`` or a
delay of ``10**13`` steps is a typo, not an experiment): :data:`LIMITS` lists the upper ones.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

from ftsmc.errors import ConfigError
from ftsmc.params import Options, param, params_of

from .plant_params import (
    CONTROL_TIMESTEP_S,
    DURATION_S,
    FORCE_LIMIT_N,
    NONFINITE,
    PHYSICS_SUBSTEPS,
    RATE_LIMIT_N_PER_S,
    SOFT_RAIL_LIMIT_M,
    THETA0,
    THETA_DOT0,
    VELOCITY_CUTOFF_HZ,
    VELOCITY_ESTIMATOR,
    X0,
    X_DOT0,
)

__all__ = ["GROUPS", "INTEGRATOR_NAMES", "LIMITS", "RAILS", "DisturbanceOptions",
           "EpisodeOptions", "MujocoOptions", "RigOptions", "SensorOptions"]

#: Rail variants: ``finite`` has end stops (joint limits) at +-rail_half_travel_m; ``unlimited``
#: has none (paper-faithful tracking, paper note 15).
RAILS: tuple[str, ...] = ("finite", "unlimited")
#: MuJoCo integrators offered, by their MJCF names (:data:`ftsmc.envs.rig_physics.INTEGRATORS`).
INTEGRATOR_NAMES: tuple[str, ...] = ("Euler", "implicit", "implicitfast", "RK4")
#: RigOptions fields whose default is the value written in the MJCF.
_FILE_VALUED = ("cart_friction_n", "cart_damping_ns_m", "pivot_damping_nms_rad")


@functools.lru_cache(maxsize=32)
def _file_values(model_xml: str | None) -> dict[str, float]:
    from .rig_file import xml_defaults  # loads MuJoCo: on first use, not at import

    return xml_defaults(model_xml)


#: Default distance [m] of the soft rail limit inside the end stop.
SOFT_LIMIT_MARGIN_M = 0.05


def _nonneg(default: float, doc: str, unit: str, high: float, **policy) -> float:
    return param(default, doc, unit, low=0.0, high=high, **policy)


def _scale(doc: str, low: float = 0.1, high: float = 10.0) -> float:
    # A factor on the TRUE plant (the controller keeps the nominal model): parameter error.
    return param(1.0, doc, low=low, high=high, hardware="neutral", hardware_value=1.0,
                 imperfection=True)


_FILE_VALUED_DOC = " (default: the MJCF file's)"
#: The rig's own physics: a simulation may change it, a rig cannot.
_RIG_OWN = {"hardware": "refused", "imperfection": True}
#: An imperfection that is off at zero, which is the physical rig.
_NEUTRAL_ZERO = {"hardware": "neutral", "hardware_value": 0.0, "imperfection": True}


@dataclass(frozen=True)
class RigOptions(Options):
    """The model and the guard (see :class:`ftsmc.envs.mujoco_rig.MujocoCartPendulum` for each
    option's meaning). ``None`` for ``soft_rail_limit_m`` resolves to
    :attr:`soft_limit_m`; ``model_xml`` replaces ``models/cart_pendulum.xml``."""

    control_timestep_s: float = CONTROL_TIMESTEP_S.field()
    physics_substeps: int = PHYSICS_SUBSTEPS.field()
    integrator: str = param("Euler", "MuJoCo integrator", kind="choice",
                            options=INTEGRATOR_NAMES, hardware="refused",
                            hardware_reason="there is no integrator on a rig")
    rail: str = param("finite", "rail model", kind="choice", options=RAILS, hardware="neutral",
                      hardware_value="finite")
    rail_half_travel_m: float = param(0.5, "half travel to the end stops", "m", low=0.05,
                                      high=10.0, hardware="refused", hardware_reason="the rail "
                                      "is the rig's (calibration limits.end_stop_m)")
    soft_rail_limit_m: float | None = SOFT_RAIL_LIMIT_M.field()
    force_limit_n: float = FORCE_LIMIT_N.field()
    rate_limit_n_per_s: float = RATE_LIMIT_N_PER_S.field()
    nonfinite: str = NONFINITE.field()
    cart_friction_n: float | None = _nonneg(
        None, "cart Coulomb friction" + _FILE_VALUED_DOC, "N", 100.0, optional=True,
        hardware_reason="friction is the rig's own", **_RIG_OWN)
    cart_damping_ns_m: float | None = _nonneg(
        None, "cart viscous damping" + _FILE_VALUED_DOC, "N s/m", 1e3, optional=True,
        hardware_reason="damping is the rig's own", **_RIG_OWN)
    pivot_damping_nms_rad: float | None = _nonneg(
        None, "pivot viscous damping" + _FILE_VALUED_DOC, "N m s/rad", 10.0, optional=True,
        hardware_reason="damping is the rig's own", **_RIG_OWN)
    cart_armature_kg: float = _nonneg(0.0, "cart armature (motor inertia)", "kg", 100.0,
                                      hardware_reason="inertia is the rig's own", **_RIG_OWN)
    pivot_armature_kgm2: float = _nonneg(0.0, "pivot armature", "kg m^2", 10.0,
                                         hardware_reason="inertia is the rig's own", **_RIG_OWN)
    actuator_time_constant_s: float = _nonneg(0.0, "first-order actuator lag", "s", 1.0,
                                              hardware="neutral", hardware_value=0.0,
                                              imperfection=True)
    cart_mass_scale: float = _scale("cart mass factor")
    pole_mass_scale: float = _scale("pole mass factor")
    pole_length_scale: float = _scale("pole length factor")
    friction_scale: float = _scale("friction factor", 0.0, 100.0)
    damping_scale: float = _scale("damping factor", 0.0, 100.0)
    scene: bool = param(False, "add the floor, lights and sky of the viewer", kind="boolean",
                        hardware="neutral", hardware_value=False)
    model_xml: str | None = param(None, "MJCF file replacing models/cart_pendulum.xml",
                                  kind="text", optional=True)

    def __post_init__(self):
        if isinstance(self.model_xml, os.PathLike):
            self._set("model_xml", os.fspath(self.model_xml))
        super().__post_init__()

    def check(self):
        s = self._set
        half = self.rail_half_travel_m
        soft = self.soft_rail_limit_m
        if soft is not None and self.rail == "finite" and not soft < half:
            raise ConfigError("soft_rail_limit_m",
                              f"soft_rail_limit_m < rail_half_travel_m = {half:g}", soft)
        if self.model_xml is not None:
            path = os.fspath(self.model_xml)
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
class SensorOptions(Options):
    """The measurement chain: position noise, encoders, velocity from counts, velocity noise,
    delay (in that order, :class:`ftsmc.envs.sensors.MeasurementChain`). Every piece off by
    default."""

    pole_counts_per_rev: int | None = param(
        None, "pole encoder resolution (none: exact)", "counts/rev", kind="integer", low=4,
        high=2**24, optional=True, imperfection=True, hardware="refused",
        hardware_reason="encoder resolutions come from the calibration")
    # Counts per metre need not be whole (a belt pulley: counts/rev over pi d).
    cart_counts_per_m: float | None = param(
        None, "cart encoder resolution (none: exact)", "counts/m", low=10.0, high=1e9,
        optional=True, imperfection=True, hardware="refused",
        hardware_reason="encoder resolutions come from the calibration")
    velocity_from_counts: bool = param(
        False, "velocities differentiated from the counts", kind="boolean", imperfection=True,
        hardware="neutral", hardware_value=True)
    velocity_cutoff_hz: float | None = VELOCITY_CUTOFF_HZ.field()
    velocity_estimator: str = VELOCITY_ESTIMATOR.field()
    theta_noise_std_rad: float = _nonneg(0.0, "pole angle noise std", "rad", 1.0,
                                         **_NEUTRAL_ZERO)
    theta_dot_noise_std_rad_s: float = _nonneg(0.0, "pole rate noise std", "rad/s", 10.0,
                                               **_NEUTRAL_ZERO)
    x_noise_std_m: float = _nonneg(0.0, "cart position noise std", "m", 1.0, **_NEUTRAL_ZERO)
    x_dot_noise_std_m_s: float = _nonneg(0.0, "cart velocity noise std", "m/s", 10.0,
                                         **_NEUTRAL_ZERO)
    measurement_delay_steps: int = param(
        0, "measurement delay", "control periods", kind="integer", low=0, high=1000,
        imperfection=True, hardware="neutral", hardware_value=0)
    seed: int | None = param(
        None, "seed of the sensor noise (default: the scenario's)", kind="integer", low=0,
        high=2**63 - 1, optional=True, hardware="refused",
        hardware_reason="a rig has no random generator to seed")

    #: Names of the four noise options, in the observation's channel order.
    NOISE_NAMES = ("theta_noise_std_rad", "theta_dot_noise_std_rad_s", "x_noise_std_m",
                   "x_dot_noise_std_m_s")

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


def _force(doc: str, unit: str) -> float:
    return param(0.0, doc, unit, low=-1e3, high=1e3, allow_callable=True, **_NEUTRAL_ZERO)


@dataclass(frozen=True)
class DisturbanceOptions(Options):
    """Disturbances: the paper's theta-channel ``d(t, theta, theta_dot, u)`` [rad/s^2] (a
    :func:`ftsmc.disturbances.make_disturbance` spec) and forces on the cart [N], at the pole's
    centre of mass [N] and about the hinge [N m], each a constant or ``f(t)`` (library only)."""

    disturbance: Any = param("none", "matched disturbance (see below)", kind="disturbance",
                             imperfection=True, hardware="neutral", hardware_value="none")
    disturbance_cart_force_n: float | ForceSource = _force("disturbance gain on the cart", "N")
    disturbance_pole_force_n: float | ForceSource = _force("disturbance gain at the pole tip",
                                                           "N")
    disturbance_pole_torque_nm: float | ForceSource = _force("disturbance gain at the pivot",
                                                             "N m")

    FORCE_NAMES = ("disturbance_cart_force_n", "disturbance_pole_force_n",
                   "disturbance_pole_torque_nm")

    def source(self, name: str) -> ForceSource | None:
        """The force option ``name`` as ``f(t)``, ``None`` when it is identically zero."""
        value = getattr(self, name)
        if callable(value):
            return value
        return None if value == 0.0 else (lambda t, c=value: c)


@dataclass(frozen=True)
class EpisodeOptions(Options):
    """Initial state [rad, rad/s, m, m/s] and duration [s] (``None`` = never ends)."""

    theta0: float = THETA0.field()
    theta_dot0: float = THETA_DOT0.field()
    x0: float = X0.field()
    x_dot0: float = X_DOT0.field()
    duration_s: float | None = DURATION_S.field()

    @property
    def initial_state(self) -> tuple[float, float, float, float]:
        """(theta0, theta_dot0, x0, x_dot0)."""
        return self.theta0, self.theta_dot0, self.x0, self.x_dot0


#: The four option groups, in the order their fields are listed.
GROUPS = (RigOptions, SensorOptions, DisturbanceOptions, EpisodeOptions)
_GROUPS = GROUPS
#: Upper bound of every bounded option, in the option's unit (from the declarations).
LIMITS: dict[str, float] = {name: spec.high for group in GROUPS
                            for name, spec in params_of(group).items() if spec.high < math.inf}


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
