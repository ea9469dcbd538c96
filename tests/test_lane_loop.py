"""A batch lane's periods in one C loop (ftsmc.experiment.lane_loop): bit for bit the Python
loop's record, summaries and errors, and the scalar runs', on real MuJoCo rigs; the periods it
leaves to Python (a safety stop, a run's end, a MuJoCo warning) and why a lane keeps Python's
loop."""

from __future__ import annotations

import numpy as np
import pytest

from ftsmc.experiment import scenarios
from ftsmc.experiment.batch_runner import _BatchLoop, run_batch, run_single
from ftsmc.experiment.progress import reporting_to

#: Tracked rigs the C loop takes: a mass spread, two references, other gains and a force
#: limit below the law's (clamps), a rate limit, no disturbance beside the paper's.
MIXED = [
    [],
    ["plant_options.cart_mass_scale=1.3", "plant_options.pole_length_scale=0.8"],
    ["reference.amplitude=0.3"],
    ["gains.kappa=12.0", "gains.c1=0.8", "controller.u_limit=8.0"],
    ["plant_options.force_limit_n=2.0", "controller.u_limit=8.0"],
    ["plant_options.rate_limit_n_per_s=200.0"],
    ['plant_options.disturbance="none"'],
]


def _builds(sets_list, duration_s, durations=None):
    base = scenarios.load_scenario("paper-track")
    durations = durations or [duration_s] * len(sets_list)
    return [scenarios.build(scenarios.apply_overrides(base, sets), duration_s=d, seed=i)
            for i, (sets, d) in enumerate(zip(sets_list, durations, strict=True))]


def _summary(outcome) -> dict:
    return {k: v for k, v in outcome.summary.items() if k != "wall_s"}


def _assert_same(native, python) -> None:
    for i, (a, b) in enumerate(zip(native, python, strict=True)):
        assert a.error == b.error, i
        if a.error is None:
            assert a.result.fields == b.result.fields
            np.testing.assert_array_equal(a.result.data, b.result.data, err_msg=str(i))
            assert _summary(a) == _summary(b), i


def _both(builds, **options):
    out = {}
    for native in (True, False):
        timing: dict = {}
        # one MuJoCo thread a lane, where the C loop runs whatever the machine's load
        out[native] = (run_batch(builds(), keep_results=True, timing=timing, native=native,
                                 nthread=1, **options), timing)
    return out[True], out[False]


@pytest.mark.filterwarnings("ignore:controller.u_limit = 8 N is above")  # the point: clamps
def test_the_c_loop_gives_the_python_loops_and_the_scalar_runs_floats():
    duration = 2.0
    (native, timing), (python, python_timing) = _both(lambda: _builds(MIXED, duration))
    _assert_same(native, python)
    # every period but each run's last (the batch's own end of a run) ran in C
    assert timing["lane_loop"] == "C" and python_timing["lane_loop"] == "native=False"
    assert timing["lane_loop_periods"] == 2000 - 1
    guard = [o.summary["guard"] for o in native]
    assert guard[4]["clamped"] > 0 and guard[5]["rate_limited"] > 0
    single = [run_single(b, keep_result=True) for b in _builds(MIXED, duration)]
    for i, (a, b) in enumerate(zip(native, single, strict=True)):
        for column in ("theta", "theta_dot", "x", "x_dot", "force_n", "u_raw", "ref", "s",
                       "lumped_disturbance"):
            np.testing.assert_array_equal(a.result[column], b.result[column],
                                          err_msg=f"{i} {column}")
        assert _summary(a) == {k: v for k, v in b.summary.items() if k != "wall_s"}, i


#: Swing-ups the C loop takes: encoders with velocities from the counts (low-pass and
#: observer), noise, per-rig delays, friction, a rate limit, time-only disturbances (waves,
#: steps, impulses, seeded noise) and a safety stop.
SWINGUPS = [
    [],
    ["plant_options.friction_scale=2.0", "plant_options.cart_mass_scale=1.2"],
    ["plant_options.pole_counts_per_rev=4096", "plant_options.cart_counts_per_m=20000.0",
     "plant_options.velocity_from_counts=true"],
    ["plant_options.force_limit_n=15.0", "controller.u_limit=15.0",
     "plant_options.measurement_delay_steps=2", "plant_options.rate_limit_n_per_s=3000.0"],
    ["plant_options.x_noise_std_m=0.001", "plant_options.theta_noise_std_rad=0.002",
     'plant_options.disturbance={kind = "square", amplitude = 0.4}'],
    ["plant_options.pole_counts_per_rev=1024", "plant_options.velocity_from_counts=true",
     'plant_options.velocity_estimator="observer"', "plant_options.theta0=1.8",
     "plant_options.cart_friction_n=1.5", "plant_options.measurement_delay_steps=15",
     'plant_options.disturbance={kind = "noise", std = 0.5}'],
    ['plant_options.disturbance={kind = "triangle", amplitude = 0.3}'],
    ['plant_options.disturbance={kind = "impulse", amplitude = 0.8}'],
    ["plant_options.soft_rail_limit_m=0.1"],  # a safety stop during the swing-up
]


