"""``ftsmc bench``: controller step time and closed-loop throughput, as ratios.

Speed is measured here, never asserted in tests. Every figure comes with a reference measured in
the same process (a bare plant loop, dm_control's own cart-pole, a bare ``mujoco.mj_step`` loop)
so ratios stay meaningful across machines.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable

import numpy as np

import ftsmc.envs
from ftsmc.experiment.runner import run_closed_loop
from ftsmc.factory import make_controller
from ftsmc.gains import paper_gains
from ftsmc.references import Sinusoid

__all__ = ["format_bench", "run_bench", "stderr_progress"]

#: Targets of the issues, for the printed verdicts (the paper run's: issue #31's 0.4 s on a quiet
#: machine, down from the first release's 0.5 s).
TARGETS = {
    "remark3_step_median_us": 10.0,
    "paper_run_20s_wall_s": 0.4,
}


def _controller_step_times(name: str, n: int) -> dict[str, float]:
    """Median and p99 [us] of single ``compute`` calls on states from a real pendulum run."""
    env = ftsmc.envs.make("pendulum", duration_s=n * 1e-3)
    law = make_controller(name, env.model, env, gains=paper_gains("pendulum"))
    ref = Sinusoid(0.5, 1.0)
    states = run_closed_loop(env, law, ref, state_keys=("theta", "theta_dot"),
                             duration_s=n * 1e-3).data[:, 1:3]
    law.reset()
    clock = time.perf_counter_ns
    samples = np.empty(len(states))
    compute = law.compute
    for k, (x1, x2) in enumerate(states.tolist()):
        t = k * 1e-3
        r, rd, rdd = ref.sample(t)
        t0 = clock()
        compute(t, x1, x2, r, rd, rdd)
        samples[k] = clock() - t0
    empty = np.empty(200)
    for k in range(200):  # cost of the timer itself, subtracted
        t0 = clock()
        empty[k] = clock() - t0
    overhead = float(np.median(empty))
    us = (samples - overhead) / 1e3
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99))}


def _analytic_throughput(repeats: int) -> dict[str, float]:
    """The paper's 20 s pendulum run at 1 kHz: closed loop vs the bare plant loop."""
    env = ftsmc.envs.make("pendulum", duration_s=20.0)
    law = make_controller("remark3", env.model, env, gains=paper_gains("pendulum"))
    ref = Sinusoid(0.5, 1.0)
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run_closed_loop(env, law, ref, state_keys=("theta", "theta_dot"), duration_s=20.0)
        walls.append(time.perf_counter() - t0)
    plant = []
    for _ in range(repeats):
        env.reset()
        t0 = time.perf_counter()
        step = env.step
        for _k in range(20000):
            step(0.0)
        plant.append(time.perf_counter() - t0)
    wall = min(walls)
    return {
        "paper_run_20s_wall_s": wall,
        "closed_loop_steps_per_s": 20000 / wall,
        "plant_only_steps_per_s": 20000 / min(plant),
        "closed_loop_over_plant_only": min(plant) / wall,
    }


def stderr_progress(message: str) -> None:
    """Print one progress line to stderr (stdout stays the results, e.g. ``--json``)."""
    print(f"ftsmc bench: {message}", file=sys.stderr, flush=True)


class _Progress:
    """Announces each part as it starts, with the seconds spent so far."""

    def __init__(self, report: Callable[[str], None] | None, parts: int):
        self.report, self.parts, self.done = report, parts, 0
        self.start = time.perf_counter()

    def __call__(self, what: str) -> None:
        self.done += 1
        if self.report is not None:
            self.report(f"[{self.done}/{self.parts}] {what} "
                        f"({time.perf_counter() - self.start:.1f} s elapsed)")


_LAWS = ("remark3", "thm4", "thm3", "thm2", "smc", "ntsm", "lqr")


