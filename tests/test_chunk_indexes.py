"""The log writer's chunk indexes: kept as their records' bytes, read back exactly."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st
from mcap.data_stream import RecordBuilder
from mcap.records import ChunkIndex

from ftsmc.io.chunk_indexes import ChunkIndexes

U64 = st.integers(min_value=0, max_value=2**64 - 1)
INDEXES = st.builds(
    ChunkIndex, chunk_length=U64, chunk_start_offset=U64,
    compression=st.sampled_from(["", "zstd", "lz4"]), compressed_size=U64,
    message_end_time=U64, message_index_length=U64,
    message_index_offsets=st.dictionaries(st.integers(0, 2**16 - 1), U64, max_size=8),
    message_start_time=U64, uncompressed_size=U64)


@given(st.lists(INDEXES, max_size=20))
def test_the_indexes_read_back_equal_and_write_the_same_summary_bytes(indexes):
    held = ChunkIndexes()
    for index in indexes:
        held.append(index)
    assert len(held) == len(indexes) and list(held) == indexes
    a, b = RecordBuilder(), RecordBuilder()
    for index in indexes:
        index.write(a)
    for index in held:
        index.write(b)
    summary = a.end()
    assert b.end() == summary
    assert held.records() == summary  # what the summary writes, as kept
    again = ChunkIndexes()
    for index in indexes:  # each record appended as its bytes reads back the same
        one = RecordBuilder()
        index.write(one)
        record = one.end()
        again.append_record(record)
    assert list(again) == indexes and again.records() == summary


def test_an_hour_of_chunks_holds_a_few_mib():
    """36,000 chunks (an hour at one chunk per 0.1 s) of six channels each: the records'
    bytes, under 160 bytes a chunk (as dataclass objects they took about 950)."""
    held = ChunkIndexes()
    for i in range(36_000):
        held.append(ChunkIndex(
            chunk_length=70_000 + i, chunk_start_offset=10**9 + 70_000 * i, compression="zstd",
            compressed_size=60_000 + i, message_end_time=10**11 + i, message_index_length=2400,
            message_index_offsets={ch: 10**9 + 70_000 * i + ch for ch in range(1, 7)},
            message_start_time=10**11 + i, uncompressed_size=90_000 + i))
    assert held.nbytes / len(held) < 160
