"""The hardware adapter (envs/hardware/adapter.py) against the device emulator.

Every test talks to a real ``ftsmc rig-emulator`` child process over a real pseudo-terminal with
pyserial; what reached the device is read back from the emulator's record of the frames it
accepted. Properties: options validated before the port is opened, handshake checks, the
lifecycle, shadow runs (``arm=False``) that never arm, non-finite commands that never reach the
wire, zero force + DISARM as the last frames on every way out (normal end, exception in the
controller or a sink, SIGTERM, Ctrl-C), latched faults, lost link, encoder plausibility, exact
counts of injected late cycles, missed cycles and rejected frames, statistics in the MCAP log.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from conftest import default_sigint

import ftsmc.envs
from ftsmc.controller import Controller
from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.envs.emulator.stops import IMPULSE_US
from ftsmc.envs.hardware import (
    REFERENCE_CALIBRATION,
    AdapterState,
    DeviceFaultError,
    FaultLatchedError,
    HandshakeError,
    HardwareCartPendulum,
    LinkLostError,
)
from ftsmc.envs.hardware.session import device_limits
from ftsmc.envs.hardware.transport import open_pty_pair
from ftsmc.envs.safety import UnsafeCommandError
from ftsmc.errors import ConfigError
from ftsmc.experiment import runner
from ftsmc.references import make_reference


@pytest.fixture
def rig(tmp_path, request):
    """``(emulator, make)``: an emulator child process (options by indirect parametrisation)
    and ``make(**options)``, which builds adapters on it with the matching calibration."""
    param = {"lockstep": True, **getattr(request, "param", {})}
    emu = EmulatorProcess(tmp_path / "rig", EmulatorOptions(**param))
    emu.start()
    made: list[HardwareCartPendulum] = []

    def make(**options) -> HardwareCartPendulum:
        options.setdefault("calibration", emu.options.calibration_dict())
        options.setdefault("arm", True)
        options.setdefault("rest_hold_s", 0.05)
        # The emulator runs in lockstep (its clock advances per command while armed), so no
        # host stall trips its watchdog; the link time-out only has to outlast one.
        options.setdefault("link_timeout_s", 5.0 if param["lockstep"] else 0.25)
        env = ftsmc.envs.make("hardware", port=emu.link, **options)
        made.append(env)
        return env

    try:
        yield emu, make
    finally:
        for env in made:
            env.close()
        emu.stop()


def host_frames(emu: EmulatorProcess) -> list[tuple]:
    """``(type, command or None)`` of every host frame the device accepted, in order.

    Stops the emulator first: its record is written by a thread and flushed every 0.1 s, so on
    a loaded machine the last frames of a running emulator may not be in the file yet."""
    emu.stop()
    return [(r["type"], r.get("command")) for r in emu.records() if r["ev"] == "rx"]


def ends_with_zero_then_disarm(frames: list[tuple]) -> bool:
    commands = [i for i, f in enumerate(frames) if f[0] == "FORCE_COMMAND"]
    last = commands[-1]
    return frames[last] == ("FORCE_COMMAND", 0) and ("DISARM", None) in frames[last + 1:]


class Push(Controller):
    """A constant force that raises after ``fail_after`` steps (a controller bug)."""

    name = "push"

    def __init__(self, dt: float, force_n: float, fail_after: int | None = None):
        super().__init__(dt)
        self.force_n, self.fail_after, self.k = force_n, fail_after, 0

    def reset(self):
        self.k = 0

    def compute(self, t, x1, x2, r, r_dot, r_ddot):
        self.k += 1
        if self.fail_after is not None and self.k > self.fail_after:
            raise ZeroDivisionError("controller bug")
        return self.force_n

    def internals(self):
        return ()


def run(env, controller, duration_s, **kwargs):
    return runner.run_closed_loop(env, controller, make_reference("constant"),
                                  state_keys=("theta", "theta_dot"), duration_s=duration_s,
                                  **kwargs)


# -- options and handshake -----------------------------------------------------------------


@pytest.mark.parametrize(("options", "message"), [
    ({"control_timestep_s": 2e-4}, r"control_timestep_s must satisfy a whole number of "
                                   r"microseconds in \[500, 10000\] us"),
    ({"control_timestep_s": 1.0005e-3}, r"control_timestep_s must satisfy a whole number"),
    ({"force_limit_n": 25.0}, r"force_limit_n must satisfy 0 < force_limit_n <= 20, got 25.0"),
    ({"soft_rail_limit_m": 0.5}, r"soft_rail_limit_m must satisfy soft_rail_limit_m < "
                                 r"calibration limits.end_stop_m = 0.47 m, got 0.5"),
    ({"initial": "sideways"}, r"initial must satisfy one of .hanging., .upright., "
                              r".current., got .sideways."),
    ({"arm": True}, r"calibration must satisfy given when arm=True"),
    ({"arm": "yes"}, r"arm must satisfy true or false, got .yes."),
    ({"watchdog_timeout_s": 1e-3}, r"watchdog_timeout_s must satisfy 0.002 <= "
                                   r"watchdog_timeout_s <= 1, got 0.001"),
])
def test_options_are_validated_before_the_port_is_opened(options, message):
    with pytest.raises(ConfigError, match=message):
        ftsmc.envs.make("hardware", port="/nonexistent/port", **options)


def test_every_hardware_stop_is_a_run_stop_with_its_cause():
    from ftsmc import errors
    from ftsmc.envs.hardware import DeviceRefusedError, HandshakeError
    from ftsmc.envs.hardware.homing import InitialStateNotReached

    for cls in (LinkLostError, FaultLatchedError, HandshakeError, DeviceFaultError,
                InitialStateNotReached):
        assert issubclass(cls, errors.HardwareError) and issubclass(cls, errors.RunStoppedError)
        assert cls("link lost: x").cause == "link lost: x"
    refused = DeviceRefusedError("ARM refused: END_STOP_ACTIVE", 5, 1)
    assert isinstance(refused, errors.HardwareError) and refused.cause.startswith("ARM refused")
    assert (refused.code, refused.detail) == (5, 1)


def test_a_port_without_a_device_is_a_handshake_error(tmp_path):
    with pytest.raises(HandshakeError, match=r"cannot open '/nonexistent/port'"):
        ftsmc.envs.make("hardware", port="/nonexistent/port")
    with open_pty_pair(tmp_path / "silent") as pty:  # a line nobody answers on
        t0 = time.monotonic()
        with pytest.raises(HandshakeError, match=r"no DEVICE_INFO from .* after 3 HELLOs of 50 "
                                                 r"ms"):
            ftsmc.envs.make("hardware", port=pty.link, handshake_retries=3,
                            handshake_timeout_s=0.05)
        assert time.monotonic() - t0 >= 3 * 0.05


@pytest.mark.parametrize("rig", [{"pole_counts_per_rev": 2048}], indirect=True)
def test_calibration_of_another_rig_is_refused(rig):
    emu, make = rig
    cal = emu.options.calibration_dict(pole_encoder__counts_per_rev=4096)
    with pytest.raises(HandshakeError, match=r"pole encoder: device has 2048 counts/rev, the "
                                             r"calibration 4096"):
        make(calibration=cal)
    cal = emu.options.calibration_dict(device__id=0x1234)
    with pytest.raises(HandshakeError, match=r"device_id 0x5eed0001 is not the calibrated rig "
                                             r"0x00001234"):
        make(calibration=cal)
    assert not any(f[0] in ("ARM", "CONFIGURE") for f in host_frames(emu))


# -- lifecycle ------------------------------------------------------------------------------


def test_shadow_run_never_arms_and_never_sends_a_command(rig):
    emu, make = rig
    # Not armed, the emulator runs on the wall clock (lockstep holds only while armed): the
    # deadline budget, which a loaded machine could break, is opened so the test is logic only,
    # and the duration is long: a slow host answers newer reports, 10 steps may span seconds.
    env = make(arm=False, calibration=None, duration_s=60.0, deadline_missed_max=10**6,
               deadline_late_max_fraction=1.0)
    assert env.state is AdapterState.CONFIGURED
    with pytest.warns(UserWarning, match="shadow run"):
        ts = env.reset()
    steps = [env.step(np.array([3.0])) for _ in range(10)]
    assert [s.step_type for s in steps] == [1] * 10
    assert env.state is AdapterState.CONFIGURED and env.diagnostics()["armed"] == 0.0
    assert env.run_statistics()["hw_commands_sent"] == 0
    assert float(ts.observation["theta"]) == math.pi  # the reference rig hangs at power-up
    env.close()
    assert {f[0] for f in host_frames(emu)} == {"HELLO", "CONFIGURE"}


def test_lifecycle_of_a_run_and_zero_then_disarm_at_its_end(rig):
    emu, make = rig
    env = make(duration_s=0.1)
    result = run(env, Push(env.control_timestep(), 1.0), 0.2)
    stats = env.run_statistics()
    assert result.stop_reason == "duration reached" and len(result.data) == stats["hw_cycles"]
    # every 1 ms tick of the 0.1 s run was answered or counted as missed
    assert stats["hw_cycles"] + stats["hw_missed_cycles"] == round(env.time * 1e3) >= 100
    assert env.lifecycle.path() == ["disconnected", "configured", "armed", "running",
                                    "configured"]
    env.close()
    assert env.state is AdapterState.DISCONNECTED
    frames = host_frames(emu)
    assert ends_with_zero_then_disarm(frames)
    assert frames.count(("FORCE_COMMAND", env.calibration.motor_command(1.0))) == len(result.data)


@pytest.mark.parametrize("rig", [{"x0_m": 0.2}], indirect=True)
def test_reset_centres_the_cart_and_waits_for_the_pendulum_to_hang_at_rest(rig):
    """Powered up 0.2 m off centre (the calibration says so): reset() drives the cart to the
    centre with the homing loop, damps the swing it causes, and returns once both are at rest."""
    emu, make = rig
    env = make(rest_hold_s=1.5)
    ts = env.reset()
    obs = {k: float(v) for k, v in ts.observation.items()}
    assert abs(obs["x"]) <= 0.005 and abs(obs["theta"] - math.pi) <= 0.01
    assert env.time == 0.0 and env.state is AdapterState.RUNNING
    # at rest indeed: with zero force for the next 0.5 s nothing moves beyond the tolerances
    theta, x = [], []
    for _ in range(500):
        o = env.step(np.zeros(1)).observation
        theta.append(float(o["theta"]))
        x.append(float(o["x"]))
    assert np.max(np.abs(np.array(theta) - math.pi)) <= 0.015
    assert np.max(np.abs(x)) <= 0.006
    commands = [c for t, c in host_frames(emu) if t == "FORCE_COMMAND"]
    assert max(commands) > 0 and min(commands) < 0  # it did drive (and brake) the cart
    assert max(abs(c) for c in commands) <= env.calibration.motor_command(5.0)  # homing limit


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_command_never_reaches_the_wire(rig, bad):
    emu, make = rig
    env = make(initial="current")
    env.reset()
    for _ in range(5):
        env.step(np.array([2.0]))
    with pytest.raises(UnsafeCommandError):
        env.step(np.array([bad]))
    assert env.state is AdapterState.CONFIGURED  # stopped: zero, DISARM
    env.close()
    emu.stop()
    commands = [c for t, c in host_frames(emu) if t == "FORCE_COMMAND"]
    assert commands == [env.calibration.motor_command(2.0)] * 5 + [0]
    assert emu.stats()["rx_errors"] == 0  # nothing malformed was sent either


def test_nonfinite_stop_mode_ends_the_run_with_zero(rig):
    emu, make = rig
    env = make(initial="current", nonfinite="stop")
    env.reset()
    env.step(np.array([2.0]))
    ts = env.step(np.array([math.nan]))
    assert ts.last() and env.stop_reason.startswith("safe stop: non-finite force command")
    assert env.state is AdapterState.CONFIGURED
    assert ends_with_zero_then_disarm(host_frames(emu))


class FailingSink:
    def __init__(self, fail_at: int):
        self.fail_at, self.rows = fail_at, 0

    def start(self, fields, run_info):
        pass

    def log_row(self, row):
        self.rows += 1
        if self.rows == self.fail_at:
            raise OSError("disk full")

    def log_event(self, t, kind, detail):
        pass

    def finish(self, metrics):
        pass


@pytest.mark.parametrize("failure", ["controller", "sink"])
def test_exception_leaves_zero_and_disarm_as_the_last_frames(rig, failure):
    emu, make = rig
    env = make(initial="current")
    controller = Push(env.control_timestep(), 1.5, fail_after=40 if failure == "controller"
                      else None)
    sinks = [FailingSink(40)] if failure == "sink" else []
    with pytest.raises((ZeroDivisionError, OSError)), env:
        run(env, controller, 1.0, sinks=sinks)
    assert env.state is AdapterState.DISCONNECTED
    emu.stop()
    frames = host_frames(emu)
    assert ends_with_zero_then_disarm(frames)
    assert frames.count(("FORCE_COMMAND", env.calibration.motor_command(1.5))) >= 39
    assert not any(e["ev"] == "fault" for e in emu.records())  # before any watchdog trip


CHILD = textwrap.dedent("""
    import sys, numpy as np, ftsmc.envs
    from ftsmc.envs.emulator import EmulatorOptions
    env = ftsmc.envs.make("hardware", port=sys.argv[1], arm=True, initial="current",
                    calibration=EmulatorOptions().calibration_dict())
    def loop():
        ts = env.reset()
        steps = 0
        while True:  # +-0.8 N keeps the cart near the centre, far from the end stops
            ts = env.step(np.array([0.8 if ts.observation["x"] < 0.02 else -0.8]))
            steps += 1
            if steps == 200:  # counted, not timed: a descheduled child is only slower
                print("running", flush=True)
    if sys.argv[2] == "with":
        with env:
            loop()
    else:
        loop()  # no with block: the atexit hook stops the motor
