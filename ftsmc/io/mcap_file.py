"""An MCAP file as it is written: :class:`McapFile`, its records and what its summary needs.

:class:`ftsmc.io.McapSink` decides what goes into the log (rows, events, blocks, the writer
thread); this class writes the records and keeps the bookkeeping of the file itself: the
offset, the data section's CRC-32, the chunk, attachment and metadata indexes and the message
counts and times of the statistics, and at the end the summary and footer. Compaction writes
a second one from the first's chunks.
"""

from __future__ import annotations

import collections
import struct
import zlib
from collections.abc import Iterable, Mapping
from typing import BinaryIO

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Statistics,
    SummaryOffset,
)

from .chunk_indexes import ChunkIndexes
from .mcap_metadata import compressor, library_name
from .mcap_rows import record_bytes
from .mcap_scan import MAGIC, PROFILE

__all__ = ["McapFile"]

_CHUNK_HDR = struct.Struct("<BQQQQI")
_MSG_INDEX_HDR = struct.Struct("<BQHI")


class McapFile:
    """The records of one MCAP file written to ``file`` (module docstring).

    ``compression``: the chunks' (``"lz4"``, ``"zstd"`` or ``"none"``); ``chunk_crc``: write
    each chunk's CRC-32; ``empty_time_ns``: the time of a chunk without messages.
    """

    def __init__(self, file: BinaryIO, compression: str, chunk_crc: bool,
                 empty_time_ns: int = 0):
        self.file = file
        self.pos = 0
        #: CRC-32 of the data section (magic to DataEnd), the only check MCAP offers for the
        #: records outside chunks (header, schemas, channels, metadata); a few bytes per row.
        self.data_crc = 0
        self.chunk_indexes = ChunkIndexes()  # ~145 bytes a chunk, not ~1 KiB (its module)
        self.attachment_indexes: list[AttachmentIndex] = []
        self.metadata_indexes: list[MetadataIndex] = []
        self.counts: dict[int, int] = collections.Counter()
        self.t_min: int | None = None
        self.t_max = 0
        self.compression = compression
        self.chunk_crc = chunk_crc
        self._compress = compressor(compression)
        self._empty_time_ns = empty_time_ns

    def write(self, data, data_crc: int | None = None) -> None:
        """``data`` to the file; ``data_crc``: the data section's CRC-32 with ``data``, where
        the caller has it already (the C chunks, :mod:`.chunk_builder`)."""
        self.file.write(data)
        self.pos += len(data)
        self.data_crc = zlib.crc32(data, self.data_crc) if data_crc is None else data_crc

    def write_header(self) -> None:
        self.write(MAGIC)
        self.write(record_bytes(Header(PROFILE, library_name())))

    def write_chunk(self, data, index: dict[int, tuple[np.ndarray, np.ndarray]]) -> None:
        """One Chunk record of the records ``data`` and its MessageIndex records (``index``:
        ``{channel: (log times, offsets in data)}``), in a single write."""
        times = [t for t, _ in index.values() if len(t)]
        t0 = int(min(t.min() for t in times)) if times else self._empty_time_ns
        t1 = int(max(t.max() for t in times)) if times else self._empty_time_ns
        compressed = self._compress(data)
        comp_name = "" if self.compression == "none" else self.compression
        body_len = 8 + 8 + 8 + 4 + 4 + len(comp_name) + 8 + len(compressed)
        crc = zlib.crc32(data) if self.chunk_crc else 0
        pieces = [
            _CHUNK_HDR.pack(Opcode.CHUNK, body_len, t0, t1, len(data), crc)
            + struct.pack("<I", len(comp_name)) + comp_name.encode()
            + struct.pack("<Q", len(compressed)),
            compressed,
        ]
        chunk_start = self.pos
        chunk_len = 9 + body_len
        pos = chunk_start + chunk_len
        offsets = {}
        for ch, (t, off) in index.items():
            if not len(t):
                continue
            pairs = np.empty((len(t), 2), dtype="<u8")
            pairs[:, 0] = t
            pairs[:, 1] = off
            offsets[ch] = pos
            pieces.append(
                _MSG_INDEX_HDR.pack(Opcode.MESSAGE_INDEX, 6 + pairs.nbytes, ch, pairs.nbytes)
            )
            pieces.append(pairs.tobytes())
            pos += _MSG_INDEX_HDR.size + pairs.nbytes
            self.counts[ch] += len(t)
        self.write(b"".join(pieces))
        self.chunk_indexes.append(ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=chunk_start,
            chunk_length=chunk_len, message_index_offsets=offsets,
            message_index_length=pos - chunk_start - chunk_len, compression=comp_name,
            compressed_size=len(compressed), uncompressed_size=len(data)))
        if times:
            self._span(t0, t1)

    def add_built(self, out, chunk_indexes: list[bytes], data_crc: int, t0: int, t1: int,
                  channels: Iterable[int], messages: int) -> None:
        """Chunks built whole elsewhere (:mod:`.chunk_builder`): their bytes ``out`` (the
        data section's CRC-32 with them ``data_crc``), each one's ChunkIndex record, their
        first and last log time and the ``messages`` each of ``channels`` got."""
        self.write(out, data_crc=data_crc)
        for record in chunk_indexes:
            self.chunk_indexes.append_record(record)
        for ch in channels:
            self.counts[ch] += messages
        self._span(t0, t1)

    def _span(self, t0: int, t1: int) -> None:
        self.t_min = t0 if self.t_min is None else min(self.t_min, t0)
        self.t_max = max(self.t_max, t1)

    def attachment(self, name: str, media_type: str, data: bytes) -> None:
        rec = record_bytes(Attachment(0, 0, name, media_type, data))
        self.attachment_indexes.append(
            AttachmentIndex(self.pos, len(rec), 0, 0, len(data), name, media_type))
        self.write(rec)

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        rec = record_bytes(Metadata(name, dict(data)))
        self.metadata_indexes.append(MetadataIndex(self.pos, len(rec), name))
        self.write(rec)

    def write_summary(self, schemas: list, channels: list) -> None:
        """DataEnd, the summary (schemas, channels, statistics, the indexes) with its
        offsets, the footer and the closing magic."""
        self.write(record_bytes(DataEnd(self.data_crc)))
        summary_start = self.pos
        statistics = Statistics(
            attachment_count=len(self.attachment_indexes),
            channel_count=len(channels),
            channel_message_counts=dict(self.counts),
            chunk_count=len(self.chunk_indexes),
            message_count=sum(self.counts.values()),
            message_end_time=self.t_max,
            message_start_time=self.t_min or 0,
            metadata_count=len(self.metadata_indexes),
            schema_count=len(schemas),
        )
        groups: list[tuple[Opcode, list]] = [
            (Opcode.SCHEMA, schemas),
            (Opcode.CHANNEL, channels),
            (Opcode.STATISTICS, [statistics]),
            (Opcode.CHUNK_INDEX, self.chunk_indexes),  # as their records (below)
            (Opcode.ATTACHMENT_INDEX, self.attachment_indexes),
            (Opcode.METADATA_INDEX, self.metadata_indexes),
        ]
        builder = RecordBuilder()
        offsets = []
        for opcode, records in groups:
            start = builder.count
            if opcode == Opcode.CHUNK_INDEX:
                builder.write(records.records())  # not rebuilt, one by one
            else:
                for r in records:
                    r.write(builder)
            if records:
                offsets.append(SummaryOffset(opcode, summary_start + start, builder.count - start))
        summary_offset_start = summary_start + builder.count
        for o in offsets:
            o.write(builder)
        summary = builder.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(
            struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc
        )
        self.write(summary)
        self.write(record_bytes(Footer(summary_start, summary_offset_start, crc)))
        self.write(MAGIC)
