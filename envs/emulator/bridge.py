"""The physics bridge of the C firmware (``firmware/``): the simulated board's timer, encoders,
switches and motor, backed by the same MuJoCo rig as the Python emulator
(:class:`~ftsmc.envs.emulator.physics.EmulatorPhysics`).

The firmware's HAL (``firmware/sim/bridge.c``) is one byte stream of fixed-size little-endian
records: the host build's is a socket, the QEMU build's is its UART1. This side is the
hardware: it is the control-tick timer (a tick record carries the time and both encoders,
latched in the same instant, section 5 of ``docs/protocol.md``), it applies each motor command
the moment it arrives (the physics is integrated to that instant first, never past the next
tick), and it holds the end-stop switches.

Time: the tick grid is absolute on the wall clock (``first + k T``, first from the firmware's
``hal_tick``). With ``options.lockstep`` the device clock stands at the latest tick while the
firmware is ARMED until it has accepted a FORCE_COMMAND, then jumps to the next tick, exactly
as the Python emulator's lockstep (an emulator feature, not a protocol one). While no tick
runs, a clock record every 10 ms keeps the firmware's clock and inputs current.

The encoder injections (stuck sensor, glitch) and the sensor delay are done here, on the
samples, as the Python emulator does them; the report and host-frame injections are not: the
firmware sends what it sends (:meth:`EmulatorOptions.firmware_refusal`).
"""

from __future__ import annotations

import math
import os
import select
import struct
import time
from collections import Counter

from ..hardware.protocol import DeviceState, FaultFlag, Switch
from ..sensors import DelayLine, EncoderQuantizer
from .injections import EncoderInjections
from .options import EmulatorOptions
from .physics import EmulatorPhysics
from .record import RecordedDevice, RecordWriter

__all__ = ["CLOCK_RECORD_US", "PhysicsBridge"]

#: While no tick runs, a clock record this often [us].
CLOCK_RECORD_US = 10_000
_IDENTITY = struct.Struct("<cIIIHB")
_SAMPLE = struct.Struct("<cIiiB")
#: The compact sample ('d'): count steps (i8) and the time step (u16 us) from the last sample.
_STEP = struct.Struct("<cbbHB")
_RECORD_LEN = {b"M": 3, b"T": 13, b"D": 11}
_STATUS_COMMAND = 2
_IN_SELF_CHECK = 4  # firmware/core/device.h IN_SELF_CHECK: MuJoCo warned


