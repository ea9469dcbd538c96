"""Scenario ``duffing``: a plant the paper never uses, driven by the same law unchanged.

Any plant of form (1) only needs a nominal model with ``f_b(x1, x2, t) -> (f, b)``::

    python scripts/duffing.py --duration 15
"""

import argparse

import ftsmc.envs
from ftsmc.experiment.runner import run_closed_loop
from ftsmc.gains import FTSMCGains
from ftsmc.laws import Remark3
from ftsmc.models import DuffingModel
from ftsmc.references import Sinusoid

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--duration", type=float, default=20.0, help="horizon [s]")
args = parser.parse_args()

plant = ftsmc.envs.make("duffing", x0=(1.0, 0.0), disturbance="square", duration_s=args.duration)
controller = Remark3(DuffingModel(), FTSMCGains(), dt=plant.control_timestep())
result = run_closed_loop(plant, controller, Sinusoid(1.0, 2.0), state_keys=("x1", "x2"),
                         duration_s=args.duration)
print(f"iae_e1 {result.summary['iae_e1']:.6g}, final |e1| {abs(result['e1'][-1]):.3g}")
