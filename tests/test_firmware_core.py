"""The C core's own paths that a rig on the emulated physics rarely takes, driven tick by tick
through fw-vectors (firmware/host/vectors.c: the core with a fake HAL): the input faults and
their 10 ms quiet time, the watchdog's exact tick, the position limit, stops that meet an
end-stop, a CONFIGURE or a HELLO, the host closing the port, the blind brake of a stuck cart
encoder, the brake time-out and the device's own shut-down (docs/protocol.md sections 2.1, 8)."""

from __future__ import annotations

import pytest
from test_protocol_vectors import SESSION, Core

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
    StateReport,
    Switch,
    encode_frame,
)

LIMITS = dict(control_period_us=1000, watchdog_timeout_us=10_000, command_limit=26214,
              pole_counts_per_rev=4096, cart_counts_per_rev=2048, position_min_counts=-15320,
              position_max_counts=15320, brake_command=20000, brake_decel_counts_s2=217300,
              stuck_window_us=250_000, stuck_command=5243)
ESTOP, DRIVER, ENCODER, SELF_CHECK = Switch.ESTOP, 1, 2, 4  # fw_input bits (device.h)


class Rig(Core):
    """The core with a session, ticks at the configured period and a scripted cart."""

    def __init__(self):
        super().__init__()
        self.switches = 0
        self.inputs = 0

    def send(self, cls, **fields) -> list:
        frame = encode_frame(cls(self.seq.next(), **{"session": SESSION, **fields}))
        return self.receive(frame)[0]

    def answer(self, cls, **fields):
        (answer,) = [m for m in self.send(cls, **fields) if not isinstance(m, StateReport)]
        return answer

    def open(self, **changes) -> None:
        assert isinstance(self.answer(Hello), DeviceInfo)
        assert isinstance(self.answer(Configure, **{**LIMITS, **changes}), Ack)

    def tick(self, pole: int | None = None, cart: int = 0) -> StateReport:
        """The next control tick; the pole count flickers by one count unless given (a pole
        that turns: a cart moved under a pole that stands would latch POLE_ENCODER_STUCK)."""
        first, period = self.timer
        pole = (first // period) % 2 if pole is None else pole
        lines, _ = self.command(f"tick {first} {pole} {cart} {self.switches} {self.inputs}")
        self.now = first
        if self.timer is not None and self.timer[0] == first:
            self.timer = (first + period, period)
        reports = [m for m in self.decode(lines) if isinstance(m, StateReport)]
        return reports[-1]

    def clock(self, t_us: int) -> tuple[int, ...]:
        self.now = t_us
        return tuple(self.command(f"clock {t_us} {self.switches} {self.inputs}")[1])

    @staticmethod
    def decode(lines):
        from ftsmc.envs.hardware.protocol import decode_frame

        return [decode_frame(bytes.fromhex(x.split()[1])) for x in lines if x.startswith("tx ")]

    def arm(self) -> None:
        assert isinstance(self.answer(Arm), Ack)


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


@pytest.mark.parametrize(("switch", "inp", "fault"), [
    (ESTOP, 0, FaultFlag.ESTOP), (0, DRIVER, FaultFlag.DRIVER), (0, ENCODER, FaultFlag.ENCODER)])
def test_input_faults_latch_in_every_state_coast_and_clear_after_10_ms_quiet(rig, switch, inp,
                                                                             fault):
    rig.switches, rig.inputs = switch, inp
    assert rig.clock(5_000)[1] == fault  # before any HELLO: latched all the same
    rig.switches = rig.inputs = 0
    rig.open()
    answer = rig.answer(Arm)
    assert (answer.error, answer.detail) == (NackCode.FAULT_LATCHED, fault)
    rig.tick()
    report = rig.tick()
    assert report.fault_flags == fault and report.device_state == DeviceState.DISARMED
    assert rig.clock(rig.now)  # the input went quiet at 5 ms + ... (released at the HELLO)
    rig.switches, rig.inputs = switch, inp
    rig.clock(rig.now + 1000)
    rig.switches = rig.inputs = 0
    released = rig.now + 1000
    rig.clock(released)
    rig.clock(released + 9_999)
    answer = rig.answer(ClearFault, fault_mask=0xFFFF)
    assert (answer.error, answer.detail) == (NackCode.FAULT_PERSISTS, fault)
    rig.clock(released + 10_000)
    assert isinstance(rig.answer(ClearFault, fault_mask=0xFFFF), Ack)
    rig.arm()
    rig.send(ForceCommand, motor_command=3000)
    rig.switches, rig.inputs = switch, inp  # while ARMED: latch, motor off at once (coast)
    report = rig.tick()
    assert (report.fault_flags, report.applied_command, report.device_state) == \
        (fault, 0, DeviceState.DISARMED)
    assert report.switches == switch


def test_a_failed_self_check_brakes_an_armed_cart(rig):
    rig.open()
    rig.arm()
    rig.send(ForceCommand, motor_command=3000)
    for k in range(10):
        rig.tick(cart=20 * k)  # moving toward +x
    rig.inputs = SELF_CHECK
    report = rig.tick(cart=200)
    assert report.fault_flags == FaultFlag.INTERNAL and report.device_state == DeviceState.STOPPING
    assert report.applied_command < 0  # braking against the motion


def test_the_watchdog_trips_at_the_first_tick_past_its_timeout(rig):
    rig.open()
    rig.tick()
    armed_at = rig.now  # the ARM counts as a command 0, stamped with the device clock
    rig.arm()
    reports = [rig.tick() for _ in range(12)]
    tripped = [r for r in reports if r.fault_flags]
    assert tripped[0].fault_flags == FaultFlag.WATCHDOG
    assert tripped[0].device_time_us - armed_at == 11_000  # first tick with a gap > 10 ms
    assert all(r.device_state == DeviceState.ARMED for r in reports if not r.fault_flags)


def test_the_position_limit_brakes_before_the_cart_gets_there(rig):
    rig.open()
    rig.arm()
    cart = 0  # 80 counts a tick, 80 000 counts/s: a stop then needs v^2 / 2a = 14 726 counts
    for _ in range(50):
        rig.send(ForceCommand, motor_command=5000)
        cart += 80
        report = rig.tick(cart=cart)
        if report.fault_flags:
            break
    assert report.fault_flags == FaultFlag.POSITION_LIMIT
    assert report.device_state == DeviceState.STOPPING and report.applied_command == -20000
    assert report.cart_counts < LIMITS["position_max_counts"]


def _moving_stop(rig) -> int:
    rig.open()
    rig.arm()
    cart = 0
    for _ in range(10):
        rig.send(ForceCommand, motor_command=3000)
        cart += 30  # 30 000 counts/s
        rig.tick(cart=cart)
    assert isinstance(rig.answer(Disarm), Ack)
    return cart


def test_an_end_stop_during_a_stop_coasts(rig):
    cart = _moving_stop(rig)
    report = rig.tick(cart=cart + 30)
    assert report.device_state == DeviceState.STOPPING and report.applied_command == -20000
    rig.switches = Switch.END_STOP_POS
    report = rig.tick(cart=cart + 60)
    assert (report.fault_flags, report.applied_command, report.device_state) == \
        (FaultFlag.END_STOP_POS, 0, DeviceState.DISARMED)


def test_a_configure_during_a_stop_is_kept_for_after_it(rig):
    cart = _moving_stop(rig)
    assert isinstance(rig.answer(Configure, **{**LIMITS, "control_period_us": 2000}), Ack)
    assert rig.timer[1] == 2000  # a new period restarts the tick timer
    report = rig.tick(cart=cart + 60)
    assert report.device_state == DeviceState.STOPPING  # the stop goes on
    for _ in range(300):
        report = rig.tick(cart=cart + 60)
        if report.device_state != DeviceState.STOPPING:
            break
    assert report.device_state == DeviceState.DISARMED and report.applied_command == 0


def test_a_hello_during_a_stop_ends_in_unconfigured_and_stops_the_ticks(rig):
    cart = _moving_stop(rig)
    assert isinstance(rig.answer(Hello), DeviceInfo)
    for _ in range(300):
        if rig.timer is None:
            break
        rig.tick(cart=cart)
    assert rig.timer is None and rig.clock(rig.now)[0] == DeviceState.UNCONFIGURED


def test_the_host_closing_the_port_while_armed_latches_host_closed(rig):
    rig.open()
    rig.arm()
    rig.send(ForceCommand, motor_command=1000)
    rig.tick()
    lines, state = rig.command("close")
    assert state[:2] == [DeviceState.STOPPING, FaultFlag.HOST_CLOSED]
    for _ in range(50):
        if rig.timer is None:
            break
        rig.tick()
    assert rig.timer is None and rig.clock(rig.now)[0] == DeviceState.UNCONFIGURED
    answer = rig.answer(ClearFault, fault_mask=0xFFFF)  # no session any more
    assert answer.error == NackCode.WRONG_SESSION


def test_a_stuck_cart_encoder_under_load_brakes_blind_then_coasts(rig):
    rig.open()
    rig.arm()
    report = rig.tick()
    for _ in range(400):
        rig.send(ForceCommand, motor_command=12000)  # the count never moves
        report = rig.tick()
        if report.fault_flags:
            break
    assert report.fault_flags == FaultFlag.CART_ENCODER_STUCK
    assert report.device_state == DeviceState.STOPPING and report.applied_command == -20000
    for _ in range(1000):
        report = rig.tick()
        if report.device_state != DeviceState.STOPPING:
            break
    assert report.device_state == DeviceState.DISARMED and report.applied_command == 0


def test_a_brake_that_never_stops_the_cart_times_out(rig):
    cart = _moving_stop(rig)
    n = 0
    report = rig.tick(cart=cart)
    while report.device_state == DeviceState.STOPPING and n < 5000:
        cart += 30  # the cart keeps its speed: the brake has no effect
        report = rig.tick(cart=cart)
        n += 1
    # 250 ms + 2 * 30 000 / 217 300 s = 526 ms
    assert report.device_state == DeviceState.DISARMED and 520 <= n <= 530


def test_the_device_brakes_when_it_shuts_down(rig):
    rig.open()
    rig.arm()
    assert rig.command("shutdown")[1][0] == DeviceState.STOPPING


def test_arm_refusals_and_a_command_of_minus_32768(rig):
    rig.open()
    rig.switches = Switch.END_STOP_NEG  # pressed in DISARMED: no fault, but no ARM either
    rig.tick()
    answer = rig.answer(Arm)
    assert (answer.error, answer.detail) == (NackCode.END_STOP_ACTIVE, Switch.END_STOP_NEG)
    rig.switches = 0
    rig.tick()
    answer = rig.answer(Configure, **{**LIMITS, "pole_counts_per_rev": 1000})
    assert (answer.error, answer.detail) == (NackCode.CONFIG_MISMATCH, 4096)
    rig.arm()
    answer = rig.answer(ForceCommand, motor_command=-32767)  # above command_limit 26214
    assert isinstance(answer, Nack) and answer.error == NackCode.OUT_OF_RANGE


def test_an_endless_run_of_bytes_is_one_receive_error(rig):
    rig.open()
    before = rig.clock(0)[2]
    rig.command("rx " + "41" * 500)
    lines, state = rig.command("rx 00")
    assert state[2] - before == 1
    assert isinstance(rig.answer(ClearFault, fault_mask=0), Ack)  # and the next frame is read


def _armed(rig) -> None:
    rig.open()
    rig.arm()
    rig.tick()


def test_a_cart_that_accelerates_under_a_pole_that_stands_is_a_stuck_pole_encoder(rig):
    _armed(rig)
    cart, report = 0, None
    for k in range(1, 400):
        rig.send(ForceCommand, motor_command=8000)
        cart += k  # accelerating: 1 000 counts/s more every tick
        report = rig.tick(pole=0, cart=cart)
        if report.fault_flags:
            break
    assert report.fault_flags == FaultFlag.POLE_ENCODER_STUCK
    assert report.device_state == DeviceState.STOPPING  # braking needs only the cart encoder


def test_a_pole_balanced_on_a_cart_count_that_stands_is_a_stuck_cart_encoder(rig):
    _armed(rig)
    report = None
    for k in range(400):
        rig.send(ForceCommand, motor_command=1000)  # small forces: balancing
        pole = (0, 4, 8, 4)[(k // 20) % 4]  # turns back every 40 ms
        report = rig.tick(pole=pole, cart=5)
        if report.fault_flags:
            break
    assert report.fault_flags == FaultFlag.CART_ENCODER_STUCK


def test_a_cart_count_that_freezes_at_speed_is_a_stuck_cart_encoder(rig):
    _armed(rig)
    cart, report = 0, None
    for k in range(300):
        rig.send(ForceCommand, motor_command=1000)
        if k < 30:
            cart += 20  # 20 000 counts/s, above the motion check's 12 133 counts/s
        report = rig.tick(cart=cart)
        if report.fault_flags:
            break
    assert report.fault_flags == FaultFlag.CART_ENCODER_STUCK
    assert k - 30 <= 11  # within 10 ms of the last change (MOTION_STAND_US)


def test_the_negative_end_stop_while_armed_coasts(rig):
    _armed(rig)
    rig.send(ForceCommand, motor_command=-3000)
    rig.switches = Switch.END_STOP_NEG
    report = rig.tick()
    assert (report.fault_flags, report.applied_command, report.device_state) == \
        (FaultFlag.END_STOP_NEG, 0, DeviceState.DISARMED)
