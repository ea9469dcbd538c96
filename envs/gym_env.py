"""The cart-pendulum as Gymnasium swing-up and balance tasks: ``ftsmc/CartPoleSwingup-v1``,
``ftsmc/CartPoleBalance-v1`` (sized for learning) and ``ftsmc/CartPole-v0`` (the 1 kHz plant).

A thin wrapper over one :mod:`envs` ``dm_env`` plant -- the MuJoCo rig or the hardware adapter --
and so over the same safety guard (:mod:`ftsmc.envs.safety`) that sits in front of every actuator.
One Gymnasium step is one control period of the plant: ``control_hz`` sets it, and the MuJoCo
rig then runs ``1 / control_hz / 1 ms`` physics steps of its own 1 ms timestep per period, with
the action held (zero-order hold) and the guard applied once per period. Nothing is simulated
here. ``docs/gym.md`` is the user's guide (training, vector envs, measured throughput).

The registered ids (:data:`ENV_IDS`; the v1 specs carry ``max_episode_steps = 500``, v0 ends at
its duration):

=============================  =========  ========  ==========  =============  ================
id                             task       control   episode     observation    action
=============================  =========  ========  ==========  =============  ================
``ftsmc/CartPoleSwingup-v1``   swingup    50 Hz     500 steps   ``sincos``     unit, ``[-1, 1]``
``ftsmc/CartPoleBalance-v1``   balance    50 Hz     500 steps   ``sincos``     unit, ``[-1, 1]``
``ftsmc/CartPole-v0``          swingup    1 kHz     20,000      ``raw``        newtons
=============================  =========  ========  ==========  =============  ================

The v1 ids take :data:`RL_DEFAULTS` (10 s episodes at 50 Hz: 20 ms a step, 20 physics steps of
1 ms); ``CartPoleEnv()`` itself keeps v0's defaults, so every existing run is unchanged. The
v1 ids also have a native vector env on the batch engine
(``gymnasium.make_vec(ID, num_envs=N, vectorization_mode="vector_entry_point")``,
:mod:`ftsmc.envs.gym_vector`).

Importing this module registers the ids with Gymnasium. Installing ftsmc does not: Gymnasium 1.x
loads no plugins through package entry points (1.0 removed ``load_plugin_envs``; 1.4's
``gymnasium.envs`` registers only its own environments), so in a fresh interpreter the bare id
is unknown (``NamespaceNotFound``). The two supported forms::

    import gymnasium
    env = gymnasium.make("ftsmc.envs.gym_env:ftsmc/CartPoleSwingup-v1")  # imports this module
    env = gymnasium.make("ftsmc.envs.gym_env:ftsmc/CartPole-v0", imperfections="sensors")

    import ftsmc.envs.gym_env                                            # registers the ids
    env = gymnasium.make("ftsmc/CartPoleSwingup-v1", render_mode="rgb_array")

Spaces
    ``observation``: float64. ``observation="raw"``: ``Box(4,)`` ``[theta, theta_dot, x, x_dot]``
    in rad, rad/s, m, m/s (the plant's measured observation, :mod:`ftsmc.envs.interface`; theta
    not wrapped, hanging is ``pi``). ``"wrapped"``: the same with theta wrapped into
    ``[-pi, pi)``. ``"sincos"``: ``Box(5,)`` ``[cos theta, sin theta,
    theta_dot, x, x_dot]``. ``info["theta_rad"]`` is always the raw measured angle.
    ``action``: ``Box(1,)`` float64, the cart force [N] in ``[-force_limit_n,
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
    Per step, not per second: a v1 episode's return lies in about ``[-55, 500]``, doing nothing
    from hanging earns about 0, and only an upright pole earns more than half a point a step.

Termination (``terminated=True``)
    the plant ended the run and may not go on (``dm_env`` discount 0): a safety stop of the guard
    (the cart beyond the soft rail limit), a non-finite plant state, a device fault on hardware.
    ``info["stop_reason"]`` says which.

Truncation (``truncated=True``)
    the run reached ``duration_s`` (``dm_env`` discount 1: the plant could go on).

Options (``CartPoleEnv``'s keywords; the Gym-level ones and their defaults are declared once,
in :data:`OPTION_DEFAULTS`)
    ``backend``: ``"mujoco"`` (default) or ``"hardware"`` (``plant_options`` must then give
    ``port``, ``arm``, ``calibration``, ...; see :class:`ftsmc.envs.hardware.HardwareCartPendulum`).
    ``task``: ``"swingup"`` (start hanging at rest, ``theta0 = pi``) or ``"balance"`` (start at a
    0.1 rad lean); the hardware backend's own ``initial`` option decides there.
    ``control_hz``: control rate [Hz], ``1 <= control_hz <= 1000`` with ``1000 / control_hz`` a
    whole number of the rig's 1 ms physics steps (``None``: the plant's own period, 1 ms, or
    its ``control_timestep_s``); on hardware, slower than the device's 10 ms tick, a step holds
    the action over several device periods, each through the guard. ``observation``:
    ``"raw"``, ``"wrapped"`` or ``"sincos"``.
    ``imperfections``: a preset name of :data:`IMPERFECTIONS` or a dict of MuJoCo rig options
    among :data:`IMPERFECTION_OPTIONS` (sensor noise, encoders, delay, actuator lag, parameter
    scales, friction, disturbances). ``randomize``: domain randomisation, a dict of sweep-spec
    distributions of rig options or a sweep spec's path (:mod:`ftsmc.envs.gym_randomize`): drawn
    from ``np_random`` at every ``reset()`` (so reproducibly after ``reset(seed=...)``), the plant
    rebuilt with them and a drawn noise seed, the values in ``info["randomized"]`` (a drawn
    disturbance family as ``{"kind": ...}``, also ``"none"``); a drawn
    ``force_limit_n`` is the plant's (the guard clamps to it) while the action space and the
    reward keep the undrawn one. ``plant_options``: any other option of the backend, applied
    last. ``seed`` in ``reset(seed=...)`` seeds ``np_random`` and the rig's measurement noise
    (the plant is rebuilt with that seed). ``render_mode``: ``"rgb_array"``, ``"depth_array"``
    or ``"human"`` through Gymnasium's MuJoCo renderer on the rig's scene (``models/scene.xml``,
    same dynamics), camera ``render_camera`` (``"front"``), ``render_width`` x ``render_height``
    pixels; headless, ``MUJOCO_GL`` unset means ``egl`` (set ``osmesa`` for OSMesa; the env
    sets ``PYOPENGL_PLATFORM`` to match unless it is set);
    ``"human"`` needs a display (and is declared in ``metadata["render_modes"]`` only then).

Copies
    ``pickle`` and ``copy.deepcopy`` work on a fresh and on a running MuJoCo env (what
    ``AsyncVectorEnv`` and SB3's ``SubprocVecEnv`` need): the copy rebuilds the plant from its
    options and replays what the env did since the plant was built (its resets and the forces it
    sent), so it is at the same state bit for bit and goes on identically. With exact sensors
    that is the current episode; with sensor noise and no seeded or randomised reset, every
    episode since the plant was built (the noise stream goes on across resets), one float a
    step. The hardware backend refuses (a live serial link cannot be copied).

After ``terminated`` or ``truncated``, or a ``step()`` that raised (a refused action), call
``reset()``: a further ``step()`` raises :class:`ftsmc.envs.safety.PlantStoppedError` ("stopped:
call reset() before step()", a ``RuntimeError``), as Gymnasium requires, and nothing is sent.
"""

