"""The MuJoCo cart-pendulum rig: ``models/cart_pendulum.xml`` behind the plant interface.

:class:`MujocoCartPendulum` is a :class:`dm_env.Environment` with exactly the interface of
:mod:`ftsmc.envs.interface`; the hardware adapter is the other implementation of it, and the two
share :mod:`ftsmc.envs.sensors` (measurement chain) and :mod:`ftsmc.envs.safety` (the guard in front
of the motor).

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
:class:`ftsmc.envs.safety.SafetyGuard` to ``actuator force`` (a ``motor`` on ``slider``, gear 1).

The state is read from ``qpos``/``qvel`` after :func:`mujoco.mj_step`, not from
``sensordata``: ``mj_step`` evaluates sensors *before* it integrates, so ``sensordata`` holds the
state one physics step earlier than ``data.time``.

The options are :mod:`ftsmc.envs.rig_options`' frozen dataclasses; the model (variants built with
:class:`mujoco.MjSpec` from the same XML, addresses by name, geometry read back, warning
bookkeeping) is :class:`ftsmc.envs.rig_physics.RigPhysics`, shared with the batch engine and the
device emulator. The hot path uses the raw ``mujoco.MjModel``/``MjData``; :attr:`MujocoCartPendulum.
physics` gives dm_control's named view (``env.physics.named.data.qpos['slider']``) of the same
data. MuJoCo warnings raise :class:`MujocoWarningError`, a dm_control ``PhysicsError``.
"""

from __future__ import annotations

import inspect
import math
import warnings
from collections import OrderedDict
from dataclasses import dataclass

import dm_env
import mujoco
import numpy as np

from ftsmc.disturbances import NoDisturbance, make_disturbance
from ftsmc.errors import ConfigError

from .interface import cart_pole_observation_spec, force_action_spec
from .rig_options import RAILS, MujocoOptions, option_defaults
from .rig_physics import (
    INTEGRATORS,
    MujocoWarningError,
    RigGeometry,
    RigPhysics,
    rig_model,
    rig_spec,
    xml_defaults,
)
from .safety import (
    SafetyGuard,
    UnsafeCommandError,
    command_from_action,
    stop_cause,
    stopped_error,
)
from .sensors import MeasurementChain

__all__ = [
    "INTEGRATORS",
    "RAILS",
    "MujocoCartPendulum",
    "MujocoWarningError",
    "rig_model",
    "rig_spec",
    "xml_defaults",
]


_MID, _LAST = dm_env.StepType.MID, dm_env.StepType.LAST


@dataclass(frozen=True)
class RigBinding:
    """A rig's model, data and views of it, as a native loop steps them
    (:meth:`MujocoCartPendulum.native_binding`): the views are MjData's own memory."""

    model: mujoco.MjModel
    data: mujoco.MjData
    qpos: np.ndarray
    qvel: np.ndarray
    qacc: np.ndarray
    ctrl: np.ndarray
    actuator_force: np.ndarray
    warnings: object  #: the rig's :class:`~ftsmc.envs.rig_physics.WarningWatch`
    q_x: int
    q_theta: int
    v_x: int
    v_theta: int
    actuator: int
    substeps: int
    control_timestep_s: float
    chain: MeasurementChain | None
    sensors: object  #: the rig's :class:`~ftsmc.envs.rig_options.SensorOptions`
    steps: int
    qfrc_applied: np.ndarray
    xfrc_applied: np.ndarray
    pole_body: int
    physics_timestep_s: float
    #: ``(m_xx, J_p, m l)`` of the theta channel: the hinge torque that adds ``dd`` to
    #: theta'' with the cart free is ``dd (m_xx J_p - (m l cos theta)^2) / m_xx``
    theta_channel: tuple[float, float, float]
    #: the theta-channel disturbance ``d(t, theta, theta', u)`` [rad/s^2], None without one
    theta_disturbance: object


def _time_step(fields: tuple) -> dm_env.TimeStep:
    """``dm_env.TimeStep(*fields)`` at the cost of a tuple: the namedtuple's own ``__new__`` is
    a Python function, called at every step."""
    return tuple.__new__(dm_env.TimeStep, fields)


