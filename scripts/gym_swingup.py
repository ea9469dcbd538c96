"""The FTSMC swing-up supervisor driving ``ftsmc/CartPole-v0`` through the Gymnasium API.

Trains nothing: it shows that the Gymnasium task is the same plant as ``ftsmc run swingup``. The
supervisor, its inner Remark-3 law with the rig gains and the 20 N limit are built as the
``swingup`` scenario builds them, and every action goes through ``env.step``; the trajectory
equals the one ``ftsmc run swingup`` logs (``tests/test_gym.py`` compares them)::

    python scripts/gym_swingup.py                      # 20 s, prints the return and the catch
    python scripts/gym_swingup.py --out traj.npz       # also save t, theta, theta_dot, x, x_dot, F
    python scripts/gym_swingup.py --imperfections sensors
"""

import argparse

import gymnasium
import numpy as np

import ftsmc.envs.gym_env  # noqa: F401  (registers ftsmc/CartPole-v0)
from ftsmc.factory import make_controller
from ftsmc.gains import paper_gains
from ftsmc.models import CartPoleParameters, ReducedPendulumModel

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--duration", type=float, default=20.0, help="episode length [s]")
parser.add_argument("--imperfections", default="none", help="preset of ftsmc.envs.gym_env")
parser.add_argument("--out", help="save the trajectory to this .npz file")
args = parser.parse_args()

env = gymnasium.make("ftsmc/CartPole-v0", duration_s=args.duration,
                     imperfections=args.imperfections)
# As the swingup scenario builds it: the controller believes the paper's parameters, the inner
# Remark-3 law uses the validated rig gains; period and force limit (20 N) are the rig's.
supervisor = make_controller("supervisor", ReducedPendulumModel(CartPoleParameters()),
                             env.unwrapped.plant, gains=paper_gains("rig"), inner="remark3")

supervisor.reset()
obs, info = env.reset()
rows, ret = [], 0.0
while True:
    theta, theta_dot, x, x_dot = (float(v) for v in obs)
    t = info["time_s"]
    # Reference theta_d = 0 (upright), as in the swingup scenario.
    u = supervisor.compute_cart_pole(t, theta, theta_dot, x, x_dot, 0.0, 0.0, 0.0)
    obs, r, terminated, truncated, info = env.step(np.array([u]))
    rows.append((t, theta, theta_dot, x, x_dot, info["force_n"]))
    ret += r
    if terminated or truncated:
        break
env.close()

traj = np.array(rows)
# Upright (|theta| < 0.05 rad, wrapped) from the step after the last one outside that band.
outside = np.nonzero(np.abs(np.mod(traj[:, 1] + np.pi, 2 * np.pi) - np.pi) >= 0.05)[0]
print(f"steps {len(traj)}, return {ret:.6f}, ended by {info['stop_reason']}")
if len(outside) and outside[-1] == len(traj) - 1:
    print("not upright at the end")
else:
    print(f"upright from t = {traj[outside[-1] + 1, 0] if len(outside) else 0.0:.3f} s")
if args.out:
    np.savez(args.out, t=traj[:, 0], theta=traj[:, 1], theta_dot=traj[:, 2], x=traj[:, 3],
             x_dot=traj[:, 4], force_n=traj[:, 5])
    print(f"trajectory: {args.out}")
