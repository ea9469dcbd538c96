"""A block's MCAP chunks of rows in a single C call: :class:`ChunkBuilder`.

What :meth:`ftsmc.io.McapSink._write_rows` makes of chunks without events (the Message
records of :class:`~ftsmc.io.mcap_rows.RowEncoder`, each Chunk record, its MessageIndex
records, the ChunkIndex of the summary, the data section's CRC-32), byte for byte, built by
``build_chunks`` of :mod:`.chunk_builder_source`. The call holds no Python object, so ctypes
lets go of the interpreter's lock for it: on the sink's writer thread
(:mod:`ftsmc.io.chunk_writer`) a chunk then costs the loop nothing but its hand-over.

:func:`chunk_builder` gives a builder, or the reason there is none (no C compiler, compiled
kernels off, no ``liblz4`` or ``libz``, zstd compression); the sink then keeps its numpy path,
which writes the same chunks.
"""

from __future__ import annotations

import copy
import ctypes
import ctypes.util
import itertools
from functools import cache

import numpy as np

from .mcap_rows import RowEncoder, row_time_error

__all__ = ["ChunkBuilder", "chunk_builder"]

_L, _P, _UL, _ULL = ctypes.c_long, ctypes.c_void_p, ctypes.c_ulong, ctypes.c_ulonglong

#: Status of ``build_chunks``: what went wrong.
_STATUS = {2: "a chunk buffer was too small", 3: "liblz4 failed to compress a chunk"}


class _Layout(ctypes.Structure):
    """``chunk_layout`` of :mod:`.chunk_builder_source`."""

    _fields_ = [
        ("n_fields", _L), ("row_size", _L), ("row_template", _P),
        ("n_msgs", _L), ("seq_at", _P), ("record_at", _P), ("channel", _P),
        ("n_stamps", _L), ("stamp_at", _P),
        ("n_copies", _L), ("copy_to", _P), ("copy_from", _P),
        ("tf", _L), ("tf_x_at", _L), ("x_col", _L), ("qy_at", _L), ("qw_at", _L),
        ("lz4_bound", _P), ("lz4_frame", _P), ("lz4_is_error", _P), ("crc32", _P),
        ("chunk_crc", _L), ("compression", _P), ("compression_len", _L),
    ]


class _Job(ctypes.Structure):
    """``chunk_job`` of :mod:`.chunk_builder_source`."""

    _fields_ = [
        ("rows", _P), ("n", _L), ("qy", _P), ("qw", _P),
        ("n_chunks", _L), ("chunk_end", _P), ("prefixed", _P),
        ("seq0", _UL), ("offset_ns", _L), ("prefix", _P), ("prefix_len", _L),
        ("chunk_start", _ULL), ("data_crc", _UL),
        ("data", _P), ("data_cap", _L), ("out", _P), ("out_cap", _L),
        ("index", _P), ("index_cap", _L), ("index_len", _P),
        ("out_len", _L), ("t0", _L), ("t1", _L), ("status", _L),
    ]


@cache
def _build_chunks():
    from ftsmc.compiled.build import load_library  # noqa: PLC0415 - compiled on first use

    from .chunk_builder_source import SOURCE  # noqa: PLC0415

    fn = load_library(SOURCE).build_chunks
    fn.restype = _L
    fn.argtypes = [ctypes.POINTER(_Layout), ctypes.POINTER(_Job)]
    return fn


def _system_library(name: str, soname: str) -> ctypes.CDLL:
    from ftsmc.compiled.build import KernelUnavailable  # noqa: PLC0415

    for candidate in (soname, ctypes.util.find_library(name)):
        if candidate:
            try:
                return ctypes.CDLL(candidate)
            except OSError:
                continue
    raise KernelUnavailable(f"no {soname} on this machine (the system's {name} library)")


