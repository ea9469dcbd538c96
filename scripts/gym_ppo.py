"""Learning benchmark: Stable-Baselines3 PPO on ``ftsmc/CartPoleSwingup-v1``, then the trained
policy and the FTSMC swing-up supervisor on the same draws of the robustness box.

Not a test, and neither torch nor stable-baselines3 is a dependency of ftsmc: run it in a
throwaway virtual environment (docs/gym.md)::

    python3 -m venv /tmp/rlvenv
    /tmp/rlvenv/bin/pip install torch==2.13.0 stable-baselines3
    /tmp/rlvenv/bin/pip install -e .
    /tmp/rlvenv/bin/python scripts/gym_ppo.py --steps 300000 --out runs/ppo

PPO trains on the native vector env (``vectorization_mode="vector_entry_point"``, ``SameStep``
autoreset, adapted to SB3's ``VecEnv`` here) with SB3's default hyperparameters but rollouts of
2048 steps. Writes ``OUT/curve.csv`` (env steps, wall time [s], mean return of the episodes
finished in each rollout), ``OUT/curve.png`` and ``OUT/evaluation.json``, and prints every
figure it writes. ``--export PATH`` writes the policy network's weights for
``examples/controllers/ppo_policy.py`` (a numpy class any ``ftsmc`` command can run) and checks
its actions against SB3's; ``--card DIR`` then scores it with ``ftsmc evaluate`` beside the
built-ins.
The evaluation draws ``--draws`` episodes of the robustness box (``examples/sweeps/
robustness.toml``'s plant options without ``measurement_delay_steps``, whose unit is a control
period and so differs between 50 Hz and 1 kHz) with seeds 0, 1, ...: the same seed draws the
same plant for both controllers. The policy acts at 50 Hz, the supervisor at its own 1 kHz.
Success: no safety stop, and the pole within ``--upright`` rad of upright through the last
second of the 10 s episode.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
import tomllib
from pathlib import Path

import gymnasium
import numpy as np

import ftsmc.envs.gym_env as gym_env
from ftsmc.factory import make_controller
from ftsmc.gains import paper_gains
from ftsmc.models import CartPoleParameters, ReducedPendulumModel

ROOT = Path(__file__).resolve().parents[1]
BOX = ROOT / "examples" / "sweeps" / "robustness.toml"
EPISODE_S = 10.0


def box_table() -> dict:
    """The robustness box's plant options, less the measurement delay (see the docstring)."""
    with open(BOX, "rb") as f:
        params = tomllib.load(f)["parameters"]
    return {k: v for k, v in params.items()
            if k.startswith("plant_options.") and not k.endswith("measurement_delay_steps")}


def export(model, path: Path, draws: int = 2000) -> float:
    """Write the actor's weights for ``examples/controllers/ppo_policy.py`` and return the
    largest difference between its numpy action and SB3's deterministic one over ``draws``
    observations of random episodes (clipped to the action space, as ``predict`` does)."""
    import importlib.util

    import torch

    policy = model.policy
    linears = [m for m in policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    linears.append(policy.action_net)
    arrays = {}
    for k, layer in enumerate(linears):
        arrays[f"w{k}"] = layer.weight.detach().cpu().numpy().astype(np.float64)
        arrays[f"b{k}"] = layer.bias.detach().cpu().numpy().astype(np.float64)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    spec = importlib.util.spec_from_file_location("ppo_policy", ROOT / "examples" /
                                                  "controllers" / "ppo_policy.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    ours = module.PPOPolicy(dt=0.02, weights=str(path.resolve()))
    env = gymnasium.make(gym_env.SWINGUP_ID, randomize=box_table())
    obs, _ = env.reset(seed=12345)
    worst = 0.0
    rng = np.random.default_rng(0)
    for _ in range(draws):
        theirs, _ = model.predict(obs, deterministic=True)
        worst = max(worst, abs(ours.action(*obs) - float(theirs[0])))
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-1.0, 1.0, size=1))
        if terminated or truncated:
            obs, _ = env.reset()
    return worst


