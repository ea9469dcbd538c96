"""Every error the project raises on purpose, and the command line's exit codes.

They subclass builtins (python-control style) so callers can catch ``ValueError`` (a bad
parameter) or ``RuntimeError`` (a run that stopped). The ``ftsmc`` command line maps them to exit
codes by class (:func:`exit_code`):

====  ======================================================================================
code  meaning (raised as)
====  ======================================================================================
0     the run (or command) finished: the requested duration was reached
1     the run stopped before its duration (:class:`RunStoppedError` and its subclasses): one
      line names the cause (``link lost``, ``device fault: WATCHDOG``, ``non-finite plant
      state``, ``safe stop: ...``); the log is finished and its ``run_end`` says the same
      or its task failed (:class:`TaskFailedError`: ``task failed: the pole is not upright at
      the end ...``); ``summary.json`` is written and the log finished either way
2     usage or configuration error (:class:`ConfigError`): one line names the parameter, the
      constraint and the value; nothing was run
3     a shadow run on hardware (no ``--arm``): the loop ran, the motor was never driven, so
      nothing about the task was tested
130   interrupted by SIGINT (Ctrl-C, ``KeyboardInterrupt``); plant closed, log finished,
      ``summary.json`` written
143   terminated by SIGTERM (:class:`Terminated`); plant closed, log finished, ``summary.json``
      written
====  ======================================================================================
"""

from __future__ import annotations

__all__ = ["EXIT_OK", "EXIT_RUN_STOPPED", "EXIT_SHADOW", "EXIT_SIGINT", "EXIT_SIGTERM",
           "EXIT_USAGE", "ConfigError", "DeadlineMissedError",
           "HardwareError", "PlantDivergedError", "RunStoppedError",
           "SafetyStopError", "TaskFailedError", "Terminated", "constraint_error", "exit_code",
           "stop_error"]


class ConfigError(ValueError):
    """A parameter violates a documented constraint.

    The message always names the parameter, the constraint and the offending value, e.g.
    ``gains.gamma2 must satisfy 0 < gamma2 < 1, got 1.5``.
    """

    def __init__(self, parameter: str, constraint: str, value: object):
        self.parameter = parameter
        self.constraint = constraint
        self.value = value
        super().__init__(f"{parameter} must satisfy {constraint}, got {_short_repr(value)}")


def _short_repr(value: object, limit: int = 120) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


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


class DeadlineMissedError(RunStoppedError):
    """The control loop broke its deadline budget: too many control cycles in a row, or too
    large a share of a window, went without a command in time (``deadline: ...``)."""


class TaskFailedError(RunStoppedError):
    """The run reached its duration but its scenario's task did not hold (exit code 1), e.g.
    ``task failed: the pole is not upright at the end (upright from 2.9 s, lost at 7.1 s)``."""


class Terminated(SystemExit):
    """SIGTERM, raised in the main thread by the process's one SIGTERM guard
    (:mod:`ftsmc.envs.signals`); exit status 128 + 15 = 143.

    A ``SystemExit`` (so a ``BaseException`` like ``KeyboardInterrupt``): ``except Exception``
    blocks let it pass, every ``with`` block on the way out (plant, log) still closes, and a
    script that does not catch it exits with 143 as it would have on the signal itself.
    """

    def __init__(self, code: int = 143):
        super().__init__(code)


#: Exit codes of the ``ftsmc`` command line, by exception class (README, "Exit codes").
EXIT_OK = 0
EXIT_RUN_STOPPED = 1
EXIT_USAGE = 2
EXIT_SHADOW = 3
EXIT_SIGINT = 130
EXIT_SIGTERM = 143


def stop_error(reason: str) -> RunStoppedError:
    """The :class:`RunStoppedError` subclass for a plant's ``stop_reason``.

    The plants' reasons begin with a fixed phrase (``ftsmc.envs.interface``): ``"safe stop"`` (the
    guard), ``"non-finite plant state"`` or ``"simulation unstable"`` (divergence), ``"device"``
    or ``"link"`` (the rig), ``"deadline"`` (the loop's deadline budget).
    """
    lowered = reason.lower()
    if lowered.startswith("safe stop"):
        return SafetyStopError(reason)
    if lowered.startswith(("non-finite plant", "simulation", "mujoco")):
        return PlantDivergedError(reason)
    if lowered.startswith("deadline"):
        return DeadlineMissedError(reason)
    if lowered.startswith(("device", "link", "hardware", "encoder", "sensor")):
        return HardwareError(reason)
    if lowered.startswith("task failed"):
        return TaskFailedError(reason)
    return RunStoppedError(reason)


def exit_code(exc: BaseException) -> int:
    """The exit code for ``exc`` (see the table above); ``None`` of ours: re-raise it."""
    if isinstance(exc, ConfigError):
        return EXIT_USAGE
    if isinstance(exc, RunStoppedError):
        return EXIT_RUN_STOPPED
    if isinstance(exc, KeyboardInterrupt):
        return EXIT_SIGINT
    if isinstance(exc, Terminated):
        return EXIT_SIGTERM
    raise TypeError(f"no exit code for {type(exc).__name__}")
