"""MuJoCo part of ``ftsmc bench``: closed-loop FTSMC on the rig against two references.

Measured in one process: the closed loop (supervisor + Remark 3 law on the MuJoCo rig, 1 kHz,
logging off, the runner's full recording), a bare ``mujoco.mj_step`` loop on our model and
dm_control's own ``suite.load('cartpole', 'swingup')`` ``env.step``
(:func:`benchmark_step_rates`).
"""

from __future__ import annotations

import itertools
import math
import statistics
import time
import warnings
from collections.abc import Callable

import dm_env
import mujoco
import numpy as np

from ftsmc import validation
from ftsmc.envs.mujoco_rig import MujocoCartPendulum
from ftsmc.experiment import runner, scenarios

__all__ = ["LOGGING_MAX_SLOWDOWN", "TARGETS", "benchmark_step_rates", "logging_bench",
           "mujoco_bench"]

def _rate(step: Callable[[], object], seconds: float, batch: int = 1000,
          windows: int = 5) -> float:
    """Calls of ``step`` per second: the best of ``windows`` windows that together last about
    ``seconds`` of wall time (the best window is the least disturbed by other processes)."""
    best = 0.0
    for _ in range(windows):
        n = 0
        start = time.perf_counter()
        deadline = start + seconds / windows
        while True:
            for _ in range(batch):
                step()
            n += batch
            now = time.perf_counter()
            if now >= deadline:
                break
        best = max(best, n / (now - start))
    return best


def benchmark_step_rates(seconds: float = 1.0) -> dict[str, float]:
    """Steps per second, measured in this process, of three loops on the same machine.

    * ``mj_step_per_s``: bare :func:`mujoco.mj_step` on our model (default options);
    * ``env_step_per_s``: :meth:`MujocoCartPendulum.step` with zero action (defaults, every
      imperfection off), and ``env_step_diagnostics_per_s`` with ``diagnostics()`` after each
      step, as the closed-loop runner calls it;
    * ``dm_control_cartpole_step_per_s``: dm_control's ``suite.load('cartpole', 'swingup')``
      ``env.step`` (RK4, 10 ms, Python ``Task`` layers) for comparison.

    Also ``env_step_median_us``: the median cost of one ``env.step`` [us], and the ratios
    ``env_over_mj_step`` and ``env_over_dm_control``. Each rate is the best of five windows that
    last ``seconds`` in all.
    """
    seconds = validation.positive("seconds", seconds)
    results: dict[str, float] = {}

    # Both loops swing the pendulum from the same state, so they do the same physics work.
    theta0 = math.pi - 0.3
    env = MujocoCartPendulum(theta0=theta0)
    model = env.mj_model
    data = mujoco.MjData(model)
    data.qpos[env.rig_physics.addresses.q_theta] = theta0
    results["mj_step_per_s"] = _rate(lambda: mujoco.mj_step(model, data), seconds)

    zero = np.zeros(1)
    env.reset()
    step = env.step

    def env_step():
        if step(zero).step_type is dm_env.StepType.LAST:
            env.reset()

    results["env_step_per_s"] = _rate(env_step, seconds)
    env.reset()
    diagnostics = env.diagnostics

    def env_step_diagnostics():
        env_step()
        diagnostics()

    results["env_step_diagnostics_per_s"] = _rate(env_step_diagnostics, seconds)
    env.reset()
    clock = time.perf_counter_ns
    samples = []
    for _ in range(max(1000, int(20000 * seconds))):
        t0 = clock()
        step(zero)
        samples.append(clock() - t0)
    results["env_step_median_us"] = statistics.median(samples) / 1000.0

    with warnings.catch_warnings():
        # Headless machines: dm_control probes GLFW on import, which warns without X11.
        warnings.filterwarnings("ignore", message=".*DISPLAY environment variable")
        from dm_control import suite

        dmc = suite.load("cartpole", "swingup")
    dmc.reset()
    action = np.zeros(dmc.action_spec().shape)

    def dmc_step():
        if dmc.step(action).last():
            dmc.reset()

    results["dm_control_cartpole_step_per_s"] = _rate(dmc_step, seconds, batch=100)
    results["env_over_mj_step"] = results["env_step_per_s"] / results["mj_step_per_s"]
    results["env_over_dm_control"] = (
        results["env_step_per_s"] / results["dm_control_cartpole_step_per_s"]
    )
    return results


#: Targets of the MuJoCo rig issue.
TARGETS = {"closed_loop_steps_per_s": 50_000.0, "closed_loop_over_dm_control": 4.0}


#: Logging at the full control rate may slow the closed loop by at most this fraction (issue
#: #31; 0.30 before it).
LOGGING_MAX_SLOWDOWN = 0.10


#: Numbers of the logs the logged runs write (each its own file).
_LOG_NUMBERS = itertools.count()


def _closed_loop_rate(duration_s: float, repeats: int, log_dir: str | None = None) -> float:
    """Best steps/s of the swing-up closed loop; with ``log_dir``, logging to MCAP there."""
    built = scenarios.build(scenarios.load_scenario("swingup"), duration_s=duration_s)
    best = 0.0
    for _ in range(repeats):
        sinks = []
        if log_dir is not None:
            from ftsmc.experiment.run_record import run_info
            from ftsmc.io.mcap_log import McapSink

            # a new file each run: replacing a log frees its pages first (4-5 ms for the
            # 6 MB of a 20 s run here), which is the file system's cost, not the log's
            sinks = [McapSink(f"{log_dir}/bench-{next(_LOG_NUMBERS)}.mcap")]
        t0 = time.perf_counter()
        result = runner.run_closed_loop(built.env, built.controller, built.reference,
                                        state_keys=built.state_keys, duration_s=duration_s,
                                        nominal_model=built.nominal_model, sinks=sinks,
                                        run_info=run_info(built, built.config) if sinks else None)
        best = max(best, len(result["t"]) / (time.perf_counter() - t0))
    return best


#: Rounds of the logging figure: a plain and a logged 20 s run each (0.1 s apiece here).
LOGGING_ROUNDS = 11


def logging_bench(quick: bool = False) -> dict:
    """Closed-loop rate with and without MCAP logging at the full control rate, interleaved in
    the same process so machine load affects both alike: the best rate of each over
    :data:`LOGGING_ROUNDS` rounds (``slowdown``, the issue's figure) and the median of the
    rounds' own ratios (``slowdown_median_round``). A round is a plain run and a logged one,
    the logged one first in every other round, so that neither side always runs on the
    other's wake (its file's pages, its parked writer thread). Eleven rounds, not five: on one
    build, 14 fresh processes of five rounds each read 0.053-0.149 here (02:15 UTC, 25
    December 2026), each side's best of five moving with the host's speed."""
    import tempfile

    duration = 5.0 if quick else 20.0
    plain, logged, rounds = 0.0, 0.0, []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(1 if quick else LOGGING_ROUNDS):
            if k % 2:
                rate_logged = _closed_loop_rate(duration, 1, log_dir=tmp)
                rate_plain = _closed_loop_rate(duration, 1)
            else:
                rate_plain = _closed_loop_rate(duration, 1)
                rate_logged = _closed_loop_rate(duration, 1, log_dir=tmp)
            plain, logged = max(plain, rate_plain), max(logged, rate_logged)
            rounds.append(1.0 - rate_logged / rate_plain)
    slowdown = 1.0 - logged / plain
    return {"logging": {"closed_loop_steps_per_s": plain,
                        "closed_loop_logged_steps_per_s": logged, "slowdown": slowdown,
                        "slowdown_median_round": statistics.median(rounds)},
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
