"""Protocol 2.0 framing: pure encode/decode of frames and the streaming
:class:`FrameDecoder` (``docs/protocol.md`` sections 3-4); see
:mod:`ftsmc.envs.hardware.protocol`."""

from __future__ import annotations

import struct

from cobs import cobs as _cobs

from .messages import (
    CODECS_BY_CLASS,
    CODECS_BY_TYPE,
    DEVICE_STATES,
    RANGES,
    U32,
    Message,
    check_int,
)
from .wire import (
    CRC_LEN,
    DECODE_REASONS,
    DELIMITER,
    MAX_ENCODED_LEN,
    MIN_FRAME_LEN,
    Direction,
    ProtocolError,
    RejectReason,
    crc32c,
)

# --------------------------------------------------------------------------------------------
# Pure encode / decode
# --------------------------------------------------------------------------------------------


def encode_payload(message: Message) -> bytes:
    """Header + body of ``message`` (no CRC, no COBS).

    Raises
    ------
    ProtocolError
        ``NON_FINITE``, ``OUT_OF_RANGE`` or ``INVALID_FIELD`` naming the field, or
        ``UNKNOWN_TYPE`` when ``message`` is not a protocol message. Nothing is encoded then.
    """
    codec = CODECS_BY_CLASS.get(type(message))
    if codec is None:
        raise ProtocolError(
            RejectReason.UNKNOWN_TYPE, f"not a protocol message: {type(message).__name__}"
        )
    if codec.encode_check is not None:
        codec.encode_check(message)
    values = codec.getter(message)
    try:
        return codec.struct.pack(codec.type, *values)
    except struct.error:
        for (name, code), value in zip(codec.fields, values, strict=True):
            low, high = RANGES[code]
            check_int(f"{codec.cls.__name__}.{name}", value, low, high)
        raise  # unreachable: some field must have failed its range check above


def encode_frame(message: Message) -> bytes:
    """The complete wire frame of ``message``: COBS(payload || CRC-32C LE) || 0x00.

    Raises :class:`ProtocolError` (see :func:`encode_payload`) before producing any byte.
    """
    payload = encode_payload(message)
    return _cobs.encode(payload + U32.pack(crc32c(payload))) + DELIMITER


def decode_unstuffed(raw: bytes, expect: Direction | None = None) -> Message:
    """Decode an un-stuffed frame ``raw`` = payload || CRC-32C (little-endian), i.e. after COBS
    decoding and without the delimiter.

    Checks, in order: length >= header + CRC, length of the type's layout (``TRUNCATED`` /
    ``EXTENDED``), CRC, type known, direction (when ``expect`` is given), device state.

    Raises
    ------
    ProtocolError
        With the reason of the first failed check.
    """
    n = len(raw)
    if n < MIN_FRAME_LEN:
        raise ProtocolError(
            RejectReason.TRUNCATED, f"{n} bytes, shorter than header + CRC ({MIN_FRAME_LEN})"
        )
    codec = CODECS_BY_TYPE.get(raw[0])
    if codec is not None and n != codec.frame_len:
        reason = RejectReason.TRUNCATED if n < codec.frame_len else RejectReason.EXTENDED
        raise ProtocolError(
            reason, f"{codec.cls.__name__} frame of {n} bytes, expected {codec.frame_len}"
        )
    received = U32.unpack_from(raw, n - CRC_LEN)[0]
    computed = crc32c(raw[:-CRC_LEN])
    if received != computed:
        raise ProtocolError(
            RejectReason.CRC, f"CRC-32C {received:#010x} received, {computed:#010x} computed"
        )
    if codec is None:
        raise ProtocolError(RejectReason.UNKNOWN_TYPE, f"unknown message type {raw[0]:#04x}")
    if expect is not None and codec.direction is not expect:
        raise ProtocolError(
            RejectReason.WRONG_DIRECTION,
            f"{codec.cls.__name__} is sent {codec.direction.value}, expected {expect.value}",
        )
    values = codec.struct.unpack_from(raw)
    if codec.state_index is not None and values[codec.state_index] not in DEVICE_STATES:
        raise ProtocolError(
            RejectReason.INVALID_FIELD,
            f"{codec.cls.__name__}.device_state {values[codec.state_index]} is not a DeviceState",
        )
    return codec.build(values)