from __future__ import annotations

import copy
import inspect
import math
import os
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

import ftsmc.envs
from ftsmc.errors import ConfigError
from ftsmc.params import names_where

from . import rig_options
from .gym_randomize import Randomization
from .interface import CART_POLE_OBSERVATIONS
from .rig_options import RigOptions
from .safety import UnsafeCommandError, command_from_action, stopped_error

__all__ = ["BALANCE_ID", "ENV_ID", "ENV_IDS", "IMPERFECTIONS", "IMPERFECTION_OPTIONS",
           "OBSERVATIONS", "OPTION_DEFAULTS", "RL_DEFAULTS", "SWINGUP_ID", "CartPoleEnv",
           "check_options", "control_options", "hardware_frame_skip", "observation_space",
           "observe", "plant_options", "resolve_options", "reward"]

#: The registered Gymnasium ids: the 1 kHz plant as it always was, and the two learning tasks.
ENV_ID = "ftsmc/CartPole-v0"
SWINGUP_ID = "ftsmc/CartPoleSwingup-v1"
BALANCE_ID = "ftsmc/CartPoleBalance-v1"
BACKENDS = ("mujoco", "hardware")
#: Initial pole angle [rad] of each task on the MuJoCo rig.
TASKS = {"swingup": math.pi, "balance": 0.1}
#: Observation layouts (see the module docstring).
OBSERVATIONS = ("raw", "wrapped", "sincos")
#: Reward weights on the cart excursion and the effort (see the module docstring).
X_WEIGHT, FORCE_WEIGHT = 0.1, 0.01
#: The MuJoCo rig's own physics step [s] (its default control period over its substeps).
PHYSICS_TIMESTEP_S = RigOptions.control_timestep_s / RigOptions.physics_substeps

