"""N MuJoCo cart-pendulum rigs stepped together: :class:`BatchMujocoCartPendulum`.

The batch takes ``N`` fully built :class:`envs.mujoco_rig.MujocoCartPendulum` instances (each
with its own perturbed model, guard, sensors, disturbances and seed, all validated by the
single-env constructor) and steps them on one :class:`mujoco.batch.Batch`: MuJoCo 4's thread pool
runs the ``N`` simulations of a step in C (bit-identical to one ``mj_step`` loop per
simulation, at any thread count), each on its own compiled model (``Batch.set_models``).
Everything the single env does in Python around ``mj_step`` is done here on arrays of shape
``(N,)``, in the same order and with the same arithmetic:

1. the safety guard (:mod:`envs.safety`): non-finite commands (raise -> the instance ends with an
   error; ``"stop"`` -> safe stop), soft rail stop on the true cart position, clamp, rate limit,
   with the guard's counters;
2. the theta-channel disturbance as the hinge torque that adds ``d`` to theta'' (and the cart,
   pole-force and pole-torque disturbances), re-evaluated at every physics step;
3. the measurement chain (:mod:`envs.sensors`): position noise, encoder quantisation, velocity
   from counts, velocity noise, delay. Noise comes from each env's own generator, drawn in blocks
   (the same stream as one draw per step);
4. termination: safety stop, duration reached, MuJoCo warning (the instance ends with an error,
   where the single env raises :class:`envs.mujoco_rig.MujocoWarningError`).

An instance that has ended is no longer stepped (``Batch.step(ids)``), so the others go on.

The rigs must share the model layout (``nq``, ``nv``, ``na``, ``nu``), the control period and the
number of physics substeps; everything else may differ per instance. The batch reads the
configuration of the envs it is given (their guard, sensors and disturbances) and drives their
compiled models; the envs themselves are only reset, never stepped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np
from mujoco import batch as mj_batch

from ftsmc import disturbances as dist
from ftsmc.errors import ConfigError

from .mujoco_rig import _WARNING_NAMES, MujocoCartPendulum
from .safety import UnsafeCommandError

__all__ = ["BatchMujocoCartPendulum", "VectorDisturbance"]

_OBS = ("theta", "theta_dot", "x", "x_dot")
#: Disturbances that depend on time only: evaluated once per distinct object and step.
_TIME_ONLY = (dist.NoDisturbance, dist.PaperVdpDisturbance, dist.Triangle, dist.Square,
              dist.Step, dist.Impulse, dist.WhiteNoise)
#: Noise samples drawn per refill of an instance's block.
_NOISE_BLOCK = 1024


class VectorDisturbance:
    """``N`` disturbances ``d_i(t, x1_i, x2_i, u_i)`` evaluated as one array.

    Instances whose disturbance objects are equal share one evaluation. Time-only disturbances
    are evaluated once per step (the scalar call); the paper's pendulum disturbance is vectorised
    term by term in the scalar order; sums are added term by term from 0 as ``sum()`` does;
    anything else is called instance by instance.
    """

    def __init__(self, disturbances: Sequence[dist.Disturbance]):
        self.n = len(disturbances)
        distinct: list[dist.Disturbance] = []
        members: list[list[int]] = []
        for i, d in enumerate(disturbances):
            for j, known in enumerate(distinct):
                if known is d or known == d:
                    members[j].append(i)
                    break
            else:
                distinct.append(d)
                members.append([i])
        self._groups = [(d, np.asarray(idx), len(idx) == self.n)
                        for d, idx in zip(distinct, members, strict=True)]
        #: True when every instance has the zero disturbance.
        self.zero = all(isinstance(d, dist.NoDisturbance) for d in distinct)

    def __call__(self, t: float, x1: np.ndarray, x2: np.ndarray, u: np.ndarray) -> np.ndarray:
        out = np.zeros(self.n)
        for d, idx, everyone in self._groups:
            if isinstance(d, dist.NoDisturbance):
                continue
            if everyone:
                out[:] = _evaluate(d, t, x1, x2, u)
            else:
                out[idx] = _evaluate(d, t, x1[idx], x2[idx], u[idx])
        return out


def _evaluate(d: dist.Disturbance, t: float, x1: np.ndarray, x2: np.ndarray, u: np.ndarray):
    if isinstance(d, _TIME_ONLY):
        return d(t, 0.0, 0.0, 0.0)
    if isinstance(d, dist.PaperPendulumDisturbance):
        return 0.3 * np.cos(x1) + 0.2 * math.cos(math.pi * t) + 0.1 * math.sin(1.5 * t) * u
    if isinstance(d, dist.Sum):
        total = 0.0
        for term in d.terms:
            total = total + _evaluate(term, t, x1, x2, u)
        return total
    return np.array([d(t, float(a), float(b), float(c)) for a, b, c in zip(x1, x2, u,
                                                                          strict=True)])


class BatchMujocoCartPendulum:
    """``N`` :class:`~envs.mujoco_rig.MujocoCartPendulum` rigs stepped together.

    Parameters
    ----------
    envs : sequence of MujocoCartPendulum
        The rigs (validated by their constructor); same layout, control period and substeps.
    nthread : int
        Threads of :class:`mujoco.batch.Batch` (0 = one per CPU).

    Attributes
    ----------
    n : int
        Number of rigs.
    active : ndarray of bool (N,)
        Rigs that are still running (not ended, not failed).
    last : ndarray of bool (N,)
        Rigs whose run ended at the latest :meth:`step` (safety stop or duration reached).
    stop_reason : list of str or None
        Why each rig's run ended, as ``MujocoCartPendulum.stop_reason``.
    error : list of str or None
        The exception a rig's single env would have raised (unsafe command, MuJoCo warning).
    steps : ndarray of int (N,)
        Control periods each rig has run.
    """

    def __init__(self, envs: Sequence[MujocoCartPendulum], nthread: int = 0):
        envs = list(envs)
        if not envs or not all(isinstance(e, MujocoCartPendulum) for e in envs):
            raise ConfigError("batch.envs", "MujocoCartPendulum instances",
                              sorted({type(e).__name__ for e in envs}))
        first = envs[0]
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        layout = _layout(first, spec)
        for e in envs:
            for what, a, b in (("control_timestep_s", e._dt, first._dt),
                               ("physics_substeps", e._substeps, first._substeps),
                               ("model layout (state size, nq, nv, na, nu)", _layout(e, spec),
                                layout),
                               ("joint addresses", (e._qx, e._qth, e._vx, e._vth, e._actuator,
                                                    e._pole_body),
                                (first._qx, first._qth, first._vx, first._vth,
                                 first._actuator, first._pole_body))):
                if a != b:
                    raise ConfigError(f"batch.envs {what}", f"the same for every rig ({b})", a)
        self.envs = envs
        self.n = n = len(envs)
        self.dt = first._dt
        self._substeps = first._substeps
        self._h = first._h
        self._qx, self._qth, self._vx, self._vth = first._qx, first._qth, first._vx, first._vth
        self._act = first._actuator
        self._pole_body = first._pole_body
        self._spec = spec
        self._batch = mj_batch.Batch(first.mj_model, n, nthread=nthread)
        self._batch.set_models([e.mj_model for e in envs])
        b = self._batch
        self._qpos, self._qvel, self._ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self._qacc = b.bind("qacc")
        self._actuator_force = b.bind("actuator_force")
        self._max_steps = np.array([e._max_steps for e in envs], dtype=np.int64)

        # -- guard, per rig
        guards = [e.guard for e in envs]
        self.force_limit_n = np.array([g.force_limit_n for g in guards])
        self._max_step = np.array([g._max_step for g in guards])
        self._rate_limited = bool(np.isfinite(self._max_step).any())
        self.soft_rail_limit_m = np.array([g.soft_rail_limit_m for g in guards])
        self._nonfinite_stop = np.array([g.nonfinite == "stop" for g in guards])

        # -- disturbances, per rig
        self._theta_dist = VectorDisturbance([e.disturbance for e in envs])
        self._mxx = np.array([e._mxx for e in envs])
        self._jp = np.array([e._jp for e in envs])
        self._ml = np.array([e._ml for e in envs])
        self._mxx_jp = self._mxx * self._jp
        self._cart_force = [(i, e._cart_force) for i, e in enumerate(envs)
                            if e._cart_force is not None]
        self._pole_force = [(i, e._pole_force) for i, e in enumerate(envs)
                            if e._pole_force is not None]
        self._pole_torque = [(i, e._pole_torque) for i, e in enumerate(envs)
                             if e._pole_torque is not None]
        self._disturbed = np.array([e._disturbed for e in envs])
        self._any_disturbed = bool(self._disturbed.any())
        self._all_disturbed = bool(self._disturbed.all())
        if self._any_disturbed:
            self._qfrc = b.bind("qfrc_applied")
            self._xfrc = b.bind("xfrc_applied")

        # -- measurement chain, per rig
        ms = [e._measurement for e in envs]
        self._plain = all(m.plain for m in ms)
        self._pole_enc = np.array([m.pole_encoder is not None for m in ms])
        self._pole_cpu = np.array([m.pole_encoder.counts_per_unit if m.pole_encoder else 1.0
                                   for m in ms])
        self._pole_step = np.array([m.pole_encoder.step if m.pole_encoder else 1.0 for m in ms])
        self._cart_enc = np.array([m.cart_encoder is not None for m in ms])
        self._cart_cpu = np.array([m.cart_encoder.counts_per_unit if m.cart_encoder else 1.0
                                   for m in ms])
        self._cart_step = np.array([m.cart_encoder.step if m.cart_encoder else 1.0 for m in ms])
        self._vel_est = np.array([m.velocity_estimators is not None for m in ms])
        self._vel_alpha = np.array([m.velocity_estimators[0].alpha if m.velocity_estimators
                                    else 1.0 for m in ms])
        self._vel_inv_dt = np.array([m.velocity_estimators[0]._inv_dt if m.velocity_estimators
                                     else 1.0 for m in ms])
        self._noisy = np.array([m.noise.active for m in ms])
        self._noise_std = np.stack([m.noise.std for m in ms])
        self._noise_rngs = [m.noise.rng for m in ms]
        self._delay = np.array([m.delay.steps for m in ms], dtype=np.int64)
        self._any_delay = bool(self._delay.any())
        # Not reset here: a reset consumes each env's reset measurement (and noise draw), so
        # the caller's reset() is the one a single-env run makes.
        self._needs_reset = True

    # -- episode ----------------------------------------------------------------------------

    def reset(self) -> dict[str, np.ndarray]:
        """Reset every rig (``MujocoCartPendulum.reset`` on each, which also consumes its reset
        measurement) and load its state into the batch; returns the first observations."""
        n = self.n
        b = self._batch
        obs = np.empty((4, n))
        for i, e in enumerate(self.envs):
            ts = e.reset()
            obs[:, i] = [ts.observation[k] for k in _OBS]
            mujoco.mj_getState(e.mj_model, e.mj_data, b.state[i], self._spec)
        self._warning_base = b.warning[..., 1].copy()
        self.active = np.ones(n, dtype=bool)
        self._everyone = True
        self.changed = False
        self.last = np.zeros(n, dtype=bool)
        self.last_any = False
        self._period = 0
        self._next_end = int(self._max_steps.min()) - 1
        self.stop_reason: list[str | None] = [None] * n
        self.error: list[str | None] = [None] * n
        self.steps = np.zeros(n, dtype=np.int64)
        self.counters = {k: np.zeros(n, dtype=np.int64)
                         for k in ("nonfinite", "clamped", "rate_limited", "soft_limit_stops")}
        self._last_force = np.zeros(n)
        self.applied_force_n = np.zeros(n)
        self.theta_ddot = np.zeros(n)
        self.x_ddot = np.zeros(n)
        # Measurement state as each env's reset left it.
        ms = [e._measurement for e in self.envs]
        est = [m.velocity_estimators for m in ms]
        self._est_pos = np.array([[v[0]._position, v[1]._position] if v else [0.0, 0.0]
                                  for v in est]).T.copy()
        self._est_vel = np.array([[v[0]._velocity, v[1]._velocity] if v else [0.0, 0.0]
                                  for v in est]).T.copy()
        self._noise = np.zeros((n, _NOISE_BLOCK, 4))
        self._noise_index = _NOISE_BLOCK
        depth = int(self._delay.max()) + 1
        self._history = np.repeat(obs[None], depth, axis=0)
        self._pushes = 0
        self._obs = obs
        self._needs_reset = False
        return self.observation()

    def observation(self) -> dict[str, np.ndarray]:
        """The latest observation of every rig, by name (each (N,))."""
        return {k: self._obs[j] for j, k in enumerate(_OBS)}

    def deactivate(self, mask: np.ndarray) -> None:
        """Stop stepping the rigs where ``mask`` is True (their runs are over)."""
        self._set_active(self.active & ~np.asarray(mask, dtype=bool))

    def guard_counters(self, i: int) -> dict[str, int]:
        """Rig ``i``'s guard counters, as ``SafetyGuard.counters``."""
        return {k: int(v[i]) for k, v in self.counters.items()}

    # -- step -------------------------------------------------------------------------------

    def step(self, force_n: np.ndarray) -> dict[str, np.ndarray]:
        """Send ``force_n`` (N,) [N] to the active rigs for one control period.

        Returns the observations (N,) by name; :attr:`last` marks the rigs whose run ended
        with this step, :attr:`error` those that failed (both leave :attr:`active`), and
        :attr:`changed` is True when any rig left :attr:`active` during it.
        """
        if self._needs_reset:
            raise RuntimeError("BatchMujocoCartPendulum: call reset() before the first step()")
        self.changed = False
        if self.last_any:
            self.last = np.zeros(self.n, dtype=bool)
            self.last_any = False
        u = np.asarray(force_n, dtype=float)
        force, stopped = self._guard(u, self._qpos[:, self._qx], self.active)
        everyone = self._everyone
        if everyone:
            ids = None
            self._ctrl[:, 0] = force
        else:
            active = self.active
            ids = np.flatnonzero(active)
            if ids.size == 0:
                return self.observation()
            self._ctrl[:, 0] = np.where(active, force, self._ctrl[:, 0])
        try:
            if self._any_disturbed:
                self._step_disturbed(force, ids)
            else:
                self._batch.step(ids)
                self._record_diagnostics()
                if self._substeps > 1:
                    self._batch.step(ids, nstep=self._substeps - 1)
        except mj_batch.SimulationError as exc:
            for i in exc.ids:
                self._fail(int(i), f"MuJoCo error: {self._batch.error(int(i))}")
        numbers = self._batch.warning[..., 1]
        if (numbers != self._warning_base).any():
            self._check_warnings(numbers)
        qpos, qvel = self._qpos, self._qvel
        true = np.stack((qpos[:, self._qth], qvel[:, self._vth], qpos[:, self._qx],
                         qvel[:, self._vx]))
        measured = true if self._plain else self._measure(true)
        if self._everyone:
            self.steps += 1
            self._obs = measured
        else:
            active = self.active
            self.steps += active
            self._obs = np.where(active, measured, self._obs)
        if stopped is not None or self._period >= self._next_end:
            self._end(stopped)
        self._period += 1
        return self.observation()

    def _end(self, stopped: np.ndarray | None) -> None:
        """Mark the rigs whose run ends with this period (safety stop, duration reached)."""
        active = self.active
        ended = active & (self.steps >= self._max_steps)
        if stopped is not None:
            ended |= active & stopped
        if ended.any():
            for i in np.flatnonzero(ended):
                if self.stop_reason[i] is None:
                    self.stop_reason[i] = "duration reached"
            self.last = ended
            self.last_any = True
            self._set_active(active & ~ended)
        remaining = self._max_steps[self.active]
        self._next_end = int(remaining.min()) - 1 if remaining.size else 2**62

    def _set_active(self, active: np.ndarray) -> None:
        self.changed = self.changed or bool((active != self.active).any())
        self.active = active
        self._everyone = bool(active.all())

    def _guard(self, u: np.ndarray, x: np.ndarray, active: np.ndarray):
        """:meth:`envs.safety.SafetyGuard.filter`, rig by rig; returns the forces to send and
        the rigs stopped by it now (``None`` when none)."""
        stopped = None
        force = u
        finite = np.isfinite(u)
        if not finite.all() and not finite[active].all():
            stopped = np.zeros(self.n, dtype=bool)
            bad = active & ~finite
            self.counters["nonfinite"] += bad
            for i in np.flatnonzero(bad):
                if self._nonfinite_stop[i]:
                    self.stop_reason[i] = f"safe stop: non-finite force command {float(u[i])!r} N"
                    stopped[i] = True
                else:
                    self._fail(int(i), str(UnsafeCommandError(
                        f"non-finite force command {float(u[i])!r} N rejected by the safety "
                        "guard (never sent to the actuator)")))
            force = np.where(bad, 0.0, u)
            active = self.active
        soft = self.soft_rail_limit_m
        inside = np.abs(x) <= soft
        if not inside.all():
            beyond = active & ~inside
            if stopped is not None:
                beyond &= ~stopped
            if beyond.any():
                self.counters["soft_limit_stops"] += beyond
                for i in np.flatnonzero(beyond):
                    self.stop_reason[i] = (f"safe stop: cart at x = {float(x[i]):.4f} m beyond "
                                           f"the soft rail limit {float(soft[i]):g} m")
                stopped = beyond if stopped is None else (stopped | beyond)
        lim = self.force_limit_n
        high = force > lim
        low = force < -lim
        clamped = high | low
        if clamped.any():
            counted = clamped & active
            if stopped is not None:
                counted &= ~stopped
            self.counters["clamped"] += counted
            force = np.where(high, lim, np.where(low, -lim, force))
        if self._rate_limited:
            step, last = self._max_step, self._last_force
            up = force - last > step
            down = last - force > step
            counted = (up | down) & active
            if stopped is not None:
                counted &= ~stopped
            self.counters["rate_limited"] += counted
            force = np.where(up, last + step, np.where(down, last - step, force))
        if stopped is not None:
            force = np.where(stopped, 0.0, force)
        if self._rate_limited:
            self._last_force = np.where(active, force, self._last_force)
        return force, stopped

    def _record_diagnostics(self) -> None:
        """Accelerations and motor force of the first physics step of this period."""
        qacc = self._qacc
        if self._everyone:
            self.theta_ddot = qacc[:, self._vth].copy()
            self.x_ddot = qacc[:, self._vx].copy()
            self.applied_force_n = self._actuator_force[:, self._act].copy()
            return
        active = self.active
        self.theta_ddot = np.where(active, qacc[:, self._vth], self.theta_ddot)
        self.x_ddot = np.where(active, qacc[:, self._vx], self.x_ddot)
        self.applied_force_n = np.where(active, self._actuator_force[:, self._act],
                                        self.applied_force_n)

    def _step_disturbed(self, force: np.ndarray, ids) -> None:
        """One control period with the disturbances re-evaluated at every physics step, as
        ``MujocoCartPendulum._step_disturbed``."""
        qpos, qvel, qfrc, xfrc = self._qpos, self._qvel, self._qfrc, self._xfrc
        # Every running rig has run the same number of periods, so they share t.
        t0, h = self._period * self.dt, self._h
        active = self.active
        for i in range(self._substeps):
            torque = np.zeros(self.n)
            for j, fn in self._pole_torque:
                torque[j] = fn(t0 + i * h)
            if not self._theta_dist.zero:
                theta = qpos[:, self._qth]
                dd = self._theta_dist(t0 + i * h, theta, qvel[:, self._vth], force)
                c = self._ml * np.cos(theta)
                # The hinge torque that adds exactly dd to theta'' with the cart free.
                torque = torque + dd * (self._mxx_jp - c * c) / self._mxx
            if self._all_disturbed and self._everyone:
                qfrc[:, self._vth] = torque
            else:
                qfrc[:, self._vth] = np.where(self._disturbed & active, torque,
                                              qfrc[:, self._vth])
            for j, fn in self._cart_force:
                qfrc[j, self._vx] = fn(t0 + i * h)
            for j, fn in self._pole_force:
                xfrc[j, self._pole_body, 0] = fn(t0 + i * h)
            self._batch.step(ids)
            if i == 0:
                self._record_diagnostics()

    def _check_warnings(self, numbers: np.ndarray) -> None:
        rose = (numbers > self._warning_base).any(axis=1) & self.active
        if rose.any():
            t = self._batch.bind("time")
            for i in np.flatnonzero(rose):
                raised = [f"{name} (count {int(a - a0)}, info {int(info)})"
                          for name, a, a0, info in zip(_WARNING_NAMES, numbers[i],
                                                       self._warning_base[i],
                                                       self._batch.warning[i, :, 0],
                                                       strict=False) if a > a0]
                self._fail(int(i), f"MuJoCo warning(s) at t = {float(t[i]):.6f} s: "
                           + ", ".join(raised) + "; the physics state is invalid (MuJoCo may "
                           "have reset it)")
            self._warning_base = numbers.copy()

    def _fail(self, i: int, message: str) -> None:
        self.error[i] = message
        self.stop_reason[i] = message
        active = self.active.copy()
        active[i] = False
        self._set_active(active)

    # -- measurement ------------------------------------------------------------------------

    def _measure(self, true: np.ndarray) -> np.ndarray:
        """``envs.mujoco_rig._Measurement.measure`` on every rig: (4, N) -> (4, N)."""
        theta, theta_dot, x, x_dot = true
        noisy = self._noisy
        if noisy.any():
            if self._noise_index == _NOISE_BLOCK:
                for i in np.flatnonzero(noisy):
                    self._noise[i] = self._noise_std[i] * self._noise_rngs[i].standard_normal(
                        (_NOISE_BLOCK, 4))
                self._noise_index = 0
            # Rigs that have ended stop drawing, as their envs would.
            nz = self._noise[:, self._noise_index]
            self._noise_index += 1
            theta = np.where(noisy, theta + nz[:, 0], theta)
            x = np.where(noisy, x + nz[:, 2], x)
        if self._pole_enc.any():
            theta = np.where(self._pole_enc,
                             np.floor(theta * self._pole_cpu + 0.5) * self._pole_step, theta)
        if self._cart_enc.any():
            x = np.where(self._cart_enc,
                         np.floor(x * self._cart_cpu + 0.5) * self._cart_step, x)
        if self._vel_est.any():
            est = self._vel_est & self.active
            pos = np.stack((theta, x))
            raw = (pos - self._est_pos) * self._vel_inv_dt
            vel = self._est_vel + self._vel_alpha * (raw - self._est_vel)
            self._est_pos = np.where(est, pos, self._est_pos)
            self._est_vel = np.where(est, vel, self._est_vel)
            theta_dot = np.where(self._vel_est, vel[0], theta_dot)
            x_dot = np.where(self._vel_est, vel[1], x_dot)
        if noisy.any():
            theta_dot = np.where(noisy, theta_dot + nz[:, 1], theta_dot)
            x_dot = np.where(noisy, x_dot + nz[:, 3], x_dot)
        sample = np.stack((theta, theta_dot, x, x_dot))
        if not self._any_delay:
            return sample
        depth = self._history.shape[0]
        self._pushes += 1
        self._history[self._pushes % depth] = sample
        return self._history[(self._pushes - self._delay) % depth, :, np.arange(self.n)].T


def _layout(env: MujocoCartPendulum, spec) -> tuple[int, ...]:
    m = env.mj_model
    return (mujoco.mj_stateSize(m, spec), m.nq, m.nv, m.na, m.nu)
