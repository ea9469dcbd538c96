"""The chunks of rows built in C (:mod:`ftsmc.io.chunk_builder`) and the sink's writer thread
(:mod:`ftsmc.io.chunk_writer`): the very bytes of the numpy path, read back by ``mcap``'s own
reader; errors raised where the caller sees them."""

from __future__ import annotations

import threading
import zlib

import lz4.frame
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import ChunkIndex, DataEnd, Metadata
from mcap.stream_reader import StreamReader

from ftsmc.io import RunInfo
from ftsmc.io.chunk_builder import chunk_builder
from ftsmc.io.chunk_writer import WriterThread
from ftsmc.io.mcap_log import CHUNK_BYTES, McapSink
from ftsmc.io.mcap_rows import RowEncoder
from ftsmc.io.topics import plan_topics

CART_FIELDS = ("t", "theta", "theta_dot", "x", "x_dot", "force_n", "u_raw", "ref", "ref_dot",
               "ref_ddot", "e1", "e2", "s", "mode")
PLANT_FIELDS = ("t", "x1", "x2", "u", "u_raw", "ref", "ref_dot", "ref_ddot", "s")


def _rows(fields, n: int, seed: int = 0, dt: float = 1e-3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rows = rng.normal(size=(n, len(fields)))
    rows[:, 0] = np.arange(n) * dt
    rows[n // 3, 2] = np.nan  # values go byte for byte, whatever they are
    rows[n // 2, 3] = -np.inf
    rows[n // 4, 1] = -0.0
    return rows


def _records(path) -> list:
    """Every record of the file in order (chunks as chunks), but what says when it was
    written: the run_end metadata (its wall time), the run metadata's ``created_utc`` and the
    DataEnd (its CRC covers those: see :func:`_data_crc_holds`)."""
    out = []
    with open(path, "rb") as f:
        for r in StreamReader(f, skip_magic=False, emit_chunks=True).records:
            if isinstance(r, DataEnd) or isinstance(r, Metadata) and r.name == "run_end":
                continue
            if isinstance(r, Metadata) and r.name == "run":
                r = Metadata(r.name, {k: v for k, v in r.metadata.items() if k != "created_utc"})
            out.append(r)
    return out


def _data_crc_holds(path) -> bool:
    """Whether the DataEnd's CRC-32 is that of every byte before it (the data section)."""
    data = path.read_bytes()
    with open(path, "rb") as f:
        end = next(r for r in StreamReader(f, skip_magic=False).records
                   if isinstance(r, DataEnd))
    at = data.rindex(b"\x0f" + (4).to_bytes(8, "little") + end.data_section_crc.to_bytes(
        4, "little"))
    return zlib.crc32(data[:at]) == end.data_section_crc


def _log(path, fields, rows, blocks, events=(), **options) -> McapSink:
    """A sink fed rows one by one (the first 5), then ``blocks`` (sizes) of the rest; the
    events go in after the block that holds their time."""
    sink = McapSink(path, **options)
    sink.start(fields, RunInfo("synthetic", seed=1, model_xml="<mujoco/>"))
    for row in rows[:5]:
        sink.log_row(row.tolist())
    start, pending = 5, list(events)
    for size in blocks:
        block = rows[start:start + size]
        sink.log_rows(block)
        start += size
        while pending and len(block) and pending[0][0] <= block[-1, 0]:
            sink.log_event(*pending.pop(0))
    sink.finish({"ise": 0.5})
    return sink


def _require_c(sink: McapSink) -> None:
    if sink.chunk_builder_reason is not None:
        pytest.skip(f"no C chunks here: {sink.chunk_builder_reason}")


@pytest.mark.parametrize("compression", ["lz4", "none"])
@pytest.mark.parametrize(("fields", "controller_state", "chunk_crc"), [
    (CART_FIELDS, True, True), (CART_FIELDS, False, False), (PLANT_FIELDS, True, True)])
def test_c_chunks_are_the_numpy_chunks_byte_for_byte(tmp_path, compression, fields,
                                                      controller_state, chunk_crc):
    """Rows one by one, blocks of 1 to 2,500 rows (one over CHUNK_BYTES), events inside
    blocks, the definitions repeated every tenth chunk: the file of C chunks (a block's on
    the writer thread) is the numpy path's record for record, compressed bytes included."""
    rows = _rows(fields, 6000)
    blocks = [1, 37, 1000, 2500, 457, 1000, 1000]
    events = [(0.5004, "safety", "clamp began"), (1.2, "mode", "swing_up -> balance"),
              (4.0, "stop", "end")]
    options = dict(compression=compression, controller_state=controller_state,
                   chunk_crc=chunk_crc)
    c = _log(tmp_path / "c.mcap", fields, rows, blocks, events, **options)
    _require_c(c)
    py = _log(tmp_path / "py.mcap", fields, rows, blocks, events, native_chunks=False,
              **options)
    assert py.chunk_builder_reason == "native_chunks=False"
    records = _records(tmp_path / "c.mcap")
    assert records == _records(tmp_path / "py.mcap")
    assert _data_crc_holds(tmp_path / "c.mcap") and _data_crc_holds(tmp_path / "py.mcap")
    assert c.rows_logged == py.rows_logged == len(rows)
    with open(tmp_path / "c.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        times = [m.log_time for _s, ch, m in reader.iter_messages() if ch.topic == "/controller"]
    assert times == [round(t * 1e9) for t in rows[:, 0]]  # every row, in order
    assert max(ci.uncompressed_size for ci in summary.chunk_indexes) <= CHUNK_BYTES + 4096
    # a block is cut on the chunk period's grid: no chunk of rows spans two 0.1 s cells (an
    # event logged after its block's rows goes with the next chunk, which then spans more)
    events = next(ch.id for ch in summary.channels.values() if ch.topic == "/events")
    rows_only = [ci for ci in summary.chunk_indexes[1:-1]
                 if events not in ci.message_index_offsets]
    assert len(rows_only) >= 50
    for ci in rows_only:
        assert ci.message_start_time // 10**8 == ci.message_end_time // 10**8, ci


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sizes=st.lists(st.integers(1, 700), min_size=1, max_size=6),
       seed=st.integers(0, 2**16), seq0=st.integers(0, 2**33),
       offset_ns=st.integers(0, 2**62), prefixed=st.booleans(), compress=st.booleans())
def test_the_builder_writes_the_encoders_records_and_their_indexes(sizes, seed, seq0,
                                                                   offset_ns, prefixed, compress):
    """Any cut of any rows into chunks, any first sequence number (it wraps at 2**32), any
    offset of the log times (a wall-clock time base), after a prefix of records or not: each
    chunk holds the prefix and the Python encoder's records of its rows, its CRC-32, its
    message indexes point at every message, each ChunkIndex reads back through ``mcap``, and
    the data section's CRC-32 runs on over every byte written."""
    fields = CART_FIELDS
    n = sum(sizes)
    rows = _rows(fields, n, seed=seed)
    topics = plan_topics(fields)
    channels = {t.topic: k + 1 for k, t in enumerate(topics)}
    channels.update({"/controller/state": 10, "/tf": 11})
    enc = RowEncoder(fields, topics, channels, (0.0, 0.0, 0.05), state_topic="/controller/state")
    builder = chunk_builder(enc, "lz4" if compress else "none", chunk_crc=True)
    if isinstance(builder, str):
        pytest.skip(f"no C chunks here: {builder}")
    ends = np.cumsum(sizes).tolist()
    prefix = b"\x05" + b"schema and channel records stand-in" if prefixed else b""
    flags = [prefixed and k % 2 == 0 for k in range(len(sizes))]
    out, chunk_indexes, job = builder.build(rows, ends, flags, seq0, offset_ns, prefix,
                                            1000, 77)
    out = bytes(out)
    assert job.data_crc == zlib.crc32(out, 77)
    assert len(chunk_indexes) == len(sizes)
    at, first = 0, 0
    for size, flag, record in zip(sizes, flags, chunk_indexes, strict=True):
        expected = (prefix if flag else b"") + bytes(
            enc.encode(rows[first:first + size], seq0 + first, offset_ns)[0].view(np.uint8))
        index = ChunkIndex.read(ReadDataStream(_body(record)))
        assert index.chunk_start_offset == 1000 + at
        chunk = out[at:at + index.chunk_length]
        assert chunk[0] == 0x06
        compressed = chunk[-index.compressed_size:]
        data = lz4.frame.decompress(compressed) if compress else compressed
        assert data == expected
        assert index.uncompressed_size == len(expected)
        assert int.from_bytes(chunk[33:37], "little") == zlib.crc32(expected)
        t_ns = np.rint(rows[first:first + size, 0] * 1e9).astype(np.int64) + offset_ns
        assert (index.message_start_time, index.message_end_time) == (t_ns[0], t_ns[-1])
        for channel, offset in enc.offsets.items():
            start = index.message_index_offsets[channel] - 1000
            entries = np.frombuffer(out[start + 15:start + 15 + 16 * size], "<u8").reshape(-1, 2)
            assert (entries[:, 0] == t_ns).all()
            assert (entries[:, 1] == np.arange(size) * enc.row_size + offset
                    + (len(prefix) if flag else 0)).all()
        at += index.chunk_length + index.message_index_length
        first += size
    assert at == len(out)


def _body(record: bytes):
    import io

    return io.BytesIO(record[9:])  # past the opcode and the length


def test_a_bad_row_time_is_refused_before_the_block_is_queued(tmp_path):
    """A block with a negative (or NaN) time is refused at once, naming the value, and
    nothing of it is logged; the rows before it are."""
    fields = CART_FIELDS
    rows = _rows(fields, 300)
    sink = McapSink(tmp_path / "bad.mcap")
    sink.start(fields, RunInfo("synthetic"))
    sink.log_rows(rows[:200])
    bad = rows[200:].copy()
    bad[50, 0] = -0.25
    with pytest.raises(ValueError, match=r"row time t must be >= 0 s, got -0\.25"):
        sink.log_rows(bad)
    bad[50, 0] = np.nan
    with pytest.raises(ValueError, match="row time t must be >= 0 s, got nan"):
        sink.log_rows(bad)
    sink.finish({})
    assert sink.rows_logged == 200
    with open(tmp_path / "bad.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    controller = next(ch.id for ch in summary.channels.values() if ch.topic == "/controller")
    assert summary.statistics.channel_message_counts[controller] == 200


def test_the_writer_runs_jobs_in_order_and_hands_an_error_to_the_caller():
    """Jobs run one at a time in the order given, on a thread other than the caller's; a
    job's exception comes out of the next submit (which then does not run its job), and
    close waits for the last job."""
    writer = WriterThread("test writer")
    done, threads = [], set()
    release = threading.Event()

    def job(k):
        def run():
            release.wait(5)
            threads.add(threading.get_ident())
            done.append(k)
        return run

    for k in range(3):
        writer.submit(job(k))
        release.set()
    writer.wait()
    assert done == [0, 1, 2] and threading.get_ident() not in threads

    def failing():
        raise OSError(28, "No space left on device")

    writer.submit(failing)
    with pytest.raises(OSError, match="No space left on device"):
        writer.submit(job(3))
    writer.submit(job(4))
    writer.close()
    assert done == [0, 1, 2, 4]


def test_a_block_hands_over_once_the_blocks_before_it_are_on_disk(tmp_path):
    """What a SIGKILL leaves after ``log_rows`` returns: every block before the last one
    (the writer holds one block at a time: the next waits for it), here read back from the
    unfinished file by ``info``."""
    from ftsmc.io.mcap_log import info

    fields = CART_FIELDS
    rows = _rows(fields, 3000)
    path = tmp_path / "open.mcap"
    sink = McapSink(path)
    sink.start(fields, RunInfo("synthetic"))
    _require_c(sink)
    for start in (0, 1000, 2000):
        sink.log_rows(rows[start:start + 1000])
        on_disk = info(path)
        assert not on_disk["complete"]
        if start:
            assert on_disk["end_s"] >= rows[start - 1, 0]
    sink.finish({})
    assert info(path)["complete"] and info(path)["end_s"] == rows[-1, 0]


def test_a_closed_writers_thread_serves_the_next_writer_and_a_fork_starts_its_own():
    """A writer closed parks its thread; the next writer's jobs run on it (no thread started
    per log). A forked child does not take its parent's parked threads: its writer runs."""
    import multiprocessing

    def ident_of(writer):
        seen = []
        writer.submit(lambda: seen.append(threading.get_ident()))
        writer.wait()
        return seen[0]

    first = WriterThread("first")
    a = ident_of(first)
    first.close()
    second = WriterThread("second")
    assert ident_of(second) == a and a != threading.get_ident()
    both = WriterThread("beside the second")
    assert ident_of(both) != a  # two open writers, two threads
    both.close()
    second.close()
    context = multiprocessing.get_context("fork")
    with context.Pool(1) as pool:
        result = pool.apply_async(_writer_in_child)
        assert result.get(timeout=60) == ["ran in the child"]


def _writer_in_child() -> list[str]:
    writer = WriterThread("child")
    out: list[str] = []
    writer.submit(lambda: out.append("ran in the child"))
    writer.close()
    return out
