"""Crash-safe MCAP log of a run, in ROS 2 CDR encoding, cheap enough for every control step.

:class:`McapSink` writes one MCAP file per run (profile ``ros2``, schemas ``ros2msg``, messages
``cdr``), readable by ``mcap_ros2``, Foxglove and plain ``rerun RUN.mcap``. Channels:

======================== ================================= ===================================
topic                    schema                            content
======================== ================================= ===================================
``/robot_description``   ``std_msgs/msg/String``           URDF (:mod:`ftsmc.io.urdf`), once
``/joint_states``        ``sensor_msgs/msg/JointState``    slider, hinge: position, velocity,
                                                           effort (force on the cart, 0)
``/tf``                  ``tf2_msgs/msg/TFMessage``        world -> cart -> pole
``/controller/*``,       ``sensor_msgs/msg/JointState``    controller internals and the
``/model``                                                 model-vs-engine theta_ddot, grouped
                                                           per figure (:mod:`ftsmc.io.topics`)
``/events``              ``rcl_interfaces/msg/Log``        safety events, mode switches
``/metrics``             ``std_msgs/msg/String``           final metrics as JSON, once
======================== ================================= ===================================

Cart-pole topics (``/joint_states``, ``/tf``, ``/robot_description``) exist only for
cart-pendulum runs. Message ``log_time`` (and the header stamps) are the simulation time ``t``
in nanoseconds since ``t = 0``. Metadata records ``run``, ``config``, ``gains``,
``dependencies`` (written at start) and ``metrics``, ``run_end`` (at finish) say what ran and
how to run it again (``run.rerun_command``); the model XML is attached as ``model.xml``.

Cost and crash safety. ``log_row`` appends the row to a list (a fraction of a microsecond).
Once ``chunk_period_s`` (0.1 s) of simulation time or of wall time has passed, the queued
rows are encoded in a few vectorised numpy operations (:mod:`ftsmc.io.cdr`), compressed and
written as one chunk with its message indexes, and the file is flushed: about 2-3 us per row
in all, paid as one short pause per chunk. A run killed with SIGKILL loses at most the rows
of the chunk in progress (0.1 s); :func:`recover` turns such a file (no summary, maybe a
torn last record) into a valid one. ``finish`` writes the summary (statistics, chunk,
attachment and metadata indexes) that makes the file seekable.
"""

from __future__ import annotations

import collections
import datetime
import hashlib
import io
import itertools
import json
import math
import os
import struct
import time
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream, RecordBuilder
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
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import breakup_chunk

from . import RunInfo, json_dumps
from .cdr import (
    SCHEMAS,
    FixedLayout,
    concat,
    encode_log,
    encode_string,
    joint_state_layout,
    split_ns,
    tf_message_layout,
)
from .topics import (
    CART_POLE_FRAMES,
    EVENTS_TOPIC,
    METRICS_TOPIC,
    ROBOT_DESCRIPTION_TOPIC,
    TF_TOPIC,
    JointStateTopic,
    is_cart_pole,
    plan_topics,
)
from .urdf import cart_pole_urdf

__all__ = [
    "McapSink",
    "benchmark_log_cost",
    "format_info",
    "info",
    "recover",
]

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"
#: Event kinds logged at WARN level (the others are INFO); "aborted" is ERROR.
WARN_EVENTS = ("safety", "limit", "clamp", "stop", "fault")

# Message record: opcode, record length, channel id, sequence, log_time, publish_time.
_MSG_HDR = struct.Struct("<BQHIQQ")
_CHUNK_HDR = struct.Struct("<BQQQQI")
_MSG_INDEX_HDR = struct.Struct("<BQHI")
_HDR_DTYPE = np.dtype({"names": ["seq", "log", "pub"], "formats": ["<u4", "<u8", "<u8"],
                       "offsets": [0, 4, 12], "itemsize": 20})
_STAMP_DTYPE = np.dtype({"names": ["sec", "nanosec"], "formats": ["<i4", "<u4"],
                         "offsets": [0, 4], "itemsize": 8})


def _message_layout(channel_id: int, payload: FixedLayout) -> FixedLayout:
    """MCAP Message record around a fixed-layout payload (variable: seq, log/publish time)."""
    header = _MSG_HDR.pack(Opcode.MESSAGE, 22 + payload.size, channel_id, 0, 0, 0)
    fields = {"seq": (11, "<I", 0), "log_time": (15, "<Q", 0), "publish_time": (23, "<Q", 0)}
    fields.update(payload.shifted("", _MSG_HDR.size))
    return FixedLayout(header + payload.template, fields)


def _message_record(channel_id: int, seq: int, log_time: int, data: bytes) -> bytes:
    return _MSG_HDR.pack(Opcode.MESSAGE, 22 + len(data), channel_id, seq, log_time, log_time) + data


def _record(builder_fn) -> bytes:
    b = RecordBuilder()
    builder_fn(b)
    return b.end()


