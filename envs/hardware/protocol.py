"""Wire protocol between the host and the cart-pendulum microcontroller, version 1.0.

``docs/protocol.md`` is the normative description (a firmware author implements the device side
from it); this module is the host's implementation of the same document. Everything here is pure:
bytes in, frozen message dataclass out, and back. No I/O (that is
:mod:`ftsmc.envs.hardware.transport`).

A frame on the wire is ``COBS(payload || CRC-32C(payload)) || 0x00`` where ``payload`` is a
3-byte header (``type: u8``, ``seq: u16``) followed by the message body. Every integer is
little-endian; every message type has one fixed length, so a frame of any other length is
rejected (truncated or extended).

Encoding refuses what the document forbids a sender to send (a non-finite or non-integer motor
command, a configuration outside the documented ranges, an unknown device state) with
:class:`ProtocolError`; decoding rejects only what makes a frame uninterpretable (framing, CRC,
length, unknown type, unknown device state) and leaves semantic checks to the receiver's state
machine (the device answers those with a :class:`Nack`).

Speed: the host encodes one :class:`ForceCommand` and decodes one :class:`StateReport` per control
period (1 ms by default); :func:`ftsmc.bench.hardware.benchmark_codec` measures that pair.

This module is the protocol's one import point; the code lives in :mod:`.wire` (constants,
enumerations, :class:`ProtocolError`, the CRC), :mod:`.messages` (the message dataclasses, their
layouts and encoding checks), :mod:`.codec` (frames and :class:`FrameDecoder`) and
:mod:`.sequence` (sequence numbers, motor-command units).
"""

from __future__ import annotations

from .codec import (
    FrameDecoder,
    decode_frame,
    decode_unstuffed,
    encode_frame,
    encode_payload,
)
from .messages import (
    MESSAGE_CLASSES,
    Ack,
    Arm,
    ClearFault,
    Configure,
    DeviceHeartbeat,
    DeviceInfo,
    Disarm,
    Field,
    ForceCommand,
    Heartbeat,
    Hello,
    Message,
    Nack,
    StateReport,
    frame_length,
    layout,
)
from .sequence import (
    SequenceCounter,
    SequenceTracker,
    fraction_from_motor_command,
    motor_command_from_fraction,
    seq_delta,
)
from .wire import (
    CONTROL_PERIOD_US_MAX,
    CONTROL_PERIOD_US_MIN,
    CRC_LEN,
    DECODE_REASONS,
    DEVICE_TO_HOST,
    HEADER_LEN,
    HOST_TO_DEVICE,
    MAX_ENCODED_LEN,
    MAX_FRAME_LEN,
    MOTOR_COMMAND_MAX,
    PROTOCOL_MAJOR,
    PROTOCOL_MINOR,
    SEQ_MODULUS,
    WATCHDOG_TIMEOUT_US_MAX,
    DeviceState,
    Direction,
    FaultFlag,
    MessageType,
    NackCode,
    ProtocolError,
    RejectReason,
    Switch,
    crc32c,
)

__all__ = [
    "CONTROL_PERIOD_US_MAX",
    "CONTROL_PERIOD_US_MIN",
    "CRC_LEN",
    "DECODE_REASONS",
    "DEVICE_TO_HOST",
    "HEADER_LEN",
    "HOST_TO_DEVICE",
    "MAX_ENCODED_LEN",
    "MAX_FRAME_LEN",
    "MESSAGE_CLASSES",
    "MOTOR_COMMAND_MAX",
    "PROTOCOL_MAJOR",
    "PROTOCOL_MINOR",
    "SEQ_MODULUS",
    "WATCHDOG_TIMEOUT_US_MAX",
    "Ack",
    "Arm",
    "ClearFault",
    "Configure",
    "DeviceHeartbeat",
    "DeviceInfo",
    "DeviceState",
    "Direction",
    "Disarm",
    "FaultFlag",
    "Field",
    "ForceCommand",
    "FrameDecoder",
    "Heartbeat",
    "Hello",
    "Message",
    "MessageType",
    "Nack",
    "NackCode",
    "ProtocolError",
    "RejectReason",
    "SequenceCounter",
    "SequenceTracker",
    "StateReport",
    "Switch",
    "crc32c",
    "decode_frame",
    "decode_unstuffed",
    "encode_frame",
    "encode_payload",
    "fraction_from_motor_command",
    "frame_length",
    "layout",
    "motor_command_from_fraction",
    "seq_delta",
]
