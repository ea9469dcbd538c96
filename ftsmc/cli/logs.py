"""The ``log`` and ``view`` subcommands (what a run records about itself is
:mod:`ftsmc.experiment.run_record`).

``ftsmc log info FILE`` prints channels, counts, duration and metadata of an MCAP log, and
exits 0 when it is complete, 1 when it is INCOMPLETE or DAMAGED, 2 when it is unreadable;
``ftsmc log recover IN OUT`` turns a cut or damaged log into a valid one (never touching IN,
and OUT only once the new file is complete);
``ftsmc view RUN.mcap [--save OUT.rrd]`` opens the Rerun viewer on a recorded log with the
project's blueprint, or converts it headless.
"""

from __future__ import annotations

import os
import sys

from ftsmc.cli.extras import require_extra
from ftsmc.cli.run import add_serve_port_arguments

__all__ = ["register"]


def _print(text: str) -> None:
    """Print to stdout; a reader that closed the pipe early (``| head``) is not an error."""
    try:
        sys.stdout.write(text + "\n")
        sys.stdout.flush()
    except BrokenPipeError:
        # Point stdout at /dev/null so the interpreter's final flush does not fail again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


def _info(args) -> int:
    """Exit 0 for a complete log, 1 for an INCOMPLETE or DAMAGED one (its ``lost:`` and
    ``damage:`` lines say what); an unreadable file raises ConfigError (exit 2)."""
    from ftsmc.io.mcap_info import format_info, info

    d = info(args.file)
    _print(format_info(d))
    return 0 if d["complete"] else 1


def _recover(args) -> int:
    from ftsmc.io.mcap_recover import recover

    _print("\n".join(recover(args.input, args.output).lines()))
    return 0


def _view(args) -> int:
    from ftsmc.io.viewer_checks import check_view_target

    # Before the viewer's packages load (seconds): no display, a busy port say so at once.
    ports = check_view_target(args.save, args.rerun_serve, args.rerun_grpc_port,
                              args.rerun_web_port)
    require_extra("view", "viewer")
    from ftsmc.io.rerun_view import view

    out = view(args.file, save=args.save, serve_ports=ports)
    if args.save:
        _print(f"wrote {args.save}")
    elif out is not None:
        _print(str(out))
    return 0


def register(sub) -> None:
    """Add ``log info``, ``log recover`` and ``view`` to the ``ftsmc`` parser."""
    log = sub.add_parser("log", help="inspect or recover MCAP run logs")
    log_sub = log.add_subparsers(dest="log_command", required=True)
    info = log_sub.add_parser(
        "info", help="channels, counts, duration and metadata",
        description="Channels, counts, duration and metadata of an MCAP log. Exit status: 0 "
                    "complete, 1 INCOMPLETE or DAMAGED (the lost: and damage: lines say what "
                    "is lost), 2 not a readable MCAP file.")
    info.add_argument("file")
    info.set_defaults(func=_info)
    rec = log_sub.add_parser("recover", help="turn a truncated log into a valid one")
    rec.add_argument("input")
    rec.add_argument("output")
    rec.set_defaults(func=_recover)
    view = sub.add_parser("view", help="open a recorded log in the Rerun viewer")
    view.add_argument("file", help="RUN.mcap")
    view.add_argument("--save", metavar="OUT.rrd", help="convert headless instead of viewing")
    view.add_argument("--rerun-serve", action="store_true",
                      help="serve the log to the web viewer on 127.0.0.1 (headless machines; "
                           "the server keeps running: kill PID stops it)")
    add_serve_port_arguments(view)
    view.set_defaults(func=_view)
