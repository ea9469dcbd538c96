"""Serial transport (envs/hardware/transport.py): real pyserial on a real pseudo-terminal pair."""

from __future__ import annotations

import math
import os
import random
import threading
import time

import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ftsmc.envs.hardware.protocol import (
    HOST_TO_DEVICE,
    Ack,
    DeviceState,
    ForceCommand,
    FrameDecoder,
    Heartbeat,
    Nack,
    ProtocolError,
    RejectReason,
    StateReport,
    crc32c,
    encode_frame,
    encode_payload,
)
from ftsmc.envs.hardware.transport import (
    SerialTransport,
    TransportError,
    link_pty,
    open_pty_pair,
)

PTY = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def report(seq: int, last_command_seq: int = 0, applied: int = 0) -> StateReport:
    return StateReport(
        seq=seq,
        device_time_us=1000 * seq,
        pole_counts=-seq,
        cart_counts=3 * seq,
        applied_command=applied,
        last_command_seq=last_command_seq,
        fault_flags=0,
        switches=0,
        device_state=DeviceState.ARMED,
        rx_errors=0,
        foreign_frames=0,
    )


def drain_device(pty, decoder: FrameDecoder, want: int, timeout_s: float = 5.0) -> list:
    """Read the device end until ``want`` messages are decoded (or the timeout passes)."""
    out: list = []
    deadline = time.monotonic() + timeout_s
    while len(out) < want and time.monotonic() < deadline:
        out += decoder.feed(pty.read_device(0.05))
    return out


def receive_all(transport: SerialTransport, want: int, timeout_s: float = 5.0) -> list:
    out: list = []
    deadline = time.monotonic() + timeout_s
    while len(out) < want and time.monotonic() < deadline:
        out += transport.receive(timeout_s=0.05)
    return out


def read_everything(pty, quiet_s: float = 0.05) -> bytes:
    data = b""
    while chunk := pty.read_device(quiet_s):
        data += chunk
    return data


# Protocol 2.0: every host frame carries its session's nonce (a u32, never 0).
sessions = st.integers(1, 0xFFFFFFFF)
commands = st.builds(ForceCommand, st.integers(0, 0xFFFF), st.integers(-32767, 32767),
                     session=sessions)
heartbeats = st.builds(Heartbeat, st.integers(0, 0xFFFF), session=sessions)
host_messages = st.one_of(commands, heartbeats)
reports = st.builds(
    StateReport,
    st.integers(0, 0xFFFF),
    st.integers(0, 2**64 - 1),
    st.integers(-(2**31), 2**31 - 1),
    st.integers(-(2**31), 2**31 - 1),
    st.integers(-32767, 32767),
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFF),
    st.integers(0, 7),
    st.sampled_from(list(DeviceState)),
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFFFF),  # foreign_frames (protocol 2.0)
)
device_messages = st.one_of(
    reports, st.builds(Ack, st.integers(0, 0xFFFF), st.just(3), st.integers(0, 0xFFFF))
)


# --------------------------------------------------------------------------------------------
# Frames cross the line intact and in order
# --------------------------------------------------------------------------------------------


@PTY
@given(st.lists(host_messages, min_size=1, max_size=60))
def test_host_frames_reach_the_device_intact_in_order(messages):
    with open_pty_pair() as pty, SerialTransport(pty.host_port) as transport:
        sent = sum(transport.send(m) for m in messages)  # the first one after the resync 0x00
        frames = [encode_frame(m) for m in messages]
        decoder = FrameDecoder(expect=HOST_TO_DEVICE)
        assert drain_device(pty, decoder, len(messages)) == messages
        counters = transport.counters()
        assert counters.frames_out == len(messages)
        assert counters.bytes_out == sent == decoder.bytes_in == sum(map(len, frames)) + 1
        assert decoder.rejected_total == 0 and decoder.empty_frames == 1


