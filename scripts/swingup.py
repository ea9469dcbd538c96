"""The MuJoCo rig with the library API: swing-up, balance or tracking by the supervisor.

Covers the built-in scenarios ``swingup`` (from hanging), ``balance`` (``--theta0 0.1``) and
``track`` (``--track``: theta_d = 0.1 cos(pi t) from theta0 = 0.1)::

    python scripts/swingup.py --noise          # swing up with sensor noise on
    python scripts/swingup.py --theta0 0.1 --track
"""

import argparse
import math

import ftsmc.envs
from ftsmc.experiment.runner import run_closed_loop
from ftsmc.gains import paper_gains
from ftsmc.laws import Remark3
from ftsmc.models import CartPoleParameters, ReducedPendulumModel
from ftsmc.references import Constant, Sinusoid
from ftsmc.swingup import SwingUpSupervisor

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--duration", type=float, default=15.0, help="horizon [s]")
parser.add_argument("--theta0", type=float, default=math.pi, help="initial pole angle [rad]")
parser.add_argument("--track", action="store_true", help="track 0.1 cos(pi t) instead of 0")
parser.add_argument("--noise", action="store_true", help="encoder-like noise on every channel")
args = parser.parse_args()

noise = dict(theta_noise_std_rad=2e-3, theta_dot_noise_std_rad_s=0.02, x_noise_std_m=1e-3,
             x_dot_noise_std_m_s=0.01, seed=1) if args.noise else {}
# The rig: 0.5 m half travel, 20 N motor, friction and damping on, the guard in front of it.
rig = ftsmc.envs.make("mujoco", theta0=args.theta0, duration_s=args.duration, **noise)
# The controller believes the paper's parameters; the inner law uses the validated rig gains;
# period and force limit are the rig's.
params = CartPoleParameters()
law = Remark3(ReducedPendulumModel(params), paper_gains("rig"), dt=rig.control_timestep(),
              u_limit=rig.guard.force_limit_n)
supervisor = SwingUpSupervisor(law, params)
reference = Sinusoid(0.1, math.pi, phase_rad=math.pi / 2) if args.track else Constant(0.0)

result = run_closed_loop(rig, supervisor, reference, state_keys=("theta", "theta_dot"),
                         duration_s=args.duration)
s = result.summary
print(f"iae_e1 {s['iae_e1']:.6g}")
print(f"swing-up time {s['swingup_time_s']:.3f} s, max |x| {s['max_abs_x_m']:.3f} m, "
      f"rail margin {s['rail_margin_m']:.3f} m, guard {s['guard']}")
