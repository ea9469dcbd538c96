"""The device's own stops (docs/protocol.md section 8.6, docs/hardware-stops.md).

The emulator runs as a child process on a real pty; the tests are the host (the real
SerialTransport and codec, the ``Host`` of test_emulator.py) or the real adapter. Lockstep:
while armed the device clock advances one tick per command, so the drive toward the hard stop is
the same in every run; a stop leaves ARMED, so the braking runs in real time on the device clock
(each tick at its own instant, whatever the scheduling). The figures come from the emulator's
record (the true cart position and speed when the stop began and ended).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from test_emulator import LIMITS, SESSION, Host

from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.envs.emulator.stops import (
    IMPULSE_US,
    MOTION_STAND_US,
    REST_HOLD_US,
    Brake,
    BrakeSettings,
    CartVelocity,
    EncoderWatch,
    predicted_stop,
)
from ftsmc.envs.hardware.protocol import (
    Arm,
    Configure,
    DeviceState,
    Disarm,
    FaultFlag,
    ForceCommand,
    Hello,
    Nack,
    NackCode,
    StateReport,
)

HARD_STOP_M = 0.5
END_STOP_M = 0.47
FULL = round(20 / 25 * 32767)  # 20 N, the host's command limit
DECEL = LIMITS["brake_decel_counts_s2"]
COUNTS_PER_M = LIMITS["position_max_counts"] / 0.47


# --------------------------------------------------------------------------------------------
# The arithmetic (envs/emulator/stops.py)
# --------------------------------------------------------------------------------------------


def test_velocity_is_the_finite_difference_over_4_ms():
    est = CartVelocity()
    values = [est.update(1000 * k, 3 * k) for k in range(20)]  # 3 counts per 1 ms tick
    assert values[0] == 0.0 and all(v == pytest.approx(3000.0) for v in values[1:])
    est.update(20_000, 3 * 19)  # the cart stops: the 4 ms window forgets the motion in 4 ticks
    for k in range(21, 25):
        est.update(1000 * k, 3 * 19)
    assert est.value == 0.0


def test_brake_law_saturates_against_the_motion_and_ends_at_rest_or_timeout():
    b = Brake(BrakeSettings(brake_command=20_000, brake_decel_counts_s2=DECEL), 0, 1e5, "test")
    v_lin = DECEL * 0.025
    assert b.command(2 * v_lin) == -20_000 and b.command(-2 * v_lin) == 20_000
    assert b.command(v_lin / 2) == -10_000 and b.command(0.0) == 0
    # 0.25 s plus twice the time to stop from 1e5 counts/s, in whole microseconds (truncated)
    assert b.timeout_us == int(250_000 + 2e6 * 1e5 / DECEL)
    assert Brake(BrakeSettings(20_000, DECEL), 0, 1e8, "test").timeout_us == 3_000_000
    t = 0
    while b.finished(t, 0.0) is None:  # at rest from t = 0
        t += 1000
    assert t == REST_HOLD_US
    moving = Brake(BrakeSettings(20_000, DECEL), 0, 1e5, "test")
    t = 0
    while (how := moving.finished(t, 1e4)) is None:
        t += 1000
    # ends at the first 1 ms tick at or after the time-out, not one tick later
    assert how == "timeout" and t - 1000 < moving.timeout_us <= t
    assert predicted_stop(100, 2 * DECEL, DECEL) == 100 + 2 * DECEL


def test_stuck_cart_under_load_takes_one_window():
    w = EncoderWatch(250_000, 5243, 26214, DECEL)
    found = [w.update(1000 * k, 0, 7, 6000, 0.0) for k in range(300)]
    assert found.index("cart_load") == 250  # 250 ticks of 1 ms with 6000 >= 5243, no count


def pole_reversals(counts: np.ndarray, hysteresis: int = 3) -> list[int]:
    """Sample indices at which ``counts`` has moved back ``hysteresis`` from its extreme."""
    out, extreme, direction = [], int(counts[0]), 0
    for k, c in enumerate(int(c) for c in counts):
        if direction == 0:
            if abs(c - extreme) >= hysteresis:
                direction, extreme = (1 if c > extreme else -1), c
        elif (c - extreme) * direction > 0:
            extreme = c
        elif abs(c - extreme) >= hysteresis:
            direction, extreme = -direction, c
            out.append(k)
    return out


def test_stuck_cart_while_balancing_needs_pole_reversals():
    """The pole turns back and forth (as balanced upright) while the cart count stands: caught
    once the cart has stood for a window; a free pendulum (reversing every 0.58 s) on a still
    cart is never taken for it."""
    w = EncoderWatch(250_000, 5243, 26214, DECEL)
    t = np.arange(600) * 1000
    balanced = np.round(10 * np.sin(2 * np.pi * 3.0 * t * 1e-6)).astype(int)  # 3 Hz, +-10
    found = [w.update(int(tk), int(p), 42, 300, 0.0) for tk, p in zip(t, balanced, strict=True)]
    # The 3 Hz pole turns back (3 counts from its extreme) at 122 ms and 289 ms: the cart has
    # stood a window at 250 ms, but the second reversal in it comes only at 289 ms.
    reversals = pole_reversals(balanced)
    assert reversals[:2] == [122, 289]
    assert found.index("cart_balance") == max(250, reversals[1])
    # the same pole with the cart count moving at every tick is never a stuck cart
    w = EncoderWatch(250_000, 5243, 26214, DECEL)
    assert all(w.update(int(tk), int(p), k, 300, 0.0) is None
               for k, (tk, p) in enumerate(zip(t, balanced, strict=True)))
    w = EncoderWatch(250_000, 5243, 26214, DECEL)
    long = np.arange(3000) * 1000  # a hanging swing of 0.09 rad for 3 s
    free = np.round(60 * np.cos(2 * np.pi * long * 1e-6 / 1.16)).astype(int)
    assert all(w.update(int(tk), int(p), 42, 300, 0.0) is None
               for tk, p in zip(long, free, strict=True))


def test_stuck_pole_when_the_cart_velocity_changes_by_dv():
    w = EncoderWatch(250_000, 5243, 26214, DECEL)
    dv = 0.25 * DECEL * 5243 / 26214
    ramp = [w.update(1000 * k, 5, 10 * k, 20_000, 40.0 * k) for k in range(400)]
    assert ramp.index("pole") == int(dv // 40.0) + 1
    # A cart count that freezes at speed (the estimate falls to 0 in 4 ms) while the pole count
    # happens to stand is the cart's fault: never reported as a stuck pole, but as a cart that
    # froze in motion, MOTION_STAND_US after its last count (24,000 counts/s is above the motion
    # check's speed).
    w = EncoderWatch(250_000, 5243, 26214, DECEL)
    est = CartVelocity()
    found = []
    for k in range(60):
        cart = 24 * min(k, 30)  # 24 counts per 1 ms tick (24000 counts/s > dv), frozen at 30
        v = est.update(1000 * k, cart)
        found.append(w.update(1000 * k, min(k, 30), cart, 20_000, v))  # the pole stands at 30
    assert 24_000 > dv and est.value == 0.0 and "pole" not in found
    assert w.motion_speed < 24_000
    assert found.index("cart_motion") == 30 + MOTION_STAND_US // 1000
    assert found[:40] == [None] * 40


# --------------------------------------------------------------------------------------------
# Stops from top speed, over the wire
# --------------------------------------------------------------------------------------------


def stop_records(emu: EmulatorProcess) -> tuple[dict, dict, list[str]]:
    records = emu.records()
    stop = next(r for r in records if r["ev"] == "stop")
    end = next(r for r in records if r["ev"] == "stop_end")
    return stop, end, [r["fault"] for r in records if r["ev"] == "fault"]


def drive_to_trigger(host: Host, direction: int, margin_counts: int = 600) -> StateReport:
    """Full force toward the hard stop until the predicted stop is within ``margin_counts`` of
    the device's limit (the highest speed the limit lets the cart reach there)."""
    limit = host.limit_counts
    cmd = direction * FULL
    report = host.armed_report()
    counts = []
    for _ in range(3000):
        counts.append(report.cart_counts)
        v = (counts[-1] - counts[max(0, len(counts) - 5)]) / 0.004 if len(counts) > 4 else 0.0
        if direction * predicted_stop(report.cart_counts, v, DECEL) >= limit - margin_counts:
            return report
        host.send(ForceCommand, cmd)
        report = host.next_report()
        assert report.fault_flags == 0, report
    raise AssertionError("no trigger")