@PTY
@given(
    st.lists(device_messages, min_size=1, max_size=40),
    st.lists(st.tuples(st.integers(1, 50), st.booleans()), min_size=1, max_size=30),
)
def test_device_frames_reach_the_host_intact_in_order_under_chunked_writes(messages, chunking):
    stream = b"".join(encode_frame(m) for m in messages)
    with open_pty_pair() as pty, SerialTransport(pty.host_port) as transport:

        def device() -> None:  # chunks of the drawn sizes (cycled), with a pause after some
            i, k = 0, 0
            while i < len(stream):
                size, pause = chunking[k % len(chunking)]
                pty.write_device(stream[i : i + size])
                i, k = i + size, k + 1
                if pause:
                    time.sleep(0.0002)

        writer = threading.Thread(target=device)
        writer.start()
        received = receive_all(transport, len(messages))
        writer.join()
        assert received == messages
        counters = transport.counters()
        assert counters.frames_in == len(messages)
        assert counters.bytes_in == len(stream)
        assert counters.rejected_total == 0


def test_command_report_cycle_echoes_every_command():
    """A device thread answers each FORCE_COMMAND with a STATE_REPORT echoing it."""
    cycles = 300
    with open_pty_pair() as pty, SerialTransport(pty.host_port) as transport:
        stop = threading.Event()

        def device() -> None:
            decoder = FrameDecoder(expect=HOST_TO_DEVICE)
            seq = 0
            while not stop.is_set():
                for m in decoder.feed(pty.read_device(0.01)):
                    pty.write_device(encode_frame(report(seq, m.seq, m.motor_command)))
                    seq = (seq + 1) & 0xFFFF

        thread = threading.Thread(target=device)
        thread.start()
        echoes, latencies = [], []
        try:
            for k in range(cycles):
                command = ForceCommand(seq=(65500 + k) & 0xFFFF, motor_command=k - 150, session=1)
                t0 = time.perf_counter()
                transport.send(command)
                answer = transport.receive(timeout_s=1.0)
                latencies.append(time.perf_counter() - t0)
                echoes.append((answer[0].last_command_seq, answer[0].applied_command))
                assert len(answer) == 1
        finally:
            stop.set()
            thread.join()
        assert echoes == [((65500 + k) & 0xFFFF, k - 150) for k in range(cycles)]
        latencies.sort()
        print(f"\npty round trip: median {1e6 * latencies[cycles // 2]:.0f} us")


# --------------------------------------------------------------------------------------------
# Bad input from the device is counted by reason and never returned
# --------------------------------------------------------------------------------------------


def test_corrupted_frames_are_counted_by_reason_and_good_frames_survive():
    good1, good2 = report(1), report(2)
    raw = bytearray(encode_payload(report(3)))
    flipped = bytearray(raw + crc32c(bytes(raw)).to_bytes(4, "little"))
    flipped[12] ^= 0x10
    frame3 = encode_frame(report(3))[:-1]
    from cobs import cobs  # the same library the protocol uses, to build malformed frames

    stream = b"".join(
        [
            encode_frame(good1),
            cobs.encode(bytes(flipped)) + b"\x00",  # CRC
            frame3[:20] + b"\x00",  # truncated (bytes lost at the end)
            cobs.encode(bytes(raw) + b"\x07" + crc32c(bytes(raw) + b"\x07").to_bytes(4, "little"))
            + b"\x00",  # extended
            bytes(range(1, 200)) + b"\x00",  # oversize
            # our own frame echoed back:
            encode_frame(ForceCommand(seq=9, motor_command=1, session=1)),
            encode_frame(good2),
        ]
    )
    with open_pty_pair() as pty, SerialTransport(pty.host_port) as transport:
        pty.write_device(stream)
        assert receive_all(transport, 2) == [good1, good2]
        rejected = transport.counters().rejected
    assert rejected[RejectReason.CRC] == 1
    assert rejected[RejectReason.TRUNCATED] + rejected[RejectReason.COBS] == 1
    assert rejected[RejectReason.EXTENDED] == 1
    assert rejected[RejectReason.OVERSIZE] == 1
    assert rejected[RejectReason.WRONG_DIRECTION] == 1
    assert sum(rejected.values()) == 5


def test_partial_frame_waits_for_its_rest():
    frame = encode_frame(report(7))
    with open_pty_pair() as pty, SerialTransport(pty.host_port) as transport:
        pty.write_device(frame[:15])
        assert transport.receive(timeout_s=0.02) == []
        assert transport.decoder.buffered == 15
        pty.write_device(frame[15:])
        assert transport.receive(timeout_s=1.0) == [report(7)]


