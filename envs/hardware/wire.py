"""Protocol 3.0 constants, enumerations, :class:`ProtocolError` and the CRC-32C
(``docs/protocol.md`` sections 3-6); see :mod:`ftsmc.envs.hardware.protocol`."""

from __future__ import annotations

import enum

import google_crc32c as _google_crc32c

#: Protocol version implemented here. A device whose major differs is refused at the handshake.
PROTOCOL_MAJOR = 3
PROTOCOL_MINOR = 0

#: Header bytes (``type: u8``, ``seq: u16``) at the start of every payload.
HEADER_LEN = 3
#: CRC-32C bytes after the payload.
CRC_LEN = 4
#: Largest un-stuffed frame (header + body + CRC) any version 2.x or 3.x may use [bytes].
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

DELIMITER = b"\x00"
MIN_FRAME_LEN = HEADER_LEN + CRC_LEN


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
    STOPPING = 3  # the device brakes the cart to rest by itself, then DISARMED (section 8.6)


class FaultFlag(enum.IntFlag):
    """Latched fault bits of ``fault_flags``; each one ends ARMED (a braking stop where the
    cart encoder still works, else motor off: ``docs/protocol.md`` section 8.6).

    Bits 12-15 are reserved (sent as 0). A receiver treats any set bit, known or not, as a fault.
    """

    WATCHDOG = 1 << 0  # no valid FORCE_COMMAND within watchdog_timeout_us while armed
    END_STOP_NEG = 1 << 1  # end-stop switch at the -x end of the rail tripped while armed
    END_STOP_POS = 1 << 2  # end-stop switch at the +x end of the rail tripped while armed
    COMMAND_RANGE = 1 << 3  # FORCE_COMMAND with |motor_command| > command_limit while armed
    DRIVER = 1 << 4  # motor driver reported a fault (over-current, over-temperature, supply)
    ESTOP = 1 << 5  # emergency-stop input active
    ENCODER = 1 << 6  # encoder error (illegal quadrature transition, signal loss)
    INTERNAL = 1 << 7  # firmware fault (control tick overrun, failed self-check)
    POSITION_LIMIT = 1 << 8  # the cart, with its stopping distance, would pass the device limit
    CART_ENCODER_STUCK = 1 << 9  # the cart encoder stopped counting while the cart must move
    POLE_ENCODER_STUCK = 1 << 10  # the pole encoder stopped counting while the pole must move
    HOST_CLOSED = 1 << 11  # the host closed the port (USB DTR drop) while armed


FAULT_RESERVED = 0xFFFF & ~sum(int(f) for f in FaultFlag)


class Switch(enum.IntFlag):
    """Live (not latched) input bits of ``switches``; bits 3-7 are reserved (sent as 0)."""

    END_STOP_NEG = 1 << 0  # end-stop at the -x end pressed now
    END_STOP_POS = 1 << 1  # end-stop at the +x end pressed now
    ESTOP = 1 << 2  # emergency-stop input active now


SWITCH_RESERVED = 0xFF & ~int(Switch.END_STOP_NEG | Switch.END_STOP_POS | Switch.ESTOP)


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
    WRONG_SESSION = 0x0C  # host frame whose session nonce is not the open session's; detail 0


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