def wait_state(host: Host, state: DeviceState, timeout_s: float = 3.0) -> list[StateReport]:
    seen = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r = host.next_report()
        seen.append(r)
        if r.device_state == state:
            return seen
    raise AssertionError(f"no {state.name} report, last {seen[-1] if seen else None}")


def start(tmp_path, direction: int, **options) -> tuple[EmulatorProcess, Host]:
    emu = EmulatorProcess(tmp_path / f"rig{direction}",
                          EmulatorOptions(x0_m=-0.4 * direction, lockstep=True, **options)).start()
    host = Host(emu.link)
    # the host's limits (+-0.47 m) in counts from this power-up position (x0 = -0.4 direction)
    shift = round(0.4 * direction * COUNTS_PER_M)
    low, high = LIMITS["position_min_counts"] + shift, LIMITS["position_max_counts"] + shift
    host.open_session(position_min_counts=low, position_max_counts=high, watchdog_us=100_000)
    host.limit_counts = direction * (high if direction > 0 else low)
    host.arm()
    return emu, host


KINDS = ["disarm", "host-close", "hello", "command-range", "position-limit", "emulator-sigterm"]


@pytest.mark.parametrize("direction", [1, -1], ids=["toward+x", "toward-x"])
@pytest.mark.parametrize("kind", KINDS)
def test_every_stop_kind_brakes_before_the_hard_stop(tmp_path, kind, direction):
    emu, host = start(tmp_path, direction)
    drive_to_trigger(host, direction)
    if kind == "disarm":
        host.send(ForceCommand, 0)
        host.send(Disarm)
    elif kind == "host-close":
        host.close()
    elif kind == "hello":
        host.send(Hello)
    elif kind == "command-range":
        host.send(ForceCommand, FULL + 1)
    elif kind == "position-limit":
        for _ in range(200):
            host.send(ForceCommand, direction * FULL)
            if host.next_report().device_state != DeviceState.ARMED:
                break
    elif kind == "emulator-sigterm":
        emu.process.send_signal(signal.SIGTERM)
        emu.process.wait(10)
    if kind not in ("host-close", "emulator-sigterm", "hello"):
        wait_state(host, DeviceState.DISARMED)
    else:
        time.sleep(1.0)
    if kind != "host-close":
        host.close()
    emu.stop()
    stop, end, faults = stop_records(emu)
    expected = {"disarm": "DISARM", "host-close": "HOST_CLOSED", "hello": "HELLO",
                "command-range": "COMMAND_RANGE", "position-limit": "POSITION_LIMIT",
                "emulator-sigterm": "emulator shutdown"}[kind]
    assert stop["cause"] == expected
    assert abs(stop["v_m_s"]) > 2.0 and stop["v_m_s"] * direction > 0  # heading for the stop
    assert end["how"] == "rest" and abs(end["v_m_s"]) < 0.02
    assert end["max_abs_x_m"] < END_STOP_M < HARD_STOP_M  # never even reached the switch
    print(f"{kind} {direction:+d}: {abs(stop['v_m_s']):.2f} m/s at x = {stop['x_m']:+.3f} m, "
          f"stopped at {end['x_m']:+.3f} m in {end['duration_us'] / 1e3:.0f} ms, "
          f"{(HARD_STOP_M - end['max_abs_x_m']) * 1e3:.0f} mm before the hard stop; faults "
          f"{faults}")


