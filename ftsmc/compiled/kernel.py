"""A traced step compiled and called: :class:`CompiledStep` holds the loaded C function of a
:class:`ftsmc.compiled.trace.Trace` and the buffers its calls go through.

A call's arguments are numbers (read with a stride of 0) or ``(N,)`` arrays (copied into one
block of rows); the arrays the trace met as operands (a batch's stacked gains) are read in
place. The outputs of a call are new arrays, views of a block allocated once per
:data:`ARENA_PERIODS` calls (a caller may keep them). The state arguments of a call, where they
are the previous call's state outputs (the usual step), are read where that call wrote them,
without a copy.

Controller core: numpy and the standard library only.
"""

from __future__ import annotations

import ctypes
import sys

import numpy as np

from .build import load_library
from .c_source import c_source
from .trace import Trace

__all__ = ["ARENA_PERIODS", "CompiledStep"]

#: Calls whose outputs one allocation holds.
ARENA_PERIODS = 32


class CompiledStep:
    """The compiled ``trace``: ``float_outputs`` and ``bool_outputs`` (values of it) from the
    arguments of :meth:`call`. ``feedback`` pairs argument numbers with float output rows:
    the state that a call reads from the previous call's outputs."""

    def __init__(self, trace: Trace, float_outputs: list, bool_outputs: list,
                 feedback: list[tuple[int, int]]):
        self.n = n = trace.n
        self.source = c_source(trace, float_outputs, bool_outputs)
        # Called holding the interpreter. The batch runner's lanes each step their rigs in a
        # thread of their own, and a call that lets the interpreter go has its lane wait to
        # take it back from the other lane. In two lanes it was the faster in two of three
        # alternating comparisons each for the tracked law at N = 256 and for the wide box
        # (docs/performance.md, round thirteen).
        fn = load_library(self.source, hold_gil=True).step
        fn.restype = None
        fn.argtypes = [ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                       ctypes.c_void_p]
        self._fn = fn
        self._trace = trace  # holds the arrays the program reads
        n_in = len(trace.inputs)
        self.n_float, self.n_bool = len(float_outputs), max(len(bool_outputs), 1)
        self._ptrs = np.zeros(n_in, dtype=np.uintp)
        self._strides = np.zeros(n_in, dtype=ctypes.c_long)  # the C function's long
        self._scalars = np.zeros(n_in)
        self._rows = np.empty((n_in, n))
        scalars_at, rows_at = self._scalars.ctypes.data, self._rows.ctypes.data
        self._scalar_ptr = [scalars_at + 8 * j for j in range(n_in)]
        self._row_ptr = np.array([rows_at + 8 * n * j for j in range(n_in)], dtype=np.uintp)
        for j, (_name, array, _boolean) in enumerate(trace.inputs):
            if array is not None:  # a constant array: read in place, for good
                self._ptrs[j] = array.ctypes.data
                self._strides[j] = 1
        self._kind = [None] * n_in
        self._ptrs_at, self._strides_at = self._ptrs.ctypes.data, self._strides.ctypes.data
        self._feedback_in = np.array([j for j, _ in feedback], dtype=np.intp)
        self._feedback_offsets = np.array([8 * n * m for _, m in feedback], dtype=np.uintp)
        self._strides[self._feedback_in] = 1
        self._period = ARENA_PERIODS
        self._arena_f = self._arena_b = None
        self._spare_f: list[np.ndarray] = []
        self._spare_b: list[np.ndarray] = []
        #: Blocks of outputs taken again after nothing referred to them.
        self.reused = 0
        self._f_at = self._b_at = 0
        self._last_f_at = None

    def binding(self) -> tuple[int, np.ndarray, np.ndarray, list]:
        """What a caller in C needs to call the step itself: the function's address, copies
        of the input pointers and strides (the constant arrays' set; the arguments' for the
        caller to point), and the trace's inputs ``(name, array or None, boolean)``, in
        input order. The constant arrays are this object's: keep it alive."""
        return (ctypes.cast(self._fn, ctypes.c_void_p).value, self._ptrs.copy(),
                self._strides.copy(), list(self._trace.inputs))

    def set_argument(self, j: int, value) -> None:
        """Argument ``j``: a number (stride 0) or an ``(N,)`` array (copied)."""
        cls = value.__class__
        if cls is float or (cls is not np.ndarray and np.ndim(value) == 0):
            self._scalars[j] = value
            if self._kind[j] != 0:
                self._kind[j] = 0
                self._ptrs[j], self._strides[j] = self._scalar_ptr[j], 0
        else:
            self._rows[j] = value
            if self._kind[j] != 1:
                self._kind[j] = 1
                self._ptrs[j], self._strides[j] = self._row_ptr[j], 1

    def set_rows(self, first: int, block: np.ndarray) -> None:
        """Arguments ``first``, ``first + 1``, ... as the rows of ``block`` (``(k, N)``,
        copied in one go): :meth:`set_argument` of each row, for a caller that has them as
        one array."""
        k = len(block)
        self._rows[first:first + k] = block
        kind = self._kind
        for j in range(first, first + k):
            if kind[j] != 1:
                kind[j] = 1
                self._ptrs[j], self._strides[j] = self._row_ptr[j], 1

    def set_feedback(self, values) -> None:
        """The state arguments (in ``feedback``'s order) given as arrays: copied."""
        rows = self._rows
        for j, value in zip(self._feedback_in.tolist(), values, strict=True):
            rows[j] = value
        self._ptrs[self._feedback_in] = self._row_ptr[self._feedback_in]

    def feedback_from_last(self) -> None:
        """The state arguments read from the previous call's outputs, where it wrote them."""
        self._ptrs[self._feedback_in] = self._last_f_at + self._feedback_offsets

    def _next_arena(self) -> None:
        """The next block of outputs: a previous one that nothing refers to any more (no view
        of it is left, so nobody can see it change), else a new one. Reusing spares the
        allocator's fresh pages (a block of 1 MB is a new mapping, zeroed page by page)."""
        spare_f, spare_b = self._spare_f, self._spare_b
        if self._arena_f is not None:
            spare_f.append(self._arena_f)
            spare_b.append(self._arena_b)
        self._arena_f = self._arena_b = None
        for k in range(len(spare_f)):
            # two references: the list's and getrefcount's argument; no view is left
            if sys.getrefcount(spare_f[k]) == 2 and sys.getrefcount(spare_b[k]) == 2:
                self._arena_f, self._arena_b = spare_f.pop(k), spare_b.pop(k)
                self.reused += 1
                break
        else:
            self._arena_f = np.empty((ARENA_PERIODS, self.n_float, self.n))
            self._arena_b = np.empty((ARENA_PERIODS, self.n_bool, self.n), dtype=np.bool_)
        # the two newest are kept to look at again (the last one holds the state the next call
        # reads); older ones still in view are their holders' to free
        del spare_f[:-2], spare_b[:-2]
        self._f_at, self._b_at = self._arena_f.ctypes.data, self._arena_b.ctypes.data

    def call(self) -> tuple[np.ndarray, np.ndarray]:
        """Run the step; ``(float outputs (n_float, N), bool outputs (n_bool, N))``."""
        period = self._period
        if period == ARENA_PERIODS:
            self._next_arena()
            period = 0
        self._period = period + 1
        f_at = self._f_at + period * self.n_float * self.n * 8
        self._fn(self.n, self._ptrs_at, self._strides_at, f_at,
                 self._b_at + period * self.n_bool * self.n)
        self._last_f_at = f_at
        return self._arena_f[period], self._arena_b[period]