def test_receive_waits_for_a_frame_written_during_the_wait():
    with open_pty_pair() as pty, SerialTransport(pty.host_port) as transport:
        assert transport.receive(timeout_s=0.01) == []
        timer = threading.Timer(0.02, pty.write_device, args=(encode_frame(report(4)),))
        timer.start()
        assert transport.receive(timeout_s=2.0) == [report(4)]
        timer.join()


def test_reset_input_discards_stale_bytes():
    with open_pty_pair() as pty, SerialTransport(pty.host_port) as transport:
        pty.write_device(encode_frame(report(1)) + encode_frame(report(2))[:10])
        time.sleep(0.02)
        transport.reset_input()
        pty.write_device(b"\x00" + encode_frame(report(3)))
        assert receive_all(transport, 1, timeout_s=1.0) == [report(3)]


# --------------------------------------------------------------------------------------------
# Non-finite forces never reach the wire
# --------------------------------------------------------------------------------------------


def test_non_finite_commands_write_nothing():
    with open_pty_pair() as pty, SerialTransport(pty.host_port) as transport:
        for value in (math.nan, math.inf, -math.inf, 1.5, 40_000):
            with pytest.raises(ProtocolError):
                transport.send(ForceCommand(seq=1, motor_command=value, session=1))
        good = ForceCommand(seq=2, motor_command=-5, session=1)
        transport.send(good)
        wire = read_everything(pty)
        decoder = FrameDecoder()
        assert decoder.feed(wire) == [good]
        assert wire == b"\x00" + encode_frame(good)  # nothing else was ever written
        assert transport.counters().frames_out == 1


# --------------------------------------------------------------------------------------------
# Failures: closed port, unplugged device, missing port, second user, blocked line
# --------------------------------------------------------------------------------------------


def test_closed_transport_raises_transport_error_naming_port():
    with open_pty_pair() as pty:
        transport = SerialTransport(pty.host_port)
        transport.close()
        transport.close()  # idempotent
        assert transport.closed
        for call in (lambda: transport.send(Heartbeat(seq=1, session=1)),
                     lambda: transport.receive(0.01)):
            with pytest.raises(TransportError, match="closed") as info:
                call()
            assert info.value.port == pty.host_port
            assert pty.host_port in str(info.value)
        assert info.value.operation == "read"
        assert read_everything(pty) == b""  # nothing was written


def test_unplugged_device_gives_read_and_write_errors():
    pty = open_pty_pair()
    transport = SerialTransport(pty.host_port)
    try:
        pty.close()  # the device end goes away
        with pytest.raises(TransportError) as info:
            transport.receive(timeout_s=0.5)
        assert info.value.operation == "read"
        assert "disconnected" in str(info.value)
        with pytest.raises(TransportError) as info:
            transport.send(Heartbeat(seq=1, session=1))
        assert info.value.operation == "write"
        counters = transport.counters()
        assert counters.read_failures == 1 and counters.write_failures == 1
    finally:
        transport.close()


def test_missing_port_fails_to_open_with_its_name(tmp_path):
    missing = str(tmp_path / "ttyACM9")
    with pytest.raises(TransportError) as info:
        SerialTransport(missing)
    assert info.value.operation == "open"
    assert missing in str(info.value)


def test_port_is_exclusive():
    with open_pty_pair() as pty, SerialTransport(pty.host_port):
        with pytest.raises(TransportError) as info:
            SerialTransport(pty.host_port)
        assert info.value.operation == "open"


def test_a_frame_the_kernel_took_whole_is_never_reported_as_timed_out():
    # pyserial judged its write time-out after os.write had sent the frame: with a 1 us limit
    # every write "timed out" although the device received every byte.
    messages = [report(i) for i in range(200)]
    with open_pty_pair() as pty, SerialTransport(pty.host_port, write_timeout_s=1e-6) as t:
        for m in messages:
            t.send(m)
        received = drain_device(pty, FrameDecoder(), len(messages))
        assert t.counters().write_failures == 0 and t.counters().frames_out == len(messages)
    assert received == messages


