"""``ftsmc rig``: read a rig's status and clear its latched faults, without driving it.

::

    ftsmc rig status --port /dev/ttyACM0        # device, firmware, state, latched faults
    ftsmc rig clear-faults --port /dev/ttyACM0  # CLEAR_FAULT; exit 1 if a cause persists

Both open the port (exclusively: not while a run holds it), send HELLO (which ends any session:
the motor is off), then HEARTBEAT for the state and the latched faults; ``clear-faults`` sends
CLEAR_FAULT for every fault bit. A fault whose cause is still present (an end-stop switch
pressed) is refused by the device: the command says which and exits with code 1. Nothing is
ever armed.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["register"]


def register(subparsers) -> None:
    """Add the ``rig`` subcommand."""
    parser = subparsers.add_parser(
        "rig", help="read a rig's status, clear its latched faults (never drives)",
        description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("status", "clear-faults"))
    parser.add_argument("--port", required=True, help="serial port of the rig (or emulator)")
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    # The protocol client is the hardware session's (ftsmc.envs.hardware.service).
    from ftsmc.envs.hardware import HardwareError, TransportError
    from ftsmc.envs.hardware.service import ServiceSession
    from ftsmc.experiment.session import check_port

    check_port(args.port)  # no such port, or a file that is none: bad input (exit 2)
    try:
        with ServiceSession(args.port) as link:
            info = link.hello()
            print(f"device    id {info.device_id:#010x}, firmware "
                  f"{info.firmware_major}.{info.firmware_minor}.{info.firmware_patch}, protocol "
                  f"{info.protocol_major}.{info.protocol_minor}, encoders "
                  f"{info.pole_counts_per_rev}/{info.cart_counts_per_rev} counts/rev")
            state, faults = link.heartbeat()
            print(f"state     {state}\nfaults    {faults}")
            if args.action == "clear-faults":
                refused = link.request_clear_faults()
                state, faults = link.heartbeat()
                if refused:
                    print(f"ftsmc rig: the device keeps {refused}: its cause persists "
                          "(e.g. an end-stop switch pressed)", file=sys.stderr)
                    return 1
                print(f"cleared   faults now {faults}")
    except (HardwareError, TransportError) as exc:
        print(f"ftsmc rig: {exc}", file=sys.stderr)
        return 1
    return 0
