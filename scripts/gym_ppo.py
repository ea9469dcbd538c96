"""Learning benchmark: Stable-Baselines3 PPO on ``ftsmc/CartPoleSwingup-v1``, then the trained
policy and the FTSMC swing-up supervisor on the same draws of the robustness box.

Not a test, and neither torch nor stable-baselines3 is a dependency of ftsmc: run it in a
throwaway virtual environment (docs/gym.md)::

    python3 -m venv /tmp/rlvenv
    /tmp/rlvenv/bin/pip install torch==2.13.0 stable-baselines3
    /tmp/rlvenv/bin/pip install -e .
    /tmp/rlvenv/bin/python scripts/gym_ppo.py --steps 100000 --out runs/ppo

Writes ``OUT/curve.csv`` (env steps, wall time [s], mean return of the episodes finished in
each rollout), ``OUT/curve.png`` and ``OUT/evaluation.json``, and prints every figure it writes.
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


def train(steps: int, n_envs: int, seed: int, out: Path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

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

    import torch

    torch.set_num_threads(1)  # a small MLP: more threads only contend on a shared machine
    vec = make_vec_env(gym_env.SWINGUP_ID, n_envs=n_envs, seed=seed)
    # SB3's defaults but 256 steps per env and rollout, so the curve has a point every 2048.
    model = PPO("MlpPolicy", vec, n_steps=256, seed=seed, verbose=0, device="cpu")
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


def episode_policy(model, seed: int, upright: float) -> bool:
    env = gymnasium.make(gym_env.SWINGUP_ID, randomize=box_table())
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
    ctrl = make_controller("supervisor", ReducedPendulumModel(CartPoleParameters()), dt,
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
    parser.add_argument("--steps", type=int, default=100_000, help="PPO env steps")
    parser.add_argument("--envs", type=int, default=8, help="envs in SB3's vector env")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--draws", type=int, default=50, help="robustness-box episodes")
    parser.add_argument("--upright", type=float, default=0.2, help="success band [rad]")
    parser.add_argument("--out", type=Path, default=Path("runs/ppo"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    model, rows, wall, steps = train(args.steps, args.envs, args.seed, args.out)
    plot(rows, args.out)
    print(f"PPO: {steps} env steps in {wall:.1f} s ({steps / wall:.0f} env-steps/s, "
          "training included)")
    for r in rows[:: max(1, len(rows) // 10)] + rows[-1:]:
        print(f"  {r[0]:>7d} steps  {r[1]:7.1f} s  mean return {r[2]:7.2f} ({r[3]} episodes)")
    policy = [episode_policy(model, s, args.upright) for s in range(args.draws)]
    supervisor = [episode_supervisor(s, args.upright) for s in range(args.draws)]
    result = {"env_steps": steps, "wall_s": wall, "n_envs": args.envs,
              "final_mean_return": rows[-1][2] if rows else None, "draws": args.draws,
              "upright_rad": args.upright, "ppo_success": sum(policy),
              "ftsmc_success": sum(supervisor)}
    (args.out / "evaluation.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"robustness box, {args.draws} draws: PPO {sum(policy)}/{args.draws}, "
          f"FTSMC supervisor {sum(supervisor)}/{args.draws}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
