"""MCAP Message records of the per-step topics, encoded a block of control steps at a time.

One control step produces one message on each JointState topic, one on
``/controller/state`` and one on ``/tf``. Their records are laid end to end as one
fixed-layout "row" (:func:`ftsmc.io.cdr.concat`), so a block of ``n`` steps is one structured
numpy array of ``n`` rows: a few dozen numpy assignments per block, whatever its length.
"""

from __future__ import annotations

import copy
import math
import struct
from collections.abc import Mapping, Sequence

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode

from .cdr import (
    FixedLayout,
    concat,
    joint_state_layout,
    named_values_layout,
    split_ns,
    tf_message_layout,
)
from .topics import CART_POLE_FRAMES, TF_TOPIC, JointStateTopic

__all__ = ["RowEncoder", "message_record", "prepend_records", "record_bytes", "row_time_error",
           "splice_records"]

# Message record: opcode, record length, channel id, sequence, log_time, publish_time.
_MSG_HDR = struct.Struct("<BQHIQQ")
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


def message_record(channel_id: int, seq: int, log_time: int, data: bytes) -> bytes:
    """One MCAP Message record (log time = publish time [ns])."""
    return _MSG_HDR.pack(Opcode.MESSAGE, 22 + len(data), channel_id, seq, log_time,
                         log_time) + data


def record_bytes(record) -> bytes:
    """The bytes of one ``mcap.records`` record."""
    b = RecordBuilder()
    record.write(b)
    return b.end()


class _Sources:
    """Column index of each source: a logged field, or a constant appended after them."""

    def __init__(self, fields: Sequence[str]):
        self.col = {f: i for i, f in enumerate(fields)}
        self.n_fields = len(fields)
        self.consts: list[float] = []

    def index(self, src) -> int:
        if isinstance(src, str):
            if src in self.col:
                return self.col[src]
            src = math.nan
        for i, c in enumerate(self.consts):  # NaN == NaN here on purpose
            if c == src or (math.isnan(c) and math.isnan(src)):
                return self.n_fields + i
        self.consts.append(float(src))
        return self.n_fields + len(self.consts) - 1