#: Every Gym-level option of :class:`CartPoleEnv` with its default, declared once here (the
#: plant's own options go through ``plant_options``/``imperfections``). These defaults are
#: ``ftsmc/CartPole-v0``'s, so existing runs stay bit for bit as they were.
OPTION_DEFAULTS: dict[str, Any] = {
    "backend": "mujoco", "task": "swingup", "imperfections": "none", "plant_options": None,
    "duration_s": 20.0, "normalized_action": False, "control_hz": None, "observation": "raw",
    "randomize": None, "render_mode": None, "render_width": 480, "render_height": 480,
    "render_camera": "front",
}
#: What the learning ids (``*-v1``) change: 50 Hz (20 ms a step), 10 s episodes (500 steps),
#: sin/cos of the angle, unit actions.
RL_DEFAULTS: dict[str, Any] = {"control_hz": 50.0, "duration_s": 10.0, "observation": "sincos",
                               "normalized_action": True}
#: id -> (task, the keyword defaults its spec gives CartPoleEnv).
ENV_IDS: dict[str, tuple[str, dict[str, Any]]] = {
    ENV_ID: ("swingup", {}),
    SWINGUP_ID: ("swingup", RL_DEFAULTS),
    BALANCE_ID: ("balance", RL_DEFAULTS),
}
RENDER_MODES = ("human", "rgb_array", "depth_array")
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



def control_options(control_hz, backend: str, plant_options: Mapping[str, Any]
                    ) -> dict[str, Any]:
    """The plant options that make one Gymnasium step ``1 / control_hz`` [s]: on MuJoCo one
    control period of a whole number of the rig's own 1 ms physics steps
    (``physics_substeps``); on hardware the adapter's ``control_timestep_s``, the step
    divided into :func:`hardware_frame_skip` device periods. ``None``: none (the plant's own
    period)."""
    if control_hz is None:
        return {}
    if isinstance(control_hz, bool) or not isinstance(control_hz, (int, float)) \
            or not math.isfinite(control_hz) or not 1.0 <= control_hz <= 1.0 / PHYSICS_TIMESTEP_S:
        raise ConfigError("control_hz", "1 <= control_hz <= 1000 [Hz]", control_hz)
    clash = sorted({"control_timestep_s", "physics_substeps"} & set(plant_options))
    if clash:
        raise ConfigError(f"plant_options.{clash[0]}", "unset when control_hz is given",
                          plant_options[clash[0]])
    period = 1.0 / float(control_hz)
    if backend != "mujoco":
        return {"control_timestep_s": period / hardware_frame_skip(control_hz)}
    substeps = round(period / PHYSICS_TIMESTEP_S)
    if abs(substeps * PHYSICS_TIMESTEP_S - period) > 1e-9 * period:
        raise ConfigError("control_hz", f"1 / control_hz a whole multiple of the physics "
                          f"timestep ({PHYSICS_TIMESTEP_S:g} s)", control_hz)
    return {"control_timestep_s": period, "physics_substeps": substeps}


def hardware_frame_skip(control_hz) -> int:
    """Device periods per Gymnasium step on hardware: the fewest that bring the period within
    the device's longest tick (10 ms), each a whole number of microseconds; 1 without
    ``control_hz``."""
    if control_hz is None:
        return 1
    from .hardware.protocol import CONTROL_PERIOD_US_MAX

    period_us = 1e6 / float(control_hz)
    skip = max(1, math.ceil(period_us / CONTROL_PERIOD_US_MAX - 1e-9))
    while abs(period_us / skip - round(period_us / skip)) > 1e-6:
        skip += 1
    return skip


