"""``N`` swing-up supervisors stepped together: :class:`BatchSwingUp`.

The array twin of :class:`ftsmc.swingup.SwingUpSupervisor`, operation for operation, with its
FTSMC law as a :class:`ftsmc.batch.BatchFTSMC`; a change to the scalar supervisor goes here
too (``tests/test_batch.py`` compares the two bit for bit with varied gains).

Controller core: numpy and math only, no simulator.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from .batch import BatchFTSMC
from .elementary import IGNORE_FP_ERRORS, Exact, Fast, saturate_array, sgn_array, stack_floats
from .errors import ConfigError
from .swingup import BALANCE, SWING_UP, SupervisorGains, SwingUpSupervisor

__all__ = ["BatchSwingUp"]


#: The :class:`~ftsmc.swingup.SupervisorGains` fields, each stacked into an array.
_SUPERVISOR_GAINS = tuple(f.name for f in dataclasses.fields(SupervisorGains))


class BatchSwingUp:
    """``N`` :class:`~ftsmc.swingup.SwingUpSupervisor` s evaluated together.

    Each instance switches on its own (hysteresis, catch resets its law); the FTSMC law
    (:class:`BatchFTSMC`) is stepped only for the instances in balance, so its integral and
    adaptive gains evolve exactly as in the scalar supervisor.

    Attributes
    ----------
    mode : ndarray of int (N,)
        0 swing-up, 1 balance (:data:`ftsmc.swingup.MODES`).
    switches : ndarray of int (N,)
        Mode switches of each instance.
    """

    uses_cart_state = True

    def __init__(self, supervisors: Sequence[SwingUpSupervisor], exact: bool = True):
        sups = list(supervisors)
        if not sups or not all(isinstance(s, SwingUpSupervisor) for s in sups):
            raise ConfigError("batch.supervisors", "SwingUpSupervisor instances",
                              sorted({type(s).__name__ for s in sups}))
        dts = {s.dt for s in sups}
        if len(dts) != 1:
            raise ConfigError("batch.supervisors dt", "the same for every supervisor",
                              sorted(dts))
        self.supervisors = sups
        self.n = len(sups)
        self.dt = sups[0].dt
        self.name = sups[0].name
        self.law = BatchFTSMC([s.law for s in sups], exact=exact)
        self._fn = Exact if exact else Fast
        self._two = np.full(self.n, 2.0)
        self.internal_fields = ("mode", "energy_j", "theta_ref", "theta_ref_dot",
                                *self.law.internal_fields)
        self.u_limit = stack_floats(s.u_limit for s in sups)
        # The nominal constants, computed from each supervisor's public parameters with the
        # scalar supervisor's own expressions (so the floats are the same).
        params = [s.params for s in sups]
        self._m = stack_floats(p.pole_mass_kg for p in params)
        self._M = stack_floats(p.total_mass_kg for p in params)
        self._L = stack_floats(p.half_length_m for p in params)
        self._g = stack_floats(p.gravity_m_s2 for p in params)
        self._J = stack_floats(p.pole_inertia_pivot_kgm2 for p in params)
        self._mgl = stack_floats(p.pole_mass_kg * p.gravity_m_s2 * p.half_length_m for p in params)
        self._lam = stack_floats(s.upright_rate_s for s in sups)
        self._stop_gain = stack_floats(0.5 / (p.gravity_m_s2 * math.tan(s.gains.center_max_rad))
                                 for p, s in zip(params, sups, strict=True))
        for name in _SUPERVISOR_GAINS:
            setattr(self, name, stack_floats(getattr(s.gains, name) for s in sups))
        self._integral = self.center_ki_rad_s_m > 0.0
        self._int_bound = np.where(self._integral, self.center_max_rad
                                   / np.where(self._integral, self.center_ki_rad_s_m, 1.0),
                                   math.inf)
        self._feedforward = self.cart_feedforward_rad_s > 0.0
        self._a1 = stack_floats(s.upright_linearisation[0] for s in sups)
        self._b0 = stack_floats(s.upright_linearisation[1] for s in sups)
        steps = [s.prediction_steps for s in sups]
        #: Prediction periods of each instance; the force history is ``max`` long and an
        #: instance predicts over its last ``steps`` (the others are masked out).
        self._steps = np.array(steps, dtype=np.int64)
        self._horizon = max(steps)
        self.reset()

    @classmethod
    def from_supervisors(cls, supervisors: Sequence[SwingUpSupervisor], exact: bool = True
                         ) -> BatchSwingUp:
        """Stack scalar supervisors (same ``dt``; their laws and ``exact`` as for
        :meth:`BatchFTSMC.from_laws`)."""
        return cls(supervisors, exact=exact)

    def reset(self) -> None:
        """Every instance back to swing-up, as :meth:`SwingUpSupervisor.reset`."""
        n = self.n
        self.law.reset()
        self.mode = np.full(n, SWING_UP, dtype=np.int64)
        self.switches = np.zeros(n, dtype=np.int64)
        self.saturated = np.zeros(n, dtype=bool)
        self._pos = np.zeros(n)
        self._vel = np.zeros(n)
        self._xr = np.zeros(n)
        self._vr = np.zeros(n)
        self._x_int = np.zeros(n)
        self._margin = np.array(self.energy_margin, dtype=float)  # adapted E0 / (m g L)
        self._forces = np.zeros((self._horizon, n))  # last forces, oldest first [N]
        self._armed = np.zeros(n, dtype=bool)
        self._prev_th = np.full(n, math.pi)
        self._prev_rate = np.zeros(n)
        self._last = np.zeros((len(self.internal_fields), n))

    def internals(self) -> np.ndarray:
        """``(len(internal_fields), N)`` after the last :meth:`compute_cart_pole`."""
        return self._last

    def compute_cart_pole(self, t, theta, theta_dot, x, x_dot, r, r_dot, r_ddot) -> np.ndarray:
        """Forces [N] (N,) for the full states and the pole references, as
        :meth:`SwingUpSupervisor.compute_cart_pole` instance by instance."""
        with np.errstate(**IGNORE_FP_ERRORS):
            return self._compute(t, np.asarray(theta, dtype=float),
                                 np.asarray(theta_dot, dtype=float), np.asarray(x, dtype=float),
                                 np.asarray(x_dot, dtype=float), r, r_dot, r_ddot)

    def _compute(self, t, theta, theta_dot, x, x_dot, r, r_dot, r_ddot):
        th = math.pi - np.mod(math.pi - theta, 2.0 * math.pi)  # wrap_angle
        energy = 0.5 * self._J * theta_dot * theta_dot + self._m * self._g * self._L * (
            np.cos(th) - 1.0)
        mode = self.mode
        abs_th = np.abs(th)
        # in_catch_region
        catch = (mode == SWING_UP) & (abs_th < self.catch_angle_rad) \
            & (np.abs(theta_dot) < self.catch_rate_rad_s) \
            & (np.abs(th + theta_dot / self._lam) < self.catch_capture_rad) \
            & (np.abs(self._stopping_point(x, x_dot + self._catch_velocity_change(th, theta_dot)))
               < self.catch_cart_m)
        release = (mode == BALANCE) & (abs_th > self.release_angle_rad)
        n = self.n
        r = np.broadcast_to(np.asarray(r, dtype=float), (n,))
        r_dot = np.broadcast_to(np.asarray(r_dot, dtype=float), (n,))
        r_ddot = np.broadcast_to(np.asarray(r_ddot, dtype=float), (n,))
        if catch.any():
            self.law.reset(catch)
            for state in (self._xr, self._vr, self._x_int):
                state[catch] = 0.0
            self._pos = np.where(catch, th - r, self._pos)  # bumpless transfer
            self._vel = np.where(catch, theta_dot - r_dot, self._vel)
        self.switches += catch | release
        mode = np.where(catch, BALANCE, np.where(release, SWING_UP, mode))
        self.mode = mode
        balance = mode == BALANCE
        nan = np.full(n, math.nan)

        if balance.any():
            u_balance, ref, ref_dot = self._balance(t, th, theta_dot, x, x_dot, r, r_dot, r_ddot,
                                                    balance)
            law_internals = np.where(balance, self.law.internals(), math.nan)
        else:
            u_balance = ref = ref_dot = nan
            law_internals = np.full((len(self.law.internal_fields), n), math.nan)

        if not balance.all():
            self._adapt_energy_target(th, theta_dot, ~balance)
            u = np.where(balance, u_balance, self._swing(th, theta_dot, x, x_dot, energy))
            ref = np.where(balance, ref, math.nan)
            ref_dot = np.where(balance, ref_dot, math.nan)
        else:
            u = u_balance
        lim = self.u_limit
        high = u > lim
        low = u < -lim
        self.saturated = high | low
        u = np.where(high, lim, np.where(low, -lim, u))
        if self._horizon:
            self._forces = np.concatenate((self._forces[1:], u[None, :]))
        self._last = np.concatenate((np.stack((mode.astype(float), energy, ref, ref_dot)),
                                     law_internals))
        return u

    def _catch_velocity_change(self, theta, theta_dot):
        """``SwingUpSupervisor.catch_velocity_change`` for every instance."""
        w = self.reference_filter_rad_s
        return (-4.0 / 3.0 * self._L * theta_dot
                - self._g * (2.0 * theta / w + theta_dot / (w * w)))

    def _stopping_point(self, x, x_dot):
        """``SwingUpSupervisor.stopping_point`` for every instance."""
        return x + x_dot * self.lean_lag_s + x_dot * np.abs(x_dot) * self._stop_gain

    def _adapt_energy_target(self, th, theta_dot, swing):
        """``SwingUpSupervisor._adapt_energy_target`` for the instances in ``swing``."""
        prev_th, prev_rate = self._prev_th, self._prev_rate
        self._prev_th = np.where(swing, th, prev_th)
        self._prev_rate = np.where(swing, theta_dot, prev_rate)
        low = np.abs(th) > 0.5 * math.pi
        step = self.energy_margin_step
        candidate = swing & ~low & self._armed & (step != 0.0)
        over = candidate & (((prev_th < 0.0) & (th >= 0.0)) | ((th < 0.0) & (prev_th >= 0.0)))
        short = candidate & ~over & (prev_rate * theta_dot < 0.0)
        changed = over | short
        moved = np.minimum(self.energy_margin_max,
                           np.maximum(-self.energy_margin_max,
                                      self._margin + np.where(over, -step, step)))
        self._margin = np.where(changed, moved, self._margin)
        self._armed = np.where(swing & low, True, np.where(changed, False, self._armed))

    def _balance(self, t, th, theta_dot, x, x_dot, r, r_dot, r_ddot, balance):
        """``SwingUpSupervisor._balance`` for the instances in ``balance``."""
        dt = self.dt
        w = self.cart_feedforward_rad_s
        ff = self._feedforward & balance
        xr, vr = self._xr, self._vr
        if ff.any():
            a_d = (4.0 / 3.0 * self._L * r_ddot - self._g * np.sin(r)) / np.cos(r)
            self._xr = np.where(ff, xr + dt * vr, xr)
            self._vr = np.where(ff, vr + dt * (a_d - 2.0 * w * vr - w * w * xr), vr)
            cx = np.where(ff, x - xr, x)
            cv = np.where(ff, x_dot - vr, x_dot)
        else:
            cx, cv = x, x_dot
        cmax = self.center_max_rad
        raw = self.center_kx_rad_m * cx + self.center_kv_rad_s_m * cv \
            + self.center_ki_rad_s_m * self._x_int
        lean = cmax * saturate_array(raw / cmax)
        brake = (self.center_rail_m > 0.0) & (x * x_dot > 0.0) & (
            np.abs(self._stopping_point(x, x_dot)) > self.rail_limit_m - self.center_rail_m)
        lean = np.where(brake, cmax * sgn_array(x), lean)  # the rail is near
        grow = balance & self._integral & (np.abs(raw) < cmax)
        if grow.any():
            v = self._x_int + dt * cx
            bound = self._int_bound
            v = np.where(v < bound, v, bound)  # min(bound, v)
            v = np.where(v > -bound, v, -bound)  # max(-bound, v)
            self._x_int = np.where(grow, v, self._x_int)
        wn = self.reference_filter_rad_s
        pos, vel = self._pos, self._vel
        acc = wn * wn * (lean - pos) - 2.0 * wn * vel
        self._pos = np.where(balance, pos + dt * vel, pos)
        self._vel = np.where(balance, vel + dt * acc, vel)
        ref, ref_dot, ref_ddot = r + pos, r_dot + vel, r_ddot + acc
        th_p, rate_p = self._predict_pole(th, theta_dot)
        u = self.law.compute(t, th_p, rate_p, ref, ref_dot, ref_ddot, active=balance)
        return u, ref, ref_dot

    def _predict_pole(self, th, theta_dot):
        """``SwingUpSupervisor.predict_pole`` for every instance (each over its own last
        ``prediction_steps`` forces)."""
        a1, b0, dt = self._a1, self._b0, self.dt
        h = self._horizon
        for i in range(h):
            on = self._steps >= h - i
            th, theta_dot = (np.where(on, th + dt * theta_dot, th),
                             np.where(on, theta_dot + dt * (a1 * th + b0 * self._forces[i]),
                                      theta_dot))
        return th, theta_dot

    def _swing(self, th, theta_dot, x, x_dot, energy):
        """``SwingUpSupervisor._swing`` for every instance."""
        amax = self.max_swing_accel_m_s2
        cos_th = np.cos(th)
        direction = np.where(theta_dot * cos_th < 0.0, -1.0, 1.0)  # sgn, with 0 -> 1
        deficit = (self._margin * self._mgl - energy) / self._mgl
        accel = amax * saturate_array(self.energy_gain * deficit * direction / amax)
        accel = accel - (self.swing_center_kx * x + self.swing_center_kv * x_dot)
        margin = self.rail_limit_m - np.abs(x)
        brake = (margin < self.rail_brake_m) & (x * x_dot > 0)
        accel = np.where(brake, -sgn_array(x) * amax * 1.5, accel)
        hi = 2.0 * amax
        lo = -2.0 * amax
        accel = np.where(accel < hi, accel, hi)  # min(2 a_max, accel)
        accel = np.where(accel > lo, accel, lo)  # max(-2 a_max, ...)
        friction = self.cart_friction_n * self._fn.tanh(x_dot / self.friction_velocity_m_s) \
            + self.cart_damping_ns_m * x_dot
        # force_for_acceleration
        s = np.sin(th)
        theta_ddot = 0.75 / self._L * (self._g * s + cos_th * accel)
        theta_dot_sq = self._fn.power(theta_dot, self._two)
        return self._M * accel - self._m * self._L * (cos_th * theta_ddot
                                                      - theta_dot_sq * s) + friction
