"""The chunk indexes of a log being written, held as bytes: :class:`ChunkIndexes`.

An MCAP file's summary lists one ChunkIndex record per chunk, so the writer must keep them
until the end. As ``mcap.records.ChunkIndex`` objects (a dataclass and a dict of channel
offsets) they cost about 1 KiB each: a 1 kHz run writes a chunk every 0.1 s, 36,000 an hour,
which made a long run's memory grow by tens of MiB per hour. Kept serialised, a chunk index
costs its record's bytes (about 130 for six channels) and nothing else.
"""

from __future__ import annotations

import io
from array import array
from collections.abc import Iterator

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.records import ChunkIndex

__all__ = ["ChunkIndexes"]

_RECORD_HEADER_BYTES = 9  # opcode (1) and record length (8)


class ChunkIndexes:
    """A list-like sequence of :class:`mcap.records.ChunkIndex` stored as their records."""

    def __init__(self) -> None:
        self._bytes = bytearray()
        self._starts = array("Q")

    def append(self, index: ChunkIndex) -> None:
        builder = RecordBuilder()
        index.write(builder)
        self._starts.append(len(self._bytes))
        self._bytes += builder.end()

    def append_record(self, record: bytes) -> None:
        """Append a ChunkIndex record as its bytes (opcode, length, body)."""
        self._starts.append(len(self._bytes))
        self._bytes += record

    def __len__(self) -> int:
        return len(self._starts)

    def __iter__(self) -> Iterator[ChunkIndex]:
        """The indexes, oldest first, each rebuilt from its record."""
        ends = [*self._starts[1:], len(self._bytes)] if self._starts else []
        for start, end in zip(self._starts, ends, strict=True):
            body = io.BytesIO(self._bytes[start + _RECORD_HEADER_BYTES:end])
            yield ChunkIndex.read(ReadDataStream(body))

    def records(self) -> bytes:
        """Every index as its record, oldest first: what the summary holds."""
        return bytes(self._bytes)

    @property
    def nbytes(self) -> int:
        """Memory held [bytes]: the records and their offsets."""
        return len(self._bytes) + self._starts.itemsize * len(self._starts)
