"""``ftsmc/CartPole-v0``: the cart-pendulum as a Gymnasium swing-up and balance task.

A thin wrapper over one :mod:`envs` ``dm_env`` plant -- the MuJoCo rig or the hardware adapter --
and so over the same safety guard (:mod:`ftsmc.envs.safety`) that sits in front of every actuator.
One Gymnasium step is one control period of the plant (1 ms by default); nothing is simulated here.

Importing this module registers the id with Gymnasium. Installing ftsmc does not: Gymnasium 1.x
loads no plugins through package entry points (1.0 removed ``load_plugin_envs``; 1.4's
``gymnasium.envs`` registers only its own environments), so in a fresh interpreter the bare id
is unknown (``NamespaceNotFound``). The two supported forms::

    import gymnasium
    env = gymnasium.make("ftsmc.envs.gym_env:ftsmc/CartPole-v0")       # imports this module first
    env = gymnasium.make("ftsmc.envs.gym_env:ftsmc/CartPole-v0", imperfections="sensors")

    import ftsmc.envs.gym_env                                           # registers the id
    env = gymnasium.make("ftsmc/CartPole-v0")

Spaces
    ``observation``: ``Box(4,)`` float64, ``[theta, theta_dot, x, x_dot]`` in rad, rad/s, m, m/s
    (the plant's measured observation, :mod:`ftsmc.envs.interface`; theta is not wrapped, hanging is
    ``pi``). ``action``: ``Box(1,)`` float64, the cart force [N] in ``[-force_limit_n,
    force_limit_n]``; with ``normalized_action=True`` a unit action in ``[-1, 1]`` times
    ``force_limit_n``. The raw action is checked before any conversion by the plant's own check
    (:func:`ftsmc.envs.safety.command_from_action`; with ``normalized_action`` before the
    scaling): a real number, a plain float or integer array of shape ``(1,)``, or a list or
    tuple of one real number. A complex, string, bytes, bool, masked or object action, ``None``
    or a wrong shape raises :class:`ftsmc.envs.safety.UnsafeCommandError` (never converted:
    ``np.array([15+15j])`` is not 15 N, ``'5'`` not 5 N, ``True`` not 1 N) and stops the plant
    (``docs/guard.md``). Commands outside the box are clamped by the guard (counted in
    ``info["guard"]``); a NaN or inf command raises the same error (or, with the plant option
    ``nonfinite="stop"``, terminates the episode with zero force) and never reaches the actuator.

Reward (every step, from the observation after the step and the force the guard applied)
    ``r = (1 + cos theta) / 2 - 0.1 (x / x_lim)^2 - 0.01 (F / force_limit_n)^2``, with ``x_lim``
    the guard's soft rail limit (1 m if the rail is unlimited): 1 when balanced upright at the
    rail centre with no force, 0 when hanging, at most 0.11 less for cart excursion and effort.

Termination (``terminated=True``)
    the plant ended the run and may not go on (``dm_env`` discount 0): a safety stop of the guard
    (the cart beyond the soft rail limit), a non-finite plant state, a device fault on hardware.
    ``info["stop_reason"]`` says which.

Truncation (``truncated=True``)
    the run reached ``duration_s`` (default 20 s, the ``swingup`` scenario's length; ``dm_env``
    discount 1: the plant could go on).

Options
    ``backend``: ``"mujoco"`` (default) or ``"hardware"`` (``plant_options`` must then give
    ``port``, ``arm``, ``calibration``, ...; see :class:`ftsmc.envs.hardware.HardwareCartPendulum`).
    ``task``: ``"swingup"`` (start hanging at rest, ``theta0 = pi``) or ``"balance"`` (start at a
    0.1 rad lean); the hardware backend's own ``initial`` option decides there.
    ``imperfections``: a preset name of :data:`IMPERFECTIONS` or a dict of MuJoCo rig options
    among :data:`IMPERFECTION_OPTIONS` (sensor noise, encoders, delay, actuator lag, parameter
    scales, friction, disturbances). ``plant_options``: any other option of the backend, applied
    last. ``seed`` in ``reset(seed=...)`` seeds the rig's measurement noise (the plant is rebuilt
    with that seed); the initial state itself is fixed by the options.

After ``terminated`` or ``truncated``, or a ``step()`` that raised (a refused action), call
``reset()``: a further ``step()`` raises :class:`ftsmc.envs.safety.PlantStoppedError` ("stopped:
call reset() before step()", a ``RuntimeError``), as Gymnasium requires, and nothing is sent.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

import ftsmc.envs
from ftsmc.errors import ConfigError
from ftsmc.params import names_where

from . import rig_options
from .interface import CART_POLE_OBSERVATIONS
from .safety import UnsafeCommandError, command_from_action, stopped_error

__all__ = ["ENV_ID", "IMPERFECTIONS", "IMPERFECTION_OPTIONS", "CartPoleEnv", "reward"]

#: The registered Gymnasium id.
ENV_ID = "ftsmc/CartPole-v0"
BACKENDS = ("mujoco", "hardware")
#: Initial pole angle [rad] of each task on the MuJoCo rig.
TASKS = {"swingup": math.pi, "balance": 0.1}
#: Reward weights on the cart excursion and the effort (see the module docstring).
X_WEIGHT, FORCE_WEIGHT = 0.1, 0.01

#: MuJoCo rig options that ``imperfections`` may set (see :class:`ftsmc.envs.mujoco_rig.
#: MujocoCartPendulum` for units and meaning): those declared ``imperfection=True`` in
#: :mod:`ftsmc.envs.rig_options`.
IMPERFECTION_OPTIONS = names_where(rig_options.GROUPS, lambda p: p.imperfection)


def _sensor_preset() -> dict[str, Any]:
    # The encoders of the emulated rig (ftsmc.envs.emulator), velocities estimated from counts as
    # the hardware adapter does, and one control period of measurement delay.
    from ftsmc.envs.emulator import EmulatorOptions

    rig = EmulatorOptions()
    return {"pole_counts_per_rev": rig.pole_counts_per_rev,
            "cart_counts_per_m": rig.cart_counts_per_m, "velocity_from_counts": True,
            "measurement_delay_steps": 1}


#: Named imperfection presets: ``none`` is the rig exactly as ``ftsmc run swingup`` simulates
#: it (its default friction and damping, exact sensing); ``noise`` the Gaussian sensor noise of
#: ``scripts/swingup.py --noise``; ``sensors`` quantised encoders and delay (see above).
IMPERFECTIONS: dict[str, Any] = {
    "none": dict,
    "noise": lambda: {"theta_noise_std_rad": 2e-3, "theta_dot_noise_std_rad_s": 0.02,
                      "x_noise_std_m": 1e-3, "x_dot_noise_std_m_s": 0.01},
    "sensors": _sensor_preset,
}


def reward(theta: float, x: float, force_n: float, x_limit_m: float,
           force_limit_n: float) -> float:
    """The task's reward for pole angle ``theta`` [rad], cart position ``x`` [m] and applied
    force ``force_n`` [N] (see the module docstring)."""
    effort = force_n / force_limit_n if math.isfinite(force_limit_n) else 0.0
    return (0.5 * (1.0 + math.cos(theta)) - X_WEIGHT * (x / x_limit_m) ** 2
            - FORCE_WEIGHT * effort ** 2)


def _imperfection_options(imperfections) -> dict[str, Any]:
    if isinstance(imperfections, str):
        if imperfections not in IMPERFECTIONS:
            raise ConfigError("imperfections", f"one of {tuple(IMPERFECTIONS)} or a dict",
                              imperfections)
        return IMPERFECTIONS[imperfections]()
    if not isinstance(imperfections, Mapping):
        raise ConfigError("imperfections", f"one of {tuple(IMPERFECTIONS)} or a dict",
                          imperfections)
    unknown = sorted(set(imperfections) - set(IMPERFECTION_OPTIONS))
    if unknown:
        raise ConfigError(f"imperfections.{unknown[0]}", "one of IMPERFECTION_OPTIONS",
                          imperfections[unknown[0]])
    return dict(imperfections)


class CartPoleEnv(gymnasium.Env):
    """The swing-up and balance task over an :mod:`envs` plant (see the module docstring).

    Parameters
    ----------
    backend : ``"mujoco"`` or ``"hardware"``.
    task : ``"swingup"`` or ``"balance"`` (MuJoCo: the initial pole angle).
    imperfections : preset name or dict of rig options (MuJoCo only).
    plant_options : further keyword options of the backend's plant, applied last.
    duration_s : episode length [s]; the step that reaches it is truncated.
    normalized_action : actions in ``[-1, 1]`` (times the force limit) instead of newtons.
    render_mode : only ``None`` (the rig is viewed through Rerun, see :mod:`ftsmc.io`).

    Attributes
    ----------
    plant : the wrapped ``dm_env`` plant (its ``guard``, ``time``, ``diagnostics()``).
    """

    metadata = {"render_modes": []}

    def __init__(self, backend: str = "mujoco", task: str = "swingup",
                 imperfections: str | Mapping[str, Any] = "none",
                 plant_options: Mapping[str, Any] | None = None, duration_s: float = 20.0,
                 normalized_action: bool = False, render_mode: str | None = None):
        if backend not in BACKENDS:
            raise ConfigError("backend", f"one of {BACKENDS}", backend)
        if task not in TASKS:
            raise ConfigError("task", f"one of {tuple(TASKS)}", task)
        if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s)
                and duration_s > 0):
            raise ConfigError("duration_s", "0 < duration_s < inf [s]", duration_s)
        if render_mode is not None:
            raise ConfigError("render_mode", "None (no render modes)", render_mode)
        if plant_options is not None and not isinstance(plant_options, Mapping):
            raise ConfigError("plant_options", "a dict of plant options", plant_options)
        self.render_mode = None
        self.backend = backend
        options: dict[str, Any] = {"duration_s": float(duration_s)}
        if backend == "mujoco":
            options["theta0"] = TASKS[task]
            options.update(_imperfection_options(imperfections))
        elif imperfections != "none":
            raise ConfigError("imperfections", "'none' with backend 'hardware' (a real rig has "
                              "its own)", imperfections)
        options.update(plant_options or {})
        self._options = options
        self.plant = ftsmc.envs.make(backend, **options)
        self._normalized = bool(normalized_action)
        self._force_limit = float(getattr(self.plant, "force_limit_n", math.inf))
        if self._normalized and not math.isfinite(self._force_limit):
            raise ConfigError("normalized_action", "False when force_limit_n is inf",
                              normalized_action)
        bound = 1.0 if self._normalized else self._force_limit
        self.action_space = spaces.Box(-bound, bound, shape=(1,), dtype=np.float64)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float64)
        self._episode_over = True

    # -- gymnasium.Env --------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset the plant (time 0, guard reset) and return ``(observation, info)``.

        ``seed`` reseeds ``np_random`` and, on MuJoCo, rebuilds the plant with that measurement
        noise seed. ``options`` must be empty: the task is set at construction.
        """
        super().reset(seed=seed)
        if options:
            raise ConfigError("options", "empty (set the task at construction)", options)
        if seed is not None and self.backend == "mujoco":
            self.plant.close()
            self.plant = ftsmc.envs.make("mujoco", **{**self._options, "seed": int(seed)})
        ts = self.plant.reset()
        self._episode_over = False
        return self._observation(ts.observation), self._info()

    def step(self, action):
        """One control period with ``action`` held; ``(obs, reward, terminated, truncated,
        info)``.

        The raw action goes to the plant's own check (:func:`ftsmc.envs.safety.
        command_from_action`) before any conversion, also with ``normalized_action`` (checked
        first, then scaled): a refused action raises :class:`ftsmc.envs.safety.UnsafeCommandError`
        and stops the plant (on hardware: zero force, DISARM). After ``terminated``,
        ``truncated`` or any raise, ``step()`` raises :class:`ftsmc.envs.safety.PlantStoppedError`
        until :meth:`reset`.
        """
        if self._episode_over:
            raise stopped_error(self.plant.stop_reason or "the episode is over: terminated, "
                                "truncated or a step raised")
        # Over unless this step returns: a raise (a refusal, a fault) ends the episode too.
        self._episode_over = True
        force = action
        if self._normalized:
            try:
                force = command_from_action(action) * self._force_limit
            except UnsafeCommandError:
                # The plant refuses the very same raw action with the same error and stops.
                self.plant.step(action)
                raise
        ts = self.plant.step(force)
        obs = self._observation(ts.observation)
        diagnostics = self.plant.diagnostics()
        applied = float(diagnostics["force_n"]) if "force_n" in diagnostics \
            else command_from_action(force)
        r = reward(float(obs[0]), float(obs[2]), applied, self._x_limit(), self._force_limit)
        terminated = bool(ts.last() and ts.discount == 0.0)
        truncated = bool(ts.last() and not terminated)
        self._episode_over = terminated or truncated
        return obs, r, terminated, truncated, self._info()

    def close(self):
        """Close the plant (on hardware: zero force, disarm, port closed)."""
        self.plant.close()
        super().close()

    # -- helpers ---------------------------------------------------------------------------

    @staticmethod
    def _observation(obs) -> np.ndarray:
        return np.array([obs[name] for name in CART_POLE_OBSERVATIONS], dtype=np.float64)

    def _x_limit(self) -> float:
        soft = self.plant.guard.soft_rail_limit_m
        return soft if math.isfinite(soft) else 1.0

    def _info(self) -> dict[str, Any]:
        plant = self.plant
        return {"time_s": float(plant.time), "stop_reason": plant.stop_reason,
                "force_n": float(plant.diagnostics().get("force_n", 0.0)),
                "guard": dict(plant.guard.counters)}


def register() -> None:
    """Register :data:`ENV_ID` with Gymnasium (done on import of this module)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="ftsmc.envs.gym_env:CartPoleEnv")


register()
