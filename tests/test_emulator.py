"""The device emulator (envs/emulator, ``ftsmc rig-emulator``) as a protocol peer.

The emulator runs as a child process on a real pseudo-terminal; the tests are the host, with the
real :class:`SerialTransport` (pyserial) and codec, and check the device behaviour of
``docs/protocol.md`` section 8 from the wire: handshake, configuration refusals, the tick stream,
the watchdog's trip latency, rejection of damaged frames, the end-stop latch and the injections.
"""

from __future__ import annotations

import os
import struct
import time

import numpy as np
import pytest
from cobs import cobs

from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.envs.hardware.protocol import (
    Ack,
    Arm,
    ClearFault,
    Configure,
    DeviceInfo,
    DeviceState,
    Disarm,
    FaultFlag,
    ForceCommand,
    Hello,
    Nack,
    NackCode,
    RejectReason,
    SequenceCounter,
    SequenceTracker,
    StateReport,
    Switch,
    crc32c,
    encode_payload,
)
from ftsmc.envs.hardware.transport import SerialTransport

PERIOD_US = 1000
WATCHDOG_US = 10_000
SESSION = 0x5E551011
COUNTS_PER_M = 2048 / (2 * np.pi * 0.01)  # the emulator's default cart encoder
#: The device-side safety fields of CONFIGURE (what the host's ``device_limits`` sends for the
#: default rig): position limit +-0.47 m, brake at the command limit assuming 6.7 m/s^2, stuck
#: window 0.25 s, stuck command 4 N of the 25 N full scale.
LIMITS = dict(position_min_counts=-round(0.47 * COUNTS_PER_M),
              position_max_counts=round(0.47 * COUNTS_PER_M),
              brake_decel_counts_s2=round(0.5 * 20 / 1.5 * COUNTS_PER_M),
              stuck_window_us=250_000, stuck_command=round(4 / 25 * 32767))


CONFIGURE_SAFETY_FIELDS = ("position_min_counts", "position_max_counts", "brake_command",
                           "brake_decel_counts_s2", "stuck_window_us", "stuck_command")


def wire(payload: bytes) -> bytes:
    """A frame with a valid CRC around any payload (lengths the encoder would refuse)."""
    return cobs.encode(payload + struct.pack("<I", crc32c(payload))) + b"\x00"