class _RowEncoder:
    """Encodes blocks of rows into the MCAP Message records of every per-step topic.

    One control step produces one message on each JointState topic and on ``/tf``; their
    records are laid end to end as one fixed-layout "row" (:func:`ftsmc.io.cdr.concat`), so a
    block of ``n`` steps is one structured numpy array of ``n`` rows.
    """

    def __init__(
        self,
        fields: Sequence[str],
        topics: Sequence[JointStateTopic],
        channel_of: Mapping[str, int],
        pivot_offset_m: Sequence[float] | None,
    ):
        col = {f: i for i, f in enumerate(fields)}
        self.n_fields = len(fields)
        consts: list[float] = []

        def source_index(src) -> int:
            if isinstance(src, str):
                if src in col:
                    return col[src]
                src = math.nan
            for i, c in enumerate(consts):  # NaN == NaN here on purpose
                if c == src or (math.isnan(c) and math.isnan(src)):
                    return self.n_fields + i
            consts.append(float(src))
            return self.n_fields + len(consts) - 1

        parts: list[tuple[str, FixedLayout]] = []
        self.messages: list[tuple[str, int]] = []  # (field prefix, channel id)
        self.stamps: list[str] = []  # prefixes of every (sec, nanosec) pair
        self.arrays: list[tuple[str, np.ndarray]] = []  # (field name, source columns)
        for k, topic in enumerate(topics):
            arrays = topic.arrays()
            layout = joint_state_layout(
                topic.names, velocity="velocity" in arrays, effort="effort" in arrays
            )
            p = f"m{k}."
            parts.append((p, _message_layout(channel_of[topic.topic], layout)))
            self.messages.append((p, channel_of[topic.topic]))
            self.stamps.append(p)
            for name, sources in arrays.items():
                self.arrays.append((p + name, np.array([source_index(s) for s in sources])))
        self.tf_prefix = None
        if pivot_offset_m is not None:
            p = "tf."
            tf = tf_message_layout(CART_POLE_FRAMES)
            parts.append((p, _message_layout(channel_of[TF_TOPIC], tf)))
            self.messages.append((p, channel_of[TF_TOPIC]))
            self.stamps += [p + "0.", p + "1."]
            self.tf_prefix = p
            self.x_col = col["x"]
            self.theta_col = col["theta"]
        layout = concat(parts)
        if self.tf_prefix is not None:
            # Constant parts of the transforms go into the template once.
            layout = FixedLayout(
                layout.encode(
                    **{
                        "tf.0.rotation": (0.0, 0.0, 0.0, 1.0),
                        "tf.1.translation": tuple(float(v) for v in pivot_offset_m),
                    }
                ),
                layout.fields,
            )
        self.layout = layout
        self.consts = np.array(consts, dtype=np.float64)
        self.row_size = layout.size
        # Byte offset of each message inside a row, for the message indexes.
        self.offsets = {ch: layout.fields[p + "seq"][0] - 11 for p, ch in self.messages}
        # The encoder writes only these fields: adjacent ones merged into raw bytes (record
        # sequence + log time + publish time: 20 bytes; stamp sec + nanosec: 8 bytes), so a
        # block costs a few dozen numpy assignments whatever its length.
        f = layout.fields
        spec = [(p + "hdr", "V20", f[p + "seq"][0]) for p, _ in self.messages]
        spec += [(p + "stamp", "V8", f[p + "sec"][0]) for p in self.stamps]
        spec += [(name, ("<f8", (len(cols),)), f[name][0]) for name, cols in self.arrays]
        if self.tf_prefix is not None:
            rot = f["tf.1.rotation"][0]
            spec += [("tf.x", "<f8", f["tf.0.translation"][0]), ("tf.qy", "<f8", rot + 8),
                     ("tf.qw", "<f8", rot + 24)]
        names, formats, offs = zip(*spec, strict=True)
        self._dtype = np.dtype(
            {"names": names, "formats": formats, "offsets": offs, "itemsize": self.row_size}
        )
        self._template = np.frombuffer(layout.template, np.uint8)
        self._block = np.empty(0, self._dtype)

    def encode(self, rows: np.ndarray, seq0: int) -> tuple[np.ndarray, np.ndarray]:
        """Encode ``rows`` (shape ``(n, n_fields)``); returns (records, log times [ns]).

        The records are a view of a buffer that the next call overwrites.
        """
        n = rows.shape[0]
        if self._block.shape[0] < n:
            # Constant bytes are written once, here; encode only ever overwrites the
            # variable fields, so the block is reused from one chunk to the next.
            cap = max(n, 2 * self._block.shape[0])
            self._block = np.tile(self._template, cap).view(self._dtype)
        out = self._block[:n]
        t_ns = np.rint(rows[:, 0] * 1e9).astype(np.int64)
        if n and t_ns.min() < 0:
            raise ValueError(f"row time t must be >= 0 s, got {rows[:, 0].min()!r}")
        hdr = np.empty(n, _HDR_DTYPE)
        hdr["seq"] = (seq0 + np.arange(n)) & 0xFFFFFFFF
        hdr["log"] = t_ns
        hdr["pub"] = t_ns
        stamp = np.empty(n, _STAMP_DTYPE)
        stamp["sec"], stamp["nanosec"] = split_ns(t_ns)
        hdr_v, stamp_v = hdr.view("V20"), stamp.view("V8")
        for p, _ in self.messages:
            out[p + "hdr"] = hdr_v
        for p in self.stamps:
            out[p + "stamp"] = stamp_v
        data = np.empty((n, self.n_fields + len(self.consts)))
        data[:, : self.n_fields] = rows
        data[:, self.n_fields :] = self.consts
        for name, cols in self.arrays:
            out[name] = data[:, cols]
        if self.tf_prefix is not None:
            out["tf.x"] = rows[:, self.x_col]
            half = 0.5 * rows[:, self.theta_col]
            out["tf.qy"] = -np.sin(half)
            out["tf.qw"] = np.cos(half)
        return out, t_ns


