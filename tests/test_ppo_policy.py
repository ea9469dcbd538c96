"""The learned example controller (``examples/controllers/ppo_policy.py``, weights written by
``scripts/gym_ppo.py --export``): the same class swings up the rig in ``ftsmc run`` at 1 kHz
and in the Gymnasium task it was trained on at 50 Hz, holding each action for 20 ms."""

from __future__ import annotations

import json
import math
from collections import namedtuple
from pathlib import Path

import gymnasium
import numpy as np

import ftsmc.envs.gym_env as gym_env
from ftsmc.cli import main as cli
from ftsmc.experiment.user_law import load_controller_class

ROOT = Path(__file__).resolve().parents[1]
PPO = f"{ROOT}/examples/controllers/ppo_policy.py:PPOPolicy"
Obs = namedtuple("Obs", "x x_dot theta theta_dot")


def test_the_policy_holds_each_action_for_its_20_ms_at_a_1_khz_period():
    policy = load_controller_class(PPO)(dt=0.001)
    policy.reset()
    rng = np.random.default_rng(3)
    forces = [policy.step(k * 0.001, Obs(*rng.uniform(-1.0, 1.0, 4))) for k in range(200)]
    changes = [k for k in range(1, 200) if forces[k] != forces[k - 1]]
    assert changes and all(k % 20 == 0 for k in changes), changes
    assert max(abs(f) for f in forces) <= 20.0


def test_the_policy_swings_up_the_gymnasium_task_it_was_trained_on():
    policy = load_controller_class(PPO)(dt=0.02)
    env = gymnasium.make(gym_env.SWINGUP_ID)
    obs, info = env.reset(seed=0)
    thetas, terminated, truncated = [], False, False
    while not (terminated or truncated):
        obs, _, terminated, truncated, info = env.step(np.array([policy.action(*obs)]))
        thetas.append(info["theta_rad"])
    assert not terminated and len(thetas) == 500
    # Upright (within 0.2 rad) through the episode's last second.
    assert max(abs(math.remainder(t, 2 * math.pi)) for t in thetas[-50:]) < 0.2


def test_the_policy_swings_up_the_rig_through_ftsmc_run(tmp_path):
    code = cli.main(["run", "swingup", "--set", f"controller.law={PPO!r}",
                     "--out", str(tmp_path / "out"), "--no-progress"])
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert code == 0 and summary["controller"] == "PPOPolicy"
    assert summary["stop_reason"] == "duration reached" and summary["upright_at_end"]
    assert summary["swingup_time_s"] < 10.0 and summary["max_abs_u"] <= 20.0
