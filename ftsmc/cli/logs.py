"""Logs of runs: what a run records about itself, and the ``log`` and ``view`` subcommands.

``ftsmc log info FILE`` prints channels, counts, duration and metadata of an MCAP log;
``ftsmc log recover IN OUT`` turns a cut or damaged log into a valid one (never touching IN,
and OUT only once the new file is complete);
``ftsmc view RUN.mcap [--save OUT.rrd]`` opens the Rerun viewer on a recorded log with the
project's blueprint, or converts it headless.
"""

from __future__ import annotations

import dataclasses
import os
import shlex
import sys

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


def _geometry(env, params, model_xml: str | None) -> CartPoleGeometry:
    """Geometry of the 3D scene, from the model the run simulated.

    A MuJoCo run: everything from the compiled MJCF (:func:`ftsmc.io.urdf.geometry_from_mjcf`).
    Any other cart-pendulum (the analytic plant, a rig): the stock MJCF's drawing sizes with the
    plant's own pole length and masses.
    """
    from ftsmc.io.urdf import geometry_from_mjcf

    if model_xml is not None:
        return geometry_from_mjcf(model_xml)
    import models

    stock = geometry_from_mjcf(models.model_path().read_text())
    if params is None:
        return stock
    return dataclasses.replace(stock, pole_length_m=params.pole_length_m,
                               cart_mass_kg=params.cart_mass_kg, pole_mass_kg=params.pole_mass_kg)


def run_info(built, config: dict, command: str | None = None) -> RunInfo:
    """The :class:`~ftsmc.io.RunInfo` of a built scenario: config, gains, seed, model, geometry,
    and the command line that reruns it."""
    from ftsmc.swingup import MODES

    env = built.env
    spec = getattr(env, "spec", None)
    model_xml = spec.to_xml() if spec is not None and hasattr(spec, "to_xml") else None
    geometry = None
    if "theta" in env.observation_spec():
        params = getattr(env, "params", None) or getattr(built.nominal_model, "params", None)
        geometry = _geometry(env, params, model_xml)
    return RunInfo.from_environment(
        built.name, config=config, gains=_gains_record(built.controller), seed=built.seed,
        model_xml=model_xml, geometry=geometry,
        mode_names=dict(MODES) if "mode" in built.controller.internal_fields else {},
        command=command, control_period_s=env.control_timestep())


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
    from ftsmc.io.mcap_info import format_info, info

    _print(format_info(info(args.file)))
    return 0


def _recover(args) -> int:
    from ftsmc.io.mcap_recover import recover

    _print("\n".join(recover(args.input, args.output).lines()))
    return 0


def _view(args) -> int:
    from ftsmc.io.rerun_view import view

    out = view(args.file, save=args.save)
    if args.save:
        _print(f"wrote {args.save}")
    elif out is not None:
        _print(str(out))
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
