"""Example 2 of the paper with the library API: the reduced pendulum (42) tracking 0.5 sin t.

Covers the built-in scenarios ``pendulum``, ``pendulum-triangle`` and ``pendulum-square``, and
shows how to give the controller a nominal model that differs from the plant::

    python scripts/pendulum.py --disturbance square --pole-mass-error 0.2
"""

import argparse

import ftsmc.envs
from ftsmc.experiment.runner import run_closed_loop
from ftsmc.gains import paper_gains
from ftsmc.laws import Remark3
from ftsmc.models import CartPoleParameters, ReducedPendulumModel
from ftsmc.references import Sinusoid

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--disturbance", default="paper-pendulum",
                    choices=["paper-pendulum", "triangle", "square"])
parser.add_argument("--duration", type=float, default=20.0, help="horizon [s]")
parser.add_argument("--pole-mass-error", type=float, default=0.0,
                    help="relative error of the controller's pole mass (0.2 = 20 %% heavier)")
args = parser.parse_args()

plant = ftsmc.envs.make("pendulum", theta0=0.5, theta_dot0=-1.0, disturbance=args.disturbance,
                  duration_s=args.duration)
nominal = ReducedPendulumModel(CartPoleParameters(pole_mass_kg=0.1 * (1 + args.pole_mass_error)))
# Gains are frozen and validated; replace() returns a validated copy.
gains = paper_gains("pendulum").replace(tanh_steepness=50.0)
controller = Remark3(nominal, gains, dt=plant.control_timestep(), sdot_source="model")

result = run_closed_loop(plant, controller, Sinusoid(0.5, 1.0),
                         state_keys=("theta", "theta_dot"), duration_s=args.duration)
for key in ("iae_e1", "iae_e2", "itae_e1", "itae_e2", "isv", "max_abs_u", "reaching_time"):
    print(f"{key:<14} {result.summary[key]:.6g}")
print(f"chi_hat {controller.chi_hat:.4g}, phi_hat {controller.phi_hat:.4g} (paper note 11)")