def test_during_a_stop_commands_and_arm_are_refused_and_reports_go_on(tmp_path):
    emu, host = start(tmp_path, 1)
    drive_to_trigger(host, 1)
    host.send(Disarm)
    host.answers.clear()
    first = len(host.reports)
    rounds = 0
    while True:
        seq = host.send(ForceCommand, FULL)
        nack = host.answer(ForceCommand.TYPE, seq)
        assert isinstance(nack, Nack) and nack.error == NackCode.NOT_ARMED
        r = host.next_report()
        if r.device_state != DeviceState.STOPPING:
            break
        rounds += 1
        if rounds == 5:
            seq = host.send(Arm)
            answer = host.answer(Arm.TYPE, seq)
            assert (answer.error, answer.detail) == (NackCode.BAD_STATE, DeviceState.STOPPING)
    assert r.device_state == DeviceState.DISARMED and r.applied_command == 0
    # Every report the host received since the DISARM (next_report gives only the newest, and
    # in real time two may come in one read): STOPPING reports, then DISARMED ones.
    received = [m for _, m in host.reports[first:]]
    states = [m.device_state for m in received]
    n_stop = states.count(DeviceState.STOPPING)
    stopping = received[states.index(DeviceState.STOPPING):][:n_stop]
    assert all(s.device_state == DeviceState.STOPPING for s in stopping)
    assert len(stopping) >= 50  # the stop from 3 m/s lasts at least 0.1 s of reports
    times = [s.device_time_us for s in stopping + [received[first_after(received, stopping)]]]
    assert np.all(np.diff(times) == 1000)  # a report every tick, none dropped, to the end
    commands = np.array([s.applied_command for s in stopping])
    assert commands[0] == -FULL and np.all(commands <= 0) and np.all(np.abs(commands) <= FULL)
    host.close()
    emu.stop()
    assert emu.stats().get("tx_dropped_full", 0) == 0
    assert emu.stats().get("commands_applied", 0) == sum(
        1 for e in emu.records() if e["ev"] == "rx" and e.get("type") == "FORCE_COMMAND"
        and e["t_us"] < stop_records(emu)[0]["t_us"])  # none applied after the stop began


