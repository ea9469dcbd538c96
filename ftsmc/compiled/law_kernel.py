""":func:`ftsmc.ftsmc_step.ftsmc_step` of a batch's constants, traced once and compiled: the same
function the scalar law and the numpy batch run (docs/architecture.md, "Each law written
once"), as one C loop over the instances, with the exact batch's floats
(:mod:`ftsmc.compiled.trace`, :mod:`ftsmc.compiled.c_source`).

At ``N = 256`` a numpy law step is a few hundred numpy calls, each costing more than its
arithmetic; the compiled step is one call whose cost is the arithmetic and the C library's
``pow``, ``tanh`` and ``cosh``.

Controller core: numpy and the standard library only.
"""

from __future__ import annotations

from ..ftsmc_step import LawState, ftsmc_step
from .kernel import CompiledStep
from .trace import Trace, TraceOps

__all__ = ["LawKernel"]

#: The arguments of a step, in the order of :meth:`LawKernel.step`; the state follows.
ARGUMENTS = ("t", "x1", "x2", "r", "r_dot", "r_ddot")
N_STATE = len(LawState._fields)

TRACE_OPS = TraceOps()


class LawKernel:
    """The compiled law step of ``constants`` (a batch's :class:`~ftsmc.ftsmc_step.LawConstants`
    of ``n`` instances); raises :class:`ftsmc.compiled.trace.TraceError` or
    :class:`ftsmc.compiled.build.KernelUnavailable` where it cannot be had.

    Float outputs: ``u``, the state (:class:`~ftsmc.ftsmc_step.LawState`), the internals;
    boolean ones: ``saturated``, ``floored``."""

    def __init__(self, constants, n: int):
        trace = Trace(n)
        args = [trace.argument(name) for name in ARGUMENTS]
        state = tuple(trace.argument(name) for name in LawState._fields)
        u, saturated, floored, new_state, internals = ftsmc_step(
            TRACE_OPS, constants, state, *args)
        self.n_internals = len(internals)
        self.compiled = CompiledStep(
            trace, [u, *new_state, *internals], [saturated, floored],
            feedback=[(len(ARGUMENTS) + i, 1 + i) for i in range(N_STATE)])
        self.source = self.compiled.source
        self._last_state = None

    def step(self, t, x1, x2, r, r_dot, r_ddot, state: tuple) -> tuple:
        """:func:`ftsmc.ftsmc_step.ftsmc_step`'s ``(u, saturated, floored, state,
        internals)``, the state as one ``(7, N)`` array (a row per field of
        :class:`~ftsmc.ftsmc_step.LawState`, which a tuple of rows would be too) and the
        internals as one ``(n_internals, N)`` array."""
        c = self.compiled
        argument = c.set_argument
        argument(0, t)
        argument(1, x1)
        argument(2, x2)
        argument(3, r)
        argument(4, r_dot)
        argument(5, r_ddot)
        if state is self._last_state:  # the previous step's output, read where it lies
            c.feedback_from_last()
        else:
            c.set_feedback(state)
        out, flags = c.call()
        u, saturated, floored, new_state, internals = self.unpack(out, flags)
        self._last_state = new_state
        return u, saturated, floored, new_state, internals

    @staticmethod
    def unpack(out, flags) -> tuple:
        """:meth:`step`'s ``(u, saturated, floored, state, internals)`` of a call's float and
        boolean outputs (views of them; a caller of the C function itself has those)."""
        # the state (7, N): its rows are the fields of LawState, in order
        return out[0], flags[0], flags[1], out[1:1 + N_STATE], out[1 + N_STATE:]
