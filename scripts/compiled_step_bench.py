"""The compiled law steps (ftsmc/compiled) against numpy's, in one process, and what a fresh
process pays for them.

    .venv/bin/python scripts/compiled_step_bench.py [--rounds 5]

Prints a markdown table:

* the Remark 3 batch law at N = 256 (the ``paper-track`` laws of ``ftsmc bench``'s batch
  block) and the swing-up supervisor at N = 200 (the first batch of
  ``examples/sweeps/robustness_wide.toml``), us per period, each engine on the same inputs,
  alternately, best of ``--rounds`` rounds (inputs: a random state, half the supervisors near
  upright, so that both modes run);
* the first build of each step with an empty kernel cache (tracing, writing the C source,
  compiling it) and a build from the cache, each in a fresh Python process, seconds.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

_BUILD = """
import time
from ftsmc.bench.batch import _builts
from ftsmc.bench.sweep_box import _builts as box_builts
from ftsmc.batch import BatchFTSMC
from ftsmc.batch_swingup import BatchSwingUp
laws = [b.controller for b in _builts("paper-track", 256, 1.0)]
sups = [b.controller for b in box_builts(1.0)]
t0 = time.perf_counter()
law = BatchFTSMC(laws); assert law.kernel is not None, law.kernel_status
t1 = time.perf_counter()
sup = BatchSwingUp(sups); assert sup.kernel is not None, sup.kernel_status
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def _fresh_builds(cache: str) -> tuple[float, float]:
    env = dict(os.environ, FTSMC_KERNEL_CACHE=cache, FTSMC_KERNEL="1")
    out = subprocess.run([sys.executable, "-c", _BUILD], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    return float(out[0]), float(out[1])


def _steps(rounds: int) -> dict:
    from ftsmc.batch import BatchFTSMC
    from ftsmc.batch_swingup import BatchSwingUp
    from ftsmc.bench.batch import _builts
    from ftsmc.bench.sweep_box import _builts as box_builts

    laws = [b.controller for b in _builts("paper-track", 256, 1.0)]
    sups = [b.controller for b in box_builts(1.0)]
    engines = {}
    for flag, name in (("1", "compiled"), ("0", "numpy")):
        os.environ["FTSMC_KERNEL"] = flag
        law, sup = BatchFTSMC(laws), BatchSwingUp(sups)
        law.kernel  # noqa: B018 - built at first use: here, outside the timing
        engines[name] = (law, sup)
    os.environ["FTSMC_KERNEL"] = "1"
    rng = np.random.default_rng(1)
    x1, x2 = rng.normal(0.0, 0.1, 256), rng.normal(0.0, 0.1, 256)
    n = len(sups)
    th, thd = rng.uniform(-np.pi, 2 * np.pi, n), rng.normal(0.0, 3.0, n)
    x, xd = rng.normal(0.0, 0.1, n), rng.normal(0.0, 0.3, n)
    th[: n // 2], thd[: n // 2] = rng.normal(0.0, 0.05, n // 2), rng.normal(0.0, 0.1, n // 2)
    best = {name: [np.inf, np.inf] for name in engines}
    periods = 300
    for _ in range(rounds):
        for name, (law, sup) in engines.items():
            t0 = time.perf_counter()
            for k in range(periods):
                law.compute(k * 1e-3, x1, x2, 0.0, 0.0, 0.0)
            t1 = time.perf_counter()
            for k in range(periods):
                sup.compute_cart_pole(k * 1e-3, th, thd, x, xd, 0.0, 0.0, 0.0)
            t2 = time.perf_counter()
            best[name][0] = min(best[name][0], (t1 - t0) / periods * 1e6)
            best[name][1] = min(best[name][1], (t2 - t1) / periods * 1e6)
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    best = _steps(args.rounds)
    with tempfile.TemporaryDirectory() as cache:
        cold = _fresh_builds(cache)
        warm = _fresh_builds(cache)
    print("| step | numpy, us per period | compiled, us per period | numpy / compiled |")
    print("|---|---:|---:|---:|")
    for i, what in enumerate(("Remark 3 law, N = 256", "swing-up supervisor and law, N = 200")):
        a, b = best["numpy"][i], best["compiled"][i]
        print(f"| {what} | {a:.1f} | {b:.1f} | {a / b:.2f} |")
    print()
    print("| build in a fresh process | law (N = 256) | supervisor (N = 200) |")
    print("|---|---:|---:|")
    print(f"| empty cache (trace, C source, compile) | {cold[0]:.3f} s | {cold[1]:.3f} s |")
    print(f"| from the cache | {warm[0]:.3f} s | {warm[1]:.3f} s |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
