"""MuJoCo part of ``ftsmc bench``: closed-loop FTSMC on the rig against two references.

Measured in one process: the closed loop (supervisor + Remark 3 law on the MuJoCo rig, 1 kHz,
logging off, the runner's full recording), a bare ``mujoco.mj_step`` loop on our model and
dm_control's own ``suite.load('cartpole', 'swingup')`` ``env.step``.
"""

from __future__ import annotations

import time

from envs.mujoco_rig import benchmark_step_rates
from ftsmc.experiment import runner, scenarios

__all__ = ["LOGGING_MAX_SLOWDOWN", "TARGETS", "logging_bench", "mujoco_bench"]

#: Targets of the MuJoCo rig issue.
TARGETS = {"closed_loop_steps_per_s": 50_000.0, "closed_loop_over_dm_control": 4.0}


#: Logging at the full control rate may slow the closed loop by at most this fraction.
LOGGING_MAX_SLOWDOWN = 0.30


def _closed_loop_rate(duration_s: float, repeats: int, log_dir: str | None = None) -> float:
    """Best steps/s of the swing-up closed loop; with ``log_dir``, logging to MCAP there."""
    built = scenarios.build(scenarios.load_scenario("swingup"), duration_s=duration_s)
    best = 0.0
    for i in range(repeats):
        sinks = []
        if log_dir is not None:
            from ftsmc.cli.logs import run_info
            from ftsmc.io.mcap_log import McapSink

            sinks = [McapSink(f"{log_dir}/bench-{i}.mcap")]
        t0 = time.perf_counter()
        result = runner.run_closed_loop(built.env, built.controller, built.reference,
                                        state_keys=built.state_keys, duration_s=duration_s,
                                        nominal_model=built.nominal_model, sinks=sinks,
                                        run_info=run_info(built, built.config) if sinks else None)
        best = max(best, len(result["t"]) / (time.perf_counter() - t0))
    return best


def logging_bench(quick: bool = False) -> dict:
    """Closed-loop rate with and without MCAP logging at the full control rate, interleaved in
    the same process so machine load affects both alike."""
    import tempfile

    duration = 5.0 if quick else 20.0
    plain, logged = 0.0, 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(1 if quick else 3):
            plain = max(plain, _closed_loop_rate(duration, 1))
            logged = max(logged, _closed_loop_rate(duration, 1, log_dir=tmp))
    slowdown = 1.0 - logged / plain
    return {"logging": {"closed_loop_steps_per_s": plain,
                        "closed_loop_logged_steps_per_s": logged, "slowdown": slowdown},
            "logging_targets": {"slowdown": {"target": LOGGING_MAX_SLOWDOWN,
                                             "measured": slowdown,
                                             "met": bool(slowdown <= LOGGING_MAX_SLOWDOWN)}}}


def mujoco_bench(quick: bool = False) -> dict:
    """Rates [steps/s] and ratios; ``targets`` holds the issue's targets and verdicts."""
    refs = benchmark_step_rates(seconds=0.3 if quick else 1.0)
    rate = _closed_loop_rate(5.0 if quick else 20.0, 1 if quick else 3)
    block = {
        "closed_loop_steps_per_s": rate,
        "env_step_per_s": refs["env_step_per_s"],
        "mj_step_per_s": refs["mj_step_per_s"],
        "dm_control_cartpole_step_per_s": refs["dm_control_cartpole_step_per_s"],
        "closed_loop_over_mj_step": rate / refs["mj_step_per_s"],
        "closed_loop_over_dm_control": rate / refs["dm_control_cartpole_step_per_s"],
    }
    return {"mujoco": block, "mujoco_targets": {
        k: {"target": v, "measured": block[k], "met": bool(block[k] >= v)}
        for k, v in TARGETS.items()}}
