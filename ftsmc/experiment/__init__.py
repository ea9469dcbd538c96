"""Experiments: the closed-loop runner, scenarios, the batch runner, executors, sweeps and tuning.

The library's entry point is :func:`run_closed_loop`: it drives any plant of :mod:`envs` with any
controller of :mod:`ftsmc` and returns a :class:`~ftsmc.experiment.runner.RunResult`.

Both names are loaded on first use (PEP 562), so importing a light module of this package (the
executors, the output-folder helpers) does not import numpy and the runner with it: the command
line starts without them.
"""

__all__ = ["RunResult", "run_closed_loop"]


def __getattr__(name: str):
    if name in __all__:
        from ftsmc.experiment import runner

        return getattr(runner, name)
    raise AttributeError(f"module 'ftsmc.experiment' has no attribute {name!r}")
