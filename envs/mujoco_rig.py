"""The MuJoCo cart-pendulum rig: ``models/cart_pendulum.xml`` behind the plant interface.

:class:`MujocoCartPendulum` is a :class:`dm_env.Environment` with exactly the interface of
:mod:`envs.interface`; the hardware adapter is the other implementation of it, and the two share
:mod:`envs.sensors` (measurement chain) and :mod:`envs.safety` (the guard in front of the motor).

Observation (the state at ``env.time``; with imperfections on, as the rig would measure it):

============  ======  =============  ========================================================
name          unit    range          MJCF element
============  ======  =============  ========================================================
``theta``     rad     unbounded      ``joint hinge`` (``qpos``), sensor ``theta``
``theta_dot`` rad/s   unbounded      ``joint hinge`` (``qvel``), sensor ``theta_dot``
``x``         m       +-half travel  ``joint slider`` (``qpos``), sensor ``x``
``x_dot``     m/s     unbounded      ``joint slider`` (``qvel``), sensor ``x_dot``
============  ======  =============  ========================================================

Action: ``force_n`` [N], shape ``(1,)``, in ``[-force_limit_n, force_limit_n]``, through
:class:`envs.safety.SafetyGuard` to ``actuator force`` (a ``motor`` on ``slider``, gear 1).

The state is read from ``qpos``/``qvel`` after :func:`mujoco.mj_step`, not from
``sensordata``: ``mj_step`` evaluates sensors *before* it integrates, so ``sensordata`` holds the
state one physics step earlier than ``data.time``.

Model variants (rail, parameters, friction, actuator lag) are built with :class:`mujoco.MjSpec`
from the same XML (:func:`rig_spec`), never from copied files. The hot path uses the raw
``mujoco.MjModel``/``MjData`` with addresses looked up by name once; :attr:`MujocoCartPendulum.
physics` gives dm_control's named view (``env.physics.named.data.qpos['slider']``) of the same
data. MuJoCo warnings raise :class:`MujocoWarningError`, a dm_control ``PhysicsError``.
"""

from __future__ import annotations

import math
import statistics
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import dm_env
import mujoco
import numpy as np
from dm_control.rl.control import PhysicsError

import models
from ftsmc.disturbances import NoDisturbance, make_disturbance
from ftsmc.errors import ConfigError
from ftsmc.models import CartPoleParameters

from .interface import (
    cart_pole_observation_spec,
    command_from_action,
    force_action_spec,
    validate_timing,
)
from .safety import SafetyGuard, UnsafeCommandError
from .sensors import CountsVelocityEstimator, DelayLine, EncoderQuantizer, MeasurementNoise

__all__ = [
    "INTEGRATORS",
    "RAILS",
    "MujocoCartPendulum",
    "MujocoWarningError",
    "benchmark_step_rates",
    "rig_model",
    "rig_spec",
    "xml_defaults",
]

#: Rail variants: ``finite`` has end stops (joint limits) at +-rail_half_travel_m; ``unlimited``
#: has none (paper-faithful tracking, paper note 15).
RAILS: tuple[str, ...] = ("finite", "unlimited")
#: MuJoCo integrators offered, by their MJCF names.
INTEGRATORS: dict[str, mujoco.mjtIntegrator] = {
    "Euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "RK4": mujoco.mjtIntegrator.mjINT_RK4,
}
#: Half-length [m] of the visual rail of the unlimited variant (the joint itself is unlimited).
_UNLIMITED_RAIL_VISUAL_HALF_LENGTH_M = 50.0
#: Default distance [m] of the soft rail limit inside the end stop.
_SOFT_LIMIT_MARGIN_M = 0.05
_WARNING_NAMES = tuple(mujoco.mjtWarning(i).name for i in range(mujoco.mjtWarning.mjNWARNING))


class MujocoWarningError(PhysicsError):
    """MuJoCo raised a warning (divergence, bad control, full buffers); the message names it."""


# -- model ----------------------------------------------------------------------------------