def _swingups(duration_s):
    base = scenarios.load_scenario("swingup")
    return [scenarios.build(scenarios.apply_overrides(base, sets), duration_s=duration_s, seed=i)
            for i, sets in enumerate(SWINGUPS)]


def test_the_c_loop_runs_swing_ups_with_their_sensors_and_disturbances_as_python_does():
    """3 s of nine swing-ups (2048 periods of noise drawn, a block of it used up on the way):
    the records, summaries, stop reasons the Python loop's and the scalar runs'."""
    (native, timing), (python, _) = _both(lambda: _swingups(3.0))
    _assert_same(native, python)
    assert timing["lane_loop"] == "C" and timing["lane_loop_periods"] > 2500
    stopped = native[-1].summary
    assert stopped["stop_reason"].startswith("safe stop: cart at x =")
    assert stopped["steps"] < 3000 and stopped["guard"]["soft_limit_stops"] == 1
    single = [run_single(b, keep_result=True) for b in _swingups(3.0)]
    for i, (a, b) in enumerate(zip(native, single, strict=True)):
        for column in ("theta", "theta_dot", "x", "x_dot", "force_n", "u_raw", "s", "mode"):
            np.testing.assert_array_equal(a.result[column], b.result[column],
                                          err_msg=f"{i} {column}")
        assert _summary(a) == {k: v for k, v in b.summary.items() if k != "wall_s"}, i


def test_two_lanes_in_c_give_one_lanes_floats():
    builds = [[f"plant_options.cart_mass_scale={0.9 + 0.02 * i!r}"] for i in range(8)]
    one = run_batch(_builds(builds, 1.0), keep_results=True, lanes=1, nthread=1)
    timing: dict = {}
    two = run_batch(_builds(builds, 1.0), keep_results=True, lanes=2, nthread=2, timing=timing)
    assert timing["lanes"] == 2 and timing["lane_loop_periods"] == 2 * (1000 - 1)
    _assert_same(two, one)


def test_a_safety_stop_and_a_shorter_run_hand_the_periods_to_python():
    """Rig 1 stops at its soft rail limit within a block (the C loop returns before that
    period, which Python runs), rig 2's run is shorter (its last period is the batch's own):
    the C loop goes on with the rigs still running, the floats the same."""
    sets = [[], ["plant_options.soft_rail_limit_m=0.2"], [], []]
    durations = [2.0, 2.0, 1.0, 2.0]
    (native, timing), (python, _) = _both(lambda: _builds(sets, 2.0, durations))
    _assert_same(native, python)
    assert native[1].summary["stop_reason"].startswith("safe stop: cart at x =")
    assert native[1].summary["guard"]["soft_limit_stops"] == 1
    stop = native[1].summary["steps"]
    assert 0 < stop < 1000 and native[2].summary["steps"] == 1000
    # Python ran three periods: the stop (not at a block's end), rig 2's last and the others'
    assert stop % 40 != 0 and timing["lane_loop_periods"] == 2000 - 3


def test_a_mujoco_warning_at_the_start_fails_its_rig_as_in_python():
    def builds():
        out = _builds([[]] * 4, 1.0)
        out[2].env.mj_model.actuator_gear[0, 0] *= 1e9  # the real model, made to blow up
        return out

    (native, timing), (python, _) = _both(builds)
    _assert_same(native, python)
    assert "mjWARN_BADQACC" in native[2].error
    # the first block (20 periods) ran again in Python, where rig 2 failed; C ran the others'
    # periods after it but the last
    assert timing["lane_loop_periods"] == 1000 - 20 - 1