def first_after(reports: list[StateReport], run: list[StateReport]) -> int:
    """Index in ``reports`` of the report after the last of ``run``."""
    return next(i for i, m in enumerate(reports) if m is run[-1]) + 1


def test_a_stuck_cart_encoder_brakes_blind_then_coasts(tmp_path):
    """CART_ENCODER_STUCK found while ARMED: no velocity to brake on, so the device brakes open
    loop against its guess of the velocity (the estimate at the last count plus what the
    commands since would have added at the nominal acceleration, 2 * brake_decel), for the time
    that deceleration needs, then the motor goes off. The true cart keeps far less speed than
    it had at the fault."""
    emu = EmulatorProcess(tmp_path / "rig", EmulatorOptions(lockstep=True, stuck_sensor="cart",
                                                            stuck_after_s=0.0)).start()
    host = Host(emu.link)
    host.open_session()
    host.arm()
    host.armed_report()
    pushes = 0
    for _ in range(400):
        host.send(ForceCommand, 6000)
        pushes += 1
        r = host.next_report()
        if r.fault_flags:
            break
    assert r.fault_flags == FaultFlag.CART_ENCODER_STUCK
    blind = []
    while r.device_state == DeviceState.STOPPING:
        blind.append(r.applied_command)
        host.send(ForceCommand, 6000)  # refused while STOPPING: the brake goes on
        r = host.next_report()
    assert r.device_state == DeviceState.DISARMED and r.applied_command == 0
    assert blind and set(blind) == {-26214}  # brake_command (the command limit) against +x
    host.close()
    emu.stop()
    (fault,) = [e for e in emu.records() if e["ev"] == "fault"]
    (stop,) = [e for e in emu.records() if e["ev"] == "stop"]
    (end,) = [e for e in emu.records() if e["ev"] == "stop_end"]
    # The guess: the cart stood still at the freeze, then 6000 for every push until the fault
    guess = 2.0 * DECEL / 26214 * 6000 * (pushes - 1) * 1e-3
    assert stop["v_counts_s"] == pytest.approx(guess, rel=0.02)
    assert end["how"] == "blind" and end["duration_us"] == pytest.approx(
        1e6 * guess / (2 * DECEL), abs=1000)
    assert fault["v_m_s"] > 0.5 and abs(end["v_m_s"]) < 0.3 * fault["v_m_s"]


# --------------------------------------------------------------------------------------------
# Sessions, the strict watchdog, the link
# --------------------------------------------------------------------------------------------


def test_frames_of_another_session_are_dropped_counted_and_never_applied(tmp_path):
    emu = EmulatorProcess(tmp_path / "rig", EmulatorOptions(lockstep=True)).start()
    host = Host(emu.link)
    host.open_session()
    host.arm()
    host.armed_report()
    host.send(ForceCommand, 1000)
    r = host.next_report()
    assert (r.applied_command, r.foreign_frames) == (1000, 0)
    intruder_seqs = []
    for k in range(20):
        seq = host.seq.next()
        host.t.send(ForceCommand(seq, 20_000, session=SESSION + 1))  # another process
        intruder_seqs.append(seq)
        host.send(ForceCommand, 1000 + k)
        r = host.next_report()
        assert r.applied_command == 1000 + k and r.device_state == DeviceState.ARMED
    assert r.foreign_frames == 20
    nacks = [m for m in host.answers if isinstance(m, Nack)]
    assert [(n.rejected_seq, n.error) for n in nacks] == \
        [(s, NackCode.WRONG_SESSION) for s in intruder_seqs]
    host.session = SESSION + 7  # a new HELLO opens a new session and resets the count
    host.open_session()
    assert host.next_report().foreign_frames == 0
    host.close()
    emu.stop()
    assert emu.stats()["foreign_frames"] == 20


