"""The emulated rig's mechanics: :class:`ftsmc.envs.rig_physics.RigPhysics` (the MuJoCo model every
simulated rig uses) integrated up to any wall-clock instant.

The device applies a force command the moment it arrives, not at the next tick, so the
physics is integrated lazily: :meth:`EmulatorPhysics.advance_to` steps MuJoCo (``physics_dt_s``
per step) up to the instant of each event -- a command's arrival, a tick -- and the force
changes there. A command therefore acts from the first physics step after it arrived.
"""

from __future__ import annotations

import math

import mujoco

from ..rig_options import RigOptions
from ..rig_physics import RigPhysics
from .options import EmulatorOptions

__all__ = ["EmulatorPhysics", "rig_options"]


def rig_options(options: EmulatorOptions) -> RigOptions:
    """The MuJoCo rig the emulator simulates: finite rail, the driver's full scale as the
    motor's ``ctrlrange``/``forcerange``, the emulator's masses, pole length, friction, damping
    and physics step (masses and length as scales of the MJCF's own)."""
    nominal = RigPhysics().nominal_params
    return RigOptions(
        control_timestep_s=options.physics_dt_s,
        cart_mass_scale=options.cart_mass_kg / nominal.cart_mass_kg,
        pole_mass_scale=options.pole_mass_kg / nominal.pole_mass_kg,
        pole_length_scale=options.pole_length_m / nominal.pole_length_m,
        rail="finite",
        rail_half_travel_m=options.rail_half_travel_m,
        force_limit_n=options.newtons_per_full_scale,
        cart_friction_n=options.cart_friction_n,
        cart_damping_ns_m=options.cart_damping_ns_m,
        pivot_damping_nms_rad=options.pivot_damping_nms_rad,
    )


class EmulatorPhysics:
    """MuJoCo cart-pendulum with the rig's motor and rail (see :class:`EmulatorOptions`).

    The motor's ``ctrlrange``/``forcerange`` is the driver's full scale; the rail's hard stops
    are the slider's joint limits at ``+-rail_half_travel_m``. Time ``t_s`` counts from power-up.
    """

    def __init__(self, options: EmulatorOptions):
        self.rig = rig = RigPhysics(rig_options(options))
        self.model, self.data = rig.model, rig.data
        a = rig.addresses
        self._qx, self._qth, self._vx, self._vth = a.q_x, a.q_theta, a.v_x, a.v_theta
        self._h = float(self.model.opt.timestep)
        rig.set_state(options.theta0_rad, 0.0, options.x0_m, 0.0)
        rig.warnings.rebase()
        self.t_s = 0.0
        self._steps = 0
        #: Set once MuJoCo has warned (the device then latches INTERNAL).
        self.warning: str | None = None

    def advance_to(self, t_s: float) -> None:
        """Integrate with the current force up to ``t_s`` [s since power-up] (whole steps)."""
        n = math.floor((t_s - self.t_s) / self._h + 1e-6)
        if n <= 0:
            return
        mujoco.mj_step(self.model, self.data, n)
        self._steps += n
        self.t_s = self._steps * self._h
        if self.warning is None and self.rig.warnings.rose():
            self.warning = self.rig.warning_message()

    def set_force(self, force_n: float) -> None:
        """Motor force on the cart along +x [N], held until the next call."""
        self.data.ctrl[0] = force_n

    @property
    def theta(self) -> float:
        """True pole angle [rad]."""
        return float(self.data.qpos[self._qth])

    @property
    def x(self) -> float:
        """True cart position [m]."""
        return float(self.data.qpos[self._qx])

    @property
    def theta_dot(self) -> float:
        """True pole rate [rad/s]."""
        return float(self.data.qvel[self._vth])

    @property
    def x_dot(self) -> float:
        """True cart velocity [m/s]."""
        return float(self.data.qvel[self._vx])
