"""Wire protocol between the host and the cart-pendulum microcontroller, version 1.0.

``docs/protocol.md`` is the normative description (a firmware author implements the device side
from it); this module is the host's implementation of the same document. Everything here is pure:
bytes in, frozen message dataclass out, and back. No I/O (that is :mod:`envs.hardware.transport`).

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
"""

from __future__ import annotations

import dataclasses
import enum
import math
import operator
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import google_crc32c as _google_crc32c
from cobs import cobs as _cobs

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

#: Protocol version implemented here. A device whose major differs is refused at the handshake.
PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 0

#: Header bytes (``type: u8``, ``seq: u16``) at the start of every payload.
HEADER_LEN = 3
#: CRC-32C bytes after the payload.
CRC_LEN = 4
#: Largest un-stuffed frame (header + body + CRC) any version 1.x may use [bytes].
MAX_FRAME_LEN = 64
#: Largest COBS-encoded frame, delimiter excluded [bytes] (COBS adds one byte per 254).
MAX_ENCODED_LEN = MAX_FRAME_LEN + 1
#: Largest magnitude of a motor command on the wire; -32768 is not a valid command so that the
#: range is symmetric (32767 = 100 % of the driver's full-scale output).
MOTOR_COMMAND_MAX = 32767
#: Sequence numbers are u16 and wrap from 65535 to 0.
SEQ_MODULUS = 1 << 16
#: Control period range the device must support [us] (2 kHz ... 100 Hz).
CONTROL_PERIOD_US_MIN = 500
CONTROL_PERIOD_US_MAX = 10_000
#: Longest watchdog timeout [us]; the shortest is two control periods.
WATCHDOG_TIMEOUT_US_MAX = 1_000_000

_DELIMITER = b"\x00"
_MIN_FRAME_LEN = HEADER_LEN + CRC_LEN


# --------------------------------------------------------------------------------------------
# Enumerations (their numeric values are wire values: never renumber within a major version)
# --------------------------------------------------------------------------------------------


class Direction(enum.Enum):
    """Which side sends a message type (bit 7 of the type byte is set for device -> host)."""

    HOST_TO_DEVICE = "host_to_device"
    DEVICE_TO_HOST = "device_to_host"


HOST_TO_DEVICE = Direction.HOST_TO_DEVICE
DEVICE_TO_HOST = Direction.DEVICE_TO_HOST


class MessageType(enum.IntEnum):
    """The type byte of each message (payload offset 0)."""

    HELLO = 0x01
    CONFIGURE = 0x02
    ARM = 0x03
    DISARM = 0x04
    FORCE_COMMAND = 0x05
    HEARTBEAT = 0x06
    CLEAR_FAULT = 0x07
    DEVICE_INFO = 0x81
    ACK = 0x82
    NACK = 0x83
    STATE_REPORT = 0x84
    DEVICE_HEARTBEAT = 0x86


class DeviceState(enum.IntEnum):
    """The device's state machine (``docs/protocol.md``, section *Device state machine*)."""

    UNCONFIGURED = 0  # after power-up or HELLO: motor off, no state reports
    DISARMED = 1  # configured, streaming state reports, motor off
    ARMED = 2  # motor follows FORCE_COMMAND; never with a latched fault


class FaultFlag(enum.IntFlag):
    """Latched fault bits of ``fault_flags``; each one forces the motor off and disarms.

    Bits 8-15 are reserved (sent as 0). A receiver treats any set bit, known or not, as a fault.
    """

    WATCHDOG = 1 << 0  # no valid FORCE_COMMAND within watchdog_timeout_us while armed
    END_STOP_NEG = 1 << 1  # end-stop switch at the -x end of the rail tripped while armed
    END_STOP_POS = 1 << 2  # end-stop switch at the +x end of the rail tripped while armed
    COMMAND_RANGE = 1 << 3  # FORCE_COMMAND with |motor_command| > command_limit while armed
    DRIVER = 1 << 4  # motor driver reported a fault (over-current, over-temperature, supply)
    ESTOP = 1 << 5  # emergency-stop input active
    ENCODER = 1 << 6  # encoder error (illegal quadrature transition, signal loss)
    INTERNAL = 1 << 7  # firmware fault (control tick overrun, failed self-check)


