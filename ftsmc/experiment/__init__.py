"""Experiments: the closed-loop runner, scenarios, the batch runner, executors, sweeps and tuning.

The library's entry point is :func:`run_closed_loop`: it drives any plant of :mod:`envs` with any
controller of :mod:`ftsmc` and returns a :class:`~ftsmc.experiment.runner.RunResult`.
"""

from ftsmc.experiment.runner import RunResult, run_closed_loop

__all__ = ["RunResult", "run_closed_loop"]
