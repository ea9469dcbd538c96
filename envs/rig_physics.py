"""The rig's MuJoCo model, built once for every user: :class:`RigPhysics`.

The single env (:mod:`ftsmc.envs.mujoco_rig`), the batch engine (:mod:`ftsmc.envs.batch_mujoco`) and
the device emulator (:mod:`ftsmc.envs.emulator.physics`) all build their model here:

* :func:`rig_spec` varies ``models/cart_pendulum.xml`` (or the file named by
  ``RigOptions.model_xml``) with :class:`mujoco.MjSpec` -- rail, parameters, friction, lag --
  never from copied files;
* :class:`RigAddresses` (from :mod:`ftsmc.envs.rig_file`, with the check that a file is a rig
  and the values written in it) holds the joint, body and actuator addresses, looked up by
  name once;
* :class:`RigGeometry` holds the numbers a drawing or a report needs (rail travel, pole length,
  masses, cart box), read back from the compiled model, so no one keeps a copy of the MJCF's
  numbers;
* :class:`WarningWatch` does MuJoCo's warning bookkeeping: it tells which warnings rose since the
  last look and names them.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass

import mujoco
import numpy as np
from dm_control.rl.control import PhysicsError

from ftsmc import mjcf_models as models
from ftsmc.errors import ConfigError
from ftsmc.models import CartPoleParameters

from .rig_file import RigAddresses, xml_defaults
from .rig_options import RAILS, RigOptions

__all__ = ["INTEGRATORS", "MujocoWarningError", "RigAddresses", "RigGeometry", "RigPhysics",
           "WarningWatch", "nominal_parameters", "rig_model", "rig_spec", "xml_defaults"]

#: MuJoCo integrators offered, by their MJCF names.
INTEGRATORS: dict[str, mujoco.mjtIntegrator] = {
    "Euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "RK4": mujoco.mjtIntegrator.mjINT_RK4,
}
#: Half-length [m] of the visual rail of the unlimited variant (the joint itself is unlimited).
UNLIMITED_RAIL_VISUAL_HALF_LENGTH_M = 50.0
#: MuJoCo's warning names, by index of ``MjData.warning``.
WARNING_NAMES = tuple(mujoco.mjtWarning(i).name for i in range(mujoco.mjtWarning.mjNWARNING))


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
    (:class:`~ftsmc.envs.rig_options.RigOptions` does that); MuJoCo rejects impossible ones when
    compiling.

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
        An MJCF file with the same named elements to start from instead of
        ``cart_pendulum.xml`` (``scene`` is then ignored).
    """
    if rail not in RAILS:
        raise ConfigError("rail", f"one of {RAILS}", rail)
    if model_xml is None:
        model_xml = str(models.model_path(models.SCENE_XML if scene else
                                          models.CART_PENDULUM_XML))
    spec = mujoco.MjSpec.from_file(model_xml)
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
    _set_joints(spec, cart_friction_n, cart_damping_ns_m, pivot_damping_nms_rad,
                cart_armature_kg, pivot_armature_kgm2)
    _set_motor(spec.actuator("force"), force_limit_n, actuator_time_constant_s)
    return spec


def rig_model(**options) -> mujoco.MjModel:
    """The compiled :func:`rig_spec` (same keyword options)."""
    return rig_spec(**options).compile()


def _set_joints(spec, friction_n, cart_damping, pivot_damping, cart_armature, pivot_armature):
    """Slider friction [N], damping [N s/m], armature [kg]; hinge damping [N m s/rad], armature
    [kg m^2]; ``None`` keeps the XML's value."""
    slider, hinge = spec.joint("slider"), spec.joint("hinge")
    if friction_n is not None:
        slider.frictionloss = friction_n
    if cart_damping is not None:
        slider.damping = [cart_damping, 0.0, 0.0]
    if pivot_damping is not None:
        hinge.damping = [pivot_damping, 0.0, 0.0]
    if cart_armature is not None:
        slider.armature = cart_armature
    if pivot_armature is not None:
        hinge.armature = pivot_armature


def _set_motor(motor, force_limit_n: float | None, time_constant_s: float) -> None:
    if force_limit_n is not None:
        if math.isinf(force_limit_n):
            motor.ctrllimited = motor.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
        else:
            motor.ctrlrange = [-force_limit_n, force_limit_n]
            motor.forcerange = [-force_limit_n, force_limit_n]
    if time_constant_s > 0.0:
        # Exact discretisation of force' = (ctrl - force) / tau over each physics step.
        motor.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
        motor.dynprm[0] = time_constant_s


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
        h = UNLIMITED_RAIL_VISUAL_HALF_LENGTH_M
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


