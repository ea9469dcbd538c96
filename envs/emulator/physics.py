"""The emulated rig's mechanics: ``models/cart_pendulum.xml`` (through
:func:`envs.mujoco_rig.rig_spec`) integrated up to any wall-clock instant.

The device applies a force command the moment it arrives, not at the next tick, so the
physics is integrated lazily: :meth:`RigPhysics.advance_to` steps MuJoCo (``physics_dt_s``
per step) up to the instant of each event -- a command's arrival, a tick -- and the force
changes there. A command therefore acts from the first physics step after it arrived.
"""

from __future__ import annotations

import math

import mujoco

from ftsmc.models import CartPoleParameters

from ..mujoco_rig import rig_spec
from .options import EmulatorOptions

__all__ = ["RigPhysics"]


class RigPhysics:
    """MuJoCo cart-pendulum with the rig's motor and rail (see :class:`EmulatorOptions`).

    The motor's ``ctrlrange``/``forcerange`` is the driver's full scale; the rail's hard stops
    are the slider's joint limits at ``+-rail_half_travel_m``. Time ``t_s`` counts from power-up.
    """

    def __init__(self, options: EmulatorOptions):
        spec = rig_spec(
            rail="finite",
            rail_half_travel_m=options.rail_half_travel_m,
            force_limit_n=options.newtons_per_full_scale,
            cart_friction_n=options.cart_friction_n,
            cart_damping_ns_m=options.cart_damping_ns_m,
            pivot_damping_nms_rad=options.pivot_damping_nms_rad,
            params=CartPoleParameters(options.cart_mass_kg, options.pole_mass_kg,
                                      options.pole_length_m),
            timestep_s=options.physics_dt_s,
        )
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._qx = int(m.joint("slider").qposadr[0])
        self._qth = int(m.joint("hinge").qposadr[0])
        self._vx = int(m.joint("slider").dofadr[0])
        self._vth = int(m.joint("hinge").dofadr[0])
        self._h = float(m.opt.timestep)
        self.data.qpos[self._qth] = options.theta0_rad
        self.data.qpos[self._qx] = options.x0_m
        mujoco.mj_forward(m, self.data)
        self._warnings = self.data.warning.number
        self._no_warnings = self._warnings.tobytes()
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
        if self._warnings.tobytes() != self._no_warnings and self.warning is None:
            self.warning = f"MuJoCo warning at t = {self.t_s:.4f} s: {self._warnings.tolist()}"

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