def rig_spec(
    *,
    scene: bool = False,
    rail: str = "finite",
    rail_half_travel_m: float | None = None,
    params: CartPoleParameters | None = None,
    force_limit_n: float | None = None,
    cart_friction_n: float | None = None,
    cart_damping_ns_m: float | None = None,
    pivot_damping_nms_rad: float | None = None,
    cart_armature_kg: float | None = None,
    pivot_armature_kgm2: float | None = None,
    actuator_time_constant_s: float = 0.0,
    timestep_s: float | None = None,
    integrator: str | None = None,
    model_xml: str | None = None,
) -> mujoco.MjSpec:
    """The rig as an :class:`mujoco.MjSpec`, varied from ``models/cart_pendulum.xml``.

    Every argument left ``None`` keeps the XML's value. Values are not validated here
    (:class:`MujocoCartPendulum` does that); MuJoCo rejects impossible ones when compiling.

    Parameters
    ----------
    scene : bool
        Start from ``scene.xml`` (floor, light, cameras) instead of the bare rig.
    rail : {"finite", "unlimited"}
        ``unlimited`` removes the slider's range, the end stops and their posts, and stretches
        the visual rail to +-50 m.
    rail_half_travel_m : float, optional
        Travel of the cart centre on either side of 0 [m] (finite rail); the end stops and posts
        move with it.
    params : ftsmc.models.CartPoleParameters, optional
        Masses [kg], full pole length [m] and gravity [m/s^2]. The pole stays a uniform rod: its
        centre of mass is set to ``l/2``, its inertia to ``m l^2 / 12`` (axial ``m r^2 / 2``),
        its geom to length ``l``; the cart's inertia is scaled with its mass.
    force_limit_n : float, optional
        ``ctrlrange`` and ``forcerange`` of the motor [N]; ``inf`` removes both limits.
    cart_friction_n, cart_damping_ns_m, pivot_damping_nms_rad : float, optional
        Slider ``frictionloss`` [N] and ``damping`` [N s/m], hinge ``damping`` [N m s/rad].
    cart_armature_kg, pivot_armature_kgm2 : float, optional
        Reflected rotor inertia on the slider [kg] and on the hinge [kg m^2].
    actuator_time_constant_s : float
        First-order lag of the force [s] (MuJoCo ``dyntype="filterexact"``); 0 = none.
    timestep_s : float, optional
        Physics time step [s].
    integrator : str, optional
        One of :data:`INTEGRATORS`.
    model_xml : str, optional
        Path of an MJCF that replaces ``cart_pendulum.xml`` (same element names), e.g. the
        calibrated rig ``ftsmc identify`` writes; not with ``scene``.
    """
    if rail not in RAILS:
        raise ConfigError("rail", f"one of {RAILS}", rail)
    if model_xml is not None:
        spec = _model_file_spec(model_xml, scene)
    else:
        spec = mujoco.MjSpec.from_file(str(models.model_path(models.SCENE_XML if scene else
                                                             models.CART_PENDULUM_XML)))
    # The rig's geoms never collide (contype 0); skipping collision detection altogether saves
    # time on every step without changing the dynamics.
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    if timestep_s is not None:
        spec.option.timestep = timestep_s
    if integrator is not None:
        spec.option.integrator = INTEGRATORS[integrator]
    if params is not None:
        _set_parameters(spec, params)
    _set_rail(spec, rail, rail_half_travel_m)

    slider, hinge = spec.joint("slider"), spec.joint("hinge")
    if cart_friction_n is not None:
        slider.frictionloss = cart_friction_n
    if cart_damping_ns_m is not None:
        slider.damping = [cart_damping_ns_m, 0.0, 0.0]
    if pivot_damping_nms_rad is not None:
        hinge.damping = [pivot_damping_nms_rad, 0.0, 0.0]
    if cart_armature_kg is not None:
        slider.armature = cart_armature_kg
    if pivot_armature_kgm2 is not None:
        hinge.armature = pivot_armature_kgm2

    motor = spec.actuator("force")
    if force_limit_n is not None:
        if math.isinf(force_limit_n):
            motor.ctrllimited = motor.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
        else:
            motor.ctrlrange = [-force_limit_n, force_limit_n]
            motor.forcerange = [-force_limit_n, force_limit_n]
    if actuator_time_constant_s > 0.0:
        # Exact discretisation of force' = (ctrl - force) / tau over each physics step.
        motor.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
        motor.dynprm[0] = actuator_time_constant_s
    return spec


def _model_file_spec(model_xml, scene: bool) -> mujoco.MjSpec:
    """The spec of a replacement rig MJCF, checked for the elements the environment uses."""
    if scene:
        raise ConfigError("model_xml", "no scene=True (the scene includes the stock rig)",
                          model_xml)
    if not isinstance(model_xml, (str, Path)) or not Path(model_xml).is_file():
        raise ConfigError("model_xml", "the path of an existing MJCF file", model_xml)
    try:
        spec = mujoco.MjSpec.from_file(str(model_xml))
    except ValueError as exc:
        raise ConfigError("model_xml", "a valid MJCF file", f"{model_xml} ({exc})") from None
    for kind, name in (("body", "cart"), ("body", "pole"), ("geom", "pole"),
                       ("geom", "rail"), ("joint", "slider"), ("joint", "hinge"),
                       ("actuator", "force")):
        if getattr(spec, kind)(name) is None:
            raise ConfigError("model_xml", f"an MJCF with {kind} {name!r} like "
                              "models/cart_pendulum.xml", model_xml)
    return spec


def _file_values(spec: mujoco.MjSpec) -> dict[str, float]:
    """Masses, full pole length (twice the centre of mass), friction and damping of a spec."""
    slider, hinge = spec.joint("slider"), spec.joint("hinge")
    return {"cart_mass_kg": float(spec.body("cart").mass),
            "pole_mass_kg": float(spec.body("pole").mass),
            "pole_length_m": 2.0 * float(spec.body("pole").ipos[2]),
            "cart_friction_n": float(slider.frictionloss),
            "cart_damping_ns_m": float(slider.damping[0]),
            "pivot_damping_nms_rad": float(hinge.damping[0])}


def rig_model(**options) -> mujoco.MjModel:
    """The compiled :func:`rig_spec` (same keyword options)."""
    return rig_spec(**options).compile()


def _set_parameters(spec: mujoco.MjSpec, p: CartPoleParameters) -> None:
    spec.option.gravity = [0.0, 0.0, -p.gravity_m_s2]
    cart = spec.body("cart")
    cart.inertia = np.asarray(cart.inertia) * (p.cart_mass_kg / cart.mass)
    cart.mass = p.cart_mass_kg
    m, length = p.pole_mass_kg, p.pole_length_m
    pole, rod = spec.body("pole"), spec.geom("pole")
    radius = rod.size[0]
    pole.mass = m
    pole.ipos = [0.0, 0.0, 0.5 * length]
    transverse = m * length * length / 12.0
    pole.inertia = [transverse, transverse, 0.5 * m * radius * radius]
    rod.fromto = [0.0, 0.0, 0.0, 0.0, 0.0, length]