class McapSink:
    """:class:`~ftsmc.io.RunSink` that writes a crash-safe MCAP log (see module docstring).

    Parameters
    ----------
    path : str or Path
        Output file; its folder is created. An existing file is replaced.
    chunk_period_s : float
        The rows are encoded, compressed and written as one chunk once this much simulation
        time or wall time has passed since the last chunk [s]: what a SIGKILL can lose.
        Each chunk costs a pause of the calling loop of about 2-3 us per row it holds
        (0.2-0.3 ms for 0.1 s at 1 kHz); longer chunks compress a little better.
    compression : {"lz4", "zstd", "none"}
        Chunk compression: lz4 (default, the fastest: about 0.5 us per row, files of about
        250 bytes per control step of the typical field list), zstd in its fast mode (level
        -1, with its frame checksum; about 1 us per row, 30 % smaller files) or none (with
        the chunk CRC; 5 times larger files).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        chunk_period_s: float = 0.1,
        compression: str = "lz4",
    ):
        if not (isinstance(chunk_period_s, (int, float)) and 0 < chunk_period_s <= 1.0):
            raise ValueError(f"chunk_period_s must satisfy 0 < chunk_period_s <= 1 s, got "
                             f"{chunk_period_s!r}")
        if compression not in ("zstd", "lz4", "none"):
            raise ValueError(f"compression must be 'zstd', 'lz4' or 'none', got {compression!r}")
        self.path = Path(path)
        self.chunk_period_s = float(chunk_period_s)
        self.compression = compression
        self._started = False
        self._finished = False
        self._last_row_t = 0.0
        self.rows_logged = 0

    @property
    def last_t_s(self) -> float:
        """Time of the newest row logged so far [s] (0 before the first)."""
        rows = getattr(self, "_rows", None)
        return float(rows[-1][0]) if rows else self._last_row_t

    # ------------------------------------------------------------------ RunSink
    def start(self, fields: Sequence[str], run_info: RunInfo) -> None:
        """Open the file and write header, schemas, channels, attachment, metadata and the
        URDF, so that even a log killed right away says what ran."""
        if self._started:
            raise RuntimeError(f"McapSink({str(self.path)!r}) was already started")
        if run_info is None:
            run_info = RunInfo.from_environment("unnamed")
        self.fields = tuple(fields)
        self.run_info = run_info
        cart = is_cart_pole(self.fields) and run_info.geometry is not None
        self.topics = plan_topics(self.fields)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in finish()
        self._pos = 0
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = collections.Counter()
        self._t_min: int | None = None
        self._t_max = 0
        self._seq = 0
        self._events_seq = 0
        self._aborted: str | None = None
        self._wall_start = time.monotonic()
        self._compressor = _compressor(self.compression)

        self._write(MAGIC)
        self._write(_record(Header(PROFILE, _library()).write))
        # Schemas and channels go outside chunks (as the C++ and Go writers do), so a reader of
        # a truncated file knows every channel before the first message.
        self._schemas: dict[str, Schema] = {}
        self._channels: dict[str, Channel] = {}
        planned = [(t.topic, "sensor_msgs/msg/JointState") for t in self.topics]
        if cart:
            planned = [
                (ROBOT_DESCRIPTION_TOPIC, "std_msgs/msg/String"),
                *planned[:1],
                (TF_TOPIC, "tf2_msgs/msg/TFMessage"),
                *planned[1:],
            ]
        planned += [
            (EVENTS_TOPIC, "rcl_interfaces/msg/Log"),
            (METRICS_TOPIC, "std_msgs/msg/String"),
        ]
        for topic, schema_name in planned:
            self._channel(topic, schema_name)

        self._encoder = _RowEncoder(
            self.fields,
            self.topics,
            {t: c.id for t, c in self._channels.items()},
            run_info.geometry.pivot_offset_m if cart else None,
        )
        if run_info.model_xml is not None:
            self._attachment("model.xml", "application/xml", run_info.model_xml.encode())
        for name, data in _start_metadata(self.fields, self.topics, run_info).items():
            self._metadata(name, data)
        if cart:
            urdf = cart_pole_urdf(run_info.geometry)
            self._attachment("cart_pendulum.urdf", "application/xml", urdf.encode())
            self._write_messages([(ROBOT_DESCRIPTION_TOPIC, 0, encode_string(urdf))])
        self._file.flush()

        self._rows: list[tuple] = []
        self._events: list[tuple[float, str, str]] = []
        self._n_fields = len(self.fields)
        self._next_chunk_t = -math.inf
        self._next_chunk_wall = -math.inf
        self._started = True

    def log_row(self, row: Sequence[float]) -> None:
        """Log one control step.

        Costs a tuple copy and a list append, plus, once per ``chunk_period_s`` of
        simulation or wall time, encoding, compressing and writing the chunk of rows queued
        since (see the class docstring).
        """
        if len(row) != self._n_fields:
            raise ValueError(
                f"row has {len(row)} values but {self._n_fields} fields were started"
            )
        self._rows.append(tuple(row))
        t = row[0]
        if t >= self._next_chunk_t or time.monotonic() >= self._next_chunk_wall:
            # Written on this thread, in one pass: a writer thread would gain nothing in
            # CPython, as its GIL-holding stretches stall the loop and the loop's keeps the
            # writer waiting up to the interpreter's switch interval (5 ms) each time it
            # gives the GIL back (tried; it ends up slower and less predictable).
            self._next_chunk_t = t + self.chunk_period_s
            self._next_chunk_wall = time.monotonic() + self.chunk_period_s
            self._flush()

    def log_event(self, t_s: float, kind: str, detail: str) -> None:
        """Log an event; written with the next chunk on ``/events``."""
        if kind == "aborted":
            self._aborted = detail
        self._events.append((float(t_s), str(kind), str(detail)))

    def finish(self, metrics: Mapping[str, float]) -> None:
        """Write the remaining rows, the metrics and the summary, and close the file.

        Idempotent; a sink that was never started does nothing.
        """
        if not self._started or self._finished:
            return
        self._finished = True
        try:
            self._flush()
            t_end = int(round(self.last_t_s * 1e9))
            clean = {str(k): float(v) for k, v in metrics.items()}
            self._write_messages(
                [(METRICS_TOPIC, t_end, encode_string(json.dumps(clean, sort_keys=True)))]
            )
            self._metadata("metrics", {k: repr(v) for k, v in clean.items()})
            status = "completed" if self._aborted is None else f"aborted: {self._aborted}"
            self._metadata(
                "run_end",
                {
                    "status": status,
                    "rows": str(self.rows_logged),
                    "last_t_s": repr(self.last_t_s),
                    "wall_time_s": f"{time.monotonic() - self._wall_start:.3f}",
                },
            )
            self._write_summary()
        finally:
            self._file.close()

    def __enter__(self) -> McapSink:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is not None and self._started and not self._finished:
            self.log_event(self.last_t_s, "aborted", f"{exc_type.__name__}: {exc}")
        self.finish({})

    # ------------------------------------------------------------------ chunks
    def _flush(self) -> None:
        """Encode the queued rows and events into one chunk, write it and flush the file
        (into the OS page cache, which a SIGKILL of this process does not lose)."""
        items, self._rows = self._rows, []
        events, self._events = self._events, []
        if not items and not events:
            return
        n = len(items)
        rows = np.fromiter(
            itertools.chain.from_iterable(items), np.float64, count=n * self._n_fields
        ).reshape(n, self._n_fields)
        if n:
            self._last_row_t = float(rows[-1, 0])
        enc = self._encoder
        recs, t_ns = enc.encode(rows, self._seq)
        self._seq += n
        self.rows_logged += n
        data = memoryview(recs.view(np.uint8))
        R = enc.row_size
        # Event records are spliced in between the rows by time, shifting later offsets.
        chan = self._channels[EVENTS_TOPIC].id
        spliced = []  # (row position, log time, record)
        for t_s, kind, detail in events:
            t_e = max(0, int(round(t_s * 1e9)))
            level = 40 if kind == "aborted" else 30 if kind.startswith(WARN_EVENTS) else 20
            rec = _message_record(chan, self._events_seq, t_e, encode_log(t_e, level, kind, detail))
            self._events_seq += 1
            spliced.append((int(np.searchsorted(t_ns, t_e, "right")), t_e, rec))
        spliced.sort(key=lambda e: e[0])
        index = {ch: (t_ns, np.arange(n, dtype=np.int64) * R + off)
                 for ch, off in enc.offsets.items()}
        if spliced:
            pieces, cursor, extra, ev_offsets = [], 0, 0, []
            shift = np.zeros(n, dtype=np.int64)
            for pos, _t, rec in spliced:
                pieces.append(data[cursor * R : pos * R])
                ev_offsets.append(pos * R + extra)
                pieces.append(rec)
                extra += len(rec)
                shift[pos:] += len(rec)
                cursor = pos
            pieces.append(data[cursor * R :])
            data = b"".join(pieces)
            for _t, off in index.values():
                off += shift
            index[chan] = (
                np.array([e[1] for e in spliced], dtype=np.int64),
                np.array(ev_offsets, dtype=np.int64),
            )
        self._write_chunk(data, index)
        self._file.flush()

    def _write_messages(self, messages: list[tuple[str, int, bytes]]) -> None:
        """A chunk of a few odd messages (URDF, metrics)."""
        pieces, index, offset = [], {}, 0
        for topic, t_ns, payload in messages:
            ch = self._channels[topic].id
            rec = _message_record(ch, 0, t_ns, payload)
            index[ch] = (np.array([t_ns]), np.array([offset]))
            pieces.append(rec)
            offset += len(rec)
        self._write_chunk(b"".join(pieces), index)

    def _write_chunk(
        self, data: bytes | memoryview, index: dict[int, tuple[np.ndarray, np.ndarray]]
    ) -> None:
        """One Chunk record and its MessageIndex records, in a single write."""
        times = [t for t, _ in index.values() if len(t)]
        t0 = int(min(t.min() for t in times))
        t1 = int(max(t.max() for t in times))
        compressed = self._compressor(data)
        comp_name = "" if self.compression == "none" else self.compression
        body_len = 8 + 8 + 8 + 4 + 4 + len(comp_name) + 8 + len(compressed)
        pieces = [
            # 0 = "no CRC": zstd frames carry their own checksum, and for lz4 the CRC would
            # cost more than the compression saves (a torn chunk is caught by its length).
            _CHUNK_HDR.pack(Opcode.CHUNK, body_len, t0, t1, len(data),
                            zlib.crc32(data) if self.compression == "none" else 0)
            + struct.pack("<I", len(comp_name))
            + comp_name.encode()
            + struct.pack("<Q", len(compressed)),
            compressed,
        ]
        chunk_start = self._pos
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
            self._counts[ch] += len(t)
        self._write(b"".join(pieces))
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=t0,
                message_end_time=t1,
                chunk_start_offset=chunk_start,
                chunk_length=chunk_len,
                message_index_offsets=offsets,
                message_index_length=pos - chunk_start - chunk_len,
                compression=comp_name,
                compressed_size=len(compressed),
                uncompressed_size=len(data),
            )
        )
        self._t_min = t0 if self._t_min is None else min(self._t_min, t0)
        self._t_max = max(self._t_max, t1)

    # ------------------------------------------------------------------ records
    def _write(self, data: bytes) -> None:
        self._file.write(data)
        self._pos += len(data)

    def _channel(self, topic: str, schema_name: str) -> None:
        schema = self._schemas.get(schema_name)
        if schema is None:
            schema = Schema(len(self._schemas) + 1, SCHEMAS[schema_name].encode(), "ros2msg",
                            schema_name)
            self._schemas[schema_name] = schema
            self._write(_record(schema.write))
        channel = Channel(len(self._channels) + 1, topic, "cdr", {}, schema.id)
        self._channels[topic] = channel
        self._write(_record(channel.write))

    def _attachment(self, name: str, media_type: str, data: bytes) -> None:
        rec = _record(Attachment(0, 0, name, media_type, data).write)
        self._attachment_indexes.append(
            AttachmentIndex(self._pos, len(rec), 0, 0, len(data), name, media_type)
        )
        self._write(rec)

    def _metadata(self, name: str, data: Mapping[str, str]) -> None:
        rec = _record(Metadata(name, dict(data)).write)
        self._metadata_indexes.append(MetadataIndex(self._pos, len(rec), name))
        self._write(rec)

    def _write_summary(self) -> None:
        self._write(_record(DataEnd(0).write))
        summary_start = self._pos
        groups: list[tuple[Opcode, list]] = [
            (Opcode.SCHEMA, list(self._schemas.values())),
            (Opcode.CHANNEL, list(self._channels.values())),
            (
                Opcode.STATISTICS,
                [
                    Statistics(
                        attachment_count=len(self._attachment_indexes),
                        channel_count=len(self._channels),
                        channel_message_counts=dict(self._counts),
                        chunk_count=len(self._chunk_indexes),
                        message_count=sum(self._counts.values()),
                        message_end_time=self._t_max,
                        message_start_time=self._t_min or 0,
                        metadata_count=len(self._metadata_indexes),
                        schema_count=len(self._schemas),
                    )
                ],
            ),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        builder = RecordBuilder()
        offsets = []
        for opcode, records in groups:
            start = builder.count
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
        self._write(summary)
        self._write(_record(Footer(summary_start, summary_offset_start, crc).write))
        self._write(MAGIC)


def _library() -> str:
    import importlib.metadata as md  # noqa: PLC0415

    try:
        version = md.version("ftsmc")
    except md.PackageNotFoundError:
        version = "unknown"
    return f"ftsmc {version} (ftsmc.io.mcap_log)"


def _compressor(name: str):
    if name == "zstd":
        import zstandard  # noqa: PLC0415 - optional dependency of mcap

        return zstandard.ZstdCompressor(level=-1, write_checksum=True).compress
    if name == "lz4":
        import lz4.frame  # noqa: PLC0415

        return lz4.frame.compress
    return bytes


def _start_metadata(
    fields: Sequence[str], topics: Sequence[JointStateTopic], info: RunInfo
) -> dict[str, dict[str, str]]:
    xml_hash = (
        hashlib.sha256(info.model_xml.encode()).hexdigest() if info.model_xml is not None else ""
    )
    run = {
        "scenario": info.scenario,
        "seed": "" if info.seed is None else str(info.seed),
        "rerun_command": info.rerun_command,
        "package_version": info.package_version,
        "git_commit": info.git_commit,
        "model_xml_sha256": xml_hash,
        "fields": json.dumps(list(fields)),
        "topics": json.dumps({t.topic: list(t.names) for t in topics}),
        "mode_names": json.dumps({str(k): v for k, v in info.mode_names.items()}),
        "geometry": json_dumps(info.geometry),
        "control_period_s": "" if info.control_period_s is None else repr(info.control_period_s),
        "time_base": "log_time and header stamps = simulation time t in ns since t = 0",
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    gains = {"json": json_dumps(info.gains)}
    gains.update({str(k): json_dumps(v) for k, v in info.gains.items()})
    return {
        "run": run,
        "config": {"json": json_dumps(info.config)},
        "gains": gains,
        "dependencies": {str(k): str(v) for k, v in info.dependencies.items()},
    }


# ---------------------------------------------------------------------- reading
def _scan_records(stream) -> tuple[list, str]:
    """Every complete top-level record of an MCAP stream, and why scanning stopped.

    Tolerates a torn tail: a record whose declared length runs past the end of the data, or
    a chunk whose content fails to decompress or to match its CRC, ends the scan.
    """
    head = stream.read(len(MAGIC))
    if head != MAGIC:
        raise ValueError(f"not an MCAP file (magic {head!r})")
    out = []
    while True:
        prefix = stream.read(9)
        if len(prefix) == 0:
            return out, "end of data without footer"
        if len(prefix) < 9:
            return out, "torn record header"
        opcode, length = struct.unpack("<BQ", prefix)
        body = stream.read(length)
        if len(body) < length:
            return out, f"torn record (opcode 0x{opcode:02x}, {len(body)} of {length} bytes)"
        if opcode == Opcode.FOOTER:
            return out, "footer"
        out.append((opcode, body))


def _parse(opcode: int, body: bytes):
    rs = ReadDataStream(io.BytesIO(body))
    cls = {
        Opcode.HEADER: Header,
        Opcode.SCHEMA: Schema,
        Opcode.CHANNEL: Channel,
        Opcode.CHUNK: Chunk,
        Opcode.ATTACHMENT: Attachment,
        Opcode.METADATA: Metadata,
        Opcode.STATISTICS: Statistics,
    }.get(opcode)
    if opcode == Opcode.MESSAGE:
        return Message.read(rs, len(body))
    return cls.read(rs) if cls is not None else None


def _iter_content(path: str | os.PathLike):
    """Header, schemas, channels, messages, attachments, metadata of a (maybe torn) file,
    in file order; yields ``(record, None)`` and finally ``(None, stop_reason)``."""
    with open(path, "rb") as f:
        records, reason = _scan_records(f)
    for opcode, body in records:
        if opcode == Opcode.CHUNK:
            try:
                inner = breakup_chunk(_parse(opcode, body), validate_crc=True)
            except Exception as e:  # noqa: BLE001 - a damaged chunk ends the good data
                yield None, f"damaged chunk ({type(e).__name__}: {e})"
                return
            for rec in inner:
                yield rec, None
        elif opcode in (
            Opcode.HEADER,
            Opcode.SCHEMA,
            Opcode.CHANNEL,
            Opcode.MESSAGE,
            Opcode.ATTACHMENT,
            Opcode.METADATA,
        ):
            yield _parse(opcode, body), None
        elif opcode == Opcode.DATA_END:
            break
    yield None, reason


def recover(in_path: str | os.PathLike, out_path: str | os.PathLike) -> int:
    """Rewrite a truncated or unfinished MCAP file as a valid, indexed one.

    Keeps every schema, channel, attachment, metadata record and every message of every
    complete chunk; drops a torn last record. Adds a ``recovery`` metadata record saying what
    was dropped. ``ftsmc log recover IN OUT``.

    Returns
    -------
    int
        Number of messages kept.
    """
    from mcap.writer import CompressionType, Writer  # noqa: PLC0415

    kept = 0
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    schemas: dict[int, Schema] = {}
    reason = ""
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    with open(out_path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=1 << 20)
        started = False
        for rec, why in _iter_content(in_path):
            if rec is None:
                reason = why
                continue
            if isinstance(rec, Header):
                w.start(rec.profile, rec.library)
                started = True
                continue
            if not started:
                w.start(PROFILE, _library())
                started = True
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
                schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                channel_ids[rec.id] = w.register_channel(
                    rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0),
                    rec.metadata,
                )
            elif isinstance(rec, Message):
                if rec.channel_id in channel_ids:
                    w.add_message(channel_ids[rec.channel_id], rec.log_time, rec.data,
                                  rec.publish_time, rec.sequence)
                    kept += 1
            elif isinstance(rec, Attachment):
                w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type,
                                 rec.data)
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, rec.metadata)
        if not started:
            w.start(PROFILE, _library())
        w.add_metadata(
            "recovery",
            {"source": str(in_path), "stopped_at": reason, "messages_kept": str(kept)},
        )
        w.finish()
    return kept


def info(path: str | os.PathLike) -> dict[str, Any]:
    """Summary of an MCAP file, finished or not.

    Returns
    -------
    dict
        ``complete`` (footer and summary present), ``stopped_at`` (why reading stopped),
        ``profile``, ``library``, ``message_count``, ``chunk_count``, ``start_s``, ``end_s``,
        ``duration_s`` (from message log times), ``channels`` (``topic -> {"schema",
        "messages"}``), ``metadata`` (``name -> dict``), ``attachments`` (``name ->
        {"media_type", "bytes"}``).
    """
    fast = _info_from_summary(path)
    if fast is not None:
        return fast
    header = None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    counts: collections.Counter = collections.Counter()
    t_min, t_max = None, None
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, dict[str, Any]] = {}
    chunks = 0
    reason = ""
    with open(path, "rb") as f:
        records, _ = _scan_records(f)
    chunks = sum(1 for op, _ in records if op == Opcode.CHUNK)
    for rec, why in _iter_content(path):
        if rec is None:
            reason = why
        elif isinstance(rec, Header):
            header = rec
        elif isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            counts[rec.channel_id] += 1
            t_min = rec.log_time if t_min is None else min(t_min, rec.log_time)
            t_max = rec.log_time if t_max is None else max(t_max, rec.log_time)
        elif isinstance(rec, Metadata):
            metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Attachment):
            attachments[rec.name] = {"media_type": rec.media_type, "bytes": len(rec.data)}
    return {
        "path": str(path),
        "complete": reason == "footer",
        "stopped_at": reason,
        "profile": header.profile if header else "",
        "library": header.library if header else "",
        "message_count": sum(counts.values()),
        "chunk_count": chunks,
        "start_s": None if t_min is None else t_min * 1e-9,
        "end_s": None if t_max is None else t_max * 1e-9,
        "duration_s": None if t_min is None else (t_max - t_min) * 1e-9,
        "channels": {
            c.topic: {
                "schema": schemas[c.schema_id].name if c.schema_id in schemas else "",
                "messages": counts[c.id],
            }
            for c in channels.values()
        },
        "metadata": metadata,
        "attachments": attachments,
    }


def _info_from_summary(path: str | os.PathLike) -> dict[str, Any] | None:
    """:func:`info` from the summary section of a finished file; None if there is none."""
    from mcap.exceptions import McapError  # noqa: PLC0415
    from mcap.reader import make_reader  # noqa: PLC0415

    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return None
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            attachments = {
                a.name: {"media_type": a.media_type, "bytes": len(a.data)}
                for a in reader.iter_attachments()
            }
    except (McapError, ValueError, struct.error, EOFError):
        return None
    st = summary.statistics
    empty = st.message_count == 0
    return {
        "path": str(path),
        "complete": True,
        "stopped_at": "footer",
        "profile": header.profile,
        "library": header.library,
        "message_count": st.message_count,
        "chunk_count": st.chunk_count,
        "start_s": None if empty else st.message_start_time * 1e-9,
        "end_s": None if empty else st.message_end_time * 1e-9,
        "duration_s": None if empty else (st.message_end_time - st.message_start_time) * 1e-9,
        "channels": {
            c.topic: {
                "schema": summary.schemas[c.schema_id].name if c.schema_id in summary.schemas
                else "",
                "messages": st.channel_message_counts.get(c.id, 0),
            }
            for c in summary.channels.values()
        },
        "metadata": metadata,
        "attachments": attachments,
    }


def format_info(path_or_info: str | os.PathLike | Mapping[str, Any]) -> str:
    """Printable summary of :func:`info` (``ftsmc log info FILE``)."""
    d = path_or_info if isinstance(path_or_info, Mapping) else info(path_or_info)
    dur = d["duration_s"]
    lines = [
        f"file:      {d['path']}",
        f"status:    {'complete' if d['complete'] else 'INCOMPLETE (' + d['stopped_at'] + ')'}",
        f"messages:  {d['message_count']} in {d['chunk_count']} chunks",
        "duration:  " + ("-" if dur is None else f"{dur:.3f} s ({d['start_s']:.3f} .. "
                                                 f"{d['end_s']:.3f} s)"),
        "channels:",
    ]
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


# ---------------------------------------------------------------------- benchmark
#: A typical cart-pole field list (what the runner logs for the adaptive FTSMC).
TYPICAL_FIELDS: tuple[str, ...] = (
    "t", "theta", "theta_dot", "x", "x_dot", "force_n", "u_raw", "ref", "ref_dot", "ref_ddot",
    "e1", "e2", "s", "sdot", "chi_hat", "phi_hat", "u_eq", "u_reach", "u_robust", "mode",
    "theta_ddot_model", "theta_ddot_engine", "lumped_disturbance",
)  # fmt: skip


def _pendulum_loop(
    n: int, log=None, dt: float = 1e-3, substeps: int = 1
) -> list[list[float]] | None:
    """A stand-in closed loop: a PD-stabilised reduced pendulum (Eq. 42) with its cart.

    Calls ``log(row)`` with a row of :data:`TYPICAL_FIELDS` every step; with ``log=None`` it
    returns the rows instead. ``substeps`` Euler substeps of the plant per control step make
    the loop as expensive as a real one.
    """
    from ..models import CartPoleParameters, ReducedPendulumModel  # noqa: PLC0415

    params = CartPoleParameters()
    f_b = ReducedPendulumModel(params).f_b
    m_l = params.pole_mass_kg * params.half_length_m
    M = params.total_mass_kg
    th, om, x, v = 0.3, 0.0, 0.0, 0.0
    rows: list[list[float]] = []
    out = rows.append if log is None else log
    sin, cos = math.sin, math.cos
    h = dt / substeps
    for k in range(n):
        t = k * dt
        f, b = f_b(th, om, t)
        u = max(-20.0, min(20.0, 6.0 * th + 0.8 * om))
        acc = f + b * u - 0.5 * om
        s = om + 5.0 * th
        out([t, th, om, x, v, u, u, 0.0, 0.0, 0.0, th, om, s, acc + 5.0 * om, 1.0, 0.5,
             u, 0.0, 0.0, 1.0, f + b * u, acc, acc - f - b * u])
        for _ in range(substeps):
            f, b = f_b(th, om, t)
            acc = f + b * u - 0.5 * om
            a_x = (u + m_l * (cos(th) * acc - om * om * sin(th))) / M
            th, om, x, v = th + h * om, om + h * acc, x + h * v, v + h * a_x
    return rows if log is None else None


def benchmark_log_cost(
    n: int = 20000,
    path: str | os.PathLike | None = None,
    substeps: int = 20,
    repeats: int = 3,
) -> dict[str, float]:
    """Cost of :meth:`McapSink.log_row` for ``n`` rows of :data:`TYPICAL_FIELDS`.

    Returns
    -------
    dict
        ``us_per_log_row``: mean time per ``log_row`` call [us], chunk writing included (a
        loop over precomputed rows with logging minus the same loop without);
        ``us_log_row_max``: the longest single call (one that writes a chunk) [us];
        ``loop_us_per_step`` and ``loop_us_per_step_logged``: wall time per step of a
        stand-in closed loop (a pendulum integrated in Python with ``substeps`` plant
        substeps per step, about as costly as the real loop) without and with an
        :class:`McapSink`, ``finish`` included [us], best of ``repeats``; ``slowdown``:
        their ratio minus one (the issue's budget: 0.30);
        ``us_per_row_generic_ros2``: the generic ``mcap_ros2`` writer for the same messages
        [us]; ``bytes_per_row``: file size per row; ``rows``.
    """
    import tempfile  # noqa: PLC0415

    rows = _pendulum_loop(n)
    tmp = tempfile.TemporaryDirectory()
    out = Path(path) if path is not None else Path(tmp.name) / "bench.mcap"
    info_ = RunInfo("benchmark", seed=0)
    sink = McapSink(out)
    sink.start(TYPICAL_FIELDS, info_)
    t0 = time.perf_counter()
    for _r in rows:
        pass
    t_empty = time.perf_counter() - t0
    log = sink.log_row
    t0 = time.perf_counter()
    for r in rows:
        log(r)
    t_log = time.perf_counter() - t0
    sink.finish({})
    size = out.stat().st_size
    sink = McapSink(out)
    sink.start(TYPICAL_FIELDS, info_)
    worst, clock = 0.0, time.perf_counter
    for r in rows:
        t0 = clock()
        sink.log_row(r)
        worst = max(worst, clock() - t0)
    sink.finish({})

    # Alternate plain and logged loops and keep the best of each: on a shared machine the
    # minimum is the least disturbed measurement.
    t_loop, t_loop_logged = math.inf, math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        _pendulum_loop(n, lambda row: None, substeps=substeps)
        t_loop = min(t_loop, time.perf_counter() - t0)
        sink = McapSink(out)
        sink.start(TYPICAL_FIELDS, info_)
        t0 = time.perf_counter()
        _pendulum_loop(n, sink.log_row, substeps=substeps)
        sink.finish({})
        t_loop_logged = min(t_loop_logged, time.perf_counter() - t0)

    # The generic encoder for the same per-step messages, on a sample of rows.
    from mcap_ros2.writer import Writer as Ros2Writer  # noqa: PLC0415
    m = min(n, 2000)
    buf = io.BytesIO()
    w = Ros2Writer(buf)
    schema = {name: w.register_msgdef(name, text) for name, text in SCHEMAS.items()}
    topics = plan_topics(TYPICAL_FIELDS)
    col = {f: i for i, f in enumerate(TYPICAL_FIELDS)}

    def val(r, s):
        return r[col[s]] if isinstance(s, str) else s

    t0 = time.perf_counter()
    for r in rows[:m]:
        ns = int(round(r[0] * 1e9))
        stamp = {"sec": ns // 10**9, "nanosec": ns % 10**9}
        for tp in topics:
            msg = {"header": {"stamp": stamp, "frame_id": ""}, "name": list(tp.names)}
            for k, srcs in tp.arrays().items():
                msg[k] = [val(r, s) for s in srcs]
            w.write_message(tp.topic, schema["sensor_msgs/msg/JointState"], msg, log_time=ns)
        th = r[col["theta"]]
        tf = {
            "transforms": [
                {"header": {"stamp": stamp, "frame_id": "world"}, "child_frame_id": "cart",
                 "transform": {"translation": {"x": r[col["x"]], "y": 0.0, "z": 0.0},
                               "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}},
                {"header": {"stamp": stamp, "frame_id": "cart"}, "child_frame_id": "pole",
                 "transform": {"translation": {"x": 0.0, "y": 0.0, "z": 0.0},
                               "rotation": {"x": 0.0, "y": -math.sin(th / 2), "z": 0.0,
                                            "w": math.cos(th / 2)}}},
            ]
        }
        w.write_message(TF_TOPIC, schema["tf2_msgs/msg/TFMessage"], tf, log_time=ns)
    t_generic = time.perf_counter() - t0
    w.finish()
    tmp.cleanup()
    return {
        "rows": float(n),
        "us_per_log_row": (t_log - t_empty) / n * 1e6,
        "us_log_row_max": worst * 1e6,
        "loop_us_per_step": t_loop / n * 1e6,
        "loop_us_per_step_logged": t_loop_logged / n * 1e6,
        "slowdown": t_loop_logged / t_loop - 1.0,
        "us_per_row_generic_ros2": t_generic / m * 1e6,
        "bytes_per_row": size / n,
    }
