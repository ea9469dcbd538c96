"""Where a step of the single-rig closed loop goes: ``ftsmc bench``'s per-component split.

The swing-up closed loop (supervisor + Remark 3 law, guard, the encoder sensor model with
velocities from the counts, running metrics, logging off) is run as ``ftsmc run`` runs it, in
the native loop (:mod:`ftsmc.experiment.native_loop`), and as the Python loop runs it (what a
run the native loop cannot take does: a user's controller, a disturbance, a row sink). Then
each part is replayed alone in this process on the run's own record, so every part does the
work it did in the loop:

=============  ===========================================================================
part           replayed
=============  ===========================================================================
physics        bare :func:`mujoco.mj_step` on the same compiled model from the same initial
               state with the guard's forces of the run (the same trajectory)
guard          :meth:`SafetyGuard.filter` on the run's requested forces and cart positions
sensor         :class:`~ftsmc.envs.sensors.MeasurementChain` on the run's states
env wrapper    :meth:`MujocoCartPendulum.step` on the run's requested forces, less the three
               parts above
supervisor     the controller's ``compute_cart_pole`` and ``internals`` on the run's
               observations
metrics        :class:`~ftsmc.experiment.scoring.RunScorer` on the run's rows, chunk by chunk
runner         what is left of the Python loop's step: the row, the diagnostics, the
               model's prediction, the event watcher, the buffer, and what the parts cost
               more interleaved in the loop than alone in a tight replay (caches, branch
               predictors: on a loaded machine this remainder is the noisiest figure)
=============  ===========================================================================

The native loop's step is split into ``physics`` and ``metrics`` (the same replays) and
``loop``, the rest: the supervisor's and the chain's compiled steps, the guard, the row, and
the Python work of each block (the watcher, the buffer). The Python loop's split is the
``python_loop`` block, with :data:`PYTHON_PARTS`.

Each figure is the best of ``repeats`` rounds (the closed loops and the replays alternate, so
load changes touch all alike). ``closed_loop_over_mj_step`` is the issue's figure: bare physics
per step over the native closed loop's step (``python_loop.closed_loop_over_mj_step``: over the
Python loop's).
"""

from __future__ import annotations

import math
import time

import mujoco

from ftsmc.envs.sensors import MeasurementChain
from ftsmc.experiment import runner, scenarios
from ftsmc.experiment.scoring import RunScorer

__all__ = ["PARTS", "PYTHON_PARTS", "SENSOR_MODEL", "STEP_SPLIT_TARGET", "step_split_bench"]

#: The sensor model of the measured loop: a 4096-count pole encoder, 40,000 counts/m on the
#: cart, velocities from the counts by the observer (the wide robustness box's kind of rig).
SENSOR_MODEL = {"pole_counts_per_rev": 4096, "cart_counts_per_m": 40000.0,
                "velocity_from_counts": True, "velocity_estimator": "observer"}

#: Issue #31: bare ``mj_step`` over the closed loop's step, at least.
STEP_SPLIT_TARGET = 0.3

#: The native loop's step, part by part.
PARTS = ("loop", "physics", "metrics")
#: The Python loop's step, part by part.
PYTHON_PARTS = ("runner", "supervisor", "env_wrapper", "physics", "sensor", "guard", "metrics")


def _build(duration_s: float):
    config = scenarios.load_scenario("swingup")
    config["plant_options"].update(SENSOR_MODEL)
    return scenarios.build(config, duration_s=duration_s)


def _closed_loop(built, duration_s: float, native: bool):
    t0 = time.perf_counter()
    result = runner.run_closed_loop(built.env, built.controller, built.reference,
                                    state_keys=built.state_keys, duration_s=duration_s,
                                    nominal_model=built.nominal_model, native_loop=native)
    wall = time.perf_counter() - t0
    if native and result.loop != "native":
        raise RuntimeError(f"the bench's loop did not run natively: {result.loop}")
    return result, wall


