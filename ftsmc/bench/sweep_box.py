"""Sweep part of ``ftsmc bench``: one batch of the wide robustness box against bare physics.

The first ``batch_size`` draws of ``examples/sweeps/robustness_wide.toml`` (the swing-up with
drawn masses, friction, lag, encoders, delay and disturbances), built and run as a sweep's task
runs them (:func:`ftsmc.experiment.batch_runner.run_batch`, on the thread count of
:func:`ftsmc.envs.batch_mujoco.fastest_nthread`, in the lanes of its rule: ``box_lanes``),
against ``mujoco.batch.Batch.step`` alone on the same compiled models over as many periods,
alternately, best of five rounds (one with ``quick``).
``box_over_bare_physics`` is issue #31's sweep figure for one task: env-steps per second of the
closed loop over those of the bare physics (a whole sweep adds its tasks' set-up and scoring,
docs/sweeps.md); ``..._median_round`` the median of each round's pair;
``lane_loop`` how the lanes' periods ran (``"C"``: :mod:`ftsmc.experiment.lane_loop`, else
why not); ``supervisor_engine`` is ``"compiled"`` where the batch's supervisor runs compiled
(:mod:`ftsmc.compiled`, the same floats), else why it runs numpy's step.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ftsmc.batch_swingup import BatchSwingUp
from ftsmc.bench.batch import best_rate
from ftsmc.envs.batch_mujoco import fastest_nthread, run_each_on_its_model
from ftsmc.experiment import scenarios
from ftsmc.experiment.batch_runner import run_batch

__all__ = ["BOX_TARGET", "sweep_box_bench"]

#: Issue #31: a sweep at this fraction of bare batched physics, at least.
BOX_TARGET = 0.6

#: The installed examples (``ftsmc/examples``; in a checkout a link to ``examples/``).
_SPEC = Path(__file__).resolve().parents[1] / "examples" / "sweeps" / "robustness_wide.toml"


def _builts(duration_s: float, whole_box: bool = False) -> list:
    """The box's first batch (``batch_size`` draws) built for ``duration_s``; every draw with
    ``whole_box``."""
    from ftsmc.experiment.sweep import load_spec
    from ftsmc.experiment.sweep.plan import plan_runs

    spec = load_spec(_SPEC)
    base = scenarios.load_scenario(spec.scenario)
    runs = plan_runs(spec) if whole_box else plan_runs(spec)[:spec.batch_size]
    with warnings.catch_warnings():  # the box's drawn force limits above the controller's
        warnings.simplefilter("ignore")
        return [scenarios.build(scenarios.apply_overrides(base, list(r.overrides)),
                                duration_s=duration_s, seed=r.seed) for r in runs]


def _bare_rate(builts: list, steps: int, nthread: int | None = None, repeats: int = 1
               ) -> float:
    """Env-steps/s of ``Batch.step`` alone on the models of ``builts`` (on ``nthread``
    threads, default :func:`fastest_nthread`), the best of ``repeats`` timings."""
    from mujoco import batch as mj_batch

    envs = [b.env for b in builts]
    n = len(envs)
    batch = mj_batch.Batch(envs[0].mj_model, n,
                           nthread=fastest_nthread(n) if nthread is None else nthread)
    run_each_on_its_model(batch, [e.mj_model for e in envs])
    batch.bind("qacc")  # the outputs the closed loop binds too
    batch.bind("actuator_force")
    qpos = batch.bind("qpos")
    for i, env in enumerate(envs):
        qpos[i] = env.mj_data.qpos
    return best_rate(batch.step, steps, repeats, per_call=n)


def sweep_box_bench(quick: bool = False) -> dict:
    """``sweep_box``: env-steps/s of one batch of the wide box, closed loop and bare physics,
    and their ratio; ``sweep_box_targets``: the issue's target and verdict."""
    duration = 1.0 if quick else 3.0
    loop = bare = 0.0
    n = lanes = 0
    engine = ""
    rounds = []
    for _ in range(1 if quick else 5):  # alternating rounds, as the batch part's
        builts = _builts(duration)
        n = len(builts)
        timing: dict = {}
        run_batch(builts, timing=timing)
        rate = timing["env_steps"] / timing["loop_s"]
        if rate > loop:
            loop, lanes, engine = rate, timing["lanes"], timing["lane_loop"]
        # as many periods as the closed loop's longest run: windows of the same length
        bare_now = _bare_rate(_builts(duration), round(duration / builts[0].env.control_timestep()))
        bare = max(bare, bare_now)
        rounds.append(rate / bare_now)
    ratio = loop / bare
    supervisors = BatchSwingUp([b.controller for b in builts])
    block = {"rigs": n, "box_lanes": lanes, "lane_loop": engine,
             "box_closed_loop_steps_per_s": loop,
             "box_bare_physics_steps_per_s": bare,
             "box_over_bare_physics": ratio,
             "box_over_bare_physics_median_round": float(np.median(rounds)),
             "supervisor_engine": "compiled" if supervisors.kernel is not None
             else supervisors.kernel_status}
    return {"sweep_box": block, "sweep_box_targets": {"box_over_bare_physics": {
        "target": BOX_TARGET, "measured": ratio, "met": bool(ratio >= BOX_TARGET)}}}
