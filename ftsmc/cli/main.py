"""The ftsmc command line: one tool for runs, the paper's reproduction and benchmarks.

This module only builds the parser (one module per subcommand, each with ``register(sub)``,
listed in :data:`SUBCOMMANDS`) and maps exceptions to exit codes by class: the codes and what
each means are :data:`ftsmc.errors.EXIT_CODES`, the one table (``ftsmc --help`` prints it, and
a test checks README's copy against it).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys

from ftsmc.cli import (
    bench,
    compare,
    evaluate,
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
from ftsmc.cli.glfw_library import name_bundled_glfw
from ftsmc.errors import (
    EXIT_CODES,
    EXIT_OK,
    EXIT_RUN_STOPPED,
    EXIT_SIGINT,
    EXIT_SIGTERM,
    EXIT_USAGE,
    ConfigError,
    MissingExtraError,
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
               tune, evaluate, identify, examples)


def _version() -> str:
    import importlib.metadata  # only for --version: 50 ms of every start otherwise

    try:
        return importlib.metadata.version("ftsmc")
    except importlib.metadata.PackageNotFoundError:  # run from a source tree, not installed
        return "unknown (not installed)"


class _VersionAction(argparse.Action):
    """``--version``: looks the version up when asked, not when the parser is built."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                 help="show the version and exit"):
        super().__init__(option_strings, dest, nargs=0, default=default, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"{parser.prog} {_version()}")  # on stdout, as argparse's own version action
        parser.exit()


class SubcommandParser(argparse.ArgumentParser):
    """The parser of each subcommand. :meth:`defer_arguments` lets a subcommand whose flags are
    made from a heavy module (the emulator's options) add them only when it is the command
    parsed or its help is printed, so ``ftsmc --help`` and every other command skip that import."""

    def defer_arguments(self, add_arguments) -> None:
        """Call ``add_arguments(self)`` before this parser is first used."""
        self._pending = add_arguments

    def _add_pending(self) -> None:
        pending = getattr(self, "_pending", None)
        if pending is not None:
            self._pending = None
            pending(self)

    def parse_known_args(self, args=None, namespace=None):
        self._add_pending()
        return super().parse_known_args(args, namespace)

    def format_help(self) -> str:
        self._add_pending()
        return super().format_help()

    def format_usage(self) -> str:
        self._add_pending()
        return super().format_usage()


def exit_code_help() -> str:
    """The exit-code table as ``ftsmc --help`` prints it (from :data:`ftsmc.errors.EXIT_CODES`)."""
    import textwrap

    rows = (textwrap.fill(text.replace("`", ""), 94, initial_indent=f"  {code:<4} ",
                          subsequent_indent=" " * 7) for code, text in EXIT_CODES.items())
    return "exit codes:\n" + "\n".join(rows)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ftsmc", description=__doc__.splitlines()[0],
                                     epilog=exit_code_help(),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=SubcommandParser)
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


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """``warnings.showwarning`` of the command line: one line ``ftsmc: MESSAGE`` (a category
    other than UserWarning named before it), without Python's file and line."""
    text = " ".join(str(message).split())
    if category is not None and category is not UserWarning:
        text = f"{category.__name__}: {text}"
    try:
        print(f"ftsmc: {text}", file=sys.stderr if file is None else file)
    except (OSError, ValueError):  # stderr closed: a notice is not worth failing the command
        pass


@contextlib.contextmanager
def _plain_warnings():
    """Python warnings (a shadow run's notice, a library's) as one plain line each while a
    command runs; the previous hook comes back after it (tests call ``main`` in-process)."""
    import warnings

    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        yield


def _fail(prefix: str, message: str, code: int) -> int:
    # One line, whatever the message holds.
    print(f"ftsmc: {prefix}{' '.join(str(message).split())}", file=sys.stderr)
    return code


def main(argv: list[str] | None = None) -> int:
    name_bundled_glfw()  # before anything imports MuJoCo (ftsmc.cli.glfw_library says why)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with _sigterm_raises(), _plain_warnings():
            return args.func(args)
    except MissingExtraError as exc:
        return _fail("", str(exc), EXIT_USAGE)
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
