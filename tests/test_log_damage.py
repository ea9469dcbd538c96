"""Damaged, cut and foreign logs: nothing lost that was intact, nothing altered, no traceback.

Every check reads the files back with the ``mcap`` package's own reader (CRCs validated), and
compares with the intact log message by message.
"""

from __future__ import annotations

import collections
import hashlib
import io
import os
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Attachment, Chunk, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_mcap_log import synthetic_rows, write_run  # noqa: E402

from ftsmc.errors import ConfigError  # noqa: E402
from ftsmc.io.mcap_info import info  # noqa: E402
from ftsmc.io.mcap_recover import recover  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _content(data: bytes) -> dict:
    """Messages (as a multiset of topic, times, sequence, bytes), metadata, attachments, read
    by the mcap package's stream reader with CRC validation."""
    topics, msgs, meta, att = {}, collections.Counter(), {}, {}
    for rec in StreamReader(io.BytesIO(data), validate_crcs=True).records:
        if hasattr(rec, "topic"):
            topics[rec.id] = rec.topic
        elif isinstance(rec, Message):
            msgs[(topics[rec.channel_id], rec.log_time, rec.publish_time, rec.sequence,
                  rec.data)] += 1
        elif isinstance(rec, Metadata):
            meta[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Attachment):
            att[rec.name] = rec.data
    return {"messages": msgs, "metadata": meta, "attachments": att}


