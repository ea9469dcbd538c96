"""The device side of the serial protocol (``docs/protocol.md`` section 8), on the MuJoCo rig.

:class:`RigEmulator` is what the firmware would be: it reads host frames from a file descriptor
(the master end of a pseudo-terminal), checks them exactly as section 3.4 says (COBS, length,
CRC, type, direction, each failure counted in ``rx_errors`` and never acted on), runs the state
machine of section 8.1, and on every tick of its control period latches the two encoders
(quantised counts of the MuJoCo state), checks the end-stop switches and the watchdog, and sends
one STATE_REPORT. A valid FORCE_COMMAND acts at once (from the next physics step).

Real time: the tick schedule is absolute (``tick_k = t_configure + k T`` on
:func:`time.monotonic`), ``select`` sleeps until the earlier of the next tick's deadline, the
next queued output frame and host input; the physics is integrated to each event's instant. A
late wake-up never shifts the schedule: the ticks that are due are all processed (their samples
are taken at their own instants) and counted as ``tick_overruns``.

Lockstep (``options.lockstep``): while ARMED the device clock does not follow the wall clock; it
stands at the latest tick until a FORCE_COMMAND arrives, then jumps to the next tick (a report
that is dropped, damaged or held back does not reach the host, so the clock runs on to the next
tick until one intact report has been written). The device then waits for the host, never the
host for the device's scheduler, so the protocol and adapter logic can be tested without
depending on wall-clock scheduling. Outside ARMED the clock follows the wall clock from where it
stood.

The watchdog is as strict as a microcontroller's: a command gap longer than the timeout on the
device clock always trips it, also when the gap is the emulator's own late wake-up (the ticks
due are run before the input that waited meanwhile is read, and that input counts from when it
is read). The WATCHDOG record gives the emulator's own stall since the last command as
``own_stall_us``, for diagnosis; ``ftsmc rig-emulator`` runs under SCHED_FIFO where it may, so
that its stalls stay far below a watchdog time-out.

Every stop while ARMED is a braking stop done by the device itself (state STOPPING, section 8.6
of ``docs/protocol.md``; :mod:`.stopping`, :mod:`.stops`): DISARM, the watchdog, a command out of
range, the device's position limit, a stuck pole encoder, the host closing the port, an internal
fault, a HELLO, and the emulator's own shutdown. Only where braking is impossible (the cart
encoder lost, an end-stop switch, driver or e-stop) the motor goes off and the cart coasts.

The host closing the port (a pty whose slave nobody holds reads ``EIO``; a USB CDC device sees
DTR drop) ends the session: HOST_CLOSED and a braking stop if it was ARMED, then UNCONFIGURED,
no more ticks. While no host is attached the device polls every 50 ms and only keeps the physics
integrated, so an idle emulator costs almost nothing.

Fault injection (:class:`~ftsmc.envs.emulator.options.EmulatorOptions`) acts on STATE_REPORTs (drop,
delay, corrupt, truncate, extend, late host), on incoming host frames (``drop_rx_rate``) and on
the encoder samples (glitch, stuck sensor); every injection is recorded.
"""

from __future__ import annotations

import collections
import errno
import math
import os
import random
import select
import time
from collections.abc import Callable
from typing import Any

from ..hardware.protocol import (
    CONTROL_PERIOD_US_MAX,
    CONTROL_PERIOD_US_MIN,
    PROTOCOL_MAJOR,
    PROTOCOL_MINOR,
    WATCHDOG_TIMEOUT_US_MAX,
    Arm,
    ClearFault,
    Configure,
    DeviceHeartbeat,
    DeviceInfo,
    DeviceState,
    Disarm,
    FaultFlag,
    ForceCommand,
    Heartbeat,
    Hello,
    NackCode,
    SequenceCounter,
    StateReport,
    Switch,
    encode_frame,
)
from ..sensors import DelayLine, EncoderQuantizer
from .injections import EncoderInjections
from .link import DeviceLink
from .options import EmulatorOptions
from .physics import EmulatorPhysics
from .record import RecordedDevice, RecordWriter
from .stopping import DeviceStops
from .stops import CartVelocity

__all__ = ["FIRMWARE_VERSION", "RigEmulator"]