def observation_space(observation: str) -> spaces.Box:
    """The Box of an observation layout of :data:`OBSERVATIONS`."""
    inf = np.inf
    low = {"raw": [-inf] * 4, "wrapped": [-math.pi, -inf, -inf, -inf],
           "sincos": [-1.0, -1.0, -inf, -inf, -inf]}[observation]
    low = np.array(low)
    high = -low if observation != "raw" else np.full(4, inf)
    return spaces.Box(low, high, dtype=np.float64)


def observe(observation: str, theta, theta_dot, x, x_dot) -> np.ndarray:
    """The observation vector of a layout from the plant's measured state (scalars or arrays
    of shape ``(N,)``: then ``(N, size)``)."""
    if observation == "sincos":
        columns = (np.cos(theta), np.sin(theta), theta_dot, x, x_dot)
    elif observation == "wrapped":
        columns = (np.remainder(np.asarray(theta) + math.pi, 2 * math.pi) - math.pi, theta_dot,
                   x, x_dot)
    else:
        columns = (theta, theta_dot, x, x_dot)
    return np.stack(columns, axis=-1).astype(np.float64, copy=False)


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _check_choice(name: str, value, choices) -> None:
    if not isinstance(value, (str, type(None))) or value not in choices:
        raise ConfigError(name, f"one of {tuple(choices)}", value)


def resolve_options(options: Mapping[str, Any]) -> dict[str, Any]:
    """The env options: ``options`` over :data:`OPTION_DEFAULTS`, each checked; an unknown
    name raises :class:`ftsmc.errors.ConfigError`."""
    unknown = sorted(set(options) - set(OPTION_DEFAULTS))
    if unknown:
        raise ConfigError(unknown[0], "an option of CartPoleEnv "
                          f"({', '.join(OPTION_DEFAULTS)})", options[unknown[0]])
    o = {**OPTION_DEFAULTS, **options}
    check_options(o)
    return o


def check_options(o: dict[str, Any]) -> None:
    """Validate the env options ``o`` (every key of :data:`OPTION_DEFAULTS`)."""
    _check_choice("backend", o["backend"], BACKENDS)
    _check_choice("task", o["task"], TASKS)
    _check_choice("observation", o["observation"], OBSERVATIONS)
    _check_choice("render_mode", o["render_mode"], (None, *RENDER_MODES))
    d = o["duration_s"]
    if isinstance(d, bool) or not (isinstance(d, (int, float)) and math.isfinite(d)
                                   and d > 0):
        raise ConfigError("duration_s", "0 < duration_s < inf [s]", d)
    if o["plant_options"] is not None and not isinstance(o["plant_options"], Mapping):
        raise ConfigError("plant_options", "a dict of plant options", o["plant_options"])
    if o["backend"] == "hardware":
        for name in ("imperfections", "randomize", "render_mode"):
            if o[name] != OPTION_DEFAULTS[name]:
                raise ConfigError(name, f"{OPTION_DEFAULTS[name]!r} with backend "
                                  "'hardware' (a real rig has its own)", o[name])
    if o["render_mode"] == "human" and not _has_display():
        raise ConfigError("render_mode", "'human' with a display (DISPLAY is unset; "
                          "headless, use 'rgb_array' with MUJOCO_GL=egl)", "human")
    for name in ("render_width", "render_height"):
        n = o[name]
        if isinstance(n, bool) or not isinstance(n, int) or not 16 <= n <= 4096:
            raise ConfigError(name, "an integer, 16 <= n <= 4096 [pixels]", n)