_FAULT_RESERVED = 0xFFFF & ~int(
    FaultFlag.WATCHDOG
    | FaultFlag.END_STOP_NEG
    | FaultFlag.END_STOP_POS
    | FaultFlag.COMMAND_RANGE
    | FaultFlag.DRIVER
    | FaultFlag.ESTOP
    | FaultFlag.ENCODER
    | FaultFlag.INTERNAL
)


class Switch(enum.IntFlag):
    """Live (not latched) input bits of ``switches``; bits 3-7 are reserved (sent as 0)."""

    END_STOP_NEG = 1 << 0  # end-stop at the -x end pressed now
    END_STOP_POS = 1 << 1  # end-stop at the +x end pressed now
    ESTOP = 1 << 2  # emergency-stop input active now


_SWITCH_RESERVED = 0xFF & ~int(Switch.END_STOP_NEG | Switch.END_STOP_POS | Switch.ESTOP)


class NackCode(enum.IntEnum):
    """Error codes a device puts in :class:`Nack` ``error`` (``detail`` is per code)."""

    UNKNOWN_TYPE = 0x01  # valid frame, type not known to this firmware; detail 0
    BAD_LENGTH = 0x02  # known type, wrong length; detail = received frame length [bytes]
    BAD_STATE = 0x03  # not allowed in the current state; detail = DeviceState
    INCOMPATIBLE_VERSION = 0x04  # HELLO major differs; detail = device major | minor << 8
    NOT_ARMED = 0x05  # FORCE_COMMAND while not armed; detail = DeviceState
    OUT_OF_RANGE = 0x06  # |motor_command| > command_limit; detail = command_limit
    BAD_CONFIG = 0x07  # CONFIGURE field outside its range; detail = field index (1-based)
    CONFIG_MISMATCH = 0x08  # encoder resolution differs; detail = the device's value
    FAULT_LATCHED = 0x09  # ARM with a latched fault; detail = fault_flags
    END_STOP_ACTIVE = 0x0A  # ARM while a switch is pressed; detail = switches
    FAULT_PERSISTS = 0x0B  # CLEAR_FAULT: cause still present; detail = remaining fault_flags


class RejectReason(enum.StrEnum):
    """Why a frame was rejected (decoding) or a message refused (encoding)."""

    COBS = "cobs"  # not a valid COBS encoding (or a 0x00 inside the frame)
    OVERSIZE = "oversize"  # more than MAX_ENCODED_LEN bytes before the 0x00 delimiter
    TRUNCATED = "truncated"  # shorter than the header + CRC, or than its type's layout
    EXTENDED = "extended"  # longer than its type's layout (trailing bytes)
    CRC = "crc"  # CRC-32C mismatch
    UNKNOWN_TYPE = "unknown_type"  # valid CRC, type byte unknown (or not a message object)
    WRONG_DIRECTION = "wrong_direction"  # valid frame sent by the wrong side (an echo?)
    INVALID_FIELD = "invalid_field"  # a field value the layout does not allow
    NON_FINITE = "non_finite"  # encoding: NaN or infinity where a number is required
    OUT_OF_RANGE = "out_of_range"  # encoding: a value outside its documented range


#: The reasons a received frame can be rejected for (the others only refuse an encoding).
DECODE_REASONS: tuple[RejectReason, ...] = (
    RejectReason.COBS,
    RejectReason.OVERSIZE,
    RejectReason.TRUNCATED,
    RejectReason.EXTENDED,
    RejectReason.CRC,
    RejectReason.UNKNOWN_TYPE,
    RejectReason.WRONG_DIRECTION,
    RejectReason.INVALID_FIELD,
)


