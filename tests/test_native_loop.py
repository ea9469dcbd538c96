"""The native closed loop (ftsmc/experiment/native_loop.py) against the Python loop of the same
run: the same rows bit for bit, the same events, stop and summary, on every path it takes
(the blocks, a handover to Python at a stop, an interrupt between blocks)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ftsmc.experiment import native_loop, runner, scenarios

#: The encoder chain of the bench's loop and of the wide robustness box.
ENCODERS = {"pole_counts_per_rev": 4096, "cart_counts_per_m": 40000.0,
            "velocity_from_counts": True, "velocity_estimator": "observer"}


def _built(name: str, duration_s: float, **plant_options):
    config = scenarios.load_scenario(name)
    config["plant_options"].update(plant_options)
    return scenarios.build(config, duration_s=duration_s)


def _run(built, duration_s: float, native: bool, sinks=()):
    return runner.run_closed_loop(built.env, built.controller, built.reference,
                                  state_keys=built.state_keys, duration_s=duration_s,
                                  nominal_model=built.nominal_model, sinks=sinks,
                                  native_loop=native)


def _summary(result) -> dict:
    return {k: ("nan" if isinstance(v, float) and math.isnan(v) else v)
            for k, v in result.summary.items() if k != "wall_s"}


def _assert_same(native, python) -> None:
    assert native.loop == "native"
    assert python.loop.startswith("python")
    assert native.fields == python.fields
    assert native.data.shape == python.data.shape
    # bits, not values: a NaN internal and -0.0 count too
    np.testing.assert_array_equal(native.data.view(np.uint64), python.data.view(np.uint64))
    assert native.events == python.events
    assert native.stop_reason == python.stop_reason
    assert _summary(native) == _summary(python)


@pytest.mark.parametrize(("scenario", "options"), [
    ("swingup", ENCODERS),
    ("swingup", {}),
    ("swingup", {**ENCODERS, "rate_limit_n_per_s": 300.0}),
    ("track", ENCODERS),
    ("balance", {"physics_substeps": 4, "rate_limit_n_per_s": 2000.0}),
    ("swingup", {**ENCODERS, "theta_noise_std_rad": 0.002, "x_noise_std_m": 0.001,
                 "measurement_delay_steps": 7}),
    ("swingup", {"theta_dot_noise_std_rad_s": 0.05, "measurement_delay_steps": 1}),
    ("swingup", {**ENCODERS, "disturbance": "square", "physics_substeps": 2}),
    ("balance", {"disturbance": "paper-pendulum", "disturbance_cart_force_n": 0.3}),
    ("swingup", {"disturbance": {"kind": "noise", "std": 0.5, "hold_s": 0.01},
                 "disturbance_pole_torque_nm": -0.01, "disturbance_pole_force_n": 0.05}),
], ids=["swingup-encoders", "swingup-true-state", "swingup-rate-limited", "track-sinusoid",
        "balance-substeps", "swingup-noise-delay", "swingup-noise-only",
        "swingup-square-substeps", "balance-paper-disturbance", "swingup-noise-forces"])
def test_the_native_loop_is_the_python_loop_bit_for_bit(scenario, options):
    duration = 6.0
    # one plant each: the sensor noise's stream goes on across resets
    built = _built(scenario, duration, **options)
    native = _run(built, duration, native=True)
    python = _run(_built(scenario, duration, **options), duration, native=False)
    _assert_same(native, python)
    assert native.stop_reason == "duration reached"
    kinds = {kind for _, kind, _ in native.events}
    if scenario == "swingup":
        assert "mode" in kinds  # the catch: swing-up -> balance
    # the guard's rate limit acts: its events come from the native blocks' counts
    if options.get("rate_limit_n_per_s") == 300.0:
        assert "safety" in kinds
        assert built.env.guard.counters["rate_limited"] > 0


def test_a_soft_limit_stop_is_handed_to_python_and_ends_as_there():
    # the swing-up's cart travels farther than 0.1 m: the guard stops the run mid-way, a
    # period the native loop leaves to Python
    duration = 6.0
    built = _built("swingup", duration, soft_rail_limit_m=0.1, **ENCODERS)
    native = _run(built, duration, native=True)
    python = _run(_built("swingup", duration, soft_rail_limit_m=0.1, **ENCODERS), duration,
                  native=False)
    _assert_same(native, python)
    assert native.stop_reason.startswith("safe stop: cart at x = ")
    assert len(native.data) < round(duration / built.env.control_timestep())
    assert built.env.guard.counters["soft_limit_stops"] == 1


class _InterruptAtBlock:
    """A block sink that raises KeyboardInterrupt at its ``n``-th block (as Ctrl-C during a
    log write would)."""

    # 4 s: a block is 4000 rows in both loops unless a block of them takes 4 s of wall time
    block_period_s = 4.0

    def __init__(self, n: int):
        self.n, self.blocks, self.rows = n, 0, []

    def start(self, fields, run_info):
        pass

    def log_rows(self, rows):
        self.blocks += 1
        if self.blocks == self.n:
            raise KeyboardInterrupt
        self.rows.append(np.array(rows))

    def log_event(self, t, kind, detail):
        pass

    def finish(self, metrics):
        self.metrics = metrics


def test_an_interrupt_between_blocks_keeps_the_same_record():
    duration = 10.0
    results = []
    for native in (True, False):
        built = _built("swingup", duration, **ENCODERS)
        sink = _InterruptAtBlock(2)
        with pytest.raises(KeyboardInterrupt) as caught:
            _run(built, duration, native=native, sinks=(sink,))
        results.append((caught.value.result, sink, built))
    (native, native_sink, native_built), (python, python_sink, python_built) = results
    assert native.stop_reason == python.stop_reason == "interrupted (SIGINT)"
    assert _summary(native) == _summary(python)
    np.testing.assert_array_equal(np.concatenate(native_sink.rows),
                                  np.concatenate(python_sink.rows))
    # the objects read as after the same periods: the plant's clock, the controller's state
    assert native_built.env.time == python_built.env.time
    np.testing.assert_array_equal(native_built.controller.flat_state(),
                                  python_built.controller.flat_state())
    assert native_built.controller.internals() == python_built.controller.internals() or \
        np.array_equal(native_built.controller.internals(), python_built.controller.internals(),
                       equal_nan=True)


def test_what_keeps_the_python_loop_is_named():
    built = _built("swingup", 1.0)
    assert _run(built, 1.0, native=True).loop == \
        f"python (a run of fewer than {native_loop.MIN_STEPS} periods)"
    built = _built("swingup", 3.0, disturbance="paper-vdp")
    assert _run(built, 3.0, native=True).loop == \
        "python (a disturbance of the state other than the paper's (PaperVdpDisturbance))"
    built = _built("swingup", 3.0)
    assert _run(built, 3.0, native=False).loop == "python (native_loop=False)"


def test_kernels_off_keep_the_python_loop(monkeypatch):
    monkeypatch.setenv("FTSMC_KERNEL", "0")
    built = _built("swingup", 3.0)
    assert _run(built, 3.0, native=True).loop == \
        "python (compiled kernels are off (FTSMC_KERNEL=0))"


_RIGS = st.fixed_dictionaries({
    "theta0": st.floats(-math.pi, math.pi),
    "theta_dot0": st.floats(-3.0, 3.0),
    "x0": st.floats(-0.2, 0.2),
    "cart_mass_scale": st.floats(0.7, 1.3),
    "pole_length_scale": st.floats(0.85, 1.15),
    "friction_scale": st.floats(0.5, 3.0),
    "force_limit_n": st.sampled_from([8.0, 14.0, 20.0]),
    "rate_limit_n_per_s": st.sampled_from([math.inf, 400.0, 3000.0]),
    "soft_rail_limit_m": st.sampled_from([0.25, 0.45]),
    "actuator_time_constant_s": st.sampled_from([0.0, 0.004]),
    "physics_substeps": st.sampled_from([1, 2]),
    "pole_counts_per_rev": st.sampled_from([None, 1024, 4096]),
    "cart_counts_per_m": st.sampled_from([None, 5000.0]),
    "velocity_from_counts": st.booleans(),
    "velocity_estimator": st.sampled_from(["lowpass", "observer"]),
    "theta_noise_std_rad": st.sampled_from([0.0, 0.003]),
    "x_dot_noise_std_m_s": st.sampled_from([0.0, 0.01]),
    "measurement_delay_steps": st.sampled_from([0, 1, 5]),
    "seed": st.integers(0, 3),
    "disturbance": st.sampled_from(["none", "square", "triangle", "paper-pendulum",
                                    {"kind": "noise", "std": 0.3, "hold_s": 0.005},
                                    {"kind": "impulse", "amplitude": 5.0, "time_s": 0.4}]),
    "disturbance_cart_force_n": st.sampled_from([0.0, 0.4]),
})


@settings(max_examples=25, deadline=None)
@given(options=_RIGS, scenario=st.sampled_from(["swingup", "track"]))
def test_any_rig_runs_the_same_in_both_loops(options, scenario):
    duration = 1.5
    # a short run, natively: the threshold is a cost rule, not a limit
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(native_loop, "MIN_STEPS", 1)
        native = _run(_built(scenario, duration, **options), duration, native=True)
    python = _run(_built(scenario, duration, **options), duration, native=False)
    _assert_same(native, python)


def _messages(path) -> list[tuple[str, int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(channel.topic, message.log_time, message.data)
                for _schema, channel, message in make_reader(f).iter_messages()]


def test_ftsmc_run_writes_the_same_log_in_both_loops(tmp_path):
    # the product's path: the CLI, the MCAP sink in blocks, the summary; FTSMC_KERNEL=0 is
    # the Python loop
    outs = {}
    for kernel in ("1", "0"):
        out = tmp_path / f"kernel{kernel}"
        done = subprocess.run(
            [sys.executable, "-m", "ftsmc.cli.main", "run", "swingup", "--duration", "4",
             "--out", str(out), "--no-progress"], capture_output=True, text=True,
            env={**os.environ, "FTSMC_KERNEL": kernel}, timeout=300, check=False)
        assert done.returncode == 0, done.stderr
        outs[kernel] = out
    native, python = (_messages(outs[k] / "run.mcap") for k in ("1", "0"))
    assert len(native) == len(python) > 4 * 4000
    # every message the same bytes but the final metrics, which hold the wall time
    differ = [a[0] for a, b in zip(native, python, strict=True) if a != b]
    assert differ == ["/metrics"]
    summaries = [json.loads((outs[k] / "summary.json").read_text()) for k in ("1", "0")]
    for summary in summaries:
        summary.pop("wall_s")
    assert summaries[0] == summaries[1]


@pytest.mark.parametrize("scenario", ["swingup", "balance"])
def test_a_mujoco_warning_in_a_native_period_raises_what_the_python_loop_raises(scenario):
    """A rig whose actuator is a billion times too strong: MuJoCo warns of a huge qacc at the
    first period (and resets its data). The native loop hands that back to the plant, which
    raises its MujocoWarningError, the Python loop's, with the same record of the run."""
    duration = 3.0
    outcomes = []
    for native in (True, False):
        built = _built(scenario, duration)
        built.env.mj_model.actuator_gear[0, 0] *= 1e9  # the real model, made to blow up
        with pytest.raises(Exception) as caught:
            _run(built, duration, native=native)
        outcomes.append((caught.value, caught.value.result))
    (exc_n, native), (exc_p, python) = outcomes
    assert type(exc_n).__name__ == type(exc_p).__name__ == "MujocoWarningError"
    assert str(exc_n) == str(exc_p) and "mjWARN_BADQACC" in str(exc_n)
    assert native.loop == "native" and python.loop.startswith("python")
    assert native.stop_reason == python.stop_reason
    assert native.events == python.events
    assert _summary(native) == _summary(python)
