"""Every message of one topic of a finished MCAP log, in bulk: :func:`topic_messages`.

The ``mcap`` package's reader builds a Python object per record and merges the chunks through
a heap, which is most of the cost of ``ftsmc view`` on a 20 s log (80,000 records for the
20,000 ``/controller`` messages). A finished log's summary lists each chunk with the channels
it holds (its message index offsets), so here only those chunks are read and their records
walked by header alone (opcode, length, channel id, log time): one ``struct`` read per record
and one slice per message kept.
"""

from __future__ import annotations

import io
import os
import struct

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Chunk, ChunkIndex

from .mcap_scan import decompress_chunk

__all__ = ["read_chunk_with_index", "topic_messages", "topics_messages"]

# Record: opcode u8, length u64; Message body: channel id u16, sequence u32, log_time u64,
# publish_time u64, then the payload (MCAP specification, "Message").
_RECORD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<HIQQ")


def topic_messages(path: str | os.PathLike, topic: str) -> tuple[np.ndarray, list[bytes]] | None:
    """``(log_times [ns] int64, payloads)`` of every message on ``topic``, in log-time order
    (stable: file order among equal times, as the ``mcap`` reader's ``log_time_order``).

    None when the log has no summary with chunk indexes (a file cut short, another writer's
    unchunked file): the caller then reads it with the ``mcap`` reader.
    """
    found = topics_messages(path, [topic])
    return None if found is None else found[topic]


def topics_messages(path: str | os.PathLike, topics) -> dict | None:
    """:func:`topic_messages` of several topics in one pass over the chunks:
    ``{topic: (log_times, payloads)}``, or None (no chunk index)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        if summary is None or not summary.chunk_indexes:
            return None
        by_id = {cid: c.topic for cid, c in summary.channels.items() if c.topic in topics}
        found: dict[int, tuple[list[int], list[bytes]]] = {cid: ([], []) for cid in by_id}
        for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            offsets = index.message_index_offsets  # empty: a writer without message indexes
            if offsets and found.keys().isdisjoint(offsets):
                continue
            f.seek(index.chunk_start_offset + _RECORD.size)
            body = f.read(index.chunk_length - _RECORD.size)
            chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
            records = decompress_chunk(chunk.compression, chunk.data, chunk.uncompressed_size)
            if offsets:
                _collect_indexed(f, records, offsets, found)
            else:
                _collect(records, found)
    merged: dict[str, tuple[list[int], list[bytes]]] = {t: ([], []) for t in topics}
    for cid, (times, payloads) in found.items():
        merged[by_id[cid]][0].extend(times)
        merged[by_id[cid]][1].extend(payloads)
    return {topic: _in_time_order(*merged[topic]) for topic in topics}


def _in_time_order(times: list[int], payloads: list[bytes]) -> tuple[np.ndarray, list[bytes]]:
    log_times = np.asarray(times, dtype=np.int64)
    if log_times.size > 1 and np.any(np.diff(log_times) < 0):
        order = np.argsort(log_times, kind="stable")
        return log_times[order], [payloads[i] for i in order]
    return log_times, payloads


def _collect_indexed(f, records: bytes, index_offsets: dict[int, int],
                     found: dict[int, tuple[list[int], list[bytes]]]) -> None:
    """Like :func:`_collect`, from the chunk's message indexes (MCAP "Message Index": the log
    time and record offset of each message of one channel): no walk over the other records,
    the record lengths read in one numpy gather."""
    buf = np.frombuffer(records, dtype=np.uint8)
    for channel, at in index_offsets.items():
        lists = found.get(channel)
        if lists is None:
            continue
        f.seek(at)
        opcode, length = _RECORD.unpack(f.read(_RECORD.size))
        body = f.read(length)
        if opcode != Opcode.MESSAGE_INDEX or len(body) != length:
            raise ValueError(f"no message index at byte {at}")
        pairs = np.frombuffer(body, dtype="<u8", offset=6).reshape(-1, 2)
        pairs = pairs[np.argsort(pairs[:, 1], kind="stable")]  # file order within the chunk
        starts = pairs[:, 1].astype(np.int64)
        if starts.size == 0:
            continue
        lengths = buf[starts[:, None] + 1 + np.arange(8)].copy().view("<u8").ravel()
        payload_starts = starts + _RECORD.size + _MESSAGE.size
        sizes = lengths.astype(np.int64) - _MESSAGE.size
        lists[0].extend(pairs[:, 0].astype(np.int64).tolist())
        lists[1].extend(records[a:a + n] for a, n in zip(payload_starts.tolist(),
                                                          sizes.tolist(), strict=True))


def _collect(records: bytes, found: dict[int, tuple[list[int], list[bytes]]]) -> None:
    """Append the log time and payload of each Message record on a channel of ``found`` in
    ``records`` to that channel's lists."""
    view = memoryview(records)
    pos, end = 0, len(records)
    head = _RECORD.size
    while pos + head <= end:
        opcode, length = _RECORD.unpack_from(records, pos)
        body = pos + head
        if opcode == Opcode.MESSAGE and length >= _MESSAGE.size:
            channel, _seq, log_time, _pub = _MESSAGE.unpack_from(records, body)
            lists = found.get(channel)
            if lists is not None:
                lists[0].append(log_time)
                lists[1].append(bytes(view[body + _MESSAGE.size: body + length]))
        pos = body + length


def read_chunk_with_index(src, ci: ChunkIndex
                          ) -> tuple[bytes, dict[int, tuple[np.ndarray, np.ndarray]]]:
    """A chunk :class:`~ftsmc.io.mcap_log.McapSink` wrote: its uncompressed records and
    ``channel -> (log times, offsets)`` from its message indexes."""
    src.seek(ci.chunk_start_offset + 9)
    body = src.read(ci.chunk_length - 9)
    records = body[40 + len(ci.compression) :]
    data = decompress_chunk(ci.compression, records, ci.uncompressed_size)
    index = {}
    for ch, off in ci.message_index_offsets.items():
        src.seek(off + 9 + 2)
        (n,) = struct.unpack("<I", src.read(4))
        pairs = np.frombuffer(src.read(n), dtype="<u8").reshape(-1, 2)
        index[ch] = (pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64))
    return data, index
