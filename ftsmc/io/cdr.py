"""Fast ROS 2 CDR encoding of fixed-layout messages, scalar and vectorised.

A ROS 2 message is serialised as plain little-endian CDR (XCDR1): a 4-byte encapsulation header
``00 01 00 00`` followed by the fields in declaration order, each primitive aligned to its own
size relative to the end of that header, sequences and strings prefixed by a ``uint32`` count.

The messages this package logs at the control rate (``sensor_msgs/msg/JointState`` with fixed
joint names, ``tf2_msgs/msg/TFMessage`` with fixed frames) have a layout that never changes from
one sample to the next: only the time stamp and some ``float64`` values do. A
:class:`FixedLayout` is such a message serialised once into a byte template, plus the byte
offset of every variable field. Encoding a sample is then a copy of the template and a few
``struct.pack_into`` calls (:meth:`FixedLayout.encode`), and encoding ``n`` samples at once is a
handful of numpy assignments into a structured array whose fields sit at those offsets
(:meth:`FixedLayout.encode_many`). Both produce the bytes of ``mcap_ros2``'s generic encoder
(``tests/test_mcap_log.py`` checks it byte for byte), at a fraction of its cost.

Layouts compose: :func:`concat` lays several layouts end to end, which is how
:mod:`ftsmc.io.mcap_log` builds the MCAP Message records of one control step as one row of a
numpy array.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "CDR_LE_HEADER",
    "FixedLayout",
    "SCHEMAS",
    "concat",
    "encode_log",
    "encode_string",
    "joint_state_layout",
    "named_values_layout",
    "named_values_schema",
    "split_ns",
    "tf_message_layout",
]

#: Encapsulation header of plain little-endian CDR (representation id CDR_LE, options 0).
CDR_LE_HEADER = b"\x00\x01\x00\x00"

_SEP = "=" * 80 + "\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"

#: ROS 2 message definitions (``ros2msg`` schema encoding, dependencies appended after
#: ``MSG:`` separators as ``ros2 bag`` writes them), keyed by schema name.
SCHEMAS: dict[str, str] = {
    "sensor_msgs/msg/JointState": (
        "std_msgs/Header header\n"
        "string[] name\n"
        "float64[] position\n"
        "float64[] velocity\n"
        "float64[] effort\n" + _SEP + _HEADER + _SEP + _TIME
    ),
    "tf2_msgs/msg/TFMessage": (
        "geometry_msgs/TransformStamped[] transforms\n"
        + _SEP
        + "MSG: geometry_msgs/TransformStamped\n"
        "std_msgs/Header header\n"
        "string child_frame_id\n"
        "geometry_msgs/Transform transform\n"
        + _SEP
        + _HEADER
        + _SEP
        + _TIME
        + _SEP
        + "MSG: geometry_msgs/Transform\n"
        "geometry_msgs/Vector3 translation\n"
        "geometry_msgs/Quaternion rotation\n"
        + _SEP
        + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
        + _SEP
        + "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
    ),
    "std_msgs/msg/String": "string data\n",
    "rcl_interfaces/msg/Log": (
        "byte DEBUG=10\nbyte INFO=20\nbyte WARN=30\nbyte ERROR=40\nbyte FATAL=50\n"
        "builtin_interfaces/Time stamp\n"
        "uint8 level\n"
        "string name\n"
        "string msg\n"
        "string file\n"
        "string function\n"
        "uint32 line\n" + _SEP + _TIME
    ),
}


def split_ns(t_ns):
    """``builtin_interfaces/Time`` of a time in integer nanoseconds: ``(sec, nanosec)``.

    Works on Python ints and on numpy integer arrays (floor division, so negative times get a
    negative ``sec`` and a ``nanosec`` in ``[0, 1e9)``, as ROS 2 defines it).
    """
    return t_ns // 1_000_000_000, t_ns % 1_000_000_000


class _Builder:
    """Minimal CDR serialiser that remembers where the variable fields went."""

    def __init__(self) -> None:
        self.buf = bytearray(CDR_LE_HEADER)
        self.fields: dict[str, tuple[int, str, int]] = {}

    def _align(self, size: int) -> None:
        # The 4-byte encapsulation header does not count for alignment.
        pad = -(len(self.buf) - 4) % size
        self.buf += b"\0" * pad

    def _prim(self, fmt: str, value, name: str | None) -> None:
        size = struct.calcsize(fmt)
        self._align(size)
        if name is not None:
            self.fields[name] = (len(self.buf), fmt, 0)
        self.buf += struct.pack(fmt, value)

    def int32(self, value: int = 0, name: str | None = None) -> None:
        self._prim("<i", value, name)

    def uint32(self, value: int = 0, name: str | None = None) -> None:
        self._prim("<I", value, name)

    def uint8(self, value: int = 0, name: str | None = None) -> None:
        self._prim("<B", value, name)

    def float64(self, value: float = 0.0, name: str | None = None) -> None:
        self._prim("<d", value, name)

    def string(self, value: str) -> None:
        data = value.encode("utf-8")
        self.uint32(len(data) + 1)
        self.buf += data + b"\0"

    def float64_seq(self, count: int, name: str | None) -> None:
        """A ``float64[]`` of ``count`` variable values (alignment only if non-empty)."""
        self.uint32(count)
        self.float64_block(count, name)

    def float64_block(self, count: int, name: str | None) -> None:
        """``count`` consecutive ``float64`` values, the variable field ``name``: one 8-byte
        alignment before the first keeps every later one aligned; nothing at all if
        ``count == 0`` (CDR pads only in front of a value)."""
        if count:
            self._align(8)
            if name is not None:
                self.fields[name] = (len(self.buf), "<d", count)
            self.buf += b"\0" * (8 * count)

    def time(self, prefix: str) -> None:
        self.int32(0, prefix + "sec")
        self.uint32(0, prefix + "nanosec")

    def header(self, prefix: str, frame_id: str) -> None:
        self.time(prefix)
        self.string(frame_id)


_NP_FORMAT = {"<d": "<f8", "<i": "<i4", "<I": "<u4", "<B": "u1", "<Q": "<u8", "<H": "<u2"}


@dataclass(frozen=True)
class FixedLayout:
    """A message (or several, laid end to end) whose byte layout is fixed.

    Parameters
    ----------
    template : bytes
        The serialised bytes with every variable field set to zero.
    fields : Mapping[str, tuple[int, str, int]]
        ``name -> (byte offset, struct format, count)`` of each variable field; ``count == 0``
        is a scalar, ``count >= 1`` a run of ``count`` consecutive values of that format.
    """

    template: bytes
    fields: Mapping[str, tuple[int, str, int]]

    @property
    def size(self) -> int:
        """Length of one encoded message [bytes]."""
        return len(self.template)

    def shifted(self, prefix: str, offset: int) -> dict[str, tuple[int, str, int]]:
        """The fields renamed ``prefix + name`` and moved by ``offset`` bytes."""
        return {prefix + k: (o + offset, f, n) for k, (o, f, n) in self.fields.items()}

    def encode(self, **values) -> bytes:
        """Encode one message: the template with the given fields packed in.

        Fields not given keep their template value (zero). A run field takes a sequence of
        exactly ``count`` values.
        """
        buf = bytearray(self.template)
        for name, value in values.items():
            offset, fmt, count = self.fields[name]
            if count == 0:
                struct.pack_into(fmt, buf, offset, value)
            else:
                if len(value) != count:
                    raise ValueError(f"field {name!r} takes {count} values, got {len(value)}")
                struct.pack_into(f"<{count}{fmt[1:]}", buf, offset, *value)
        return bytes(buf)

    @functools.cached_property
    def _dtype(self) -> np.dtype:
        return self._make_dtype()

    @functools.cached_property
    def _blocks(self) -> list[np.ndarray]:
        # Grown on demand: n copies of the template, so that `empty(n)` is one memcpy.
        return [np.frombuffer(self.template, np.uint8).reshape(1, self.size)]

    def dtype(self) -> np.dtype:
        """Packed numpy structured dtype with one field per variable field."""
        return self._dtype

    def _make_dtype(self) -> np.dtype:
        names = list(self.fields)
        return np.dtype(
            {
                "names": names,
                "formats": [
                    (_NP_FORMAT[f], (n,)) if n else _NP_FORMAT[f]
                    for (_, f, n) in (self.fields[k] for k in names)
                ],
                "offsets": [self.fields[k][0] for k in names],
                "itemsize": self.size,
            }
        )

    def empty(self, n: int) -> np.ndarray:
        """``n`` copies of the template as a structured array of :meth:`dtype`, shape ``(n,)``."""
        block = self._blocks[0]
        if block.shape[0] < n:
            block = np.tile(block[:1], (max(n, 2 * block.shape[0]), 1))
            self._blocks[0] = block
        return block[:n].copy().reshape(-1).view(self._dtype)

    def encode_many(self, n: int, **columns) -> np.ndarray:
        """Encode ``n`` messages at once.

        Each keyword is a field name and a value broadcastable to that field's column (shape
        ``(n,)`` or ``(n, count)``). Returns the structured array; ``.tobytes()`` is the
        concatenation of the ``n`` encoded messages, and row ``i`` equals
        ``encode(**{k: v[i]})``.
        """
        out = self.empty(n)
        for name, value in columns.items():
            out[name] = value
        return out


def concat(parts: Sequence[tuple[str, FixedLayout]]) -> FixedLayout:
    """Lay several layouts end to end; field names get each part's prefix."""
    template = b""
    fields: dict[str, tuple[int, str, int]] = {}
    for prefix, layout in parts:
        fields.update(layout.shifted(prefix, len(template)))
        template += layout.template
    return FixedLayout(template, fields)