def test_write_timeout_is_a_transport_error_and_the_next_frame_resynchronises():
    frame_message = report(1)
    with open_pty_pair() as pty, SerialTransport(pty.host_port, write_timeout_s=0.02) as t:
        sent = 0
        with pytest.raises(TransportError, match="timed out") as info:
            for _ in range(100_000):  # the device never reads: the pty buffer fills up
                t.send(frame_message)
                sent += 1
        assert info.value.operation == "write"
        assert t.counters().write_failures == 1 and t.counters().frames_out == sent
        stale = read_everything(pty)  # the device catches up
        t.send(Heartbeat(seq=77, session=1))
        fresh = read_everything(pty)
    # led by a resync delimiter:
    assert fresh == b"\x00" + encode_frame(Heartbeat(seq=77, session=1))
    decoded = FrameDecoder().feed(stale + fresh)
    assert decoded[-1] == Heartbeat(seq=77, session=1)
    assert sent <= len(decoded) - 1 <= sent + 1  # the timed-out frame went out whole or not


# --------------------------------------------------------------------------------------------
# Pty helpers and other pyserial ports
# --------------------------------------------------------------------------------------------


def test_pty_link_works_like_socat_link(tmp_path):
    link = tmp_path / "cartpole"
    with open_pty_pair(link=link) as pty:
        assert os.path.realpath(link) == os.path.realpath(pty.host_port)
        with SerialTransport(str(link)) as transport:
            pty.write_device(encode_frame(Nack(1, 5, 2, 5, 1)))
            assert transport.receive(timeout_s=1.0) == [Nack(1, 5, 2, 5, 1)]
    assert not os.path.lexists(link)


def test_link_pty_replaces_symlinks_only(tmp_path):
    regular = tmp_path / "ttyACM0"
    regular.write_text("keep me")
    with pytest.raises(FileExistsError):
        link_pty("/dev/null", regular)
    assert regular.read_text() == "keep me"
    link = tmp_path / "dev"
    link_pty("/dev/null", link)
    link_pty("/dev/zero", link)
    assert os.readlink(link) == "/dev/zero"


def test_pty_is_raw_binary_clean():
    data = bytes(range(256)) * 4  # CR, LF, ^C, ^D, ^S, XON/XOFF, DEL ... untouched
    with open_pty_pair() as pty, SerialTransport(pty.host_port, resync_on_open=False) as t:
        pty.write_device(data)
        deadline = time.monotonic() + 2.0
        while t.decoder.bytes_in < len(data) and time.monotonic() < deadline:
            t.receive(timeout_s=0.02)
        assert t.decoder.bytes_in == len(data)  # no byte added (CR -> CR LF) or eaten (^C)
        t.send_frame(data)
        assert read_everything(pty) == data


def test_loopback_url_without_file_descriptor():
    messages = [report(k) for k in range(5)]
    with SerialTransport("loop://", expect=None, exclusive=False) as transport:
        assert transport.receive(timeout_s=0.01) == []  # waits inside pyserial, then resets
        for m in messages:
            transport.send(m)
        received = receive_all(transport, len(messages), timeout_s=2.0)
    assert received == messages


def test_an_open_pyserial_port_can_be_handed_over():
    port = serial.serial_for_url("loop://", baudrate=921_600, timeout=1.0)
    transport = SerialTransport(port, expect=None)
    assert port.timeout == 0  # reads no longer block
    transport.send(Heartbeat(seq=3, session=1))
    assert receive_all(transport, 1, timeout_s=1.0) == [Heartbeat(seq=3, session=1)]
    transport.close()
    assert not port.is_open
    closed = serial.serial_for_url("loop://", do_not_open=True)
    with pytest.raises(TransportError, match="not open") as info:
        SerialTransport(closed)
    assert info.value.operation == "open"


def test_random_garbage_is_survived():
    rng = random.Random(1)
    garbage = bytes(rng.randrange(256) for _ in range(20_000))
    with open_pty_pair() as pty, SerialTransport(pty.host_port) as transport:
        stream = garbage + b"\x00" + encode_frame(report(5))
        writer = threading.Thread(target=pty.write_device, args=(stream,))  # > the pty buffer
        writer.start()
        received = receive_all(transport, 1)
        writer.join()
        assert received == [report(5)]
        assert transport.counters().bytes_in == len(garbage) + 1 + len(encode_frame(report(5)))
