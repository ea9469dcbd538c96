"""Read any MCAP file record by record, verify what can be verified, and step over damage.

:func:`scan` is the one reader behind ``ftsmc log info``, ``ftsmc log recover`` and the
viewer's checks. It never trusts a length it has not checked against the file: every record
must fit in the file, parse to exactly its declared length, and a chunk must decompress to
its declared size and match its CRC-32 (the MCAP spec's ``uncompressed_crc``; chunks written
without one are counted as unverified). A record that fails is skipped when the next record
header right after it is plausible (its length field was intact); otherwise the scan
resynchronises at the next byte offset where a record that passes every check starts, so
the intact chunks after a damaged stretch are kept. Metadata records carry no CRC in MCAP: when
the summary passed its CRC, a metadata record is kept only if the summary's metadata index
lists it at its offset under its name (a damaged name is dropped as damage, not kept altered);
without a verified summary (a cut file) they are kept as read. Every stretch skipped is
reported as a
:class:`Damage` (bytes, the message time span it covered when known, messages lost when the
message indexes or the summary say). A file that is not MCAP at all raises one
:class:`~ftsmc.errors.ConfigError` naming the file.
"""

from __future__ import annotations

import io
import mmap
import os
import re
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from ftsmc.errors import ConfigError

__all__ = ["MAGIC", "PROFILE", "Damage", "Scan", "intact_by_crcs", "scan"]

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"

_CLASSES = {
    Opcode.HEADER: Header, Opcode.FOOTER: Footer, Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel, Opcode.CHUNK: Chunk, Opcode.MESSAGE_INDEX: MessageIndex,
    Opcode.CHUNK_INDEX: ChunkIndex, Opcode.ATTACHMENT: Attachment,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex, Opcode.STATISTICS: Statistics,
    Opcode.METADATA: Metadata, Opcode.METADATA_INDEX: MetadataIndex,
    Opcode.SUMMARY_OFFSET: SummaryOffset, Opcode.DATA_END: DataEnd,
}
_KNOWN = frozenset(int(op) for op in Opcode)
#: A record header: a known opcode and a length below 4 GiB (its 4 high bytes zero).
_CANDIDATE = re.compile(rb"(?=[\x01-\x0f][\x00-\xff]{4}\x00\x00\x00\x00)", re.DOTALL)
#: Largest chunk this reader decompresses [bytes], and its largest expansion ratio: a
#: damaged size field must not make it allocate gigabytes.
_MAX_CHUNK = 1 << 30
_MAX_RATIO = 1024


class _Bad(Exception):
    """A record that fails a check; ``chunk`` is the chunk header when it parsed."""

    def __init__(self, reason: str, chunk: Chunk | None = None):
        super().__init__(reason)
        self.chunk = chunk


@dataclass
class Damage:
    """A stretch of the file that could not be read as valid records.

    ``offset`` and ``length`` [bytes] locate it; ``start_ns`` / ``end_ns`` are the message
    log times it covered (from the damaged chunk's header, its message indexes or the
    summary's chunk index; None when nothing says); ``messages`` the messages lost in it,
    when the message indexes say (None: unknown); ``tail`` marks a stretch that runs to the
    end of the file (a run killed mid-write).
    """

    offset: int
    length: int
    reason: str
    start_ns: int | None = None
    end_ns: int | None = None
    messages: int | None = None
    tail: bool = False

    def cover(self, t0: int, t1: int) -> None:
        self.start_ns = t0 if self.start_ns is None else min(self.start_ns, t0)
        self.end_ns = t1 if self.end_ns is None else max(self.end_ns, t1)


@dataclass
class Scan:
    """What :func:`scan` found, in file order."""

    path: str
    size: int
    header: Header | None = None
    #: Schema, Channel, Message, Attachment and Metadata records of the data section.
    records: list = field(default_factory=list)
    chunks: int = 0
    chunks_verified: int = 0
    damage: list[Damage] = field(default_factory=list)
    footer: bool = False
    statistics: Statistics | None = None
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    #: Checks of the summary against the data that failed, one sentence each.
    problems: list[str] = field(default_factory=list)
    #: Schema and Channel records of the summary (copies of the data section's).
    summary_definitions: list = field(default_factory=list)
    #: Metadata index records of the summary (offset, length and name of each metadata record).
    metadata_indexes: list[MetadataIndex] = field(default_factory=list)
    #: Whether the summary section matched the footer's CRC (False: absent, unchecked or bad).
    summary_verified: bool = False

    @property
    def messages(self) -> list[Message]:
        return [r for r in self.records if isinstance(r, Message)]

    def definitions(self) -> list:
        """Every Schema and Channel once: the data section's first copy (a log repeats them
        in a chunk every second: see :class:`~ftsmc.io.mcap_log.McapSink`), then the
        summary's copies of those it lost (a damaged first chunk costs no channel)."""
        own, have = [], set()
        for r in self.records:
            if isinstance(r, (Schema, Channel)) and (type(r), r.id) not in have:
                have.add((type(r), r.id))
                own.append(r)
        return own + [r for r in self.summary_definitions if (type(r), r.id) not in have]


