"""The measurement chain's arithmetic for ``N > 1`` rigs compiled: :class:`CompiledSample`.

:meth:`ftsmc.envs.sensors.MeasurementChain._sample` (noise, encoder counts, the velocity
estimators, the velocity noise) is traced once for ``N`` rigs and compiled
(:mod:`ftsmc.compiled`), with the same floats; the chain calls it each period
(``MeasurementChain.measure`` and ``measure_rows``). The noise draws and the delay line stay
the chain's.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CompiledSample"]

_STATE = ("theta", "theta_dot", "x", "x_dot")


class CompiledSample:
    """:meth:`MeasurementChain._sample` of ``N`` rigs traced once and compiled
    (:mod:`ftsmc.compiled`): one C loop in place of some thirty numpy calls a period, with the
    same floats. The noise and the delay line stay numpy's."""

    def __init__(self, n: int, sample_fn, noisy: bool, estimates: bool):
        """``sample_fn``: the chain's :meth:`MeasurementChain._sample` of ``n`` rigs, ``noisy``
        whether any rig draws noise, ``estimates`` whether any estimates velocity."""
        from ftsmc.compiled.kernel import CompiledStep
        from ftsmc.compiled.trace import Trace

        trace = Trace(n)
        true = [trace.argument(name) for name in _STATE]
        nz = [trace.argument(f"noise_{name}") for name in _STATE] if noisy else None
        est = [trace.argument(f"estimate{i}") for i in range(4)] if estimates else None
        sample, new_est = sample_fn(*true, nz, est)
        self.has_noise, self.has_estimates = nz is not None, est is not None
        outputs = [*sample, *(new_est or ())]
        first_est = 8 if self.has_noise else 4
        self.compiled = CompiledStep(trace, outputs, [], feedback=[
            (first_est + i, 4 + i) for i in range(4)] if self.has_estimates else [])
        self._last_est = None

    def step(self, theta, theta_dot, x, x_dot, nz, est) -> tuple:
        c = self.compiled
        for j, value in enumerate((theta, theta_dot, x, x_dot)):
            c.set_argument(j, value)
        if self.has_noise:
            for j, value in enumerate(nz, start=4):
                c.set_argument(j, value)
        sample, est = self._call(est)
        return tuple(sample), est

    def step_rows(self, state: np.ndarray, nz, est) -> tuple:
        """:meth:`step` of the state and the noise as ``(4, N)`` arrays, the sample returned
        as one ``(4, N)`` array (a view of the outputs)."""
        c = self.compiled
        c.set_rows(0, state)
        if self.has_noise:
            c.set_rows(4, nz)
        return self._call(est)

    def _call(self, est) -> tuple:
        c = self.compiled
        if self.has_estimates:
            if est is self._last_est:  # the last period's, read where it was written
                c.feedback_from_last()
            else:
                c.set_feedback(est)
        out, _ = c.call()
        est = list(out[4:8]) if self.has_estimates else None
        self._last_est = est
        return out[:4], est
