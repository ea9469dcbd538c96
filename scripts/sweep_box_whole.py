"""The whole wide box as a sweep, against bare batched physics on its own 400 models, with the
batch's controller compiled and with numpy's step.

    .venv/bin/python scripts/sweep_box_whole.py [--rounds 1] [--out DIR]

Each round runs ``ftsmc sweep examples/sweeps/robustness_wide.toml --no-plots`` in a fresh
process twice, with ``FTSMC_KERNEL=1`` and ``FTSMC_KERNEL=0`` (the executor as the sweep
chooses it), and checks that the two ``results.csv`` are the same byte for byte. After each
round's compiled sweep, ``mujoco.batch.Batch.step`` alone on the box's 400 compiled models,
batched as one batch, best of three at each thread count from one to the CPUs, the fastest
taken: each round's sweeps are compared with the bare physics of the same minutes. Prints a
markdown table: wall time, env-steps per second (the periods the runs ran, the ``steps`` column
of ``results.csv`` summed, over wall time) and that rate over the round's bare physics'.
"""

from __future__ import annotations

import argparse
import csv
import filecmp
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "sweeps" / "robustness_wide.toml"


def _sweep(out: Path, kernel: str) -> tuple[float, str]:
    """Wall time [s] of one sweep in a fresh process, and the executor line it printed."""
    env = dict(os.environ, FTSMC_KERNEL=kernel)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "ftsmc.cli", "sweep", str(SPEC), "--no-plots",
                           "--no-progress", "--out", str(out)], env=env, capture_output=True,
                          text=True, check=True)
    wall = time.perf_counter() - t0
    executor = next((line.strip() for line in done.stdout.splitlines()
                     if line.startswith("executor:")), "?")
    return wall, executor


def _env_steps(results: Path) -> int:
    """The control periods the sweep's runs ran (their ``steps``, summed)."""
    with results.open(newline="") as f:
        return sum(int(row["steps"]) for row in csv.DictReader(f))


def _bare_rate(repeats: int = 3, steps: int = 500) -> tuple[float, int]:
    """Env-steps/s of ``Batch.step`` alone on the box's 400 models, and its thread count."""
    from ftsmc.bench.sweep_box import _bare_rate as bare_rate
    from ftsmc.bench.sweep_box import _builts

    builts = _builts(1.0, whole_box=True)
    # every thread count up to the CPUs, not fastest_nthread's guess: right after the sweeps
    # the load average still counts their work
    rates = {nthread: bare_rate(builts, steps, nthread=nthread, repeats=repeats)
             for nthread in range(1, min(len(os.sched_getaffinity(0)), len(builts)) + 1)}
    best = max(rates, key=rates.get)
    return rates[best], best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None,
                        help="keep the sweeps' outputs here, in round<k>-<engine> folders that "
                             "must not exist yet (default: a temporary directory)")
    args = parser.parse_args()
    from ftsmc.experiment.sweep import load_spec

    load_spec(SPEC)  # a spec that does not load fails here, before any sweep
    rows = []
    if args.out is not None:
        taken = [p for r in range(args.rounds) for name in ("compiled", "numpy")
                 if (p := args.out / f"round{r}-{name}").exists()]
        if taken:  # a sweep resumes into its output: its wall time would not be the sweep's
            print(f"--out: a directory without round outputs, got {args.out} with "
                  f"{', '.join(p.name for p in taken)}", file=sys.stderr)
            return 2
    with tempfile.TemporaryDirectory() as tmp:
        base = args.out or Path(tmp)
        for r in range(args.rounds):
            outs = {}
            for kernel, name in (("1", "compiled"), ("0", "numpy")):
                outs[name] = base / f"round{r}-{name}"
                wall, executor = _sweep(outs[name], kernel)
                if name == "compiled":
                    bare, nthread = _bare_rate()
                    print(f"round {r + 1}: bare batched physics, 400 models, {nthread} "
                          f"thread(s): {bare:,.0f} env-steps/s")
                rows.append((name, r, wall, executor, _env_steps(outs[name] / "results.csv"),
                             bare))
            same = filecmp.cmp(outs["compiled"] / "results.csv", outs["numpy"] / "results.csv",
                               shallow=False)
            if not same:
                print(f"round {r}: results.csv differ between the engines", file=sys.stderr)
                return 1
    print()
    print("| controller | round | wall | env-steps/s | over bare physics | executor |")
    print("|---|---:|---:|---:|---:|---|")
    for name, r, wall, executor, env_steps, bare in rows:
        rate = env_steps / wall
        executor = re.sub(r"^executor:\s*", "", executor)
        print(f"| {name} | {r + 1} | {wall:.1f} s | {rate:,.0f} | {rate / bare:.2f} | "
              f"{executor} |")
    print()
    print("results.csv: the same byte for byte with both engines in every round")
    return 0


if __name__ == "__main__":
    sys.exit(main())
