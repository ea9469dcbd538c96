"""``ftsmc evaluate CONTROLLER... --backend gym``: controllers scored on a Gymnasium task, by the
return a learning agent is scored by (docs/evaluate.md, docs/gym.md).

Every controller, a built-in (built as the ``swingup`` scenario builds it) or a user class,
acts through ``env.step`` only, at the task's own control rate: on ``ftsmc/CartPoleSwingup-v1``
one action per 20 ms (50 Hz, the rate PPO learns at), on ``ftsmc/CartPole-v0`` one per 1 ms.
The controller is built for that period (its ``dt`` is the task's step, its force limit the
task's), and reads the raw state ``[theta, theta_dot, x, x_dot]`` (the env is made with
``observation = "raw"``: the same plant and reward, the state unencoded). A normalised action is
the command divided by the force limit. Episode ``i`` is ``env.reset(seed = seed + i)``.

Per controller: the mean and standard deviation of the episode return, the success rate with
its 95 % Wilson interval (success: the episode was not terminated and the pole was upright,
``|theta| < 0.05`` rad wrapped, over its last :data:`HOLD_S` seconds), and the median swing-up
time (the start of the final upright stretch) of the successful episodes.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ftsmc.controller import CartStateController
from ftsmc.experiment import scenarios
from ftsmc.experiment.sweep import toml_value, wilson_interval
from ftsmc.validation import choice, integer

__all__ = ["GYM_IDS", "HOLD_S", "UPRIGHT_RAD", "action_scale", "box_randomization",
           "gym_controller", "gym_episode", "gym_scores", "make_env"]

GYM_IDS = ("ftsmc/CartPoleSwingup-v1", "ftsmc/CartPole-v0")
UPRIGHT_RAD = 0.05
HOLD_S = 1.0


def box_randomization() -> dict[str, Any]:
    """The robustness box of the card (:data:`ftsmc.experiment.evaluate.MC_BOX`, the
    parameters of examples/sweeps/robustness.toml) less the measurement delay, whose unit is a
    control period (10 steps are 200 ms at 50 Hz): what docs/gym.md's PPO evaluation draws."""
    from ftsmc.experiment.evaluate import MC_BOX

    return {k: v for k, v in MC_BOX.items() if not k.endswith("measurement_delay_steps")}


def make_env(gym_id: str, box: bool = False):
    """``gym_id`` with the raw observation (and the box drawn at every reset with ``box``)."""
    import gymnasium

    import ftsmc.envs.gym_env  # noqa: F401  (registers the ids)

    choice("--gym-id", gym_id, GYM_IDS)
    options = {"randomize": box_randomization()} if box else {}
    return gymnasium.make(gym_id, observation="raw", **options)


def action_scale(env) -> float:
    """Newtons to the action's unit, taken before any reset (a drawn force limit is the
    plant's, the action keeps the undrawn one): 1 on a newton action space, 1 / F_max on a
    normalised one."""
    return float(env.action_space.high[0]) / float(env.unwrapped.plant.force_limit_n)


def gym_controller(overrides: dict[str, str], env) -> Any:
    """The ``swingup`` scenario's controller with ``overrides``, built for ``env``'s control
    period (the scenario's plant is given the same period and the env's force limit)."""

    plant = env.unwrapped.plant
    period = float(plant.control_timestep())
    substeps = int(plant.physics_substeps)
    sets = [f"{k}={toml_value(v)}" for k, v in overrides.items()]
    sets += [f"plant_options.control_timestep_s={period!r}",
             f"plant_options.physics_substeps={substeps}",
             f"plant_options.force_limit_n={float(plant.force_limit_n)!r}"]
    config = scenarios.apply_overrides(scenarios.load_scenario("swingup"), sets)
    built = scenarios.build(config)
    built.env.close()
    return built.controller, built.reference


def gym_episode(env, controller, reference, seed: int, scale: float, record: bool = False
                ) -> dict[str, Any]:
    """One episode: its return, steps, how it ended and the swing-up time [s]; with
    ``record``, also ``theta`` [rad] after every step and the ``force_n`` applied in it."""
    controller.reset()
    obs, info = env.reset(seed=seed)
    cart_state = isinstance(controller, CartStateController)
    ret, t_hist, theta_hist, forces = 0.0, [], [], []
    while True:
        theta, theta_dot, x, x_dot = (float(v) for v in obs)
        t = float(info["time_s"])
        r, r_dot, r_ddot = reference.sample(t)
        u = controller.compute_cart_pole(t, theta, theta_dot, x, x_dot, r, r_dot, r_ddot) \
            if cart_state else controller.compute(t, theta, theta_dot, r, r_dot, r_ddot)
        obs, reward, terminated, truncated, info = env.step(
            np.array([u * scale]))
        ret += float(reward)
        t_hist.append(float(info["time_s"]))
        theta_hist.append(float(obs[0]))
        forces.append(float(info["force_n"]))
        if terminated or truncated:
            break
    t_arr = np.array(t_hist)
    wrapped = np.abs(np.remainder(np.array(theta_hist) + np.pi, 2 * np.pi) - np.pi)
    outside = np.nonzero(wrapped >= UPRIGHT_RAD)[0]
    start = 0.0 if not outside.size else (math.inf if outside[-1] == len(t_arr) - 1
                                          else float(t_arr[outside[-1] + 1]))
    held = math.isfinite(start) and t_arr[-1] - start >= HOLD_S - 1e-9
    out = {"seed": seed, "return": ret, "steps": len(t_arr), "terminated": bool(terminated),
           "stop_reason": info.get("stop_reason"), "swingup_time_s": start,
           "success": bool(held and not terminated)}
    if record:
        out.update(theta=theta_hist, force_n=forces)
    return out


def gym_scores(controllers: dict[str, dict[str, str]], *, gym_id: str = GYM_IDS[0],
               episodes: int = 10, seed: int = 0, box: bool = False) -> dict[str, Any]:
    """Every controller over ``episodes`` episodes of ``gym_id`` (drawn from the robustness
    box with ``box``); the card's data."""
    episodes = integer("--episodes", episodes, low=1, high=10_000)
    env = make_env(gym_id, box)
    scale = action_scale(env)
    try:
        out: dict[str, Any] = {"backend": "gym", "gym_id": gym_id, "episodes": episodes,
                               "seed": seed, "box": bool(box),
                               "period_s": float(env.unwrapped.plant.control_timestep()),
                               "force_limit_n": float(env.unwrapped.plant.force_limit_n),
                               "controllers": {}}
        for label, overrides in controllers.items():
            controller, reference = gym_controller(overrides, env)
            runs = [gym_episode(env, controller, reference, seed + i, scale)
                    for i in range(episodes)]
            returns = np.array([r["return"] for r in runs])
            ok = sum(r["success"] for r in runs)
            times = [r["swingup_time_s"] for r in runs if r["success"]]
            out["controllers"][label] = {
                "overrides": overrides, "episodes": runs,
                "return_mean": float(returns.mean()), "return_std": float(returns.std()),
                "successes": ok, "success_rate": ok / episodes,
                "success_ci95": list(wilson_interval(ok, episodes)),
                "median_swingup_time_s": float(np.median(times)) if times else None}
    finally:
        env.close()
    out["ranking"] = sorted(out["controllers"],
                            key=lambda c: -out["controllers"][c]["return_mean"])
    return out
