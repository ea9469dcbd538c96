"""Scenario ``paper-track`` with the library API: the paper's tracking run on the MuJoCo rig.

The rail is unlimited (theta_d = 0.5 sin t needs about 100 m of it, paper note 15), friction is off
and the paper's d(x, t) acts on the pole; MuJoCo supplies the true multibody response::

    python scripts/paper_track.py --duration 20
"""

import argparse
import math

import ftsmc.envs
from ftsmc.experiment.runner import run_closed_loop
from ftsmc.gains import paper_gains
from ftsmc.laws import Remark3
from ftsmc.models import ReducedPendulumModel
from ftsmc.references import Sinusoid

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--duration", type=float, default=20.0, help="horizon [s]")
args = parser.parse_args()

rig = ftsmc.envs.make("mujoco", rail="unlimited", theta0=0.5, theta_dot0=-1.0,
                force_limit_n=math.inf, cart_friction_n=0.0, cart_damping_ns_m=0.0,
                pivot_damping_nms_rad=0.0, disturbance="paper-pendulum",
                duration_s=args.duration)
law = Remark3(ReducedPendulumModel(), paper_gains("pendulum"), dt=rig.control_timestep())
result = run_closed_loop(rig, law, Sinusoid(0.5, 1.0), state_keys=("theta", "theta_dot"),
                         duration_s=args.duration)
s = result.summary
print(f"iae_e1 {s['iae_e1']:.6g}, iae_e2 {s['iae_e2']:.6g}, isv {s['isv']:.6g}")
print(f"cart travelled up to {s['max_abs_x_m']:.1f} m; lumped disturbance rms "
      f"{s['lumped_disturbance_rms']:.3g} rad/s^2 (MuJoCo theta'' minus f + b u)")
