"""One session with the device: :class:`DeviceSession`.

It owns the port (:class:`~ftsmc.envs.hardware.transport.SerialTransport`), the handshake (HELLO,
DEVICE_INFO checked against the calibration), the configuration, requests and their ACK/NACK,
the stream of state reports with the host's map of the device clock, the adapter's
:class:`~ftsmc.envs.hardware.lifecycle.Lifecycle` and its latched faults, the process's SIGTERM
guard (:mod:`ftsmc.envs.signals`) and the optional SCHED_FIFO priority. Every stop sends zero force,
then DISARM (:meth:`DeviceSession.stop_motor`); the device watchdog is the backstop when even that
cannot be sent.

Clock map: the device clock is mapped to :func:`time.perf_counter` by the lowest-latency report
seen (a minimum tracker that follows a device clock up to 200 ppm slower), so report ``k`` is
expected at ``offset + t_k``. The link is lost when no report arrives ``link_timeout_s`` after
the later of its expected time and the moment the host started waiting for it: a host that was
itself descheduled past a deadline first reads what has arrived, and a device whose clock
stands still between commands (the emulator's lockstep mode) is waited for from the command.

Identity (protocol 2.0): the handshake refuses a symlink that no longer leads to the device
that made it (:func:`~ftsmc.envs.hardware.transport.check_link`), a DEVICE_INFO of another
session or, when the calibration names one, of another ``device_id``. Every report's
``foreign_frames`` is watched: frames of another session that reached the device since the
HELLO (it dropped them) are counted (:attr:`DeviceSession.foreign_frames`) and said in one
line on stderr; the adapter stops an armed run on them.

Stopping: :meth:`DeviceSession.stop_motor` sends zero and DISARM and confirms the stop: the
DISARM's ACK, then a report whose state is no longer ARMED or STOPPING (the device may brake
for up to :data:`DISARM_BRAKE_S`). An unanswered DISARM is sent again, each time with the zero
command and the resync 0x00, until ``link_timeout_s`` passes without an answer; then the link
is declared lost. The result is a lifecycle note and :attr:`DeviceSession.disarm`.
"""

from __future__ import annotations

import atexit
import contextlib
import secrets
import sys
import time
import weakref
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from ..signals import SigtermGuard
from .lifecycle import (
    AdapterState,
    CalibrationMismatchError,
    DeviceRefusedError,
    FaultLatchedError,
    HandshakeError,
    HardwareError,
    Lifecycle,
    LinkLostError,
)
from .options import HardwareOptions
from .protocol import (
    PROTOCOL_MAJOR,
    Ack,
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
    Nack,
    NackCode,
    SequenceCounter,
    SequenceTracker,
    StateReport,
    Switch,
    encode_frame,
)
from .realtime import RealtimeSettings
from .transport import SerialTransport, TransportError, check_link

__all__ = ["DISARM_BRAKE_S", "DeviceSession", "DisarmRecord", "fault_names"]

#: Clock drift the offset tracker follows without bias [1] (crystals: < 100 ppm).
_DRIFT = 2e-4
#: How long one DISARM waits for its answer before it is sent again [s] (answers are due
#: within 2 ms, section 9; a host or device descheduled on a loaded machine takes longer).
ANSWER_TIMEOUT_S = 0.05
#: Longest the device may report STOPPING after a DISARM [s]: its braking stop from the
#: highest speed the plausibility check admits (5 m/s) at the deceleration CONFIGURE assumes
#: for the reference rig (half of 20 N / 1.1 kg, 9.1 m/s^2) takes 0.55 s; 3 s leaves room for a
#: heavier cart or a lower brake force.
DISARM_BRAKE_S = 3.0
#: Reports kept between two reads (only the newest is answered; the rest are counted).
_INBOX_MAX = 64
_OPEN: weakref.WeakSet = weakref.WeakSet()


def _close_all_at_exit() -> None:
    for session in list(_OPEN):
        with contextlib.suppress(Exception):
            session.close()


atexit.register(_close_all_at_exit)


