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
"""

from __future__ import annotations

import atexit
import contextlib
import os
import secrets
import time
import warnings
import weakref
from collections import deque
from collections.abc import Callable
from typing import Any

from ..signals import SigtermGuard
from .lifecycle import (
    AdapterState,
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
    DeviceInfo,
    DeviceState,
    Disarm,
    FaultFlag,
    ForceCommand,
    Hello,
    Nack,
    NackCode,
    SequenceCounter,
    SequenceTracker,
    StateReport,
    encode_frame,
)
from .transport import SerialTransport, TransportError

__all__ = ["DeviceSession", "fault_names"]

#: Clock drift the offset tracker follows without bias [1] (crystals: < 100 ppm).
_DRIFT = 2e-4
#: How long stop and answer-waiting may take [s] (answers are due within 2 ms, section 9).
ANSWER_TIMEOUT_S = 0.05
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
        self._inbox: deque = deque()  # (arrival_s, StateReport) not yet taken
        self._answers: deque = deque(maxlen=64)  # other device messages
        self._signals = SigtermGuard()
        self._previous_scheduler: tuple[int, Any] | None = None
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
        try:
            self.transport = SerialTransport(o.port, baudrate=o.baudrate)
        except TransportError as exc:
            raise HandshakeError(f"cannot open {o.port!r}: {exc}") from exc
        try:
            self._handshake()
            report = self._configure()
        except BaseException:
            self._drop_transport()
            raise
        if o.handle_signals:
            self._signals.acquire()
        self._raise_priority()
        _OPEN.add(self)
        self.lifecycle.to(AdapterState.CONFIGURED, "handshake and configuration done")
        return report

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
            self._restore_priority()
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

    def _check_device(self, info: DeviceInfo) -> None:
        cal = self.options.calibration
        if info.protocol_major != PROTOCOL_MAJOR:
            raise HandshakeError(f"device protocol {info.protocol_major}.{info.protocol_minor}, "
                                 f"host {PROTOCOL_MAJOR}.x: incompatible")
        if info.session != self.nonce:
            raise HandshakeError(f"DEVICE_INFO names session {info.session:#010x}, not this "
                                 f"host's {self.nonce:#010x}: another host shares the link")
        if cal.device_id is not None and info.device_id != cal.device_id:
            raise HandshakeError(f"device_id {info.device_id:#010x} is not the calibrated rig "
                                 f"{cal.device_id:#010x}")
        for name, own, device in (("pole", cal.pole_counts_per_rev, info.pole_counts_per_rev),
                                  ("cart", cal.cart_counts_per_rev, info.cart_counts_per_rev)):
            if own and device and own != device:
                raise HandshakeError(f"{name} encoder: device has {device} counts/rev, the "
                                     f"calibration {own}")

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

    def _raise_priority(self) -> None:
        prio = self.options.realtime_priority
        if prio is None or self._previous_scheduler is not None:
            return
        try:
            previous = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except (PermissionError, OSError, AttributeError) as exc:
            warnings.warn(f"HardwareCartPendulum: SCHED_FIFO {prio} refused ({exc}); the "
                          "control loop runs under normal scheduling", stacklevel=4)
            return
        self._previous_scheduler = previous

    def _restore_priority(self) -> None:
        if self._previous_scheduler is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, *self._previous_scheduler)
            self._previous_scheduler = None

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
                if m.device_time_us > self.tick_us or self.report is None:
                    self._inbox.append((arrival, m))
            else:
                others.append(m)
                self._answers.append(m)
        return others

    def _track_clock(self, arrival_s: float, device_time_us: int) -> None:
        sample = arrival_s - device_time_us * 1e-6
        offset = self.offset_s
        if offset is None or sample < offset:
            self.offset_s = sample
        else:  # follow a device clock slower than the host's by up to _DRIFT
            self.offset_s = min(sample, offset + _DRIFT * self.options.dt)

    def await_answer(self, request_type: int, seq: int, raise_on_timeout: bool = True):
        """The ACK or NACK of the request (``request_type``, ``seq``), or None after the link
        time-out (at least :data:`ANSWER_TIMEOUT_S`; a lost link if ``raise_on_timeout``).

        A device answers within 2 ms, but a loaded host may not run for tens of milliseconds:
        a shorter wait than the link's own time-out declared a healthy link lost (an ARM
        "unanswered within 50 ms" beside a busy machine)."""
        wait_s = max(ANSWER_TIMEOUT_S, self.options.link_timeout_s)
        deadline = time.monotonic() + wait_s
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
                                   f"{wait_s * 1e3:.0f} ms")
                return None
            remaining = deadline - time.monotonic()
            expired = remaining <= 0  # one more read after the deadline, then judge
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
        stale = len(inbox)
        inbox.clear()
        self.tick_us = report.device_time_us
        self.report = report
        return report, arrival, stale

    def fresh_report(self) -> StateReport:
        """A report newer than any seen so far (waits up to the link time-out + 2 periods)."""
        o = self.options
        self._inbox.clear()
        deadline = time.perf_counter() + o.link_timeout_s + 2 * o.dt
        while not self._inbox:
            self.receive(max(0.0, deadline - time.perf_counter()))
            if not self._inbox and time.perf_counter() >= deadline:
                if self.report is None:
                    raise HandshakeError("the device sends no state reports after CONFIGURE")
                self.lose_link("no state report (host-side watchdog)")
        if self.report is None:
            _, report = self._inbox.pop()
            self._inbox.clear()
            self.tick_us, self.report = report.device_time_us, report
            return report
        return self.next_report()[0]

    # -- arming, stopping, faults ---------------------------------------------------------------

    def arm(self) -> StateReport:
        """ARM and wait for its ACK and the first armed report (returned)."""
        seq = self.seq.next()
        self.send(Arm(seq, session=self.nonce))
        answer = self.await_answer(Arm.TYPE, seq)
        if isinstance(answer, Nack):
            raise DeviceRefusedError(f"ARM refused: {_nack_name(answer.error)} (detail "
                                     f"{answer.detail:#x})", answer.error, answer.detail)
        self.lifecycle.to(AdapterState.ARMED, "ARM acknowledged")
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
        """Zero force, then DISARM and wait for its ACK; to ``configured`` (or ``fault`` if the
        link fails meanwhile). Never raises for the link: the device watchdog is the backstop."""
        t = self.transport
        if t is not None:
            try:
                seq = self._send_zero_and_disarm(t)
            except TransportError as exc:
                self.lose_link(f"{reason}: {exc}", raise_error=False)
                return
            try:
                self.await_answer(Disarm.TYPE, seq, raise_on_timeout=False)
            except LinkLostError:
                return
        if self.lifecycle.state is not AdapterState.FAULT:
            self.lifecycle.to(AdapterState.CONFIGURED, f"motor stopped ({reason})")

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
        t, self.transport = self.transport, None
        if t is not None:
            with contextlib.suppress(TransportError, OSError):
                self._send_zero_and_disarm(t)
            t.close()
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
