"""Logs of runs: what a run records about itself, and the ``log`` and ``view`` subcommands.

``ftsmc log info FILE`` prints channels, counts, duration and metadata of an MCAP log;
``ftsmc log recover IN OUT`` turns a truncated log (a killed run) into a valid one;
``ftsmc view RUN.mcap [--save OUT.rrd]`` opens the Rerun viewer on a recorded log with the
project's blueprint, or converts it headless.
"""

from __future__ import annotations

import dataclasses
import math
import shlex

from ftsmc.io import CartPoleGeometry, RunInfo

__all__ = ["register", "rerun_command", "run_info"]


def _gains_record(controller) -> dict:
    law = getattr(controller, "law", controller)
    record = {}
    gains = getattr(law, "gains", None)
    if gains is not None and hasattr(gains, "to_dict"):
        record["ftsmc"] = gains.to_dict()
    sup = getattr(controller, "gains", None)
    if law is not controller and dataclasses.is_dataclass(sup):
        record["supervisor"] = dataclasses.asdict(sup)
    if not record:  # baselines: their constructor constants
        record["baseline"] = {k: v for k, v in vars(controller).items()
                              if isinstance(v, (int, float)) and not isinstance(v, bool)}
    return record


def rerun_command(scenario: str, overrides: list[str], duration_s: float, seed: int,
                  backend_args: list[str] = ()) -> str:
    """The ``ftsmc run`` command line that reproduces a run (resolved duration and seed)."""
    parts = ["ftsmc", "run", scenario]
    for item in overrides:
        parts += ["--set", item]
    parts += ["--duration", f"{duration_s:g}", "--seed", str(seed), *backend_args]
    return shlex.join(parts)


def run_info(built, config: dict, command: str | None = None) -> RunInfo:
    """The :class:`~ftsmc.io.RunInfo` of a built scenario: config, gains, seed, model, geometry,
    and the command line that reruns it."""
    from ftsmc.swingup import MODES

    env = built.env
    geometry = None
    if "theta" in env.observation_spec():
        params = getattr(env, "params", None) or getattr(built.nominal_model, "params", None)
        half = getattr(env, "rail_half_travel_m", None)
        soft = getattr(getattr(env, "guard", None), "soft_rail_limit_m", math.inf)
        if half is None:
            # The env's default soft limit sits 5 cm inside the end stops; an unlimited rail is
            # drawn 50 m long.
            half = soft + 0.05 if math.isfinite(soft) else 50.0
        geometry = CartPoleGeometry.from_parameters(
            params, rail_half_travel_m=float(half), cart_size_m=(0.2, 0.1, 0.08),
            pole_radius_m=0.006, pivot_offset_m=(0.0, -0.062, 0.0))
    spec = getattr(env, "spec", None)
    model_xml = spec.to_xml() if spec is not None and hasattr(spec, "to_xml") else None
    return RunInfo.from_environment(
        built.name, config=config, gains=_gains_record(built.controller), seed=built.seed,
        model_xml=model_xml, geometry=geometry,
        mode_names=dict(MODES) if "mode" in built.controller.internal_fields else {},
        command=command, control_period_s=env.control_timestep())


def _info(args) -> int:
    from ftsmc.io.mcap_log import format_info

    print(format_info(args.file))
    return 0


def _recover(args) -> int:
    from ftsmc.io.mcap_log import recover

    kept = recover(args.input, args.output)
    print(f"recovered {kept} messages into {args.output}")
    return 0


def _view(args) -> int:
    from ftsmc.io.rerun_view import view

    out = view(args.file, save=args.save)
    if args.save:
        print(f"wrote {args.save}")
    elif out is not None:
        print(out)
    return 0


def register(sub) -> None:
    """Add ``log info``, ``log recover`` and ``view`` to the ``ftsmc`` parser."""
    log = sub.add_parser("log", help="inspect or recover MCAP run logs")
    log_sub = log.add_subparsers(dest="log_command", required=True)
    info = log_sub.add_parser("info", help="channels, counts, duration and metadata")
    info.add_argument("file")
    info.set_defaults(func=_info)
    rec = log_sub.add_parser("recover", help="turn a truncated log into a valid one")
    rec.add_argument("input")
    rec.add_argument("output")
    rec.set_defaults(func=_recover)
    view = sub.add_parser("view", help="open a recorded log in the Rerun viewer")
    view.add_argument("file", help="RUN.mcap")
    view.add_argument("--save", metavar="OUT.rrd", help="convert headless instead of viewing")
    view.set_defaults(func=_view)