@cache
def _codecs() -> dict[str, int]:
    """The addresses of ``LZ4F_compressFrameBound``, ``LZ4F_compressFrame``,
    ``LZ4F_isError`` and zlib's ``crc32``."""
    lz4, zlib = _system_library("lz4", "liblz4.so.1"), _system_library("z", "libz.so.1")
    return {"lz4_bound": ctypes.cast(lz4.LZ4F_compressFrameBound, _P).value,
            "lz4_frame": ctypes.cast(lz4.LZ4F_compressFrame, _P).value,
            "lz4_is_error": ctypes.cast(lz4.LZ4F_isError, _P).value,
            "crc32": ctypes.cast(zlib.crc32, _P).value}


def chunk_builder(encoder: RowEncoder, compression: str, chunk_crc: bool
                  ) -> ChunkBuilder | str:
    """A :class:`ChunkBuilder` for ``encoder``'s rows, or why there is none."""
    from ftsmc.compiled.build import KernelUnavailable  # noqa: PLC0415

    if compression not in ("lz4", "none"):
        return f"{compression} chunks are compressed in Python"
    try:
        return ChunkBuilder(encoder, compression, chunk_crc, _build_chunks(), _codecs())
    except KernelUnavailable as exc:
        return str(exc)


class ChunkBuilder:
    """Builds the chunks of one sink's rows (module docstring): one block of chunks at a time,
    from one thread at a time (its buffers are reused)."""

    def __init__(self, encoder: RowEncoder, compression: str, chunk_crc: bool, fn,
                 codecs: dict[str, int]):
        self._fn = fn
        self._theta_col = encoder.theta_col if encoder.tf else None
        f = encoder.layout.fields
        # The template with the constants in place: the Python encoder's own record of a row
        # of zeros, whose every variable byte the C code overwrites.
        template = bytes(encoder.encode(np.zeros((1, encoder.n_fields)), 0)[0].tobytes())
        self._template = np.frombuffer(template, np.uint8).copy()
        seq_at = [f[p + "seq"][0] for p, _ in encoder.messages]
        self._seq_at = np.array(seq_at, dtype=np.int64)
        self._record_at = self._seq_at - 11  # opcode, length, channel id before the sequence
        self._channel = np.array([ch for _, ch in encoder.messages], dtype=np.int64)
        self._stamp_at = np.array([f[p + "sec"][0] for p in encoder.stamps], dtype=np.int64)
        copies = [(f[name][0] + 8 * j, int(col)) for name, cols in encoder.arrays
                  for j, col in enumerate(cols) if col < encoder.n_fields]
        self._copy_to = np.array([c[0] for c in copies], dtype=np.int64)
        self._copy_from = np.array([c[1] for c in copies], dtype=np.int64)
        self._compression = np.frombuffer(
            (b"" if compression == "none" else compression.encode()) + b"\0", np.uint8).copy()
        lay = self.layout = _Layout()
        lay.n_fields, lay.row_size = encoder.n_fields, encoder.row_size
        lay.row_template = self._template.ctypes.data
        lay.n_msgs, lay.seq_at = len(seq_at), self._seq_at.ctypes.data
        lay.record_at, lay.channel = self._record_at.ctypes.data, self._channel.ctypes.data
        lay.n_stamps, lay.stamp_at = len(self._stamp_at), self._stamp_at.ctypes.data
        lay.n_copies = len(copies)
        lay.copy_to, lay.copy_from = self._copy_to.ctypes.data, self._copy_from.ctypes.data
        lay.tf = int(encoder.tf)
        if encoder.tf:
            rot = f["tf.1.rotation"][0]
            lay.tf_x_at, lay.x_col = f["tf.0.translation"][0], encoder.x_col
            lay.qy_at, lay.qw_at = rot + 8, rot + 24
        if compression == "lz4":
            lay.lz4_bound, lay.lz4_frame = codecs["lz4_bound"], codecs["lz4_frame"]
            lay.lz4_is_error = codecs["lz4_is_error"]
        lay.crc32, lay.chunk_crc = codecs["crc32"], int(chunk_crc)
        lay.compression = self._compression.ctypes.data
        lay.compression_len = len(self._compression) - 1
        self._row_size = encoder.row_size
        self._n_msgs = len(seq_at)
        self._index_bytes = 128 + 10 * len(seq_at) + lay.compression_len  # one ChunkIndex
        self.new_buffers()

    def twin(self) -> ChunkBuilder:
        """A builder of the same layout with buffers and a job of its own (one sink's, its
        read-only layout and template shared: :mod:`ftsmc.io.sink_layout`)."""
        twin = copy.copy(self)
        twin.new_buffers()
        return twin

    def new_buffers(self) -> None:
        """Empty output buffers and a new job (they grow to a block's size on first use)."""
        self._data = self._out = self._index = np.empty(0, np.uint8)
        self._job = _Job()

    def build(self, rows: np.ndarray, chunk_ends: list[int], prefixed: list[bool],
              seq0: int, offset_ns: int, prefix: bytes, chunk_start: int, data_crc: int
              ) -> tuple[memoryview, list[bytes], _Job]:
        """The chunks of ``rows`` (C-contiguous float64, ``(n, fields)``), chunk ``c`` ending
        before row ``chunk_ends[c]`` (none empty) and after the records ``prefix`` where
        ``prefixed[c]``, the first going to file offset ``chunk_start``: ``(the bytes to
        write, each chunk's ChunkIndex record, the job)``, the job holding ``t0``, ``t1``
        (the first and last log time) and ``data_crc`` carried on over the bytes. The bytes
        are a view of a buffer that the next call overwrites."""
        n, n_chunks = len(rows), len(chunk_ends)
        R, P = self._row_size, len(prefix)
        lengths = np.diff(np.asarray([0, *chunk_ends], dtype=np.int64))
        if n_chunks == 0 or lengths.min() <= 0 or chunk_ends[-1] != n:
            raise ValueError(f"chunk ends {chunk_ends} do not cut {n} rows into chunks")
        data_cap = P + int(lengths.max()) * R
        if len(self._data) < data_cap:
            self._data = np.empty(data_cap + data_cap // 2, np.uint8)
        # each chunk: LZ4F_compressFrameBound (a frame's worst case, which counts one 64 KiB
        # block more than the data could fill), then its message indexes
        data_len = P * n_chunks + n * R
        out_cap = n_chunks * ((1 << 17) + 128) + data_len + data_len // 255 \
            + 8 * (data_len // 65536 + 2 * n_chunks) + self._n_msgs * (15 * n_chunks + 16 * n)
        if len(self._out) < out_cap:
            self._out = np.empty(out_cap + out_cap // 2, np.uint8)
        if len(self._index) < n_chunks * self._index_bytes:
            self._index = np.empty(2 * n_chunks * self._index_bytes, np.uint8)
        ends = np.asarray(chunk_ends, dtype=np.int64)
        flags = np.asarray(prefixed, dtype=np.int64)
        index_len = np.zeros(n_chunks, dtype=np.int64)
        head = np.frombuffer(prefix, np.uint8)
        job = self._job  # every array above lives through the call
        job.rows, job.n = rows.ctypes.data, n
        if self._theta_col is not None:
            half = 0.5 * rows[:, self._theta_col]  # the Python encoder's own arithmetic
            qy, qw = -np.sin(half), np.cos(half)
            job.qy, job.qw = qy.ctypes.data, qw.ctypes.data
        job.n_chunks, job.chunk_end, job.prefixed = n_chunks, ends.ctypes.data, flags.ctypes.data
        job.seq0, job.offset_ns = seq0 & 0xFFFFFFFF, offset_ns
        job.prefix, job.prefix_len = head.ctypes.data, P
        job.chunk_start, job.data_crc = chunk_start, data_crc
        job.data, job.data_cap = self._data.ctypes.data, len(self._data)
        job.out, job.out_cap = self._out.ctypes.data, len(self._out)
        job.index, job.index_cap = self._index.ctypes.data, len(self._index)
        job.index_len = index_len.ctypes.data
        status = self._fn(ctypes.byref(self.layout), ctypes.byref(job))
        if status == 1:
            raise row_time_error(rows[:, 0])
        if status:
            raise RuntimeError(f"building an MCAP chunk: {_STATUS[status]}")
        bounds = np.concatenate(([0], np.cumsum(index_len))).tolist()
        index = self._index[:bounds[-1]].tobytes()
        return (memoryview(self._out)[:job.out_len],
                [index[a:b] for a, b in itertools.pairwise(bounds)], job)
