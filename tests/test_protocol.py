"""Wire protocol (envs/hardware/protocol.py) against docs/protocol.md and against bad input."""

from __future__ import annotations

import dataclasses
import math
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from cobs import cobs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ftsmc.envs.hardware import protocol as p
from ftsmc.envs.hardware.protocol import (
    DEVICE_TO_HOST,
    HOST_TO_DEVICE,
    MAX_ENCODED_LEN,
    MESSAGE_CLASSES,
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
    FrameDecoder,
    Heartbeat,
    Hello,
    Nack,
    NackCode,
    ProtocolError,
    RejectReason,
    SequenceCounter,
    SequenceTracker,
    StateReport,
    Switch,
    crc32c,
    decode_frame,
    decode_unstuffed,
    encode_frame,
    encode_payload,
)

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# One example of every message type, with non-trivial values in every field.
S = 0x9E3779B9  # a session nonce with every byte non-zero
EXAMPLES = [
    Hello(seq=0, session=S),
    Configure(
        seq=1,
        control_period_us=1000,
        watchdog_timeout_us=10_000,
        command_limit=20_000,
        pole_counts_per_rev=4096,
        cart_counts_per_rev=2000,
        position_min_counts=-15320,
        position_max_counts=15320,
        brake_command=20_000,
        brake_decel_counts_s2=217_300,
        stuck_window_us=250_000,
        stuck_command=5243,
        session=S,
    ),
    Arm(seq=2, session=S),
    Disarm(seq=65535, session=0xFFFFFFFF),
    ForceCommand(seq=3, motor_command=-32767, session=S),
    Heartbeat(seq=4, session=1),
    ClearFault(seq=5, fault_mask=int(FaultFlag.WATCHDOG | FaultFlag.END_STOP_POS), session=S),
    DeviceInfo(
        seq=0,
        hello_seq=0,
        protocol_major=2,
        protocol_minor=0,
        firmware_major=2,
        firmware_minor=3,
        firmware_patch=4,
        firmware_build=0xDEADBEEF,
        device_id=0x00C0FFEE,
        pole_counts_per_rev=4096,
        cart_counts_per_rev=0,
        session=S,
    ),
    Ack(seq=1, acked_type=p.MessageType.ARM, acked_seq=2),
    Nack(seq=2, rejected_type=5, rejected_seq=3, error=NackCode.NOT_ARMED, detail=1),
    StateReport(
        seq=40_000,
        device_time_us=2**63 + 12345,
        pole_counts=-(2**31),
        cart_counts=2**31 - 1,
        applied_command=32767,
        last_command_seq=65535,
        fault_flags=int(FaultFlag.INTERNAL | FaultFlag.HOST_CLOSED),
        switches=int(Switch.ESTOP),
        device_state=DeviceState.STOPPING,
        rx_errors=65535,
        foreign_frames=65535,
    ),
    DeviceHeartbeat(
        seq=7, echo_seq=4, device_time_us=99, device_state=0, fault_flags=int(FaultFlag.ESTOP),
        switches=int(Switch.ESTOP | Switch.END_STOP_NEG),
    ),
]


def raw_frame(payload: bytes) -> bytes:
    """payload || CRC (little-endian), un-stuffed."""
    return payload + struct.pack("<I", crc32c(payload))


def wire(raw: bytes) -> bytes:
    return cobs.encode(raw) + b"\x00"


# --------------------------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------------------------


def test_examples_cover_every_message_type():
    assert sorted({type(m) for m in EXAMPLES}, key=lambda c: c.TYPE) == list(MESSAGE_CLASSES)


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_every_type(message):
    frame = encode_frame(message)
    assert decode_frame(frame) == message
    assert len(frame) == p.frame_length(type(message)) + 2  # COBS byte + delimiter
    assert frame.count(0) == 1 and frame[-1] == 0
    assert FrameDecoder().feed(frame) == [message]


u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
u64 = st.integers(0, 2**64 - 1)
i32 = st.integers(-(2**31), 2**31 - 1)
command = st.integers(-32767, 32767)
state = st.sampled_from(list(DeviceState))
faults = st.integers(0, 0xFFF)  # defined bits only: reserved bits must not be sent
session = st.integers(1, 0xFFFFFFFF)  # 0 is never a session
switches = st.integers(0, 0x07)