def fault_names(flags: int) -> str:
    """``"WATCHDOG|END_STOP_POS"`` for a fault bit set (``"none"`` for 0)."""
    names = [f.name for f in FaultFlag if flags & f]
    unknown = flags & ~sum(int(f) for f in FaultFlag)
    if unknown:
        names.append(f"reserved {unknown:#06x}")
    return "|".join(names) or "none"


def switch_names(bits: int) -> list[str]:
    """``["END_STOP_POS"]`` for the ``switches`` bits set (section 8.3: 1 = pressed, or a
    broken wire); a reserved bit is named by its value."""
    names = [s.name for s in Switch if bits & s]
    unknown = bits & ~sum(int(s) for s in Switch)
    return names + ([f"reserved {unknown:#04x}"] if unknown else [])


def device_limits(o: HardwareOptions) -> tuple[int, int, int, int, int, int]:
    """CONFIGURE's device-side safety fields for options ``o``: ``(position_min_counts,
    position_max_counts, brake_command, brake_decel_counts_s2, stuck_window_us,
    stuck_command)``.

    The device's own position limit is the end-stop position of the calibration; it brakes
    with the full force limit and assumes half the deceleration that force gives the moving
    mass (the calibration's model, else 1.5 kg: a conservative figure for the reference rig).
    """
    cal = o.calibration
    counts_per_m = cal.cart_counts_per_m

    def counts(x_m: float) -> int:
        return cal.cart_reference_counts + round((x_m - cal.cart_reference_m) * counts_per_m)

    low, high = sorted((counts(-cal.end_stop_m), counts(cal.end_stop_m)))
    command_limit = cal.command_limit(o.force_limit_n)
    model = cal.model
    mass_kg = 1.5 if model is None else model.cart_mass_kg + model.pole_mass_kg
    decel = max(1, round(0.5 * o.force_limit_n / mass_kg * counts_per_m))
    stuck_command = min(command_limit, max(1, cal.motor_command(o.stuck_force_n)))
    return (low, high, command_limit, decel, round(o.stuck_window_s * 1e6), stuck_command)


@dataclass(frozen=True)
class DisarmRecord:
    """How the last DISARM ended.

    Attributes
    ----------
    confirmed : bool
        ACK received and a report said the device is no longer ARMED or STOPPING.
    retries : int
        DISARMs sent again because the one before was not answered.
    elapsed_s : float
        From the first DISARM to the confirming report (or to giving up) [s].
    detail : str
        The lifecycle note.
    """

    confirmed: bool
    retries: int
    elapsed_s: float
    detail: str


def _nack_name(code: int) -> str:
    try:
        return NackCode(code).name
    except ValueError:  # a code of a newer minor version: still a refusal
        return str(code)


