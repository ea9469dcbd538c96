"""``ftsmc log recover IN OUT``: a valid, indexed MCAP file from a cut or damaged one.

What is kept is exactly what :func:`ftsmc.io.mcap_scan.scan` reads as intact (every schema,
channel, attachment, metadata record and every message of every chunk that passed its
checks, the chunks after a damaged stretch included), written with the ``mcap`` package's
own writer (chunk CRCs on). OUT never changes unless the whole new file was written: it is
written to a temporary file in OUT's folder and renamed over OUT (``os.replace``, atomic on
one file system); IN == OUT is refused before anything is opened for writing.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Attachment, Channel, Message, Metadata, Schema

from ftsmc.errors import ConfigError

from .mcap_scan import PROFILE, Damage, Scan, scan
from .output_paths import atomic_output, check_output_file, same_file

__all__ = ["Recovery", "atomic_output", "recover"]


@dataclass
class Recovery:
    """What :func:`recover` kept and dropped.

    ``kept``: messages written; ``dropped_bytes``: bytes of IN not read as intact records;
    ``dropped_messages``: messages lost (from the summary or the message indexes; None if
    nothing says); ``damage``: the stretches skipped (:class:`~ftsmc.io.mcap_scan.Damage`).
    """

    output: Path
    kept: int
    dropped_bytes: int
    dropped_messages: int | None
    damage: list[Damage] = field(default_factory=list)
    #: Intact messages dropped because no copy of their channel's definition survived.
    orphaned: int = 0

    def __int__(self) -> int:
        return self.kept

    def lines(self) -> list[str]:
        """One line per fact, for the command line."""
        out = [f"recovered {self.kept} messages into {self.output}"]
        if self.orphaned:
            out.append(f"dropped {self.orphaned} intact messages: no copy of their channel's "
                       "definition survived")
        if not self.damage:
            return out + ([] if self.orphaned else ["dropped nothing"])
        lost = "an unknown number of" if self.dropped_messages is None else \
            str(self.dropped_messages)
        out.append(f"dropped {self.dropped_bytes} bytes in {len(self.damage)} stretch(es), "
                   f"{lost} messages")
        for d in self.damage:
            span = "time span unknown" if d.start_ns is None else \
                f"{d.start_ns * 1e-9:.3f} .. {d.end_ns * 1e-9:.3f} s"
            out.append(f"  {d.length} bytes at byte {d.offset} ({span}): {d.reason}")
        return out


def recover(in_path: str | os.PathLike, out_path: str | os.PathLike) -> Recovery:
    """Rewrite a truncated, unfinished or damaged MCAP file as a valid, indexed one.

    Adds a ``recovery`` metadata record saying what was dropped.

    Raises
    ------
    ConfigError
        ``OUT`` when it names the same file as ``IN`` or a folder; ``IN`` when it is missing
        or not an MCAP file. OUT is left as it was in every case.
    """
    src, dst = Path(in_path), Path(out_path)
    if same_file(src, dst):
        raise ConfigError("OUT", "a different file than IN (recover never overwrites its "
                          "input)", str(dst))
    check_output_file(dst, "OUT")  # before the scan: a FIFO or a link is refused at once
    s = scan(src, "IN")
    with atomic_output(dst) as f:
        kept, orphaned = _write(s, f)
    known = [d.messages for d in s.damage if d.messages is not None]
    dropped = None
    if s.statistics is not None:
        dropped = max(0, s.statistics.message_count - kept)
    elif s.damage and len(known) == len(s.damage):
        dropped = sum(known)
    elif not s.damage:
        dropped = 0
    if dropped is not None:
        dropped = max(dropped, orphaned)
    return Recovery(dst, kept, sum(d.length for d in s.damage), dropped, list(s.damage),
                    orphaned)


def _write(s: Scan, f) -> int:
    """Every intact record of ``s`` into ``f`` with the mcap writer: ``(messages kept,
    intact messages dropped for want of their channel's definition)``. The file carries its
    data-section CRC, so damage to the recovered file later reads as damage."""
    from mcap.writer import CompressionType, Writer  # noqa: PLC0415

    w = Writer(f, compression=CompressionType.ZSTD, chunk_size=1 << 20, enable_data_crcs=True)
    header = s.header
    w.start(header.profile if header else PROFILE, header.library if header else "ftsmc")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    kept = orphaned = 0
    for rec in s.definitions():  # schemas before the channels that use them
        if isinstance(rec, Schema) and rec.id not in schema_ids:
            schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
    for rec in s.definitions():
        if isinstance(rec, Channel) and rec.id not in channel_ids:
            channel_ids[rec.id] = w.register_channel(
                rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0), rec.metadata)
    for rec in s.records:
        if isinstance(rec, Message) and rec.channel_id in channel_ids:
            w.add_message(channel_ids[rec.channel_id], rec.log_time, rec.data,
                          rec.publish_time, rec.sequence)
            kept += 1
        elif isinstance(rec, Message):
            orphaned += 1
        elif isinstance(rec, Attachment):
            w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
        elif isinstance(rec, Metadata):
            w.add_metadata(rec.name, rec.metadata)
    stopped = s.damage[-1].reason if s.damage else ("footer" if s.footer else
                                                    "end of data without footer")
    w.add_metadata("recovery", {
        "source": s.path, "stopped_at": stopped, "messages_kept": str(kept),
        "messages_without_channel": str(orphaned),
        "bytes_dropped": str(sum(d.length for d in s.damage)),
        "damage": "; ".join(f"{d.length} bytes at {d.offset}: {d.reason}" for d in s.damage),
    })
    w.finish()
    return kept, orphaned
