"""``ftsmc bench``: controller step time and closed-loop throughput, as ratios.

Speed is measured here, never asserted in tests. Every figure comes with a reference measured in
the same process (a bare plant loop, dm_control's own cart-pole, a bare ``mujoco.mj_step`` loop)
so ratios stay meaningful across machines.
"""

from __future__ import annotations

import math
import time

import numpy as np

import envs
from ftsmc.experiment.runner import run_closed_loop
from ftsmc.factory import make_controller
from ftsmc.gains import paper_gains
from ftsmc.references import Sinusoid

__all__ = ["format_bench", "run_bench"]

#: Targets of the issues, for the printed verdicts.
TARGETS = {
    "remark3_step_median_us": 10.0,
    "paper_run_20s_wall_s": 0.5,
}


def _controller_step_times(name: str, n: int) -> dict[str, float]:
    """Median and p99 [us] of single ``compute`` calls on states from a real pendulum run."""
    env = envs.make("pendulum", duration_s=n * 1e-3)
    law = make_controller(name, env.model, 1e-3, gains=paper_gains("pendulum"))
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
    env = envs.make("pendulum", duration_s=20.0)
    law = make_controller("remark3", env.model, 1e-3, gains=paper_gains("pendulum"))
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


def run_bench(quick: bool = False) -> dict:
    """Run every benchmark and return the figures (also printed by :func:`format_bench`)."""
    n = 5000 if quick else 20000
    repeats = 1 if quick else 3
    results: dict = {"controller_step": {}}
    for name in ("remark3", "thm4", "thm3", "thm2", "smc", "ntsm", "lqr"):
        results["controller_step"][name] = _controller_step_times(name, n)
    results["analytic"] = _analytic_throughput(repeats)
    results.update(_optional_benches(quick))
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


def _optional_benches(quick: bool) -> dict:
    """Benchmarks of the other backends and layers: MuJoCo rig, MCAP logging, batch engine,
    hardware wire codec."""
    from envs.hardware.protocol import benchmark_codec
    from ftsmc.bench.batch import batch_bench
    from ftsmc.bench.logging import log_cost_bench
    from ftsmc.bench.mujoco_loop import logging_bench, mujoco_bench

    out: dict = {}
    out.update(mujoco_bench(quick))
    out.update(logging_bench(quick))
    out.update(log_cost_bench(quick))
    out.update(batch_bench(quick))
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