def scan(path: str | os.PathLike, name: str = "FILE") -> Scan:
    """Read ``path`` as an MCAP file, tolerating and reporting damage (module docstring).

    Raises
    ------
    ConfigError
        ``name`` (the argument's name in the command line) when the file is missing,
        unreadable, not an MCAP file, or has no readable record after the magic bytes.
    """
    p = Path(path)
    try:
        f = open(p, "rb")  # noqa: SIM115 - closed below
    except FileNotFoundError:
        raise ConfigError(name, "an existing file", str(p)) from None
    except OSError as e:
        raise ConfigError(name, f"a readable file ({e.strerror})", str(p)) from None
    with f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(len(MAGIC))
        if not _magic_or_one_byte_off(head):
            raise ConfigError(name, "an MCAP file (one that starts with the MCAP magic "
                              "bytes)", f"{p} ({size} bytes, starting {head!r})")
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            result = Scan(str(p), size)
            if head != MAGIC:  # a flipped bit there costs those 8 bytes, not the file
                result.damage.append(Damage(0, len(MAGIC), "the opening magic bytes are "
                                            f"damaged ({head!r})", messages=0))
            result = _Scanner(buf, result).run()
    if result.header is None and not result.records:
        raise ConfigError(name, "an MCAP log (readable records after the magic bytes)",
                          f"{p} ({size} bytes)")
    return result


def _magic_or_one_byte_off(head: bytes) -> bool:
    """The MCAP magic, or the magic with one byte damaged (a flipped bit): any other start is
    not an MCAP file."""
    return len(head) == len(MAGIC) and sum(
        a != b for a, b in zip(head, MAGIC, strict=True)) <= 1


def intact_by_crcs(path: str | os.PathLike) -> bool:
    """Whether the file is a finished MCAP file that its own CRCs vouch for byte by byte: both
    magics, a footer whose summary CRC matches, and a data-end record whose data-section CRC
    matches every byte before it (zlib's CRC-32 runs at gigabytes per second: milliseconds,
    where :func:`scan` decodes every record). False says nothing: :func:`scan` then tells."""
    try:
        return _intact_by_crcs(path)
    except (OSError, ValueError):  # missing, unreadable, empty (mmap): the scan says how
        return False


def _intact_by_crcs(path: str | os.PathLike) -> bool:
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size < 2 * len(MAGIC) + 29 + 13:
            return False
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            footer = size - len(MAGIC) - 29
            if buf[:len(MAGIC)] != MAGIC or buf[size - len(MAGIC):] != MAGIC or \
                    buf[footer] != Opcode.FOOTER:
                return False
            summary_start, _, summary_crc = struct.unpack_from("<QQI", buf, footer + 9)
            data_end = summary_start - 13
            if not (0 < data_end and summary_crc and buf[data_end] == Opcode.DATA_END):
                return False
            (data_crc,) = struct.unpack_from("<I", buf, data_end + 9)
            return (zlib.crc32(buf[summary_start:footer + 9 + 16]) == summary_crc
                    and data_crc != 0 and zlib.crc32(buf[:data_end]) == data_crc)


