"""``ftsmc rig-emulator``: the cart-pendulum device on a pseudo-terminal, backed by MuJoCo.

::

    ftsmc rig-emulator --link /tmp/rig      # then: ftsmc.envs.make("hardware", port="/tmp/rig")
    ftsmc rig-emulator --link /tmp/rig --drop-rate 0.01 --late-host-every 100 --late-host-s 6e-4

It runs until SIGINT or SIGTERM (motor off, stats written, link removed). Every flag is a field
of :class:`ftsmc.envs.emulator.EmulatorOptions`; ``docs/hardware.md`` describes them.
"""

from __future__ import annotations

import argparse

__all__ = ["register"]


def register(subparsers) -> None:
    """Add the ``rig-emulator`` subcommand (the :data:`ftsmc.cli.main.EXTENSIONS` hook)."""
    from ftsmc.envs.emulator.options import add_arguments

    parser = subparsers.add_parser(
        "rig-emulator", help="emulate the rig's microcontroller on a pty (MuJoCo, real time)",
        description=__doc__.splitlines()[0])
    parser.add_argument("--link", required=True,
                        help="path of the symlink to the emulated port (the host opens it)")
    add_arguments(parser)
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from ftsmc.envs.emulator import options_from_namespace, serve

    return serve(args.link, options_from_namespace(args))