class ProtocolError(ValueError):
    """A frame that cannot be decoded or a message that must not be encoded.

    Attributes
    ----------
    reason : RejectReason
        Machine-readable reason; :class:`FrameDecoder` counts rejections by it.
    detail : str
        Human-readable explanation naming the field or byte count involved.
    """

    def __init__(self, reason: RejectReason, detail: str):
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason.value}: {detail}")


# --------------------------------------------------------------------------------------------
# CRC-32C (Castagnoli): poly 0x1EDC6F41 (reflected 0x82F63B78), init 0xFFFFFFFF, refin and
# refout true, xorout 0xFFFFFFFF; check value crc32c(b"123456789") == 0xE3069283.
# --------------------------------------------------------------------------------------------


def crc32c(data: bytes) -> int:
    """CRC-32C of ``data`` (``docs/protocol.md``, section *CRC*), an int in ``[0, 2**32)``.

    Computed by the ``google-crc32c`` package (hardware CRC32 instructions where the CPU has
    them): about 0.15 us per frame against 9 us for a table-driven loop in CPython. Chosen over
    CRC-16 for its Hamming distance (see the doc).
    """
    return _google_crc32c.value(data)


# --------------------------------------------------------------------------------------------
# Messages: one frozen dataclass per type; ``seq`` is the sender's u16 sequence number.
# Plain ints on the wire side (enums compare equal to them) so that decoding stays fast.
# --------------------------------------------------------------------------------------------


class Message:
    """Base class of every protocol message (each subclass is a frozen dataclass)."""

    __slots__ = ()
    TYPE: ClassVar[MessageType]


@dataclass(frozen=True, slots=True)
class Hello(Message):
    """Host -> device, first frame of a session: the host's protocol version.

    The device answers :class:`DeviceInfo`, or :class:`Nack` ``INCOMPATIBLE_VERSION`` when the
    majors differ. HELLO disarms the device and returns it to ``UNCONFIGURED``.
    """

    TYPE: ClassVar[MessageType] = MessageType.HELLO
    seq: int
    protocol_major: int = PROTOCOL_MAJOR
    protocol_minor: int = PROTOCOL_MINOR


@dataclass(frozen=True, slots=True)
class Configure(Message):
    """Host -> device: timing, limits and encoder resolution; answered by ACK or NACK.

    Attributes
    ----------
    control_period_us : int
        Period of the device's control tick and of its state reports [us], 500 ... 10000.
    watchdog_timeout_us : int
        While armed, longest gap between valid FORCE_COMMANDs before the device stops the motor
        and latches ``WATCHDOG`` [us], ``2 * control_period_us`` ... 1000000.
    command_limit : int
        Largest accepted ``|motor_command|`` [motor command units, 32767 = full scale],
        1 ... 32767. The host's force limit mapped through its calibration.
    pole_counts_per_rev, cart_counts_per_rev : int
        Encoder counts per revolution after quadrature decoding [counts/rev] that the host's
        calibration assumes; 0 = do not check. The device refuses a mismatch with its own.
    """

    TYPE: ClassVar[MessageType] = MessageType.CONFIGURE
    seq: int
    control_period_us: int
    watchdog_timeout_us: int
    command_limit: int
    pole_counts_per_rev: int
    cart_counts_per_rev: int


@dataclass(frozen=True, slots=True)
class Arm(Message):
    """Host -> device: enable the motor (applied command starts at 0); ACK or NACK."""

    TYPE: ClassVar[MessageType] = MessageType.ARM
    seq: int


@dataclass(frozen=True, slots=True)
class Disarm(Message):
    """Host -> device: motor off, state ``DISARMED``; always acknowledged."""

    TYPE: ClassVar[MessageType] = MessageType.DISARM
    seq: int