@st.composite
def configure(draw):
    period = draw(st.integers(p.CONTROL_PERIOD_US_MIN, p.CONTROL_PERIOD_US_MAX))
    limit = draw(st.integers(1, 32767))
    low = draw(st.integers(-(2**31), 2**31 - 2))
    return Configure(
        seq=draw(u16),
        control_period_us=period,
        watchdog_timeout_us=draw(st.integers(2 * period, p.WATCHDOG_TIMEOUT_US_MAX)),
        command_limit=limit,
        pole_counts_per_rev=draw(u32),
        cart_counts_per_rev=draw(u32),
        position_min_counts=low,
        position_max_counts=draw(st.integers(low + 1, 2**31 - 1)),
        brake_command=draw(st.integers(1, limit)),
        brake_decel_counts_s2=draw(st.integers(1, 0xFFFFFFFF)),
        stuck_window_us=draw(st.integers(2 * period, p.WATCHDOG_TIMEOUT_US_MAX)),
        stuck_command=draw(st.integers(1, 32767)),
        session=draw(session),
    )


MESSAGES = st.one_of(
    st.builds(Hello, u16, u8, u8, session=session),
    configure(),
    st.builds(Arm, u16, session=session),
    st.builds(Disarm, u16, session=session),
    st.builds(ForceCommand, u16, command, session=session),
    st.builds(Heartbeat, u16, session=session),
    st.builds(ClearFault, u16, u16, session=session),
    st.builds(DeviceInfo, u16, u16, u8, u8, u8, u8, u8, u32, u32, u32, u32, u32),
    st.builds(Ack, u16, u8, u16),
    st.builds(Nack, u16, u8, u16, u8, u32),
    st.builds(StateReport, u16, u64, i32, i32, command, u16, faults, switches, state, u16,
              u16),
    st.builds(DeviceHeartbeat, u16, u16, u64, state, faults, switches),
)


@FUZZ
@given(MESSAGES)
def test_round_trip_drawn_fields(message):
    frame = encode_frame(message)
    assert decode_frame(frame) == message
    assert decode_frame(frame, expect=message_direction(message)) == message
    assert len(frame) <= MAX_ENCODED_LEN + 1


def message_direction(message):
    return DEVICE_TO_HOST if message.TYPE & 0x80 else HOST_TO_DEVICE


@FUZZ
@given(st.lists(MESSAGES, min_size=1, max_size=20), st.data())
def test_stream_of_messages_split_anywhere(messages, data):
    stream = b"".join(encode_frame(m) for m in messages)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    decoder = FrameDecoder()
    out = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        out += decoder.feed(stream[a:b])
    assert out == messages
    assert decoder.rejected_total == 0 and decoder.buffered == 0


# --------------------------------------------------------------------------------------------
# The document: layouts, lengths, test vectors
# --------------------------------------------------------------------------------------------


def doc_text() -> str:
    return DOC.read_text(encoding="utf-8")


def test_doc_layout_tables_match_code():
    text = doc_text()
    for cls in MESSAGE_CLASSES:
        name = cls.TYPE.name
        section = re.search(rf"^### 0x{cls.TYPE:02X} {name} .*?(?=^#)", text, re.M | re.S)
        assert section, f"no section for {name} in {DOC.name}"
        rows = re.findall(r"^\| (\d+) \| (\d+) \| `(\w+)` \| (\w+) \|", section.group(0), re.M)
        documented = [(field, int(off), wire) for off, _, field, wire in rows]
        code = [(f.name, f.offset, f.wire_type) for f in p.layout(cls)]
        assert documented == code, name
        sizes = [int(size) for _, size, _, _ in rows]
        assert sum(sizes) + p.CRC_LEN == p.frame_length(cls), name


def test_doc_message_table_matches_code():
    rows = re.findall(
        r"^\| `0x([0-9A-F]{2})` \| (\w+) \| .*? \| (\d+) \| (\d+) \| (\d+) \|", doc_text(), re.M
    )
    documented = {int(t, 16): (name, int(b), int(f), int(w)) for t, name, b, f, w in rows}
    code = {}
    for cls in MESSAGE_CLASSES:
        n = p.frame_length(cls)
        code[int(cls.TYPE)] = (cls.TYPE.name, n - p.HEADER_LEN - p.CRC_LEN, n, n + 2)
    assert documented == code


def test_doc_crc_check_value():
    m = re.search(r"^crc32c ([0-9a-f]+) = ([0-9a-f]{8})$", doc_text(), re.M)
    data, value = bytes.fromhex(m.group(1)), int(m.group(2), 16)
    assert data == b"123456789"
    assert crc32c(data) == value == 0xE3069283
    assert crc32c(b"") == 0


