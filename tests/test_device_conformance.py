"""One conformance suite, two device implementations: the Python emulator (``envs/emulator``)
and the C firmware (``firmware/``, its host build; the Cortex-M4 image in QEMU for the armed
swing-up), each on a real pty behind ``ftsmc rig-emulator --device ...``, each on the same
MuJoCo rig. The tests are the host (the real SerialTransport and codec, the ``Host`` of
test_emulator.py) and check ``docs/protocol.md`` section 8 from the wire. Lockstep (the
device clock advances one tick per command while armed) wherever the result would otherwise
depend on scheduling; the one real-time test is marked serial.

Where both implementations run the same commands in lockstep, their report streams must be
equal field for field: the strongest statement that the firmware is the emulator's twin.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from cobs import cobs
from test_emulator import LIMITS, SESSION, Host, wire

from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.envs.hardware.protocol import (
    PROTOCOL_MAJOR,
    PROTOCOL_MINOR,
    Ack,
    Arm,
    ClearFault,
    Configure,
    DeviceHeartbeat,
    DeviceState,
    Disarm,
    FaultFlag,
    ForceCommand,
    Heartbeat,
    Hello,
    Nack,
    NackCode,
    Switch,
    crc32c,
    encode_payload,
)

ROOT = Path(__file__).resolve().parents[1]
DEVICES = ("python", "firmware-host")


def build_firmware(target: str) -> None:
    """``make -C firmware TARGET`` (incremental; ``make test`` has run ``make firmware``)."""
    proc = subprocess.run(["make", "-s", "-C", str(ROOT / "firmware"), target],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"make -C firmware {target} failed (run `make firmware`):\n" \
        f"{proc.stdout[-2000:]}{proc.stderr[-2000:]}"


@pytest.fixture(scope="session")
def firmware_images() -> None:
    build_firmware("host")


@pytest.fixture(params=DEVICES)
def device(request, firmware_images) -> str:
    return request.param


def start(tmp_path, device: str, **changes) -> tuple[EmulatorProcess, Host]:
    emu = EmulatorProcess(tmp_path / f"rig-{device}", EmulatorOptions(device=device, **changes))
    emu.start()
    return emu, Host(emu.link)


@pytest.fixture
def lockstep(tmp_path, device):
    emu, host = start(tmp_path, device, lockstep=True)
    try:
        yield emu, host
    finally:
        host.close()
        emu.stop()


def test_the_firmware_refuses_the_injections_it_cannot_do():
    from ftsmc.errors import ConfigError

    for name, value in (("drop_rate", 0.1), ("corrupt_rate", 0.01), ("late_host_every", 10),
                        ("overrun_fault", True), ("drop_rx_rate", 0.5)):
        with pytest.raises(ConfigError, match=rf"emulator\.{name} must satisfy 0 or off with "
                                              r"device firmware-host"):
            EmulatorOptions(device="firmware-host", **{name: value})
    with pytest.raises(ConfigError, match=r"emulator\.device must satisfy one of"):
        EmulatorOptions(device="firmware")
    # the encoder injections are the rig's, so the firmware takes them
    assert EmulatorOptions(device="firmware-host", stuck_sensor="cart").stuck_sensor == "cart"


@pytest.mark.realtime  # wall-clock device ticks: run alone (serial)
def test_handshake_and_one_report_per_tick(tmp_path, device):
    emu, host = start(tmp_path, device)
    try:
        info = host.open_session()
        assert (info.protocol_major, info.protocol_minor, info.device_id, info.session) == \
            (PROTOCOL_MAJOR, PROTOCOL_MINOR, emu.options.device_id, SESSION)
        assert (info.pole_counts_per_rev, info.cart_counts_per_rev) == (4096, 2048)
        while len(host.reports) < 100:
            host.pump(0.05)
    finally:
        host.close()
        emu.stop()
    reports = [r for _, r in host.reports]
    assert np.all(np.diff([r.device_time_us for r in reports]) == 1000)
    assert np.all(np.diff([r.seq for r in reports]) == 1)
    assert {(r.pole_counts, r.cart_counts, r.applied_command, r.fault_flags, r.switches,
             r.device_state) for r in reports} == {(0, 0, 0, 0, 0, DeviceState.DISARMED)}


def test_configure_refusals_name_the_field(lockstep):
    emu, host = lockstep
    seq = host.configure(1000, 10_000, 1000)
    answer = host.answer(Configure.TYPE, seq)  # no session is open before a HELLO
    assert (answer.error, answer.detail) == (NackCode.WRONG_SESSION, 0)
    host.open_session()

    def raw_configure(period, watchdog, limit, pole=4096, cart=2048, **changes):
        f = {**LIMITS, "brake_command": min(limit, 1000), **changes}
        seq = host.seq.next()
        host.t.send_frame(wire(struct.pack(
            "<BHIIHIIiiHIIHI", 0x02, seq, period, watchdog, limit, pole, cart,
            *(f[k] for k in ("position_min_counts", "position_max_counts", "brake_command",
                             "brake_decel_counts_s2", "stuck_window_us", "stuck_command")),
            SESSION)))
        return host.answer(Configure.TYPE, seq)

    good = (1000, 10_000, 1000)
    cases = [((400, 10_000, 1000), {}, (NackCode.BAD_CONFIG, 1)),
             ((1000, 1500, 1000), {}, (NackCode.BAD_CONFIG, 2)),
             ((1000, 10_000, 30_000), {}, (NackCode.BAD_CONFIG, 3)),
             ((1000, 10_000, 1000, 1024), {}, (NackCode.CONFIG_MISMATCH, 4096)),
             ((1000, 10_000, 1000, 4096, 1000), {}, (NackCode.CONFIG_MISMATCH, 2048)),
             (good, dict(position_min_counts=5, position_max_counts=5), (NackCode.BAD_CONFIG, 7)),
             (good, dict(brake_command=0), (NackCode.BAD_CONFIG, 8)),
             (good, dict(brake_command=1001), (NackCode.BAD_CONFIG, 8)),
             (good, dict(brake_decel_counts_s2=0), (NackCode.BAD_CONFIG, 9)),
             (good, dict(stuck_window_us=1999), (NackCode.BAD_CONFIG, 10)),
             (good, dict(stuck_window_us=1_000_001), (NackCode.BAD_CONFIG, 10)),
             (good, dict(stuck_command=0), (NackCode.BAD_CONFIG, 11))]
    for args, changes, expected in cases:
        answer = raw_configure(*args, **changes)
        assert isinstance(answer, Nack) and (answer.error, answer.detail) == expected, changes
    assert isinstance(raw_configure(*good), Ack)


def test_damaged_host_frames_are_rejected_counted_and_never_actuated(lockstep):
    emu, host = lockstep
    host.open_session()
    host.arm()
    host.armed_report()
    host.send(ForceCommand, 1000)
    errors = host.next_report().rx_errors
    good = encode_payload(ForceCommand(host.seq.next(), 5000, session=SESSION))
    flipped = bytearray(good + struct.pack("<I", crc32c(good)))
    flipped[4] ^= 0x10
    damaged = {
        "crc": (cobs.encode(bytes(flipped)) + b"\x00", []),
        "short frame": (cobs.encode(good[:2] + b"\x01\x02") + b"\x00", []),
        "truncated": (wire(good[:-1]), [NackCode.BAD_LENGTH]),
        "extended": (wire(good + b"\x07"), [NackCode.BAD_LENGTH]),
        "unknown type": (wire(b"\x55" + good[1:]), [NackCode.UNKNOWN_TYPE]),
        "device type (an echo)": (wire(b"\x84" + good[1:]), []),
        "bad COBS": (b"\x09\x05\x01\x00", []),
        "oversize run": (b"\x41" * 80 + b"\x00", []),
    }
    for name, (frame, nacks) in damaged.items():
        host.t.send_frame(frame)
        host.send(ForceCommand, 1000)
        report = host.next_report()
        assert report.rx_errors == errors + 1, name
        assert report.applied_command == 1000 and report.device_state == DeviceState.ARMED, name
        errors = report.rx_errors
        assert [m.error for m in host.answers if isinstance(m, Nack)] == nacks, name
        host.answers.clear()
    assert host.reports[-1][1].last_command_seq == host.seq.peek() - 1


def test_frames_of_another_session_are_dropped_counted_and_nacked(lockstep):
    emu, host = lockstep
    host.open_session()
    host.arm()
    host.armed_report()
    host.send(ForceCommand, 700)
    assert host.next_report().foreign_frames == 0
    intruder_seq = host.seq.next()
    host.t.send(ForceCommand(intruder_seq, 9000, session=SESSION ^ 1))
    answer = host.answer(ForceCommand.TYPE, intruder_seq)
    assert (answer.error, answer.detail) == (NackCode.WRONG_SESSION, 0)
    host.send(ForceCommand, 700)
    report = host.next_report()
    assert (report.foreign_frames, report.applied_command, report.rx_errors) == (1, 700, 0)
    # HELLO with nonce 0 closes the session; a HELLO of another major is refused
    seq = host.seq.next()
    host.t.send_frame(wire(struct.pack("<BHBBI", 0x01, seq, PROTOCOL_MAJOR, 0, 0)))  # nonce 0
    assert host.answer(Hello.TYPE, seq).error == NackCode.WRONG_SESSION
    seq = host.seq.next()
    host.t.send(Heartbeat(seq, session=SESSION))  # no session open: any frame is foreign
    assert host.answer(Heartbeat.TYPE, seq).error == NackCode.WRONG_SESSION
    seq = host.seq.next()
    host.t.send_frame(wire(struct.pack("<BHBBI", 0x01, seq, PROTOCOL_MAJOR - 1, 0, SESSION)))
    answer = host.answer(Hello.TYPE, seq)  # a 2.0 host: the detail names the device's 3.0
    assert (answer.error, answer.detail) == \
        (NackCode.INCOMPATIBLE_VERSION, PROTOCOL_MAJOR + 256 * PROTOCOL_MINOR)


def test_a_heartbeat_is_answered_before_configure_with_state_and_faults(lockstep):
    emu, host = lockstep
    host.send(Hello)
    host.pump(0.2)
    seq = host.send(Heartbeat)
    deadline = time.monotonic() + 1.0
    beats = []
    while not beats and time.monotonic() < deadline:
        host.pump(0.02)
        beats = [m for m in host.answers if isinstance(m, DeviceHeartbeat) and m.echo_seq == seq]
    assert beats and (beats[0].device_state, beats[0].fault_flags, beats[0].switches) == \
        (DeviceState.UNCONFIGURED, 0, 0)


def heartbeat(host: Host) -> DeviceHeartbeat:
    """HEARTBEAT and its DEVICE_HEARTBEAT (waits up to 5 s: a loaded machine's bound)."""
    seq = host.send(Heartbeat)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        host.pump(0.02)
        for m in host.answers:
            if isinstance(m, DeviceHeartbeat) and m.echo_seq == seq:
                return m
    raise AssertionError(f"no DEVICE_HEARTBEAT for HEARTBEAT seq {seq}")


def test_disarm_brakes_to_rest_then_disarmed_and_clear_fault_of_an_event(lockstep):
    emu, host = lockstep
    host.open_session()
    host.arm()
    host.armed_report()
    for _ in range(150):
        host.send(ForceCommand, 6000)  # 4.6 N toward +x
        host.next_report()
    moving = host.reports[-1][1].cart_counts
    before = len(host.reports)
    seq = host.send(Disarm)
    assert isinstance(host.answer(Disarm.TYPE, seq), Ack)
    deadline = time.monotonic() + 5.0  # the brake time-out is shorter: a loaded machine's bound
    while time.monotonic() < deadline and \
            host.reports[-1][1].device_state != DeviceState.DISARMED:
        host.pump(0.02)
    after = [r for _, r in host.reports[before:]]
    stopping = [r for r in after if r.device_state == DeviceState.STOPPING]
    report = after[-1]
    assert stopping and report.device_state == DeviceState.DISARMED
    assert report.applied_command == 0 and report.fault_flags == 0
    assert min(r.applied_command for r in stopping) < 0  # braking against +x motion
    assert all(r.applied_command <= 0 for r in stopping[:5])
    assert report.cart_counts > moving
    # FORCE_COMMAND after the stop: refused, never applied
    seq = host.send(ForceCommand, 500)
    answer = host.answer(ForceCommand.TYPE, seq)
    assert (answer.error, answer.detail) == (NackCode.NOT_ARMED, DeviceState.DISARMED)
    # a command out of range latches COMMAND_RANGE (an event: clearable at once)
    host.arm()
    host.armed_report()
    seq = host.send(ForceCommand, 30_000)
    answer = host.answer(ForceCommand.TYPE, seq)
    assert (answer.error, answer.detail) == (NackCode.OUT_OF_RANGE, 26214)
    report = host.next_report()
    assert report.fault_flags == FaultFlag.COMMAND_RANGE and report.applied_command != 30_000
    seq = host.send(Arm)
    assert host.answer(Arm.TYPE, seq).error in (NackCode.FAULT_LATCHED, NackCode.BAD_STATE)
    seq = host.send(ClearFault, 0xFFFF)
    assert isinstance(host.answer(ClearFault.TYPE, seq), Ack)


@pytest.mark.realtime  # wall-clock device ticks: run alone (serial)
@pytest.mark.parametrize("end_stop_m", [0.05])
def test_end_stop_latch_holds_through_later_good_commands(tmp_path, device, end_stop_m):
    emu, host = start(tmp_path, device, lockstep=True, end_stop_m=end_stop_m)
    try:
        host.open_session()
        host.arm()
        report = host.armed_report()
        for _ in range(2000):
            if report.fault_flags:
                break
            host.send(ForceCommand, 6000)
            report = host.next_report()
        assert report.fault_flags == FaultFlag.END_STOP_POS
        assert report.switches & Switch.END_STOP_POS
        assert report.applied_command == 0 and report.device_state == DeviceState.DISARMED
        seq = host.send(Arm)
        answer = host.answer(Arm.TYPE, seq)
        assert (answer.error, answer.detail) == (NackCode.FAULT_LATCHED, FaultFlag.END_STOP_POS)
        seq = host.send(ClearFault, 0xFFFF)
        answer = host.answer(ClearFault.TYPE, seq)
        assert (answer.error, answer.detail) == (NackCode.FAULT_PERSISTS, FaultFlag.END_STOP_POS)
        # protocol 3.0: the heartbeat carries the live switches, in DISARMED ...
        beat = heartbeat(host)
        assert (beat.device_state, beat.fault_flags, beat.switches) == \
            (DeviceState.DISARMED, FaultFlag.END_STOP_POS, Switch.END_STOP_POS)
        # ... and in UNCONFIGURED, where no STATE_REPORT flows: the cart coasted to rest
        # beyond the switch, which still reads pressed
        host.send(Hello)
        beat = heartbeat(host)
        assert (beat.device_state, beat.fault_flags, beat.switches) == \
            (DeviceState.UNCONFIGURED, FaultFlag.END_STOP_POS, Switch.END_STOP_POS)
    finally:
        host.close()
        emu.stop()


def drive(tmp_path, device: str, commands, **changes):
    """Arm in lockstep, send ``commands`` one per report; every report from the first ARMED
    one to the first that is not ARMED (after it the clock runs in real time again), as
    tuples."""
    emu, host = start(tmp_path, device, lockstep=True, **changes)
    try:
        host.open_session()
        host.arm()
        report = host.armed_report()
        for c in commands:
            if report.device_state != DeviceState.ARMED:
                break
            host.send(ForceCommand, int(c))
            report = host.next_report()
    finally:
        host.close()
        emu.stop()
    reports = [r for _, r in host.reports]
    first = next(i for i, r in enumerate(reports) if r.device_state == DeviceState.ARMED)
    end = next((i for i in range(first, len(reports))
                if reports[i].device_state != DeviceState.ARMED), len(reports) - 1)
    t0 = reports[first].device_time_us
    return [(r.device_time_us - t0, r.pole_counts, r.cart_counts, r.applied_command,
             r.last_command_seq, r.fault_flags, r.switches, r.device_state)
            for r in reports[first:end + 1]]


RANDOM = np.repeat(np.random.default_rng(11).integers(-9000, 9000, 60), 10)  # 10 ms holds


@pytest.mark.parametrize(("changes", "commands", "fault"), [
    ({}, RANDOM, 0),  # free motion under a random command sequence
    ({"stuck_sensor": "cart", "stuck_after_s": 0.2}, [7000] * 600, FaultFlag.CART_ENCODER_STUCK),
    ({"stuck_sensor": "pole", "stuck_after_s": 0.1}, RANDOM, FaultFlag.POLE_ENCODER_STUCK),
    # 256-count jumps: the bridge's full sample record beside its compact one ('S', 'd')
    ({"encoder_glitch_rate": 0.05, "encoder_glitch_counts": 256}, RANDOM, 0),
], ids=["free", "stuck-cart", "stuck-pole", "glitch"])
def test_both_devices_send_the_same_reports_for_the_same_commands(tmp_path, firmware_images,
                                                                  changes, commands, fault):
    python = drive(tmp_path, "python", commands, **changes)
    firmware = drive(tmp_path, "firmware-host", commands, **changes)
    assert len(python) == len(firmware) > 50
    assert python == firmware
    assert {r[5] for r in python} == {0, fault}
    if "encoder_glitch_rate" in changes:  # the jumps did come, as full records
        assert np.max(np.abs(np.diff([r[1] for r in python]))) > 127
    if fault:  # found on device ticks, then a stop: ARMED ends
        assert python[-1][5] == fault and python[-1][7] != DeviceState.ARMED


@pytest.mark.realtime  # wall-clock device ticks: run alone (serial)
def test_the_host_closing_the_port_while_armed_latches_host_closed(tmp_path, device):
    emu, host = start(tmp_path, device, lockstep=True)
    try:
        host.open_session()
        host.arm()
        host.armed_report()
        host.send(ForceCommand, 2000)
        host.next_report()
        host.close()  # the host goes away while armed
        time.sleep(0.5)  # the device brakes by itself; the stop ends within its time-out
        host = Host(emu.link, session=SESSION + 1)
        deadline = time.monotonic() + 15.0  # the stop ends by itself, even on a loaded machine
        beat = None
        while time.monotonic() < deadline and (
                beat is None or beat.device_state != DeviceState.UNCONFIGURED):
            if beat is None:  # no session yet: a loaded machine may still be braking, so the
                host.send(Hello)  # HELLO is asked again until a heartbeat is answered
                host.pump(0.1)
            seq = host.send(Heartbeat)
            host.pump(0.1)
            beat = next((m for m in host.answers
                         if isinstance(m, DeviceHeartbeat) and m.echo_seq == seq), beat)
        assert beat is not None and beat.fault_flags == FaultFlag.HOST_CLOSED
        assert beat.device_state == DeviceState.UNCONFIGURED
    finally:
        host.close()
        emu.stop()


@pytest.mark.serial
def test_the_watchdog_trips_on_the_device_clock(tmp_path, device):
    """Real time: command for 50 reports, then stop. The device stamps the last command when it
    applies it, before the tick whose report echoes it (``last_command_seq``), so it trips at
    the first tick more than the time-out after: exactly the time-out after that echoing
    report, on the device clock, however late the host was."""
    emu, host = start(tmp_path, device)
    try:
        host.open_session(watchdog_us=20_000)
        host.arm()
        host.armed_report()
        for _ in range(50):
            host.next_report()
            host.send(ForceCommand, 0)
        report = host.next_report()
        while not report.fault_flags:
            report = host.next_report()
    finally:
        host.close()
        emu.stop()
    reports = [r for _, r in host.reports]
    tripped = next(r for r in reports if r.fault_flags)  # next_report() gives the newest
    assert tripped.fault_flags == FaultFlag.WATCHDOG
    echo = next(r for r in reports if r.last_command_seq == tripped.last_command_seq)
    assert tripped.device_time_us - echo.device_time_us == 20_000


@pytest.fixture(scope="session")
def qemu_image() -> None:
    build_firmware("arm")


@pytest.mark.parametrize("swing_device", [
    "firmware-host", pytest.param("firmware-qemu", marks=pytest.mark.slow)])
def test_an_armed_12_s_swingup_through_the_cli_holds_the_pole_upright(tmp_path, firmware_images,
                                                                      request, swing_device):
    """``ftsmc run swingup --backend hardware --arm`` for 12 s against ``ftsmc rig-emulator
    --device firmware-host|firmware-qemu --lockstep``: the binary a lab would flash (the QEMU
    image) swings the pole up and holds it, every cycle answered, no fault. Lockstep, so the
    result does not depend on scheduling (QEMU's UART model moves one byte per emulator loop:
    1.4 ms a cycle, measured; the real-time figures are in docs/hardware.md)."""
    if swing_device == "firmware-qemu":
        request.getfixturevalue("qemu_image")
    out = tmp_path / "run"
    with EmulatorProcess(tmp_path / "rig", EmulatorOptions(device=swing_device,
                                                           lockstep=True)) as emu:
        proc = subprocess.run(
            [sys.executable, "-m", "ftsmc.cli.main", "run", "swingup", "--backend", "hardware",
             "--port", emu.link, "--arm", "--calibration",
             emu.options.write_calibration(tmp_path / "rig.toml"), "--duration", "12",
             # lockstep: only a stall of this loaded machine to outlast, the longest the option
             # allows (a fresh clone's `make test`, three workers on two cores, once saw the
             # QEMU image leave CONFIGURE unanswered for 5 s; alone it answers at once)
             "--link-timeout", "10",
             "--no-progress", "--out", str(out)],
            cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["stop_reason"] == "duration reached" and s["motor_driven"] is True
    assert s["upright_held_s"] > 5.0 and s["task_held"] is True
    assert s["hw_faults"] == 0 and s["hw_cycles"] == 12_000 and s["hw_missed_cycles"] == 0
    assert s["max_abs_x_m"] < 0.47


def test_a_missing_image_is_a_usage_error_that_names_it(tmp_path, monkeypatch):
    monkeypatch.setenv("FTSMC_FIRMWARE_BUILD", str(tmp_path / "none"))
    proc = subprocess.run([sys.executable, "-m", "ftsmc.cli.main", "rig-emulator", "--device",
                           "firmware-host", "--link", str(tmp_path / "rig")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        f"ftsmc: error: emulator.device must satisfy a built image, and "
        f"{tmp_path / 'none' / 'firmware-host'} is missing (run `make firmware`), "
        "got 'firmware-host'")
    assert not (tmp_path / "rig").exists()