def run_bench(quick: bool = False,
              progress: Callable[[str], None] | None = stderr_progress) -> dict:
    """Run every benchmark and return the figures (also printed by :func:`format_bench`).

    ``progress`` receives one line as each part starts (default: to stderr; ``None``: quiet).
    """
    n = 5000 if quick else 20000
    repeats = 1 if quick else 3
    step = _Progress(progress, 2 + len(_OPTIONAL))
    results: dict = {"controller_step": {}}
    step(f"controller step time of {len(_LAWS)} laws")
    for name in _LAWS:
        results["controller_step"][name] = _controller_step_times(name, n)
    step("analytic pendulum closed loop")
    results["analytic"] = _analytic_throughput(repeats)
    results.update(_optional_benches(quick, step))
    if progress is not None:
        progress(f"done in {time.perf_counter() - step.start:.1f} s")
    results["targets"] = {
        "remark3_step_median_us": {
            "target": TARGETS["remark3_step_median_us"],
            "measured": results["controller_step"]["remark3"]["median_us"]},
        "paper_run_20s_wall_s": {
            "target": TARGETS["paper_run_20s_wall_s"],
            "measured": results["analytic"]["paper_run_20s_wall_s"]},
    }
    for entry in results["targets"].values():
        entry["met"] = bool(entry["measured"] <= entry["target"])
    return results


_OPTIONAL = ("MuJoCo rig closed loop and step rates",
             "MuJoCo rig closed loop, per-component split", "MCAP logging at the control rate",
             "MCAP row and chunk-CRC cost", "batch engine (N = 256)",
             "a batch of the wide robustness box", "hardware wire codec")


def _optional_benches(quick: bool, step: Callable[[str], None]) -> dict:
    """Benchmarks of the other backends and layers: MuJoCo rig, MCAP logging, batch engine,
    hardware wire codec."""
    from ftsmc.bench.batch import batch_bench
    from ftsmc.bench.hardware import benchmark_codec
    from ftsmc.bench.logging import log_cost_bench
    from ftsmc.bench.mujoco_loop import logging_bench, mujoco_bench
    from ftsmc.bench.step_split import step_split_bench
    from ftsmc.bench.sweep_box import sweep_box_bench

    out: dict = {}
    for what, bench in zip(_OPTIONAL[:6], (mujoco_bench, step_split_bench, logging_bench,
                                           log_cost_bench, batch_bench, sweep_box_bench),
                           strict=True):
        step(what)
        out.update(bench(quick))
    step(_OPTIONAL[6])
    codec = benchmark_codec(n_pairs=5000 if quick else 50000)
    out["hardware_codec"] = {k: v for k, v in codec.items() if isinstance(v, float)}
    return out


def _num(v) -> str:
    if isinstance(v, float):
        return f"{v:,.0f}" if abs(v) >= 1000 else f"{v:.4g}"
    return str(v)


def format_bench(results: dict) -> str:
    """Human-readable table of :func:`run_bench`'s results."""
    lines = ["controller step (scalar path, one call)", f"  {'law':<10} {'median':>9} {'p99':>9}"]
    for name, r in results["controller_step"].items():
        lines.append(f"  {name:<10} {r['median_us']:>7.2f}us {r['p99_us']:>7.2f}us")
    a = results["analytic"]
    lines += [
        "closed loop, analytic pendulum (Eq. 42), 1 kHz, logging off",
        f"  paper run (20 s): {a['paper_run_20s_wall_s']:.3f} s wall, "
        f"{a['closed_loop_steps_per_s']:,.0f} steps/s",
        f"  bare plant loop:  {a['plant_only_steps_per_s']:,.0f} steps/s "
        f"(closed loop runs at {a['closed_loop_over_plant_only']:.2f}x of it)",
    ]
    for key, block in results.items():
        if key in ("controller_step", "analytic", "targets") or key.endswith("_targets"):
            continue
        lines.append(f"{key}")
        for k, v in block.items():
            if isinstance(v, dict):  # a block within the block (step_split's python_loop)
                lines.append(f"  {k}")
                lines += [f"    {k2:<38} {_num(v2)}" for k2, v2 in v.items()]
            else:
                lines.append(f"  {k:<40} {_num(v)}")
    lines.append("targets")
    targets = dict(results["targets"])
    for key, block in results.items():
        if key.endswith("_targets"):
            targets.update({f"{key[:-8]}.{k}": v for k, v in block.items()})
    for name, t in targets.items():
        verdict = "met" if t["met"] else "MISSED"
        m = t["measured"]
        lines.append(f"  {name:<44} target {_num(float(t['target']))}, measured "
                     f"{_num(m)} -> {verdict}" if math.isfinite(m) else f"  {name}: n/a")
    return "\n".join(lines)
