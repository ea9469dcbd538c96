"""Crash-safe MCAP log of a run, in ROS 2 CDR encoding, cheap enough for every control step.

:class:`McapSink` writes one MCAP file per run (profile ``ros2``, schemas ``ros2msg``, messages
``cdr``), readable by ``mcap_ros2``, rosbags, Foxglove and plain ``rerun RUN.mcap``. Channels:

======================== ================================= ===================================
topic                    schema                            content
======================== ================================= ===================================
``/robot_description``   ``std_msgs/msg/String``           URDF (:mod:`ftsmc.io.urdf`), once
``/joint_states``        ``sensor_msgs/msg/JointState``    slider, hinge: position, velocity,
                                                           effort (force on the cart, 0)
``/tf``                  ``tf2_msgs/msg/TFMessage``        world -> cart -> pole
``/controller``          ``sensor_msgs/msg/JointState``    every field but ``t``, named
``/controller/state``    ``ftsmc_msgs/msg/ControllerState`` the same, one named field each
``/events``              ``rcl_interfaces/msg/Log``        safety events, mode switches
``/metrics``             ``std_msgs/msg/String``           final metrics as JSON, once
======================== ================================= ===================================

Cart-pole topics (``/joint_states``, ``/tf``, ``/robot_description``) exist only for
cart-pendulum runs. Every channel's metadata holds the ``offered_qos_profiles`` rosbag2 writes.
Message ``log_time`` (and the header stamps) are the simulation time ``t`` in nanoseconds,
since ``t = 0`` (``time_base="sim"``) or since the Unix epoch with ``t = 0`` at the wall-clock
start of the run (``time_base="wall"``, the start in metadata ``run.start_time_ns``).
Metadata records ``run``, ``config``, ``gains``, ``dependencies`` (written at start) and
``metrics``, ``run_end`` (at finish) say what ran and how to run it again
(``run.rerun_command``); the model XML is attached as ``model.xml``.

Cost and crash safety. ``log_row`` appends the row to a list (a fraction of a microsecond).
Once ``chunk_period_s`` (0.1 s) of simulation time or of wall time has passed (or the rows fill
:data:`CHUNK_BYTES`, 1 MiB), the queued rows are written as one chunk, with its CRC-32 and its
message indexes, and the file is flushed: a run killed with SIGKILL loses at most the rows of
the chunk in progress (0.1 s). ``log_rows`` takes a block of rows as one array (the
closed-loop runner's way: one call per block of up to 1 s of simulation time and at most 0.1 s
of wall time, no call per row) and writes it at once as one chunk a 0.1 s cell of simulation
time; a SIGKILL then loses at most the block in progress and the one being written.

A block's chunks are built in C (:mod:`ftsmc.io.chunk_builder`: about 1.5 us a row of the
typical cart-pole fields, lz4 and both CRCs included) on a writer thread
(:mod:`ftsmc.io.chunk_writer`), so that the native loop goes on meanwhile. The rows of
``log_row``, and every chunk without a C compiler (or with zstd), are encoded in a few
vectorised numpy operations (:mod:`ftsmc.io.mcap_rows`) on the caller's thread: the same
bytes, at about the same cost per row, but holding the interpreter.
:func:`~ftsmc.io.mcap_recover.recover` turns a killed run's file into a valid one. ``finish``
writes the summary (statistics, chunk, attachment and metadata indexes) that makes the file
seekable; with ``compact=True`` it then merges the chunks into chunks of at most
:data:`CHUNK_BYTES`, so one damaged byte of a finished log costs at most one chunk too.
Reading, checking and repairing logs live in :mod:`ftsmc.io.mcap_scan`,
:mod:`ftsmc.io.mcap_info` and :mod:`ftsmc.io.mcap_recover`.
"""

from __future__ import annotations

import datetime
import itertools
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ftsmc.envs.signals import signals_deferred

from . import RunInfo
from .cdr import encode_log, encode_string
from .chunk_writer import WriterThread
from .mcap_file import McapFile
from .mcap_info import format_info, info
from .mcap_metadata import start_metadata
from .mcap_recover import recover
from .mcap_rows import (
    message_record,
    prepend_records,
    row_time_error,
    splice_records,
)
from .sink_layout import sink_layout, urdf_of
from .topics import (
    EVENTS_TOPIC,
    METRICS_TOPIC,
    ROBOT_DESCRIPTION_TOPIC,
    is_cart_pole,
)