def joint_state_layout(
    names: Sequence[str],
    *,
    velocity: bool = False,
    effort: bool = False,
    frame_id: str = "",
) -> FixedLayout:
    """``sensor_msgs/msg/JointState`` with fixed joint names.

    Variable fields: ``sec``, ``nanosec`` (header stamp), ``position`` (one ``float64`` per
    name) and, if requested, ``velocity`` and ``effort`` (likewise; an array not requested is
    empty).
    """
    b = _Builder()
    b.header("", frame_id)
    b.uint32(len(names))
    for n in names:
        b.string(n)
    b.float64_seq(len(names), "position")
    b.float64_seq(len(names) if velocity else 0, "velocity")
    b.float64_seq(len(names) if effort else 0, "effort")
    return FixedLayout(bytes(b.buf), b.fields)


def named_values_schema(names: Sequence[str]) -> str:
    """``ros2msg`` definition of a message with a header and one ``float64`` per name.

    ``names`` must be valid ROS 2 field names (see :func:`ftsmc.io.topics.ros_field_names`).
    """
    body = "".join(f"float64 {n}\n" for n in names)
    return "std_msgs/Header header\n" + body + _SEP + _HEADER + _SEP + _TIME


def named_values_layout(count: int, frame_id: str = "") -> FixedLayout:
    """The message of :func:`named_values_schema` with ``count`` fields.

    Variable fields: ``sec``, ``nanosec`` (header stamp) and ``values`` (the ``count``
    consecutive ``float64`` fields, aligned once: each one after the first stays aligned).
    """
    b = _Builder()
    b.header("", frame_id)
    b.float64_block(count, "values")
    return FixedLayout(bytes(b.buf), b.fields)


