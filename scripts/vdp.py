"""Example 1 of the paper with the library API: Van der Pol circuit (39) tracking 2 sin 5t.

Covers the built-in scenarios ``vdp``, ``vdp-triangle`` and ``vdp-square``::

    python scripts/vdp.py --disturbance triangle --duration 20
"""

import argparse

import ftsmc.envs
from ftsmc.experiment.runner import run_closed_loop
from ftsmc.gains import paper_gains
from ftsmc.laws import Remark3
from ftsmc.references import Sinusoid

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--disturbance", default="paper-vdp",
                    choices=["paper-vdp", "triangle", "square"])
parser.add_argument("--duration", type=float, default=20.0, help="horizon [s]")
args = parser.parse_args()

# The plant: Eq. (39) integrated by RK4 at 1 kHz, command held over each 1 ms period.
plant = ftsmc.envs.make("vdp", x0=(1.5, 4.0), disturbance=args.disturbance,
                        duration_s=args.duration)
# The controller only sees the nominal model (f, b) and the printed gains of Section IV-A.
controller = Remark3(plant.model, paper_gains("vdp"), dt=plant.control_timestep())
reference = Sinusoid(amplitude=2.0, omega_rad_s=5.0)  # x1d = 2 sin 5t, x2d = 10 cos 5t

result = run_closed_loop(plant, controller, reference, state_keys=("x1", "x2"),
                         duration_s=args.duration)
for key in ("iae_e1", "iae_e2", "itae_e1", "itae_e2", "isv", "max_abs_u"):
    print(f"{key:<10} {result.summary[key]:.6g}")
print(f"final |e1| {abs(result['e1'][-1]):.3g}")