def test_doc_frame_vectors():
    block = doc_text().split("## 12. Test vectors", 1)[1]
    vectors = re.findall(
        r"^(\w+) ((?:\w+=-?\d+ ?)+)\n  payload ([0-9a-f ]+)\n  crc +([0-9a-f ]+)\n"
        r"  wire +([0-9a-f ]+)$",
        block,
        re.M,
    )
    assert len(vectors) >= 5
    classes = {cls.__name__: cls for cls in MESSAGE_CLASSES}
    for name, fields, payload, crc, wire_hex in vectors:
        kwargs = {k: int(v) for k, v in (f.split("=") for f in fields.split())}
        message = classes[name](**kwargs)
        assert encode_payload(message) == bytes.fromhex(payload), name
        assert struct.pack("<I", crc32c(bytes.fromhex(payload))) == bytes.fromhex(crc), name
        assert encode_frame(message) == bytes.fromhex(wire_hex), name
        assert decode_frame(bytes.fromhex(wire_hex)) == message, name


def test_doc_constants_match_code():
    text = doc_text()
    assert f"version {p.PROTOCOL_MAJOR}.{p.PROTOCOL_MINOR}" in text.splitlines()[0]
    assert f"| {p.MAX_FRAME_LEN} |" in text.replace("  ", " ")
    for code in NackCode:
        assert re.search(rf"^\| 0x{code:02X} \| {code.name} \|", text, re.M), code
    for bit in FaultFlag:
        assert re.search(rf"^\| {bit.bit_length() - 1} \| {bit.name} \|", text, re.M), bit


# --------------------------------------------------------------------------------------------
# CRC strength: no undetected error of <= 5 flipped bits (Hamming distance >= 6)
# --------------------------------------------------------------------------------------------


# RFC 3720 (iSCSI) appendix B.4 test vectors of CRC-32C, as the wire's little-endian u32.
CRC32C_VECTORS = [
    (bytes(32), 0x8A9136AA),
    (b"\xff" * 32, 0x62A8AB43),
    (bytes(range(32)), 0x46DD794E),
    (bytes(range(31, -1, -1)), 0x113FDB5C),
    (b"123456789", 0xE3069283),
]