class RowEncoder:
    """Encodes blocks of rows into the MCAP Message records of every per-step topic.

    Parameters
    ----------
    fields : sequence of str
        The logged fields (``fields[0] == "t"``).
    topics : sequence of JointStateTopic
        The JointState topics (:func:`ftsmc.io.topics.plan_topics`).
    channel_of : mapping
        ``topic -> channel id``.
    pivot_offset_m : sequence of 3 floats or None
        Hinge position in the cart frame [m]; None: no ``/tf`` (not a cart-pole).
    state_topic : str or None
        Topic of the named-field message that carries every field but ``t``, or None.
    """

    def __init__(
        self,
        fields: Sequence[str],
        topics: Sequence[JointStateTopic],
        channel_of: Mapping[str, int],
        pivot_offset_m: Sequence[float] | None,
        state_topic: str | None = None,
    ):
        src = _Sources(fields)
        self.n_fields = src.n_fields
        parts: list[tuple[str, FixedLayout]] = []
        self.messages: list[tuple[str, int]] = []  # (field prefix, channel id)
        self.stamps: list[str] = []  # prefixes of every (sec, nanosec) pair
        self.arrays: list[tuple[str, np.ndarray]] = []  # (field name, source columns)

        def add(prefix: str, topic: str, layout: FixedLayout, stamps: Sequence[str]) -> None:
            parts.append((prefix, _message_layout(channel_of[topic], layout)))
            self.messages.append((prefix, channel_of[topic]))
            self.stamps.extend(prefix + s for s in stamps)

        for k, topic in enumerate(topics):
            arrays = topic.arrays()
            layout = joint_state_layout(
                topic.names, velocity="velocity" in arrays, effort="effort" in arrays
            )
            add(f"m{k}.", topic.topic, layout, [""])
            for name, sources in arrays.items():
                self.arrays.append((f"m{k}.{name}", np.array([src.index(s) for s in sources])))
        if state_topic is not None and len(fields) > 1:
            add("st.", state_topic, named_values_layout(len(fields) - 1), [""])
            self.arrays.append(("st.values", np.arange(1, len(fields))))
        self.tf = pivot_offset_m is not None
        if self.tf:
            add("tf.", TF_TOPIC, tf_message_layout(CART_POLE_FRAMES), ["0.", "1."])
            self.x_col, self.theta_col = src.col["x"], src.col["theta"]
        layout = concat(parts)
        if self.tf:
            # Constant parts of the transforms go into the template once.
            layout = FixedLayout(
                layout.encode(**{"tf.0.rotation": (0.0, 0.0, 0.0, 1.0),
                                 "tf.1.translation": tuple(float(v) for v in pivot_offset_m)}),
                layout.fields,
            )
        self.layout = layout
        self.consts = np.array(src.consts, dtype=np.float64)
        self.row_size = layout.size
        # Byte offset of each message inside a row, for the message indexes.
        self.offsets = {ch: layout.fields[p + "seq"][0] - 11 for p, ch in self.messages}
        self._dtype = self._write_dtype(layout)
        self._template = np.frombuffer(layout.template, np.uint8)
        self.new_buffer()

    def twin(self) -> RowEncoder:
        """An encoder of the same layout with a block buffer of its own: what a sink encodes
        with, the layout itself shared (:mod:`ftsmc.io.sink_layout`)."""
        twin = copy.copy(self)
        twin.new_buffer()
        return twin

    def new_buffer(self) -> None:
        """An empty block buffer (it grows to a block's rows on first use)."""
        self._block = np.empty(0, self._dtype)

    def _write_dtype(self, layout: FixedLayout) -> np.dtype:
        """The fields the encoder writes: adjacent ones merged into raw bytes (record sequence
        + log time + publish time: 20 bytes; stamp sec + nanosec: 8 bytes), so a block costs
        a few dozen numpy assignments whatever its length."""
        f = layout.fields
        spec = [(p + "hdr", "V20", f[p + "seq"][0]) for p, _ in self.messages]
        spec += [(p + "stamp", "V8", f[p + "sec"][0]) for p in self.stamps]
        spec += [(name, ("<f8", (len(cols),)), f[name][0]) for name, cols in self.arrays]
        if self.tf:
            rot = f["tf.1.rotation"][0]
            spec += [("tf.x", "<f8", f["tf.0.translation"][0]), ("tf.qy", "<f8", rot + 8),
                     ("tf.qw", "<f8", rot + 24)]
        names, formats, offs = zip(*spec, strict=True)
        return np.dtype(
            {"names": names, "formats": formats, "offsets": offs, "itemsize": self.row_size}
        )

    def encode(
        self, rows: np.ndarray, seq0: int, offset_ns: int = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Encode ``rows`` (shape ``(n, n_fields)``); returns (records, log times [ns]).

        Log times and header stamps are ``offset_ns + round(t * 1e9)``. The records are a
        view of a buffer that the next call overwrites.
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
            raise row_time_error(rows[:, 0])
        t_ns += offset_ns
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
        if self.tf:
            out["tf.x"] = rows[:, self.x_col]
            half = 0.5 * rows[:, self.theta_col]
            out["tf.qy"] = -np.sin(half)
            out["tf.qw"] = np.cos(half)
        return out, t_ns


def row_time_error(t_s: np.ndarray) -> ValueError:
    """The error for row times ``t_s`` [s] of which one is not a log time (below 0 s, or
    not a number): it names the first."""
    bad = ~(np.rint(t_s * 1e9) >= 0)
    first = float(t_s[bad][0]) if bad.any() else float(np.min(t_s))
    return ValueError(f"row time t must be >= 0 s, got {first!r}")


def prepend_records(prefix: bytes, data, index: dict) -> bytes:
    """A chunk's ``data`` after the records ``prefix`` (a copy of every schema and channel:
    duplicates the MCAP spec allows, identical records under the same ids), with the message
    offsets of ``index`` (``{channel: (times, offsets)}``) moved by its length in place."""
    for _t, offsets in index.values():
        offsets += len(prefix)
    return prefix + bytes(data)


def splice_records(data, row_size: int, n: int, spliced: list, index: dict, chan: int) -> bytes:
    """``n`` rows of records (``data``, ``row_size`` bytes each) with the records ``spliced``
    (``(row position, log time, record)``, a record going before the row at its position)
    inserted; the row offsets of ``index`` (``{channel: (times, offsets)}``) move in place by
    the bytes inserted before them, and ``index[chan]`` gets the inserted records'."""
    spliced.sort(key=lambda e: e[0])
    pieces, cursor, extra, offsets = [], 0, 0, []
    shift = np.zeros(n, dtype=np.int64)
    for pos, _t, rec in spliced:
        pieces.append(data[cursor * row_size : pos * row_size])
        offsets.append(pos * row_size + extra)
        pieces.append(rec)
        extra += len(rec)
        shift[pos:] += len(rec)
        cursor = pos
    pieces.append(data[cursor * row_size :])
    for _t, off in index.values():
        off += shift
    index[chan] = (np.array([e[1] for e in spliced], dtype=np.int64),
                   np.array(offsets, dtype=np.int64))
    return b"".join(pieces)