def _chunks(path: Path) -> list[tuple[int, int, collections.Counter]]:
    """``(start, end, messages)`` of every chunk of an intact log; ``end`` includes the
    chunk's message indexes."""
    data = path.read_bytes()
    with open(path, "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    out = []
    for ci in indexes:
        start = ci.chunk_start_offset
        end = start + ci.chunk_length + ci.message_index_length
        chunk = Chunk.read(ReadDataStream(io.BytesIO(data[start + 9 : start + ci.chunk_length])))
        msgs = collections.Counter(
            (rec.channel_id, rec.log_time, rec.sequence)
            for rec in breakup_chunk(chunk, validate_crc=True) if isinstance(rec, Message))
        out.append((ci.chunk_start_offset, end, msgs))
    return out


@pytest.fixture(scope="module")
def intact(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("intact") / "run.mcap"
    # Uncompacted: the 0.1 s chunks of a killed run, so that damage hits one of many.
    write_run(path, synthetic_rows(2.0), [(0.5, "mode", "swing_up -> balance")], compact=False)
    return path


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# --------------------------------------------------------------------------- no data loss
def test_recover_refuses_in_equal_out_and_leaves_it_untouched(intact, tmp_path, monkeypatch):
    same = tmp_path / "same.mcap"
    same.write_bytes(intact.read_bytes())
    before = _digest(same)
    monkeypatch.chdir(tmp_path)
    link = tmp_path / "link.mcap"
    os.link(same, link)
    for a, b in ((same, same), ("same.mcap", "./same.mcap"), (same, link)):
        with pytest.raises(ConfigError, match=r"OUT must satisfy a different file than IN"):
            recover(a, b)
    assert _digest(same) == before


def test_a_failed_recover_leaves_an_existing_out_untouched(tmp_path):
    keep = tmp_path / "keep.mcap"
    keep.write_bytes(b"precious")
    (tmp_path / "random.mcap").write_bytes(os.urandom(5000))
    for src, match in ((tmp_path / "nosuch.mcap", "IN must satisfy an existing file"),
                       (tmp_path / "random.mcap", "IN must satisfy an MCAP file")):
        with pytest.raises(ConfigError, match=match):
            recover(src, keep)
        assert keep.read_bytes() == b"precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.mcap", "random.mcap"]


def _damage(intact: Path, tmp_path: Path, offset: int, n: int = 64) -> Path:
    data = bytearray(intact.read_bytes())
    data[offset : offset + n] = bytes((b ^ 0x5A) for b in data[offset : offset + n])
    out = tmp_path / "damaged.mcap"
    out.write_bytes(bytes(data))
    return out


@pytest.mark.parametrize("where", ["inside_chunk", "chunk_header"])
def test_recover_keeps_every_intact_chunk_after_damage(intact, tmp_path, where):
    chunks = _chunks(intact)
    k = len(chunks) // 2
    start, end, lost = chunks[k]
    offset = (start + end) // 2 if where == "inside_chunk" else start
    damaged = _damage(intact, tmp_path, offset)
    d = info(damaged)
    assert d["status"] == "damaged" and not d["complete"], d["stopped_at"]
    assert len(d["damage"]) == 1 and d["damage"][0]["offset"] <= offset
    fixed = tmp_path / "fixed.mcap"
    r = recover(damaged, fixed)
    original = _content(intact.read_bytes())["messages"]
    got = _content(fixed.read_bytes())["messages"]
    assert not got - original  # nothing altered or invented
    # Exactly the damaged chunk's messages are gone, every other chunk's are kept.
    assert sum(original.values()) - sum(got.values()) == sum(lost.values())
    assert r.kept == sum(got.values()) and r.dropped_messages == sum(lost.values())
    g = d["damage"][0]
    assert g["start_s"] == pytest.approx(min(t for _, t, _ in lost) * 1e-9)
    assert g["end_s"] == pytest.approx(max(t for _, t, _ in lost) * 1e-9)
    # The stretch dropped covers the damage (and, for a damaged chunk header, the message
    # indexes before it, which no CRC vouches for and no record boundary now confirms).
    assert r.dropped_bytes == g["bytes"]
    assert g["offset"] <= offset < g["offset"] + g["bytes"] <= end
    assert info(fixed)["complete"]


def test_info_reports_a_damaged_summary(intact, tmp_path):
    data = intact.read_bytes()
    # Footer: opcode, length, summary_start, summary_offset_start, crc; then the magic.
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    damaged = _damage(intact, tmp_path, summary_start + 40, 8)
    d = info(damaged)
    assert d["status"] == "damaged"
    assert "summary" in d["stopped_at"], d["stopped_at"]
    r = recover(damaged, tmp_path / "fixed.mcap")
    assert r.kept == sum(_content(intact.read_bytes())["messages"].values())


def test_a_metadata_record_with_a_damaged_name_is_dropped_not_kept_altered(intact, tmp_path):
    """Metadata has no CRC in MCAP; the CRC-checked summary's metadata index names every
    record at its offset. The fuzzer zeroed the first letter of ``dependencies``: recover kept
    a record named ``\\x00ependencies``. Now it is dropped and reported as damage."""
    data = intact.read_bytes()
    ranges = _metadata_ranges(data)
    start, _end = ranges["dependencies"]
    name_at = start + 9 + 4  # opcode, length, then the name's u32 length
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(data[:name_at] + b"\x00" + data[name_at + 1 :])
    d = info(damaged)
    assert not d["complete"]
    fixed = tmp_path / "fixed.mcap"
    r = recover(damaged, fixed)
    got = _content(fixed.read_bytes())
    original = _content(data)
    assert set(got["metadata"]) == set(original["metadata"]) - {"dependencies"} | {"recovery"}
    assert got["messages"] == original["messages"]
    (lost,) = [g for g in r.damage if g.offset == start]
    assert "'\\x00ependencies'" in lost.reason and "metadata index" in lost.reason
    assert lost.length == _end - start


def test_every_chunk_carries_a_crc_that_info_checks(intact):
    d = info(intact)
    assert d["complete"] and d["chunks_verified"] == d["chunk_count"] > 10


# --------------------------------------------------------------------------- command line
def _cli(*args: str, stdin_pipe: str | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ftsmc.cli.main", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=120)


def _bad_logs(intact: Path, folder: Path) -> dict[str, Path]:
    data = intact.read_bytes()
    header_len = 9 + struct.unpack_from("<Q", data, 9)[0]
    files = {
        "empty": b"",
        "random": os.urandom(4000),
        "magic_garbage": data[:8] + os.urandom(4000),
        "magic_only": data[:8],
    }
    out = {}
    for name, content in files.items():
        out[name] = folder / f"{name}.mcap"
        out[name].write_bytes(content)
    huge = folder / "huge_length.mcap"
    huge.write_bytes(data[: 8 + header_len] + b"\x06" + struct.pack("<Q", 2**63) + b"x" * 64)
    out["huge_length"] = huge
    return out


def test_bad_logs_give_one_line_and_exit_2(intact, tmp_path):
    for name, path in _bad_logs(intact, tmp_path).items():
        for args in (("log", "info", str(path)), ("log", "recover", str(path),
                                                 str(tmp_path / "out.mcap")),
                     ("view", str(path), "--save", str(tmp_path / "v.rrd"))):
            p = _cli(*args)
            assert p.returncode == 2, (name, args, p.stderr)
            lines = p.stderr.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("ftsmc: error: "), (name, p.stderr)
            assert "must satisfy an MCAP" in lines[0] and str(path) in lines[0]
    assert not (tmp_path / "out.mcap").exists() and not (tmp_path / "v.rrd").exists()


def test_a_torn_chunk_after_the_header_is_reported_not_allocated(intact, tmp_path):
    """A believable length that runs past the end: a run killed in its first chunk."""
    data = intact.read_bytes()
    header_len = 9 + struct.unpack_from("<Q", data, 9)[0]
    path = tmp_path / "torn_first.mcap"
    path.write_bytes(data[: 8 + header_len] + b"\x06" + struct.pack("<Q", 10**9) + b"x" * 64)
    p = _cli("log", "info", str(path))
    assert p.returncode == 1 and "INCOMPLETE (torn record (opcode 0x06" in p.stdout, p.stderr
    p = _cli("log", "recover", str(path), str(tmp_path / "out.mcap"))
    assert p.returncode == 0 and "recovered 0 messages" in p.stdout, p.stderr
    assert info(tmp_path / "out.mcap")["complete"]


def test_log_info_exits_0_complete_1_incomplete_or_damaged_2_unreadable(intact, tmp_path):
    """A script can tell: 0 for a complete log, 1 for a cut or damaged one (the lost: line and
    one damage: line per stretch say what is lost), 2 for a file that is not MCAP."""
    p = _cli("log", "info", str(intact))
    assert (p.returncode, p.stderr) == (0, "") and "status:    complete\n" in p.stdout
    assert "lost:" not in p.stdout and "damage:" not in p.stdout
    chunks = _chunks(intact)
    start, end, in_chunk = chunks[len(chunks) // 2]
    damaged = _damage(intact, tmp_path, (start + end) // 2)
    p = _cli("log", "info", str(damaged))
    assert p.returncode == 1 and "status:    DAMAGED (" in p.stdout, p.stderr
    n = sum(in_chunk.values())
    assert f"lost:      {n} messages in 1 damaged stretch of " in p.stdout
    assert len(re.findall(rf"^damage: .* {n} messages lost: ", p.stdout, re.M)) == 1
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(intact.read_bytes()[:end - 10])  # inside the chunk's message indexes
    p = _cli("log", "info", str(cut))
    assert p.returncode == 1 and "status:    INCOMPLETE (" in p.stdout, p.stderr
    assert "\nlost:      " in p.stdout
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(os.urandom(1000))
    p = _cli("log", "info", str(garbage))
    assert p.returncode == 2 and p.stdout == "" and p.stderr.startswith("ftsmc: error: ")


def test_one_flipped_bit_in_a_finished_log_costs_at_most_its_chunk(tmp_path):
    """A finished, compacted log (as ``ftsmc run`` leaves it) is chunks of at most CHUNK_BYTES
    behind a first chunk of their own: a bit flipped in any chunk loses exactly that chunk's
    messages, and a 20 s log keeps at least 95 % of them (``scripts/log_bitflip_study.py``
    measures it over random bits of real runs)."""
    from ftsmc.io.mcap_log import CHUNK_BYTES

    log = tmp_path / "run.mcap"
    write_run(log, synthetic_rows(20.0), [(0.5, "mode", "swing_up -> balance")], compact=True)
    chunks = _chunks(log)
    with open(log, "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) > 20 and max(c.uncompressed_size for c in indexes) <= CHUNK_BYTES
    record_end = {c.chunk_start_offset: c.chunk_start_offset + c.chunk_length for c in indexes}
    data = log.read_bytes()
    original = _content(data)["messages"]
    total = sum(original.values())
    rng = np.random.default_rng(7)
    for k in rng.choice(len(chunks), 6, replace=False):
        start, end, lost = chunks[k]
        offset = int(rng.integers(start + 9 + 40, end))  # past the chunk's lengths
        damaged = tmp_path / "flipped.mcap"
        damaged.write_bytes(data[:offset] + bytes([data[offset] ^ 0x10]) + data[offset + 1:])
        fixed = tmp_path / "fixed.mcap"
        recover(damaged, fixed)
        got = _content(fixed.read_bytes())["messages"]
        assert not got - original
        in_chunk = offset < record_end[start]  # else in its message indexes: nothing lost
        assert total - sum(got.values()) == (sum(lost.values()) if in_chunk else 0), k
        assert sum(got.values()) >= 0.95 * total


def test_view_refuses_a_cut_log_in_one_line(intact, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(intact.read_bytes()[: intact.stat().st_size // 2])
    p = _cli("view", str(cut), "--save", str(tmp_path / "v.rrd"))
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "ftsmc log recover" in p.stderr, p.stderr


def test_log_info_into_a_closed_pipe_is_not_an_error(intact):
    for _ in range(5):
        p = subprocess.run(f"{sys.executable} -m ftsmc.cli.main log info {intact} | head -1",
                           shell=True, capture_output=True, text=True, cwd=ROOT, timeout=60)
        assert p.stdout.startswith("file:") and p.stdout.count("\n") == 1
        assert p.stderr == "", p.stderr


def test_a_ros2_log_from_another_writer_opens(tmp_path):
    """A rosbag2-style log written by rosbags: no project metadata, its own /controller."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    JointState = store.types["sensor_msgs/msg/JointState"]
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    String = store.types["std_msgs/msg/String"]
    bag = tmp_path / "bag"
    with Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        js = w.add_connection("/controller", JointState.__msgtype__, typestore=store)
        text = w.add_connection("/chatter", String.__msgtype__, typestore=store)
        for k in range(50):
            msg = JointState(Header(Time(0, k * 10**7), ""), ["a", "b"],
                             np.array([k, -k], float), np.empty(0), np.empty(0))
            w.write(js, k * 10**7, store.serialize_cdr(msg, JointState.__msgtype__))
        w.write(text, 0, store.serialize_cdr(String("hello"), String.__msgtype__))
    path = next(bag.glob("*.mcap"))
    assert _cli("log", "info", str(path)).returncode == 0
    p = _cli("view", str(path), "--save", str(tmp_path / "v.rrd"))
    assert p.returncode == 0, p.stderr
    from ftsmc.io.rerun_view import read_controller

    fields, rows = read_controller(path)
    assert fields == ["t", "a", "b"] and rows.shape == (50, 3)
    assert rows[7].tolist() == [0.07, 7.0, -7.0]


# --------------------------------------------------------------------------- fuzzing
#: Examples per fuzz test and run (docs/logging.md reports the counts).
FUZZ_EXAMPLES = 150


@st.composite
def mutations(draw, size: int):
    """One mutation of a file of ``size`` bytes: (kind, offset, length, bytes)."""
    kind = draw(st.sampled_from(["truncate", "overwrite", "zero", "insert", "delete",
                                 "flip"]))
    offset = draw(st.integers(0, size - 1))
    n = draw(st.integers(1, 256))
    payload = draw(st.binary(min_size=n, max_size=n))
    return kind, offset, n, payload


def _mutate(data: bytes, m) -> tuple[bytes, tuple[int, int]]:
    """The mutated bytes, and the byte range of the original that the mutation touched
    (a zero-width range for an insertion)."""
    kind, offset, n, payload = m
    end = min(len(data), offset + n)
    if kind == "truncate":
        return data[:offset], (offset, len(data))
    if kind == "insert":
        return data[:offset] + payload + data[offset:], (offset, offset)
    if kind == "delete":
        return data[:offset] + data[end:], (offset, end)
    b = bytearray(data)
    if kind == "flip":
        b[offset] ^= 1 << (n % 8)
        end = offset + 1
    else:
        b[offset:end] = payload[: end - offset] if kind == "overwrite" else bytes(end - offset)
    return bytes(b), (offset, end)


def _hits(touched: tuple[int, int], start: int, end: int) -> bool:
    """Whether the mutation changed bytes of the record at ``[start, end)``."""
    a, b = touched
    return a < end and start < max(a + 1, b) if a == b else a < end and start < b


def _metadata_ranges(data: bytes) -> dict[str, tuple[int, int]]:
    """Byte range of every top-level Metadata record of an intact file, by name."""
    out, pos = {}, 8
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        end = pos + 9 + length
        if opcode == 0x0C:
            (n,) = struct.unpack_from("<I", data, pos + 9)
            out[data[pos + 13 : pos + 13 + n].decode()] = (pos, end)
        if opcode == 0x02:
            break
        pos = end
    return out


class _Intact(tuple):
    """The intact log and what it holds; a short repr keeps hypothesis' reports readable."""

    def __repr__(self) -> str:
        return f"<intact log of {len(self[0])} bytes>"


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    path = tmp_path_factory.mktemp("small") / "small.mcap"
    write_run(path, synthetic_rows(0.6), [(0.2, "safety_clamp", "x"), (0.4, "mode", "y")],
              chunk_period_s=0.05, compact=False)
    data = path.read_bytes()
    return _Intact((data, _content(data), _chunks(path), _metadata_ranges(data)))


@settings(max_examples=FUZZ_EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_fuzz_reader_and_recover_on_mutated_logs(small, tmp_path, data):
    """No traceback; a recovered log is valid, holds only messages of the intact log, every
    chunk the mutation did not touch, no metadata name the intact log lacks (a damaged name is
    caught by the summary's metadata index) and no metadata that differs from the intact log's
    (metadata records carry no CRC in MCAP: a value the mutation hit may be kept altered if it
    still parses, and ``info`` reports the data section's CRC mismatch)."""
    original, content, chunks, meta_ranges = small
    kind, *_ = m = data.draw(mutations(len(original)))
    mutated, touched = _mutate(original, m)
    src, out = tmp_path / "in.mcap", tmp_path / "out.mcap"
    src.write_bytes(mutated)
    out.write_bytes(b"sentinel")
    try:
        checked = info(src)
        assert checked["complete"] == (mutated == original)
    except ConfigError:
        pass  # the one error a bad file may give
    try:
        recover(src, out)
    except ConfigError:
        assert out.read_bytes() == b"sentinel"  # a failed recover leaves OUT as it was
        return
    got = _content(out.read_bytes())  # valid MCAP, CRCs validated by the mcap package
    assert not got["messages"] - content["messages"]  # never larger, never altered
    assert set(got["metadata"]) - set(content["metadata"]) <= {"recovery"}
    for name, md in got["metadata"].items():
        if name != "recovery" and not _hits(touched, *meta_ranges[name]):
            assert md == content["metadata"][name], name
    for name, blob in got["attachments"].items():
        assert content["attachments"][name] == blob
    kept = {(t, s) for (_topic, t, _p, s, _d) in got["messages"]}
    for start, end, msgs in chunks:
        if kind != "truncate" and not _hits(touched, start, end):
            assert all((t, s) in kept for (_c, t, s) in msgs), (start, end, touched)