def _set_rail(spec: mujoco.MjSpec, rail: str, half_travel_m: float | None) -> None:
    slider = spec.joint("slider")
    xml_half_travel = float(slider.range[1])
    side_geoms = ("end_stop_left", "end_stop_right", "post_left", "post_right")
    rail_geom = spec.geom("rail")
    if rail == "unlimited":
        slider.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        for name in side_geoms:
            spec.delete(spec.geom(name))
        h = _UNLIMITED_RAIL_VISUAL_HALF_LENGTH_M
        fromto = np.asarray(rail_geom.fromto, dtype=float)
        fromto[0], fromto[3] = -h, h
        rail_geom.fromto = fromto
        return
    slider.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    if half_travel_m is None:
        return
    slider.range = [-half_travel_m, half_travel_m]
    shift = half_travel_m - xml_half_travel
    # Keep every rail element at its distance from the end of travel.
    for name in side_geoms:
        geom = spec.geom(name)
        if "post" in name:
            fromto = np.asarray(geom.fromto, dtype=float)
            fromto[[0, 3]] += math.copysign(shift, fromto[0])
            geom.fromto = fromto
        else:
            pos = np.asarray(geom.pos, dtype=float)
            pos[0] += math.copysign(shift, pos[0])
            geom.pos = pos
    fromto = np.asarray(rail_geom.fromto, dtype=float)
    fromto[0] -= shift
    fromto[3] += shift
    rail_geom.fromto = fromto


def xml_defaults() -> dict[str, float]:
    """Friction and damping written in ``cart_pendulum.xml`` (the constructor's defaults)."""
    m = mujoco.MjModel.from_xml_path(str(models.model_path()))
    slider = m.joint("slider").dofadr[0]
    hinge = m.joint("hinge").dofadr[0]
    return {
        "cart_friction_n": float(m.dof_frictionloss[slider]),
        "cart_damping_ns_m": float(m.dof_damping[slider]),
        "pivot_damping_nms_rad": float(m.dof_damping[hinge]),
        "force_limit_n": float(m.actuator_forcerange[0, 1]),
        "rail_half_travel_m": float(m.jnt_range[m.joint("slider").id, 1]),
    }


# -- validation -----------------------------------------------------------------------------