# -- geometry, warnings ---------------------------------------------------------------------


@dataclass(frozen=True)
class RigGeometry:
    """Numbers of the compiled model [m, kg]: what a drawing or a report needs.

    ``rail_half_travel_m`` is the slider's range on a finite rail (``rail_limited``), the drawn
    rail's half length on an unlimited one; ``cart_size_m`` is the full cart box
    (x, y, z), ``pivot_offset_m`` the hinge's position in the cart frame, ``pole_length_m`` the
    full rod length (the pole geom's extent), ``pole_radius_m`` the rod's radius.
    """

    rail_half_travel_m: float
    rail_limited: bool
    pole_length_m: float
    pole_radius_m: float
    cart_size_m: tuple[float, float, float]
    pivot_offset_m: tuple[float, float, float]
    cart_mass_kg: float
    pole_mass_kg: float
    gravity_m_s2: float

    @classmethod
    def of(cls, model: mujoco.MjModel) -> RigGeometry:
        a = RigAddresses.of(model)
        cart, pole = model.body("cart"), model.body("pole")
        rod = model.geom("pole")
        limited = bool(model.jnt_limited[a.slider_joint])
        return cls(
            # A capsule's size is (radius, half-length): the drawn rail of the unlimited rig.
            rail_half_travel_m=float(model.jnt_range[a.slider_joint, 1]) if limited
            else float(model.geom("rail").size[1]),
            rail_limited=limited,
            # A capsule or cylinder geom's size is (radius, half-length).
            pole_length_m=2.0 * float(rod.size[1]),
            pole_radius_m=float(rod.size[0]),
            cart_size_m=tuple(2.0 * float(s) for s in model.geom("cart").size),
            pivot_offset_m=tuple(float(p) for p in pole.pos),
            cart_mass_kg=float(cart.mass[0]),
            pole_mass_kg=float(pole.mass[0]),
            gravity_m_s2=-float(model.opt.gravity[2]),
        )

    def parameters(self) -> CartPoleParameters:
        """The model's :class:`~ftsmc.models.CartPoleParameters`."""
        return CartPoleParameters(cart_mass_kg=self.cart_mass_kg,
                                  pole_mass_kg=self.pole_mass_kg,
                                  pole_length_m=self.pole_length_m,
                                  gravity_m_s2=self.gravity_m_s2)


def nominal_parameters(model_xml: str | None = None) -> CartPoleParameters:
    """The cart-pole parameters written in ``model_xml`` (default: the embedded
    ``cart_pendulum.xml``), as MuJoCo compiles them. Compiled once per version of the file (its
    path, size and modification time): every rig built from it asks, and the compilation was
    about 1 ms of a rig's 5.5 ms build (a sweep builds hundreds)."""
    path = model_xml or str(models.model_path())
    try:
        stat = os.stat(path)
    except OSError:  # MuJoCo's own error names the file
        return _nominal_parameters.__wrapped__(path, path, 0, 0)
    # keyed by where the file really lies too: a relative path read from another directory
    return _nominal_parameters(path, os.path.realpath(path), stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=32)
def _nominal_parameters(path: str, real_path: str, size: int,
                        mtime_ns: int) -> CartPoleParameters:
    """The compilation behind :func:`nominal_parameters` (the key is the file's version)."""
    return RigGeometry.of(mujoco.MjModel.from_xml_path(path)).parameters()


class WarningWatch:
    """Which MuJoCo warnings rose since the last :meth:`rebase`, by name.

    ``counts`` is a view of ``MjData.warning.number`` (or any array of counts, e.g. one row of a
    batch's warnings); the comparison is one byte compare, cheap enough for every step.
    """

    def __init__(self, counts: np.ndarray):
        self.counts = counts
        self.rebase()

    def rebase(self) -> None:
        """Take the present counts as the baseline (after a reset, or after reporting)."""
        self._base = self.counts.tobytes()

    @property
    def baseline(self) -> np.ndarray:
        """The counts at the last :meth:`rebase` (a read-only copy)."""
        return np.frombuffer(self._base, dtype=self.counts.dtype)

    def rose(self) -> bool:
        """True when any warning count rose since the baseline."""
        return self.counts.tobytes() != self._base

    def message(self, time_s: float, info) -> str:
        """Names, counts and ``lastinfo`` of the warnings that rose, and the time; rebases."""
        return describe_warnings(time_s, self.counts, np.frombuffer(self._base,
                                 dtype=self.counts.dtype), info, rebase=self.rebase)