""")


@pytest.mark.parametrize(("sig", "style"), [(signal.SIGTERM, "with"), (signal.SIGINT, "with"),
                                            (signal.SIGTERM, "bare")])
def test_signal_stops_the_motor_before_the_process_ends(rig, sig, style):
    emu, _ = rig
    child = subprocess.Popen([sys.executable, "-c", CHILD, emu.link, style],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             preexec_fn=default_sigint)
    try:
        assert child.stdout.readline().strip() == "running"  # 200 commands sent
        child.send_signal(sig)
        _, err = child.communicate(timeout=60)  # a child beside busy loops exits slowly
    finally:
        if child.poll() is None:
            child.kill()
            child.communicate()
    if sig == signal.SIGTERM:
        assert child.returncode == 143 and err == ""  # SignalExit(128 + 15): a clean exit
    else:
        assert child.returncode != 0 and err.rstrip().endswith("KeyboardInterrupt")
    emu.stop()
    frames = host_frames(emu)
    assert ends_with_zero_then_disarm(frames)
    pushes = {("FORCE_COMMAND", REFERENCE_CALIBRATION.motor_command(f)) for f in (0.8, -0.8)}
    assert sum(frame in pushes for frame in frames) >= 200  # each of the child's commands


# -- faults ---------------------------------------------------------------------------------


@pytest.mark.realtime
@pytest.mark.parametrize("rig", [{"lockstep": False}], indirect=True)
def test_device_watchdog_fault_latches_until_cleared_and_rearming_starts_from_zero(rig):
    # Real time: the host stalls for 5 watchdog periods. The 100 ms watchdog is longer than the
    # longest stall measured on the loaded 2-core machine in the 20 steps before (87 ms in 10 s
    # of 1 ms sleeps at load average 9, docs/hardware.md), so only the stall trips it.
    emu, make = rig
    env = make(initial="current", rate_limit_n_per_s=100.0,  # 0.1 N per 1 ms period
               watchdog_timeout_s=0.1)
    env.reset()
    for _ in range(20):
        env.step(np.array([1.0]))  # ramps to 1 N
    time.sleep(0.5)
    ts = env.step(np.array([1.0]))
    while not ts.last():
        ts = env.step(np.array([1.0]))
    assert env.stop_reason == "device fault: WATCHDOG"
    assert isinstance(env.stop_error, DeviceFaultError)
    assert env.stop_error.cause == "device fault: WATCHDOG"
    assert env.state is AdapterState.FAULT and env.run_statistics()["hw_faults"] == 1
    with pytest.raises(FaultLatchedError, match=r"fault latched \(device fault: WATCHDOG\)"):
        env.reset()
    env.clear_faults()
    assert env.state is AdapterState.CONFIGURED and env.faults == []
    env.reset()
    assert env.state is AdapterState.RUNNING
    env.step(np.array([1.0]))
    # The ramp starts again from 0: checked on what the device received (below), not on the
    # echo in the next report, which under load may have left the device before the command
    # arrived (the emulator runs in real time here).
    emu.stop()
    events = emu.records()
    assert [e["fault"] for e in events if e["ev"] == "fault"] == ["WATCHDOG"]
    arm = max(i for i, e in enumerate(events) if e.get("type") == "ARM")
    first = next(e for e in events[arm:] if e.get("type") == "FORCE_COMMAND")
    assert first["command"] == env.calibration.motor_command(0.1)


def test_lost_link_raises_and_latches(rig):
    emu, make = rig
    env = make(initial="current", link_timeout_s=0.02)
    env.reset()
    for _ in range(20):
        env.step(np.array([0.5]))
    emu.kill()  # the cable is pulled
    with pytest.raises(LinkLostError, match=r"link lost"):
        for _ in range(1000):
            env.step(np.array([0.5]))
    assert env.state is AdapterState.FAULT
    with pytest.raises(FaultLatchedError, match=r"link lost"):
        env.reset()
    env.close()
    assert env.state is AdapterState.DISCONNECTED


@pytest.mark.parametrize("rig", [{"encoder_glitch_rate": 0.02, "encoder_glitch_counts": 2000,
                                  "seed": 1}], indirect=True)
def test_encoder_glitch_is_caught_by_the_plausibility_check(rig):
    emu, make = rig
    env = make(initial="current")
    env.reset()
    ts = env.step(np.array([0.0]))
    for _ in range(2000):
        if ts.last():
            break
        ts = env.step(np.array([0.0]))
    assert ts.last() and env.stop_reason.startswith("pole encoder jumped")
    assert "rad/s): glitch" in env.stop_reason and env.state is AdapterState.FAULT


@pytest.mark.parametrize("rig", [{"stuck_sensor": "cart"}, {"stuck_sensor": "pole"},
                                 {"stuck_sensor": "none"}], indirect=True,
                         ids=["cart", "pole", "none"])
def test_a_stuck_encoder_is_caught_by_force_against_motion(rig):
    """5 N pushes the cart from rest: a frozen cart encoder (no count in 0.25 s of 5 N) or a
    frozen pole encoder (no count while the cart's velocity changes by more than 0.3 m/s)
    latches a fault within the window; with both encoders working the run completes.

    The device's own pole check (protocol 2.0) needs no full window: it latches as soon as the
    cart's velocity has changed by its ``dv`` with the pole count standing, which 5 N on the
    cart cannot do faster than ``dv / (5 N / cart mass)``."""
    emu, make = rig
    env = make(initial="current", duration_s=0.3)
    result = run(env, Push(env.control_timestep(), 5.0), 0.4)
    stuck = emu.options.stuck_sensor
    if stuck == "none":
        assert result.stop_reason == "duration reached" and env.faults == []
        return
    # Caught by the host's check or, in the same window, by the device's own (protocol 2.0)
    device_code = f"device fault: {stuck.upper()}_ENCODER_STUCK"
    assert result.stop_reason.startswith(f"{stuck} encoder stuck or disconnected") or \
        result.stop_reason == device_code, result.stop_reason
    assert env.state is AdapterState.FAULT and env.run_statistics()["hw_faults"] == 1
    assert isinstance(env.stop_error, DeviceFaultError)
    end_us = round(env.diagnostics()["device_time_s"] * 1e6)
    frames = host_frames(emu)  # stops the emulator
    (frozen,) = [e["tick_us"] for e in emu.records() if e["ev"] == "inject"]
    if stuck == "pole" and result.stop_reason == device_code:
        _, _, brake, decel, window_us, stuck_command = device_limits(env.options)
        dv_m_s = window_us * 1e-6 * decel * stuck_command / brake \
            / env.options.calibration.cart_counts_per_m
        fastest_s = dv_m_s / (5.0 / emu.options.cart_mass_kg)
        assert fastest_s <= env.time <= 0.27, (env.time, fastest_s)
    elif stuck == "cart" and result.stop_reason == device_code:
        # The device's impulse check: 5 N is 1 N above stuck_command's 4 N, and that excess must
        # add up to 4 N held for IMPULSE_US: 0.2 s after the push began, in device time.
        stuck_n = env.options.stuck_force_n
        expected_s = stuck_n * IMPULSE_US * 1e-6 / (5.0 - stuck_n)
        # In device time (the host's clock may run behind the emulator's on a loaded machine):
        # from the freeze, which the push starts with (at or one tick before it). In whole
        # microseconds, as the device counts: 0.2 s computes as 0.19999999999999998 s, and a
        # stop exactly 3 ticks late (203000 us, seen beside a busy loop) fell outside by that.
        expected_us = round(expected_s * 1e6)
        assert expected_us - 1_000 <= end_us - frozen <= expected_us + 3_000, \
            (end_us - frozen, expected_s, env.time)
    else:
        # The host's check: one window of device time after the encoder froze (at the first
        # ARM; the emulator's tick schedule may lag its ARM on a loaded machine, so the record
        # says when), whatever the host's scheduling. The cart's starts with the push (at or
        # one tick before the freeze); the pole's judges a full window of reports, which may
        # begin with the ARM's first reports, a few ticks before the freeze.
        assert (249_000 if stuck == "cart" else 240_000) <= end_us - frozen <= 252_000
    assert ends_with_zero_then_disarm(frames)


@pytest.mark.parametrize("action", [np.array([19j]), np.array([15 + 15j]), 19j],
                         ids=["array-19j", "array-15+15j", "complex"])
def test_a_complex_action_never_reaches_the_device(rig, action):
    emu, make = rig
    env = make(initial="current")
    env.reset()
    env.step(np.array([0.0]))
    try:
        env.step(action)
    except (ConfigError, UnsafeCommandError, TypeError, ValueError):
        pass  # refused: what matters is what the device received
    emu.stop()
    commands = [c for t, c in host_frames(emu) if t == "FORCE_COMMAND"]
    assert commands and all(c == 0 for c in commands)


# -- real-time figures ----------------------------------------------------------------------


@pytest.mark.parametrize("rig", [{"drop_rate": 0.02, "corrupt_rate": 0.01, "truncate_rate": 0.01,
                                  "extend_rate": 0.01, "seed": 11}], indirect=True)
def test_lost_and_rejected_reports_equal_the_injections_in_lockstep(rig):
    """Lockstep: every dropped or damaged report is a lost report (and a missed cycle), every
    damaged one a rejected frame, exactly, on any machine load."""
    emu, make = rig
    env = make(initial="current", duration_s=1.0)
    run(env, Push(env.control_timestep(), 0.0), 1.5)
    stats = env.run_statistics()
    end_us = round(env.diagnostics()["device_time_s"] * 1e6)
    start_us = end_us - round(env.time * 1e6)
    emu.stop()
    injected = [e for e in emu.records() if e["ev"] == "inject"
                and start_us < e["tick_us"] <= end_us]
    damaged = [e for e in injected if e["kind"] in ("corrupt", "truncate", "extend")]
    dropped = [e for e in injected if e["kind"] == "drop"]
    assert len(damaged) > 10 and len(dropped) > 10
    assert stats["hw_reports_lost"] == len(damaged) + len(dropped)
    assert stats["hw_frames_rejected"] == len(damaged)
    assert stats["hw_skipped_reports"] == 0  # the device waits for every answer
    assert stats["hw_missed_cycles"] == stats["hw_reports_lost"]
    assert stats["hw_cycles"] + stats["hw_missed_cycles"] == round(env.time / 1e-3)


@pytest.mark.realtime
@pytest.mark.parametrize("rig", [{"late_host_every": 20, "late_host_s": 0.0035, "drop_rate": 0.02,
                                  "corrupt_rate": 0.01, "truncate_rate": 0.01,
                                  "extend_rate": 0.01, "seed": 11, "lockstep": False}],
                         indirect=True)
def test_injected_late_missed_and_rejected_cycles_are_counted_exactly(rig):
    """5 ms period, late threshold 2.5 ms: every 20th armed report held back 3.5 ms, 2 % dropped,
    3 % damaged. Every injected late cycle is counted, lost reports and rejected frames equal the
    injections within the run's window. A loaded machine adds late cycles and skipped reports of
    its own: they are counted as well (and listed by ``env.late_cycles``), never hidden."""
    emu, make = rig
    # The injections break the deadline budget (more than 10 % of a second late or missed):
    # this test counts them over the whole run, so the budget is opened wide.
    env = make(initial="current", control_timestep_s=0.005, duration_s=1.5,
               deadline_missed_max=1000, deadline_late_max_fraction=1.0)
    result = run(env, Push(0.005, 0.0), 2.0)
    assert result.stop_reason == "duration reached"
    stats = env.run_statistics()
    # the run's window on the device clock: from its first report to its last
    end_us = round(env.diagnostics()["device_time_s"] * 1e6)
    start_us = end_us - round(env.time * 1e6)
    emu.stop()
    injected = [e for e in emu.records() if e["ev"] == "inject"]

    def within(*kinds):
        return sorted(e["tick_us"] for e in injected if e["kind"] in kinds
                      and start_us < e["tick_us"] <= end_us)

    late = env.late_cycles
    late_ticks = {round(t * 1e6) + start_us for t, _, _ in late}
    # A held-back report that was also dropped or damaged never reached the host (it is a lost
    # report), and the run's last report is answered by no command.
    held_back = sorted(set(within("late_host")) - set(within("drop", "corrupt", "truncate",
                                                             "extend")) - {end_us})
    # None uncounted: each is a late cycle, or (a host stalled past the next report's arrival)
    # a skipped report, which counts as a missed cycle.
    not_late = set(held_back) - late_ticks
    assert len(held_back) >= 10 and len(not_late) <= stats["hw_skipped_reports"]
    assert stats["hw_late_cycles"] == len(late) == len(late_ticks)
    assert all(response_us > 2500 for _, _, response_us in late)
    assert stats["hw_reports_lost"] == len(within("drop", "corrupt", "truncate", "extend")) > 0
    assert stats["hw_missed_cycles"] == stats["hw_reports_lost"] + stats["hw_skipped_reports"]
    assert stats["hw_frames_rejected"] == len(within("corrupt", "truncate", "extend"))
    own = len(late_ticks - set(held_back))
    if own == 0 and not not_late:  # a quiet machine: the count is exactly the injected one
        assert stats["hw_late_cycles"] == len(held_back)
    print(f"late: {len(held_back)} injected, {own} of the machine's own; skipped "
          f"{stats['hw_skipped_reports']:.0f}")


def test_run_statistics_are_logged_to_mcap(rig, tmp_path):
    from ftsmc.io import RunInfo
    from ftsmc.io.mcap_log import McapSink, info

    emu, make = rig
    env = make(initial="current", duration_s=0.3)
    path = tmp_path / "run.mcap"
    result = run(env, Push(env.control_timestep(), 0.5), 0.3, sinks=[McapSink(path)],
                 run_info=RunInfo("hardware-push"),
                 summary_extras=lambda r, e: e.run_statistics())
    metrics = info(path)["metadata"]["metrics"]
    for key in ("hw_jitter_p50_us", "hw_jitter_p99_us", "hw_jitter_max_us", "hw_late_cycles",
                "hw_missed_cycles", "hw_command_success_rate", "hw_faults"):
        assert float(metrics[key]) == pytest.approx(result.summary[key], nan_ok=True)
    assert float(metrics["hw_cycles"]) == len(result.data)
    # every tick of the 0.3 s run was either answered or missed
    assert result.summary["hw_cycles"] + result.summary["hw_missed_cycles"] == \
        round(env.time / env.control_timestep()) >= 300