def _number(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ConfigError(name, "a real number", value)
    return float(value)


def _finite(name: str, value) -> float:
    v = _number(name, value)
    if not math.isfinite(v):
        raise ConfigError(name, f"-inf < {name} < inf", value)
    return v


def _positive(name: str, value, allow_inf: bool = False) -> float:
    v = _number(name, value)
    if not (v > 0 and (allow_inf or math.isfinite(v))):
        raise ConfigError(name, f"0 < {name} <{'=' if allow_inf else ''} inf", value)
    return v


def _non_negative(name: str, value) -> float:
    v = _number(name, value)
    if not (math.isfinite(v) and v >= 0):
        raise ConfigError(name, f"0 <= {name} < inf", value)
    return v


def _force_source(name: str, value) -> Callable[[float], float] | None:
    """A disturbance option as ``f(t)``, or ``None`` when it is identically zero."""
    if callable(value):
        return value
    v = _finite(name, value)
    if v == 0.0:
        return None
    return lambda t, v=v: v


# -- measurement ----------------------------------------------------------------------------


def _observation(sample) -> dict[str, np.float64]:
    theta, theta_dot, x, x_dot = sample
    return {"theta": np.float64(theta), "theta_dot": np.float64(theta_dot),
            "x": np.float64(x), "x_dot": np.float64(x_dot)}


class _Measurement:
    """True state -> what the rig's sensors report, in this order: position noise, encoder
    quantisation, velocity (the engine's or estimated from the measured positions), velocity
    noise, delay. All pieces come from :mod:`envs.sensors`, shared with the hardware adapter."""

    def __init__(self, dt_s: float, *, pole_counts_per_rev, cart_counts_per_m,
                 velocity_from_counts, velocity_cutoff_hz, noise_std, seed, delay_steps):
        self.pole_encoder = None if pole_counts_per_rev is None else EncoderQuantizer.rotary(
            pole_counts_per_rev, name="pole_counts_per_rev")
        self.cart_encoder = None if cart_counts_per_m is None else EncoderQuantizer.linear(
            cart_counts_per_m, name="cart_counts_per_m")
        if not isinstance(velocity_from_counts, bool):
            raise ConfigError("velocity_from_counts", "True or False", velocity_from_counts)
        self.velocity_estimators = None
        if velocity_from_counts:
            self.velocity_estimators = (CountsVelocityEstimator(dt_s, velocity_cutoff_hz),
                                        CountsVelocityEstimator(dt_s, velocity_cutoff_hz))
        elif velocity_cutoff_hz is not None:
            _positive("velocity_cutoff_hz", velocity_cutoff_hz)
        self.noise = MeasurementNoise(
            noise_std, rng=np.random.default_rng(seed),
            names=("theta_noise_std_rad", "theta_dot_noise_std_rad_s", "x_noise_std_m",
                   "x_dot_noise_std_m_s"),
        )
        self.delay = DelayLine(delay_steps)
        #: True when the observation is the true state (every imperfection off).
        self.plain = (self.pole_encoder is None and self.cart_encoder is None
                      and self.velocity_estimators is None and not self.noise.active
                      and self.delay.steps == 0)

    def reset(self, theta, theta_dot, x, x_dot) -> tuple[float, float, float, float]:
        """Measurement of the initial state; the estimators and the delay line start there."""
        return self._measure(theta, theta_dot, x, x_dot, reset=True)

    def measure(self, theta, theta_dot, x, x_dot) -> tuple[float, float, float, float]:
        """Measurement of the state after one more control period."""
        return self._measure(theta, theta_dot, x, x_dot, reset=False)

    def _measure(self, theta, theta_dot, x, x_dot, reset):
        if self.noise.active:
            n = self.noise.sample()
            theta += n[0]
            x += n[2]
        if self.pole_encoder is not None:
            theta = self.pole_encoder.quantize(theta)
        if self.cart_encoder is not None:
            x = self.cart_encoder.quantize(x)
        if self.velocity_estimators is not None:
            est_theta, est_x = self.velocity_estimators
            if reset:
                est_theta.reset(theta, theta_dot)
                est_x.reset(x, x_dot)
            else:
                theta_dot = est_theta.update(theta)
                x_dot = est_x.update(x)
        if self.noise.active:
            theta_dot += n[1]
            x_dot += n[3]
        sample = (theta, theta_dot, x, x_dot)
        if reset:
            self.delay.reset(sample)
            return sample
        return self.delay.push(sample)


# -- environment ----------------------------------------------------------------------------


class MujocoCartPendulum(dm_env.Environment):
    """Cart-inverted pendulum simulated by MuJoCo (see :mod:`envs.interface`).

    All options are keywords; every one is validated at construction and a violation raises
    :class:`ftsmc.errors.ConfigError` naming the option, the constraint and the value. Every
    imperfection is off by default.

    Parameters
    ----------
    control_timestep_s : float
        Control period [s] (default 1 ms); the action is held over it (zero-order hold).
    physics_substeps : int
        MuJoCo steps per control period (>= 1); the physics step is their quotient.
    integrator : str
        MuJoCo integrator, one of :data:`INTEGRATORS` (default ``"Euler"``, semi-implicit with
        implicit damping: ~3 us/step here, RK4 costs ~4x).
    rail : {"finite", "unlimited"}
        ``finite``: end stops (slider joint limits) at +-``rail_half_travel_m``; ``unlimited``:
        no end stops and no soft limit (paper-faithful tracking, paper note 15).
    rail_half_travel_m : float
        Cart-centre travel either side of the rail centre [m] (default 0.5).
    soft_rail_limit_m : float or None
        The guard stops the run (zero force) once ``|x|`` exceeds it [m]. ``None``:
        ``rail_half_travel_m - 0.05`` on the finite rail, ``inf`` on the unlimited one. Must lie
        inside the end stops.
    force_limit_n : float
        Motor force limit [N] (default 20, README): action bounds, guard clamp, ``ctrlrange`` and
        ``forcerange``. ``inf`` = no limit (not a rig; for paper-faithful runs only).
    rate_limit_n_per_s : float
        Guard limit on the rate of change of the force [N/s] (default ``inf`` = none).
    nonfinite : {"raise", "stop"}
        What the guard does with a NaN/inf command (never sent either way): raise
        :class:`envs.safety.UnsafeCommandError`, or stop the run with zero force.
    cart_friction_n : float or None
        Coulomb friction of the cart (slider ``frictionloss``) [N] (default ``None``: the model
        file's, 0.1 in ``cart_pendulum.xml``).
    cart_damping_ns_m : float or None
        Viscous damping of the cart [N s/m] (default ``None``: the file's, 0.1).
    pivot_damping_nms_rad : float or None
        Viscous damping of the pivot [N m s/rad] (default ``None``: the file's, 1e-4).
    cart_armature_kg, pivot_armature_kgm2 : float
        Reflected rotor inertia on the slider [kg] and the hinge [kg m^2] (default 0 = off).
    theta0, theta_dot0, x0, x_dot0 : float
        Initial state [rad, rad/s, m, m/s]; default upright at rest with the cart centred,
        like every backend's conformance setup (a real rig starts hanging: ``theta0 = pi``).
    duration_s : float or None
        The run ends (``StepType.LAST``, "duration reached") at this time [s]; ``None`` = never.
    seed : int or None
        Seed of the measurement-noise generator (bit-for-bit reproducible observations).
    pole_counts_per_rev : int or None
        Pole encoder counts per revolution (after quadrature); ``None`` = no quantisation.
    cart_counts_per_m : float or None
        Cart encoder counts per metre; ``None`` = no quantisation.
    velocity_from_counts : bool
        Estimate ``theta_dot`` and ``x_dot`` from the measured positions with
        :class:`envs.sensors.CountsVelocityEstimator` (as the hardware adapter does) instead of
        reporting the engine's velocities.
    velocity_cutoff_hz : float or None
        Low-pass cut-off of that estimator [Hz] (default 50); ``None`` = raw backward difference.
    theta_noise_std_rad, theta_dot_noise_std_rad_s, x_noise_std_m, x_dot_noise_std_m_s : float
        Standard deviations of additive Gaussian measurement noise (default 0). Position noise is
        added before quantisation, velocity noise after the velocity estimate.
    measurement_delay_steps : int
        The observation at step ``n`` is the measurement of step ``n - k`` (default 0).
    actuator_time_constant_s : float
        First-order lag of the motor force [s] (default 0 = none), integrated by MuJoCo.
    cart_mass_scale, pole_mass_scale, pole_length_scale : float
        Perturbation factors of the TRUE plant against the paper's nominal parameters (default 1);
        the model is rebuilt so the pole stays a uniform rod (inertia consistent).
    friction_scale, damping_scale : float
        Factors on the cart's Coulomb friction and on both viscous dampings (default 1).
    disturbance : str, dict, list or ftsmc.disturbances.Disturbance
        The paper's additive disturbance ``d(t, theta, theta_dot, u)`` of the theta channel
        [rad/s^2] (``ftsmc.disturbances.make_disturbance`` spec, default ``"none"``). Applied as
        the hinge torque that adds exactly ``d`` to theta'' (cart free), so it matches
        :class:`envs.analytic.ReducedPendulumPlant`; evaluated at every physics step.
    disturbance_cart_force_n : float or callable
        Force on the cart along +x [N] (``qfrc_applied`` on the slider), constant or ``f(t)``.
    disturbance_pole_force_n : float or callable
        Horizontal force along +x at the pole's centre of mass [N] (``xfrc_applied``).
    disturbance_pole_torque_nm : float or callable
        Torque about the hinge, positive toward +theta [N m] (``qfrc_applied`` on the hinge).
    scene : bool
        Build from ``scene.xml`` (floor, light, cameras: for rendering); same dynamics.
    model_xml : str or None
        Path of an MJCF replacing ``models/cart_pendulum.xml`` (a calibrated rig written by
        ``ftsmc identify``): its masses, pole length, friction and damping are the TRUE plant's,
        which the scale factors and the friction/damping options still change.

    Attributes
    ----------
    time : float
        Time of the latest observation [s].
    stop_reason : str or None
        Why the run ended (safety stop, duration, MuJoCo warning), else ``None``.
    guard : envs.safety.SafetyGuard
        The guard every command passes; ``guard.counters`` counts its interventions.
    params : ftsmc.models.CartPoleParameters
        The TRUE (possibly perturbed) physical parameters of the simulated plant.
    nominal_params : ftsmc.models.CartPoleParameters
        The paper's parameters the perturbation scales refer to (what a controller believes).
    mj_model, mj_data : mujoco.MjModel, mujoco.MjData
        The engine's model and data.
    """

    def __init__(
        self,
        *,
        control_timestep_s: float = 1e-3,
        physics_substeps: int = 1,
        integrator: str = "Euler",
        rail: str = "finite",
        rail_half_travel_m: float = 0.5,
        soft_rail_limit_m: float | None = None,
        force_limit_n: float = 20.0,
        rate_limit_n_per_s: float = math.inf,
        nonfinite: str = "raise",
        cart_friction_n: float | None = None,
        cart_damping_ns_m: float | None = None,
        pivot_damping_nms_rad: float | None = None,
        cart_armature_kg: float = 0.0,
        pivot_armature_kgm2: float = 0.0,
        theta0: float = 0.0,
        theta_dot0: float = 0.0,
        x0: float = 0.0,
        x_dot0: float = 0.0,
        duration_s: float | None = None,
        seed: int | None = None,
        pole_counts_per_rev: int | None = None,
        cart_counts_per_m: float | None = None,
        velocity_from_counts: bool = False,
        velocity_cutoff_hz: float | None = 50.0,
        theta_noise_std_rad: float = 0.0,
        theta_dot_noise_std_rad_s: float = 0.0,
        x_noise_std_m: float = 0.0,
        x_dot_noise_std_m_s: float = 0.0,
        measurement_delay_steps: int = 0,
        actuator_time_constant_s: float = 0.0,
        cart_mass_scale: float = 1.0,
        pole_mass_scale: float = 1.0,
        pole_length_scale: float = 1.0,
        friction_scale: float = 1.0,
        damping_scale: float = 1.0,
        disturbance="none",
        disturbance_cart_force_n: float | Callable[[float], float] = 0.0,
        disturbance_pole_force_n: float | Callable[[float], float] = 0.0,
        disturbance_pole_torque_nm: float | Callable[[float], float] = 0.0,
        scene: bool = False,
        model_xml: str | None = None,
    ):
        # -- timing
        self._dt, self._substeps, self._h = validate_timing(control_timestep_s, physics_substeps)
        if integrator not in INTEGRATORS:
            raise ConfigError("integrator", f"one of {tuple(INTEGRATORS)}", integrator)
        self._duration = None if duration_s is None else _positive("duration_s", duration_s)
        # Steps are counted, not times accumulated, so the run ends on the right step.
        self._max_steps = (
            2**62 if self._duration is None
            else max(1, math.ceil(self._duration / self._dt - 1e-9))
        )

        # -- rail, guard
        if rail not in RAILS:
            raise ConfigError("rail", f"one of {RAILS}", rail)
        self.rail = rail
        half_travel = _positive("rail_half_travel_m", rail_half_travel_m)
        if soft_rail_limit_m is None:
            soft = max(half_travel - _SOFT_LIMIT_MARGIN_M, 0.5 * half_travel) \
                if rail == "finite" else math.inf
        else:
            soft = _positive("soft_rail_limit_m", soft_rail_limit_m, allow_inf=True)
        if rail == "finite" and not soft < half_travel:
            raise ConfigError(
                "soft_rail_limit_m", f"soft_rail_limit_m < rail_half_travel_m = {half_travel:g}",
                soft_rail_limit_m,
            )
        self.force_limit_n = _positive("force_limit_n", force_limit_n, allow_inf=True)
        self.guard = SafetyGuard(
            force_limit_n=self.force_limit_n,
            rate_limit_n_per_s=_positive("rate_limit_n_per_s", rate_limit_n_per_s,
                                         allow_inf=True),
            control_timestep_s=self._dt,
            soft_rail_limit_m=soft,
            nonfinite=nonfinite,
        )

        # -- plant parameters (TRUE plant = nominal x perturbation)
        nominal = self.nominal_params = CartPoleParameters()
        # The model file's own values (the stock file's are the paper's and README's).
        base = _file_values(_model_file_spec(model_xml, bool(scene))) if model_xml is not None \
            else {"cart_mass_kg": nominal.cart_mass_kg, "pole_mass_kg": nominal.pole_mass_kg,
                  "pole_length_m": nominal.pole_length_m, **xml_defaults()}
        self.params = CartPoleParameters(
            cart_mass_kg=base["cart_mass_kg"] * _positive("cart_mass_scale", cart_mass_scale),
            pole_mass_kg=base["pole_mass_kg"] * _positive("pole_mass_scale", pole_mass_scale),
            pole_length_m=base["pole_length_m"] * _positive("pole_length_scale",
                                                            pole_length_scale),
            gravity_m_s2=nominal.gravity_m_s2,
        )

        def own(name, value):
            return base[name] if value is None else _non_negative(name, value)

        friction = own("cart_friction_n", cart_friction_n) * _non_negative(
            "friction_scale", friction_scale)
        damping_scale = _non_negative("damping_scale", damping_scale)
        cart_damping = own("cart_damping_ns_m", cart_damping_ns_m) * damping_scale
        pivot_damping = own("pivot_damping_nms_rad", pivot_damping_nms_rad) * damping_scale
        cart_armature = _non_negative("cart_armature_kg", cart_armature_kg)
        pivot_armature = _non_negative("pivot_armature_kgm2", pivot_armature_kgm2)
        tau = _non_negative("actuator_time_constant_s", actuator_time_constant_s)

        # -- initial state
        self._initial = tuple(
            _finite(name, v) for name, v in
            (("theta0", theta0), ("theta_dot0", theta_dot0), ("x0", x0), ("x_dot0", x_dot0))
        )
        if not abs(self._initial[2]) < soft:
            raise ConfigError("x0", f"|x0| < soft_rail_limit_m = {soft:g}", x0)

        # -- measurement chain
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise ConfigError("seed", "an integer or None", seed)
        self._measurement = _Measurement(
            self._dt,
            pole_counts_per_rev=pole_counts_per_rev,
            cart_counts_per_m=cart_counts_per_m,
            velocity_from_counts=velocity_from_counts,
            velocity_cutoff_hz=velocity_cutoff_hz,
            noise_std=(theta_noise_std_rad, theta_dot_noise_std_rad_s, x_noise_std_m,
                       x_dot_noise_std_m_s),
            seed=seed,
            delay_steps=measurement_delay_steps,
        )
        self._plain_measurement = self._measurement.plain

        # -- disturbances
        self.disturbance = make_disturbance(disturbance)
        self._theta_disturbance = None if isinstance(self.disturbance, NoDisturbance) \
            else self.disturbance
        self._cart_force = _force_source("disturbance_cart_force_n", disturbance_cart_force_n)
        self._pole_force = _force_source("disturbance_pole_force_n", disturbance_pole_force_n)
        self._pole_torque = _force_source("disturbance_pole_torque_nm",
                                          disturbance_pole_torque_nm)
        self._disturbed = any(s is not None for s in (
            self._theta_disturbance, self._cart_force, self._pole_force, self._pole_torque))

        # -- model and data
        self.spec = rig_spec(
            scene=bool(scene), rail=rail, rail_half_travel_m=half_travel, params=self.params,
            force_limit_n=self.force_limit_n, cart_friction_n=friction,
            cart_damping_ns_m=cart_damping, pivot_damping_nms_rad=pivot_damping,
            cart_armature_kg=cart_armature, pivot_armature_kgm2=pivot_armature,
            actuator_time_constant_s=tau, timestep_s=self._h, integrator=integrator,
            model_xml=model_xml,
        )
        self.mj_model = self.spec.compile()
        self.mj_data = mujoco.MjData(self.mj_model)
        self._physics = None
        m, d = self.mj_model, self.mj_data
        slider, hinge = m.joint("slider"), m.joint("hinge")
        self._qx, self._qth = int(slider.qposadr[0]), int(hinge.qposadr[0])
        self._vx, self._vth = int(slider.dofadr[0]), int(hinge.dofadr[0])
        self._pole_body = int(m.body("pole").id)
        self._actuator = int(m.actuator("force").id)
        # Views into MjData, taken once: the hot path indexes them without attribute lookups.
        self._qpos, self._qvel, self._qacc = d.qpos, d.qvel, d.qacc
        self._ctrl = d.ctrl
        self._actuator_force = d.actuator_force
        self._qfrc_applied, self._xfrc_applied = d.qfrc_applied, d.xfrc_applied
        self._warnings = d.warning.number
        self._no_warnings = bytes(self._warnings.nbytes)
        # Mass-matrix entries for the theta-channel disturbance (Eq. 42's denominator):
        # (M^-1)_theta,theta = Mxx / (Mxx Jp - (m L cos theta)^2), armature included.
        p = self.params
        self._mxx = p.total_mass_kg + cart_armature
        self._jp = p.pole_mass_kg * p.pole_length_m ** 2 / 3.0 + pivot_armature
        self._ml = p.pole_mass_kg * p.half_length_m

        self._observation_spec = cart_pole_observation_spec()
        self._action_spec = force_action_spec(self.force_limit_n)
        self.time = 0.0
        self.stop_reason: str | None = None
        self._steps = 0
        self._stepped = False
        self._diag_first: tuple[float, float, float] | None = None
        self._guard_filter = self.guard.filter
        self.reset()
        # dm_env contract: the first step() of a fresh environment is a reset().
        self._reset_next_step = True

    # -- dm_env.Environment -----------------------------------------------------------------

    def observation_spec(self):
        return self._observation_spec

    def action_spec(self):
        return self._action_spec

    def control_timestep(self) -> float:
        """Control period [s]."""
        return self._dt

    def reset(self) -> dm_env.TimeStep:
        """Put the rig at the initial state (time 0, zero force, guard and sensors reset)."""
        m, d = self.mj_model, self.mj_data
        mujoco.mj_resetData(m, d)  # also zeroes the warning counters
        self._no_warnings = self._warnings.tobytes()
        theta0, theta_dot0, x0, x_dot0 = self._initial
        d.qpos[self._qth], d.qpos[self._qx] = theta0, x0
        d.qvel[self._vth], d.qvel[self._vx] = theta_dot0, x_dot0
        mujoco.mj_forward(m, d)
        self._check_warnings()
        self.guard.reset()
        self.time = 0.0
        self._steps = 0
        self._stepped = False
        self.stop_reason = None
        self._reset_next_step = False
        measured = self._measurement.reset(theta0, theta_dot0, x0, x_dot0)
        return dm_env.TimeStep(dm_env.StepType.FIRST, None, None, _observation(measured))

    def step(self, action) -> dm_env.TimeStep:
        """Send ``action`` (force [N] along +x, shape ``(1,)``) for one control period."""
        if self._reset_next_step:
            return self.reset()
        cls = type(action)
        if cls is np.ndarray and action.shape == (1,):
            u = action[0]
        elif cls is float:
            u = action
        else:
            u = command_from_action(action)
        qpos = self._qpos
        try:
            # The guard sees the cart position at the time the command is issued.
            force, stop = self._guard_filter(u, qpos[self._qx])
        except UnsafeCommandError as exc:
            self._ctrl[0] = 0.0
            self.stop_reason = str(exc)
            self._reset_next_step = True
            raise
        self._ctrl[0] = force
        m, d = self.mj_model, self.mj_data
        if self._disturbed:
            self._step_disturbed(force)
        elif self._substeps == 1:
            mujoco.mj_step(m, d)
        else:
            mujoco.mj_step(m, d)
            self._record_first_substep()
            mujoco.mj_step(m, d, self._substeps - 1)
        if self._warnings.tobytes() != self._no_warnings:
            self._raise_warnings()
        self._steps += 1
        self._stepped = True
        self.time = self._steps * self._dt
        qvel = self._qvel
        if self._plain_measurement:
            obs = {"theta": qpos[self._qth], "theta_dot": qvel[self._vth],
                   "x": qpos[self._qx], "x_dot": qvel[self._vx]}
        else:
            obs = _observation(self._measurement.measure(
                float(qpos[self._qth]), float(qvel[self._vth]), float(qpos[self._qx]),
                float(qvel[self._vx])))
        if stop is not None:
            # A safety stop still held zero force over this period, so the observation is at
            # env.time like every other; the run ends here (termination, as the analytic plant).
            self.stop_reason = stop
            self._reset_next_step = True
            return dm_env.TimeStep(dm_env.StepType.LAST, 0.0, 0.0, obs)
        if self._steps >= self._max_steps:
            self.stop_reason = "duration reached"
            self._reset_next_step = True
            return dm_env.TimeStep(dm_env.StepType.LAST, 0.0, 1.0, obs)
        return dm_env.TimeStep(dm_env.StepType.MID, 0.0, 1.0, obs)

    def diagnostics(self) -> dict[str, float]:
        """What the engine knows after the last step (empty before the first step).

        ``theta_ddot`` [rad/s^2], ``x_ddot`` [m/s^2]: accelerations the engine computed at the
        start of the last control period (state of the previous observation, force applied);
        ``force_n`` [N]: the force the motor applied then (after guard and lag);
        ``theta_true``, ``theta_dot_true``, ``x_true``, ``x_dot_true``: the true state at
        ``env.time`` (the observation may be quantised, noisy or delayed).
        """
        if not self._stepped:
            return {}
        if self._diag_first is None:
            qacc = self._qacc
            th_dd, x_dd, f = qacc[self._vth], qacc[self._vx], self._actuator_force[self._actuator]
        else:
            th_dd, x_dd, f = self._diag_first
        qpos, qvel = self._qpos, self._qvel
        return {
            "theta_ddot": float(th_dd),
            "x_ddot": float(x_dd),
            "force_n": float(f),
            "theta_true": float(qpos[self._qth]),
            "theta_dot_true": float(qvel[self._vth]),
            "x_true": float(qpos[self._qx]),
            "x_dot_true": float(qvel[self._vx]),
        }

    @property
    def physics(self):
        """dm_control's :class:`~dm_control.mujoco.Physics` view of the same model and data
        (named indexing, rendering). Created on first use: importing it loads OpenGL."""
        if self._physics is None:
            with warnings.catch_warnings():
                # Headless machines: dm_control probes GLFW on import, which warns without X11.
                warnings.filterwarnings("ignore", message=".*DISPLAY environment variable")
                from dm_control.mujoco import Physics, wrapper

            self._physics = Physics(wrapper.MjData(self.mj_data))
        return self._physics

    # -- internals --------------------------------------------------------------------------

    def _record_first_substep(self) -> None:
        self._diag_first = (float(self._qacc[self._vth]), float(self._qacc[self._vx]),
                            float(self._actuator_force[self._actuator]))

    def _step_disturbed(self, force: float) -> None:
        """One control period with the disturbances re-evaluated at every physics step."""
        m, d = self.mj_model, self.mj_data
        qpos, qvel, qfrc, xfrc = self._qpos, self._qvel, self._qfrc_applied, self._xfrc_applied
        t0, h = self._steps * self._dt, self._h
        for i in range(self._substeps):
            t = t0 + i * h
            torque = 0.0 if self._pole_torque is None else self._pole_torque(t)
            if self._theta_disturbance is not None:
                theta = qpos[self._qth]
                dd = self._theta_disturbance(t, float(theta), float(qvel[self._vth]), force)
                c = self._ml * math.cos(theta)
                # The hinge torque that adds exactly dd to theta'' with the cart free.
                torque += dd * (self._mxx * self._jp - c * c) / self._mxx
            qfrc[self._vth] = torque
            qfrc[self._vx] = 0.0 if self._cart_force is None else self._cart_force(t)
            xfrc[self._pole_body, 0] = 0.0 if self._pole_force is None else self._pole_force(t)
            mujoco.mj_step(m, d)
            if i == 0 and self._substeps > 1:
                self._record_first_substep()
            if self._warnings.tobytes() != self._no_warnings:
                self._raise_warnings()

    def _check_warnings(self) -> None:
        if self._warnings.tobytes() != self._no_warnings:
            self._raise_warnings()

    def _raise_warnings(self):
        before = np.frombuffer(self._no_warnings, dtype=self._warnings.dtype)
        raised = [
            f"{name} (count {n - n0}, info {self.mj_data.warning[i].lastinfo})"
            for i, (name, n, n0) in enumerate(zip(_WARNING_NAMES, self._warnings.tolist(),
                                                  before.tolist(), strict=False)) if n > n0
        ]
        message = (f"MuJoCo warning(s) at t = {self.mj_data.time:.6f} s: " + ", ".join(raised)
                   + "; the physics state is invalid (MuJoCo may have reset it)")
        self.stop_reason = message
        self._reset_next_step = True
        # Later steps report only new warnings, like dm_control's check_invalid_state.
        self._no_warnings = self._warnings.tobytes()
        raise MujocoWarningError(message)


# -- benchmark ------------------------------------------------------------------------------


def _rate(step: Callable[[], object], seconds: float, batch: int = 1000,
          windows: int = 5) -> float:
    """Calls of ``step`` per second: the best of ``windows`` windows that together last about
    ``seconds`` of wall time (the best window is the least disturbed by other processes)."""
    best = 0.0
    for _ in range(windows):
        n = 0
        start = time.perf_counter()
        deadline = start + seconds / windows
        while True:
            for _ in range(batch):
                step()
            n += batch
            now = time.perf_counter()
            if now >= deadline:
                break
        best = max(best, n / (now - start))
    return best


def benchmark_step_rates(seconds: float = 1.0) -> dict[str, float]:
    """Steps per second, measured in this process, of three loops on the same machine.

    * ``mj_step_per_s``: bare :func:`mujoco.mj_step` on our model (default options);
    * ``env_step_per_s``: :meth:`MujocoCartPendulum.step` with zero action (defaults, every
      imperfection off), and ``env_step_diagnostics_per_s`` with ``diagnostics()`` after each
      step, as the closed-loop runner calls it;
    * ``dm_control_cartpole_step_per_s``: dm_control's ``suite.load('cartpole', 'swingup')``
      ``env.step`` (RK4, 10 ms, Python ``Task`` layers) for comparison.

    Also ``env_step_median_us``: the median cost of one ``env.step`` [us], and the ratios
    ``env_over_mj_step`` and ``env_over_dm_control``. Each rate is the best of five windows that
    last ``seconds`` in all.
    """
    seconds = _positive("seconds", seconds)
    results: dict[str, float] = {}

    # Both loops swing the pendulum from the same state, so they do the same physics work.
    theta0 = math.pi - 0.3
    env = MujocoCartPendulum(theta0=theta0)
    model = env.mj_model
    data = mujoco.MjData(model)
    data.qpos[env._qth] = theta0
    results["mj_step_per_s"] = _rate(lambda: mujoco.mj_step(model, data), seconds)

    zero = np.zeros(1)
    env.reset()
    step = env.step

    def env_step():
        if step(zero).step_type is dm_env.StepType.LAST:
            env.reset()

    results["env_step_per_s"] = _rate(env_step, seconds)
    env.reset()
    diagnostics = env.diagnostics

    def env_step_diagnostics():
        env_step()
        diagnostics()

    results["env_step_diagnostics_per_s"] = _rate(env_step_diagnostics, seconds)
    env.reset()
    clock = time.perf_counter_ns
    samples = []
    for _ in range(max(1000, int(20000 * seconds))):
        t0 = clock()
        step(zero)
        samples.append(clock() - t0)
    results["env_step_median_us"] = statistics.median(samples) / 1000.0

    with warnings.catch_warnings():
        # Headless machines: dm_control probes GLFW on import, which warns without X11.
        warnings.filterwarnings("ignore", message=".*DISPLAY environment variable")
        from dm_control import suite

        dmc = suite.load("cartpole", "swingup")
    dmc.reset()
    action = np.zeros(dmc.action_spec().shape)

    def dmc_step():
        if dmc.step(action).last():
            dmc.reset()

    results["dm_control_cartpole_step_per_s"] = _rate(dmc_step, seconds, batch=100)
    results["env_over_mj_step"] = results["env_step_per_s"] / results["mj_step_per_s"]
    results["env_over_dm_control"] = (
        results["env_step_per_s"] / results["dm_control_cartpole_step_per_s"]
    )
    return results


if __name__ == "__main__":  # pragma: no cover - manual benchmark
    for key, value in benchmark_step_rates().items():
        print(f"{key:32s} {value:14.3f}")
