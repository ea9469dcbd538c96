"""Protocol 2.0 messages: one frozen dataclass per type, their wire layouts and the checks
of what a sender must never send (``docs/protocol.md`` section 5); see
:mod:`ftsmc.envs.hardware.protocol`."""

from __future__ import annotations

import dataclasses
import math
import operator
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

from .wire import (
    CONTROL_PERIOD_US_MAX,
    CONTROL_PERIOD_US_MIN,
    CRC_LEN,
    DEVICE_TO_HOST,
    FAULT_RESERVED,
    HOST_TO_DEVICE,
    MAX_FRAME_LEN,
    MOTOR_COMMAND_MAX,
    PROTOCOL_MAJOR,
    PROTOCOL_MINOR,
    SWITCH_RESERVED,
    WATCHDOG_TIMEOUT_US_MAX,
    DeviceState,
    Direction,
    MessageType,
    ProtocolError,
    RejectReason,
)

# --------------------------------------------------------------------------------------------
# Messages: one frozen dataclass per type; ``seq`` is the sender's u16 sequence number.
# Plain ints on the wire side (enums compare equal to them) so that decoding stays fast.
# Every host -> device message ends with ``session``, the u32 nonce the host chose for this
# session in its HELLO (never 0): a required keyword, so no client can forget it, and the last
# body field on the wire, so a device finds it at the same place (frame end - 8) in every frame.
# --------------------------------------------------------------------------------------------


def _session_field():
    return dataclasses.field(kw_only=True)


class Message:
    """Base class of every protocol message (each subclass is a frozen dataclass)."""

    __slots__ = ()
    TYPE: ClassVar[MessageType]