class _Scanner:
    def __init__(self, buf, result: Scan):
        self.buf = buf
        self.size = result.size
        self.out = result
        self.in_summary = False
        self.last_damage: Damage | None = None  # a damaged chunk whose indexes follow it
        self.metadata_at: list[tuple[int, int, Metadata]] = []  # (offset, end, record)
        self.channels_seen: set[int] = set()  # channel ids defined so far in the data section

    # ------------------------------------------------------------------ main loop
    def run(self) -> Scan:
        pos = len(MAGIC)
        while pos < self.size and not self.out.footer:
            try:
                opcode, end, rec, inner = self._read_at(pos, strict=False)
            except _Bad as bad:
                pos = self._skip(pos, bad)
                continue
            self._keep(opcode, pos, end, rec, inner)
            pos = end
        if self.out.footer and self.buf[pos:] != MAGIC:
            self.out.problems.append("the footer is not followed by the closing magic bytes")
        self._after()
        return self.out

    def _skip(self, pos: int, bad: _Bad) -> int:
        """Record the damage at ``pos``; the offset where reading goes on."""
        declared = self._declared_end(pos)
        if bad.chunk is not None and declared is not None and self._plausible(declared):
            end = declared  # the length field was intact: only the content is damaged
        else:
            end = self._resync(pos + 1)
        tail = end is None
        end = self.size if end is None else end
        reason = f"{bad} at byte {pos}" if not tail or declared is None or declared <= self.size \
            else f"{bad} at byte {pos} (the file ends there)"
        d = Damage(pos, end - pos, reason, tail=tail)
        if bad.chunk is not None:
            d.cover(bad.chunk.message_start_time, bad.chunk.message_end_time)
        self.out.damage.append(d)
        # The message indexes right after a damaged chunk say what it held; after a stretch
        # read as garbage, the next indexes may belong to an intact chunk before it.
        self.last_damage = d if bad.chunk is not None else None
        return end

    def _keep(self, opcode: int, pos: int, end: int, rec, inner) -> None:
        out = self.out
        if opcode == Opcode.CHUNK:
            out.chunks += 1
            out.chunks_verified += rec.uncompressed_crc != 0
            out.records.extend(inner)
            self.channels_seen.update(r.id for r in inner if isinstance(r, Channel))
            self.last_damage = None
        elif opcode == Opcode.MESSAGE_INDEX:
            if self.last_damage is not None and rec.records:  # the index of a lost chunk
                d = self.last_damage
                d.messages = (d.messages or 0) + len(rec.records)
                d.cover(min(t for t, _ in rec.records), max(t for t, _ in rec.records))
        elif opcode == Opcode.HEADER:
            out.header = rec
        elif opcode == Opcode.DATA_END:
            self.in_summary = True
            if rec.data_section_crc and zlib.crc32(self.buf[:pos]) != rec.data_section_crc:
                out.problems.append("the data section does not match its CRC")
        elif opcode == Opcode.FOOTER:
            out.footer = True
            self._check_summary_crc(pos, rec)
        elif opcode == Opcode.STATISTICS:
            out.statistics = rec
        elif opcode == Opcode.CHUNK_INDEX:
            out.chunk_indexes.append(rec)
        elif opcode == Opcode.METADATA_INDEX:
            out.metadata_indexes.append(rec)
        elif self.in_summary and isinstance(rec, (Schema, Channel)):
            out.summary_definitions.append(rec)
        elif not self.in_summary and isinstance(rec, (Schema, Channel, Message, Attachment,
                                                      Metadata)):
            out.records.append(rec)
            if opcode == Opcode.CHANNEL:
                self.channels_seen.add(rec.id)
            if opcode == Opcode.METADATA:
                self.metadata_at.append((pos, end, rec))

    # ------------------------------------------------------------------ one record
    def _declared_end(self, pos: int) -> int | None:
        if pos + 9 > self.size:
            return None
        return pos + 9 + struct.unpack_from("<Q", self.buf, pos + 1)[0]

    def _plausible(self, pos: int) -> bool:
        """Whether a record header at ``pos`` is believable (or ``pos`` ends the file)."""
        if pos == self.size or (pos == self.size - len(MAGIC) and self.buf[pos:] == MAGIC):
            return True
        end = self._declared_end(pos)
        if end is None or self.buf[pos] not in _KNOWN:
            return False
        # A record cut by the end of the file (a killed run) still vouches for the one
        # before it, if its length is believable.
        return end <= self.size or end - pos - 9 < 1 << 32

    def _read_at(self, pos: int, strict: bool):
        """Parse the record at ``pos``: ``(opcode, end, record, chunk content)``."""
        if pos + 9 > self.size:
            raise _Bad(f"torn record header ({self.size - pos} of 9 bytes)")
        opcode = self.buf[pos]
        end = self._declared_end(pos)
        if opcode not in _KNOWN:
            raise _Bad(f"unknown record opcode 0x{opcode:02x}")
        if end > self.size:
            raise _Bad(f"torn record (opcode 0x{opcode:02x}, {self.size - pos - 9} of "
                       f"{end - pos - 9} bytes)")
        body = self.buf[pos + 9 : end]
        rec, exact = _parse(opcode, body)
        if not exact and strict:
            raise _Bad(f"record of opcode 0x{opcode:02x} does not fill its length")
        verified = getattr(rec, "uncompressed_crc", 0) != 0 or (
            opcode == Opcode.ATTACHMENT and struct.unpack_from("<I", body, len(body) - 4)[0])
        if not verified and not self._plausible(end):
            # A record no CRC vouches for must at least end where another one starts (extra
            # bytes, fields a later MCAP version adds, included): else its length is suspect.
            raise _Bad(f"record of opcode 0x{opcode:02x} not followed by a record")
        inner = _chunk_records(rec) if opcode == Opcode.CHUNK else None
        if opcode == Opcode.MESSAGE and not self.in_summary and \
                rec.channel_id not in self.channels_seen:
            # The spec defines a channel before its messages: a "message" before its channel
            # is another record's damaged opcode (a flipped header read as a message), not data.
            raise _Bad(f"message record on channel {rec.channel_id}, which no record before "
                       "it defines")
        return opcode, end, rec, inner

    def _resync(self, start: int) -> int | None:
        """First offset at or after ``start`` where a record passes every check."""
        for m in _CANDIDATE.finditer(self.buf, start):
            q = m.start()
            if not self._precheck(q):
                continue
            try:
                opcode, end, rec, _ = self._read_at(q, strict=True)
            except _Bad:
                continue
            if opcode == Opcode.MESSAGE:
                continue  # no CRC, few checkable fields: not to be told from noise
            if opcode == Opcode.FOOTER:
                if end == self.size - len(MAGIC):
                    return q
            elif opcode == Opcode.CHUNK and rec.uncompressed_crc != 0:
                return q  # a matching CRC-32 leaves no doubt
            elif self._plausible(end):
                return q
        return None

    def _precheck(self, q: int) -> bool:
        """Cheap checks of a candidate record header before its body is copied and parsed."""
        end = self._declared_end(q)
        if end is None or end > self.size:
            return False
        opcode, length, b = self.buf[q], end - q - 9, self.buf
        if opcode == Opcode.FOOTER:
            return length == 20
        if opcode == Opcode.DATA_END:
            return length == 4
        if opcode == Opcode.MESSAGE_INDEX:
            return length >= 6 and (length - 6) % 16 == 0 and \
                struct.unpack_from("<I", b, q + 11)[0] == length - 6
        if opcode == Opcode.CHUNK:
            if length < 40:
                return False
            comp = struct.unpack_from("<I", b, q + 9 + 28)[0]
            if comp > 4 or 40 + comp > length:
                return False
            return 40 + comp + struct.unpack_from("<Q", b, q + 9 + 32 + comp)[0] == length
        return length <= 64 << 20

    def _check_summary_crc(self, pos: int, footer: Footer) -> None:
        if footer.summary_crc == 0 or footer.summary_start == 0:
            return
        start = footer.summary_start
        if not 0 < start <= pos:
            self.out.problems.append("the footer points outside the file")
            return
        crc = zlib.crc32(self.buf[start : pos + 9 + 16])
        if crc != footer.summary_crc:
            self.out.problems.append("the summary does not match its CRC")
        else:
            self.out.summary_verified = True

    # ------------------------------------------------------------------ after the loop
    def _after(self) -> None:
        """Time spans of damage from the summary, and the summary checked against the data."""
        out = self.out
        self._check_metadata()
        for d in out.damage:
            for ci in out.chunk_indexes:
                if d.offset <= ci.chunk_start_offset < d.offset + d.length:
                    d.cover(ci.message_start_time, ci.message_end_time)
        st = out.statistics
        if st is None:
            return
        counts: dict[int, int] = {}
        for m in out.messages:
            counts[m.channel_id] = counts.get(m.channel_id, 0) + 1
        n = sum(counts.values())
        if st.message_count != n or (not out.damage and dict(st.channel_message_counts)
                                     != {k: v for k, v in counts.items() if v}):
            out.problems.append(f"the summary counts {st.message_count} messages, the intact "
                                f"chunks hold {n}")
        if st.chunk_count != out.chunks:
            out.problems.append(f"the summary counts {st.chunk_count} chunks, {out.chunks} "
                                "are intact")

    def _check_metadata(self) -> None:
        """Drop, as damage, every metadata record the verified summary's index does not list
        at its offset under its name (MCAP gives metadata no CRC; its index is under the
        summary's)."""
        out = self.out
        if not out.summary_verified:
            return
        listed = {(ix.offset, ix.name) for ix in out.metadata_indexes}
        unlisted = [(pos, end, rec) for pos, end, rec in self.metadata_at
                    if (pos, rec.name) not in listed]
        if not unlisted:
            return
        dropped = {id(rec) for _, _, rec in unlisted}
        out.records = [r for r in out.records if id(r) not in dropped]
        out.damage.extend(Damage(pos, end - pos, f"metadata record {rec.name!r} at byte {pos} "
                                 "is not in the summary's metadata index")
                          for pos, end, rec in unlisted)
        out.damage.sort(key=lambda d: d.offset)