#: Firmware version the emulator reports in DEVICE_INFO.
FIRMWARE_VERSION = (0, 1, 0)
_FIRMWARE_BUILD = 0xE0E0_0001
#: An end-stop fault may be cleared once its switch has been open this long [us] (section 8.2).
_SWITCH_QUIET_US = 10_000
_END_STOP_FAULTS = ((Switch.END_STOP_NEG, FaultFlag.END_STOP_NEG),
                    (Switch.END_STOP_POS, FaultFlag.END_STOP_POS))
#: Longest select() wait while idle [s]: how fast a stop request is noticed.
_IDLE_WAIT_S = 0.05


class RigEmulator(DeviceStops, DeviceLink, RecordedDevice, EncoderInjections):
    """The emulated device on file descriptor ``fd`` (non-blocking; the pty's master end).

    Parameters
    ----------
    options : EmulatorOptions
    fd : int
        Read host frames from and write device frames to this descriptor.
    clock : callable
        Seconds on a monotonic clock (default :func:`time.monotonic`); power-up is its value at
        construction, and ``device_time_us`` counts from there.

    Attributes
    ----------
    counters : dict[str, int]
        Ticks, reports sent, host frames, ``rx_errors``, NACKs, faults, injections (``inj_*``),
        tick overruns and the largest lateness of a tick [us].
    """

    def __init__(self, options: EmulatorOptions, fd: int,
                 clock: Callable[[], float] = time.monotonic):
        self.options = options
        self.fd = fd
        os.set_blocking(fd, False)
        self._clock = clock
        self._boot_s = clock()
        self._lockstep = options.lockstep
        self._frozen_us: int | None = None  # lockstep: the device clock while it stands still
        self._skew_us = 0  # lockstep: device clock minus wall clock, after standing still
        self._awaiting_command = False
        self._intact_report_written = False
        self.host_attached = True
        self.physics = EmulatorPhysics(options)
        self._pole = EncoderQuantizer.rotary(options.pole_counts_per_rev)
        self._cart = EncoderQuantizer.linear(options.cart_counts_per_m)
        self._pole0 = self._pole.counts(options.theta0_rad)
        self._cart0 = self._cart.counts(options.x0_m)
        self._sensor_delay = DelayLine(options.sensor_delay_ticks)
        self._sensor_delay.reset((options.theta0_rad, options.x0_m))
        # The link's injections (dropped, damaged, late reports; DeviceLink) draw from here.
        self._rng = random.Random(options.seed)
        self._seq = SequenceCounter()

        self.state = DeviceState.UNCONFIGURED
        self.session_open = False
        self.session = 0  # the open session's nonce (0: none; never a valid nonce)
        self.foreign_frames = 0
        self.faults = 0
        self.switches = 0
        self.applied_command = 0
        self.last_command_seq = 0
        self._last_command_us = 0
        self._own_stall_us = 0  # the emulator's own late wake-ups since the last command
        self.rx_errors = 0
        self.period_us: int | None = None
        self.watchdog_us = 0
        self.command_limit = 0
        self.next_tick_us: int | None = None
        self.configuration: Configure | None = None
        self._velocity = CartVelocity()
        self._watch = None  # EncoderWatch of the configuration
        self._brake = None  # the braking stop under way (STOPPING)
        self._after_stop = DeviceState.DISARMED
        self._stop_x_range = (0.0, 0.0)  # the record's extremes of the true x in a stop
        self._rest_since_us: int | None = None
        self._motion: dict[str, Any] | None = None  # the record's follow-up after a stop
        self._armed_reports = 0
        self._first_arm_us: int | None = None
        self._stuck: tuple[int, int] | None = None
        self._switch_open_since = {Switch.END_STOP_NEG: 0, Switch.END_STOP_POS: 0}

        self._rx = b""
        self._discarding = False
        # Output FIFO of [due_us, data, droppable]; a held-back frame holds the ones behind it,
        # as on a real line.
        self._out: collections.deque[list[Any]] = collections.deque()
        self.counters: dict[str, int] = collections.Counter()
        self._record = RecordWriter(options.record) if options.record else None
        self._stopped = False

    # -- time ---------------------------------------------------------------------------------

    def now_us(self) -> int:
        """Device clock [us since power-up]."""
        if self._frozen_us is not None:
            return self._frozen_us
        return int((self._clock() - self._boot_s) * 1e6) + self._skew_us

    def _freeze_clock(self) -> None:
        if self._lockstep and self._frozen_us is None:
            self._frozen_us = self.now_us()
            self._awaiting_command = False  # send the first armed report without waiting

    def _thaw_clock(self) -> None:
        if self._frozen_us is not None:
            frozen, self._frozen_us = self._frozen_us, None
            self._skew_us += frozen - self.now_us()

    # -- main loop ----------------------------------------------------------------------------

    def serve(self, should_stop: Callable[[], bool]) -> None:
        """Run the device until ``should_stop()`` is true (checked at least every 50 ms)."""
        while not should_stop():
            if not self.host_attached and self.state is not DeviceState.STOPPING:
                self._wait_for_host()
            elif self._frozen_us is not None:
                self._lockstep_step()
            else:
                self._realtime_step()
        self.shutdown()

    def _realtime_step(self) -> None:
        """Sleep until the next deadline (tick, queued frame) or host input, then serve it."""
        now = self.now_us()
        wake = now + int(_IDLE_WAIT_S * 1e6)
        if self.next_tick_us is not None:
            wake = min(wake, self.next_tick_us)
        if self._out:
            wake = min(wake, self._out[0][0])
        # Sleep to the absolute deadline on the wall clock (no integer-us truncation, so the
        # loop does not spin on a deadline a fraction of a microsecond away).
        timeout = (wake - self._skew_us) * 1e-6 + self._boot_s - self._clock()
        # No host (a stop under way after it closed the port): the master end is always
        # readable (EIO), so sleep, and look for a new host with one read per wake-up.
        fds = [self.fd] if self.host_attached else []
        readable, _, _ = select.select(fds, [], [], max(0.0, timeout))
        # Strict watchdog: the ticks due are judged before the input that waited meanwhile,
        # which counts from now (a late wake-up of the emulator is a gap on the device clock).
        self._run_due_ticks()
        if readable or not self.host_attached:
            self._read()
            if self._frozen_us is None:  # an ARM just read starts lockstep: its step ticks
                self._run_due_ticks()
        if not self.host_attached:
            self._out.clear()
        self._flush()

    def _lockstep_step(self) -> None:
        """ARMED in lockstep: run ticks until one intact report is out, then wait for the
        host's command (or any other frame) without a deadline."""
        if not self._awaiting_command:
            self._frozen_us = self.next_tick_us
            self._intact_report_written = False
            self._run_due_ticks()
            self._flush()
            self._awaiting_command = self._intact_report_written
            wait = 0.0
        else:
            wait = _IDLE_WAIT_S
        readable, _, _ = select.select([self.fd], [], [], wait)
        if readable:
            self._read()

    def _wait_for_host(self) -> None:
        """No host holds the port: keep the (motor-off) physics in real time, poll for one."""
        time.sleep(_IDLE_WAIT_S)
        now = self.now_us()
        self.physics.advance_to(now * 1e-6)
        self._follow_motion(now)
        self._read()

    def _host_hung_up(self) -> None:
        """The host closed the port: the session ends (a braking stop and HOST_CLOSED if it was
        ARMED, then UNCONFIGURED, no ticks)."""
        now = self.now_us()
        self.host_attached = False
        self.counters["host_hangups"] += 1
        self._event("host_hangup")
        if self.state is DeviceState.ARMED:
            self._latch(FaultFlag.HOST_CLOSED, now, detail="host closed the port while armed")
        self._end_session(now)
        self.session_open = False
        self.session = 0
        self._out.clear()
        self._rx = b""
        self._discarding = False

    def _end_session(self, now: int) -> None:
        """To UNCONFIGURED (no ticks) now, or when the stop under way ends."""
        if self.state is DeviceState.STOPPING:
            self._after_stop = DeviceState.UNCONFIGURED
            return
        self._motor_off()
        self._set_state(DeviceState.UNCONFIGURED, now)
        self.next_tick_us = None

    def shutdown(self) -> None:
        """Brake to rest if armed (in real time), motor off, final counters to
        ``options.stats``, record closed. Idempotent."""
        if self._stopped:
            return
        self._stopped = True
        try:
            self.brake_before_exit()
        except Exception as exc:  # the loop itself failed: nothing left but motor off
            self._event("shutdown_brake_failed", error=repr(exc))
        self._motor_off()
        self._end_follow(self.now_us(), still=False)
        self._close_record()

    def _read(self) -> None:
        try:
            data = os.read(self.fd, 4096)
        except BlockingIOError:
            data = None
        except OSError as exc:
            if exc.errno != errno.EIO:  # Linux: EIO when no process holds the host end
                raise
            if self.host_attached:
                self._host_hung_up()
            return
        if not self.host_attached:
            self.host_attached = True
            self.counters["host_attaches"] += 1
            self._event("host_attach")
        if data:
            self._feed(data)

    def _run_due_ticks(self) -> None:
        if self.next_tick_us is None:
            return
        now = self.now_us()
        stall = now - self.next_tick_us - self.period_us
        if stall > 0 and self.state is DeviceState.ARMED:
            # The emulator itself did not run (an MCU never stalls). Recorded for diagnosis
            # only: the watchdog judges the gap on the device clock all the same.
            self._own_stall_us += stall
        due = 0
        while self.next_tick_us is not None and self.next_tick_us <= now:
            lateness = now - self.next_tick_us
            self._tick(self.next_tick_us)
            if self.next_tick_us is None:
                break
            self.next_tick_us += self.period_us
            due += 1
            if lateness > self.counters["max_tick_lateness_us"]:
                self.counters["max_tick_lateness_us"] = lateness
        if due > 1:
            self.counters["tick_overruns"] += due - 1
            if self.options.overrun_fault:
                self._latch(FaultFlag.INTERNAL, now, detail=f"{due - 1} ticks overrun")

    # -- state machine (section 8.1) --------------------------------------------------------------

    def _handle(self, m, now: int) -> None:
        t = type(m)
        if t is ForceCommand:
            self._on_force_command(m, now)
        elif t is Heartbeat:
            # Ticking: the inputs of the newest tick, as in its STATE_REPORT; before CONFIGURE
            # (no ticks) the switches read at the cart's position now (protocol 3.0).
            switches = self.switches if self.next_tick_us is not None else \
                self._end_stop_switches(self.physics.x)
            self._send(DeviceHeartbeat(self._seq.next(), m.seq, now, int(self.state), self.faults,
                                       switches))
        elif t is Hello:
            self._on_hello(m, now)
        elif t is Configure:
            self._on_configure(m, now)
        elif t is Arm:
            self._on_arm(m, now)
        elif t is Disarm:
            self._event("rx", type="DISARM", seq=m.seq)
            if self.state is DeviceState.ARMED:
                self._begin_stop(now, "DISARM")
            self._ack(m)
        elif t is ClearFault:
            self._on_clear_fault(m, now)

    def _on_force_command(self, m: ForceCommand, now: int) -> None:
        self._event("rx", type="FORCE_COMMAND", seq=m.seq, command=m.motor_command)
        if self.state is not DeviceState.ARMED:
            return self._nack(m.TYPE, m.seq, NackCode.NOT_ARMED, int(self.state))
        if abs(m.motor_command) > self.command_limit:
            self._latch(FaultFlag.COMMAND_RANGE, now, detail=f"command {m.motor_command}")
            return self._nack(m.TYPE, m.seq, NackCode.OUT_OF_RANGE, self.command_limit)
        self._apply_command(m.motor_command, now)
        self.last_command_seq = m.seq
        self._last_command_us = now
        self._own_stall_us = 0
        self.counters["commands_applied"] += 1
        self._awaiting_command = False  # lockstep: the clock may run to the next tick

    def _on_hello(self, m: Hello, now: int) -> None:
        self._event("rx", type="HELLO", seq=m.seq)
        if self.state is DeviceState.ARMED:
            self._begin_stop(now, "HELLO")  # a host that restarted: brake, then UNCONFIGURED
        self._end_session(now)
        if m.protocol_major != PROTOCOL_MAJOR:
            self.session_open = False
            self.session = 0
            return self._nack(m.TYPE, m.seq, NackCode.INCOMPATIBLE_VERSION,
                              PROTOCOL_MAJOR + 256 * PROTOCOL_MINOR)
        if m.session == 0:
            self.session_open = False
            self.session = 0
            return self._nack(m.TYPE, m.seq, NackCode.WRONG_SESSION, 0)
        self.session_open = True
        self.session = m.session
        self.foreign_frames = 0
        o = self.options
        self._send(DeviceInfo(self._seq.next(), m.seq, PROTOCOL_MAJOR, PROTOCOL_MINOR,
                              *FIRMWARE_VERSION, _FIRMWARE_BUILD, o.device_id,
                              o.pole_counts_per_rev, o.cart_counts_per_rev, m.session))

    def _on_configure(self, m: Configure, now: int) -> None:
        self._event("rx", type="CONFIGURE", seq=m.seq, period_us=m.control_period_us,
                    watchdog_us=m.watchdog_timeout_us, command_limit=m.command_limit)
        if not self.session_open or self.state is DeviceState.ARMED:
            return self._nack(m.TYPE, m.seq, NackCode.BAD_STATE, int(self.state))
        period, watchdog, limit = m.control_period_us, m.watchdog_timeout_us, m.command_limit
        if not CONTROL_PERIOD_US_MIN <= period <= CONTROL_PERIOD_US_MAX:
            return self._nack(m.TYPE, m.seq, NackCode.BAD_CONFIG, 1)
        if not 2 * period <= watchdog <= WATCHDOG_TIMEOUT_US_MAX:
            return self._nack(m.TYPE, m.seq, NackCode.BAD_CONFIG, 2)
        if not 1 <= limit <= self.options.max_command:
            return self._nack(m.TYPE, m.seq, NackCode.BAD_CONFIG, 3)
        bad = self._bad_safety_field(m)
        if bad:
            return self._nack(m.TYPE, m.seq, NackCode.BAD_CONFIG, bad)
        for asked, own in ((m.pole_counts_per_rev, self.options.pole_counts_per_rev),
                           (m.cart_counts_per_rev, self.options.cart_counts_per_rev)):
            if asked and own and asked != own:
                return self._nack(m.TYPE, m.seq, NackCode.CONFIG_MISMATCH, own)
        restart = self.next_tick_us is None or period != self.period_us
        self.period_us, self.watchdog_us, self.command_limit = period, watchdog, limit
        self.configuration = m
        self._watch = self._new_watch()
        if restart:
            self.next_tick_us = now + period
        if self.state is DeviceState.STOPPING:
            self._after_stop = DeviceState.DISARMED  # the stop goes on with its own settings
        else:
            self._velocity.reset()
            self._rest_since_us = None
            self._set_state(DeviceState.DISARMED, now)
        self._ack(m)

    @staticmethod
    def _bad_safety_field(m: Configure) -> int:
        """Index (section 7, CONFIGURE) of the first safety field out of range, else 0."""
        checks = (
            (7, m.position_min_counts < m.position_max_counts),
            (8, 1 <= m.brake_command <= m.command_limit),
            (9, m.brake_decel_counts_s2 >= 1),
            (10, 2 * m.control_period_us <= m.stuck_window_us <= WATCHDOG_TIMEOUT_US_MAX),
            (11, m.stuck_command >= 1),
        )
        return next((index for index, ok in checks if not ok), 0)

    def _on_arm(self, m: Arm, now: int) -> None:
        self._event("rx", type="ARM", seq=m.seq)
        if self.state is not DeviceState.DISARMED:
            return self._nack(m.TYPE, m.seq, NackCode.BAD_STATE, int(self.state))
        if self.faults:
            return self._nack(m.TYPE, m.seq, NackCode.FAULT_LATCHED, self.faults)
        if self.switches:
            return self._nack(m.TYPE, m.seq, NackCode.END_STOP_ACTIVE, self.switches)
        self._motor_off()
        self._last_command_us = now  # the ARM counts as a command 0 for the watchdog
        self._own_stall_us = 0
        self._watch.reset(None, 0, 0)
        self._armed_reports = 0
        if self._first_arm_us is None:
            self._first_arm_us = now
        self._set_state(DeviceState.ARMED, now)
        self._ack(m)

    def _on_clear_fault(self, m: ClearFault, now: int) -> None:
        self._event("rx", type="CLEAR_FAULT", seq=m.seq, mask=m.fault_mask)
        clearable = self.faults & m.fault_mask
        for switch, fault in _END_STOP_FAULTS:
            if clearable & fault and (self.switches & switch or
                                      now - self._switch_open_since[switch] < _SWITCH_QUIET_US):
                clearable &= ~fault  # the cause is still there (or was, within 10 ms)
        self.faults &= ~clearable
        if clearable:
            self._event("clear", cleared=clearable, remaining=self.faults)
        remaining = self.faults & m.fault_mask
        if remaining:
            return self._nack(m.TYPE, m.seq, NackCode.FAULT_PERSISTS, remaining)
        self._ack(m)

    def _set_state(self, new: DeviceState, now: int) -> None:
        if new is not self.state:
            self._event("state", old=self.state.name, new=new.name)
            self.state = new
            if new is DeviceState.ARMED:
                self._freeze_clock()
            else:
                self._thaw_clock()

    def _motor_off(self) -> None:
        self.applied_command = 0
        self.physics.set_force(0.0)

    def _apply_command(self, command: int, now: int) -> None:
        """Integrate with the old force up to ``now`` (never past the next tick: its sample must
        be taken at its own instant), then hold ``command``."""
        until = now if self.next_tick_us is None else min(now, self.next_tick_us)
        self.physics.advance_to(until * 1e-6)
        self.applied_command = command
        self.physics.set_force(self._force(command))

    def _force(self, command: int) -> float:
        o = self.options
        f = command / 32767
        if abs(f) <= o.deadband_fraction:
            return 0.0
        return math.copysign((abs(f) - o.deadband_fraction) / (1.0 - o.deadband_fraction)
                             * o.newtons_per_full_scale, f)

    # -- the tick --------------------------------------------------------------------------------

    def _tick(self, tick_us: int) -> None:
        physics = self.physics
        physics.advance_to(tick_us * 1e-6)
        self.counters["ticks"] += 1
        if physics.warning is not None and not self.faults & FaultFlag.INTERNAL:
            self._latch(FaultFlag.INTERNAL, tick_us, detail=physics.warning)
        x = physics.x
        switches = self._end_stop_switches(x)
        for switch in (Switch.END_STOP_NEG, Switch.END_STOP_POS):
            if switch & self.switches and not switch & switches:
                self._switch_open_since[switch] = tick_us
        self.switches = int(switches)
        pole, cart = self._encoders(tick_us, *self._sensor_delay.push((physics.theta, x)))
        velocity = self._velocity.update(tick_us, cart)
        self._track_rest(tick_us, velocity)
        self._follow_motion(tick_us)
        if self.state in (DeviceState.ARMED, DeviceState.STOPPING):
            for switch, fault in _END_STOP_FAULTS:
                if switches & switch:
                    self._latch(fault, tick_us, x_m=x, v_m_s=physics.x_dot)
            if self.state is DeviceState.ARMED and \
                    tick_us - self._last_command_us > self.watchdog_us:
                self._latch(FaultFlag.WATCHDOG, tick_us, last_command_us=self._last_command_us,
                            latency_us=tick_us - self._last_command_us,
                            own_stall_us=self._own_stall_us, timeout_us=self.watchdog_us)
            if self.state in (DeviceState.ARMED, DeviceState.STOPPING):
                self._device_checks(tick_us, pole, cart, velocity)
            if self.state is DeviceState.STOPPING:
                self._brake_tick(tick_us, velocity)
        report = StateReport(self._seq.next(), tick_us, pole, cart, self.applied_command,
                             self.last_command_seq, self.faults, self.switches, int(self.state),
                             self.rx_errors, self.foreign_frames)
        self._send_report(encode_frame(report), tick_us)

    def _end_stop_switches(self, x_m: float) -> int:
        """The end-stop bits of ``switches`` for the cart at ``x_m`` [m] (pressed at
        ``abs(x_m) >= end_stop_m``)."""
        stop = self.options.end_stop_m
        return int((Switch.END_STOP_NEG if x_m <= -stop else 0) |
                   (Switch.END_STOP_POS if x_m >= stop else 0))

    def _encoders(self, tick_us: int, theta: float, x: float) -> tuple[int, int]:
        pole = self._pole.counts(theta) - self._pole0
        cart = self._cart.counts(x) - self._cart0
        return self._inject(tick_us, pole, cart, x_m=self.physics.x, v_m_s=self.physics.x_dot)