class DeviceSession:
    """The link to one device (see the module docstring).

    Parameters
    ----------
    options : HardwareOptions
    on_fault : callable ``(reason, flags)``
        Called for every latched fault (host or device) and lost link, before the motor stop.

    Attributes
    ----------
    lifecycle : Lifecycle
    device_info : DeviceInfo or None
    faults : list of str; fault_flags : int
        Latched faults until :meth:`clear_faults`.
    tick_us : int; report : StateReport or None
        The newest report taken (:meth:`next_report`, :meth:`fresh_report`).
    offset_s : float or None
        Host time of device time 0 [s, perf_counter].
    foreign_frames : int
        Frames of another session the device dropped since this session's HELLO.
    disarm : DisarmRecord or None
        How the last DISARM ended (None: none since :meth:`forget_disarm`).
    realtime : RealtimeSettings
        SCHED_FIFO and locked memory while connected, no garbage collection while armed.
    """

    def __init__(self, options: HardwareOptions, on_fault: Callable[[str, int], None]):
        self.options = options
        self._on_fault = on_fault
        self.lifecycle = Lifecycle()
        self.transport: SerialTransport | None = None
        self.seq = SequenceCounter()
        #: This session's nonce (protocol 2.0): in every host frame; never 0.
        self.nonce = 1 + secrets.randbelow(0xFFFFFFFF)
        self.device_seq = SequenceTracker()
        # (arrival_s, StateReport) not yet taken, the newest last; _queued counts them all.
        self._inbox: deque = deque(maxlen=_INBOX_MAX)
        self._queued = 0
        self._answers: deque = deque(maxlen=64)  # other device messages
        self._signals = SigtermGuard()
        self.realtime = RealtimeSettings(options.realtime)
        self.foreign_frames = 0
        self._foreign_seen: int | None = None  # the last report's count (None: not yet ours)
        self.disarm: DisarmRecord | None = None
        self.device_info: DeviceInfo | None = None
        self.faults: list[str] = []
        self.fault_flags = 0
        self.offset_s: float | None = None
        self.tick_us = 0
        self.report: StateReport | None = None

    # -- opening and closing ------------------------------------------------------------------

    def connect(self) -> StateReport:
        """Open the port, handshake, configure; returns the first report after CONFIGURE."""
        o = self.options
        self.nonce = 1 + secrets.randbelow(0xFFFFFFFF)  # a new session: frames of any other
        self.foreign_frames = 0  # ... connection, an earlier one included, are foreign
        self._foreign_seen = None
        self._open_port()
        try:
            self._handshake()
            report = self._configure()
        except BaseException:
            self._drop_transport()
            raise
        if o.handle_signals:
            self._signals.acquire()
        self.realtime.acquire()
        _OPEN.add(self)
        self.lifecycle.to(AdapterState.CONFIGURED, "handshake and configuration done")
        return report

    def _open_port(self) -> None:
        o = self.options
        stale = check_link(o.port)
        if stale is not None:
            raise HandshakeError(f"refusing {stale}")
        try:
            self.transport = SerialTransport(o.port, baudrate=o.baudrate)
        except TransportError as exc:
            raise HandshakeError(f"cannot open {o.port!r}: {exc}") from exc

    def close(self) -> None:
        """Zero force and DISARM if armed, then close the port. Idempotent."""
        if self.lifecycle.state is AdapterState.DISCONNECTED and self.transport is None:
            return
        try:
            if self.lifecycle.armed:
                self.stop_motor("close")
        finally:
            self._drop_transport()
            self._signals.release()
            self.realtime.release()
            _OPEN.discard(self)
            self.lifecycle.to(AdapterState.DISCONNECTED, "close")

    @property
    def closed(self) -> bool:
        return self.lifecycle.state is AdapterState.DISCONNECTED and self.transport is None

    def _drop_transport(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    def _handshake(self) -> None:
        o = self.options
        info = None
        for _ in range(o.handshake_retries):
            seq = self.seq.next()
            self.send(Hello(seq, session=self.nonce))
            deadline = time.monotonic() + o.handshake_timeout_s
            while info is None and time.monotonic() < deadline:
                for m in self.receive(max(0.0, deadline - time.monotonic())):
                    if isinstance(m, DeviceInfo) and m.hello_seq == seq:
                        info = m
                    elif isinstance(m, Nack) and m.rejected_seq == seq and \
                            m.error == NackCode.INCOMPATIBLE_VERSION:
                        raise HandshakeError(
                            f"device speaks protocol {m.detail & 0xFF}.{m.detail >> 8}, host "
                            f"{PROTOCOL_MAJOR}.x: incompatible")
            if info is not None:
                break
        if info is None:
            raise HandshakeError(f"no DEVICE_INFO from {o.port!r} after {o.handshake_retries} "
                                 f"HELLOs of {o.handshake_timeout_s * 1e3:.0f} ms")
        self._check_device(info)
        self.device_info = info
        self._foreign_seen = 0  # the device counts from 0 after this HELLO

    def _check_device(self, info: DeviceInfo) -> None:
        cal = self.options.calibration
        if info.protocol_major != PROTOCOL_MAJOR:
            raise HandshakeError(f"device protocol {info.protocol_major}.{info.protocol_minor}, "
                                 f"host {PROTOCOL_MAJOR}.x: incompatible")
        if info.session != self.nonce:
            raise HandshakeError(f"DEVICE_INFO names session {info.session:#010x}, not this "
                                 f"host's {self.nonce:#010x}: another host shares the link")
        if cal.device_id is not None and info.device_id != cal.device_id:
            raise CalibrationMismatchError(
                "calibration.device.id", f"device_id {info.device_id:#010x} is not the "
                f"calibrated rig {cal.device_id:#010x}", info.device_id)
        for name, own, device in (("pole", cal.pole_counts_per_rev, info.pole_counts_per_rev),
                                  ("cart", cal.cart_counts_per_rev, info.cart_counts_per_rev)):
            if own and device and own != device:
                raise CalibrationMismatchError(
                    f"calibration.{name}_encoder.counts_per_rev", f"{name} encoder: device has "
                    f"{device} counts/rev, the calibration {own}", own)

    def _configure(self) -> StateReport:
        o, cal = self.options, self.options.calibration
        seq = self.seq.next()
        self.send(Configure(seq, o.period_us, o.watchdog_us, cal.command_limit(o.force_limit_n),
                            cal.pole_counts_per_rev, cal.cart_counts_per_rev,
                            *device_limits(o), session=self.nonce))
        answer = self.await_answer(Configure.TYPE, seq)
        if isinstance(answer, Nack):
            raise DeviceRefusedError(f"CONFIGURE refused: {_nack_name(answer.error)} "
                                     f"(detail {answer.detail})", answer.error, answer.detail)
        return self.fresh_report()

    # -- messages -------------------------------------------------------------------------------

    def _require_transport(self) -> SerialTransport:
        t = self.transport
        if t is None:
            raise LinkLostError("; ".join(self.faults) or "link lost")
        return t

    def send(self, message) -> None:
        """Send one message; a failed write loses the link (:class:`LinkLostError`)."""
        t = self._require_transport()
        try:
            t.send(message)
        except TransportError as exc:
            self.lose_link(str(exc))

    def send_force(self, motor_command: int) -> tuple[int, float]:
        """Send a FORCE_COMMAND; returns its ``(seq, departure [s, perf_counter])``."""
        seq = self.seq.next()
        self.send(ForceCommand(seq, motor_command, session=self.nonce))
        return seq, time.perf_counter()

    def receive(self, timeout_s: float) -> list:
        """Read what arrives within ``timeout_s``; reports go to the inbox (and the clock
        map), the rest is returned (and kept for :meth:`await_answer`)."""
        t = self._require_transport()
        try:
            messages = t.receive(timeout_s)
        except TransportError as exc:
            self.lose_link(str(exc))
        if not messages:
            return messages
        arrival = time.perf_counter()
        others = []
        for m in messages:
            self.device_seq.observe(m.seq)
            if type(m) is StateReport:
                self._track_clock(arrival, m.device_time_us)
                if m.foreign_frames != self._foreign_seen:
                    self._count_foreign(m.foreign_frames)
                if m.device_time_us > self.tick_us or self.report is None:
                    self._inbox.append((arrival, m))
                    self._queued += 1
            else:
                others.append(m)
                self._answers.append(m)
        return others

    def _count_foreign(self, count: int) -> None:
        seen = self._foreign_seen
        if seen is None:  # a report of the session before this one's HELLO
            return
        new = (count - seen) & 0xFFFF
        self._foreign_seen = count
        first = self.foreign_frames == 0
        self.foreign_frames += new
        if first:
            text = (f"the device on {self.options.port!r} dropped {new} frames of another "
                    "session: another process writes to this link")
            self.lifecycle.note(text)
            print(f"ftsmc: {text}", file=sys.stderr, flush=True)

    def _track_clock(self, arrival_s: float, device_time_us: int) -> None:
        sample = arrival_s - device_time_us * 1e-6
        offset = self.offset_s
        if offset is None or sample < offset:
            self.offset_s = sample
        else:  # follow a device clock slower than the host's by up to _DRIFT
            self.offset_s = min(sample, offset + _DRIFT * self.options.dt)

    def await_answer(self, request_type: int, seq: int, raise_on_timeout: bool = True,
                     timeout_s: float | None = None):
        """The ACK or NACK of the request (``request_type``, ``seq``), or None after
        ``timeout_s`` (default: the link time-out; a lost link if ``raise_on_timeout``)."""
        if timeout_s is None:
            timeout_s = max(ANSWER_TIMEOUT_S, self.options.link_timeout_s)
        deadline = time.monotonic() + timeout_s
        expired = False
        while True:
            for m in list(self._answers):
                if (type(m) is Ack and m.acked_type == request_type and m.acked_seq == seq) or \
                        (type(m) is Nack and m.rejected_type == request_type
                         and m.rejected_seq == seq):
                    self._answers.clear()
                    return m
            if expired:
                if raise_on_timeout:
                    self.lose_link(f"no answer to request type {request_type:#04x} within "
                                   f"{timeout_s * 1e3:.0f} ms")
                return None
            remaining = deadline - time.monotonic()
            expired = remaining <= 0  # one more read after the deadline, then judge
            self.receive(max(0.0, remaining))

    def heartbeat(self) -> DeviceHeartbeat:
        """HEARTBEAT and its DEVICE_HEARTBEAT: the device's state, latched faults and live
        switches (protocol 3.0) in any state, before CONFIGURE too. It does not feed the armed
        watchdog. No answer within the link time-out loses the link; a NACK refuses."""
        seq = self.seq.next()
        self.send(Heartbeat(seq, session=self.nonce))
        timeout_s = max(ANSWER_TIMEOUT_S, self.options.link_timeout_s)
        deadline = time.monotonic() + timeout_s
        while True:
            for m in list(self._answers):
                if type(m) is DeviceHeartbeat and m.echo_seq == seq:
                    self._answers.remove(m)
                    return m
                if type(m) is Nack and (m.rejected_type, m.rejected_seq) == (Heartbeat.TYPE, seq):
                    raise DeviceRefusedError(f"HEARTBEAT refused: {_nack_name(m.error)}",
                                             m.error, m.detail)
            remaining = deadline - time.monotonic()
            if remaining <= 0:  # the reads below ran past the deadline: judge after them
                self.lose_link(f"no DEVICE_HEARTBEAT within {timeout_s * 1e3:.0f} ms")
            self.receive(max(0.0, remaining))

    # -- state reports --------------------------------------------------------------------------

    def next_report(self) -> tuple[StateReport, float, int]:
        """Wait for the next report and take the newest if several are queued; returns
        ``(report, arrival [s], stale)`` (``stale``: older ones skipped)."""
        inbox = self._inbox
        if not inbox:
            o = self.options
            expected = self.offset_s + (self.tick_us + o.period_us) * 1e-6
            deadline = max(expected, time.perf_counter()) + o.link_timeout_s
            while not inbox:
                # Read before judging: a host that was itself descheduled past the deadline
                # finds the reports waiting, and the link is fine.
                self.receive(max(0.0, deadline - time.perf_counter()))
                if not inbox and time.perf_counter() >= deadline:
                    self.lose_link(f"no state report within {o.link_timeout_s * 1e3:.0f} ms "
                                   "of its expected arrival (host-side watchdog)")
        self.receive(0.0)  # whatever else has already arrived: answer only the newest
        arrival, report = inbox.pop()
        stale = self._queued - 1
        self._drop_inbox()
        self.tick_us = report.device_time_us
        self.report = report
        return report, arrival, stale

    def fresh_report(self) -> StateReport:
        """A report newer than any seen so far (waits up to the link time-out + 2 periods)."""
        o = self.options
        self._drop_inbox()
        deadline = time.perf_counter() + o.link_timeout_s + 2 * o.dt
        while not self._inbox:
            self.receive(max(0.0, deadline - time.perf_counter()))
            if not self._inbox and time.perf_counter() >= deadline:
                if self.report is None:
                    raise HandshakeError("the device sends no state reports after CONFIGURE")
                self.lose_link("no state report (host-side watchdog)")
        if self.report is None:
            _, report = self._inbox.pop()
            self._drop_inbox()
            self.tick_us, self.report = report.device_time_us, report
            return report
        return self.next_report()[0]

    def _drop_inbox(self) -> None:
        self._inbox.clear()
        self._queued = 0

    # -- arming, stopping, faults ---------------------------------------------------------------

    def arm(self) -> StateReport:
        """ARM and wait for its ACK and the first armed report (returned)."""
        seq = self.seq.next()
        self.send(Arm(seq, session=self.nonce))
        answer = self.await_answer(Arm.TYPE, seq)
        if isinstance(answer, Nack):
            pressed = (f": {'|'.join(switch_names(answer.detail))} pressed"
                       if answer.error == NackCode.END_STOP_ACTIVE else "")
            raise DeviceRefusedError(f"ARM refused: {_nack_name(answer.error)} (detail "
                                     f"{answer.detail:#x}){pressed}", answer.error, answer.detail)
        self.lifecycle.to(AdapterState.ARMED, "ARM acknowledged")
        self.realtime.pause_gc()  # no collection pass inside the armed loop
        # Reports sampled before the ARM say DISARMED: start from the first armed one (a device
        # in lockstep sends exactly one and then waits for a command, so none may be dropped).
        deadline = time.perf_counter() + self.options.link_timeout_s
        while True:
            report = self.next_report()[0]
            if report.device_state == DeviceState.ARMED or report.fault_flags or \
                    time.perf_counter() > deadline:
                break
        if report.device_state != DeviceState.ARMED:
            reason = (f"device not armed after ARM (state {DeviceState(report.device_state).name}"
                      f", faults {fault_names(report.fault_flags)})")
            self.latch_fault(reason, report.fault_flags)
            raise FaultLatchedError(reason)
        return report

    def _send_zero_and_disarm(self, t: SerialTransport) -> int:
        # The zero command is preceded by a 0x00 so that the device drops any fragment an
        # interrupted write (Ctrl-C, SIGTERM) may have left, instead of merging it with it.
        t.send_frame(b"\x00" + encode_frame(ForceCommand(self.seq.next(), 0,
                                                           session=self.nonce)))
        seq = self.seq.next()
        t.send(Disarm(seq, session=self.nonce))
        return seq

    def stop_motor(self, reason: str) -> None:
        """Zero force, DISARM, and confirm the stop (module docstring); to ``configured``, or
        ``fault`` if the link fails meanwhile or the device does not confirm. Never raises for
        the link: the device watchdog is the backstop."""
        try:
            if self.transport is not None:
                self._disarm_confirmed(reason)
        finally:
            self.realtime.resume_gc()
        if self.lifecycle.state is not AdapterState.FAULT:
            self.lifecycle.to(AdapterState.CONFIGURED, f"motor stopped ({reason})")

    def forget_disarm(self) -> None:
        """Start a new run's record (:attr:`disarm` None)."""
        self.disarm = None

    def _disarm_confirmed(self, reason: str) -> None:
        o = self.options
        start = time.monotonic()
        sent: set[int] = set()
        acked = False
        try:
            while not acked:
                if sent and time.monotonic() - start >= o.link_timeout_s:
                    return self._disarm_failed(start, len(sent), f"{len(sent)} DISARMs sent, "
                                               f"none answered within "
                                               f"{o.link_timeout_s * 1e3:.0f} ms", link=True)
                try:
                    sent.add(self._send_zero_and_disarm(self._require_transport()))
                except TransportError as exc:
                    return self._disarm_failed(start, len(sent), f"{reason}: {exc}", link=True)
                acked = self._await_disarm_ack(sent, min(ANSWER_TIMEOUT_S, o.link_timeout_s))
            state = self._await_stopped(start)
        except LinkLostError:
            self.disarm = DisarmRecord(False, max(0, len(sent) - 1), time.monotonic() - start,
                                       "DISARM not confirmed: link lost")
            return None
        if state is None:
            return self._disarm_failed(start, len(sent), f"device still STOPPING or ARMED "
                                       f"{DISARM_BRAKE_S:g} s after DISARM", link=False)
        elapsed = time.monotonic() - start
        detail = (f"DISARM confirmed ({reason}): device {state} {elapsed * 1e3:.0f} ms after "
                  f"the first DISARM, {len(sent) - 1} sent again")
        self.disarm = DisarmRecord(True, len(sent) - 1, elapsed, detail)
        self.lifecycle.note(detail)
        self._drop_inbox()
        self._answers.clear()
        return None

    def _await_disarm_ack(self, seqs: set[int], timeout_s: float) -> bool:
        """Whether an ACK of any of the DISARMs ``seqs`` arrives within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            for m in self._answers:
                if type(m) is Ack and m.acked_type == Disarm.TYPE and m.acked_seq in seqs:
                    return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self.receive(remaining)

    def _await_stopped(self, start: float) -> str | None:
        """The state name of the first report that is no longer ARMED or STOPPING, or None
        after :data:`DISARM_BRAKE_S` (plus the link time-out) of reports that still are.
        Reports may stop only for the link time-out (then the link is lost)."""
        o = self.options
        deadline = start + DISARM_BRAKE_S + o.link_timeout_s
        heard = time.monotonic()
        moving = (DeviceState.ARMED, DeviceState.STOPPING)
        while True:
            if self._inbox:
                report = self._inbox[-1][1]
                if report.device_state not in moving:
                    return DeviceState(report.device_state).name
                heard = time.monotonic()
            now = time.monotonic()
            if now >= deadline:
                return None
            if now - heard >= o.link_timeout_s:
                self.lose_link(f"no state report within {o.link_timeout_s * 1e3:.0f} ms of "
                               "the DISARM's ACK")
            self._drop_inbox()
            self.receive(min(deadline - now, o.link_timeout_s))

    def _disarm_failed(self, start: float, sent: int, detail: str, link: bool) -> None:
        elapsed = time.monotonic() - start
        text = f"DISARM not confirmed: {detail}"
        self.disarm = DisarmRecord(False, max(0, sent - 1), elapsed, text)
        self.lifecycle.note(text)
        if link:
            self.lose_link(text, raise_error=False)
        else:
            self.faults.append(text)
            self._on_fault(text, 0)
            self.lifecycle.to(AdapterState.FAULT, text)

    def latch_fault(self, reason: str, flags: int) -> None:
        """Record a fault, stop the motor, go to ``fault``."""
        self.faults.append(reason)
        self.fault_flags |= flags
        self._on_fault(reason, flags)
        if self.lifecycle.armed:
            self.stop_motor(reason)
        if self.lifecycle.state is not AdapterState.DISCONNECTED:
            self.lifecycle.to(AdapterState.FAULT, reason)

    def lose_link(self, detail: str, raise_error: bool = True) -> None:
        """The link failed: best-effort zero + DISARM, port closed, fault latched; raises
        :class:`LinkLostError` unless ``raise_error`` is false."""
        reason = f"link lost: {detail}"
        self.faults.append(reason)
        self._on_fault(reason, 0)
        if self.lifecycle.armed and self.disarm is None:  # one zero + DISARM, unconfirmed
            self.disarm = DisarmRecord(False, 0, 0.0, f"DISARM not confirmed: {reason}")
        t, self.transport = self.transport, None
        if t is not None:
            with contextlib.suppress(TransportError, OSError):
                self._send_zero_and_disarm(t)
            t.close()
        self.realtime.resume_gc()
        if self.lifecycle.state not in (AdapterState.FAULT, AdapterState.DISCONNECTED):
            self.lifecycle.to(AdapterState.FAULT, reason)
        if raise_error:
            raise LinkLostError(reason)

    def clear_faults(self) -> None:
        """CLEAR_FAULT to the device (reconnecting first if the link was lost); never arms."""
        if self.lifecycle.armed:
            raise HardwareError("clear_faults() while armed: stop the run first")
        if self.transport is None:  # the link was lost: start the session over
            self.lifecycle.to(AdapterState.DISCONNECTED, "reconnecting to clear faults")
            self.report = None
            self.connect()
        seq = self.seq.next()
        self.send(ClearFault(seq, 0xFFFF, session=self.nonce))
        answer = self.await_answer(ClearFault.TYPE, seq)
        if isinstance(answer, Nack):
            raise FaultLatchedError(f"device keeps faults {fault_names(answer.detail)} "
                                    f"(NACK {_nack_name(answer.error)}): their cause persists")
        self.faults.clear()
        self.fault_flags = 0
        self.lifecycle.to(AdapterState.CONFIGURED, "faults cleared")

    def link_counts(self) -> tuple[int, int]:
        """(frames rejected by the host decoder, device frames lost) so far."""
        t = self.transport
        return (t.decoder.rejected_total if t is not None else 0, self.device_seq.lost)