def _parse(opcode: int, body: bytes):
    """One record from its body, and whether it filled its declared length exactly."""
    stream = ReadDataStream(io.BytesIO(body))
    try:
        if opcode == Opcode.MESSAGE:
            return Message.read(stream, len(body)), True
        if opcode == Opcode.FOOTER and len(body) != 20:
            raise _Bad(f"footer of {len(body)} bytes (20 expected)")
        rec = _CLASSES[opcode].read(stream)
    except _Bad:
        raise
    except Exception as e:  # noqa: BLE001 - any failure to parse is damage
        raise _Bad(f"unreadable record (opcode 0x{opcode:02x}: {type(e).__name__})") from None
    if stream.count > len(body):
        raise _Bad(f"record of opcode 0x{opcode:02x} runs past its length")
    if opcode == Opcode.ATTACHMENT:
        crc = struct.unpack_from("<I", body, len(body) - 4)[0]
        if crc and zlib.crc32(body[:-4]) != crc:
            raise _Bad(f"attachment {rec.name!r} does not match its CRC")
    if opcode == Opcode.CHUNK:
        _check_chunk_header(rec, body)
    return rec, stream.count == len(body)


def _check_chunk_header(chunk: Chunk, body: bytes) -> None:
    expected = 8 + 8 + 8 + 4 + 4 + len(chunk.compression.encode()) + 8 + len(chunk.data)
    if expected != len(body):
        raise _Bad("chunk fields do not add up to its length", chunk)
    if chunk.compression not in ("", "lz4", "zstd"):
        raise _Bad(f"chunk compression {chunk.compression!r} unknown", chunk)
    limit = min(_MAX_CHUNK, _MAX_RATIO * len(chunk.data) + (1 << 20))
    if chunk.uncompressed_size > limit:
        raise _Bad(f"chunk claims {chunk.uncompressed_size} bytes uncompressed", chunk)


