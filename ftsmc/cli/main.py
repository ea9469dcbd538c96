"""The ``ftsmc`` command line: one tool for runs, the paper's reproduction and benchmarks.

Bad scenario files or overrides print one line (``ftsmc: error: ...``) and exit with code 2; a
run that stops on the way (a lost hardware link, a device fault, a diverging simulation) prints
``ftsmc: run stopped: ...`` and exits with code 1, its log finished.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ftsmc.cli import logs, rig_emulator
from ftsmc.errors import ConfigError
from ftsmc.experiment import sweep, tune
from ftsmc.experiment.fileio import jsonable

__all__ = ["main"]

EXIT_USAGE = 2
EXIT_RUN_FAILED = 1



def _run(args) -> int:
    from ftsmc.experiment import runner, scenarios

    config = scenarios.load_scenario(args.scenario)
    config = scenarios.apply_overrides(config, args.set or [])
    if args.backend == "hardware":
        config = _on_hardware(config, args)
    elif args.port or args.arm or args.calibration:
        raise ConfigError("--port/--arm/--calibration", "only with --backend hardware",
                          args.backend)
    built = scenarios.build(config, duration_s=args.duration, seed=args.seed)
    out = Path(args.out or f"runs/{built.name}")
    out.mkdir(parents=True, exist_ok=True)
    from ftsmc.cli.logs import rerun_command, run_info
    from ftsmc.io import make_sink, run_guard

    log_path = None if args.no_log else out / "run.mcap"
    sink = make_sink(log_path, rerun_spawn=args.rerun, rerun_connect=args.rerun_connect,
                     rerun_serve=args.rerun_serve, rerun_save=args.rerun_save,
                     log_rate_hz=args.log_rate, time_base=args.log_time)
    # The environment's context closes it on every way out (a hardware rig: zero force, disarm).
    with built.env, run_guard(sink):
        result = runner.run_closed_loop(
            built.env, built.controller, built.reference, state_keys=built.state_keys,
            duration_s=built.duration_s, nominal_model=built.nominal_model,
            progress=not args.no_progress, sinks=[sink],
            run_info=run_info(built, config, command=rerun_command(
                args.scenario, args.set or [], built.duration_s, built.seed,
                _hardware_args(args))),
        )
    summary = {"scenario": built.name, "plant": config["plant"],
               "controller": built.controller.name, "seed": built.seed, **result.summary}
    (out / "summary.json").write_text(json.dumps(jsonable(summary), indent=2) + "\n")
    (out / "scenario.json").write_text(json.dumps(jsonable(config), indent=2) + "\n")
    print(format_summary(summary))
    print(f"summary: {out / 'summary.json'}")
    if log_path is not None:
        print(f"log: {log_path}  (ftsmc log info {log_path}; ftsmc view {log_path})")
    if args.rerun_save:
        print(f"rerun recording: {args.rerun_save}")
    if args.rerun_serve:
        print("rerun: the web viewer keeps serving on 127.0.0.1 after the run; stop it with "
              "the process id printed above (kill PID)")
    return 0


def _hardware_args(args) -> list[str]:
    """The backend flags of a hardware run, for the recorded rerun command."""
    if args.backend != "hardware":
        return []
    out = ["--backend", "hardware", "--port", args.port]
    if args.calibration:
        out += ["--calibration", args.calibration]
    return out + (["--arm"] if args.arm else [])


def _on_hardware(config: dict, args) -> dict:
    """The same scenario with its cart-pendulum plant replaced by the hardware adapter."""
    if not args.port:
        raise ConfigError("--port", "a serial port path with --backend hardware", args.port)
    from ftsmc.experiment.hardware_backend import hardware_plant_options
    out = dict(config)
    out["plant_options"] = hardware_plant_options(dict(config.get("plant_options", {})),
                                                  port=args.port, arm=bool(args.arm),
                                                  calibration=args.calibration)
    out["plant"] = "hardware"
    return out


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


def _reproduce(args) -> int:
    from ftsmc.reports.reproduce import reproduce

    report = reproduce(Path(args.out), duration_s=args.duration, progress=not args.no_progress)
    print(f"report: {report}")
    return 0


def _bench(args) -> int:
    from ftsmc.bench.suite import format_bench, run_bench

    results = run_bench(quick=args.quick)
    print(json.dumps(jsonable(results), indent=2) if args.json else format_bench(results))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ftsmc", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a built-in scenario or a TOML scenario file")
    run.add_argument("scenario", help="built-in name (see `ftsmc list`) or path to a .toml file")
    run.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="override a scenario key, e.g. gains.kappa=10 (repeatable)")
    run.add_argument("--duration", type=float, help="horizon [s]")
    run.add_argument("--seed", type=int, help="seed")
    run.add_argument("--out", help="output folder (default runs/<scenario>)")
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
    run.add_argument("--rerun-save", metavar="FILE.rrd", help="record to a Rerun file")
    run.add_argument("--backend", choices=("scenario", "hardware"), default="scenario",
                     help="run on the scenario's plant (default) or on a real rig")
    run.add_argument("--port", help="serial port of the rig (with --backend hardware)")
    run.add_argument("--arm", action="store_true",
                     help="allow the hardware motor to be driven (without it: connect, check, "
                          "report, never drive)")
    run.add_argument("--calibration", help="rig calibration TOML (with --backend hardware)")
    run.set_defaults(func=_run)

    rep = sub.add_parser("reproduce", help="regenerate Tables 1-2 and Figs. 2-7, 9-14")
    rep.add_argument("--out", required=True, help="output folder")
    rep.add_argument("--duration", type=float, default=20.0, help="horizon [s] (default 20)")
    rep.add_argument("--no-progress", action="store_true")
    rep.set_defaults(func=_reproduce)

    bench = sub.add_parser("bench", help="controller step time and closed-loop throughput")
    bench.add_argument("--json", action="store_true", help="print JSON")
    bench.add_argument("--quick", action="store_true", help="fewer repetitions")
    bench.set_defaults(func=_bench)

    lst = sub.add_parser("list", help="list built-in scenarios, controllers and plants")
    lst.set_defaults(func=_list)
    for module in (logs, rig_emulator, sweep, tune):
        module.register(sub)
    return parser


def _list(args) -> int:
    import envs
    from ftsmc.experiment.scenarios import BUILTIN_SCENARIOS
    from ftsmc.factory import CONTROLLERS

    print("scenarios:")
    for name, cfg in BUILTIN_SCENARIOS.items():
        print(f"  {name:<20} {cfg.get('description', '')}")
    print("controllers:")
    for name, text in CONTROLLERS.items():
        print(f"  {name:<20} {text}")
    print("plants:", ", ".join(envs.PLANTS))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, ValueError, FileNotFoundError) as exc:
        print(f"ftsmc: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (RuntimeError, OSError) as exc:
        # A run that stops on the way (a lost hardware link, a latched device fault, a MuJoCo
        # divergence): the plant was closed and the log finished on the way out.
        print(f"ftsmc: run stopped: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_RUN_FAILED
    except KeyboardInterrupt:
        print("ftsmc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
