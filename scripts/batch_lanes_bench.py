"""A batch in lanes against one batch on the same threads: where lanes pay.

    .venv/bin/python scripts/batch_lanes_bench.py [--sizes 16 32 64 128 256 1024] [--repeats 2]

For the tracked law (``paper-track``) and the swing-up (``swingup``) at each size N,
:func:`ftsmc.experiment.batch_runner.run_batch` on every CPU as one batch (``lanes=1``, MuJoCo
on all threads) and as one lane per CPU (each lane a batch on one thread), alternately, best
of ``--repeats`` each. Prints a markdown table of the stepping loop's env-steps per second and
their ratio: the measurement behind :data:`~ftsmc.experiment.batch_runner.LANE_MIN_RUNS`.
"""

from __future__ import annotations

import argparse
import os
import sys

from ftsmc.bench.batch import _builts
from ftsmc.experiment.batch_runner import run_batch

#: Seconds simulated per run at each size: the loop of a batch is timed over this many periods.
DURATION_S = {"paper-track": 2.0, "swingup": 1.0}


def _rate(name: str, n: int, duration_s: float, lanes: int, threads: int) -> float:
    timing: dict = {}
    run_batch(_builts(name, n, duration_s), nthread=threads, lanes=lanes, timing=timing)
    assert timing["lanes"] == lanes
    return timing["env_steps"] / timing["loop_s"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[16, 32, 64, 128, 256, 1024])
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    threads = len(os.sched_getaffinity(0))
    if threads < 2:
        print("one CPU: lanes never run", file=sys.stderr)
        return 2
    print(f"{threads} CPUs; loop env-steps/s, best of {args.repeats}, alternately")
    print()
    print("| scenario | N | one batch | one lane per CPU | lanes / one |")
    print("|---|---:|---:|---:|---:|")
    for name, duration in DURATION_S.items():
        for n in args.sizes:
            lanes = min(threads, n)
            one = many = 0.0
            # a 1024-run batch over a quarter of the periods: the same minutes per size
            d = duration if n <= 256 else duration * 256 / n
            for _ in range(args.repeats):
                one = max(one, _rate(name, n, d, 1, threads))
                many = max(many, _rate(name, n, d, lanes, threads))
            print(f"| {name} | {n} | {one:,.0f} | {many:,.0f} | {many / one:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