def decode_frame(frame: bytes, expect: Direction | None = None) -> Message:
    """Decode one COBS-encoded frame (the bytes between two delimiters; one trailing 0x00 is
    accepted so that ``decode_frame(encode_frame(m)) == m``).

    Raises
    ------
    ProtocolError
        ``OVERSIZE``, ``COBS``, or any reason of :func:`decode_unstuffed`.
    """
    if type(frame) is not bytes:
        frame = bytes(frame)
    if frame[-1:] == DELIMITER:
        frame = frame[:-1]
    if len(frame) > MAX_ENCODED_LEN:
        raise ProtocolError(
            RejectReason.OVERSIZE, f"{len(frame)} encoded bytes, limit {MAX_ENCODED_LEN}"
        )
    try:
        raw = _cobs.decode(frame)
    except _cobs.DecodeError as exc:
        raise ProtocolError(RejectReason.COBS, f"invalid COBS encoding: {exc}") from None
    return decode_unstuffed(raw, expect)


class FrameDecoder:
    """Streaming splitter and decoder: feed it byte chunks of any size, get whole messages.

    Frames are split on the 0x00 delimiter, so a corrupted frame costs only itself: the next
    delimiter resynchronises the stream. Rejected frames are dropped and counted by
    :class:`RejectReason`; :meth:`feed` never raises for any byte content. Empty frames
    (consecutive delimiters, used by senders to flush the receiver) are counted, not rejected.
    The buffer never holds more than :data:`MAX_ENCODED_LEN` bytes: a longer run without a
    delimiter is counted once as ``OVERSIZE`` and discarded up to the next delimiter.

    Parameters
    ----------
    expect : Direction or None
        Accept only messages sent in this direction (the host expects ``DEVICE_TO_HOST``, so
        its own frames echoed back by a misconfigured line are rejected, never obeyed).
    """

    def __init__(self, expect: Direction | None = None):
        self.expect = expect
        self.frames_ok = 0
        self.empty_frames = 0
        self.bytes_in = 0
        self.rejected: dict[RejectReason, int] = dict.fromkeys(DECODE_REASONS, 0)
        self.last_error: ProtocolError | None = None
        self._buffer = b""
        self._discarding = False

    @property
    def rejected_total(self) -> int:
        """Frames rejected for any reason."""
        return sum(self.rejected.values())

    @property
    def buffered(self) -> int:
        """Bytes of an incomplete frame waiting for their delimiter."""
        return len(self._buffer)

    def reset(self) -> None:
        """Drop any partial frame (counters are kept)."""
        self._buffer = b""
        self._discarding = False

    def _reject(self, error: ProtocolError) -> None:
        self.rejected[error.reason] += 1
        self.last_error = error

    def feed(self, data: bytes) -> list[Message]:
        """Consume ``data`` and return the messages completed by it, in order."""
        if type(data) is not bytes:
            data = bytes(data)
        self.bytes_in += len(data)
        parts = (self._buffer + data if self._buffer else data).split(DELIMITER)
        tail = parts.pop()
        if self._discarding:
            if not parts:  # still inside the oversize run
                self._buffer = b""
                return []
            del parts[0]  # its end
            self._discarding = False
        out: list[Message] = []
        expect = self.expect
        for part in parts:
            if not part:
                self.empty_frames += 1
                continue
            try:
                out.append(decode_frame(part, expect))
            except ProtocolError as exc:
                self._reject(exc)
        if len(tail) > MAX_ENCODED_LEN:
            self._reject(
                ProtocolError(
                    RejectReason.OVERSIZE,
                    f"{len(tail)} bytes without a delimiter, limit {MAX_ENCODED_LEN}",
                )
            )
            self._discarding = True
            tail = b""
        self._buffer = tail
        self.frames_ok += len(out)
        return out