@dataclass(frozen=True, slots=True)
class ForceCommand(Message):
    """Host -> device, once per control period while armed: the motor command to hold.

    Attributes
    ----------
    motor_command : int
        Signed motor command [motor command units]: 32767 = +100 % of the driver's full-scale
        output pushing the cart toward +x, -32767 = -100 %. The map from newtons to this unit
        is host-side calibration (:func:`motor_command_from_fraction` does the last step).
        Encoding refuses anything but an integer in ``[-32767, 32767]``, so NaN and infinity
        never reach the wire.
    """

    TYPE: ClassVar[MessageType] = MessageType.FORCE_COMMAND
    seq: int
    motor_command: int


@dataclass(frozen=True, slots=True)
class Heartbeat(Message):
    """Host -> device liveness ping in any state; answered by :class:`DeviceHeartbeat`.

    It does not feed the armed watchdog: only a FORCE_COMMAND does, so that a host whose
    control loop has stalled cannot keep a stale force applied.
    """

    TYPE: ClassVar[MessageType] = MessageType.HEARTBEAT
    seq: int


@dataclass(frozen=True, slots=True)
class ClearFault(Message):
    """Host -> device: clear the latched faults in ``fault_mask`` whose cause is gone.

    ACK when none of the requested bits remains latched, else NACK ``FAULT_PERSISTS``. The
    device stays disarmed; it never re-arms by itself.
    """

    TYPE: ClassVar[MessageType] = MessageType.CLEAR_FAULT
    seq: int
    fault_mask: int = 0xFFFF


@dataclass(frozen=True, slots=True)
class DeviceInfo(Message):
    """Device -> host, the answer to :class:`Hello`.

    Attributes
    ----------
    hello_seq : int
        ``seq`` of the HELLO answered.
    protocol_major, protocol_minor : int
        Protocol version of the firmware.
    firmware_major, firmware_minor, firmware_patch : int
        Firmware version.
    firmware_build : int
        Build identifier, e.g. the first 8 hex digits of the firmware's git commit.
    device_id : int
        Identifier of this rig (board serial number or a hash of the MCU unique id).
    pole_counts_per_rev, cart_counts_per_rev : int
        The encoders' counts per revolution after quadrature decoding; 0 = not known.
    """

    TYPE: ClassVar[MessageType] = MessageType.DEVICE_INFO
    seq: int
    hello_seq: int
    protocol_major: int
    protocol_minor: int
    firmware_major: int
    firmware_minor: int
    firmware_patch: int
    firmware_build: int
    device_id: int
    pole_counts_per_rev: int
    cart_counts_per_rev: int


@dataclass(frozen=True, slots=True)
class Ack(Message):
    """Device -> host: the host frame (``acked_type``, ``acked_seq``) was accepted."""

    TYPE: ClassVar[MessageType] = MessageType.ACK
    seq: int
    acked_type: int
    acked_seq: int


@dataclass(frozen=True, slots=True)
class Nack(Message):
    """Device -> host: the host frame (``rejected_type``, ``rejected_seq``) was refused.

    ``error`` is a :class:`NackCode` (unknown codes from a newer minor version are kept as
    ints); ``detail`` is the code-specific value documented there.
    """

    TYPE: ClassVar[MessageType] = MessageType.NACK
    seq: int
    rejected_type: int
    rejected_seq: int
    error: int
    detail: int


@dataclass(frozen=True, slots=True)
class StateReport(Message):
    """Device -> host, once per control period once configured: the sampled state.

    Attributes
    ----------
    device_time_us : int
        Device clock when the encoders were latched [us since boot], u64 (never wraps).
    pole_counts : int
        Pole encoder [counts since boot], counter-clockwise positive in the front view.
    cart_counts : int
        Cart encoder [counts since boot], positive toward +x.
    applied_command : int
        Motor command the driver outputs now [motor command units]; 0 unless armed.
    last_command_seq : int
        ``seq`` of the last FORCE_COMMAND accepted (0 before the first one).
    fault_flags : int
        Latched :class:`FaultFlag` bits.
    switches : int
        Live :class:`Switch` bits.
    device_state : int
        :class:`DeviceState`.
    rx_errors : int
        Host frames the device dropped since boot (COBS, CRC, length, unknown type), u16, wraps.
    """

    TYPE: ClassVar[MessageType] = MessageType.STATE_REPORT
    seq: int
    device_time_us: int
    pole_counts: int
    cart_counts: int
    applied_command: int
    last_command_seq: int
    fault_flags: int
    switches: int
    device_state: int
    rx_errors: int