def _observation(theta, theta_dot, x, x_dot) -> OrderedDict[str, np.float64]:
    # The observation is the spec's own type, an OrderedDict (dm_env conformance); filled by
    # item assignment, the cheapest way to build one (~0.35 us more than a dict literal).
    obs = OrderedDict()
    obs["theta"], obs["theta_dot"] = np.float64(theta), np.float64(theta_dot)
    obs["x"], obs["x_dot"] = np.float64(x), np.float64(x_dot)
    return obs


class MujocoCartPendulum(dm_env.Environment):
    """Cart-inverted pendulum simulated by MuJoCo (see :mod:`ftsmc.envs.interface`).

    All options are keywords (the ``plant_options`` of a scenario); they are routed by name to
    the frozen option groups of :mod:`ftsmc.envs.rig_options`
    (:class:`~ftsmc.envs.rig_options.RigOptions`, :class:`~ftsmc.envs.rig_options.SensorOptions`,
    :class:`~ftsmc.envs.rig_options.DisturbanceOptions`,
    :class:`~ftsmc.envs.rig_options.EpisodeOptions`), which validate every one: a violation raises
    :class:`ftsmc.errors.ConfigError` naming the option, the constraint and the value. Every
    imperfection is off by default. :meth:`from_options` takes the groups themselves.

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
        :class:`ftsmc.envs.safety.UnsafeCommandError`, or stop the run with zero force.
    cart_friction_n : float
        Coulomb friction of the cart (slider ``frictionloss``) [N] (default 0.1).
    cart_damping_ns_m : float
        Viscous damping of the cart [N s/m] (default 0.1).
    pivot_damping_nms_rad : float
        Viscous damping of the pivot [N m s/rad] (default 1e-4).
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
        :class:`ftsmc.envs.sensors.CountsVelocityEstimator` (as the hardware adapter does) instead
        of reporting the engine's velocities.
    velocity_cutoff_hz : float or None
        Low-pass cut-off of that estimator [Hz] (default 50), or the observer's double pole;
        ``None`` = raw backward difference.
    velocity_estimator : {"lowpass", "observer"}
        ``lowpass`` (default): backward difference + first-order low-pass; ``observer``: the
        critically damped alpha-beta observer (:func:`ftsmc.envs.sensors.velocity_gains`), which
        keeps a 1024-count encoder's balance out of the low-pass's limit cycle.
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
        :class:`ftsmc.envs.analytic.ReducedPendulumPlant`; evaluated at every physics step.
    disturbance_cart_force_n : float or callable
        Force on the cart along +x [N] (``qfrc_applied`` on the slider), constant or ``f(t)``.
    disturbance_pole_force_n : float or callable
        Horizontal force along +x at the pole's centre of mass [N] (``xfrc_applied``).
    disturbance_pole_torque_nm : float or callable
        Torque about the hinge, positive toward +theta [N m] (``qfrc_applied`` on the hinge).
    scene : bool
        Build from ``scene.xml`` (floor, light, cameras: for rendering); same dynamics.
    model_xml : str or None
        An MJCF file replacing ``models/cart_pendulum.xml`` (same element names); the
        perturbation scales then refer to its masses and length.

    Attributes
    ----------
    time : float
        Time of the latest observation [s].
    stop_reason : str or None
        Why the run ended (safety stop, duration, MuJoCo warning), else ``None``.
    guard : ftsmc.envs.safety.SafetyGuard
        The guard every command passes; ``guard.counters`` counts its interventions.
    params : ftsmc.models.CartPoleParameters
        The TRUE (possibly perturbed) physical parameters of the simulated plant.
    nominal_params : ftsmc.models.CartPoleParameters
        The parameters the perturbation scales refer to, read from the MJCF (the paper's for
        ``cart_pendulum.xml``, a test pins it): what a controller believes.
    options : ftsmc.envs.rig_options.MujocoOptions
        The validated options, in their four groups.
    rig_physics : ftsmc.envs.rig_physics.RigPhysics
        The compiled model, its data, addresses, geometry and warning watch.
    mj_model, mj_data : mujoco.MjModel, mujoco.MjData
        The engine's model and data (``rig_physics.model``, ``rig_physics.data``).
    """

    def __init__(self, *, options: MujocoOptions | None = None, **plant_options):
        if options is None:
            options = MujocoOptions.from_kwargs(**plant_options)
        elif plant_options or not isinstance(options, MujocoOptions):
            raise ConfigError("options", "a MujocoOptions alone (no other keyword)", options)
        self._setup(options)

    @classmethod
    def from_options(cls, options: MujocoOptions) -> MujocoCartPendulum:
        """The rig for validated :class:`~ftsmc.envs.rig_options.MujocoOptions`."""
        return cls(options=options)

    def _setup(self, options: MujocoOptions) -> None:
        self.options = options
        rig, episode = options.rig, options.episode
        self._dt, self._substeps = rig.control_timestep_s, rig.physics_substeps
        self._h = rig.physics_timestep_s
        # Steps are counted, not times accumulated, so the run ends on the right step.
        self._max_steps = (2**62 if episode.duration_s is None
                           else max(1, math.ceil(episode.duration_s / self._dt - 1e-9)))
        self.rail = rig.rail
        self.force_limit_n = rig.force_limit_n
        self.guard = SafetyGuard(force_limit_n=rig.force_limit_n,
                                 rate_limit_n_per_s=rig.rate_limit_n_per_s,
                                 control_timestep_s=self._dt, soft_rail_limit_m=rig.soft_limit_m,
                                 nonfinite=rig.nonfinite)
        self._initial = episode.initial_state
        self._chain = None if options.sensors.plain else MeasurementChain(
            self._dt, [options.sensors])
        self._setup_disturbances()
        self._setup_physics()
        self._observation_spec = cart_pole_observation_spec()
        self._action_spec = force_action_spec(self.force_limit_n)
        self.time = 0.0
        self.stop_reason: str | None = None
        self._steps = 0
        self._stepped = False
        self._diag_first: tuple[float, float, float] | None = None
        self._guard_filter = self.guard.filter
        self.rig_physics.set_state(*self._initial)
        # dm_env contract: the first step() of a fresh environment is a reset(); the first
        # measurement (and noise draw) is that reset's.
        self._reset_next_step = True

    def _setup_disturbances(self) -> None:
        d = self.options.disturbances
        self.disturbance = make_disturbance(d.disturbance)
        self._theta_disturbance = None if isinstance(self.disturbance, NoDisturbance) \
            else self.disturbance
        self._cart_force = d.source("disturbance_cart_force_n")
        self._pole_force = d.source("disturbance_pole_force_n")
        self._pole_torque = d.source("disturbance_pole_torque_nm")
        self._disturbed = any(s is not None for s in (
            self._theta_disturbance, self._cart_force, self._pole_force, self._pole_torque))

    def _setup_physics(self) -> None:
        self.rig_physics = rig = RigPhysics(self.options.rig)
        self.nominal_params, self.params = rig.nominal_params, rig.params
        self.spec, self.mj_model, self.mj_data = rig.spec, rig.model, rig.data
        self._physics = None
        a, d = rig.addresses, rig.data
        self._qx, self._qth, self._vx, self._vth = a.q_x, a.q_theta, a.v_x, a.v_theta
        self._pole_body, self._actuator = a.pole_body, a.actuator
        # Views into MjData, taken once: the hot path indexes them without attribute lookups.
        self._qpos, self._qvel, self._qacc = d.qpos, d.qvel, d.qacc
        self._ctrl = d.ctrl
        self._actuator_force = d.actuator_force
        self._qfrc_applied, self._xfrc_applied = d.qfrc_applied, d.xfrc_applied
        self._warnings = rig.warnings
        self._warnings_rose = rig.warnings.rose  # bound once: called on every step
        self._mxx, self._jp, self._ml = rig.theta_channel_inertia()

    # -- public configuration ---------------------------------------------------------------

    @property
    def physics_substeps(self) -> int:
        """MuJoCo steps per control period."""
        return self._substeps

    @property
    def physics_timestep_s(self) -> float:
        """MuJoCo's step [s]."""
        return self._h

    @property
    def max_steps(self) -> int:
        """Control periods until "duration reached" (``2**62`` without a duration)."""
        return self._max_steps

    @property
    def geometry(self) -> RigGeometry:
        """Rail travel, pole length, masses and cart box of the compiled (TRUE) model."""
        return self.rig_physics.geometry

    def model_xml(self) -> str:
        """The MJCF of the compiled rig (:meth:`RigPhysics.model_xml`: taken once, kept)."""
        return self.rig_physics.model_xml()

    @property
    def rail_half_travel_m(self) -> float:
        """Cart-centre travel either side of the rail centre [m]: the end stops of the finite
        rail, the drawn rail's half length (50 m) on the unlimited one."""
        return self.rig_physics.geometry.rail_half_travel_m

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
        self.rig_physics.set_state(*self._initial)
        self._warnings.rebase()
        self.guard.reset()
        self.time = 0.0
        self._steps = 0
        self._stepped = False
        self.stop_reason = None
        self._reset_next_step = False
        measured = self._initial
        if self._chain is not None:
            measured = self._chain.reset(*self._initial)
        return dm_env.TimeStep(dm_env.StepType.FIRST, None, None, _observation(*measured))

    def step(self, action) -> dm_env.TimeStep:
        """Send ``action`` (force [N] along +x, shape ``(1,)``, checked raw by
        :func:`~ftsmc.envs.safety.command_from_action`) for one control period.

        Raises :class:`~ftsmc.envs.safety.PlantStoppedError` before the first :meth:`reset`,
        after ``LAST`` and after a step that raised (a refused command included): unlike dm_env's
        convention, a stopped plant waits for an explicit reset (:mod:`ftsmc.envs.interface`).
        """
        if self._reset_next_step:
            raise stopped_error(self.stop_reason)
        # Until this step has ended well the plant counts as stopped: any raise leaves it so.
        self._reset_next_step = True
        qpos = self._qpos
        try:
            if action.__class__ is not float:
                action = command_from_action(action)
            # The guard sees the cart position at the time the command is issued.
            force, stop = self._guard_filter(action, qpos[self._qx])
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
            if self._warnings_rose():
                self._raise_warnings()
            # The state after the step, read once (for the check and the observation).
            qvel = self._qvel
            theta, theta_dot = qpos[self._qth], qvel[self._vth]
            x, x_dot = qpos[self._qx], qvel[self._vx]
            # MuJoCo 4.1 lets a non-finite applied force through one step unwarned (it reports
            # mjWARN_BADQPOS a step later): a sum of the state is non-finite iff one entry is.
            if not math.isfinite(x + theta + x_dot + theta_dot):
                self._raise_nonfinite_state()
        except BaseException as exc:
            if isinstance(exc, UnsafeCommandError):
                self._ctrl[0] = 0.0  # refused: nothing of it reaches the motor
            if self.stop_reason is None:
                self.stop_reason = stop_cause(exc)
            raise
        self._steps += 1
        self._stepped = True
        self.time = self._steps * self._dt
        if self._chain is None:
            obs = OrderedDict()
            obs["theta"], obs["theta_dot"] = theta, theta_dot
            obs["x"], obs["x_dot"] = x, x_dot
        else:
            obs = _observation(*self._chain.measure(float(theta), float(theta_dot), float(x),
                                                    float(x_dot)))
        if stop is not None:
            # A safety stop still held zero force over this period, so the observation is at
            # env.time like every other; the run ends here (termination, as the analytic plant).
            self.stop_reason = stop
            return _time_step((_LAST, 0.0, 0.0, obs))
        if self._steps >= self._max_steps:
            self.stop_reason = "duration reached"
            return _time_step((_LAST, 0.0, 1.0, obs))
        self._reset_next_step = False
        return _time_step((_MID, 0.0, 1.0, obs))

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

    def diagnostic_reader(self, names: tuple[str, ...]):
        """A function of no argument that returns, after a step, the :meth:`diagnostics` named
        ``names`` as a tuple of the same floats, without building the dict (the closed loop
        calls it at every step); ``None`` when a name is not a diagnostic."""
        keys = tuple(self.diagnostics_names)
        if any(name not in keys for name in names):
            return None
        qacc, actuator_force, vth = self._qacc, self._actuator_force, self._vth
        actuator = self._actuator
        if names == ("force_n", "theta_ddot"):  # the runner's question on the swing-up rig
            def read():
                first = self._diag_first
                if first is None:
                    return float(actuator_force[actuator]), float(qacc[vth])
                return first[2], first[0]
        elif names == ("force_n",):
            def read():
                first = self._diag_first
                return (float(actuator_force[actuator]) if first is None else first[2],)
        else:
            diagnostics = self.diagnostics

            def read():
                diag = diagnostics()
                return tuple(diag[name] for name in names)
        return read

    #: The names :meth:`diagnostics` returns, in its order.
    diagnostics_names = ("theta_ddot", "x_ddot", "force_n", "theta_true", "theta_dot_true",
                         "x_true", "x_dot_true")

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

    # -- the native loop (ftsmc.experiment.native_loop) -------------------------------------

    @property
    def disturbed(self) -> bool:
        """Whether a disturbance acts (it is evaluated at every physics step)."""
        return self._disturbed

    def native_binding(self) -> RigBinding:
        """What a loop in C needs to run this rig's periods as :meth:`step` does."""
        return RigBinding(
            self.mj_model, self.mj_data, self._qpos, self._qvel, self._qacc, self._ctrl,
            self._actuator_force, self._warnings, self._qx, self._qth, self._vx, self._vth,
            self._actuator, self._substeps, self._dt, self._chain, self.options.sensors,
            self._steps, self._qfrc_applied, self._xfrc_applied, self._pole_body, self._h,
            (self._mxx, self._jp, self._ml), self._theta_disturbance)

    def advance_clock(self, steps: int, first_substep: tuple[float, float, float],
                      physics_ran: bool = False) -> None:
        """The plant after ``steps`` periods that a native loop ran on its data (the clock,
        and the first substep's diagnostics where there are several). ``physics_ran``: the
        physics of one more period ran, which then failed (as :meth:`step` leaves it)."""
        if steps != self._steps:
            self._steps, self.time, self._stepped = steps, steps * self._dt, True
        elif not physics_ran:
            return
        if self._substeps > 1:
            self._diag_first = first_substep

    def fail_after_physics(self, warning: bool) -> None:
        """Raise what :meth:`step` raises after a MuJoCo warning (``warning``) or a non-finite
        state, for a period a native loop stepped; the plant counts as stopped."""
        self._reset_next_step = True
        if warning:
            self._raise_warnings()
        self._raise_nonfinite_state()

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
            if self._warnings_rose():
                self._raise_warnings()

    def _raise_nonfinite_state(self):
        message = (f"non-finite physics state at t = {self.mj_data.time:.6f} s "
                   f"(qpos {self._qpos.tolist()}, qvel {self._qvel.tolist()}); "
                   "a disturbance or command was not finite")
        self.stop_reason = message
        self._reset_next_step = True
        raise MujocoWarningError(message)

    def _raise_warnings(self):
        # Later steps report only new warnings (the watch rebases), like dm_control's
        # check_invalid_state.
        message = self.rig_physics.warning_message()
        self.stop_reason = message
        self._reset_next_step = True
        raise MujocoWarningError(message)


def _signature() -> inspect.Signature:
    """``MujocoCartPendulum(**plant_options)``'s keywords, for :func:`ftsmc.envs.plant_options`."""
    params = [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD)]
    params += [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default)
               for name, default in option_defaults().items()]
    return inspect.Signature(params)


MujocoCartPendulum.__init__.__signature__ = _signature()
