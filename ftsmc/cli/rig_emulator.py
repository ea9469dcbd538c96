"""``ftsmc rig-emulator``: the cart-pendulum device on a pseudo-terminal, backed by MuJoCo.

::

    ftsmc rig-emulator --link /tmp/rig      # then: ftsmc.envs.make("hardware", port="/tmp/rig")
    ftsmc rig-emulator --link /tmp/rig --drop-rate 0.01 --late-host-every 100 --late-host-s 6e-4
    ftsmc rig-emulator --link /tmp/rig --device firmware-qemu   # the C firmware (make firmware)

It runs until SIGINT or SIGTERM (motor off, stats written, link removed). Every flag is a field
of :class:`ftsmc.envs.emulator.EmulatorOptions`; ``docs/hardware.md`` describes them.
"""

from __future__ import annotations

import argparse
from dataclasses import MISSING, fields
from typing import Any

__all__ = ["register"]


def register(subparsers) -> None:
    """Add the ``rig-emulator`` subcommand (listed in ``SUBCOMMANDS`` of :mod:`ftsmc.cli.main`)."""
    parser = subparsers.add_parser(
        "rig-emulator", help="emulate the rig's microcontroller on a pty (MuJoCo, real time)",
        description=__doc__.splitlines()[0])
    # The flags are made from EmulatorOptions, whose package imports the emulator and numpy:
    # added when this subcommand is parsed, so that `ftsmc --help` imports neither.
    parser.defer_arguments(_add_arguments)
    parser.set_defaults(func=_main)


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--link`` and one flag per :class:`EmulatorOptions` field, so the flags can never miss
    an option (``EmulatorOptions.to_args`` writes the same flags back for a child process)."""
    from ftsmc.envs.emulator import DEVICES, FLAG_HELP, STUCK_SENSORS, EmulatorOptions

    parser.add_argument("--link", required=True,
                        help="path of the symlink to the emulated port (the host opens it)")
    for f in fields(EmulatorOptions):
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not MISSING else None
        help_text = FLAG_HELP.get(f.name, "")
        if isinstance(default, bool):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=default,
                                help=help_text)
            continue
        kind = {"int": int, "float": float}.get(str(f.type).split(" ")[0], str)
        if f.name == "device_id":
            kind = _int_any_base
        extra: dict[str, Any] = {}
        if f.name == "stuck_sensor":
            extra["choices"] = STUCK_SENSORS
        elif f.name == "device":
            extra["choices"] = DEVICES
        parser.add_argument(flag, type=kind, default=default,
                            help=f"{help_text} (default {default!r})", **extra)


def _int_any_base(text: str) -> int:
    return int(text, 0)


def _main(args: argparse.Namespace) -> int:
    from ftsmc.envs.emulator import EmulatorOptions, serve

    options = EmulatorOptions(**{f.name: getattr(args, f.name) for f in fields(EmulatorOptions)})
    return serve(args.link, options)
