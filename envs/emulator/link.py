"""The emulated device's line: receiving host frames (``docs/protocol.md`` section 3.4: COBS,
length, CRC, type, direction and session checks, each failure counted and never acted on) and
sending device frames (a FIFO with the report injections and the full-buffer rule of section
8.5). :class:`DeviceLink` is a base class of :class:`~ftsmc.envs.emulator.device.RigEmulator`,
which provides the state it uses (``fd``, ``options``, counters, the record, ``_handle``)."""

from __future__ import annotations

import errno
import os
import struct

from cobs import cobs as _cobs

from ..hardware.protocol import (
    CRC_LEN,
    HEADER_LEN,
    HOST_TO_DEVICE,
    MAX_ENCODED_LEN,
    MESSAGE_CLASSES,
    Ack,
    DeviceState,
    Hello,
    Nack,
    NackCode,
    crc32c,
    decode_unstuffed,
    encode_frame,
    frame_length,
)

__all__ = ["OUT_MAX", "DeviceLink"]

_CLASS_BY_TYPE = {int(c.TYPE): c for c in MESSAGE_CLASSES}
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
#: Most frames queued for output; beyond it the oldest report is dropped (section 8.5).
OUT_MAX = 256


class DeviceLink:
    """Receiving and sending for :class:`~ftsmc.envs.emulator.device.RigEmulator`."""

    # -- receiving (section 3.4) ----------------------------------------------------------------

    def _feed(self, data: bytes) -> None:
        parts = (self._rx + data).split(b"\x00")
        self._rx = parts.pop()
        if self._discarding and parts:
            parts.pop(0)  # the end of an over-long run, already counted
            self._discarding = False
        for part in parts:
            if part:
                self._receive_frame(part)
        if len(self._rx) > MAX_ENCODED_LEN and not self._discarding:
            self._rx_error("oversize", None)
            self._discarding = True
        if self._discarding:
            self._rx = b""

    def _rx_error(self, reason: str, nack: tuple[int, int, int, int] | None) -> None:
        self.rx_errors = (self.rx_errors + 1) & 0xFFFF
        self.counters["rx_errors"] += 1
        self.counters[f"rx_error_{reason}"] += 1
        self._event("rx_error", reason=reason)
        if nack is not None:
            self._nack(*nack)

    def _receive_frame(self, encoded: bytes) -> None:
        now = self.now_us()
        if self.options.drop_rx_rate and self._rng.random() < self.options.drop_rx_rate:
            self.counters["inj_drop_rx"] += 1
            self._event("inject", kind="drop_rx")
            return
        if len(encoded) > MAX_ENCODED_LEN:
            return self._rx_error("oversize", None)
        try:
            raw = _cobs.decode(encoded)
        except _cobs.DecodeError:
            return self._rx_error("cobs", None)
        if len(raw) < HEADER_LEN + CRC_LEN:
            return self._rx_error("short", None)
        if _U32.unpack_from(raw, len(raw) - CRC_LEN)[0] != crc32c(raw[:-CRC_LEN]):
            return self._rx_error("crc", None)
        kind, seq = raw[0], _U16.unpack_from(raw, 1)[0]
        if kind & 0x80:  # a device frame (echo, loop-back): never answered
            return self._rx_error("device_type", None)
        cls = _CLASS_BY_TYPE.get(kind)
        if cls is None:
            return self._rx_error("unknown_type", (kind, seq, NackCode.UNKNOWN_TYPE, 0))
        if len(raw) != frame_length(cls):
            return self._rx_error("length", (kind, seq, NackCode.BAD_LENGTH, len(raw)))
        message = decode_unstuffed(raw, HOST_TO_DEVICE)
        if type(message) is not Hello and (not self.session_open or
                                           message.session != self.session):
            # Protocol 2.0: a frame of another session (another process on the link, or an
            # earlier host) is never acted on; the host sees the count in every report.
            self.foreign_frames = (self.foreign_frames + 1) & 0xFFFF
            self.counters["foreign_frames"] += 1
            self._event("foreign_frame", type=kind, seq=seq, session=message.session)
            return self._nack(kind, seq, NackCode.WRONG_SESSION, 0)
        self.counters["rx_frames"] += 1
        self._handle(message, now)

    # -- sending ---------------------------------------------------------------------------------

    def _send(self, message) -> None:
        """Queue an answer (ACK, NACK, DEVICE_INFO, DEVICE_HEARTBEAT): never dropped."""
        self._queue(self.now_us(), encode_frame(message), droppable=False)

    def _ack(self, m) -> None:
        self._send(Ack(self._seq.next(), int(m.TYPE), m.seq))

    def _nack(self, kind: int, seq: int, code: NackCode, detail: int) -> None:
        self.counters["nacks"] += 1
        self._event("nack", rejected_type=int(kind), rejected_seq=seq, code=code.name,
                    detail=detail)
        self._send(Nack(self._seq.next(), int(kind), seq, int(code), detail))

    def _send_report(self, frame: bytes, tick_us: int) -> None:
        o, rng = self.options, self._rng
        due = tick_us
        armed = self.state is DeviceState.ARMED
        if armed:
            self._armed_reports += 1
            if o.late_host_every and self._armed_reports % o.late_host_every == 0:
                due += int(o.late_host_s * 1e6)
                self.counters["inj_late_host"] += 1
                self._event("inject", kind="late_host", tick_us=tick_us)
        if o.drop_rate and rng.random() < o.drop_rate:
            self.counters["inj_drop"] += 1
            self._event("inject", kind="drop", tick_us=tick_us)
            return
        if o.delay_rate and rng.random() < o.delay_rate:
            due += int(o.delay_s * 1e6)
            self.counters["inj_delay"] += 1
            self._event("inject", kind="delay", tick_us=tick_us)
        intact = True
        for kind, rate in (("corrupt", o.corrupt_rate), ("truncate", o.truncate_rate),
                           ("extend", o.extend_rate)):
            if rate and rng.random() < rate:
                frame = self._damage(frame, kind)
                intact = False
                self.counters[f"inj_{kind}"] += 1
                self._event("inject", kind=kind, tick_us=tick_us)
                break
        self.counters["reports"] += 1
        self._queue(due, frame, droppable=True, intact_report=intact)

    def _damage(self, frame: bytes, kind: str) -> bytes:
        """``frame`` re-stuffed after damaging its content, so that the receiver sees exactly
        one bad frame of the intended kind (a CRC error, a short or a long frame)."""
        raw = bytearray(_cobs.decode(frame[:-1]))
        if kind == "corrupt":  # one bit of the body or CRC (not the type: that changes length)
            i = self._rng.randrange(HEADER_LEN, len(raw))
            raw[i] ^= 1 << self._rng.randrange(8)
        elif kind == "truncate":
            del raw[-1]
        else:
            raw.append(self._rng.randrange(1, 256))
        return _cobs.encode(bytes(raw)) + b"\x00"

    def _queue(self, due_us: int, data: bytes, droppable: bool,
               intact_report: bool = False) -> None:
        if self._out:
            due_us = max(due_us, self._out[-1][0])  # FIFO: never overtake a held-back frame
        self._out.append([due_us, data, droppable, intact_report])
        if len(self._out) > OUT_MAX:
            # A host that holds the port without reading: keep the queue bounded by dropping
            # the oldest report (section 8.5), never an answer, never a frame half sent.
            for i, item in enumerate(self._out):
                if item[2]:
                    del self._out[i]
                    self.counters["tx_dropped_full"] += 1
                    break
        if due_us <= self.now_us():
            self._flush()

    def _flush(self) -> None:
        out = self._out
        now = self.now_us()
        while out and out[0][0] <= now:
            item = out[0]
            try:
                n = os.write(self.fd, item[1])
            except BlockingIOError:
                if item[2]:  # section 8.5: drop the oldest unsent report, never an answer
                    out.popleft()
                    self.counters["tx_dropped_full"] += 1
                    continue
                return
            except OSError as exc:
                if exc.errno == errno.EIO:
                    out.popleft()
                    continue
                raise
            if n < len(item[1]):
                item[1] = item[1][n:]
                item[2] = False  # a frame half sent must be finished, not dropped
                return
            out.popleft()
            if item[3]:
                self._intact_report_written = True



