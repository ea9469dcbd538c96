"""``N`` swing-up supervisors stepped together: :class:`BatchSwingUp`.

Its step is :func:`ftsmc.swingup_step.supervisor_step` on arrays, the very function
:class:`ftsmc.swingup.SwingUpSupervisor` runs on floats, with its FTSMC law as a
:class:`ftsmc.batch.BatchFTSMC`; with a C compiler, that function and the law's traced into one
compiled C loop (:mod:`ftsmc.compiled.supervisor_kernel`, the same floats).

Controller core: numpy and math only, no simulator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .array_ops import ArrayOps
from .batch import BatchFTSMC
from .elementary import IGNORE_FP_ERRORS, stack_floats
from .errors import ConfigError
from .swingup import SWING_UP, SupervisorConstants, SwingUpSupervisor
from .swingup_step import supervisor_step

__all__ = ["BatchSwingUp"]


def _supervisor_kernel(batch):
    """``(kernel, status)``: the compiled step of ``batch``, or None and the reason."""
    from .compiled import kernel_or_reason
    from .compiled.supervisor_kernel import SupervisorKernel

    return kernel_or_reason(SupervisorKernel, batch)


class BatchSwingUp:
    """``N`` :class:`~ftsmc.swingup.SwingUpSupervisor` s evaluated together.

    Each instance switches on its own (hysteresis, catch resets its law); the FTSMC law
    (:class:`BatchFTSMC`) is stepped only for the instances in balance, so its integral and
    adaptive gains evolve exactly as in the scalar supervisor.

    Attributes
    ----------
    mode : ndarray of int (N,)
        0 swing-up, 1 balance (:data:`ftsmc.swingup.MODES`).
    switches : ndarray of int (N,)
        Mode switches of each instance.
    kernel, kernel_status
        The compiled step of this supervisor and its law (:mod:`ftsmc.compiled`, the same
        floats; built with the batch where ``exact``), or None and why the numpy step runs.
    """

    uses_cart_state = True

    def __init__(self, supervisors: Sequence[SwingUpSupervisor], exact: bool = True):
        sups = list(supervisors)
        if not sups or not all(isinstance(s, SwingUpSupervisor) for s in sups):
            raise ConfigError("batch.supervisors", "SwingUpSupervisor instances",
                              sorted({type(s).__name__ for s in sups}))
        dts = {s.dt for s in sups}
        if len(dts) != 1:
            raise ConfigError("batch.supervisors dt", "the same for every supervisor",
                              sorted(dts))
        self.supervisors = sups
        self.n = len(sups)
        self.dt = sups[0].dt
        self.name = sups[0].name
        self.law = BatchFTSMC([s.law for s in sups], exact=exact)
        self._xp = ArrayOps(exact)
        self.internal_fields = ("mode", "energy_j", "theta_ref", "theta_ref_dot",
                                *self.law.internal_fields)
        self.u_limit = stack_floats(s.u_limit for s in sups)
        # Each supervisor's own float constants, stacked (the same floats its step reads);
        # the force history is the longest prediction's, an instance predicting over its own
        # last ``steps`` of it.
        scalars = [s.supervisor_constants() for s in sups]
        numbers = {name: stack_floats(getattr(c, name) for c in scalars)
                   for name in vars(scalars[0])
                   if name not in ("dt", "horizon", "uniform_steps", "feedforward", "integral")
                   and not name.startswith("minus_")}
        horizon = max(c.horizon for c in scalars)
        self.constants = SupervisorConstants(
            dt=self.dt, horizon=horizon, uniform_steps=all(c.horizon == horizon for c in scalars),
            feedforward=np.array([c.feedforward for c in scalars]),
            integral=np.array([c.integral for c in scalars]), **numbers)
        #: The compiled step (:mod:`ftsmc.compiled.supervisor_kernel`: this step and the law's,
        #: the exact floats) or None, and why not.
        self.kernel, self.kernel_status = _supervisor_kernel(self) if exact else \
            (None, "exact=False: numpy's SIMD functions")
        self.reset()

    @classmethod
    def from_supervisors(cls, supervisors: Sequence[SwingUpSupervisor], exact: bool = True
                         ) -> BatchSwingUp:
        """Stack scalar supervisors (same ``dt``; their laws and ``exact`` as for
        :meth:`BatchFTSMC.from_laws`)."""
        return cls(supervisors, exact=exact)

    def reset(self) -> None:
        """Every instance back to swing-up, as :meth:`SwingUpSupervisor.reset`."""
        n = self.n
        self.law.reset()
        self.saturated = np.zeros(n, dtype=bool)
        zeros = np.zeros(n)
        self._state = (np.full(n, SWING_UP, dtype=np.int64), np.zeros(n, dtype=np.int64),
                       zeros, zeros, zeros, zeros, zeros, (zeros,) * self.constants.horizon,
                       np.array(self.constants.energy_margin, dtype=float),
                       np.zeros(n, dtype=bool), np.full(n, math.pi), zeros)
        self._last = np.zeros((len(self.internal_fields), n))

    @property
    def mode(self) -> np.ndarray:
        """0 swing-up, 1 balance, per instance."""
        return self._state[0]

    @property
    def switches(self) -> np.ndarray:
        """Mode switches of each instance."""
        return self._state[1]

    def internals(self) -> np.ndarray:
        """``(len(internal_fields), N)`` after the last :meth:`compute_cart_pole`."""
        return self._last

    def values(self) -> tuple:
        """``(state, law_values)``: the supervisor's state and its law's, as a compiled step
        reads them (``SupervisorKernel.feedback``)."""
        return self._state, self.law.values()

    def set_step(self, saturated, state: tuple, law_values: tuple, internals) -> None:
        """Take a step computed outside :meth:`compute_cart_pole` (a loop in C calling the
        compiled step): its outputs as the kernel's ``step`` returns them."""
        self.saturated, self._state, self._last = saturated, state, internals
        self.law.set_values(*law_values)

    def compute_cart_pole(self, t, theta, theta_dot, x, x_dot, r, r_dot, r_ddot) -> np.ndarray:
        """Forces [N] (N,) for the full states and the pole references, as
        :meth:`SwingUpSupervisor.compute_cart_pole` instance by instance."""
        if self.kernel is not None:
            law = self.law
            u, self.saturated, self._state, law_values, self._last = self.kernel.step(
                t, theta, theta_dot, x, x_dot, r, r_dot, r_ddot, self._state, law.values())
            law.set_values(*law_values)
            return u
        n = self.n
        with np.errstate(**IGNORE_FP_ERRORS):
            u, self.saturated, self._state, signals, law_internals = supervisor_step(
                self._xp, self.constants, self._state, self.law, t,
                np.asarray(theta, dtype=float), np.asarray(theta_dot, dtype=float),
                np.asarray(x, dtype=float), np.asarray(x_dot, dtype=float),
                *(np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in (r, r_dot, r_ddot)))
            balance = self._state[0] == 1
            last = np.empty((len(self.internal_fields), n))
            last[0] = self._state[0]
            for row, value in enumerate(signals, start=1):
                last[row] = value
            last[4:] = math.nan if law_internals is None else np.where(balance, law_internals,
                                                                       math.nan)
        self._last = last
        return u