@dataclass(frozen=True, slots=True)
class DeviceHeartbeat(Message):
    """Device -> host, the answer to :class:`Heartbeat` (works before CONFIGURE too).

    ``echo_seq`` is the ``seq`` of the HEARTBEAT answered, ``device_time_us`` the device clock
    when it was sent [us since boot].
    """

    TYPE: ClassVar[MessageType] = MessageType.DEVICE_HEARTBEAT
    seq: int
    echo_seq: int
    device_time_us: int
    device_state: int
    fault_flags: int


# --------------------------------------------------------------------------------------------
# Layouts: (field, struct code) in wire order after the type byte. The doc's tables are tested
# against these (tests/test_protocol.py), so the document and the code cannot drift apart.
# --------------------------------------------------------------------------------------------

_LAYOUTS: dict[type[Message], tuple[tuple[str, str], ...]] = {
    Hello: (("seq", "H"), ("protocol_major", "B"), ("protocol_minor", "B")),
    Configure: (
        ("seq", "H"),
        ("control_period_us", "I"),
        ("watchdog_timeout_us", "I"),
        ("command_limit", "H"),
        ("pole_counts_per_rev", "I"),
        ("cart_counts_per_rev", "I"),
    ),
    Arm: (("seq", "H"),),
    Disarm: (("seq", "H"),),
    ForceCommand: (("seq", "H"), ("motor_command", "h")),
    Heartbeat: (("seq", "H"),),
    ClearFault: (("seq", "H"), ("fault_mask", "H")),
    DeviceInfo: (
        ("seq", "H"),
        ("hello_seq", "H"),
        ("protocol_major", "B"),
        ("protocol_minor", "B"),
        ("firmware_major", "B"),
        ("firmware_minor", "B"),
        ("firmware_patch", "B"),
        ("firmware_build", "I"),
        ("device_id", "I"),
        ("pole_counts_per_rev", "I"),
        ("cart_counts_per_rev", "I"),
    ),
    Ack: (("seq", "H"), ("acked_type", "B"), ("acked_seq", "H")),
    Nack: (
        ("seq", "H"),
        ("rejected_type", "B"),
        ("rejected_seq", "H"),
        ("error", "B"),
        ("detail", "I"),
    ),
    StateReport: (
        ("seq", "H"),
        ("device_time_us", "Q"),
        ("pole_counts", "i"),
        ("cart_counts", "i"),
        ("applied_command", "h"),
        ("last_command_seq", "H"),
        ("fault_flags", "H"),
        ("switches", "B"),
        ("device_state", "B"),
        ("rx_errors", "H"),
    ),
    DeviceHeartbeat: (
        ("seq", "H"),
        ("echo_seq", "H"),
        ("device_time_us", "Q"),
        ("device_state", "B"),
        ("fault_flags", "H"),
    ),
}

#: Every message class, in type-byte order.
MESSAGE_CLASSES: tuple[type[Message], ...] = tuple(sorted(_LAYOUTS, key=lambda c: c.TYPE))

_WIRE_TYPES = {"B": "u8", "H": "u16", "h": "i16", "I": "u32", "i": "i32", "Q": "u64"}
_RANGES = {
    "B": (0, 0xFF),
    "H": (0, 0xFFFF),
    "h": (-0x8000, 0x7FFF),
    "I": (0, 0xFFFFFFFF),
    "i": (-0x80000000, 0x7FFFFFFF),
    "Q": (0, 0xFFFFFFFFFFFFFFFF),
}


class Field(NamedTuple):
    """One field of a payload layout: name, byte offset in the payload, wire type (``u16``...)."""

    name: str
    offset: int
    wire_type: str


