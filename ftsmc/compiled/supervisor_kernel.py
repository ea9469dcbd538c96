""":func:`ftsmc.swingup_step.supervisor_step` of a :class:`ftsmc.batch_swingup.BatchSwingUp`,
traced once with its inner law and compiled: the supervisor's period, its law's
(:func:`ftsmc.ftsmc_step.ftsmc_step` through :class:`_TracedLaw`, which does what
:class:`ftsmc.batch.BatchFTSMC` does around it) and the record of internals, as one C loop.

Controller core: numpy and the standard library only.
"""

from __future__ import annotations

import math

import numpy as np

from ..ftsmc_step import LawState, ftsmc_step
from ..swingup_step import supervisor_step
from .kernel import CompiledStep
from .law_kernel import TRACE_OPS
from .trace import Trace

__all__ = ["SupervisorKernel"]

#: The arguments of a step, in the order of :meth:`SupervisorKernel.step`; the state follows.
ARGUMENTS = ("t", "theta", "theta_dot", "x", "x_dot", "r", "r_dot", "r_ddot")


class _TracedLaw:
    """A :class:`ftsmc.batch.BatchFTSMC` as the supervisor's step calls it (``reset_where``,
    ``step_where``), on traced values: the state, ``saturated``, ``b_guard_count`` and the
    last internals, each changed as ``BatchFTSMC.reset`` and ``BatchFTSMC._commit`` change
    them."""

    def __init__(self, trace: Trace, law):
        self.constants, self.start = law.constants, law.start_estimates
        self.state = tuple(trace.argument(f"law.{name}") for name in LawState._fields)
        self.saturated = trace.argument("law.saturated", boolean=True)
        self.guard_count = trace.argument("law.b_guard_count")
        self.last = tuple(trace.argument(f"law.{name}") for name in law.internal_fields)

    def values(self) -> list:
        return [*self.state, self.saturated, self.guard_count, *self.last]

    def reset_where(self, mask) -> None:
        where = TRACE_OPS.where
        start = LawState.at_reset(0.0, *self.start)
        self.state = tuple(where(mask, a, b) for a, b in zip(start, self.state, strict=True))
        self.saturated = where(mask, False, self.saturated)
        self.guard_count = where(mask, 0.0, self.guard_count)
        self.last = tuple(where(mask, 0.0, v) for v in self.last)

    def step_where(self, active, t, x1, x2, r, r_dot, r_ddot):
        where = TRACE_OPS.where
        u, saturated, floored, state, internals = ftsmc_step(
            TRACE_OPS, self.constants, self.state, t, x1, x2, r, r_dot, r_ddot)
        self.guard_count = self.guard_count + (floored & active)
        self.state = tuple(where(active, new, old)
                           for new, old in zip(state, self.state, strict=True))
        self.saturated = where(active, saturated, self.saturated)
        self.last = tuple(where(active, new, old)
                          for new, old in zip(internals, self.last, strict=True))
        return u, self.last


class SupervisorKernel:
    """The compiled step of ``batch`` (a :class:`~ftsmc.batch_swingup.BatchSwingUp`, read for
    its constants and its law's); raises :class:`ftsmc.compiled.trace.TraceError` or
    :class:`ftsmc.compiled.build.KernelUnavailable` where it cannot be had.

    :meth:`step` takes and returns the supervisor's state and its law's as
    ``BatchSwingUp.compute_cart_pole`` and ``BatchFTSMC`` hold them."""

    def __init__(self, batch):
        n = batch.n
        trace = Trace(n)
        args = [trace.argument(name) for name in ARGUMENTS]
        horizon = batch.constants.horizon
        names = ("mode", "switches", "pos", "vel", "xr", "vr", "x_int",
                 *(f"force{i}" for i in range(horizon)), "margin", "armed", "prev_th",
                 "prev_rate")
        flat = [trace.argument(name, boolean=(name == "armed")) for name in names]
        state = (*flat[:7], tuple(flat[7:7 + horizon]), *flat[7 + horizon:])
        law = _TracedLaw(trace, batch.law)
        u, saturated, new_state, signals, law_internals = supervisor_step(
            TRACE_OPS, batch.constants, state, law, *args)
        balance = new_state[0] == 1
        record = [new_state[0], *signals,
                  *(TRACE_OPS.where(balance, v, math.nan) for v in law_internals)]
        new_flat = [*new_state[:7], *new_state[7], *new_state[8:]]
        n_state = len(new_flat) + len(law.values())
        self._horizon = horizon
        self._n_sup = len(new_flat)
        self._n_law_state = len(LawState._fields)
        self._n_law_last = len(batch.law.internal_fields)
        self.compiled = CompiledStep(
            trace, [u, *new_flat, *law.values(), *record],
            [saturated, new_state[9], law.saturated],
            feedback=[(len(ARGUMENTS) + i, 1 + i) for i in range(n_state)])
        self.source = self.compiled.source
        self._last = None

    def step(self, t, theta, theta_dot, x, x_dot, r, r_dot, r_ddot, state: tuple,
             law_values: tuple) -> tuple:
        """One period from the supervisor's ``state`` and its law's ``law_values`` = ``(state,
        saturated, b_guard_count, internals)``: ``(u, saturated, state, law_values,
        internals)``, the internals as one ``(len(internal_fields), N)`` array."""
        c = self.compiled
        argument = c.set_argument
        for j, value in enumerate((t, theta, theta_dot, x, x_dot, r, r_dot, r_ddot)):
            argument(j, value)
        last = self._last
        if last is not None and state is last[0] and all(
                a is b for a, b in zip(law_values, last[1], strict=True)):
            c.feedback_from_last()  # the usual period: the state where the last one wrote it
        else:
            c.set_feedback(self.feedback(state, law_values))
        out, flags = c.call()
        u, saturated, state, law_values, internals = self.unpack(out, flags)
        self._last = (state, law_values)
        return u, saturated, state, law_values, internals

    @staticmethod
    def feedback(state: tuple, law_values: tuple) -> list:
        """The state arguments of a step, in input order, from the supervisor's ``state`` and
        its law's ``law_values`` (:meth:`step`'s)."""
        law_state, law_saturated, guard_count, law_last = law_values
        return [*state[:7], *state[7], *state[8:], *law_state, law_saturated, guard_count,
                *law_last]

    def unpack(self, out, flags) -> tuple:
        """:meth:`step`'s ``(u, saturated, state, law_values, internals)`` of a call's float
        and boolean outputs (views of them where the step's are)."""
        h = self._horizon
        sup = out[1:1 + self._n_sup]
        state = (sup[0].astype(np.int64), sup[1].astype(np.int64), *sup[2:7],
                 tuple(sup[7:7 + h]), sup[7 + h], flags[1], sup[9 + h], sup[10 + h])
        at = 1 + self._n_sup
        law_state = out[at:at + self._n_law_state]  # a row per field of LawState
        at += self._n_law_state
        law_values = (law_state, flags[2], out[at + 1].astype(np.int64),
                      out[at + 2:at + 2 + self._n_law_last])
        return out[0], flags[0], state, law_values, out[at + 2 + self._n_law_last:]