def _replays(built, result) -> dict[str, float]:
    """Seconds of each replayed part over the run's record."""
    env, controller = built.env, built.controller
    clock = time.perf_counter
    u_raw = result["u_raw"].tolist()
    obs = [result[name].tolist() for name in ("t", "theta", "theta_dot", "x", "x_dot")]
    out: dict[str, float] = {}

    guard = env.guard
    guard.reset()
    filter_force = guard.filter
    t0 = clock()
    forces = [filter_force(u, x)[0] for u, x in zip(u_raw, obs[3], strict=True)]
    out["guard"] = clock() - t0

    model = env.mj_model
    data = mujoco.MjData(model)
    env.reset()
    for name in ("qpos", "qvel", "act"):
        getattr(data, name)[:] = getattr(env.mj_data, name)
    ctrl, mj_step = data.ctrl, mujoco.mj_step
    t0 = clock()
    for force in forces:
        ctrl[0] = force
        mj_step(model, data)
    out["physics"] = clock() - t0

    chain = MeasurementChain(env.control_timestep(), [env.options.sensors])
    states = list(zip(*obs[1:], strict=True))
    chain.reset(*states[0])
    measure = chain.measure
    t0 = clock()
    for state in states:
        measure(*state)
    out["sensor"] = clock() - t0

    env.reset()
    step = env.step
    t0 = clock()
    for u in u_raw:
        step(u)
    out["env_step"] = clock() - t0

    controller.reset()
    compute, internals = controller.compute_cart_pole, controller.internals
    t0 = clock()
    for t, theta, theta_dot, x, x_dot in zip(*obs, strict=True):
        compute(t, theta, theta_dot, x, x_dot, 0.0, 0.0, 0.0)
        internals()
    out["supervisor"] = clock() - t0

    data_rows = result.data
    t0 = clock()
    scorer = RunScorer(result.fields, built.state_keys, "force_n",
                       soft_rail_limit_m=guard.soft_rail_limit_m)
    for start in range(0, len(data_rows), runner.CHUNK_ROWS):
        scorer.add(data_rows[start:start + runner.CHUNK_ROWS])
    scorer.summary(wall_s=1.0, steps_requested=len(data_rows), stop_reason=None)
    scorer.cart_pole_summary()
    out["metrics"] = clock() - t0
    return out


def step_split_bench(quick: bool = False) -> dict:
    """``step_split``: the native closed loop's step and its parts [us], their shares, the
    ratio to bare physics and the Python loop's split (``python_loop``);
    ``step_split_targets``: the issue's target and verdict."""
    duration = 5.0 if quick else 20.0
    built = _build(duration)
    best: dict[str, float] = {}
    for _ in range(1 if quick else 3):
        result, wall = _closed_loop(built, duration, native=True)
        python, python_wall = _closed_loop(built, duration, native=False)
        n = len(result.data)
        parts = _replays(built, result)
        parts["closed_loop"] = wall
        parts["python_closed_loop"] = python_wall * n / len(python.data)
        for name, seconds in parts.items():
            best[name] = min(best.get(name, math.inf), 1e6 * seconds / n)
    us = {"physics": best["physics"], "metrics": best["metrics"]}
    us["loop"] = best["closed_loop"] - us["physics"] - us["metrics"]
    block = {"loop": "native", "closed_loop_step_us": best["closed_loop"]}
    _add_parts(block, us, PARTS, best["closed_loop"])
    python_us = {
        "physics": best["physics"], "guard": best["guard"], "sensor": best["sensor"],
        "env_wrapper": best["env_step"] - best["physics"] - best["guard"] - best["sensor"],
        "supervisor": best["supervisor"], "metrics": best["metrics"],
    }
    python_us["runner"] = (best["python_closed_loop"] - best["env_step"] - best["supervisor"]
                           - best["metrics"])
    python_block = {"closed_loop_step_us": best["python_closed_loop"]}
    _add_parts(python_block, python_us, PYTHON_PARTS, best["python_closed_loop"])
    block["python_loop"] = python_block
    block["native_over_python"] = best["python_closed_loop"] / best["closed_loop"]
    ratio = block["closed_loop_over_mj_step"]
    return {"step_split": block, "step_split_targets": {"closed_loop_over_mj_step": {
        "target": STEP_SPLIT_TARGET, "measured": ratio, "met": bool(ratio >= STEP_SPLIT_TARGET)}}}


def _add_parts(block: dict, us: dict[str, float], parts: tuple[str, ...], step_us: float) -> None:
    """Each part's us and share of ``step_us`` into ``block``, and physics over the step."""
    for name in parts:
        block[f"{name}_us"] = us[name]
    for name in parts:
        block[f"{name}_share"] = us[name] / step_us
    block["closed_loop_over_mj_step"] = us["physics"] / step_us