@dataclass(frozen=True, slots=True)
class Hello(Message):
    """Host -> device, first frame of a session: the host's protocol version.

    The device answers :class:`DeviceInfo`, or :class:`Nack` ``INCOMPATIBLE_VERSION`` when the
    majors differ. HELLO stops the device (a braking stop if it was armed), returns it to
    ``UNCONFIGURED`` and opens a new session: ``session`` is the host's nonce (a random u32,
    never 0) that every later host frame of the session carries; the device drops any host
    frame with another nonce and counts it (``StateReport.foreign_frames``).
    """

    TYPE: ClassVar[MessageType] = MessageType.HELLO
    seq: int
    protocol_major: int = PROTOCOL_MAJOR
    protocol_minor: int = PROTOCOL_MINOR
    session: int = _session_field()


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
    position_min_counts, position_max_counts : int
        The device's own position limit [cart counts since power-up], min < max: while armed,
        the cart's predicted stopping point (position plus the braking distance at
        ``brake_decel_counts_s2``) must stay inside, else the device latches POSITION_LIMIT
        and brakes. Independent of the host's soft rail limit.
    brake_command : int
        Motor command magnitude of the device's braking stop, 1 ... ``command_limit``.
    brake_decel_counts_s2 : int
        Deceleration the device assumes for its stopping distance [cart counts/s^2], >= 1 (the
        host's conservative figure for ``brake_command`` on this rig).
    stuck_window_us : int
        Window of the device's stuck-encoder detection [us], ``2 * control_period_us`` ...
        1000000 (section 8.6).
    stuck_command : int
        Motor command magnitude that must move the cart [motor command units], 1 ... 32767:
        held with one sign for ``stuck_window_us`` without one cart count, the cart encoder is
        stuck.
    """

    TYPE: ClassVar[MessageType] = MessageType.CONFIGURE
    seq: int
    control_period_us: int
    watchdog_timeout_us: int
    command_limit: int
    pole_counts_per_rev: int
    cart_counts_per_rev: int
    position_min_counts: int
    position_max_counts: int
    brake_command: int
    brake_decel_counts_s2: int
    stuck_window_us: int
    stuck_command: int
    session: int = _session_field()


@dataclass(frozen=True, slots=True)
class Arm(Message):
    """Host -> device: enable the motor (applied command starts at 0); ACK or NACK."""

    TYPE: ClassVar[MessageType] = MessageType.ARM
    seq: int
    session: int = _session_field()


@dataclass(frozen=True, slots=True)
class Disarm(Message):
    """Host -> device: end ARMED; always acknowledged. While armed the device brakes the cart
    to rest (``STOPPING``) and then reports ``DISARMED``: a host confirms the stop from that
    report, not from the ACK alone."""

    TYPE: ClassVar[MessageType] = MessageType.DISARM
    seq: int
    session: int = _session_field()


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
    session: int = _session_field()


@dataclass(frozen=True, slots=True)
class Heartbeat(Message):
    """Host -> device liveness ping in any state; answered by :class:`DeviceHeartbeat`.

    It does not feed the armed watchdog: only a FORCE_COMMAND does, so that a host whose
    control loop has stalled cannot keep a stale force applied.
    """

    TYPE: ClassVar[MessageType] = MessageType.HEARTBEAT
    seq: int
    session: int = _session_field()


@dataclass(frozen=True, slots=True)
class ClearFault(Message):
    """Host -> device: clear the latched faults in ``fault_mask`` whose cause is gone.

    ACK when none of the requested bits remains latched, else NACK ``FAULT_PERSISTS``. The
    device stays disarmed; it never re-arms by itself.
    """

    TYPE: ClassVar[MessageType] = MessageType.CLEAR_FAULT
    seq: int
    fault_mask: int = 0xFFFF
    session: int = _session_field()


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
    session : int
        The nonce of the HELLO answered: the session the device now accepts frames of.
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
    session: int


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
    foreign_frames : int
        Valid host frames with another session's nonce dropped since the last HELLO, u16,
        wraps: another process or an earlier session writes to this link.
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
    foreign_frames: int


@dataclass(frozen=True, slots=True)
class DeviceHeartbeat(Message):
    """Device -> host, the answer to :class:`Heartbeat` (works before CONFIGURE too).

    ``echo_seq`` is the ``seq`` of the HEARTBEAT answered, ``device_time_us`` the device clock
    when it was sent [us since boot]; ``switches`` the live end-stop and e-stop inputs
    (:class:`Switch` bits, 1 = pressed or wire broken; protocol 3.0), read in every state, so a
    host sees them before CONFIGURE.
    """

    TYPE: ClassVar[MessageType] = MessageType.DEVICE_HEARTBEAT
    seq: int
    echo_seq: int
    device_time_us: int
    device_state: int
    fault_flags: int
    switches: int


# --------------------------------------------------------------------------------------------
# Layouts: (field, struct code) in wire order after the type byte. The doc's tables are tested
# against these (tests/test_protocol.py), so the document and the code cannot drift apart.
# --------------------------------------------------------------------------------------------

_LAYOUTS: dict[type[Message], tuple[tuple[str, str], ...]] = {
    Hello: (("seq", "H"), ("protocol_major", "B"), ("protocol_minor", "B"), ("session", "I")),
    Configure: (
        ("seq", "H"),
        ("control_period_us", "I"),
        ("watchdog_timeout_us", "I"),
        ("command_limit", "H"),
        ("pole_counts_per_rev", "I"),
        ("cart_counts_per_rev", "I"),
        ("position_min_counts", "i"),
        ("position_max_counts", "i"),
        ("brake_command", "H"),
        ("brake_decel_counts_s2", "I"),
        ("stuck_window_us", "I"),
        ("stuck_command", "H"),
        ("session", "I"),
    ),
    Arm: (("seq", "H"), ("session", "I")),
    Disarm: (("seq", "H"), ("session", "I")),
    ForceCommand: (("seq", "H"), ("motor_command", "h"), ("session", "I")),
    Heartbeat: (("seq", "H"), ("session", "I")),
    ClearFault: (("seq", "H"), ("fault_mask", "H"), ("session", "I")),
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
        ("session", "I"),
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
        ("foreign_frames", "H"),
    ),
    DeviceHeartbeat: (
        ("seq", "H"),
        ("echo_seq", "H"),
        ("device_time_us", "Q"),
        ("device_state", "B"),
        ("fault_flags", "H"),
        ("switches", "B"),
    ),
}

#: Every message class, in type-byte order.
MESSAGE_CLASSES: tuple[type[Message], ...] = tuple(sorted(_LAYOUTS, key=lambda c: c.TYPE))

_WIRE_TYPES = {"B": "u8", "H": "u16", "h": "i16", "I": "u32", "i": "i32", "Q": "u64"}
RANGES = {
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
    return CODECS_BY_CLASS[cls].frame_len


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


def check_int(field: str, value: object, low: int, high: int) -> None:
    if type(value) is int and low <= value <= high:
        return
    _refuse_number(field, value, low, high)


SESSION_MAX = 0xFFFFFFFF


def _check_session(m: Message) -> None:
    """Every host frame carries the session's nonce, and 0 is never one (a zeroed buffer)."""
    check_int(f"{type(m).__name__}.session", m.session, 1, SESSION_MAX)


def _check_force_command(m: ForceCommand) -> None:
    c = m.motor_command
    if not (type(c) is int and -MOTOR_COMMAND_MAX <= c <= MOTOR_COMMAND_MAX):
        _refuse_number("ForceCommand.motor_command", c, -MOTOR_COMMAND_MAX, MOTOR_COMMAND_MAX)
    s = m.session
    if not (type(s) is int and 1 <= s <= SESSION_MAX):
        _check_session(m)


def _check_configure(m: Configure) -> None:
    check_int(
        "Configure.control_period_us",
        m.control_period_us,
        CONTROL_PERIOD_US_MIN,
        CONTROL_PERIOD_US_MAX,
    )
    check_int(
        "Configure.watchdog_timeout_us",
        m.watchdog_timeout_us,
        2 * m.control_period_us,
        WATCHDOG_TIMEOUT_US_MAX,
    )
    check_int("Configure.command_limit", m.command_limit, 1, MOTOR_COMMAND_MAX)
    check_int("Configure.position_min_counts", m.position_min_counts, -0x80000000, 0x7FFFFFFE)
    check_int("Configure.position_max_counts", m.position_max_counts,
              m.position_min_counts + 1, 0x7FFFFFFF)
    check_int("Configure.brake_command", m.brake_command, 1, m.command_limit)
    check_int("Configure.brake_decel_counts_s2", m.brake_decel_counts_s2, 1, 0xFFFFFFFF)
    check_int("Configure.stuck_window_us", m.stuck_window_us, 2 * m.control_period_us,
              WATCHDOG_TIMEOUT_US_MAX)
    check_int("Configure.stuck_command", m.stuck_command, 1, MOTOR_COMMAND_MAX)
    _check_session(m)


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
    if state not in DEVICE_STATES:
        raise ProtocolError(
            RejectReason.INVALID_FIELD,
            f"{field} must be one of {sorted(DEVICE_STATES)} (DeviceState), got {value!r}",
        )


DEVICE_STATES = frozenset(int(s) for s in DeviceState)


def _check_state_report(m: StateReport) -> None:
    _check_device_state("StateReport.device_state", m.device_state)
    check_int(
        "StateReport.applied_command", m.applied_command, -MOTOR_COMMAND_MAX, MOTOR_COMMAND_MAX
    )
    _check_reserved("StateReport.fault_flags", m.fault_flags, FAULT_RESERVED)
    _check_reserved("StateReport.switches", m.switches, SWITCH_RESERVED)


def _check_device_heartbeat(m: DeviceHeartbeat) -> None:
    _check_device_state("DeviceHeartbeat.device_state", m.device_state)
    _check_reserved("DeviceHeartbeat.fault_flags", m.fault_flags, FAULT_RESERVED)
    _check_reserved("DeviceHeartbeat.switches", m.switches, SWITCH_RESERVED)


_ENCODE_CHECKS: dict[type[Message], Callable[[Message], None]] = {
    ForceCommand: _check_force_command,
    Configure: _check_configure,
    Hello: _check_session,
    Arm: _check_session,
    Disarm: _check_session,
    Heartbeat: _check_session,
    ClearFault: _check_session,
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
    build: Callable[[tuple], Message]  # the message from its unpacked tuple (type at 0)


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
    if names[-1] == "session" and direction is HOST_TO_DEVICE:  # ``session`` is keyword-only

        def build(values: tuple) -> Message:
            return cls(*values[1:-1], session=values[-1])
    else:

        def build(values: tuple) -> Message:
            return cls(*values[1:])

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
        build,
    )


CODECS_BY_CLASS: dict[type[Message], _Codec] = {c: _make_codec(c) for c in MESSAGE_CLASSES}
CODECS_BY_TYPE: dict[int, _Codec] = {c.type: c for c in CODECS_BY_CLASS.values()}
U32 = struct.Struct("<I")


