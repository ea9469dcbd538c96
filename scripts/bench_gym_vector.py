"""Env-steps/s of the native Gymnasium vector env against SyncVectorEnv, in one process.

    python scripts/bench_gym_vector.py                          # N = 64, 256 at 50 Hz
    python scripts/bench_gym_vector.py --hz 50 1000 --json out.json

Prints the load average before and after, and one line per (N, control rate) with both
throughputs, their ratio, the share of the native env's time inside MuJoCo's batched step and
the ratio it would reach with no Python overhead at all ("bound")
(:func:`ftsmc.bench.gym_vector.gym_vector_throughput`); docs/gym.md quotes its output.
"""

import argparse
import json
import os

from ftsmc.bench.gym_vector import gym_vector_throughput

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--n", type=int, nargs="+", default=[64, 256], help="numbers of envs")
parser.add_argument("--hz", type=float, nargs="+", default=[50.0], help="control rates [Hz]")
parser.add_argument("--rounds", type=int, default=3, help="alternating runs of each")
parser.add_argument("--seconds", type=float, default=1.0, help="length of one run [s]")
parser.add_argument("--nthread", type=int, default=None,
                    help="MuJoCo batch threads (0: per CPU; default: the fastest for N)")
parser.add_argument("--json", help="also write the rows to this file")
args = parser.parse_args()

load_before = os.getloadavg()
rows = gym_vector_throughput(args.n, args.hz, args.rounds, args.seconds, args.nthread)
load_after = os.getloadavg()
print(f"{os.cpu_count()} CPUs, nthread={args.nthread}; median of {args.rounds} alternating runs "
      f"of {args.seconds:g} s; load average {load_before[0]:.1f} before, "
      f"{load_after[0]:.1f} after")
print(f"{'N':>5} {'rate':>8} {'native steps/s':>15} {'sync steps/s':>13} {'ratio':>7} "
      f"{'MuJoCo share':>13} {'bound':>7}")
for r in rows:
    print(f"{r['n_envs']:>5} {r['control_hz']:>6.0f}Hz {r['native_steps_per_s']:>15,.0f} "
          f"{r['sync_steps_per_s']:>13,.0f} {r['ratio']:>6.1f}x {r['physics_share']:>12.0%} "
          f"{r['physics_bound_ratio']:>6.1f}x")
if args.json:
    with open(args.json, "w") as f:
        json.dump(rows, f, indent=2)
