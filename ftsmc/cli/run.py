"""``ftsmc run``: run a built-in scenario or a TOML scenario file (a face over
:func:`ftsmc.experiment.session.run_session`)."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING

from ftsmc.cli.extras import require_extra
from ftsmc.errors import EXIT_OK, EXIT_SHADOW, RunStoppedError, Terminated

if TYPE_CHECKING:  # the library is imported when a run starts, not when the CLI does
    from ftsmc.experiment.session import RunRequest, SessionOutcome

__all__ = ["add_serve_port_arguments", "format_summary", "register"]


def format_summary(summary: dict) -> str:
    """A two-column metrics table."""
    lines = [f"{'metric':<28} value", f"{'-' * 28} {'-' * 14}"]
    for key, value in summary.items():
        if isinstance(value, dict):
            value = ", ".join(f"{k}={v}" for k, v in value.items())
        elif isinstance(value, float):
            value = f"{value:.6g}"
        lines.append(f"{key:<28} {value}")
    return "\n".join(lines)


def _backend_args(request: RunRequest) -> list[str]:
    """The logging and backend flags of a run, for the recorded rerun command."""
    from ftsmc.experiment.session import link_flags

    out = [] if request.log_rate_hz is None else ["--log-rate", str(request.log_rate_hz)]
    if request.log_time != "sim":
        out += ["--log-time", request.log_time]
    if request.backend != "hardware":
        return out
    out += ["--backend", "hardware", "--port", request.port]
    if request.calibration:
        out += ["--calibration", request.calibration]
    for flag, value in link_flags(request).items():
        out += [flag, str(value)]
    return out + (["--arm"] if request.arm else [])


def _request(args) -> RunRequest:
    from ftsmc.experiment.session import RunRequest

    return RunRequest(
        scenario=args.scenario, overrides=tuple(args.set or ()), duration_s=args.duration,
        seed=args.seed, out=args.out, overwrite=args.overwrite, log=not args.no_log,
        log_rate_hz=args.log_rate, log_time=args.log_time,
        progress=not args.no_progress, backend=args.backend, port=args.port, arm=args.arm,
        calibration=args.calibration, watchdog_timeout_s=args.watchdog_timeout,
        link_timeout_s=args.link_timeout, realtime_priority=args.realtime_priority,
        rerun_spawn=args.rerun, rerun_connect=args.rerun_connect,
        rerun_serve=args.rerun_serve, rerun_save=args.rerun_save,
        rerun_grpc_port=args.rerun_grpc_port, rerun_web_port=args.rerun_web_port)


def _report(outcome: SessionOutcome, request: RunRequest) -> None:
    print(format_summary(outcome.summary))
    print(f"summary: {outcome.out / 'summary.json'}")
    if outcome.log_path is not None:
        print(f"log: {outcome.log_path}  (ftsmc log info {outcome.log_path}; "
              f"ftsmc view {outcome.log_path})")
    if request.rerun_save:
        print(f"rerun recording: {request.rerun_save}")
    if request.rerun_serve:
        print("rerun: the web viewer keeps serving on 127.0.0.1 after the run; stop it with "
              "the process id printed above (kill PID)")


def add_serve_port_arguments(parser) -> None:
    """``--rerun-grpc-port`` and ``--rerun-web-port`` of ``--rerun-serve`` (run and view)."""
    parser.add_argument("--rerun-grpc-port", type=int, metavar="PORT",
                        help="gRPC port of --rerun-serve (default 9876)")
    parser.add_argument("--rerun-web-port", type=int, metavar="PORT",
                        help="web viewer port of --rerun-serve (default 9090)")


def _check_viewer_extra(args) -> None:
    """The Rerun flags need the viewer extra: say so before anything runs (and, first, that
    ``--rerun`` needs a display: before Rerun is even imported)."""
    if args.rerun:
        from ftsmc.io.viewer_checks import require_display

        require_display("--rerun")
    for flag in ("rerun", "rerun_connect", "rerun_serve", "rerun_save"):
        if getattr(args, flag):
            require_extra(f"run --{flag.replace('_', '-')}", "viewer")


def _run(args) -> int:
    _check_viewer_extra(args)
    from ftsmc.experiment.run_record import rerun_command, run_info
    from ftsmc.experiment.session import run_session

    request = _request(args)

    def info(built, config):
        return run_info(built, config, command=rerun_command(
            request.scenario, list(request.overrides), built.duration_s, built.seed,
            _backend_args(request)))

    try:
        # The command line's own signal handler turns SIGTERM into ftsmc.errors.Terminated.
        outcome = run_session(request, run_info=info, handle_sigterm=False)
    except (RunStoppedError, KeyboardInterrupt, Terminated) as exc:
        # Every stop was recorded (summary.json, a finished log): show it, then main prints
        # the one line of the cause and returns its exit code.
        stopped = getattr(exc, "outcome", None)
        if stopped is not None:
            _report(stopped, request)
            sys.stdout.flush()
        raise
    _report(outcome, request)
    if outcome.summary.get("shadow_run"):
        print("ftsmc: shadow run: the motor was never driven (no --arm), so the task was not "
              "tested", file=sys.stderr)
        return EXIT_SHADOW
    return EXIT_OK


def register(sub) -> None:
    """Add ``ftsmc run`` to the parser."""
    run = sub.add_parser("run", help="run a built-in scenario or a TOML scenario file")
    run.add_argument("scenario", help="built-in name (see `ftsmc list`) or path to a .toml file")
    run.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="override a scenario key, e.g. gains.kappa=10 (repeatable)")
    run.add_argument("--duration", type=float, help="horizon [s]")
    run.add_argument("--seed", type=int, help="seed")
    run.add_argument("--out", help="output folder (default runs/<scenario>); it must be empty "
                     "unless --overwrite")
    run.add_argument("--overwrite", action="store_true",
                     help="reuse a non-empty output folder (its run files are replaced)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument("--no-log", action="store_true", help="do not write DIR/run.mcap")
    run.add_argument("--log-rate", type=float, metavar="HZ",
                     help="log at most HZ rows per second of run (default: every step)")
    run.add_argument("--log-time", choices=("sim", "wall"), default="sim",
                     help="MCAP times from t = 0 (sim, default) or on the wall clock (wall)")
    run.add_argument("--rerun", action="store_true", help="spawn a Rerun viewer, stream live")
    run.add_argument("--rerun-connect", metavar="URL", help="stream to a running Rerun viewer")
    run.add_argument("--rerun-serve", action="store_true",
                     help="serve gRPC and the web viewer on 127.0.0.1 (headless machines)")
    add_serve_port_arguments(run)
    run.add_argument("--rerun-save", metavar="FILE.rrd", help="record to a Rerun file")
    run.add_argument("--backend", choices=("scenario", "hardware"), default="scenario",
                     help="run on the scenario's plant (default) or on a real rig")
    run.add_argument("--port", help="serial port of the rig (with --backend hardware)")
    run.add_argument("--arm", action="store_true",
                     help="allow the hardware motor to be driven (without it: connect, check, "
                          "report, never drive)")
    run.add_argument("--calibration", help="rig calibration TOML (with --backend hardware)")
    run.add_argument("--watchdog-timeout", type=float, metavar="S",
                     help="device watchdog [s] (hardware; default 0.1)")
    run.add_argument("--link-timeout", type=float, metavar="S",
                     help="host-side link time-out [s] (hardware; default 0.25)")
    run.add_argument("--realtime-priority", type=int, metavar="N",
                     help="SCHED_FIFO priority of the control loop (hardware; default 50 with "
                          "locked memory and no garbage collection while armed, where the "
                          "process may use them; 0: off)")
    run.set_defaults(func=_run)