__all__ = ["McapSink", "format_info", "info", "recover"]

#: Event kinds logged at WARN level (the others are INFO); "aborted" is ERROR.
WARN_EVENTS = ("safety", "limit", "clamp", "stop", "fault")
TIME_BASES = ("sim", "wall")

#: Most uncompressed bytes of rows a chunk holds [bytes], while the log is written and after
#: :meth:`McapSink.finish` compacts it: 1 MiB, the ``mcap`` package writer's default
#: ``chunk_size`` (about 0.9 s of a cart-pole run at 1 kHz). One damaged byte costs at most one
#: chunk: at most about 4 % of a 20 s log's messages, 0.7 % of a 120 s one's.
CHUNK_BYTES = 1 << 20
#: The earlier name of :data:`CHUNK_BYTES` (the size compaction merges chunks up to).
COMPACT_CHUNK_BYTES = CHUNK_BYTES
#: The longest block of rows :meth:`McapSink.log_rows` asks for [s of simulation time].
BLOCK_PERIOD_S = 1.0
#: Every this many chunks of rows repeat the schemas and channels (once a second at 0.1 s
#: chunks): a killed run's log has no summary, and its first chunk is not their only copy.
DEFINITIONS_EVERY_CHUNKS = 10



class McapSink:
    """:class:`~ftsmc.io.RunSink` that writes a crash-safe MCAP log (see module docstring).

    Parameters
    ----------
    path : str or Path
        Output file; its folder is created. An existing file is replaced.
    chunk_period_s : float
        The rows are encoded, compressed and written as one chunk once this much simulation
        time or wall time has passed since the last chunk [s], or once they fill
        :data:`CHUNK_BYTES` uncompressed: what a SIGKILL can lose.
        A chunk of :meth:`log_row`'s rows costs a pause of the calling loop of about 1.3 us
        per row it holds (0.13 ms for 0.1 s at 1 kHz); the blocks of :meth:`log_rows` are
        built on the writer thread (``native_chunks``). Longer chunks compress a little
        better.
    compression : {"lz4", "zstd", "none"}
        Chunk compression: lz4 (default, the fastest: about 0.5 us per row), zstd in its fast
        mode (level -1; about 1 us per row, 30 % smaller files) or none (5 times larger).
    log_rate_hz : float, optional
        Log at most one row per ``1 / log_rate_hz`` of simulation time (the first row of each
        period; ``t = 0`` is always logged); None logs every row. Events are never dropped.
    time_base : {"sim", "wall"}
        Message times since ``t = 0`` (``"sim"``) or since the Unix epoch, ``t = 0`` at the
        wall-clock time :meth:`start` ran (``"wall"``; ROS 2 tools then show the real date).
    compact : bool
        Once the summary is written, rewrite the finished file with its 0.1 s chunks merged
        into chunks of at most :data:`CHUNK_BYTES` (1 MiB uncompressed, about 0.9 s at 1 kHz;
        without decoding a message; written to a temporary file and renamed over the log),
        the first chunk (schemas, channels and the URDF on ``/robot_description``) kept on
        its own. Why: Rerun's importer turns every MCAP chunk into one Rerun chunk per entity
        and its viewer ingests at least one of those a frame, so fewer chunks mean fewer
        frames until plain ``rerun RUN.mcap`` has the whole log and draws the model
        (``docs/logging.md``, "Compaction"), while chunks of bounded size keep the loss from
        one damaged byte at one chunk. A run killed while compacting keeps its uncompacted,
        finished log. Costs about 1.5 us per logged row at finish (a one-off pause after the
        loop; docs/logging.md); ``ftsmc run`` turns it on (:func:`ftsmc.io.make_sink`).
    controller_state : bool
        Also log ``/controller/state`` (every field as a named field of its own message type,
        for Foxglove, rosbags and ``ros2 bag``).
    chunk_crc : bool
        Write the CRC-32 of every chunk (the MCAP spec's ``uncompressed_crc``; what lets
        ``ftsmc log info`` and ``recover`` tell an intact chunk from a damaged one). False
        only to measure what it costs (``ftsmc bench``).
    native_chunks : bool
        Build the chunks of :meth:`log_rows`'s blocks in C on a writer thread
        (:mod:`ftsmc.io.chunk_builder`; lz4 or no compression, where a C compiler, ``liblz4``
        and ``libz`` are there). False: numpy on the caller's thread, the same bytes (what
        runs where the C path cannot; :attr:`chunk_builder_reason` says why).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        chunk_period_s: float = 0.1,
        compression: str = "lz4",
        log_rate_hz: float | None = None,
        time_base: str = "sim",
        controller_state: bool = True,
        compact: bool = False,
        chunk_crc: bool = True,
        native_chunks: bool = True,
    ):
        from ftsmc.errors import ConfigError  # noqa: PLC0415

        if not (isinstance(chunk_period_s, (int, float)) and 0 < chunk_period_s <= 1.0):
            raise ConfigError("chunk_period_s", "0 < chunk_period_s <= 1 s", chunk_period_s)
        if compression not in ("zstd", "lz4", "none"):
            raise ConfigError("compression", "'zstd', 'lz4' or 'none'", compression)
        if log_rate_hz is not None and not (
            isinstance(log_rate_hz, (int, float)) and not isinstance(log_rate_hz, bool)
            and math.isfinite(log_rate_hz) and 0 < log_rate_hz <= 1e6
        ):
            raise ConfigError("log_rate_hz", "0 < log_rate_hz <= 1e6 Hz", log_rate_hz)
        if time_base not in TIME_BASES:
            raise ConfigError("time_base", "'sim' or 'wall'", time_base)
        self.path = Path(path)
        self.chunk_period_s = float(chunk_period_s)
        self.compression = compression
        self.log_rate_hz = None if log_rate_hz is None else float(log_rate_hz)
        self.time_base = time_base
        self.chunk_crc = bool(chunk_crc)
        self.native_chunks = bool(native_chunks)
        self.controller_state = bool(controller_state)
        self.compact = bool(compact)
        self._started = False
        self._finished = False
        self._last_row_t = 0.0
        self.rows_logged = 0

    @property
    def last_t_s(self) -> float:
        """Time of the newest row logged so far [s] (0 before the first)."""
        rows = getattr(self, "_rows", None)
        if rows:
            return float(rows[-1][0])
        blocks = getattr(self, "_blocks", None)
        return float(blocks[-1][-1, 0]) if blocks else self._last_row_t

    @property
    def block_period_s(self) -> float:
        """The longest stretch of simulation time [s] a block given to :meth:`log_rows` may
        span: :data:`BLOCK_PERIOD_S` (1 s), written as chunks of ``chunk_period_s`` each.
        Why not one chunk a block: each block costs the loop its hand-over and the native
        loop's write-back, tens of microseconds, which at 0.1 s blocks made the log's cost
        half again as large (docs/performance.md, round twelve)."""
        return max(BLOCK_PERIOD_S, self.chunk_period_s)

    @property
    def block_wall_s(self) -> float:
        """The longest stretch of wall time [s] a block may span: the chunk period, so that
        a SIGKILL of a run slower than real time still loses at most about one chunk period
        (with the block being written)."""
        return self.chunk_period_s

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
        layout = sink_layout(self.fields, cart, run_info.geometry.pivot_offset_m if cart else None,
                             self._named_state(), self.compression, self.chunk_crc,
                             self.native_chunks)
        self.topics = list(layout.topics)
        self._open()
        # every schema's and channel's record, planned once a field list (.sink_layout)
        self._schemas, self._channels = layout.schemas, layout.channels
        self._definitions = layout.definitions
        self._encoder = layout.sink_encoder()
        built = layout.sink_builder()
        self._builder = None if isinstance(built, str) else built
        #: Why the chunks of rows are built in numpy (None: in C, :mod:`.chunk_builder`).
        self.chunk_builder_reason = built if isinstance(built, str) else None
        self._writer: WriterThread | None = None
        # Rows that fill a chunk of CHUNK_BYTES (events, a few a run, come on top).
        self._chunk_rows = max(1, CHUNK_BYTES // self._encoder.row_size)
        # Schemas and channels go into the first chunk, under its CRC (records outside chunks
        # have none), with the URDF; written and flushed now, so a reader of a file cut short
        # knows every channel before the first row.
        urdf = urdf_of(run_info.geometry) if cart else None
        first = [(ROBOT_DESCRIPTION_TOPIC, 0, encode_string(urdf))] if cart else []
        self._write_messages(first, prefix=self._definitions)
        if run_info.model_xml is not None:
            self._attachment("model.xml", "application/xml", run_info.model_xml.encode())
        metadata = start_metadata(self.fields, self.topics, run_info)
        metadata["run"].update(self._time_metadata())
        for name, data in metadata.items():
            self._metadata(name, data)
        if cart:
            self._attachment("cart_pendulum.urdf", "application/xml", urdf.encode())
        self._out.file.flush()
        self._rows: list[tuple] = []
        # Arrays from log_rows, older than the rows in _rows; _room: how many rows log_row may
        # queue before the chunk is full.
        self._blocks: list[np.ndarray] = []
        self._room = self._chunk_rows
        self._events: list[tuple[float, str, str]] = []
        self._n_fields = len(self.fields)
        self._next_chunk_t = -math.inf
        self._next_chunk_wall = -math.inf
        self._next_log_t = -math.inf
        self._started = True

    def _open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._written: list[tuple[str, tuple]] = []  # attachments and metadata, in order
        self._seq = 0
        self._events_seq = 0
        self._row_chunks = 0
        self._aborted: str | None = None
        self._wall_start = time.monotonic()
        # Whole microseconds: the origin prints exactly in metadata and in ROS 2 tools.
        self._offset_ns = (time.time_ns() // 1000 * 1000) if self.time_base == "wall" else 0
        file = open(self.path, "wb")  # noqa: SIM115 - closed in finish()
        self._out = McapFile(file, self.compression, self.chunk_crc, self._offset_ns)
        self._out.write_header()

    def _named_state(self) -> bool:
        return self.controller_state and len(self.fields) > 1

    def _time_metadata(self) -> dict[str, str]:
        if self.time_base == "wall":
            start = datetime.datetime.fromtimestamp(self._offset_ns / 1e9, datetime.UTC)
            base = ("log_time and header stamps = Unix time in ns; simulation time t = 0 at "
                    "start_time_ns")
            return {"time_base": base, "time_base_kind": "wall",
                    "start_time_ns": str(self._offset_ns),
                    "start_utc": start.isoformat(timespec="microseconds")}
        return {"time_base": "log_time and header stamps = simulation time t in ns since t = 0",
                "time_base_kind": "sim", "start_time_ns": "0"}

    def log_row(self, row: Sequence[float]) -> None:
        """Log one control step.

        Costs a tuple copy and a list append, plus, once per ``chunk_period_s`` of
        simulation or wall time, encoding, compressing and writing the chunk of rows queued
        since (see the class docstring). With ``log_rate_hz``, a row inside the current
        logging period is only checked and dropped.
        """
        if len(row) != self._n_fields:
            raise ValueError(
                f"row has {len(row)} values but {self._n_fields} fields were started"
            )
        t = row[0]
        if self.log_rate_hz is not None:
            if t + 1e-9 < self._next_log_t:  # 1 ns: the log's own time resolution
                return
            # The next period starts on the grid k / rate, so drift never accumulates.
            self._next_log_t = (math.floor(t * self.log_rate_hz + 1e-9) + 1) / self.log_rate_hz
        self._rows.append(tuple(row))
        if (t >= self._next_chunk_t or time.monotonic() >= self._next_chunk_wall
                or len(self._rows) >= self._room):
            # Written on this thread, in one pass: a writer thread would gain nothing in
            # CPython, as its GIL-holding stretches stall the loop and the loop's keeps the
            # writer waiting up to the interpreter's switch interval (5 ms) each time it
            # gives the GIL back (tried; it ends up slower and less predictable).
            self._next_chunk_t = t + self.chunk_period_s
            self._next_chunk_wall = time.monotonic() + self.chunk_period_s
            with signals_deferred():  # a chunk is written whole, or not begun
                self._flush()

    def log_rows(self, rows: np.ndarray) -> None:
        """Log a block of consecutive control steps, an array ``(n, len(fields))`` (what the
        closed-loop runner gives every :attr:`block_period_s` of simulation time or
        :attr:`block_wall_s` of wall time): the same messages as ``n`` calls of
        :meth:`log_row`, without a Python call per row. The block is copied.

        The block is written now, with the rows of :meth:`log_row` queued before it, as one
        chunk for each cell of the chunk period's grid it covers (``k P <= t < (k + 1) P``,
        ``P = chunk_period_s``; a cell over :data:`CHUNK_BYTES` in several). Where the
        chunks are built in C, they are built and written on the sink's writer thread
        (:mod:`.chunk_writer`) while the caller goes on, and the next block waits for them.
        """
        rows = np.array(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != self._n_fields:
            raise ValueError(f"rows has shape {rows.shape} but {self._n_fields} fields were "
                             "started: expected (n, fields)")
        if not len(rows):
            return
        if not (np.rint(rows[:, 0] * 1e9) >= 0).all():  # here: the block may be written later
            raise row_time_error(rows[:, 0])
        if self.log_rate_hz is not None:
            # Which rows a rate keeps depends on the last kept one: row by row.
            for row in rows.tolist():
                self.log_row(row)
            return
        if self._rows:  # rows of log_row before this block stay before it
            self._blocks.append(self._queued_rows_array())
        self._blocks.append(rows)
        self._next_chunk_t = float(rows[-1, 0]) + self.chunk_period_s
        self._next_chunk_wall = time.monotonic() + self.chunk_period_s
        with signals_deferred():
            self._flush(threaded=True)

    def _queued_rows_array(self) -> np.ndarray:
        """The rows queued by :meth:`log_row` as one array (and the queue emptied)."""
        items, self._rows = self._rows, []
        n = len(items)
        return np.fromiter(
            itertools.chain.from_iterable(items), np.float64, count=n * self._n_fields
        ).reshape(n, self._n_fields)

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
        with signals_deferred():  # the summary too: a signal now waits for the closed file
            self._finish_file(metrics)

    def _finish_file(self, metrics: Mapping[str, float]) -> None:
        try:
            writer, self._writer = self._writer, None
            if writer is not None:
                writer.close()  # its last chunk first (and its error, if it failed)
            self._flush()
            t_end = int(round(self.last_t_s * 1e9)) + self._offset_ns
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
            self._out.file.close()
        if self.compact:
            self._compact()

    def __enter__(self) -> McapSink:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is not None and self._started and not self._finished:
            self.log_event(self.last_t_s, "aborted", f"{exc_type.__name__}: {exc}")
        self.finish({})

    # ------------------------------------------------------------------ chunks
    def _flush(self, threaded: bool = False) -> None:
        """Encode the queued rows and events into a chunk (more than a chunk's rows: several),
        write it and flush the file (into the OS page cache, which a SIGKILL of this process
        does not lose).

        ``threaded`` (the blocks of :meth:`log_rows`): a chunk for each cell of the chunk
        period's grid, and where the chunks can be built in C, on the writer thread
        (:mod:`.chunk_writer`), which this call hands them to once the ones before are
        written. The rows of :meth:`log_row` are one chunk, encoded in numpy and written
        before it returns.
        """
        if self._writer is not None:
            self._writer.wait()  # the chunks before these go first
        blocks, self._blocks = self._blocks, []
        if self._rows:
            blocks.append(self._queued_rows_array())
        self._room = self._chunk_rows
        events, self._events = self._events, []
        if not blocks and not events:
            return
        rows = blocks[0] if len(blocks) == 1 else np.concatenate(blocks) if blocks \
            else np.empty((0, self._n_fields))
        chunks = self._chunk_rows_of(rows, on_grid=threaded)
        pieces = []  # (rows, events) of each chunk
        for piece, after in itertools.pairwise(chunks):
            # the events before the next piece's first row go with this one
            t_next = after[0, 0]
            pieces.append((piece, [e for e in events if e[0] < t_next]))
            events = [e for e in events if e[0] >= t_next]
        pieces.append((chunks[-1], events))
        if len(rows):
            self._last_row_t = float(rows[-1, 0])
            self.rows_logged += len(rows)
        if threaded and self._builder is not None:
            if self._writer is None:
                self._writer = WriterThread(f"mcap writer {self.path.name}")
            self._writer.submit(lambda: self._write_pieces(pieces, native=True))
        else:
            self._write_pieces(pieces, native=False)

    def _chunk_rows_of(self, rows: np.ndarray, on_grid: bool) -> list[np.ndarray]:
        """``rows`` cut into chunks: of at most :attr:`_chunk_rows` rows (CHUNK_BYTES), and
        ``on_grid``, one for each cell of the chunk period's grid (1 ns: the log's time
        resolution, so a row at exactly ``k P`` is in cell ``k``). At least one chunk, which
        may be empty (events only)."""
        bounds = [0]
        if on_grid and len(rows) > 1:
            cell = np.floor((rows[:, 0] + 1e-9) / self.chunk_period_s)
            bounds += (np.flatnonzero(cell[1:] != cell[:-1]) + 1).tolist()
        bounds.append(len(rows))
        step = self._chunk_rows
        return [rows[start:min(start + step, end)] for begin, end in itertools.pairwise(bounds)
                for start in range(begin, end, step)] or [rows]

    def _write_pieces(self, pieces: list[tuple[np.ndarray, list]], native: bool) -> None:
        """The chunks of ``pieces`` (rows, events), then the file flushed. ``native`` (the
        writer thread): the runs of chunks without events built in C in one call each
        (:meth:`_write_built`), the others encoded in numpy (:meth:`_write_rows`). On the
        caller's thread numpy encodes every chunk: it costs about what C does (1.3-1.5 us a
        row, mostly lz4 and the CRC, the same libraries), and with less Python a chunk."""
        built: list[np.ndarray] = []
        for rows, events in pieces:
            if native and len(rows) and not events:
                built.append(rows)
                continue
            if built:
                self._write_built(built)
                built = []
            self._write_rows(rows, events)
        if built:
            self._write_built(built)
        self._out.file.flush()

    def _next_prefix(self) -> bytes:
        """The records before the next chunk of rows: every schema and channel again on every
        :data:`DEFINITIONS_EVERY_CHUNKS`-th, else none."""
        self._row_chunks += 1
        return self._definitions if self._row_chunks % DEFINITIONS_EVERY_CHUNKS == 0 else b""

    def _write_rows(self, rows: np.ndarray, events: list) -> None:
        """One chunk: ``rows`` (at most a chunk's) with ``events`` spliced in by time."""
        n = len(rows)
        prefix = self._next_prefix()
        enc = self._encoder
        recs, t_ns = enc.encode(rows, self._seq, self._offset_ns)
        self._seq += n
        index = {ch: (t_ns, np.arange(n, dtype=np.int64) * enc.row_size + off)
                 for ch, off in enc.offsets.items()}
        data = self._splice_events(memoryview(recs.view(np.uint8)), t_ns, events, index)
        if prefix:
            data = prepend_records(prefix, data, index)
        self._out.write_chunk(data, index)

    def _write_built(self, chunks: list[np.ndarray]) -> None:
        """Chunks of rows without events, built in C in one call: the bytes
        :meth:`_write_rows` writes for them, their indexes and the data section's CRC with
        them (:mod:`.chunk_builder`)."""
        prefixes = [self._next_prefix() for _ in chunks]
        rows = chunks[0] if len(chunks) == 1 else np.concatenate(chunks)
        ends = np.cumsum([len(c) for c in chunks]).tolist()
        definitions = next((p for p in prefixes if p), b"")
        f = self._out
        out, chunk_indexes, job = self._builder.build(
            np.ascontiguousarray(rows, dtype=np.float64), ends, [bool(p) for p in prefixes],
            self._seq, self._offset_ns, definitions, f.pos, f.data_crc)
        self._seq += len(rows)
        f.add_built(out, chunk_indexes, job.data_crc, job.t0, job.t1, self._encoder.offsets,
                    len(rows))

    def _splice_events(self, data, t_ns: np.ndarray, events, index: dict) -> bytes | memoryview:
        """Event records spliced in between the rows by time; later offsets in ``index``
        shift by the bytes inserted before them."""
        if not events:
            return data
        R = self._encoder.row_size
        n = len(t_ns)
        chan = self._channels[EVENTS_TOPIC].id
        spliced = []  # (row position, log time, record)
        for t_s, kind, detail in events:
            t_e = max(0, int(round(t_s * 1e9))) + self._offset_ns
            level = 40 if kind == "aborted" else 30 if kind.startswith(WARN_EVENTS) else 20
            rec = message_record(chan, self._events_seq, t_e, encode_log(t_e, level, kind, detail))
            self._events_seq += 1
            spliced.append((int(np.searchsorted(t_ns, t_e, "right")), t_e, rec))
        return splice_records(data, R, n, spliced, index, chan)

    def _write_messages(self, messages: list[tuple[str, int, bytes]], prefix: bytes = b"") -> None:
        """A chunk of a few odd messages (URDF, metrics) after ``prefix`` (records)."""
        pieces, index, offset = [prefix], {}, len(prefix)
        for topic, t_ns, payload in messages:
            ch = self._channels[topic].id
            t_ns = t_ns + (self._offset_ns if t_ns == 0 else 0)
            rec = message_record(ch, 0, t_ns, payload)
            index[ch] = (np.array([t_ns]), np.array([offset]))
            pieces.append(rec)
            offset += len(rec)
        self._out.write_chunk(b"".join(pieces), index)

    # ------------------------------------------------------------------ compaction
    def _compact(self, target_bytes: int = COMPACT_CHUNK_BYTES) -> None:
        """Rewrite the finished log with its chunks merged into chunks of about
        ``target_bytes`` uncompressed (class docstring, ``compact``)."""
        # Here, not at the top: mcap.reader (through mcap_columns) is 20 ms of every run's start.
        from .mcap_columns import read_chunk_with_index  # noqa: PLC0415
        from .output_paths import atomic_output  # noqa: PLC0415

        chunks, others = self._out.chunk_indexes, self._written
        self._written = []
        with open(self.path, "rb") as src, atomic_output(self.path, "path") as out:
            self._out = McapFile(out, self.compression, self.chunk_crc, self._offset_ns)
            self._out.write_header()
            # The first chunk (definitions and URDF) stays on its own; the others are merged
            # in order while the merged chunk stays within target_bytes.
            indexes = iter(chunks)  # rebuilt one at a time from their records
            first = next(indexes, None)
            if first is not None:
                self._write_merged([read_chunk_with_index(src, first)])
            group: list = []
            size = 0
            for ci in indexes:
                if group and size + ci.uncompressed_size > target_bytes:
                    self._write_merged(group)
                    group, size = [], 0
                group.append(read_chunk_with_index(src, ci))
                size += ci.uncompressed_size
            if group:
                self._write_merged(group)
            for kind, args in others:
                (self._attachment if kind == "attachment" else self._metadata)(*args)
            self._write_summary()

    def _write_merged(self, group: list) -> None:
        """One chunk of several chunks' records; message offsets move with their chunk."""
        merged: dict[int, tuple[list, list]] = {}
        base = 0
        for data, index in group:
            for ch, (t, off) in index.items():
                ts, offs = merged.setdefault(ch, ([], []))
                ts.append(t)
                offs.append(off + base)
            base += len(data)
        self._out.write_chunk(b"".join(d for d, _ in group),
                              {ch: (np.concatenate(t), np.concatenate(o))
                               for ch, (t, o) in merged.items()})

    def _attachment(self, name: str, media_type: str, data: bytes) -> None:
        self._written.append(("attachment", (name, media_type, data)))
        self._out.attachment(name, media_type, data)

    def _metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._written.append(("metadata", (name, data)))
        self._out.metadata(name, data)

    def _write_summary(self) -> None:
        self._out.write_summary(list(self._schemas.values()), list(self._channels.values()))
