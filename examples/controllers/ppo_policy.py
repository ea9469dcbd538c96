"""A learned swing-up: Stable-Baselines3 PPO's policy network, evaluated with numpy.

``scripts/gym_ppo.py --export`` trains it on ``ftsmc/CartPoleSwingup-v1`` (50 Hz, sin/cos
observation, actions in [-1, 1] times 20 N) and writes its weights to ``ppo_swingup.npz`` beside
this file. The class runs that network wherever a controller runs, torch not needed::

    ftsmc run swingup --set controller.law=examples/controllers/ppo_policy.py:PPOPolicy
    ftsmc evaluate examples/controllers/ppo_policy.py:PPOPolicy --out runs/card-ppo

The network is SB3's ``MlpPolicy`` actor: two tanh layers and a linear output, the mean of the
Gaussian policy (what ``predict(..., deterministic=True)`` returns), clipped to [-1, 1]. The
policy was trained acting every 20 ms, so the class holds each action for ``1 / policy_hz``
seconds and evaluates the network at the samples on that grid, whatever the plant's control
period ``dt`` (a multiple of it).
"""

import math
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


class PPOPolicy:
    def __init__(self, dt, weights="ppo_swingup.npz", policy_hz=50.0, action_scale_n=20.0):
        path = Path(weights)
        path = path if path.is_absolute() else HERE / path
        with np.load(path) as data:
            self.layers = [(data[f"w{k}"], data[f"b{k}"]) for k in range(3)]
        self.hold_steps = max(1, round(1.0 / (policy_hz * dt)))  # control periods per action
        self.action_scale_n = float(action_scale_n)

    def reset(self):
        self.k = 0
        self.force_n = 0.0

    def action(self, cos_theta, sin_theta, theta_dot, x, x_dot) -> float:
        """The network's action in [-1, 1] for one observation (the env's sin/cos layout)."""
        h = np.array([cos_theta, sin_theta, theta_dot, x, x_dot])
        (w0, b0), (w1, b1), (w2, b2) = self.layers
        h = np.tanh(w0 @ h + b0)
        h = np.tanh(w1 @ h + b1)
        return float(np.clip(w2 @ h + b2, -1.0, 1.0)[0])

    def step(self, t, obs):
        if self.k % self.hold_steps == 0:
            a = self.action(math.cos(obs.theta), math.sin(obs.theta), obs.theta_dot, obs.x,
                            obs.x_dot)
            self.force_n = a * self.action_scale_n
        self.k += 1
        return self.force_n
