"""N MuJoCo cart-pendulum rigs stepped together: :class:`BatchMujocoCartPendulum`.

The batch takes ``N`` fully built :class:`ftsmc.envs.mujoco_rig.MujocoCartPendulum` instances (each
with its own perturbed model, guard, sensors, disturbances and seed, all validated by the
single-env constructor) and steps their compiled models (``env.rig_physics``, an
:class:`ftsmc.envs.rig_physics.RigPhysics`) on one :class:`mujoco.batch.Batch`: MuJoCo 4's thread
pool runs the ``N`` simulations of a step in C (bit-identical to one ``mj_step`` loop per
simulation, at any thread count), each on its own compiled model's numbers
(:func:`run_each_on_its_model`). Everything the single env does in Python around ``mj_step`` is
done here on arrays of shape ``(N,)``, in the same order and with the same arithmetic, by the same
classes where the speed of the scalar path allows:

1. the safety guard: :class:`ftsmc.envs.safety.GuardArray`, built from each env's
   :class:`~ftsmc.envs.safety.SafetyGuard` configuration (non-finite commands: raise -> the instance
   ends with an error, ``"stop"`` -> safe stop; soft rail stop on the true cart position, clamp,
   rate limit, with the guard's counters);
2. the theta-channel disturbance as the hinge torque that adds ``d`` to theta'' (and the cart,
   pole-force and pole-torque disturbances), re-evaluated at every physics step;
3. the measurement chain: :class:`ftsmc.envs.sensors.MeasurementChain` over the ``N`` rigs' sensor
   options, the very class the single env runs with ``N = 1`` (each rig's noise comes from its
   own generator seeded with its ``seed``);
4. termination: safety stop, duration reached, MuJoCo warning (the instance ends with an error,
   where the single env raises :class:`ftsmc.envs.mujoco_rig.MujocoWarningError`).

An instance that has ended is no longer stepped (``Batch.step(ids)``), so the others go on.

The rigs must share the model layout (``nq``, ``nv``, ``na``, ``nu``), the control period and the
number of physics substeps; everything else may differ per instance. The batch reads only the
public configuration of the envs it is given (``env.options``, ``env.guard``'s limits,
``env.rig_physics``) and drives their compiled models; the envs themselves are never stepped.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import mujoco
import numpy as np
from mujoco import batch as mj_batch

from ftsmc import disturbances as dist
from ftsmc.errors import ConfigError

from .batch_glue import GlueArrays, batch_glue
from .batch_models import (
    SHARED_OPTIONS,
    check_compatible,
    differing_fields,
    model_field,
    run_each_on_its_model,
)
from .batch_native import BatchBinding
from .batch_threads import fastest_nthread
from .mujoco_rig import MujocoCartPendulum
from .rig_physics import describe_warnings
from .safety import GuardArray, UnsafeCommandError, command_array, stopped_error
from .sensors import MeasurementChain
from .vector_disturbance import VectorDisturbance

__all__ = ["SHARED_OPTIONS", "BatchMujocoCartPendulum", "VectorDisturbance",
           "fastest_nthread",
           "run_each_on_its_model"]

_OBS = ("theta", "theta_dot", "x", "x_dot")
#: Periods whose time-only disturbances are computed ahead in one call per class.
PREFETCH_PERIODS = 256


class BatchMujocoCartPendulum:
    """``N`` :class:`~ftsmc.envs.mujoco_rig.MujocoCartPendulum` rigs stepped together.

    Parameters
    ----------
    envs : sequence of MujocoCartPendulum
        The rigs (validated by their constructor); same layout, control period and substeps.
    nthread : int or None
        Threads of :class:`mujoco.batch.Batch` (0 = one per CPU); ``None`` (default):
        :func:`fastest_nthread` of ``N``.
    native : bool
        Run each period's work around MuJoCo's step in C where the batch can have it
        (:mod:`ftsmc.envs.batch_glue`, the same floats); ``False``: always numpy's.

    Attributes
    ----------
    n : int
        Number of rigs.
    active : ndarray of bool (N,)
        Rigs that are still running (not ended, not failed).
    any_active : bool
        Whether any rig is still running.
    last : ndarray of bool (N,)
        Rigs whose run ended at the latest :meth:`step` (safety stop or duration reached).
    stop_reason : list of str or None
        Why each rig's run ended, as ``MujocoCartPendulum.stop_reason``.
    error : list of str or None
        The exception a rig's single env would have raised (unsafe command, MuJoCo warning).
    steps : ndarray of int (N,)
        Control periods each rig has run.
    guard : ftsmc.envs.safety.GuardArray
        The rigs' guards; ``guard.counters`` counts their interventions.
    physics_time_s : float
        Wall time spent in MuJoCo's batched step since :meth:`reset` [s].
    glue_reason : str or None
        Why the periods run numpy's path (``None``: the C glue, after :meth:`reset`).
    """

    def __init__(self, envs: Sequence[MujocoCartPendulum], nthread: int | None = None,
                 native: bool = True):
        envs = list(envs)
        if not envs or not all(isinstance(e, MujocoCartPendulum) for e in envs):
            raise ConfigError("batch.envs", "MujocoCartPendulum instances",
                              sorted({type(e).__name__ for e in envs}))
        check_compatible(envs)
        first = envs[0]
        self.envs = envs
        self.n = n = len(envs)
        self.dt = first.control_timestep()
        self._substeps = first.physics_substeps
        self._h = first.physics_timestep_s
        a = first.rig_physics.addresses
        self._qx, self._qth, self._vx, self._vth = a.q_x, a.q_theta, a.v_x, a.v_theta
        self._act, self._pole_body = a.actuator, a.pole_body
        #: The batch's MuJoCo threads.
        self.nthread = fastest_nthread(n) if nthread is None else nthread
        self._batch = b = mj_batch.Batch(first.mj_model, n, nthread=self.nthread)
        self._base_model = first.mj_model
        #: The model fields that differ between the rigs, given per simulation (empty: each
        #: simulation runs on its rig's own MjModel, ``Batch.set_models``).
        self.per_rig_fields = run_each_on_its_model(b, [e.mj_model for e in envs])
        self._qpos, self._qvel, self._ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self._qacc = b.bind("qacc")
        self._actuator_force = b.bind("actuator_force")
        self._max_steps = np.array([e.max_steps for e in envs], dtype=np.int64)
        self._initial = np.array([e.options.episode.initial_state for e in envs]).T
        self.guard = GuardArray([e.guard for e in envs])
        self.force_limit_n = self.guard.force_limit_n
        self.soft_rail_limit_m = self.guard.soft_rail_limit_m
        self.sensors = MeasurementChain(self.dt, [e.options.sensors for e in envs])
        self._setup_disturbances(envs)
        self._native, self._glue = bool(native), None
        self.glue_reason: str | None = "not reset yet" if native else "native=False"
        # Not reset here: the caller's reset() is the one a single-env run makes.
        self._needs_reset = True
        self._refusal: str | None = None  # why the batch stopped, if a step was refused

    @classmethod
    def from_options(cls, options: Sequence, nthread: int | None = None
                     ) -> BatchMujocoCartPendulum:
        """The batch of rigs built from :class:`ftsmc.envs.rig_options.MujocoOptions`."""
        return cls([MujocoCartPendulum.from_options(o) for o in options], nthread=nthread)

    def _setup_disturbances(self, envs: list[MujocoCartPendulum]) -> None:
        self._theta_dist = VectorDisturbance([e.disturbance for e in envs])
        self._prefetched = (0, 0)  # the periods whose disturbances are computed ahead
        inertia = np.array([e.rig_physics.theta_channel_inertia() for e in envs]).T
        self._mxx, self._jp, self._ml = inertia
        self._mxx_jp = self._mxx * self._jp
        sources = {name: [(i, e.options.disturbances.source(name)) for i, e in enumerate(envs)]
                   for name in ("disturbance_cart_force_n", "disturbance_pole_force_n",
                                "disturbance_pole_torque_nm")}
        self._cart_force, self._pole_force, self._pole_torque = (
            [(i, f) for i, f in pairs if f is not None] for pairs in sources.values())
        self._disturbed = ~self._theta_dist.none_mask
        for pairs in (self._cart_force, self._pole_force, self._pole_torque):
            for i, _ in pairs:
                self._disturbed[i] = True
        #: Rigs with a force disturbance given (cart, pole force, pole torque), with any.
        self.force_disturbed = bool(self._cart_force or self._pole_force or self._pole_torque)
        self.theta_disturbed = not self._theta_dist.zero
        self.disturbed_mask = self._disturbed
        self._glue = None  # its disturbance arrays are these
        self._any_disturbed = bool(self._disturbed.any())
        self._all_disturbed = bool(self._disturbed.all())
        if self._any_disturbed:
            self._qfrc = self._batch.bind("qfrc_applied")
            self._xfrc = self._batch.bind("xfrc_applied")

    # -- episode ----------------------------------------------------------------------------

    def reset(self) -> dict[str, np.ndarray]:
        """Put every rig at its initial state (as ``MujocoCartPendulum.reset``) and return the
        first observations; the guards and the sensors start afresh."""
        n = self.n
        b = self._batch
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        for i, e in enumerate(self.envs):
            physics = e.rig_physics
            physics.set_state(*self._initial[:, i])
            mujoco.mj_getState(physics.model, physics.data, b.state[i], spec)
        self._warning_base = b.warning[..., 1].copy()
        # A warning counter that rises changes the bytes of the batch's warning record, so a
        # copy of the whole record compared as bytes (a memcmp) finds every rise, at about a
        # fifth of the cost of summing the strided counters (3.7 against 20 us per step in
        # one line profile at N = 256).
        self._warning_bytes = b.warning.tobytes()
        self.active = np.ones(n, dtype=bool)
        self._everyone = True
        self._active_ids = None  # the running rigs' indices while some are not (_set_active)
        self.any_active = True
        self.changed = False
        self.last = np.zeros(n, dtype=bool)
        self.last_any = False
        self._period = 0
        # The period at which each rig's run began (0 here; reset_rigs restarts single rigs).
        self._start = np.zeros(n, dtype=np.int64)
        # Whether some rig began after period 0 (then each rig's time is its own).
        self._own_clocks = False
        self._next_end = int(self._max_steps.min()) - 1
        self.stop_reason: list[str | None] = [None] * n
        self.error: list[str | None] = [None] * n
        self.steps = np.zeros(n, dtype=np.int64)
        self.guard.reset()
        self.counters = self.guard.counters
        self.applied_force_n = np.zeros(n)
        self.theta_ddot = np.zeros(n)
        self.x_ddot = np.zeros(n)
        self._plain = self.sensors.plain
        self._obs = _read_only(np.stack(self.sensors.reset(*self._initial)))
        self.physics_time_s = 0.0
        self._needs_reset = False
        self._refusal = None
        self._bind_glue()
        return self.observation()

    def _bind_glue(self) -> None:
        """The C glue pointed at this reset's arrays (built on the first, or anew)."""
        if not self._native:
            return
        if self._glue is None:
            self._glue, self.glue_reason = batch_glue(self, GlueArrays(
                self._qpos, self._qvel, self._ctrl, self._qfrc if self._any_disturbed else None,
                self._qacc, self._actuator_force, self._batch.warning,
                (self._qx, self._qth, self._vx, self._vth, self._act),
                (self._mxx, self._mxx_jp, self._ml), self._disturbed))
        else:
            self._glue.bind(self)

    @property
    def next_end(self) -> int:
        """The period at which the next running rig reaches its duration."""
        return self._next_end

    def observation(self) -> dict[str, np.ndarray]:
        """The latest observation of every rig, by name (each (N,))."""
        obs = self._obs
        return {"theta": obs[0], "theta_dot": obs[1], "x": obs[2], "x_dot": obs[3]}

    def observation_array(self) -> np.ndarray:
        """The latest observation of every rig as one read-only (4, N) array, rows theta [rad],
        theta_dot [rad/s], x [m], x_dot [m/s]; a new array after every :meth:`step`."""
        return self._obs

    def deactivate(self, mask: np.ndarray) -> None:
        """Stop stepping the rigs where ``mask`` is True (their runs are over)."""
        self._set_active(self.active & ~np.asarray(mask, dtype=bool))

    def reset_rigs(self, ids: Sequence[int], envs: Sequence[MujocoCartPendulum]) -> None:
        """Start rig ``ids[k]`` afresh as ``envs[k]`` (its model, guard, duration and initial
        state), while the other rigs go on untouched: what a vector env's autoreset needs.

        Each rig's model numbers become its own (per-simulation fields, as at construction),
        its state the initial one, its guard counters zero; its run ends ``envs[k].max_steps``
        periods from now. Its sensors start as its own single env's (a rebuilt rig with a
        new noise generator from its seed, a rig restarted as itself with its noise stream
        going on), and its disturbances on its own clock, from 0 (``ftsmc.envs.sensors.
        MeasurementChain.restart``). A rig of another layout raises
        :class:`ftsmc.errors.ConfigError`.
        """
        ids, envs = [int(i) for i in ids], list(envs)
        if not ids:
            return
        # A rig restarted as the env it already is was checked when it joined the batch.
        check_compatible([self.envs[0], *(e for i, e in zip(ids, envs, strict=True)
                                          if self.envs[i] is not e)])
        # A rig restarted as the env it already is keeps its model numbers: comparing a model
        # with the base costs 3.5 ms (a profile at N = 256), and a vector env without
        # randomisation restarts the same rigs over and over.
        fresh = [self.envs[i] is not e for i, e in zip(ids, envs, strict=True)]
        replaced = [i for i, new in zip(ids, fresh, strict=True) if new]
        disturbed_before = self._any_disturbed
        for i, e in zip(ids, envs, strict=True):
            self.envs[i] = e
        if replaced:
            self._own_models(replaced)
            if disturbed_before or any(_disturbed(self.envs[i]) for i in replaced):
                self._setup_disturbances(self.envs)
        self._restart_guards(ids)
        b, spec = self._batch, mujoco.mjtState.mjSTATE_INTEGRATION
        obs = np.array(self._obs)
        for i, e in zip(ids, envs, strict=True):
            self._max_steps[i] = e.max_steps
            self._initial[:, i] = e.options.episode.initial_state
            physics = e.rig_physics
            physics.set_state(*self._initial[:, i])
            mujoco.mj_getState(physics.model, physics.data, b.state[i], spec)
            obs[:, i] = self._initial[:, i]
            self.stop_reason[i] = self.error[i] = None
            self._start[i] = self._period
        if not self._plain or not all(e.options.sensors.plain for e in envs):
            obs[:, ids] = self.sensors.restart(ids, [e.options.sensors for e in self.envs],
                                               self._initial, fresh)
            self._plain = self.sensors.plain
        mask = np.zeros(self.n, dtype=bool)
        mask[ids] = True
        self._own_clocks = True
        self.steps[mask] = 0
        self.last = self.last & ~mask
        for a in (self.applied_force_n, self.theta_ddot, self.x_ddot):
            a[mask] = 0.0
        self._warning_base[mask] = b.warning[mask, :, 1]
        self._warning_bytes = b.warning.tobytes()
        self._obs = _read_only(obs)
        self._set_active(self.active | mask)
        self._update_next_end()
        self._bind_glue()

    def _own_models(self, ids: list[int]) -> None:
        """Give rigs ``ids`` their own models' numbers in every per-simulation field."""
        fields = set(self.per_rig_fields)
        for i in ids:
            fields |= set(differing_fields([self._base_model, self.envs[i].mj_model]))
        if not fields <= mj_batch.MODEL_FIELDS:
            raise ConfigError("batch.reset_rigs envs", "models whose differing fields can be "
                              "given per simulation", sorted(fields - mj_batch.MODEL_FIELDS))
        try:
            for name in sorted(fields - set(self.per_rig_fields)):
                values = self._batch.expand(name)  # every rig's value, from the base model
                for i, e in enumerate(self.envs):
                    values[i] = model_field(e.mj_model, name)
            for name in self.per_rig_fields:
                values = self._batch.expand(name)
                for i in ids:
                    values[i] = model_field(self.envs[i].mj_model, name)
        except (RuntimeError, ValueError) as exc:  # the rigs run on whole models (set_models)
            raise ConfigError("batch.reset_rigs envs", "models whose differing fields can be "
                              "given per simulation", str(exc)) from None
        self.per_rig_fields = tuple(sorted(fields))

    def _restart_guards(self, ids: list[int]) -> None:
        """The guards of the new rigs' configurations, the others' counters kept."""
        old = self.guard
        self.guard = GuardArray([e.guard for e in self.envs])
        keep = np.ones(self.n, dtype=bool)
        keep[ids] = False
        for name, counts in self.guard.counters.items():
            counts[keep] = old.counters[name][keep]
        self.guard.last_force_n = np.where(keep, old.last_force_n, 0.0)
        self.counters = self.guard.counters
        self.force_limit_n = self.guard.force_limit_n
        self.soft_rail_limit_m = self.guard.soft_rail_limit_m

    def guard_counters(self, i: int) -> dict[str, int]:
        """Rig ``i``'s guard counters, as ``SafetyGuard.counters``."""
        return {k: int(v[i]) for k, v in self.guard.counters.items()}

    # -- step -------------------------------------------------------------------------------

    def step(self, force_n: np.ndarray) -> dict[str, np.ndarray]:
        """Send ``force_n`` (N,) [N] to the active rigs for one control period.

        Returns the observations (N,) by name; :attr:`last` marks the rigs whose run ended
        with this step, :attr:`error` those that failed (both leave :attr:`active`), and
        :attr:`changed` is True when any rig left :attr:`active` during it. ``force_n`` is
        checked raw (:func:`ftsmc.envs.safety.command_array`: a float or integer array of shape
        ``(N,)``, a list of ``N`` real numbers or one real number); anything else raises
        :class:`ftsmc.envs.safety.UnsafeCommandError`, nothing is sent, and ``step()`` then
        raises :class:`ftsmc.envs.safety.PlantStoppedError` until :meth:`reset`.
        """
        self.step_array(force_n)
        return self.observation()

    def step_array(self, force_n: np.ndarray) -> np.ndarray:
        """:meth:`step`, returning the observations as :meth:`observation_array` does (the
        closed loop's form: no dict to build at every period)."""
        if self._needs_reset:
            raise stopped_error(self._refusal)
        if force_n.__class__ is not np.ndarray or force_n.dtype.kind != "f" \
                or force_n.itemsize > 8 or force_n.shape != (self.n,):
            # The raw commands are checked before any conversion, as in the single env: a
            # complex, string, bool, masked or object array is refused for the whole batch.
            try:
                force_n = command_array(force_n, self.n)
            except UnsafeCommandError as exc:
                self._needs_reset = True
                self._refusal = exc.cause
                raise
        self.changed = False
        if self.last_any:
            self.last = np.zeros(self.n, dtype=bool)
            self.last_any = False
        if self._glue is not None and not (self._any_disturbed and self._own_clocks):
            obs = self._step_glued(force_n)
            if obs is not None:
                return obs
        force, stopped = self._guard(np.asarray(force_n, dtype=float))
        ids = None
        if self._everyone:
            self._ctrl[:, 0] = force
        else:
            active = self.active
            ids = self._active_ids
            if ids.size == 0:
                return self.observation_array()
            self._ctrl[:, 0] = np.where(active, force, self._ctrl[:, 0])
        self._physics_step(force, ids)
        qpos, qvel = self._qpos, self._qvel
        # A fresh array each step: callers may keep the observation they were given.
        true = np.empty((4, self.n))
        true[0], true[1] = qpos[:, self._qth], qvel[:, self._vth]
        true[2], true[3] = qpos[:, self._qx], qvel[:, self._vx]
        measured = true if self._plain else np.stack(self.sensors.measure(*true))
        if self._everyone:
            self.steps += 1
            self._obs = _read_only(measured)
        else:
            active = self.active
            self.steps += active
            self._obs = _read_only(np.where(active, measured, self._obs))
        if stopped is not None or self._period >= self._next_end:
            self._end(stopped)
        self._period += 1
        return self.observation_array()

    @property
    def glued(self) -> bool:
        """Whether the next period runs on the C glue with one clock for every rig (reset,
        no vector env's restart since)."""
        return self._glue is not None and not self._needs_reset and not self._own_clocks

    def native_binding(self) -> BatchBinding:
        """What a loop in C needs to run this batch's glued periods itself."""
        return BatchBinding(self._glue, self._batch, (self._qx, self._qth, self._vx, self._vth,
                                                      self._act), self._h, self._substeps,
                            (self._mxx, self._mxx_jp, self._ml), self._disturbance_values)

    def _disturbance_values(self, k0: int, out: np.ndarray) -> None:
        zeros = np.zeros(self.n)  # the time-only disturbances read no state
        for k in range(k0, k0 + len(out)):
            if self._theta_dist.prefetches and not self._prefetched[0] <= k < self._prefetched[1]:
                self._prefetch_disturbances(k)
            for i in range(self._substeps):
                out[k - k0, i] = self._theta_dist(k * self.dt + i * self._h, zeros, zeros, zeros)

    def took_periods(self, periods: int, obs: np.ndarray, theta_ddot: np.ndarray,
                     x_ddot: np.ndarray, applied_force_n: np.ndarray,
                     steps: np.ndarray) -> None:
        """``periods`` glued periods that a loop in C ran on the rigs' own data, no rig
        ending in them (:mod:`ftsmc.experiment.lane_loop`): the last observation (4, N),
        diagnostics and the period counts after them (the caller writes the guards' memory
        and the sensors' state)."""
        glue = self._glue
        self.changed = False
        if self.last_any:
            self.last, self.last_any = np.zeros(self.n, dtype=bool), False
        self.steps[...] = steps
        self.theta_ddot, self.x_ddot, self.applied_force_n = theta_ddot, x_ddot, applied_force_n
        self._obs = _read_only(obs.copy())
        glue.load(self)  # the glue's arrays take them, and the observation
        self.theta_ddot, self.x_ddot = glue.theta_ddot, glue.x_ddot
        self.applied_force_n = glue.applied_force_n
        self._period += periods

    def _step_glued(self, u: np.ndarray) -> np.ndarray | None:
        """The period of :meth:`step_array` with the work around MuJoCo's step in C
        (:mod:`ftsmc.envs.batch_glue`); ``None``, nothing done, where numpy's guard must run."""
        glue = self._glue
        if self._obs is not glue.given_obs:  # numpy ran the last period
            glue.load(self)
        if self.guard.last_force_n is not glue.last_force:
            glue.bind_last_force(self.guard.last_force_n)
        if not glue.command(u):
            return None
        ids = self._active_ids
        if ids is not None and ids.size == 0:
            return self._obs
        warned, observed = True, False
        try:
            if self._any_disturbed:
                t0, h = self._period * self.dt, self._h
                if not glue.paper and self._theta_dist.prefetches \
                        and not self._prefetched[0] <= self._period < self._prefetched[1]:
                    self._prefetch_disturbances()
                for i in range(self._substeps):
                    t = t0 + i * h
                    glue.disturb(t, None if glue.paper else self._theta_dist(
                        t, self._qpos[:, self._qth], self._qvel[:, self._vth], glue.force))
                    self._advance(ids)
                    if i == 0 and self._substeps > 1:
                        glue.diagnose()
            else:
                self._advance(ids)
                if self._substeps > 1:
                    glue.diagnose()
                    self._advance(ids, self._substeps - 1)
            if self._substeps == 1:
                warned = glue.after_step()  # the diagnostics; observes where no warning rose
                observed = not warned
            else:
                warned = glue.warnings_changed()
        except mj_batch.SimulationError as exc:
            for i in exc.ids:
                self._fail(int(i), f"MuJoCo error: {self._batch.error(int(i))}")
            glue.warnings_changed()
        if warned:  # numpy's check, which fails the rigs whose counters rose
            warning = self._batch.warning
            if warning.tobytes() != self._warning_bytes:
                self._check_warnings(warning[..., 1])
                self._warning_bytes = warning.tobytes()
        if not observed:
            glue.observe()
        self.theta_ddot, self.x_ddot = glue.theta_ddot, glue.x_ddot
        self.applied_force_n = glue.applied_force_n
        # a copy: the glue writes its array again, and the chain may keep what it is given
        obs = glue.true_state.copy()
        if not self._plain:
            obs = self.sensors.measure_rows(obs)
            if not self._everyone:
                obs = np.where(self.active, obs, self._obs)
        self._obs = glue.given_obs = _read_only(obs)
        if self._period >= self._next_end:
            self._end(None)
        self._period += 1
        return self._obs

    def _guard(self, u: np.ndarray):
        """The guard on the true cart positions; refusals fail their rig, stops end theirs."""
        force, stopped, reasons = self.guard.filter(u, self._qpos[:, self._qx], self.active)
        for i, reason in reasons.items():
            if stopped is not None and stopped[i]:
                self.stop_reason[i] = reason
            else:
                self._fail(i, reason)
        return force, stopped

    def _physics_step(self, force: np.ndarray, ids) -> None:
        try:
            if self._any_disturbed:
                self._step_disturbed(force, ids)
            else:
                self._advance(ids)
                self._record_diagnostics()
                if self._substeps > 1:
                    self._advance(ids, self._substeps - 1)
        except mj_batch.SimulationError as exc:
            for i in exc.ids:
                self._fail(int(i), f"MuJoCo error: {self._batch.error(int(i))}")
        warning = self._batch.warning
        if warning.tobytes() != self._warning_bytes:
            self._check_warnings(warning[..., 1])
            self._warning_bytes = warning.tobytes()

    def _advance(self, ids, nstep: int = 1) -> None:
        """MuJoCo's batched step, timed: :attr:`physics_time_s` is how much of a loop's wall
        time the physics itself took, measured in the same run as the loop."""
        t0 = time.perf_counter()
        try:
            self._batch.step(ids, nstep=nstep)
        finally:
            self.physics_time_s += time.perf_counter() - t0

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
        self._update_next_end()

    def _update_next_end(self) -> None:
        # The period at which the next running rig reaches its duration.
        remaining = (self._start + self._max_steps)[self.active]
        self._next_end = int(remaining.min()) - 1 if remaining.size else 2**62

    def _set_active(self, active: np.ndarray) -> None:
        self.changed = self.changed or bool((active != self.active).any())
        self.active = active
        self._everyone = bool(active.all())
        self._active_ids = None if self._everyone else np.flatnonzero(active)
        self.any_active = self._everyone or bool(active.any())
        if self._glue is not None:
            self._glue.set_active(active)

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

    def _prefetch_disturbances(self, period: int | None = None) -> None:
        """The time-only disturbances of the next :data:`PREFETCH_PERIODS` periods in one call
        per class (a box draws each rig its own amplitude: a class is then one numpy call per
        physics step otherwise), at the times :meth:`_step_disturbed` computes, each as it
        computes it (``period * dt + i * h``)."""
        first = self._period if period is None else period
        periods = np.arange(first, first + PREFETCH_PERIODS)
        t0 = periods * self.dt
        times = np.stack([t0 + i * self._h for i in range(self._substeps)], axis=1)
        self._theta_dist.prefetch(times.ravel())
        self._prefetched = (first, first + PREFETCH_PERIODS)

    def _step_disturbed(self, force: np.ndarray, ids) -> None:
        """One control period with the disturbances re-evaluated at every physics step, as
        ``MujocoCartPendulum`` does."""
        qpos, qvel, qfrc, xfrc = self._qpos, self._qvel, self._qfrc, self._xfrc
        # Each rig's time is its own periods times the period, as in its single env: one t
        # while the rigs began together (a sweep), an (N,) array once a vector env's autoreset
        # restarted some of them.
        h = self._h
        own = self._own_clocks
        if not own and self._theta_dist.prefetches \
                and not self._prefetched[0] <= self._period < self._prefetched[1]:
            self._prefetch_disturbances()
        t0 = (self._period - self._start) * self.dt if own else self._period * self.dt
        active = self.active
        for i in range(self._substeps):
            t = t0 + i * h
            torque = None
            if self._pole_torque:
                torque = np.zeros(self.n)
                for j, fn in self._pole_torque:
                    torque[j] = fn(float(t[j]) if own else t)
            if not self._theta_dist.zero:
                theta = qpos[:, self._qth]
                cos_theta = np.cos(theta)  # the disturbance's cos(theta) and the torque's
                dd = self._theta_dist(t, theta, qvel[:, self._vth], force, cos_theta)
                c = self._ml * cos_theta
                # The hinge torque that adds exactly dd to theta'' with the cart free, added
                # to 0.0 as in the scalar env (which turns -0.0 into 0.0).
                extra = dd * (self._mxx_jp - c * c) / self._mxx
                torque = np.add(extra, 0.0, out=extra) if torque is None else torque + extra
            if torque is None:
                torque = np.zeros(self.n)
            if self._all_disturbed and self._everyone:
                qfrc[:, self._vth] = torque
            else:
                qfrc[:, self._vth] = np.where(self._disturbed & active, torque,
                                              qfrc[:, self._vth])
            for j, fn in self._cart_force:
                qfrc[j, self._vx] = fn(float(t[j]) if own else t)
            for j, fn in self._pole_force:
                xfrc[j, self._pole_body, 0] = fn(float(t[j]) if own else t)
            self._advance(ids)
            if i == 0:
                self._record_diagnostics()

    def _check_warnings(self, numbers: np.ndarray) -> None:
        rose = (numbers > self._warning_base).any(axis=1) & self.active
        if rose.any():
            t = self._batch.bind("time")
            for i in np.flatnonzero(rose):
                self._fail(int(i), describe_warnings(float(t[i]), numbers[i],
                                                     self._warning_base[i],
                                                     self._batch.warning[i, :, 0]))
            self._warning_base = numbers.copy()

    def _fail(self, i: int, message: str) -> None:
        self.error[i] = message
        self.stop_reason[i] = message
        active = self.active.copy()
        active[i] = False
        self._set_active(active)


def _disturbed(env: MujocoCartPendulum) -> bool:
    """Whether ``env`` has any disturbance (the theta channel's or a force or torque)."""
    sources = env.options.disturbances
    return not isinstance(env.disturbance, dist.NoDisturbance) or any(
        sources.source(name) is not None for name in (
            "disturbance_cart_force_n", "disturbance_pole_force_n",
            "disturbance_pole_torque_nm"))


def _read_only(array: np.ndarray) -> np.ndarray:
    """``array`` (a fresh one, which only the batch writes), made read-only for its callers."""
    array.flags.writeable = False
    return array
