"""Errors raised by the controller core.

They subclass builtins (python-control style) so callers can catch ``ValueError``.
"""

from __future__ import annotations

__all__ = ["ConfigError", "HardwareError", "PlantDivergedError", "RunStoppedError",
           "SafetyStopError", "constraint_error"]


class ConfigError(ValueError):
    """A parameter violates a documented constraint.

    The message always names the parameter, the constraint and the offending value, e.g.
    ``gains.gamma2 must satisfy 0 < gamma2 < 1, got 1.5``.
    """

    def __init__(self, parameter: str, constraint: str, value: object):
        self.parameter = parameter
        self.constraint = constraint
        self.value = value
        super().__init__(f"{parameter} must satisfy {constraint}, got {value!r}")


def constraint_error(parameter: str, constraint: str, value: object) -> ConfigError:
    """Build a :class:`ConfigError` (kept as a function so call sites read as prose)."""
    return ConfigError(parameter, constraint, value)


class RunStoppedError(RuntimeError):
    """A run that stopped before its requested duration (exit code 1).

    ``cause`` is the one-line reason the CLI prints and the log's ``run_end`` records
    (``"link lost: ..."``, ``"device fault: WATCHDOG"``, ``"non-finite plant state"``).
    """

    def __init__(self, cause: str):
        self.cause = cause
        super().__init__(cause)


class PlantDivergedError(RunStoppedError):
    """The plant's state became non-finite or the simulator reported an instability."""


class SafetyStopError(RunStoppedError):
    """The safety guard stopped the run (a latched stop: rail, force, non-finite command)."""


class HardwareError(RunStoppedError):
    """The rig or its link failed (the hardware adapter's errors subclass this)."""


#: Exit codes of the ``ftsmc`` command line, by exception class (README, "Exit codes").
EXIT_OK = 0
EXIT_RUN_STOPPED = 1
EXIT_USAGE = 2
EXIT_SIGINT = 130
EXIT_SIGTERM = 143