def _blown_up_after(reports: int, native: bool):
    """Rig 2's actuator made a billion times stronger at the ``reports``-th progress report,
    in its model and in the batch's copy of its model fields."""
    loop = _BatchLoop(_builds([[]] * 4, 1.0), 1, True, native)
    seen = []

    def sink(_amount):
        seen.append(1)
        if len(seen) == reports:
            loop.env.envs[2].mj_model.actuator_gear[0, 0] *= 1e9
            loop.env._batch.expand("actuator_gear")[2, 0] *= 1e9

    with reporting_to(sink):
        lengths = loop.run()
    return loop, lengths


def test_a_mujoco_warning_within_a_run_has_python_run_its_block_again():
    native, native_lengths = _blown_up_after(3, True)
    python, python_lengths = _blown_up_after(3, False)
    np.testing.assert_array_equal(native_lengths, python_lengths)
    assert native.env.error == python.env.error and "mjWARN_BADQACC" in native.env.error[2]
    np.testing.assert_array_equal(native.rec, python.rec)
    lane = native.lane
    # three blocks of 20 periods in C, the fourth in Python from its start, then C again
    assert lane.aborted == 1 and lane.periods == 1000 - 20 - 1
    assert python_lengths[2] == 3 * 20 + 1


@pytest.mark.parametrize(("sets", "reason"), [
    ([["plant_options.measurement_delay_steps=3"]] * 2, "one delay line for every rig"),
    ([[], ['plant_options.disturbance={kind = "square", amplitude = 0.3}']],
     "a theta-channel disturbance of the state other than the paper's"),
    ([["plant_options.disturbance_cart_force_n=0.5"]] * 2,
     "no batch glue (a cart force, pole force or pole torque disturbance)"),
])
def test_a_lane_says_why_it_keeps_pythons_loop(sets, reason):
    timing: dict = {}
    run_batch(_builds(sets, 0.2), timing=timing, nthread=1)
    assert timing["lane_loop"] == reason and timing["lane_loop_periods"] == 0


def test_a_lane_on_two_mujoco_threads_keeps_them():
    timing: dict = {}
    run_batch(_builds([[]] * 4, 0.2), timing=timing, nthread=2, lanes=1)
    assert timing["lane_loop"] == "MuJoCo's batch on 2 threads (the C loop is one)"


def test_without_kernels_the_lane_says_so(monkeypatch):
    monkeypatch.setenv("FTSMC_KERNEL", "0")
    timing: dict = {}
    run_batch(_builds([[]] * 2, 0.2), timing=timing, nthread=1)
    assert timing["lane_loop"].startswith("the controller's step is not compiled")


def test_a_law_whose_compute_was_replaced_keeps_pythons_loop():
    """Whoever replaces a method on the instance wants it called: the lane then runs every
    period in Python, and the replacement is called at each."""
    loop = _BatchLoop(_builds([[]] * 2, 0.1), 1, True, True)
    assert loop.lane is not None
    compute, calls = loop.ctrl.compute, []

    def counted(*args, **kwargs):
        calls.append(1)
        return compute(*args, **kwargs)

    loop.ctrl.compute = counted
    loop.run()
    assert len(calls) == 100 and loop.lane is None
    assert loop.lane_reason == "a method replaced on the instance (compute)"


def _refused_at(period: int, native: bool):
    """Rigs 2 and 3 track a reference that reads nan at ``period`` (their table written so
    after the build, as a broken reference would give): their law's command is not finite."""
    sets = [[], [], ["reference.amplitude=0.3"], ["reference.amplitude=0.3"]]
    loop = _BatchLoop(_builds(sets, 0.5), 1, True, native)
    assert len(loop.tables) == 2 and list(loop.ref_index) == [0, 0, 1, 1]
    loop.tables[1, 0, period] = np.nan
    return loop, loop.run()


def test_a_command_that_is_not_finite_is_pythons_guards_in_a_c_lane():
    """The C loop does not begin the period (nothing of it reaches ctrl); Python's guard
    refuses the command with the single env's message, and the other rigs go on in C."""
    native, native_lengths = _refused_at(50, True)
    python, python_lengths = _refused_at(50, False)
    np.testing.assert_array_equal(native_lengths, python_lengths)
    assert native.env.error == python.env.error
    assert native.env.error[0] is None and "not finite" in native.env.error[2]
    assert native.env.stop_reason == python.env.stop_reason
    np.testing.assert_array_equal(native.rec[:, :, :2], python.rec[:, :, :2])
    np.testing.assert_array_equal(native.rec[:50], python.rec[:50])
    assert native.env.guard_counters(2) == python.env.guard_counters(2)
    # period 50 ran in Python, and the last; C ran the rest
    assert native.lane.periods == 500 - 2
