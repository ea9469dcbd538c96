"""A native Gymnasium vector env on the batch engine: N MuJoCo rigs stepped together.

``gymnasium.make_vec("ftsmc/CartPoleSwingup-v1", num_envs=N, vectorization_mode=
"vector_entry_point")`` returns a :class:`CartPoleVectorEnv`: the task of
:class:`ftsmc.envs.gym_env.CartPoleEnv` (same options, observation, reward, termination and
truncation) for ``N`` rigs whose physics :class:`ftsmc.envs.batch_mujoco.BatchMujocoCartPendulum`
steps in one call of MuJoCo's thread pool, behind the same guard (:class:`ftsmc.envs.safety.
GuardArray`: clamp, rate limit, soft rail stop, non-finite refusal).

Autoreset: Gymnasium 1.x's ``AutoresetMode.NEXT_STEP`` (as ``SyncVectorEnv``): the step after a
sub-env's episode ended resets that sub-env alone (its action ignored, reward 0, neither flag
set) and returns its first observation; the others go on. ``autoreset_mode="SameStep"``
restarts it within the step that ended it (the last observation in ``info["final_obs"]``), the
form Stable-Baselines3's vector envs expect. Seeds: ``reset(seed=s)`` seeds
sub-env ``i`` with ``s + i`` (a list gives each its own), an autoreset draws on from that
sub-env's generator, so a run equals ``SyncVectorEnv`` of ``CartPoleEnv`` with the same seeds,
randomisation included (``tests/test_gym_vector.py`` compares them bit for bit).

Every sub-env keeps the single env's imperfections: its sensors (encoders, velocity from
counts, noise, delay) restart with it as the single env's do, with a new noise generator when
the episode rebuilt the rig (a seed or a randomised draw) and the stream going on otherwise, and
its disturbances run on its own clock from 0 (``ftsmc.envs.batch_mujoco.BatchMujocoCartPendulum.
reset_rigs``). ``imperfections`` and ``randomize`` take every option the single env takes.
``info`` holds ``theta_rad``, ``time_s`` and ``force_n`` (each ``(N,)``, with Gymnasium's
``_name`` masks).
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ftsmc.errors import ConfigError

from .batch_mujoco import BatchMujocoCartPendulum
from .gym_env import (
    FORCE_WEIGHT,
    X_WEIGHT,
    observation_space,
    plant_options,
    resolve_options,
)
from .gym_randomize import Randomization
from .mujoco_rig import MujocoCartPendulum, MujocoWarningError
from .safety import UnsafeCommandError, command_array, stopped_error

__all__ = ["CartPoleVectorEnv", "reward_array"]

def reward_array(theta, x, force_n, x_limit_m, force_limit_n: float) -> np.ndarray:
    """:func:`ftsmc.envs.gym_env.reward` of ``N`` rigs (arrays ``(N,)``)."""
    effort = force_n / force_limit_n if math.isfinite(force_limit_n) else 0.0
    return (0.5 * (1.0 + np.cos(theta)) - X_WEIGHT * (x / x_limit_m) ** 2
            - FORCE_WEIGHT * effort ** 2)


class CartPoleVectorEnv(VectorEnv):
    """``num_envs`` copies of the cart-pole task on the batch engine (see the module docstring).

    Parameters
    ----------
    num_envs : int
        Number of rigs (1 to 4096).
    max_episode_steps : int or None
        Truncate an episode after this many steps (the spec's; at most the duration's).
    nthread : int or None
        Threads of MuJoCo's batch (0 = one per CPU; None, the default, the fastest for
        ``num_envs`` on this machine: :func:`ftsmc.envs.batch_mujoco.fastest_nthread`).
    **options
        :class:`ftsmc.envs.gym_env.CartPoleEnv`'s options (MuJoCo backend, no render mode).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None,
                 nthread: int | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP, **options):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) \
                or not 1 <= num_envs <= 4096:
            raise ConfigError("num_envs", "an integer, 1 <= num_envs <= 4096", num_envs)
        modes = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            mode = None
        if mode not in modes:
            raise ConfigError("autoreset_mode", f"one of {[m.value for m in modes]}",
                              autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        o = resolve_options(options)
        for name, allowed in (("backend", "mujoco"), ("render_mode", None)):
            if o[name] != allowed:
                raise ConfigError(name, f"{allowed!r} in the native vector env", o[name])
        self.num_envs = num_envs
        self.observation_mode = o["observation"]
        self._randomization = None if o["randomize"] is None else Randomization(o["randomize"])
        self._base = plant_options(o)
        template = MujocoCartPendulum(**self._base)
        # A seed given to reset() reseeds a rig's sensor noise, as the single env's reset does.
        self._reseeds = not template.options.sensors.plain and self._randomization is None
        self._dt = template.control_timestep()
        if max_episode_steps is not None:
            if isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, int) \
                    or max_episode_steps < 1:
                raise ConfigError("max_episode_steps", "an integer >= 1", max_episode_steps)
            steps = min(max_episode_steps, template.max_steps)
            self._base["duration_s"] = steps * self._dt
        self._normalized = bool(o["normalized_action"])
        self._force_limit = float(template.force_limit_n)
        if self._normalized and not math.isfinite(self._force_limit):
            raise ConfigError("normalized_action", "False when force_limit_n is inf",
                              o["normalized_action"])
        bound = 1.0 if self._normalized else self._force_limit
        self.single_action_space = spaces.Box(-bound, bound, shape=(1,), dtype=np.float64)
        self.single_observation_space = observation_space(self.observation_mode)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self._nthread = nthread
        self._plain_plants = None if self._randomization is not None else \
            [MujocoCartPendulum(**self._base) for _ in range(num_envs)]
        self._rngs: list[np.random.Generator | None] = [None] * num_envs
        self.batch: BatchMujocoCartPendulum | None = None
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._needs_reset = True
        self._limit_of: np.ndarray | None = None  # the guard limits _limit was computed from
        self._limit = np.ones(num_envs)

    # -- VectorEnv ------------------------------------------------------------------------

    def reset(self, *, seed: int | list[int | None] | None = None,
              options: dict | None = None):
        """Reset every sub-env; ``(observations (N, size), info)``. ``seed``: an int (sub-env
        ``i`` gets ``seed + i``), a list of one seed (or ``None``) per sub-env, or ``None``."""
        if options:
            raise ConfigError("options", "empty (set the task at construction)", options)
        seeds = [None if seed is None else seed + i for i in range(self.num_envs)] \
            if seed is None or isinstance(seed, int) else list(seed)
        if len(seeds) != self.num_envs:
            raise ConfigError("seed", f"an int or a list of {self.num_envs} seeds", seed)
        for i, s in enumerate(seeds):
            if s is not None or self._rngs[i] is None:
                self._rngs[i] = seeding.np_random(s)[0]
            if s is not None and self._reseeds:
                self._plain_plants[i] = MujocoCartPendulum(**{**self._base, "seed": int(s)})
        plants = self._plants(range(self.num_envs))
        self.batch = BatchMujocoCartPendulum(plants, nthread=self._nthread)
        obs = self.batch.reset()
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._needs_reset = False
        rows = np.stack([obs[n] for n in ("theta", "theta_dot", "x", "x_dot")])
        return self._observe(rows), self._info(rows, np.zeros(self.num_envs))

    def step(self, actions):
        """One control period of every running sub-env (see the module docstring)."""
        if self._needs_reset:
            raise stopped_error("the vector env was not reset, or a step raised")
        force = self._forces(actions)
        batch = self.batch
        restart = self._autoreset
        stepping = batch.active.copy()
        everyone = bool(stepping.all())
        rows = batch.step_array(force)
        if batch.changed:  # only a rig that left the batch can have failed
            self._raise_failures(stepping)
        terminated, truncated = self._ended(stepping)
        reward = reward_array(rows[0], rows[2], batch.applied_force_n, self._reward_limit(),
                              self._force_limit)
        force_n = batch.applied_force_n
        if not everyone:  # the sub-envs that reset this step earn nothing and push nothing
            reward = np.where(stepping, reward, 0.0)
            force_n = np.where(stepping, force_n, 0.0)
        else:
            force_n = force_n.copy()  # the batch's array is rewritten by the next step
        if self.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP:
            return self._same_step(rows, reward, terminated, truncated, force_n)
        if restart.any():
            ids = np.flatnonzero(restart)
            batch.reset_rigs(ids, self._plants(ids))
            rows = batch.observation_array()
        self._autoreset = terminated | truncated
        return (self._observe(rows), reward, terminated, truncated,
                self._info(rows, force_n))

    def _same_step(self, rows, reward, terminated, truncated, force_n):
        """``AutoresetMode.SAME_STEP``: the sub-envs that ended restart now; their last
        observation and info go to ``info["final_obs"]`` and ``info["final_info"]`` (with the
        ``_final_obs`` mask), as Gymnasium's ``SyncVectorEnv`` puts them."""
        obs, info = self._observe(rows), self._info(rows, force_n)
        done = terminated | truncated
        if not done.any():
            return obs, reward, terminated, truncated, info
        ids = np.flatnonzero(done)
        self.batch.reset_rigs(ids, self._plants(ids))
        fresh_rows = self.batch.observation_array()
        fresh = self._info(fresh_rows, np.where(done, 0.0, force_n))
        final_obs = np.empty(self.num_envs, dtype=object)
        final_obs[:] = list(obs)
        fresh["final_obs"], fresh["_final_obs"] = final_obs, done
        fresh["final_info"], fresh["_final_info"] = info, done
        return self._observe(fresh_rows), reward, terminated, truncated, fresh

    # -- internals -----------------------------------------------------------------------

    def _ended(self, stepping: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(terminated, truncated)`` of this step: the rigs whose run ended, by the duration
        (truncated) or by anything else (terminated); the stop reasons are read only when a
        run ended (a per-rig loop over 256 strings was a tenth of the step's Python time)."""
        batch = self.batch
        if not batch.last_any:
            none = np.zeros(self.num_envs, dtype=bool)
            return none, none.copy()
        ended = batch.last & stepping
        reasons = batch.stop_reason
        truncated = np.zeros(self.num_envs, dtype=bool)
        for i in np.flatnonzero(ended):
            truncated[i] = reasons[i] == "duration reached"
        return ended & ~truncated, truncated

    def _reward_limit(self) -> np.ndarray:
        """The rail half-length each rig's reward divides by (1 m on an unlimited rail), kept
        until the batch's guards change (an autoreset with new rigs)."""
        limits = self.batch.soft_rail_limit_m
        if self._limit_of is not limits:
            self._limit_of = limits
            self._limit = np.where(np.isfinite(limits), limits, 1.0)
        return self._limit

    def _plants(self, ids) -> list[MujocoCartPendulum]:
        """The plants of sub-envs ``ids`` for a new episode: the same plain ones, or each built
        from a fresh draw of its own generator (as ``CartPoleEnv.reset`` draws)."""
        if self._randomization is None:
            return [self._plain_plants[i] for i in ids]
        plants = []
        for i in ids:
            drawn, noise_seed = self._randomization.draw(self._rngs[i])
            plants.append(MujocoCartPendulum(**{**self._base, **drawn, "seed": noise_seed}))
        return plants

    def _forces(self, actions) -> np.ndarray:
        """The raw actions checked as the batch engine checks commands, then in newtons."""
        n = self.num_envs
        if actions.__class__ is np.ndarray and actions.shape == (n, 1) \
                and actions.dtype.kind in "fi":
            actions = actions[:, 0]
        try:
            force = command_array(actions, n)
        except UnsafeCommandError:
            self._needs_reset = True
            raise
        return force * self._force_limit if self._normalized else force

    def _raise_failures(self, stepping: np.ndarray) -> None:
        """A rig that failed (a refused command, a MuJoCo warning) raises as the single env."""
        left = np.flatnonzero(stepping & ~self.batch.active)
        failed = [i for i in left if self.batch.error[i] is not None]
        if failed:
            self._needs_reset = True
            message = f"sub-env {failed[0]}: {self.batch.error[failed[0]]}"
            if "refused by the safety guard" in message:
                raise UnsafeCommandError(message)
            raise MujocoWarningError(message)

    def _observe(self, rows: np.ndarray) -> np.ndarray:
        """The ``(N, size)`` observations of the ``(4, N)`` rows: :func:`ftsmc.envs.gym_env.
        observe`'s numbers, written into one array (no stack of column copies)."""
        if self.observation_mode == "sincos":
            out = np.empty((self.num_envs, 5))
            out[:, 0], out[:, 1] = np.cos(rows[0]), np.sin(rows[0])
            out[:, 2:] = rows[1:].T
            return out
        out = rows.T.copy()
        if self.observation_mode == "wrapped":
            out[:, 0] = np.remainder(rows[0] + math.pi, 2 * math.pi) - math.pi
        return out

    def _info(self, rows: np.ndarray, force_n: np.ndarray) -> dict[str, np.ndarray]:
        every = np.ones(self.num_envs, dtype=bool)
        values = {"theta_rad": np.array(rows[0]), "time_s": self.batch.steps * self._dt,
                  "force_n": force_n}
        info: dict[str, np.ndarray] = {}
        for name, value in values.items():
            info[name], info[f"_{name}"] = value, every
        return info