def bitwise_crc32c(data: bytes) -> int:
    """The CRC-32C definition, one bit at a time (reflected polynomial 0x82F63B78)."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0x82F63B78 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


@pytest.mark.parametrize(("data", "value"), CRC32C_VECTORS, ids=range(len(CRC32C_VECTORS)))
def test_crc32c_conforms_to_the_rfc3720_vectors(data, value):
    assert crc32c(data) == value == bitwise_crc32c(data)


@given(st.binary(max_size=p.MAX_FRAME_LEN))
def test_crc32c_equals_the_bitwise_definition(data):
    assert crc32c(data) == bitwise_crc32c(data)


def error_syndromes(frame_len: int) -> np.ndarray:
    """CRC syndrome of each single-bit error of a ``frame_len``-byte frame (data bits, CRC bits).

    The CRC is affine in the data, so a multi-bit error is undetected iff the XOR of its bits'
    syndromes is 0.
    """
    data = bytes(frame_len - p.CRC_LEN)
    base = crc32c(data)
    out = []
    for i in range(len(data) * 8):
        flipped = bytearray(data)
        flipped[i // 8] ^= 1 << (i % 8)
        out.append(crc32c(bytes(flipped)) ^ base)
    out += [1 << i for i in range(32)]  # a flipped bit of the CRC field itself
    return np.array(out, dtype=np.uint64)


@pytest.mark.parametrize("frame_len", [p.frame_length(StateReport), p.MAX_FRAME_LEN])
def test_crc_detects_every_error_of_up_to_four_bits(frame_len):
    s = error_syndromes(frame_len)
    i, j = np.triu_indices(len(s), 1)
    pairs = s[i] ^ s[j]
    assert np.all(s != 0)  # 1 bit
    assert len(np.unique(s)) == len(s)  # 2 bits
    assert not np.isin(pairs, s).any()  # 3 bits
    assert len(np.unique(pairs)) == len(pairs)  # 4 bits


@pytest.mark.parametrize("frame_len", [p.frame_length(StateReport), p.MAX_FRAME_LEN])
def test_crc_detects_every_five_bit_error(frame_len):
    s = error_syndromes(frame_len)
    i, j = np.triu_indices(len(s), 1)
    pairs = np.sort(s[i] ^ s[j])
    hits = 0
    for a in range(len(s)):
        for b in range(a + 1, len(s) - 1):
            triples = s[a] ^ s[b] ^ s[b + 1 :]
            k = np.minimum(np.searchsorted(pairs, triples), len(pairs) - 1)
            hits += int(np.count_nonzero(pairs[k] == triples))
    assert hits == 0


# --------------------------------------------------------------------------------------------
# Corrupted, truncated, extended frames
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda m: type(m).__name__)
def test_every_single_bit_flip_is_rejected(message):
    raw = raw_frame(encode_payload(message))
    decoder = FrameDecoder()
    good = encode_frame(message)
    for bit in range(len(raw) * 8):
        bad = bytearray(raw)
        bad[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(ProtocolError) as info:
            decode_unstuffed(bytes(bad))
        if bit >= 8:  # type byte intact: the length is right, so only the CRC can catch it
            assert info.value.reason is RejectReason.CRC
        else:
            assert info.value.reason in {
                RejectReason.CRC,
                RejectReason.TRUNCATED,
                RejectReason.EXTENDED,
            }
        # In a stream: the flipped frame is dropped and the following good frame still decodes.
        assert decoder.feed(wire(bytes(bad)) + good) == [message]
    assert decoder.frames_ok == len(raw) * 8
    assert decoder.rejected_total == len(raw) * 8


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda m: type(m).__name__)
def test_flips_of_the_encoded_bytes_never_decode(message):
    frame = encode_frame(message)[:-1]
    for bit in range(len(frame) * 8):
        bad = bytearray(frame)
        bad[bit // 8] ^= 1 << (bit % 8)
        decoder = FrameDecoder()
        assert decoder.feed(bytes(bad) + b"\x00") == []
        assert decoder.rejected_total >= 1


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda m: type(m).__name__)
def test_truncated_frames_are_rejected(message):
    raw = raw_frame(encode_payload(message))
    decoder = FrameDecoder()
    for n in range(1, len(raw)):
        with pytest.raises(ProtocolError) as info:
            decode_unstuffed(raw[:n])
        assert info.value.reason is RejectReason.TRUNCATED
        decoder.feed(wire(raw[:n]))
    assert decoder.rejected[RejectReason.TRUNCATED] == len(raw) - 1
    assert decoder.frames_ok == 0
    # Bytes lost from the end of the encoded frame (the stream kept its delimiter):
    encoded = encode_frame(message)[:-1]
    for n in range(1, len(encoded)):
        with pytest.raises(ProtocolError) as info:
            decode_frame(encoded[:n])
        assert info.value.reason in {RejectReason.COBS, RejectReason.TRUNCATED}


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda m: type(m).__name__)
def test_extended_frames_are_rejected(message):
    raw = raw_frame(encode_payload(message))
    decoder = FrameDecoder()
    for extra in (b"\x01", b"\x00", b"\xff" * 7, raw[:4]):
        for bad in (raw + extra, raw_frame(encode_payload(message) + extra)):
            with pytest.raises(ProtocolError) as info:
                decode_unstuffed(bad)
            assert info.value.reason is RejectReason.EXTENDED
            decoder.feed(wire(bad))
    assert decoder.rejected[RejectReason.EXTENDED] == 8
    assert decoder.frames_ok == 0


def test_oversize_run_is_counted_once_and_the_next_frame_decodes():
    good = encode_frame(ForceCommand(seq=9, motor_command=5, session=S))
    decoder = FrameDecoder()
    junk = bytes(range(1, 256)) * 3  # 765 bytes, no delimiter
    out = []
    for i in range(0, len(junk), 50):
        out += decoder.feed(junk[i : i + 50])
        assert decoder.buffered <= MAX_ENCODED_LEN
    out += decoder.feed(b"\x00" + good)
    assert out == [ForceCommand(seq=9, motor_command=5, session=S)]
    assert decoder.rejected[RejectReason.OVERSIZE] == 1
    assert decoder.rejected_total == 1
    with pytest.raises(ProtocolError) as info:
        decode_frame(b"\x01" * (MAX_ENCODED_LEN + 1))
    assert info.value.reason is RejectReason.OVERSIZE


def test_unknown_type_with_valid_crc():
    bad = raw_frame(bytes([0x42, 1, 0]))
    with pytest.raises(ProtocolError) as info:
        decode_unstuffed(bad)
    assert info.value.reason is RejectReason.UNKNOWN_TYPE
    with pytest.raises(ProtocolError) as info:
        encode_frame(object())
    assert info.value.reason is RejectReason.UNKNOWN_TYPE


def test_unknown_device_state_is_an_invalid_field():
    report = EXAMPLES[10]
    payload = bytearray(encode_payload(report))
    payload[26] = 4  # device_state offset (doc, section 7); 0-3 are states
    with pytest.raises(ProtocolError) as info:
        decode_unstuffed(raw_frame(bytes(payload)))
    assert info.value.reason is RejectReason.INVALID_FIELD
    assert "device_state" in str(info.value)


def test_wrong_direction_is_rejected_when_expected():
    command = encode_frame(ForceCommand(seq=1, motor_command=1, session=S))
    host = FrameDecoder(expect=DEVICE_TO_HOST)
    assert host.feed(command) == []
    assert host.rejected[RejectReason.WRONG_DIRECTION] == 1
    assert FrameDecoder(expect=HOST_TO_DEVICE).feed(command) == [ForceCommand(1, 1, session=S)]


def test_empty_frames_are_ignored_not_rejected():
    decoder = FrameDecoder()
    out = decoder.feed(b"\x00\x00" + encode_frame(Arm(seq=3, session=S)) + b"\x00")
    assert out == [Arm(seq=3, session=S)]
    assert decoder.empty_frames == 3 and decoder.rejected_total == 0


@FUZZ
@given(st.lists(st.tuples(st.binary(max_size=80), MESSAGES), min_size=1, max_size=8), st.data())
def test_resynchronises_after_garbage(items, data):
    stream = b"".join(garbage + b"\x00" + encode_frame(m) for garbage, m in items)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    decoder = FrameDecoder()
    out = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        out += decoder.feed(stream[a:b])
    assert out == [m for _, m in items]


# --------------------------------------------------------------------------------------------
# Fuzz: arbitrary bytes raise only ProtocolError or yield valid messages
# --------------------------------------------------------------------------------------------


@FUZZ
@given(st.binary(max_size=120))
def test_decode_frame_fuzz_raises_only_protocol_error(data):
    try:
        message = decode_frame(data)
    except ProtocolError as exc:
        assert exc.reason in p.DECODE_REASONS
    else:
        assert decode_frame(encode_frame(message)) == message


@FUZZ
@given(st.binary(max_size=80))
def test_decode_unstuffed_fuzz_raises_only_protocol_error(data):
    for raw in (data, raw_frame(data)):  # arbitrary bytes, and arbitrary bytes with a valid CRC
        try:
            message = decode_unstuffed(raw)
        except ProtocolError as exc:
            assert exc.reason in p.DECODE_REASONS
        else:
            assert encode_payload(message) == raw[: -p.CRC_LEN]


@FUZZ
@given(st.lists(st.binary(max_size=100), max_size=10))
def test_stream_decoder_fuzz_never_raises(chunks):
    decoder = FrameDecoder()
    for chunk in chunks:
        for message in decoder.feed(chunk):
            assert decode_frame(encode_frame(message)) == message
        assert decoder.buffered <= MAX_ENCODED_LEN
    delimiters = sum(c.count(0) for c in chunks)
    assert decoder.frames_ok + decoder.empty_frames <= delimiters
    assert decoder.bytes_in == sum(map(len, chunks))


# --------------------------------------------------------------------------------------------
# Encoding refuses what must never be sent
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, np.float64("nan")])
def test_non_finite_force_cannot_be_encoded(value):
    with pytest.raises(ProtocolError) as info:
        encode_frame(ForceCommand(seq=1, motor_command=value, session=S))
    assert info.value.reason is RejectReason.NON_FINITE
    assert "motor_command" in str(info.value)
    with pytest.raises(ProtocolError) as info:
        p.motor_command_from_fraction(value)
    assert info.value.reason is RejectReason.NON_FINITE


@FUZZ
@given(st.floats(allow_nan=True, allow_infinity=True))
def test_float_commands_are_never_encoded(value):
    with pytest.raises(ProtocolError) as info:
        encode_frame(ForceCommand(seq=1, motor_command=value, session=S))
    expected = RejectReason.INVALID_FIELD if math.isfinite(value) else RejectReason.NON_FINITE
    assert info.value.reason is expected


@pytest.mark.parametrize("value", [-32768, 32768, 10**9])
def test_out_of_range_command_cannot_be_encoded(value):
    with pytest.raises(ProtocolError) as info:
        encode_frame(ForceCommand(seq=1, motor_command=value, session=S))
    assert info.value.reason is RejectReason.OUT_OF_RANGE
    assert "-32767 <= ForceCommand.motor_command <= 32767" in str(info.value)


def test_numpy_integer_command_is_accepted():
    frame = encode_frame(ForceCommand(seq=1, motor_command=np.int64(-123), session=S))
    assert decode_frame(frame) == ForceCommand(seq=1, motor_command=-123, session=S)


@FUZZ
@given(st.floats(-1.0, 1.0))
def test_motor_command_from_fraction_rounds_to_nearest(fraction):
    cmd = p.motor_command_from_fraction(fraction)
    assert -32767 <= cmd <= 32767
    assert abs(p.fraction_from_motor_command(cmd) - fraction) <= 0.5 / 32767 + 1e-15


def test_motor_command_fraction_limits():
    assert p.motor_command_from_fraction(1.0) == 32767
    assert p.motor_command_from_fraction(-1.0) == -32767
    with pytest.raises(ProtocolError) as info:
        p.motor_command_from_fraction(1.0001)
    assert info.value.reason is RejectReason.OUT_OF_RANGE


@pytest.mark.parametrize(
    ("field", "value", "reason"),
    [
        ("control_period_us", 499, RejectReason.OUT_OF_RANGE),
        ("control_period_us", 10_001, RejectReason.OUT_OF_RANGE),
        ("control_period_us", 1000.0, RejectReason.INVALID_FIELD),
        ("watchdog_timeout_us", 1999, RejectReason.OUT_OF_RANGE),
        ("watchdog_timeout_us", 1_000_001, RejectReason.OUT_OF_RANGE),
        ("command_limit", 0, RejectReason.OUT_OF_RANGE),
        ("command_limit", 32768, RejectReason.OUT_OF_RANGE),
        ("pole_counts_per_rev", -1, RejectReason.OUT_OF_RANGE),
        ("cart_counts_per_rev", math.inf, RejectReason.NON_FINITE),
        ("position_min_counts", -(2**31) - 1, RejectReason.OUT_OF_RANGE),
        ("position_max_counts", -15320, RejectReason.OUT_OF_RANGE),  # not above the minimum
        ("brake_command", 0, RejectReason.OUT_OF_RANGE),
        ("brake_command", 1001, RejectReason.OUT_OF_RANGE),  # above command_limit
        ("brake_decel_counts_s2", 0, RejectReason.OUT_OF_RANGE),
        ("stuck_window_us", 1999, RejectReason.OUT_OF_RANGE),  # below 2 periods
        ("stuck_window_us", 1_000_001, RejectReason.OUT_OF_RANGE),
        ("stuck_command", 0, RejectReason.OUT_OF_RANGE),
        ("session", 0, RejectReason.OUT_OF_RANGE),
        ("session", 2**32, RejectReason.OUT_OF_RANGE),
    ],
)
def test_configure_outside_documented_ranges_is_refused(field, value, reason):
    good = dict(
        seq=1,
        control_period_us=1000,
        watchdog_timeout_us=10_000,
        command_limit=1000,
        pole_counts_per_rev=4096,
        cart_counts_per_rev=0,
        position_min_counts=-15320,
        position_max_counts=15320,
        brake_command=1000,
        brake_decel_counts_s2=217_300,
        stuck_window_us=250_000,
        stuck_command=200,
        session=S,
    )
    with pytest.raises(ProtocolError) as info:
        encode_frame(Configure(**{**good, field: value}))
    assert info.value.reason is reason
    assert f"Configure.{field}" in str(info.value)


@pytest.mark.parametrize(
    "message",
    [
        StateReport(1, 0, 0, 0, 0, 0, 0x1000, 0, 1, 0, 0),  # reserved fault bit
        StateReport(1, 0, 0, 0, 0, 0, 0, 0x08, 1, 0, 0),  # reserved switch bit
        StateReport(1, 0, 0, 0, 0, 0, 0, 0, 4, 0, 0),  # unknown device state
        StateReport(1, 0, 0, 0, -32768, 0, 0, 0, 1, 0, 0),  # asymmetric command
        StateReport(1, 0, 0, 0, 0, 0, 0, 0, 1, 0, 65536),  # foreign_frames beyond u16
        DeviceHeartbeat(1, 0, 0, 7, 0, 0),  # unknown device state
        DeviceHeartbeat(1, 0, 0, 1, 0, 0x10),  # reserved switch bit
        Hello(seq=1, protocol_major=256, session=S),
        Hello(seq=1, session=0),  # 0 is never a session
        ForceCommand(seq=1, motor_command=0, session=0),
        Arm(seq=1, session=-1),
        Ack(seq=-1, acked_type=0, acked_seq=0),
    ],
)
def test_fields_a_sender_must_not_send_are_refused(message):
    with pytest.raises(ProtocolError) as info:
        encode_frame(message)
    assert info.value.reason in {RejectReason.INVALID_FIELD, RejectReason.OUT_OF_RANGE}


def test_protocol_error_is_a_value_error_with_reason():
    with pytest.raises(ValueError, match="^crc: "):
        decode_unstuffed(bytes(12))


# --------------------------------------------------------------------------------------------
# Sequence numbers
# --------------------------------------------------------------------------------------------


def test_sequence_counter_wraps():
    counter = SequenceCounter(start=65534)
    assert [counter.next() for _ in range(4)] == [65534, 65535, 0, 1]
    frames = [encode_frame(Heartbeat(seq=s, session=S)) for s in (65535, 0)]
    assert [decode_frame(f).seq for f in frames] == [65535, 0]
    with pytest.raises(ProtocolError) as info:
        encode_frame(Heartbeat(seq=65536, session=S))
    assert info.value.reason is RejectReason.OUT_OF_RANGE


def test_seq_delta_is_modular():
    assert p.seq_delta(0, 65535) == 1
    assert p.seq_delta(5, 65530) == 11
    assert p.seq_delta(65535, 0) == -1
    assert p.seq_delta(100, 100) == 0
    assert p.seq_delta(32767, 0) == 32767 and p.seq_delta(32768, 0) == -32768


def test_sequence_tracker_counts_losses_across_wraparound():
    tracker = SequenceTracker()
    # 65530 ... 65535, 0, 1, then 2 and 3 lost, 5 duplicated, then a step back to 3: taken as a
    # restarted sender, so counting resumes from 3 (4 and 5 "lost" before 6).
    seqs = [65530 + i for i in range(6)] + [0, 1, 4, 5, 5, 3, 6]
    gaps = [tracker.observe(s % 65536) for s in seqs]
    assert gaps == [0] * 8 + [2, 0, 0, 0, 2]
    assert tracker.lost == 4 and tracker.out_of_order == 2 and tracker.received == len(seqs)


# --------------------------------------------------------------------------------------------
# Benchmark (speed is printed, never asserted)
# --------------------------------------------------------------------------------------------


def test_benchmark_runs_and_reports_per_message_times(capsys):
    from ftsmc.bench.hardware import benchmark_codec

    result = benchmark_codec(n_pairs=300)
    with capsys.disabled():
        print(
            f"\nprotocol codec: encode ForceCommand {result['encode_command_us']:.2f} us, "
            f"decode StateReport {result['decode_state_us']:.2f} us, pair {result['pair_us']:.2f}"
            f" us = {100 * result['pair_fraction_of_period']:.2f} % of a 1 ms period"
        )
    assert set(result) == {
        "encode_command_us",
        "decode_state_us",
        "pair_us",
        "pair_fraction_of_period",
        "n_pairs",
    }
    assert all(math.isfinite(v) and v > 0 for v in result.values())


# --------------------------------------------------------------------------------------------
# Sessions (protocol 2.0)
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("message", [m for m in EXAMPLES if not m.TYPE & 0x80],
                         ids=lambda m: type(m).__name__)
def test_every_host_frame_ends_with_its_session(message):
    """docs/protocol.md section 6: ``session`` is the last body field of every host type, 8
    bytes before the end of the un-stuffed frame, so a device finds it at one place."""
    raw = raw_frame(encode_payload(message))
    assert p.layout(type(message))[-1].name == "session"
    assert struct.unpack_from("<I", raw, len(raw) - 8)[0] == message.session
    others = {f.name: getattr(message, f.name) for f in dataclasses.fields(message)
              if f.name != "session"}
    with pytest.raises(TypeError, match="session"):
        type(message)(**others)  # a required keyword: no client can forget it