def layout(cls: type[Message]) -> tuple[Field, ...]:
    """The payload layout of message class ``cls``: ``type`` at offset 0, then its fields."""
    fields = [Field("type", 0, "u8")]
    offset = 1
    for name, code in _LAYOUTS[cls]:
        fields.append(Field(name, offset, _WIRE_TYPES[code]))
        offset += struct.calcsize("<" + code)
    return tuple(fields)


def frame_length(cls: type[Message]) -> int:
    """Un-stuffed frame length of ``cls``: header + body + CRC [bytes]."""
    return _CODECS_BY_CLASS[cls].frame_len


# --------------------------------------------------------------------------------------------
# Encoding checks (what a sender must never send) and decoding checks (uninterpretable fields)
# --------------------------------------------------------------------------------------------


def _refuse_number(field: str, value: object, low: int, high: int) -> None:
    """Raise the right ProtocolError for ``value`` that is not an int in ``[low, high]``."""
    if isinstance(value, (bool, complex)) or (
            getattr(value, "dtype", None) is not None and value.dtype.kind in "bc"):
        # True is not 1 unit of motor command, and a complex number has no place on a wire.
        raise ProtocolError(
            RejectReason.INVALID_FIELD, f"{field} must be a real integer, got {value!r}")
    try:
        as_int = operator.index(value)
    except TypeError:
        try:
            as_float = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise ProtocolError(
                RejectReason.INVALID_FIELD, f"{field} must be an integer, got {value!r}"
            ) from None
        if not math.isfinite(as_float):
            raise ProtocolError(
                RejectReason.NON_FINITE, f"{field} must be finite, got {value!r}"
            ) from None
        hint = " (convert with motor_command_from_fraction)" if "command" in field else ""
        raise ProtocolError(
            RejectReason.INVALID_FIELD, f"{field} must be an integer{hint}, got {value!r}"
        ) from None
    if not low <= as_int <= high:
        raise ProtocolError(
            RejectReason.OUT_OF_RANGE,
            f"{field} must satisfy {low} <= {field} <= {high}, got {as_int}",
        )


def _check_int(field: str, value: object, low: int, high: int) -> None:
    if type(value) is int and low <= value <= high:
        return
    _refuse_number(field, value, low, high)


def _check_force_command(m: ForceCommand) -> None:
    c = m.motor_command
    if type(c) is int and -MOTOR_COMMAND_MAX <= c <= MOTOR_COMMAND_MAX:
        return
    _refuse_number("ForceCommand.motor_command", c, -MOTOR_COMMAND_MAX, MOTOR_COMMAND_MAX)


def _check_configure(m: Configure) -> None:
    _check_int(
        "Configure.control_period_us",
        m.control_period_us,
        CONTROL_PERIOD_US_MIN,
        CONTROL_PERIOD_US_MAX,
    )
    _check_int(
        "Configure.watchdog_timeout_us",
        m.watchdog_timeout_us,
        2 * m.control_period_us,
        WATCHDOG_TIMEOUT_US_MAX,
    )
    _check_int("Configure.command_limit", m.command_limit, 1, MOTOR_COMMAND_MAX)


def _check_reserved(field: str, value: object, reserved: int) -> None:
    if type(value) is int and value & reserved:
        raise ProtocolError(
            RejectReason.INVALID_FIELD,
            f"{field} has reserved bits set: {value:#x} & {reserved:#x}",
        )


def _check_device_state(field: str, value: object) -> None:
    try:
        state = operator.index(value)  # ints, DeviceState members, numpy integers
    except TypeError:
        state = None
    if state not in _DEVICE_STATES:
        raise ProtocolError(
            RejectReason.INVALID_FIELD,
            f"{field} must be one of {sorted(_DEVICE_STATES)} (DeviceState), got {value!r}",
        )


_DEVICE_STATES = frozenset(int(s) for s in DeviceState)


