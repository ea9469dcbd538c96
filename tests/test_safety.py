"""The safety guard (envs/safety.py) on its own and in front of the MuJoCo motor."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from ftsmc.envs.mujoco_rig import MujocoCartPendulum, rig_model
from ftsmc.envs.safety import PlantStoppedError, SafetyGuard, UnsafeCommandError
from ftsmc.errors import ConfigError


def test_mujoco_alone_turns_inf_into_full_force_and_nan_into_a_warning(tmp_path, monkeypatch):
    """Why the guard must sit in front of the actuator: MuJoCo does not refuse these."""
    monkeypatch.chdir(tmp_path)  # MuJoCo may log the warning to ./MUJOCO_LOG.TXT
    m = rig_model()
    d = mujoco.MjData(m)
    d.ctrl[0] = math.inf
    mujoco.mj_step(m, d)
    assert d.actuator_force[0] == 20.0
    assert not d.warning.number.any()
    mujoco.mj_resetData(m, d)
    d.ctrl[0] = math.nan
    mujoco.mj_step(m, d)
    assert d.warning[mujoco.mjtWarning.mjWARN_BADCTRL].number == 1


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_guard_raises_on_non_finite_and_counts(bad):
    guard = SafetyGuard(force_limit_n=20.0, nonfinite="raise")
    with pytest.raises(UnsafeCommandError, match=r"^action .* refused by the safety guard: not "
                       r"finite \(never sent to the actuator\)$"):
        guard.filter(bad, 0.0)
    assert guard.counters["nonfinite"] == 1
    assert guard.last_force_n == 0.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_guard_safe_stop_sends_zero_and_gives_a_reason(bad):
    guard = SafetyGuard(force_limit_n=20.0, nonfinite="stop")
    force, reason = guard.filter(bad, 0.0)
    assert force == 0.0
    assert "non-finite" in reason
    assert guard.counters == {"nonfinite": 1, "clamped": 0, "rate_limited": 0,
                              "soft_limit_stops": 0}


def test_guard_clamps_to_the_limit_and_counts():
    guard = SafetyGuard(force_limit_n=20.0)
    sent = [guard.filter(f, 0.0)[0] for f in (5.0, 25.0, -1e9, 20.0, -20.0)]
    assert sent == [5.0, 20.0, -20.0, 20.0, -20.0]
    assert guard.counters["clamped"] == 2


def test_guard_rate_limit_bounds_every_change_and_counts():
    guard = SafetyGuard(force_limit_n=20.0, rate_limit_n_per_s=500.0, control_timestep_s=1e-3)
    sent = [guard.filter(20.0, 0.0)[0] for _ in range(50)]
    assert np.max(np.abs(np.diff([0.0, *sent]))) == pytest.approx(0.5)
    assert sent[-1] == 20.0
    assert sent[39] == pytest.approx(20.0)
    assert guard.counters["rate_limited"] == 39
    assert guard.filter(-20.0, 0.0)[0] == pytest.approx(19.5)


def test_guard_soft_rail_limit_stops_with_zero_force():
    guard = SafetyGuard(force_limit_n=20.0, soft_rail_limit_m=0.45)
    assert guard.filter(10.0, 0.449) == (10.0, None)
    force, reason = guard.filter(10.0, -0.451)
    assert force == 0.0
    assert "soft rail limit" in reason
    assert guard.counters["soft_limit_stops"] == 1
    guard.reset()
    assert guard.counters == dict.fromkeys(guard.counters, 0)


@pytest.mark.parametrize(
    ("option", "value"),
    [("force_limit_n", -1.0), ("rate_limit_n_per_s", 0.0), ("soft_rail_limit_m", math.nan)],
)
def test_guard_rejects_bad_configuration_naming_it(option, value):
    with pytest.raises(ConfigError, match=option):
        SafetyGuard(**{option: value})


# -- the guard inside the MuJoCo rig ---------------------------------------------------------


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_rig_never_writes_a_non_finite_command_to_ctrl(bad):
    env = MujocoCartPendulum(nonfinite="raise")
    env.reset()
    env.step(np.array([5.0]))
    assert env.mj_data.ctrl[0] == 5.0
    with pytest.raises(UnsafeCommandError):
        env.step(np.array([bad]))
    assert env.mj_data.ctrl[0] == 0.0
    assert not env.mj_data.warning.number.any()
    assert env.guard.counters["nonfinite"] == 1
    assert "not finite" in env.stop_reason
    # Stopped until an explicit reset: the next step is refused, nothing is written to ctrl.
    with pytest.raises(PlantStoppedError, match=r"^stopped: call reset\(\) before step\(\)"):
        env.step(np.array([5.0]))
    assert env.mj_data.ctrl[0] == 0.0
    assert env.reset().first() and env.step(np.array([5.0])).mid()


def test_rig_safe_stop_on_nan_ends_the_run_with_zero_force():
    env = MujocoCartPendulum(nonfinite="stop")
    env.reset()
    env.step(np.array([5.0]))
    ts = env.step(np.array([math.nan]))
    assert ts.last()
    assert env.mj_data.ctrl[0] == 0.0
    assert env.diagnostics()["force_n"] == 0.0
    assert "non-finite" in env.stop_reason
    assert env.guard.counters["nonfinite"] == 1


def test_rig_clamps_and_counts():
    env = MujocoCartPendulum()
    env.reset()
    env.step(np.array([1000.0]))
    assert env.mj_data.ctrl[0] == 20.0
    assert env.diagnostics()["force_n"] == 20.0
    env.step(np.array([-21.0]))
    assert env.mj_data.ctrl[0] == -20.0
    assert env.guard.counters["clamped"] == 2


def test_rig_rate_limit():
    env = MujocoCartPendulum(rate_limit_n_per_s=2000.0)
    env.reset()
    applied = []
    for _ in range(15):
        env.step(np.array([20.0]))
        applied.append(env.diagnostics()["force_n"])
    np.testing.assert_allclose(applied[:10], 2.0 * np.arange(1, 11))
    assert applied[-1] == 20.0
    assert env.guard.counters["rate_limited"] == 9


def test_rig_soft_limit_stops_before_the_end_stop():
    env = MujocoCartPendulum(theta0=0.0)  # upright, so the push sends the cart along the rail
    xs = []
    ts = env.reset()
    while not ts.last():
        ts = env.step(np.array([20.0]))
        xs.append(env.diagnostics()["x_true"])
    assert "soft rail limit" in env.stop_reason
    assert ts.discount == 0.0
    assert env.mj_data.ctrl[0] == 0.0
    assert env.guard.counters["soft_limit_stops"] == 1
    # The stop came on the first command issued with the cart beyond the soft limit.
    assert xs[-3] <= 0.45 < xs[-2]
    # The run ended before the cart reached the end stop (joint limit at 0.5 m).
    assert max(xs) < 0.5
    assert env.mj_data.nefc == 1  # only the cart's friction row, no limit row


def test_safe_stops_latch_until_reset():
    from ftsmc.envs.safety import SafetyGuard as Guard

    guard = Guard(force_limit_n=10.0, soft_rail_limit_m=0.4, nonfinite="stop")
    assert guard.filter(5.0, 0.41)[0] == 0.0
    force, reason = guard.filter(5.0, 0.0)  # back inside the limit: still stopped
    assert force == 0.0 and reason is not None and "soft rail limit" in reason
    assert guard.counters["soft_limit_stops"] == 1
    guard.reset()
    assert guard.filter(5.0, 0.0) == (5.0, None)
    assert guard.filter(float("nan"), 0.0)[0] == 0.0
    assert guard.filter(1.0, 0.0)[1].startswith("safe stop: non-finite")


# -- commands that are not real numbers ---------------------------------------------------------


@pytest.mark.parametrize("bad", [19j, 15 + 15j, np.complex128(19j), "1.5", True, np.bool_(True),
                                 None, np.array([1.0])], ids=repr)
def test_guard_refuses_what_is_not_a_real_number_in_either_mode(bad):
    for mode in ("raise", "stop"):
        guard = SafetyGuard(force_limit_n=20.0, nonfinite=mode)
        with pytest.raises(UnsafeCommandError, match="not a real number"):
            guard.filter(bad)
        assert guard.last_force_n == 0.0 and guard.stopped is None


@pytest.mark.parametrize("good", [1.5, np.float64(1.5), np.float32(1.5), 2, np.int64(2)],
                         ids=repr)
def test_guard_takes_every_real_scalar_as_a_float(good):
    force, stop = SafetyGuard(force_limit_n=20.0).filter(good)
    assert type(force) is float and force == float(good) and stop is None


@pytest.mark.serial  # the emulator runs in real time here
@pytest.mark.parametrize("bad", [np.array([19j]), np.array([15 + 15j]), np.array(["2.0"])],
                         ids=repr)
def test_a_complex_command_never_reaches_the_emulated_device(tmp_path, bad):
    """On the device emulator over a real pty: the frames the device accepted are the five
    2 N commands, then the adapter's zero on the way out -- never 19 N or |15+15j| = 21.2 N."""
    import ftsmc.envs
    from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
    from ftsmc.envs.hardware import AdapterState

    emu = EmulatorProcess(tmp_path / "rig", EmulatorOptions())
    emu.start()
    try:
        env = ftsmc.envs.make("hardware", port=emu.link, arm=True, initial="current",
                        calibration=emu.options.calibration_dict(), rest_hold_s=0.05,
                        watchdog_timeout_s=0.05)
        try:
            env.reset()
            for _ in range(5):
                env.step(np.array([2.0]))
            counters = dict(env.guard.counters)
            with pytest.raises(UnsafeCommandError, match="never sent to the actuator"):
                env.step(bad)
            assert env.state is AdapterState.CONFIGURED  # stopped: zero, DISARM
            assert env.guard.counters == counters
        finally:
            env.close()
        emu.stop()
        commands = [r.get("command") for r in emu.records()
                    if r["ev"] == "rx" and r["type"] == "FORCE_COMMAND"]
        assert commands == [env.calibration.motor_command(2.0)] * 5 + [0]
        assert emu.stats()["rx_errors"] == 0
    finally:
        emu.stop()
