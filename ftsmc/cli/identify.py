"""``ftsmc identify LOG.mcap [LOG2.mcap ...] --out DIR [--validate HELD_OUT.mcap]``.

Fits the rig's masses, pole length, friction, damping, motor map and measurement delay to
logged runs with ``mujoco.sysid`` and writes ``DIR/rig.xml``, ``DIR/calibration.toml``,
``DIR/nominal.toml``, ``DIR/twin.toml``, ``DIR/identified.json`` and ``DIR/report.html``
(:mod:`ftsmc.experiment.identification`). Exit codes: 0 done (also when the time limit cut the
fit short: the result says so), 2 bad input (one line naming the parameter).
"""

from __future__ import annotations

import argparse
import shlex

from ftsmc.cli.extras import require_extra
from ftsmc.errors import ConfigError

__all__ = ["register"]


def register(subparsers) -> None:
    """Add the ``identify`` subcommand."""
    p = subparsers.add_parser("identify", help="identify the rig from logged runs (MCAP)",
                              description="Fit the rig (masses, pole length, friction, damping, "
                              "motor map, delay) to logged runs with mujoco.sysid.")
    p.add_argument("logs", nargs="+", metavar="LOG.mcap", help="runs to fit (e.g. ftsmc run "
                   "excite)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--validate", action="append", metavar="HELD_OUT.mcap",
                   help="held-out run replayed with the fit, not fitted (repeatable)")
    p.add_argument("--fit", help="comma-separated parameters to fit (default: all but "
                   "force_gain); see identified.json for the names")
    p.add_argument("--start", action="append", metavar="NAME=VALUE",
                   help="start (and, if not fitted, fixed) value of a parameter (repeatable)")
    p.add_argument("--cart-mass-kg", type=float, help="weighed cart mass [kg]: fixes it and "
                   "fits the motor gain instead")
    p.add_argument("--calibration", help="calibration TOML the logs were recorded with "
                   "(default: the one a hardware log names, else the reference rig's)")
    p.add_argument("--chunk-s", type=float, default=1.0, help="replay length [s] (default 1)")
    p.add_argument("--max-iters", type=int, default=40, help="iteration cap (default 40)")
    p.add_argument("--time-limit-s", type=float, default=90.0,
                   help="wall-clock cap of the optimisation [s] (default 90)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_identify)


def _identify(args: argparse.Namespace) -> int:
    require_extra("identify", "identify")
    from ftsmc.experiment.identification.fit import DEFAULT_FIT, FitOptions
    from ftsmc.experiment.identification.identify import identify
    from ftsmc.experiment.identification.parameters import BY_NAME

    names = DEFAULT_FIT if args.fit is None else tuple(
        n.strip() for n in args.fit.split(",") if n.strip())
    options = FitOptions(fit=names, start=_starts(args.start or []),
                         known_cart_mass_kg=args.cart_mass_kg, chunk_s=args.chunk_s,
                         max_iters=args.max_iters, time_limit_s=args.time_limit_s,
                         progress=not args.no_progress)
    words = [*args.logs, "--out", args.out]
    for path in args.validate or []:
        words += ["--validate", path]
    command = "ftsmc identify " + " ".join(shlex.quote(str(w)) for w in words)
    done = identify(args.logs, args.out, validate=args.validate, options=options,
                    calibration=args.calibration, command=command)
    r = done.result
    print(f"{'parameter':<24} {'value':>12} {'95 % +-':>10}  unit")
    for name in r.free:
        print(f"{name:<24} {r.values[name]:>12.6g} {r.intervals[name]:>10.3g}  "
              f"{BY_NAME[name].unit}")
    print(f"fit: {r.iterations} iterations, {r.elapsed_s:.1f} s, {r.stopped}; replay RMS "
          f"x {1e3 * r.rms['x_rms_m']:.3g} mm, theta {1e3 * r.rms['theta_rms_rad']:.3g} mrad "
          f"(start model: {1e3 * r.rms_start['x_rms_m']:.3g} mm, "
          f"{1e3 * r.rms_start['theta_rms_rad']:.3g} mrad)")
    if done.validation is not None:
        v = done.validation
        print(f"held out: replay RMS x {1e3 * v['replay_rms']['x_rms_m']:.3g} mm, theta "
              f"{1e3 * v['replay_rms']['theta_rms_rad']:.3g} mrad (start model: "
              f"{1e3 * v['replay_rms_start']['x_rms_m']:.3g} mm, "
              f"{1e3 * v['replay_rms_start']['theta_rms_rad']:.3g} mrad)")
    for kind, path in done.paths.items():
        print(f"{kind}: {path}")
    return 0


def _starts(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        name, sep, raw = item.partition("=")
        try:
            out[name.strip()] = float(raw)
        except ValueError:
            raise ConfigError("--start", "NAME=NUMBER", item) from None
        if not sep:
            raise ConfigError("--start", "NAME=NUMBER", item)
    return out
