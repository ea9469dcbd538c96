"""Compiled law steps: a law written once (:mod:`ftsmc.law_ops`) traced into a straight-line
program (:mod:`.trace`), written as one C loop over a batch's instances (:mod:`.c_source`),
compiled once and cached (:mod:`.build`), and called in place of the numpy step with the same
floats (:mod:`.law_kernel`). Where there is no compiler, or a step cannot be traced, the numpy
step runs and the reason is kept (``kernel_status`` of the batch).

Controller core: numpy and the standard library only.
"""

from __future__ import annotations

__all__ = ["kernel_or_reason"]


def kernel_or_reason(factory, *args):
    """``(factory(*args), "compiled")``, or ``(None, reason)`` where the step cannot be traced
    or compiled here."""
    from .build import KernelUnavailable, kernels_enabled
    from .trace import TraceError

    if not kernels_enabled():
        return None, "compiled kernels are off (FTSMC_KERNEL=0)"
    try:
        return factory(*args), "compiled"
    except (TraceError, KernelUnavailable) as exc:
        return None, f"{type(exc).__name__}: {exc}"
    except (TypeError, ValueError, ArithmeticError) as exc:
        # a model or law that numpy's dispatch to the traced values cannot follow (an
        # np.asarray of a traced value, a function without a traced form); the numpy step
        # computes it as before
        return None, f"not traceable: {type(exc).__name__}: {exc}"