def decompress_chunk(compression: str, data: bytes, n: int) -> bytes:
    """A chunk's records from its compressed bytes, at most ``n`` bytes of output."""
    if compression == "zstd":
        import zstandard  # noqa: PLC0415 - optional dependency of mcap

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=n)
    if compression == "lz4":
        import lz4.frame  # noqa: PLC0415

        return lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=n)
    return bytes(data)


def _decompress(chunk: Chunk) -> bytes:
    return decompress_chunk(chunk.compression, chunk.data, chunk.uncompressed_size)


def _chunk_records(chunk: Chunk) -> list:
    """The records inside a chunk, after checking size, CRC and every record's bounds."""
    try:
        data = _decompress(chunk)
    except Exception as e:  # noqa: BLE001 - a chunk that does not decompress is damaged
        raise _Bad(f"damaged chunk ({type(e).__name__} while decompressing)", chunk) from None
    if len(data) != chunk.uncompressed_size:
        raise _Bad(f"damaged chunk ({len(data)} bytes, {chunk.uncompressed_size} declared)",
                   chunk)
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _Bad("damaged chunk (CRC-32 mismatch)", chunk)
    records, pos = [], 0
    while pos < len(data):
        if pos + 9 > len(data):
            raise _Bad("damaged chunk (torn record inside)", chunk)
        opcode, length = struct.unpack_from("<BQ", data, pos)
        end = pos + 9 + length
        if end > len(data):
            raise _Bad("damaged chunk (a record inside runs past its end)", chunk)
        if opcode in (Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL):
            try:
                records.append(_parse(opcode, data[pos + 9 : end])[0])
            except _Bad as bad:
                raise _Bad(f"damaged chunk ({bad})", chunk) from None
        pos = end
    return records