def _check_state_report(m: StateReport) -> None:
    _check_device_state("StateReport.device_state", m.device_state)
    _check_int(
        "StateReport.applied_command", m.applied_command, -MOTOR_COMMAND_MAX, MOTOR_COMMAND_MAX
    )
    _check_reserved("StateReport.fault_flags", m.fault_flags, _FAULT_RESERVED)
    _check_reserved("StateReport.switches", m.switches, _SWITCH_RESERVED)


def _check_device_heartbeat(m: DeviceHeartbeat) -> None:
    _check_device_state("DeviceHeartbeat.device_state", m.device_state)
    _check_reserved("DeviceHeartbeat.fault_flags", m.fault_flags, _FAULT_RESERVED)


_ENCODE_CHECKS: dict[type[Message], Callable[[Message], None]] = {
    ForceCommand: _check_force_command,
    Configure: _check_configure,
    StateReport: _check_state_report,
    DeviceHeartbeat: _check_device_heartbeat,
}

# Index (in the unpacked tuple, type byte at 0) of device_state for the types that carry one:
# an unknown state makes the report uninterpretable, unlike unknown fault bits or NACK codes
# that a newer minor version may add.
_DECODE_STATE_INDEX: dict[type[Message], int] = {
    StateReport: 1 + [n for n, _ in _LAYOUTS[StateReport]].index("device_state"),
    DeviceHeartbeat: 1 + [n for n, _ in _LAYOUTS[DeviceHeartbeat]].index("device_state"),
}


class _Codec(NamedTuple):
    cls: type[Message]
    type: int
    direction: Direction
    struct: struct.Struct
    getter: Callable[[Message], tuple]
    frame_len: int
    fields: tuple[tuple[str, str], ...]
    encode_check: Callable[[Message], None] | None
    state_index: int | None


def _make_codec(cls: type[Message]) -> _Codec:
    fields = _LAYOUTS[cls]
    names = [name for name, _ in fields]
    if names != [f.name for f in dataclasses.fields(cls)]:
        raise AssertionError(f"layout of {cls.__name__} does not match its dataclass fields")
    st = struct.Struct("<B" + "".join(code for _, code in fields))
    if st.size + CRC_LEN > MAX_FRAME_LEN:
        raise AssertionError(f"{cls.__name__} exceeds MAX_FRAME_LEN")
    if len(names) > 1:
        getter = operator.attrgetter(*names)
    else:  # attrgetter of one name returns the value, not a 1-tuple
        single = operator.attrgetter(names[0])

        def getter(m: Message) -> tuple:
            return (single(m),)

    direction = DEVICE_TO_HOST if cls.TYPE & 0x80 else HOST_TO_DEVICE
    return _Codec(
        cls,
        int(cls.TYPE),
        direction,
        st,
        getter,
        st.size + CRC_LEN,
        fields,
        _ENCODE_CHECKS.get(cls),
        _DECODE_STATE_INDEX.get(cls),
    )


_CODECS_BY_CLASS: dict[type[Message], _Codec] = {c: _make_codec(c) for c in MESSAGE_CLASSES}
_CODECS_BY_TYPE: dict[int, _Codec] = {c.type: c for c in _CODECS_BY_CLASS.values()}
_U32 = struct.Struct("<I")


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
    codec = _CODECS_BY_CLASS.get(type(message))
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
            low, high = _RANGES[code]
            _check_int(f"{codec.cls.__name__}.{name}", value, low, high)
        raise  # unreachable: some field must have failed its range check above


