"""Batch part of ``ftsmc bench``: N closed loops on MuJoCo stepped together, with references.

Measured in one process, on the same ``N = 256`` rigs (``paper-track``: plain Remark 3 law,
unlimited rail, the paper's disturbance, cart masses spread over +-10 %):

* ``batch_closed_loop_steps_per_s``: :func:`ftsmc.experiment.batch_runner.run_batch`'s stepping loop
  (batched Remark 3 with the exact elementary functions, guard, disturbance, recording),
  env-steps (control periods summed over the rigs) per second; ``..._end_to_end`` adds the
  batch's construction, reset and scoring; ``batch_lanes``: the lanes it ran in (its rule,
  :func:`ftsmc.experiment.batch_runner.batch_lanes`), and ``lane_loop`` how their periods ran
  (``"C"``: each lane's periods in one C loop, :mod:`ftsmc.experiment.lane_loop`, which steps
  each rig's own model and data with ``mj_step``; else why not);
* ``batch_closed_loop_fast_steps_per_s``: the same with numpy's SIMD ``tanh``/``cosh``/``pow``
  (``exact=False``; equal to an ulp, not bit for bit);
* ``single_env_closed_loop_steps_per_s``: one run of the same scenario through
  :func:`ftsmc.experiment.runner.run_closed_loop` (the scalar path);
* ``bare_batch_physics_steps_per_s``: ``mujoco.batch.Batch.step`` on the same 256 models, given to
  the batch as the closed loop gives them (:func:`ftsmc.envs.batch_mujoco.run_each_on_its_model`),
  with nothing else (the limit the closed loop approaches), over as many periods as the closed
  loop runs, and ``bare_mj_step_per_s`` one ``mujoco.mj_step`` loop;
* ``batch_over_bare_physics``: the best closed loop over the best bare physics (issue #31's
  figure; above 1 where the lanes' own ``mj_step`` loops, one a core, outrun MuJoCo's batch on
  two threads), and ``..._median_round`` the median of each round's closed loop over the bare
  physics timed right after it;
* ``batch_loop_physics_share``: the share of the closed loop's wall time spent in MuJoCo's
  batched step, timed inside the same run: the same comparison as ``batch_over_bare_physics``
  without the minutes between two runs, over which a shared machine's speed drifts;
* ``swingup_batch_steps_per_s``: the swing-up supervisor batched on the finite rail with Coulomb
  friction (whose constraint solver makes the physics itself about 3x dearer);
* ``law_engine``: ``"compiled"`` where the batch's law runs compiled (:mod:`ftsmc.compiled`, the
  same floats), else why it runs numpy's step.

Each rate is the best of a few repetitions: on a shared machine the best is the least disturbed.
The closed loop and the bare physics are measured alternately, five rounds of each (two with
``quick``).
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from ftsmc.envs.batch_mujoco import fastest_nthread, run_each_on_its_model
from ftsmc.experiment import runner, scenarios
from ftsmc.experiment.batch_runner import run_batch

__all__ = ["TARGETS", "batch_bench", "best_rate"]

#: Targets of the batch issues: env-steps per second for N = 256 at 1 kHz with FTSMC, and the
#: closed loop's rate against bare batched physics on the same models (measured alternately):
#: issue #31's 0.8, raised from the first batch issue's 0.5.
TARGETS = {"batch_closed_loop_steps_per_s": 300_000.0, "batch_over_bare_physics": 0.8}
N_RIGS = 256


def _builts(name: str, n: int, duration_s: float) -> list:
    base = scenarios.load_scenario(name)
    out = []
    for i in range(n):
        scale = 0.9 + 0.2 * i / max(n - 1, 1)
        config = scenarios.apply_overrides(base, [f"plant_options.cart_mass_scale={scale!r}"])
        out.append(scenarios.build(config, duration_s=duration_s, seed=i))
    return out


def _batch_rate(name: str, n: int, duration_s: float, repeats: int, exact: bool = True
                ) -> tuple[float, float, float, int, str]:
    """Best (loop, end-to-end) env-steps per second of ``repeats`` batches, the physics'
    share of the best loop's wall time, the lanes that loop ran in and how their periods ran
    (``"C"``: :mod:`ftsmc.experiment.lane_loop`, else why not)."""
    best_loop = best_total = share = 0.0
    lanes, engine = 0, ""
    for _ in range(repeats):
        builts = _builts(name, n, duration_s)
        timing: dict = {}
        run_batch(builts, timing=timing, exact=exact)
        total = timing["setup_s"] + timing["loop_s"] + timing["score_s"]
        rate = timing["env_steps"] / timing["loop_s"]
        if rate > best_loop:
            best_loop, share = rate, timing["physics_s"] / timing["loop_s"]
            lanes, engine = timing["lanes"], timing["lane_loop"]
        best_total = max(best_total, timing["env_steps"] / total)
    return best_loop, best_total, share, lanes, engine


def _single_rate(name: str, duration_s: float, repeats: int) -> float:
    best = 0.0
    for _ in range(repeats):
        built = _builts(name, 1, duration_s)[0]
        t0 = time.perf_counter()
        result = runner.run_closed_loop(built.env, built.controller, built.reference,
                                        state_keys=built.state_keys, duration_s=duration_s,
                                        nominal_model=built.nominal_model)
        best = max(best, len(result["t"]) / (time.perf_counter() - t0))
    return best


def best_rate(step, calls: int, repeats: int, per_call: int = 1) -> float:
    """The best over ``repeats`` timings of ``calls`` calls of ``step`` of ``per_call *
    calls`` over their seconds (env-steps per second where a call steps ``per_call`` rigs)."""
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _k in range(calls):
            step()
        best = max(best, per_call * calls / (time.perf_counter() - t0))
    return best


def _bare_rates(name: str, n: int, steps: int, repeats: int) -> tuple[float, float]:
    from mujoco import batch as mj_batch

    builts = _builts(name, n, 1.0)
    models = [b.env.mj_model for b in builts]
    batch = mj_batch.Batch(models[0], n, nthread=fastest_nthread(n))  # as the closed loop
    run_each_on_its_model(batch, models)  # as the closed loop's batch does
    # The same outputs as the closed loop binds (they are copied after every step).
    batch.bind("qacc")
    batch.bind("actuator_force")
    batch.joint("hinge").qpos = 0.5
    best_batch = best_rate(batch.step, steps, repeats, per_call=n)
    model = models[0]
    data = mujoco.MjData(model)
    data.qpos[model.joint("hinge").qposadr[0]] = 0.5
    best_single = 0.0
    for _ in range(repeats):  # mj_step called directly: a wrapper would be a tenth of its cost
        t0 = time.perf_counter()
        for _k in range(steps * 10):
            mujoco.mj_step(model, data)
        best_single = max(best_single, steps * 10 / (time.perf_counter() - t0))
    return best_batch, best_single


def _law_engine() -> str:
    """How the batch's law runs here: ``"compiled"`` (:mod:`ftsmc.compiled`) or why not."""
    from ftsmc.batch import BatchFTSMC

    law = BatchFTSMC([b.controller for b in _builts("paper-track", 2, 0.1)])
    return "compiled" if law.kernel is not None else law.kernel_status