def describe_warnings(time_s: float, counts, base, info, rebase=None) -> str:
    """The message of the warnings whose ``counts`` exceed ``base`` (``info``: lastinfo)."""
    raised = [f"{name} (count {int(n - n0)}, info {int(i)})"
              for name, n, n0, i in zip(WARNING_NAMES, list(counts), list(base), list(info),
                                        strict=False) if n > n0]
    if rebase is not None:
        rebase()
    return (f"MuJoCo warning(s) at t = {time_s:.6f} s: " + ", ".join(raised)
            + "; the physics state is invalid (MuJoCo may have reset it)")


# -- the shared physics ---------------------------------------------------------------------


class RigPhysics:
    """The compiled rig for :class:`~ftsmc.envs.rig_options.RigOptions` with the TRUE plant's
    parameters: model, data, addresses, geometry, warning watch.

    Attributes
    ----------
    options : RigOptions
    params : ftsmc.models.CartPoleParameters
        The TRUE (perturbed) parameters: the MJCF's masses and length times the scales.
    nominal_params : ftsmc.models.CartPoleParameters
        The MJCF's own parameters (what the scales refer to).
    spec, model, data : mujoco.MjSpec, mujoco.MjModel, mujoco.MjData
    addresses : RigAddresses
    geometry : RigGeometry
        Read from the compiled model (the perturbed one).
    warnings : WarningWatch
        On ``data.warning.number``.
    """

    def __init__(self, options: RigOptions | None = None):
        self.options = o = RigOptions() if options is None else options
        self.nominal_params = nominal = nominal_parameters(o.model_xml)
        self.params = CartPoleParameters(
            cart_mass_kg=nominal.cart_mass_kg * o.cart_mass_scale,
            pole_mass_kg=nominal.pole_mass_kg * o.pole_mass_scale,
            pole_length_m=nominal.pole_length_m * o.pole_length_scale,
            gravity_m_s2=nominal.gravity_m_s2)
        self.spec = rig_spec(
            scene=o.scene, rail=o.rail, rail_half_travel_m=o.rail_half_travel_m,
            params=self.params, force_limit_n=o.force_limit_n, cart_friction_n=o.friction_n,
            cart_damping_ns_m=o.cart_damping_model_ns_m,
            pivot_damping_nms_rad=o.pivot_damping_model_nms_rad,
            cart_armature_kg=o.cart_armature_kg, pivot_armature_kgm2=o.pivot_armature_kgm2,
            actuator_time_constant_s=o.actuator_time_constant_s,
            timestep_s=o.physics_timestep_s, integrator=o.integrator, model_xml=o.model_xml)
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        self.addresses = RigAddresses.of(self.model)
        self.geometry = RigGeometry.of(self.model)
        self.warnings = WarningWatch(self.data.warning.number)
        self._model_xml: str | None = None

    def model_xml(self) -> str:
        """The MJCF of :attr:`spec` as it compiled (``MjSpec.to_xml``), what a run's log
        attaches. Taken on the first call and kept: it costs 0.5 ms here, a tenth of what a log
        added to a 20 s swing-up (4.6-7 ms), and nothing edits the spec once it compiled (a
        change of options is a new rig)."""
        if self._model_xml is None:
            self._model_xml = self.spec.to_xml()
        return self._model_xml

    def theta_channel_inertia(self) -> tuple[float, float, float]:
        """``(M_xx, J_p, m L)`` of Eq. 42's denominator, armature included: the hinge torque
        ``d (M_xx J_p - (m L cos theta)^2) / M_xx`` adds exactly ``d`` to theta'' with the cart
        free."""
        p, o = self.params, self.options
        return (p.total_mass_kg + o.cart_armature_kg,
                p.pole_inertia_pivot_kgm2 + o.pivot_armature_kgm2,
                p.pole_mass_kg * p.half_length_m)

    def set_state(self, theta: float, theta_dot: float, x: float, x_dot: float) -> None:
        """Reset the data to this state (time 0, zero force and warnings) and forward it."""
        m, d, a = self.model, self.data, self.addresses
        mujoco.mj_resetData(m, d)  # also zeroes the warning counters
        d.qpos[a.q_theta], d.qpos[a.q_x] = theta, x
        d.qvel[a.v_theta], d.qvel[a.v_x] = theta_dot, x_dot
        mujoco.mj_forward(m, d)

    def state(self) -> tuple[float, float, float, float]:
        """The true (theta, theta_dot, x, x_dot)."""
        qpos, qvel, a = self.data.qpos, self.data.qvel, self.addresses
        return (float(qpos[a.q_theta]), float(qvel[a.v_theta]), float(qpos[a.q_x]),
                float(qvel[a.v_x]))

    def warning_message(self) -> str:
        """:meth:`WarningWatch.message` at the data's time (rebases the watch)."""
        return self.warnings.message(self.data.time, self.data.warning.lastinfo)