def plant_options(o: dict[str, Any]) -> dict[str, Any]:
    """The backend's keyword options for the env's options ``o``."""
    extra = dict(o["plant_options"] or {})
    options: dict[str, Any] = {"duration_s": float(o["duration_s"])}
    options.update(control_options(o["control_hz"], o["backend"], extra))
    if o["backend"] == "mujoco":
        options["theta0"] = TASKS[o["task"]]
        options.update(_imperfection_options(o["imperfections"]))
        if o["render_mode"] is not None:
            options["scene"] = True  # floor, light, cameras; the same dynamics
    options.update(extra)
    return options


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
    control_hz : control rate [Hz] (``None``: the plant's own period).
    observation : ``"raw"``, ``"wrapped"`` or ``"sincos"``.
    randomize : domain randomisation: sweep-spec distributions of rig options, or a spec's path.
    render_mode : ``None``, ``"rgb_array"``, ``"depth_array"`` or ``"human"`` (MuJoCo only).
    render_width, render_height : frame size [pixels]; render_camera : a camera of the scene.

    Defaults: :data:`OPTION_DEFAULTS`.

    Attributes
    ----------
    plant : the wrapped ``dm_env`` plant (its ``guard``, ``time``, ``diagnostics()``).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 1000}

    def __init__(self, **options):
        o = resolve_options(options)
        self._init_options = dict(options)
        self.backend, self.render_mode = o["backend"], o["render_mode"]
        self.observation_mode = o["observation"]
        self._render_size = (o["render_width"], o["render_height"], o["render_camera"])
        self._randomization = None if o["randomize"] is None else Randomization(o["randomize"])
        self._base_options = plant_options(o)
        self.plant = ftsmc.envs.make(self.backend, **self._base_options)
        self._start_history(self._base_options)
        # Device periods per step (hardware at a control_hz slower than its 10 ms tick).
        self._frame_skip = 1 if self.backend == "mujoco" else hardware_frame_skip(o["control_hz"])
        self._normalized = bool(o["normalized_action"])
        self._force_limit = float(getattr(self.plant, "force_limit_n", math.inf))
        if self._normalized and not math.isfinite(self._force_limit):
            raise ConfigError("normalized_action", "False when force_limit_n is inf",
                              o["normalized_action"])
        bound = 1.0 if self._normalized else self._force_limit
        self.action_space = spaces.Box(-bound, bound, shape=(1,), dtype=np.float64)
        self.observation_space = observation_space(self.observation_mode)
        # The modes this machine can show (check_env makes an env in each declared one).
        modes = [m for m in RENDER_MODES if m != "human" or _has_display()]
        self.metadata = {"render_modes": modes,
                         "render_fps": round(1.0 / self.plant.control_timestep()
                                             / self._frame_skip)}
        self._renderer = None
        self._drawn: dict[str, Any] = {}
        self._episode_over = True

    # -- gymnasium.Env --------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset the plant (time 0, guard reset) and return ``(observation, info)``.

        ``seed`` reseeds ``np_random`` and, on MuJoCo, rebuilds the plant with that measurement
        noise seed. With ``randomize``, every reset draws the options from ``np_random`` and
        rebuilds the plant with them. ``options`` must be empty: the task is set at
        construction.
        """
        super().reset(seed=seed)
        if options:
            raise ConfigError("options", "empty (set the task at construction)", options)
        if self._randomization is not None:
            self._drawn, noise_seed = self._randomization.draw(self.np_random)
            self._rebuild({**self._base_options, **self._drawn, "seed": noise_seed})
        elif seed is not None and self.backend == "mujoco":
            self._rebuild({**self._base_options, "seed": int(seed)})
        elif self.backend == "mujoco" and self.plant.options.sensors.plain:
            # Exact sensors keep nothing across a reset: the copy needs only this episode.
            self._history = [None]
        else:
            self._history.append(None)  # the noise stream goes on: the copy replays it
        ts = self.plant.reset()
        self._episode_over = False
        if self.render_mode == "human":
            self.render()
        return self._observation(ts.observation), self._info(ts.observation)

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
        for _ in range(self._frame_skip - 1):  # the action held, through the same guard
            if ts.last():
                break
            ts = self.plant.step(force)
        self._history.append(command_from_action(force))
        obs = self._observation(ts.observation)
        diagnostics = self.plant.diagnostics()
        applied = float(diagnostics["force_n"]) if "force_n" in diagnostics \
            else command_from_action(force)
        theta = float(ts.observation["theta"])
        r = reward(theta, float(ts.observation["x"]), applied, self._x_limit(),
                   self._force_limit)
        terminated = bool(ts.last() and ts.discount == 0.0)
        truncated = bool(ts.last() and not terminated)
        self._episode_over = terminated or truncated
        if self.render_mode == "human":
            self.render()
        return obs, r, terminated, truncated, self._info(ts.observation)

    def render(self):
        """The current frame: ``(height, width, 3)`` uint8 for ``"rgb_array"``, ``(height,
        width)`` float32 depth for ``"depth_array"``, a window for ``"human"`` (``None``);
        ``None`` without a render mode."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() without a render_mode: pass render_mode= to make()")
            return None
        if self._renderer is None or self._renderer.model is not self.plant.mj_model:
            self._close_renderer()
            if not _has_display():
                # Gymnasium's renderer tries GLFW first, which cannot draw without a display.
                os.environ.setdefault("MUJOCO_GL", "egl")
            if os.environ.get("MUJOCO_GL") in ("egl", "osmesa"):
                # PyOpenGL must load the same platform (read once, when OpenGL is imported).
                os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
            from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

            width, height, camera = self._render_size
            visual = self.plant.mj_model.vis.global_  # the offscreen buffer must hold a frame
            visual.offwidth = max(width, visual.offwidth)
            visual.offheight = max(height, visual.offheight)
            self._renderer = MujocoRenderer(self.plant.mj_model, self.plant.mj_data,
                                            width=width, height=height, camera_name=camera)
        return self._renderer.render(self.render_mode)

    def close(self):
        """Close the renderer and the plant (on hardware: zero force, disarm, port closed)."""
        self._close_renderer()
        self.plant.close()
        super().close()

    # -- copies ----------------------------------------------------------------------------

    def __getstate__(self) -> dict[str, Any]:
        """What a copy needs: the options, the current plant's options, ``np_random`` and what
        the env did since that plant was built (see "Copies" in the module docstring)."""
        if self.backend != "mujoco":
            raise TypeError(f"a CartPoleEnv on backend {self.backend!r} cannot be pickled or "
                            "copied: it holds a live serial link to a rig")
        return {"options": self._init_options, "plant_options": self._built_options,
                "history": list(self._history), "np_random": self._np_random,
                "np_random_seed": self._np_random_seed, "drawn": dict(self._drawn),
                "episode_over": self._episode_over}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(**state["options"])
        self._rebuild(state["plant_options"])
        for event in state["history"]:
            if event is None:
                self.plant.reset()
            else:
                self.plant.step(event)
        self._history = list(state["history"])
        self._np_random, self._np_random_seed = state["np_random"], state["np_random_seed"]
        self._drawn, self._episode_over = state["drawn"], state["episode_over"]

    # -- helpers ---------------------------------------------------------------------------

    def _start_history(self, plant_options: dict[str, Any]) -> None:
        # A copy replays from here: a plant built with these options, then None for each reset
        # and the force [N] of each step.
        self._built_options = dict(plant_options)
        self._history: list[float | None] = []

    def _rebuild(self, plant_options: dict[str, Any]) -> None:
        self._close_renderer()
        self.plant.close()
        self.plant = ftsmc.envs.make("mujoco", **plant_options)
        self._start_history(plant_options)
        self._history.append(None)

    def _close_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _observation(self, obs) -> np.ndarray:
        return observe(self.observation_mode, *(obs[name] for name in CART_POLE_OBSERVATIONS))

    def _x_limit(self) -> float:
        soft = self.plant.guard.soft_rail_limit_m
        return soft if math.isfinite(soft) else 1.0

    def _info(self, obs) -> dict[str, Any]:
        plant = self.plant
        info = {"time_s": float(plant.time), "stop_reason": plant.stop_reason,
                "force_n": float(plant.diagnostics().get("force_n", 0.0)),
                "guard": dict(plant.guard.counters), "theta_rad": float(obs["theta"])}
        if self._randomization is not None:
            # A drawn disturbance family without an amplitude ("none") as the same kind of
            # value as the others ({"kind": ...}): a vector env stacks the sub-envs' infos.
            info["randomized"] = {k: {"kind": v} if k == "disturbance" and isinstance(v, str)
                                  else copy.deepcopy(v) for k, v in self._drawn.items()}
        return info


def _signature() -> inspect.Signature:
    """``CartPoleEnv(**options)``'s keywords and defaults, from :data:`OPTION_DEFAULTS`."""
    params = [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD)]
    params += [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default)
               for name, default in OPTION_DEFAULTS.items()]
    return inspect.Signature(params)


CartPoleEnv.__init__.__signature__ = _signature()


def register() -> None:
    """Register the ids of :data:`ENV_IDS` with Gymnasium (done on import of this module)."""
    for env_id, (task, defaults) in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        kwargs = {"task": task, **defaults}
        steps = None
        vector = None
        if defaults:
            steps = round(defaults["duration_s"] * defaults["control_hz"])
            vector = "ftsmc.envs.gym_vector:CartPoleVectorEnv"
        gymnasium.register(id=env_id, entry_point="ftsmc.envs.gym_env:CartPoleEnv",
                           kwargs=kwargs if defaults else {}, max_episode_steps=steps,
                           vector_entry_point=vector)


register()
