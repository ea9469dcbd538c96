"""``ftsmc evaluate CONTROLLER... --out DIR``: the score card of any controller against the
built-ins (nominal metrics, one-factor robustness curves, the Monte Carlo box); with
``--backend gym`` the card of the Gymnasium task, with ``--backend hardware`` the card of armed
runs on a rig.

The library behind it is :func:`ftsmc.reports.scorecard.scorecard` (and
:mod:`ftsmc.experiment.evaluate_gym`, :mod:`ftsmc.experiment.evaluate_hardware`);
docs/evaluate.md explains every criterion. Exit codes: 0 done, 1 a hardware run stopped early
(the card is written and names it), 2 a bad controller or flag; see :mod:`ftsmc.cli.main`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ftsmc.cli.sweep import add_executor_arguments, check_executor_extra

__all__ = ["register"]


def register(subparsers) -> None:
    """Add ``ftsmc evaluate`` to the CLI (listed in ``SUBCOMMANDS`` of :mod:`ftsmc.cli.main`)."""
    p = subparsers.add_parser("evaluate", help="score card of controllers against the "
                              "built-ins", description=__doc__.splitlines()[0])
    p.add_argument("controllers", nargs="+", metavar="CONTROLLER",
                   help="a built-in (remark3, thm4, lqr, smc, ntsm, pd) or your class, "
                   "package.module:Class or path/to/file.py:Class")
    p.add_argument("--out", required=True, help="output folder of the card")
    p.add_argument("--backend", choices=("scenario", "gym", "hardware"), default="scenario",
                   help="scenario: the simulated card (default); gym: episodes of a "
                   "Gymnasium task; hardware: armed runs on --port")
    p.add_argument("--quick", action="store_true", help="a small card: 3 levels per factor, "
                   "1 run per level, 8 box runs, Remark 3 and LQR only (smoke tests, CI)")
    p.add_argument("--baselines", help="comma-separated built-ins beside the controllers "
                   "(default: all, or remark3,lqr with --quick, gym or hardware; '' = none)")
    p.add_argument("--scenario", default="swingup", help="the task (default swingup)")
    p.add_argument("--seed", type=int, default=0, help="seed of the runs (default 0)")
    p.add_argument("--gym-id", default="ftsmc/CartPoleSwingup-v1",
                   help="gym: the task (ftsmc/CartPoleSwingup-v1 at 50 Hz, default, or "
                   "ftsmc/CartPole-v0 at 1 kHz)")
    p.add_argument("--episodes", type=int, default=10, help="gym: episodes (default 10)")
    p.add_argument("--box", action="store_true", help="gym: draw every episode from the "
                   "robustness box (as docs/gym.md's PPO evaluation; else the nominal task)")
    p.add_argument("--port", help="hardware: serial port of the rig or the emulator")
    p.add_argument("--arm", action="store_true", help="hardware: drive the motor (required)")
    p.add_argument("--calibration", help="hardware: rig calibration TOML")
    p.add_argument("--runs", type=int, default=3, help="hardware: runs per controller "
                   "(default 3)")
    p.add_argument("--duration", type=float, default=15.0,
                   help="hardware: seconds per run (default 15)")
    p.add_argument("--watchdog-timeout", type=float, help="hardware: device watchdog [s]")
    p.add_argument("--link-timeout", type=float, help="hardware: host link time-out [s]")
    p.add_argument("--realtime-priority", type=int, help="hardware: SCHED_FIFO priority")
    add_executor_arguments(p)
    p.set_defaults(func=_evaluate_command)


def _controllers(args) -> dict[str, dict[str, str]]:
    from ftsmc.experiment.evaluate import QUICK_BUILTINS, labelled_controllers

    if args.baselines is not None:
        baselines = tuple(b for b in args.baselines.split(",") if b)
    else:
        baselines = QUICK_BUILTINS
    return labelled_controllers(args.controllers, baselines)


#: The files a card writes into ``--out``, by backend.
CARD_FILES = {"scenario": ("scorecard.json", "scorecard.md", "scorecard.html"),
              "gym": ("gym_card.json", "gym_card.md"),
              "hardware": ("hardware_card.json", "hardware_card.md")}


def _check_card_outputs(args, out: Path) -> None:
    """Before any run: ``--out`` is a folder (or absent) and none of the card's files is a link,
    a folder, a device or one of the command's inputs (a controller file, the scenario file),
    so that no finished run is lost to a bad path and no output overwrites an input."""
    from ftsmc.errors import ConfigError
    from ftsmc.io.output_paths import check_output_file

    if out.exists() and not out.is_dir():
        raise ConfigError("--out", "a folder (the card's files go into it)", str(out))
    inputs = [(f"CONTROLLER {c}", c.rsplit(":", 1)[0]) for c in args.controllers
              if c.rsplit(":", 1)[0].endswith(".py")]
    inputs.append(("--scenario", args.scenario))
    for name in CARD_FILES[args.backend]:
        check_output_file(out / name, f"--out: {name}", inputs)


def _evaluate_command(args) -> int:
    out = Path(args.out)
    _check_card_outputs(args, out)
    if args.backend == "gym":
        from ftsmc.experiment.evaluate_gym import gym_scores
        from ftsmc.reports.scorecard_backends import gym_markdown, write_backend_card

        card = gym_scores(_controllers(args), gym_id=args.gym_id, episodes=args.episodes,
                          seed=args.seed, box=args.box)
        paths = write_backend_card(card, out)
        print(gym_markdown(card))
        print(f"card: {', '.join(map(str, paths))}")
        return 0
    if args.backend == "hardware":
        return _hardware(args, out)
    from ftsmc.reports.scorecard import markdown, scorecard

    check_executor_extra(args)
    baselines = None if args.baselines is None else tuple(
        b for b in args.baselines.split(",") if b)
    card = scorecard(args.controllers, out, quick=args.quick, scenario=args.scenario,
                     executor=args.executor, workers=args.workers, seed=args.seed,
                     baselines=baselines)
    print(markdown(card))
    print(f"card: {out / 'scorecard.md'}, {out / 'scorecard.json'}, {out / 'scorecard.html'}")
    return 0


def _hardware(args, out: Path) -> int:
    from ftsmc.errors import EXIT_OK, EXIT_RUN_STOPPED, ConfigError
    from ftsmc.experiment.evaluate_hardware import hardware_scores
    from ftsmc.experiment.hardware_backend import session_options
    from ftsmc.reports.scorecard_backends import hardware_markdown, write_backend_card

    if not args.port:
        raise ConfigError("--port", "a serial port path with --backend hardware", args.port)
    session = session_options(args.watchdog_timeout, args.link_timeout, args.realtime_priority)
    card = hardware_scores(_controllers(args), out, port=args.port, arm=args.arm,
                           calibration=args.calibration, runs=args.runs,
                           duration_s=args.duration, session=session)
    paths = write_backend_card(card, out)
    print(hardware_markdown(card))
    print(f"card: {', '.join(map(str, paths))}")
    stopped = [r for b in card["controllers"].values() for r in b["runs"] if r["stopped"]]
    for r in stopped:
        print(f"ftsmc: run stopped: {r['controller']} ({r['folder']}): {r['stopped']}",
              file=sys.stderr)
    return EXIT_RUN_STOPPED if stopped else EXIT_OK