def tf_message_layout(frames: Sequence[tuple[str, str]]) -> FixedLayout:
    """``tf2_msgs/msg/TFMessage`` with one transform per ``(parent, child)`` frame pair.

    Variable fields of transform ``i``: ``i.sec``, ``i.nanosec``, ``i.translation`` (x, y, z)
    [m] and ``i.rotation`` (quaternion x, y, z, w).
    """
    b = _Builder()
    b.uint32(len(frames))
    for i, (parent, child) in enumerate(frames):
        b.header(f"{i}.", parent)
        b.string(child)
        # Vector3 then Quaternion: 7 consecutive float64, aligned once (the 8-byte alignment
        # holds for every one after the first).
        b.float64(0.0, f"{i}.translation")
        b.float64()
        b.float64()
        b.float64(0.0, f"{i}.rotation")
        b.float64()
        b.float64()
        b.float64()
    fields = dict(b.fields)
    for i in range(len(frames)):
        off_t = fields[f"{i}.translation"][0]
        off_r = fields[f"{i}.rotation"][0]
        fields[f"{i}.translation"] = (off_t, "<d", 3)
        fields[f"{i}.rotation"] = (off_r, "<d", 4)
    return FixedLayout(bytes(b.buf), fields)


def encode_string(text: str) -> bytes:
    """``std_msgs/msg/String``."""
    b = _Builder()
    b.string(text)
    return bytes(b.buf)


def encode_log(t_ns: int, level: int, name: str, msg: str) -> bytes:
    """``rcl_interfaces/msg/Log`` (level 10 DEBUG, 20 INFO, 30 WARN, 40 ERROR, 50 FATAL)."""
    b = _Builder()
    sec, nanosec = split_ns(int(t_ns))
    b.int32(sec)
    b.uint32(nanosec)
    b.uint8(level)
    b.string(name)
    b.string(msg)
    b.string("")
    b.string("")
    b.uint32(0)
    return bytes(b.buf)
