"""Every error the project raises on purpose, and the command line's exit codes.

They subclass builtins (python-control style) so callers can catch ``ValueError`` (a bad
parameter) or ``RuntimeError`` (a run that stopped). The ``ftsmc`` command line maps them to exit
codes by class (:func:`exit_code`); :data:`EXIT_CODES` says what each code means, the one copy of
that table (``ftsmc --help`` prints it and a test checks README's against it).
"""

from __future__ import annotations

__all__ = ["EXIT_CODES", "EXIT_OK", "EXIT_RUN_STOPPED", "EXIT_SHADOW", "EXIT_SIGINT",
           "EXIT_SIGTERM", "EXIT_USAGE", "ConfigError", "DeadlineMissedError", "HardwareError",
           "MissingExtraError", "PlantDivergedError", "RunStoppedError", "SafetyStopError",
           "TaskFailedError", "Terminated", "constraint_error", "exit_code", "stop_error"]


class ConfigError(ValueError):
    """A parameter violates a documented constraint.

    The message always names the parameter, the constraint and the offending value, e.g.
    ``gains.gamma2 must satisfy 0 < gamma2 < 1, got 1.5``.
    """

    def __init__(self, parameter: str, constraint: str, value: object):
        self.parameter = parameter
        self.constraint = constraint
        self.value = value
        super().__init__(f"{_printable(parameter)} must satisfy {constraint}, got "
                         f"{_short_repr(value)}")


def _printable(name) -> str:
    """``name`` on one line: a key read from a user's file may hold a newline or a control
    character, which would split the one-line message; those are escaped as Python does."""
    text = str(name)
    return text if text.isprintable() else text.encode("unicode_escape").decode("ascii")


def _short_repr(value: object, limit: int = 120) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


class MissingExtraError(ConfigError):
    """A subcommand whose optional extra is not installed (exit code 2).

    The message is the one line to act on: ``identify needs the 'identify' extra: pip install
    'ftsmc[identify]'``.
    """

    def __init__(self, what: str, extra: str):
        super().__init__(what, f"the {extra!r} extra installed", extra)
        self.what = what
        self.extra = extra
        # One sentence instead of ConfigError's "must satisfy ..., got ..." form.
        self.args = (f"{what} needs the {extra!r} extra: pip install 'ftsmc[{extra}]'",)

    def __str__(self) -> str:
        return self.args[0]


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


#: Exit codes of the ``ftsmc`` command line, by exception class (:func:`exit_code`).
EXIT_OK = 0
EXIT_RUN_STOPPED = 1
EXIT_USAGE = 2
EXIT_SHADOW = 3
EXIT_SIGINT = 130
EXIT_SIGTERM = 143

#: What each exit code means: the one table (``ftsmc --help``, README's "Exit codes").
EXIT_CODES: dict[int, str] = {
    EXIT_OK: "done: the command finished (a run reached its requested duration)",
    EXIT_RUN_STOPPED: "a run stopped before its duration (lost link, device fault, missed "
                      "deadlines, non-finite plant state, safety stop): one line `ftsmc: run "
                      "stopped: CAUSE`; or "
                      "its task failed: `ftsmc: task failed: ...`; `summary.json` and the log "
                      "are written either way",
    EXIT_USAGE: "bad input, nothing run: one line naming the parameter, the constraint and the "
                "value (`ftsmc: error: gains.kappa must satisfy 0 < kappa, got -1.0`), or the "
                "extra a subcommand needs",
    EXIT_SHADOW: "a shadow run on hardware (no `--arm`): the loop ran but the motor was never "
                 "driven, so the task was not tested; `summary.json` says so",
    EXIT_SIGINT: "interrupted by SIGINT (Ctrl-C): plant closed (a rig: zero force, disarm), "
                 "log finished, `summary.json` written",
    EXIT_SIGTERM: "terminated by SIGTERM: the same",
}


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
    """The exit code for ``exc`` (see :data:`EXIT_CODES`); not one of ours: ``TypeError``."""
    if isinstance(exc, ConfigError):
        return EXIT_USAGE
    if isinstance(exc, RunStoppedError):
        return EXIT_RUN_STOPPED
    if isinstance(exc, KeyboardInterrupt):
        return EXIT_SIGINT
    if isinstance(exc, Terminated):
        return EXIT_SIGTERM
    raise TypeError(f"no exit code for {type(exc).__name__}")
