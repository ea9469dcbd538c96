"""``ftsmc log info``: what an MCAP log holds, and whether it is intact.

:func:`info` reads the whole file through :func:`ftsmc.io.mcap_scan.scan`, so its verdict is
checked, not read from the summary: ``complete`` only when the footer was reached, no stretch
of the file was damaged, and the summary's counts agree with the intact chunks; every chunk's
CRC-32 is checked where the writer wrote one.
"""

from __future__ import annotations

import collections
import os
from collections.abc import Mapping
from typing import Any

from mcap.records import Attachment, Channel, Message, Metadata, Schema

from .mcap_scan import Damage, Scan, scan

__all__ = ["format_info", "info", "lost_summary", "status_of"]


def status_of(s: Scan) -> tuple[str, str]:
    """``(status, detail)`` of a scan: status ``"complete"``, ``"incomplete"`` (a file cut
    short: a killed run) or ``"damaged"`` (damage inside the file, or a summary that
    disagrees with the data)."""
    inner = [d for d in s.damage if not d.tail]
    if inner or s.problems:
        parts = [d.reason for d in inner] + s.problems
        return "damaged", "; ".join(parts)
    if s.damage:
        return "incomplete", s.damage[-1].reason
    if not s.footer:
        return "incomplete", "end of data without footer"
    return "complete", "footer"


def _damage_dict(d: Damage) -> dict[str, Any]:
    return {"offset": d.offset, "bytes": d.length, "reason": d.reason,
            "start_s": None if d.start_ns is None else d.start_ns * 1e-9,
            "end_s": None if d.end_ns is None else d.end_ns * 1e-9,
            "messages": d.messages, "at_end": d.tail}


def info(path: str | os.PathLike, name: str = "FILE") -> dict[str, Any]:
    """Summary of an MCAP file, finished, cut short or damaged.

    Returns
    -------
    dict
        ``status`` (see :func:`status_of`), ``complete`` (status is complete),
        ``stopped_at`` (the detail of the status), ``damage`` (list of stretches skipped:
        ``offset``, ``bytes``, ``reason``, ``start_s``, ``end_s``, ``messages``, ``at_end``),
        ``chunks_verified`` (chunks whose CRC-32 matched), ``profile``, ``library``,
        ``message_count``, ``chunk_count`` (intact chunks), ``start_s``, ``end_s``,
        ``duration_s`` (from message log times), ``channels`` (``topic -> {"schema",
        "messages"}``), ``metadata`` (``name -> dict``), ``attachments`` (``name ->
        {"media_type", "bytes"}``).

    Raises
    ------
    ConfigError
        ``name`` when the file is missing, unreadable or not MCAP.
    """
    s = scan(path, name)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    counts: collections.Counter = collections.Counter()
    t_min, t_max = None, None
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, dict[str, Any]] = {}
    for rec in s.definitions():
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        else:
            channels[rec.id] = rec
    for rec in s.records:
        if isinstance(rec, Message):
            counts[rec.channel_id] += 1
            t_min = rec.log_time if t_min is None else min(t_min, rec.log_time)
            t_max = rec.log_time if t_max is None else max(t_max, rec.log_time)
        elif isinstance(rec, Metadata):
            metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Attachment):
            attachments[rec.name] = {"media_type": rec.media_type, "bytes": len(rec.data)}
    status, detail = status_of(s)
    return {
        "path": str(path),
        "status": status,
        "complete": status == "complete",
        "stopped_at": detail,
        "damage": [_damage_dict(d) for d in s.damage],
        "chunks_verified": s.chunks_verified,
        "profile": s.header.profile if s.header else "",
        "library": s.header.library if s.header else "",
        "message_count": sum(counts.values()),
        "chunk_count": s.chunks,
        "start_s": None if t_min is None else t_min * 1e-9,
        "end_s": None if t_max is None else t_max * 1e-9,
        "duration_s": None if t_min is None else (t_max - t_min) * 1e-9,
        "channels": {
            c.topic: {"schema": schemas[c.schema_id].name if c.schema_id in schemas else "",
                      "messages": counts[c.id]}
            for c in channels.values()
        },
        "metadata": metadata,
        "attachments": attachments,
    }


def _span(d: Mapping[str, Any]) -> str:
    if d["start_s"] is None:
        return "time span unknown"
    return f"{d['start_s']:.3f} .. {d['end_s']:.3f} s"


def lost_summary(d: Mapping[str, Any]) -> str:
    """What an incomplete or damaged log lost, in one line (``ftsmc log info``'s ``lost:``)."""
    stretches = d["damage"]
    if not stretches:  # ended without a footer, or a summary that disagrees with the data
        return f"no message the scan could count ({d['stopped_at']})"
    known = [g["messages"] for g in stretches if g["messages"] is not None]
    count = f"{sum(known)} messages" if len(known) == len(stretches) else \
        f"at least {sum(known)} messages" if known else "an unknown number of messages"
    n = len(stretches)
    return (f"{count} in {n} damaged stretch{'es' if n > 1 else ''} of "
            f"{sum(g['bytes'] for g in stretches)} bytes")


def format_info(path_or_info: str | os.PathLike | Mapping[str, Any]) -> str:
    """Printable summary of :func:`info` (``ftsmc log info FILE``)."""
    d = path_or_info if isinstance(path_or_info, Mapping) else info(path_or_info)
    dur = d["duration_s"]
    status = {"complete": "complete", "incomplete": "INCOMPLETE", "damaged": "DAMAGED"}
    head = status[d["status"]] + ("" if d["complete"] else f" ({d['stopped_at']})")
    lines = [
        f"file:      {d['path']}",
        f"status:    {head}",
        f"messages:  {d['message_count']} in {d['chunk_count']} intact chunks "
        f"({d['chunks_verified']} with a matching CRC-32)",
        "duration:  " + ("-" if dur is None else f"{dur:.3f} s ({d['start_s']:.3f} .. "
                                                 f"{d['end_s']:.3f} s)"),
    ]
    if not d["complete"]:
        lines.append(f"lost:      {lost_summary(d)}")
    for g in d["damage"]:
        lost = "messages lost unknown" if g["messages"] is None else f"{g['messages']} " \
            "messages lost"
        lines.append(f"damage:    {g['bytes']} bytes at byte {g['offset']}, {_span(g)}, "
                     f"{lost}: {g['reason']}")
    lines.append("channels:")
    width = max((len(t) for t in d["channels"]), default=0)
    for topic, c in d["channels"].items():
        lines.append(f"  {topic:<{width}}  {c['messages']:>8}  {c['schema']}")
    if d["attachments"]:
        lines.append("attachments:")
        for name, a in d["attachments"].items():
            lines.append(f"  {name}  ({a['media_type']}, {a['bytes']} bytes)")
    lines.append("metadata:")
    for name, md in d["metadata"].items():
        lines.append(f"  [{name}]")
        for k, v in md.items():
            v = v if len(v) <= 100 else v[:97] + "..."
            lines.append(f"    {k}: {v}")
    return "\n".join(lines)