@pytest.mark.realtime
def test_the_watchdog_counts_the_emulators_own_stall(tmp_path):
    """Strict as firmware: the emulator frozen for 0.2 s (SIGSTOP) with a 0.1 s watchdog trips
    it, although the host kept answering every report it got; the record names the stall."""
    emu = EmulatorProcess(tmp_path / "rig", EmulatorOptions()).start()
    host = Host(emu.link)
    host.open_session(watchdog_us=100_000)
    host.arm()
    for _ in range(50):
        host.next_report()
        seq = host.send(ForceCommand, 0)
    # Stop it only once it has taken the last command: one still unread when SIGSTOP lands is
    # read first on SIGCONT and counts as fresh, and the stall then trips nothing (1 run in 6)
    for _ in range(100):
        if host.next_report().last_command_seq == seq:
            break
    os.kill(emu.pid, signal.SIGSTOP)
    time.sleep(0.2)
    os.kill(emu.pid, signal.SIGCONT)
    faults = 0
    for _ in range(100):
        r = host.next_report()
        host.send(ForceCommand, 0)
        faults |= r.fault_flags
        if faults:
            break
    host.close()
    emu.stop()
    trips = [e for e in emu.records() if e["ev"] == "fault" and e["fault"] == "WATCHDOG"]
    assert faults == FaultFlag.WATCHDOG and len(trips) == 1
    assert trips[0]["latency_us"] > 100_000 and trips[0]["own_stall_us"] >= 100_000


def test_the_link_is_removed_on_sigint_on_an_error_and_after_a_kill(tmp_path):
    emu = EmulatorProcess(tmp_path / "a").start()
    os.kill(emu.pid, signal.SIGINT)
    assert emu.process.wait(10) == 0 and not os.path.lexists(emu.link)
    emu.stop()
    emu = EmulatorProcess(tmp_path / "b").start()
    port = emu.port
    assert os.readlink(emu.link) == port
    emu.kill()  # SIGKILL: the child cannot remove it; EmulatorProcess does
    assert not os.path.lexists(emu.link)
    # an error inside the device (its record file cannot be created): exit 1, no link left
    link = tmp_path / "c"
    p = subprocess.run([sys.executable, "-m", "ftsmc.cli.main", "rig-emulator", "--link",
                        str(link), "--record", str(tmp_path / "no" / "such" / "dir")],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and "No such file" in p.stderr
    assert not os.path.lexists(link)


def test_configure_during_a_stop_is_kept_for_after_it(tmp_path):
    emu, host = start(tmp_path, 1)
    drive_to_trigger(host, 1)
    host.send(Hello)  # a host that restarted: the stop goes on ...
    seq = host.configure(watchdog_us=100_000, position_min_counts=-10**6,
                         position_max_counts=10**6)
    assert host.answer(Configure.TYPE, seq).__class__.__name__ == "Ack"
    reports = wait_state(host, DeviceState.DISARMED)  # ... and ends DISARMED, configured
    assert any(r.device_state == DeviceState.STOPPING for r in reports)
    host.close()
    emu.stop()
    assert stop_records(emu)[1]["how"] == "rest"


def test_a_cart_that_froze_in_motion_or_under_a_large_push_is_caught_at_once():
    """The motion check: a count that last changed at the motion speed and then stands for
    MOTION_STAND_US. The impulse check: the command's excess over stuck_command adds up to
    stuck_command * IMPULSE_US while the count stands (20 N against 4 N: 12.5 ms)."""
    w = EncoderWatch(250_000, 5243, 26214, DECEL, 26214)
    speed = int(w.motion_speed // 1000) + 1  # counts per 1 ms tick, just above it
    est = CartVelocity()
    found = [w.update(1000 * k, 0, speed * min(k, 20), 0, est.update(1000 * k, speed * min(k, 20)))
             for k in range(40)]
    assert found.index("cart_motion") == 20 + MOTION_STAND_US // 1000
    # ... below the motion speed a standing count is a cart that stopped: nothing
    w = EncoderWatch(250_000, 5243, 26214, DECEL, 26214)
    slow = int(w.motion_speed // 2000)
    est = CartVelocity()
    assert all(w.update(1000 * k, 0, slow * min(k, 20), 0,
                        est.update(1000 * k, slow * min(k, 20))) is None for k in range(200))
    # the impulse check: the full command (5 x stuck_command) from rest, the count standing
    w = EncoderWatch(250_000, 5243, 26214, DECEL, 26214)
    pushed = [w.update(1000 * k, 0, 7, 26214, 0.0) for k in range(40)]
    excess_per_tick = (26214 - 5243) * 1000
    assert pushed.index("cart_load") == -(-5243 * IMPULSE_US // excess_per_tick)
    # a command that alternates its sign each 10 ms never adds up (a cart in a tight dither)
    w = EncoderWatch(250_000, 5243, 26214, DECEL, 26214)
    dither = [w.update(1000 * k, 0, 7, 26214 if (k // 10) % 2 else -26214, 0.0)
              for k in range(200)]
    assert dither == [None] * 200
