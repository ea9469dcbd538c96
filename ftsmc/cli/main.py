"""The ftsmc command line: one tool for runs, the paper's reproduction and benchmarks.

This module only builds the parser (one module per subcommand, each with ``register(sub)``,
listed in :data:`SUBCOMMANDS`) and maps exceptions to exit codes by class
(:mod:`ftsmc.errors`):

- 0: done (the run reached its duration);
- 1: the run stopped on the way (a lost link, a device fault, a diverging plant, a safety stop):
  one line ``ftsmc: run stopped: CAUSE``, the plant closed and the log finished;
- 2: a usage or configuration error: one line ``ftsmc: error: NAME must satisfy ..., got ...``;
- 130: SIGINT (Ctrl-C); 143: SIGTERM -- the plant closed and the log finished either way.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import os
import sys

from ftsmc.cli import (
    bench,
    compare,
    examples,
    identify,
    logs,
    reproduce,
    rig,
    rig_emulator,
    run,
    sweep,
    tune,
)
from ftsmc.cli import list as list_command
from ftsmc.errors import (
    EXIT_OK,
    EXIT_RUN_STOPPED,
    EXIT_SIGINT,
    EXIT_SIGTERM,
    EXIT_USAGE,
    ConfigError,
    RunStoppedError,
    TaskFailedError,
    Terminated,
)

__all__ = ["EXIT_RUN_FAILED", "EXIT_USAGE", "SUBCOMMANDS", "build_parser", "main"]

#: Kept for callers of the earlier name.
EXIT_RUN_FAILED = EXIT_RUN_STOPPED

#: Every subcommand module (``register(subparsers)``), in the order ``ftsmc -h`` lists them.
#: A new subcommand is one module and one entry here.
SUBCOMMANDS = (run, list_command, reproduce, compare, bench, logs, rig, rig_emulator, sweep,
               tune, identify, examples)


def _version() -> str:
    try:
        return importlib.metadata.version("ftsmc")
    except importlib.metadata.PackageNotFoundError:  # run from a source tree, not installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ftsmc", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    for module in SUBCOMMANDS:
        module.register(sub)
    return parser


def _sigterm_raises():
    """SIGTERM raises :class:`~ftsmc.errors.Terminated` in the main thread while a command runs,
    through the process's one SIGTERM guard (:mod:`ftsmc.envs.signals`, which a hardware
    adapter and a log's ``run_guard`` hold too), so every ``with`` block on the way out
    closes."""
    from ftsmc.envs.signals import sigterm_guard

    return sigterm_guard()


def _fail(prefix: str, message: str, code: int) -> int:
    # One line, whatever the message holds.
    print(f"ftsmc: {prefix}{' '.join(str(message).split())}", file=sys.stderr)
    return code


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with _sigterm_raises():
            return args.func(args)
    except ConfigError as exc:
        return _fail("error: ", str(exc), EXIT_USAGE)
    except TaskFailedError as exc:  # the run reached its duration; its cause says what failed
        return _fail("", exc.cause, EXIT_RUN_STOPPED)
    except RunStoppedError as exc:
        return _fail("run stopped: ", exc.cause, EXIT_RUN_STOPPED)
    except KeyboardInterrupt:
        return _fail("", "interrupted (SIGINT)", EXIT_SIGINT)
    except Terminated:
        return _fail("", "terminated (SIGTERM)", EXIT_SIGTERM)
    except BrokenPipeError:
        # The reader went away (``ftsmc log info F | head -1``): not an error of ours.
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except ValueError as exc:
        # Plant options still checked by a plant's own code (not yet a ConfigError).
        return _fail("error: ", f"{type(exc).__name__}: {exc}", EXIT_USAGE)
    except (RuntimeError, OSError) as exc:
        # A runtime failure not yet given a RunStoppedError class (a rig's link, a simulator).
        return _fail("run stopped: ", f"{type(exc).__name__}: {exc}", EXIT_RUN_STOPPED)


if __name__ == "__main__":
    sys.exit(main())