def batch_bench(quick: bool = False) -> dict:
    """Rates [env-steps/s] and ratios; ``batch_targets`` holds the issue's target and verdict."""
    duration = 1.0 if quick else 3.0
    repeats = 2 if quick else 3
    # five alternating rounds of the closed loop and the bare physics: on a shared machine
    # three left the best of either side to the one undisturbed round it happened to get
    rounds_n = 2 if quick else 5
    # The closed loop and the bare physics alternate, so that the ratio of their best rates
    # compares runs made under the same load of a shared machine.
    loop = total = share = bare_batch = bare_single = 0.0
    lanes, engine = 0, ""
    # The bare physics is timed over as many periods as the closed loop runs, so that both
    # windows are as long and as likely to meet a disturbed stretch of a shared machine.
    periods = round(duration / _builts("paper-track", 1, duration)[0].env.control_timestep())
    rounds = []
    for _ in range(rounds_n):
        rates = _batch_rate("paper-track", N_RIGS, duration, 1)
        if rates[0] > loop:
            loop, share, lanes, engine = rates[0], rates[2], rates[3], rates[4]
        total = max(total, rates[1])
        bare = _bare_rates("paper-track", N_RIGS, periods, 1)
        bare_batch, bare_single = max(bare_batch, bare[0]), max(bare_single, bare[1])
        rounds.append(rates[0] / bare[0])
    fast = _batch_rate("paper-track", N_RIGS, duration, 1 if quick else 2, exact=False)[0]
    single = _single_rate("paper-track", 2.0 if quick else 5.0, repeats)
    swing = _batch_rate("swingup", N_RIGS, 0.5 if quick else 2.0, 1)[0]
    block = {
        "rigs": N_RIGS,
        "batch_lanes": lanes,
        "law_engine": _law_engine(),
        "lane_loop": engine,
        "batch_closed_loop_steps_per_s": loop,
        "batch_closed_loop_end_to_end_steps_per_s": total,
        "batch_closed_loop_fast_steps_per_s": fast,
        "single_env_closed_loop_steps_per_s": single,
        "bare_batch_physics_steps_per_s": bare_batch,
        "bare_mj_step_per_s": bare_single,
        "batch_over_single_env": loop / single,
        "batch_over_bare_physics": loop / bare_batch,
        "batch_over_bare_physics_median_round": float(np.median(rounds)),
        "batch_loop_physics_share": share,
        "swingup_batch_steps_per_s": swing,
    }
    return {"batch": block, "batch_targets": {
        k: {"target": v, "measured": block[k], "met": bool(block[k] >= v)}
        for k, v in TARGETS.items()}}


if __name__ == "__main__":  # pragma: no cover - manual benchmark
    for key, value in batch_bench(quick=True)["batch"].items():
        print(f"{key:44s} {value:>16}" if isinstance(value, str) else
              f"{key:44s} {value:16,.1f}")