class PhysicsBridge(RecordedDevice, EncoderInjections):
    """The rig behind the firmware's HAL stream ``fd`` (a socket or a pty, non-blocking)."""

    def __init__(self, options: EmulatorOptions, fd: int, clock=time.monotonic):
        self.options = options
        self.fd = fd
        os.set_blocking(fd, False)
        self._clock = clock
        self._boot_s = clock()
        self._skew_us = 0
        self._frozen_us: int | None = None
        self._awaiting_command = False
        self.physics = EmulatorPhysics(options)
        self._pole = EncoderQuantizer.rotary(options.pole_counts_per_rev)
        self._cart = EncoderQuantizer.linear(options.cart_counts_per_m)
        self._pole0 = self._pole.counts(options.theta0_rad)
        self._cart0 = self._cart.counts(options.x0_m)
        self._sensor_delay = DelayLine(options.sensor_delay_ticks)
        self._sensor_delay.reset((options.theta0_rad, options.x0_m))
        self._stuck: tuple[int, int] | None = None
        self._first_arm_us: int | None = None
        self.state = DeviceState.UNCONFIGURED
        self.faults = 0
        self.rx_errors = 0
        self.applied_command = 0
        self.next_tick_us: int | None = None
        self.period_us = 0
        self._next_clock_us = 0
        self._rx = b""
        self._last_sample: tuple[int, int, int] | None = None  # (t_us, pole, cart) sent last
        self.counters: Counter[str] = Counter()
        self._record = RecordWriter(options.record) if options.record else None
        o = options
        self._write(_IDENTITY.pack(b"I", o.device_id, o.pole_counts_per_rev,
                                   o.cart_counts_per_rev, o.max_command, int(o.lockstep)))

    # -- time --------------------------------------------------------------------------------

    def now_us(self) -> int:
        """Device clock [us since power-up]."""
        if self._frozen_us is not None:
            return self._frozen_us
        return int((self._clock() - self._boot_s) * 1e6) + self._skew_us

    def _wall_timeout_s(self, device_us: int) -> float:
        return max(0.0, (device_us - self._skew_us) * 1e-6 + self._boot_s - self._clock())

    # -- the loop ----------------------------------------------------------------------------

    def step(self, extra_fds: tuple[int, ...] = (), max_wait_s: float = 0.05) -> list[int]:
        """Wait for the next deadline or input, serve the HAL stream and the due ticks; returns
        the ``extra_fds`` that are readable (the QEMU build's protocol proxy)."""
        if self._frozen_us is not None:
            if not self._awaiting_command and self.next_tick_us is not None:
                # awaiting before the tick: its command's status may be read with its answer
                self._frozen_us = self.next_tick_us
                self._awaiting_command = True
                self._run_due_ticks()
            wait = max_wait_s
        else:
            wake = self.now_us() + int(max_wait_s * 1e6)
            wake = min(wake, self.next_tick_us if self.next_tick_us is not None
                       else self._next_clock_us)
            wait = self._wall_timeout_s(wake)
        readable, _, _ = select.select([self.fd, *extra_fds], [], [], wait)
        if self._frozen_us is None:
            self._run_due_ticks()
        if self.fd in readable:
            self._read()
        return [fd for fd in readable if fd != self.fd]

    def _run_due_ticks(self) -> None:
        now = self.now_us()
        if self.next_tick_us is None:
            if now >= self._next_clock_us:
                self.physics.advance_to(now * 1e-6)
                self._send_sample(now, 0, 0, tick=False)
                self._next_clock_us = now + CLOCK_RECORD_US
            return
        due = 0
        while self.next_tick_us is not None and self.next_tick_us <= now:
            t = self.next_tick_us
            self.next_tick_us = t + self.period_us
            self._tick(t)
            due += 1
            self._read()  # the firmware's answer to this tick before the next is sampled
            if self._frozen_us is not None:
                # the answer armed the firmware in lockstep (late ticks: several were due):
                # its next tick waits for step(), and each later one for a command
                break
        if due > 1:
            self.counters["tick_overruns"] += due - 1

    def _tick(self, t_us: int) -> None:
        self.physics.advance_to(t_us * 1e-6)
        self.counters["ticks"] += 1
        theta, x = self._sensor_delay.push((self.physics.theta, self.physics.x))
        pole = self._pole.counts(theta) - self._pole0
        cart = self._cart.counts(x) - self._cart0
        pole, cart = self._inject(t_us, pole, cart)
        self._send_sample(t_us, pole, cart, tick=True)

    def _switches(self) -> int:
        x, stop = self.physics.x, self.options.end_stop_m
        return int((Switch.END_STOP_NEG if x <= -stop else 0) |
                   (Switch.END_STOP_POS if x >= stop else 0))

    def _send_sample(self, t_us: int, pole: int, cart: int, tick: bool) -> None:
        inputs = _IN_SELF_CHECK if self.physics.warning is not None else 0
        bits = self._switches() | inputs << 3 | (0x80 if tick else 0)
        last, self._last_sample = self._last_sample, (t_us, pole, cart)
        if last is not None:
            dt, dp, dc = t_us - last[0], pole - last[1], cart - last[2]
            if 0 <= dt <= 0xFFFF and -128 < dp < 128 and -128 < dc < 128:
                # most ticks: 6 bytes, not 14 (the QEMU UART moves one byte per emulator loop)
                self._write(_STEP.pack(b"d", dp, dc, dt, bits))
                return
        self._write(_SAMPLE.pack(b"S", t_us & 0xFFFF_FFFF, pole, cart, bits))

    # -- the firmware's records ---------------------------------------------------------------

    def send(self, record: bytes) -> None:
        """A record to the firmware (``b"C"``: port closed, ``b"X"``: shut down)."""
        self._write(record)

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self.fd, view):]
            except BlockingIOError:
                select.select([], [self.fd], [], 0.01)

    def _read(self) -> None:
        try:
            data = os.read(self.fd, 65536)
        except BlockingIOError:
            return
        if not data:
            raise EOFError("the firmware closed its HAL stream")
        buf = self._rx + data
        i = 0
        while i < len(buf):
            n = _RECORD_LEN.get(buf[i:i + 1])
            if n is None:
                raise ValueError(f"firmware HAL stream out of step at byte {buf[i]:#04x}")
            if i + n > len(buf):
                break
            self._record_from_firmware(buf[i:i + n])
            i += n
        self._rx = buf[i:]

    def _record_from_firmware(self, r: bytes) -> None:
        kind = r[:1]
        if kind == b"M":
            (command,) = struct.unpack_from("<h", r, 1)
            now = self.now_us()
            until = now if self.next_tick_us is None else min(now, self.next_tick_us)
            self.physics.advance_to(until * 1e-6)
            self.applied_command = command
            self.physics.set_force(self._force(command))
        elif kind == b"T":
            first, period = struct.unpack_from("<QI", r, 1)
            self.next_tick_us = first if period else None
            self.period_us = period
        else:
            state, faults, rx_errors, why, t_low = struct.unpack_from("<BHHBI", r, 1)
            self._status(DeviceState(state), faults, rx_errors, why, self._widen(t_low))

    def _widen(self, t_low: int) -> int:
        """The firmware's 64-bit time [us] from its low 32 bits (it is never ahead of ours)."""
        now = self.now_us()
        t = (now & ~0xFFFF_FFFF) | t_low
        return t - (1 << 32) if t > now else t

    def _status(self, state: DeviceState, faults: int, rx_errors: int, why: int,
                fw_us: int) -> None:
        new = faults & ~self.faults
        for bit in FaultFlag:
            if new & bit:
                self.counters[f"fault_{bit.name.lower()}"] += 1
                self._event("fault", fault=bit.name, flags=faults)
        self.faults, self.rx_errors = faults, rx_errors
        if why & _STATUS_COMMAND:
            self.counters["commands_applied"] += 1
            self._awaiting_command = False
        if state is not self.state:
            self._event("state", old=self.state.name, new=state.name)
            self.state = state
            if state is DeviceState.ARMED:
                # Armed after the sample at fw_us: its first armed tick is the next one, as the
                # Python emulator's is the tick after its ARM (whatever this loop ran since).
                first_tick = fw_us + self.period_us
                if self._first_arm_us is None:  # between two ticks, as the emulator's ARM
                    self._first_arm_us = first_tick - self.period_us // 2
                if self.options.lockstep and self._frozen_us is None:
                    self._frozen_us = first_tick
                    # that tick already sent: its report is out, wait for the command
                    self._awaiting_command = self.next_tick_us is not None and \
                        self.next_tick_us > first_tick
            elif self._frozen_us is not None:
                frozen, self._frozen_us = self._frozen_us, None
                self._skew_us += frozen - self.now_us()

    def _force(self, command: int) -> float:
        o = self.options
        f = command / 32767
        if abs(f) <= o.deadband_fraction:
            return 0.0
        return math.copysign((abs(f) - o.deadband_fraction) / (1.0 - o.deadband_fraction)
                             * o.newtons_per_full_scale, f)

    # -- record and stats ----------------------------------------------------------------------

    def close(self) -> None:
        """The record closed, the stats written (``options.stats``). Idempotent."""
        self._close_record()