def score_card(out: Path, weights: Path, quick: bool, python: str) -> int:
    """``ftsmc evaluate`` of the exported policy beside the built-ins, into ``out``, run by
    ``python`` (the project's environment: the throwaway one may hold another MuJoCo)."""
    import subprocess

    law = f"{ROOT / 'examples' / 'controllers' / 'ppo_policy.py'}:PPOPolicy"
    command = [python, "-m", "ftsmc.cli", "evaluate", law, "--out", str(out)]
    if weights.resolve() != (ROOT / "examples" / "controllers" / "ppo_swingup.npz").resolve():
        print(f"note: the card's class reads examples/controllers/ppo_swingup.npz, not {weights}")
    if quick:
        command.append("--quick")
    print("score card:", " ".join(command))
    return subprocess.call(command)


def sb3_vec_env(num_envs: int, **options):
    """The native vector env (``vector_entry_point``, ``SameStep`` autoreset) as an SB3
    ``VecEnv``: SB3 wants the reset observation at once and the last one in
    ``info["terminal_observation"]``, which is what ``SameStep`` gives."""
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    class NativeVecEnv(VecEnv):
        def __init__(self):
            self.env = gymnasium.make_vec(gym_env.SWINGUP_ID, num_envs=num_envs,
                                          vectorization_mode="vector_entry_point",
                                          autoreset_mode="SameStep", **options)
            super().__init__(num_envs, self.env.single_observation_space,
                             self.env.single_action_space)
            self._actions = None

        def reset(self):
            seed = self._seeds[0] if self._seeds and self._seeds[0] is not None else None
            obs, _ = self.env.reset(seed=seed)
            self._reset_seeds()
            return obs

        def step_async(self, actions):
            self._actions = np.asarray(actions, dtype=np.float64).reshape(num_envs, 1)

        def step_wait(self):
            obs, reward, terminated, truncated, info = self.env.step(self._actions)
            done = terminated | truncated
            infos = [{} for _ in range(num_envs)]
            for i in np.flatnonzero(done):
                infos[i]["terminal_observation"] = info["final_obs"][i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            return obs, reward.astype(np.float32), done, infos

        def close(self):
            self.env.close()

        def get_attr(self, attr_name, indices=None):
            return [getattr(self, attr_name, None)] * len(self._get_indices(indices))

        def set_attr(self, attr_name, value, indices=None):
            raise NotImplementedError(attr_name)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            raise NotImplementedError(method_name)

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(self._get_indices(indices))

    return NativeVecEnv()


def train(steps: int, n_envs: int, seed: int, out: Path, options: dict):
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor

    rows: list[tuple[int, float, float, int]] = []
    start = time.perf_counter()

    class Curve(BaseCallback):
        def __init__(self):
            super().__init__()
            self.returns: list[float] = []

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    self.returns.append(float(info["episode"]["r"]))
            return True

        def _on_rollout_end(self) -> None:
            if self.returns:
                rows.append((self.num_timesteps, time.perf_counter() - start,
                             float(np.mean(self.returns)), len(self.returns)))
                self.returns = []

    torch.set_num_threads(1)  # a small MLP: more threads only contend on a shared machine
    vec = VecMonitor(sb3_vec_env(n_envs, **options))
    # SB3's defaults but 2048 // n_envs steps per env and rollout: a curve point every 2048.
    model = PPO("MlpPolicy", vec, n_steps=max(1, 2048 // n_envs), seed=seed, verbose=0,
                device="cpu")
    model.learn(total_timesteps=steps, callback=Curve())
    wall = time.perf_counter() - start
    steps = model.num_timesteps
    with open(out / "curve.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_steps", "wall_s", "mean_return", "episodes"])
        w.writerows(rows)
    return model, rows, wall, steps


def plot(rows, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([r[0] for r in rows], [r[2] for r in rows])
    ax.set_xlabel("env steps")
    ax.set_ylabel("mean episode return (of 500)")
    ax.set_title(f"SB3 PPO on {gym_env.SWINGUP_ID}")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "curve.png", dpi=120)


def success(thetas: list[float], terminated: bool, dt: float, upright: float) -> bool:
    last = thetas[-round(1.0 / dt):]
    wrapped = [abs(math.remainder(t, 2 * math.pi)) for t in last]
    return not terminated and len(thetas) >= round(EPISODE_S / dt) and max(wrapped) < upright


def episode_policy(model, seed, upright: float, randomize="box") -> bool:
    options = {"randomize": box_table()} if randomize == "box" else {}
    env = gymnasium.make(gym_env.SWINGUP_ID, **options)
    obs, info = env.reset(seed=seed)
    thetas, terminated, truncated = [], False, False
    while not (terminated or truncated):
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        thetas.append(info["theta_rad"])
    return success(thetas, terminated, 1.0 / 50.0, upright)


def episode_supervisor(seed: int, upright: float) -> bool:
    env = gym_env.CartPoleEnv(duration_s=EPISODE_S, randomize=box_table())
    dt = env.plant.control_timestep()
    ctrl = make_controller("supervisor", ReducedPendulumModel(CartPoleParameters()), env.plant,
                           gains=paper_gains("rig"), u_limit=20.0, inner="remark3")
    ctrl.reset()
    obs, info = env.reset(seed=seed)
    thetas, terminated, truncated = [], False, False
    while not (terminated or truncated):
        th, th_dot, x, x_dot = (float(v) for v in obs)
        u = ctrl.compute_cart_pole(info["time_s"], th, th_dot, x, x_dot, 0.0, 0.0, 0.0)
        obs, _, terminated, truncated, info = env.step(np.array([u]))
        thetas.append(info["theta_rad"])
    return success(thetas, terminated, dt, upright)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300_000, help="PPO env steps")
    parser.add_argument("--envs", type=int, default=16, help="envs of the native vector env")
    parser.add_argument("--train-on-box", action="store_true",
                        help="train with the box drawn per episode and sub-env (dynamics, "
                        "noise, disturbances)")
    parser.add_argument("--export", type=Path, default=None,
                        help="write the policy's weights here (examples/controllers/"
                        "ppo_swingup.npz is the example's)")
    parser.add_argument("--card", type=Path, default=None,
                        help="then score the exported policy with ftsmc evaluate into this "
                        "folder")
    parser.add_argument("--card-quick", action="store_true", help="ftsmc evaluate --quick")
    parser.add_argument("--card-python", default=str(ROOT / ".venv" / "bin" / "python"),
                        help="the Python that runs ftsmc evaluate (default: the project's "
                        ".venv)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--draws", type=int, default=50, help="robustness-box episodes")
    parser.add_argument("--upright", type=float, default=0.2, help="success band [rad]")
    parser.add_argument("--out", type=Path, default=Path("runs/ppo"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    options = {"randomize": box_table()} if args.train_on_box else {}
    model, rows, wall, steps = train(args.steps, args.envs, args.seed, args.out, options)
    model.save(args.out / "ppo_model.zip")
    worst = None
    if args.export is not None:  # first: the evaluation below takes minutes
        worst = export(model, args.export)
        print(f"exported {args.export}: numpy against SB3 actions, largest difference "
              f"{worst:.2e}")
    plot(rows, args.out)
    print(f"PPO: {steps} env steps in {wall:.1f} s ({steps / wall:.0f} env-steps/s, "
          "training included)")
    for r in rows[:: max(1, len(rows) // 10)] + rows[-1:]:
        print(f"  {r[0]:>7d} steps  {r[1]:7.1f} s  mean return {r[2]:7.2f} ({r[3]} episodes)")
    policy = [episode_policy(model, s, args.upright) for s in range(args.draws)]
    supervisor = [episode_supervisor(s, args.upright) for s in range(args.draws)]
    nominal = episode_policy(model, None, args.upright, randomize=None)
    result = {"env_steps": steps, "wall_s": wall, "n_envs": args.envs,
              "trained_on_box": args.train_on_box, "ppo_nominal_success": nominal,
              "final_mean_return": rows[-1][2] if rows else None, "draws": args.draws,
              "upright_rad": args.upright, "ppo_success": sum(policy),
              "ftsmc_success": sum(supervisor)}
    (args.out / "evaluation.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"nominal rig: PPO {'up' if nominal else 'not up'} at the end")
    print(f"robustness box, {args.draws} draws: PPO {sum(policy)}/{args.draws}, "
          f"FTSMC supervisor {sum(supervisor)}/{args.draws}")
    if args.export is not None:
        result["export"] = {"path": str(args.export), "max_abs_action_difference": worst}
        (args.out / "evaluation.json").write_text(json.dumps(result, indent=2) + "\n")
        if args.card is not None:
            return score_card(args.card, args.export, args.card_quick, args.card_python)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