class Host:
    """A minimal host: the protocol session done by hand over the real transport."""

    def __init__(self, port: str, session: int = SESSION):
        self.t = SerialTransport(port)
        self.session = session
        self.seq = SequenceCounter()
        self.tracker = SequenceTracker()
        self.answers: list = []
        self.reports: list[tuple[float, StateReport]] = []

    def close(self):
        self.t.close()

    def send(self, cls, *fields, **named) -> int:
        seq = self.seq.next()
        self.t.send(cls(seq, *fields, **named, session=self.session))
        return seq

    def pump(self, timeout_s: float) -> None:
        for m in self.t.receive(timeout_s):
            self.tracker.observe(m.seq)
            if isinstance(m, StateReport):
                self.reports.append((time.perf_counter(), m))
            else:
                self.answers.append(m)

    def answer(self, request_type: int, seq: int, timeout_s: float = 1.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for m in self.answers:
                if (isinstance(m, Ack) and (m.acked_type, m.acked_seq) == (request_type, seq)) \
                        or (isinstance(m, Nack) and (m.rejected_type, m.rejected_seq)
                            == (request_type, seq)):
                    self.answers.remove(m)
                    return m
            self.pump(0.01)
        raise AssertionError(f"no answer to type {request_type:#x} seq {seq}")

    def next_report(self, timeout_s: float = 1.0) -> StateReport:
        n = len(self.reports)
        deadline = time.monotonic() + timeout_s
        while len(self.reports) == n and time.monotonic() < deadline:
            self.pump(0.01)
        assert len(self.reports) > n, "no state report"
        return self.reports[-1][1]

    def configure(self, period_us: int = PERIOD_US, watchdog_us: int = WATCHDOG_US,
                  command_limit: int = 26214, **changes) -> int:
        """CONFIGURE with the host's device limits (``changes`` replace some); returns seq."""
        fields = {**LIMITS, "brake_command": command_limit, **changes}
        return self.send(Configure, period_us, watchdog_us, command_limit, 4096, 2048,
                         *(fields[k] for k in CONFIGURE_SAFETY_FIELDS))

    def open_session(self, command_limit: int = 26214, period_us: int = PERIOD_US,
                     watchdog_us: int = WATCHDOG_US, **changes) -> DeviceInfo:
        seq = self.send(Hello)
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            self.pump(0.02)
            infos = [m for m in self.answers if isinstance(m, DeviceInfo) and m.hello_seq == seq]
            if infos:
                break
        assert infos, "no DEVICE_INFO"
        seq = self.configure(period_us, watchdog_us, command_limit, **changes)
        assert isinstance(self.answer(Configure.TYPE, seq), Ack)
        self.next_report()
        return infos[0]

    def arm(self) -> None:
        seq = self.send(Arm)
        answer = self.answer(Arm.TYPE, seq)
        assert isinstance(answer, Ack), answer

    def armed_report(self, timeout_s: float = 1.0) -> StateReport:
        """The newest ARMED report (in lockstep the device sends one after ARM and then waits
        for a command; it may have come with the ACK)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            armed = [r for _, r in self.reports if r.device_state == DeviceState.ARMED]
            if armed:
                return armed[-1]
            self.pump(0.01)
        raise AssertionError("no armed state report")


@pytest.fixture
def emulator(tmp_path, request):
    """An emulator child process and a host; options by indirect parametrisation."""
    options = EmulatorOptions(**getattr(request, "param", {}))
    emu = EmulatorProcess(tmp_path / "rig", options).start()
    host = Host(emu.link)
    try:
        yield emu, host
    finally:
        host.close()
        emu.stop()


def test_cli_exposes_a_symlinked_pty_and_exits_cleanly_on_sigterm(tmp_path):
    emu = EmulatorProcess(tmp_path / "rig").start()
    link = emu.link
    assert os.path.islink(link) and os.readlink(link).startswith("/dev/pts/")
    assert emu.ready_line.startswith("rig-emulator: ready link=")
    assert emu.stop() == 0
    assert not os.path.lexists(link)
    stats = emu.stats()
    assert stats["state"] == DeviceState.UNCONFIGURED and stats["faults"] == 0
    assert emu.records()[-1]["ev"] == "shutdown"


def test_handshake_then_one_report_per_tick(emulator):
    emu, host = emulator
    info = host.open_session()
    o = emu.options
    assert (info.protocol_major, info.device_id, info.session) == (3, o.device_id, SESSION)
    assert (info.pole_counts_per_rev, info.cart_counts_per_rev) == (4096, 2048)
    while len(host.reports) < 200:
        host.pump(0.05)
    reports = [r for _, r in host.reports]
    assert np.all(np.diff([r.device_time_us for r in reports]) == PERIOD_US)
    assert host.tracker.lost == 0 and host.tracker.out_of_order == 0
    # hanging at rest at power-up, centred: encoders at 0, motor off, nothing latched
    assert {(r.pole_counts, r.cart_counts, r.applied_command, r.fault_flags, r.switches,
             r.device_state) for r in reports} == {(0, 0, 0, 0, 0, DeviceState.DISARMED)}


def test_configure_refusals_name_the_field(emulator):
    emu, host = emulator
    seq = host.configure(1000, 10_000, 1000)
    answer = host.answer(Configure.TYPE, seq)  # no session is open before a HELLO
    assert (answer.error, answer.detail) == (NackCode.WRONG_SESSION, 0)
    host.open_session()

    def raw_configure(period, watchdog, limit, pole=4096, cart=2048, **changes):
        # Packed by hand: the encoder refuses these values before they reach the wire.
        f = {**LIMITS, "brake_command": min(limit, 1000), **changes}
        seq = host.seq.next()
        host.t.send_frame(wire(struct.pack(
            "<BHIIHIIiiHIIHI", 0x02, seq, period, watchdog, limit, pole, cart,
            *(f[k] for k in CONFIGURE_SAFETY_FIELDS), SESSION)))
        return host.answer(Configure.TYPE, seq)

    good = (1000, 10_000, 1000)
    cases = [((400, 10_000, 1000), {}, (NackCode.BAD_CONFIG, 1)),  # period below 500 us
             ((1000, 1500, 1000), {}, (NackCode.BAD_CONFIG, 2)),  # watchdog below 2 periods
             ((1000, 10_000, 30_000), {}, (NackCode.BAD_CONFIG, 3)),  # above the motor rating
             ((1000, 10_000, 1000, 1024), {}, (NackCode.CONFIG_MISMATCH, 4096)),
             (good, dict(position_min_counts=5, position_max_counts=5), (NackCode.BAD_CONFIG, 7)),
             (good, dict(brake_command=0), (NackCode.BAD_CONFIG, 8)),
             (good, dict(brake_command=1001), (NackCode.BAD_CONFIG, 8)),  # above command_limit
             (good, dict(brake_decel_counts_s2=0), (NackCode.BAD_CONFIG, 9)),
             (good, dict(stuck_window_us=1999), (NackCode.BAD_CONFIG, 10)),  # below 2 periods
             (good, dict(stuck_window_us=1_000_001), (NackCode.BAD_CONFIG, 10)),
             (good, dict(stuck_command=0), (NackCode.BAD_CONFIG, 11))]
    for args, changes, expected in cases:
        answer = raw_configure(*args, **changes)
        assert isinstance(answer, Nack) and (answer.error, answer.detail) == expected, changes
    assert isinstance(raw_configure(*good), Ack)


@pytest.mark.realtime
def test_watchdog_trips_within_one_period_after_its_timeout(emulator):
    """Many trials: command for a while, stop, and measure when the device latches WATCHDOG
    (device clock, from its record) and when the host sees it (host clock)."""
    emu, host = emulator
    host.open_session()
    trials = 40
    host_latency_us = []
    for _ in range(trials):
        host.arm()
        for _ in range(15):
            host.next_report()
            host.send(ForceCommand, 0)
        last_command = time.perf_counter()
        while True:
            report = host.next_report()
            if report.fault_flags:
                break
        host_latency_us.append((host.reports[-1][0] - last_command) * 1e6)
        assert report.fault_flags == FaultFlag.WATCHDOG
        # section 8.6: a braking stop; the cart has been at rest for longer than the rest
        # hold, so it ends at the first tick (STOPPING in at most one report)
        assert report.device_state in (DeviceState.STOPPING, DeviceState.DISARMED)
        if report.device_state == DeviceState.STOPPING:
            report = host.next_report()
        assert report.device_state == DeviceState.DISARMED and report.applied_command == 0
        seq = host.send(ClearFault, 0xFFFF)
        assert isinstance(host.answer(ClearFault.TYPE, seq), Ack)
    emu.stop()
    trips = [e for e in emu.records() if e["ev"] == "fault" and e["fault"] == "WATCHDOG"]
    device_latency_us = np.array([e["latency_us"] for e in trips])
    assert len(trips) == trials
    # section 8.2: more than the timeout, at most one tick later
    assert np.all(device_latency_us > WATCHDOG_US)
    assert np.all(device_latency_us <= WATCHDOG_US + PERIOD_US)
    for name, lat in (("device", device_latency_us), ("host", np.array(host_latency_us))):
        print(f"watchdog {WATCHDOG_US} us, {trials} trials, {name} clock: p50 "
              f"{np.percentile(lat, 50):.0f} us, p99 {np.percentile(lat, 99):.0f} us, "
              f"max {lat.max():.0f} us")


@pytest.mark.parametrize("emulator", [dict(lockstep=True)], indirect=True)
def test_damaged_host_frames_are_rejected_counted_and_never_actuated(emulator):
    # Lockstep: the device reads each damaged frame and the command behind it, in order, then
    # runs one tick; its report shows the error, and no host stall can trip the watchdog.
    emu, host = emulator
    host.open_session()
    host.arm()
    host.armed_report()
    host.send(ForceCommand, 1000)
    errors = host.next_report().rx_errors
    good = encode_payload(ForceCommand(host.seq.next(), 5000, session=SESSION))
    crc = struct.pack("<I", crc32c(good))
    flipped = bytearray(good + crc)
    flipped[4] ^= 0x10
    damaged = {
        "crc": cobs.encode(bytes(flipped)) + b"\x00",
        "short frame": cobs.encode(good[:2] + b"\x01\x02") + b"\x00",
        "truncated (BAD_LENGTH)": wire(good[:-1]),
        "extended (BAD_LENGTH)": wire(good + b"\x07"),
        "unknown type": wire(b"\x55" + good[1:]),
        "device type (an echo)": wire(b"\x84" + good[1:]),
        "bad COBS": b"\x09\x05\x01\x00",
        "oversize run": b"\x41" * 80 + b"\x00",
    }
    nacks = {}
    for name, frame in damaged.items():
        host.t.send_frame(frame)
        host.send(ForceCommand, 1000)
        report = host.next_report()
        assert report.rx_errors == errors + 1, name
        assert report.applied_command == 1000 and report.device_state == DeviceState.ARMED, name
        errors = report.rx_errors
        nacks[name] = [m.error for m in host.answers if isinstance(m, Nack)]
        host.answers.clear()
    assert nacks == {"crc": [], "short frame": [], "truncated (BAD_LENGTH)": [NackCode.BAD_LENGTH],
                     "extended (BAD_LENGTH)": [NackCode.BAD_LENGTH],
                     "unknown type": [NackCode.UNKNOWN_TYPE], "device type (an echo)": [],
                     "bad COBS": [], "oversize run": []}
    assert host.reports[-1][1].last_command_seq == host.seq.peek() - 1  # all were read
    emu.stop()
    assert [r["command"] for r in emu.records() if r.get("type") == "FORCE_COMMAND"] == \
        [1000] * (1 + len(damaged))  # 5000 never reached the state machine


@pytest.mark.parametrize("emulator", [dict(lockstep=True)], indirect=True)
def test_lockstep_clock_advances_one_tick_per_command_and_stands_still_between(emulator):
    emu, host = emulator
    host.open_session()
    host.arm()
    times = [host.armed_report().device_time_us]
    for k in range(300):
        if k == 150:
            time.sleep(0.2)  # a host stall of 20 watchdog periods: the device waits
            host.pump(0.05)
            assert host.reports[-1][1].device_time_us == times[-1]  # no report meanwhile
        host.send(ForceCommand, 500)
        report = host.next_report()
        times.append(report.device_time_us)
        assert report.fault_flags == 0 and report.device_state == DeviceState.ARMED
    assert np.all(np.diff(times) == PERIOD_US)
    host.send(Disarm)
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline and len(host.reports) < 320:  # disarmed: wall clock again
        host.pump(0.05)
    later = [r.device_time_us for _, r in host.reports[301:]]
    assert len(later) >= 10 and np.all(np.diff(later) == PERIOD_US)
    emu.stop()
    assert emu.stats().get("fault_watchdog", 0) == 0


@pytest.mark.parametrize("emulator", [dict(end_stop_m=0.05, lockstep=True)], indirect=True)
def test_end_stop_latch_holds_through_later_good_commands(emulator):
    emu, host = emulator
    host.open_session()
    host.arm()
    push = 6000  # 4.6 N toward +x
    report = host.armed_report()
    for _ in range(2000):
        if report.fault_flags:
            break
        host.send(ForceCommand, push)
        report = host.next_report()
    assert report.fault_flags == FaultFlag.END_STOP_POS and report.switches & Switch.END_STOP_POS
    assert report.applied_command == 0 and report.device_state == DeviceState.DISARMED
    later = []
    for _ in range(50):
        seq = host.send(ForceCommand, push)
        later.append((host.answer(ForceCommand.TYPE, seq), host.next_report()))
    assert all(isinstance(n, Nack) and n.error == NackCode.NOT_ARMED for n, _ in later)
    assert all(r.applied_command == 0 and r.fault_flags == FaultFlag.END_STOP_POS
               and r.device_state == DeviceState.DISARMED for _, r in later)
    seq = host.send(Arm)
    answer = host.answer(Arm.TYPE, seq)
    assert (answer.error, answer.detail) == (NackCode.FAULT_LATCHED, FaultFlag.END_STOP_POS)
    seq = host.send(ClearFault, 0xFFFF)
    answer = host.answer(ClearFault.TYPE, seq)
    assert host.reports[-1][1].switches & Switch.END_STOP_POS  # the cart is still beyond it
    assert (answer.error, answer.detail) == (NackCode.FAULT_PERSISTS, FaultFlag.END_STOP_POS)


@pytest.mark.parametrize("emulator", [dict(drop_rate=0.02, corrupt_rate=0.02, truncate_rate=0.02,
                                           extend_rate=0.02, delay_rate=0.02, delay_s=0.002,
                                           seed=7)], indirect=True)
def test_report_injections_are_seen_exactly_by_the_host(emulator):
    emu, host = emulator
    host.open_session()
    while len(host.reports) < 1500:
        host.pump(0.05)
    host.send(Hello)  # back to UNCONFIGURED: the report stream stops
    time.sleep(0.05)
    host.pump(0.05)
    emu.stop()
    s = emu.stats()
    rejected = host.t.counters().rejected
    assert rejected[RejectReason.CRC] == s["inj_corrupt"] > 0
    assert rejected[RejectReason.TRUNCATED] == s["inj_truncate"] > 0
    assert rejected[RejectReason.EXTENDED] == s["inj_extend"] > 0
    assert sum(rejected.values()) == s["inj_corrupt"] + s["inj_truncate"] + s["inj_extend"]
    # every frame the host did not decode is a gap in the device's sequence numbers
    unusable = s["inj_drop"] + s["inj_corrupt"] + s["inj_truncate"] + s["inj_extend"]
    assert host.tracker.lost == unusable and s["inj_delay"] > 0
    assert host.tracker.out_of_order == 0  # a held-back report holds the later ones (FIFO)


@pytest.mark.parametrize("emulator", [dict(encoder_glitch_rate=0.05, encoder_glitch_counts=300,
                                           seed=3)], indirect=True)
def test_encoder_glitch_is_one_sample_of_the_injected_size(emulator):
    emu, host = emulator
    host.open_session()
    while len(host.reports) < 400:
        host.pump(0.05)
    host.send(Hello)
    time.sleep(0.05)
    host.pump(0.05)
    emu.stop()
    pole = np.array([r.pole_counts for _, r in host.reports])
    # hanging at rest: 0 except for single samples of +-300
    assert set(np.unique(pole)) <= {-300, 0, 300}
    glitches = int(np.count_nonzero(pole))
    assert glitches == emu.stats()["inj_glitch"] > 0


@pytest.mark.parametrize("emulator", [dict(stuck_sensor="cart", stuck_after_s=0.1, lockstep=True)],
                         indirect=True)
def test_stuck_cart_encoder_freezes_while_the_pole_moves(emulator):
    emu, host = emulator
    host.open_session()
    host.arm()
    host.armed_report()
    for _ in range(300):
        host.send(ForceCommand, 3000)  # 2.3 N: the cart moves, the pendulum swings
        host.next_report()
    reports = [r for _, r in host.reports]
    armed_at = next(r.device_time_us for r in reports if r.device_state == DeviceState.ARMED)
    after = [r for r in reports if r.device_time_us - armed_at >= 110_000]
    assert len(after) > 100
    assert len({r.cart_counts for r in after}) == 1 and after[0].cart_counts > 0  # frozen
    assert len({r.pole_counts for r in after}) > 20  # the pole still moves