def encode_frame(message: Message) -> bytes:
    """The complete wire frame of ``message``: COBS(payload || CRC-32C LE) || 0x00.

    Raises :class:`ProtocolError` (see :func:`encode_payload`) before producing any byte.
    """
    payload = encode_payload(message)
    return _cobs.encode(payload + _U32.pack(crc32c(payload))) + _DELIMITER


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
    if n < _MIN_FRAME_LEN:
        raise ProtocolError(
            RejectReason.TRUNCATED, f"{n} bytes, shorter than header + CRC ({_MIN_FRAME_LEN})"
        )
    codec = _CODECS_BY_TYPE.get(raw[0])
    if codec is not None and n != codec.frame_len:
        reason = RejectReason.TRUNCATED if n < codec.frame_len else RejectReason.EXTENDED
        raise ProtocolError(
            reason, f"{codec.cls.__name__} frame of {n} bytes, expected {codec.frame_len}"
        )
    received = _U32.unpack_from(raw, n - CRC_LEN)[0]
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
    if codec.state_index is not None and values[codec.state_index] not in _DEVICE_STATES:
        raise ProtocolError(
            RejectReason.INVALID_FIELD,
            f"{codec.cls.__name__}.device_state {values[codec.state_index]} is not a DeviceState",
        )
    return codec.cls(*values[1:])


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
    if frame[-1:] == _DELIMITER:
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
        parts = (self._buffer + data if self._buffer else data).split(_DELIMITER)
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


# --------------------------------------------------------------------------------------------
# Sequence numbers and motor-command units
# --------------------------------------------------------------------------------------------


def seq_delta(new: int, old: int) -> int:
    """Signed distance ``new - old`` modulo 2**16, in ``[-32768, 32767]`` (1 = the next frame)."""
    return ((new - old + 0x8000) & 0xFFFF) - 0x8000


class SequenceCounter:
    """The sender's sequence numbers: 0, 1, ..., 65535, 0, ... (one counter per direction)."""

    __slots__ = ("_next",)

    def __init__(self, start: int = 0):
        _check_int("SequenceCounter.start", start, 0, SEQ_MODULUS - 1)
        self._next = start

    def next(self) -> int:
        """The sequence number for the next frame (then advance, wrapping at 65536)."""
        seq = self._next
        self._next = (seq + 1) & 0xFFFF
        return seq

    def peek(self) -> int:
        """The sequence number :meth:`next` will return, without advancing."""
        return self._next


class SequenceTracker:
    """Receiver-side bookkeeping of one direction's sequence numbers.

    Frames are never rejected for their sequence number (a lost frame must not make the next
    one unusable); the tracker counts what the gaps imply.

    Attributes
    ----------
    received : int
        Frames observed.
    lost : int
        Frames missing between observed ones (sum of ``delta - 1`` over forward steps).
    out_of_order : int
        Frames whose sequence number did not advance (a duplicate or a restarted sender);
        counting resumes from such a frame.
    """

    __slots__ = ("received", "lost", "out_of_order", "last")

    def __init__(self) -> None:
        self.received = 0
        self.lost = 0
        self.out_of_order = 0
        self.last: int | None = None

    def observe(self, seq: int) -> int:
        """Record ``seq``; return how many frames were lost just before it (0 if none)."""
        gap = 0
        if self.last is not None:
            delta = seq_delta(seq, self.last)
            if delta >= 1:
                gap = delta - 1
                self.lost += gap
            else:
                self.out_of_order += 1
        self.received += 1
        self.last = seq
        return gap


def motor_command_from_fraction(fraction: float) -> int:
    """Motor command for ``fraction`` of the driver's full-scale output (``-1 <= fraction <= 1``).

    Rounds to the nearest unit (error <= 0.5 / 32767 of full scale). This is the last step of
    the host-side calibration newtons -> fraction -> motor command.

    Raises
    ------
    ProtocolError
        ``NON_FINITE`` for NaN or infinity, ``OUT_OF_RANGE`` for ``|fraction| > 1``.
    """
    f = float(fraction)
    if not math.isfinite(f):
        raise ProtocolError(
            RejectReason.NON_FINITE, f"motor command fraction must be finite, got {fraction!r}"
        )
    if not -1.0 <= f <= 1.0:
        raise ProtocolError(
            RejectReason.OUT_OF_RANGE, f"motor command fraction must satisfy -1 <= f <= 1, got {f}"
        )
    return round(f * MOTOR_COMMAND_MAX)


def fraction_from_motor_command(motor_command: int) -> float:
    """Fraction of the driver's full-scale output of ``motor_command`` [1]."""
    return motor_command / MOTOR_COMMAND_MAX
