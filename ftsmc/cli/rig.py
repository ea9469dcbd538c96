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
import secrets
import sys
import time

__all__ = ["register"]

_ANSWER_TIMEOUT_S = 0.5


def register(subparsers) -> None:
    """Add the ``rig`` subcommand."""
    parser = subparsers.add_parser(
        "rig", help="read a rig's status, clear its latched faults (never drives)",
        description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("status", "clear-faults"))
    parser.add_argument("--port", required=True, help="serial port of the rig (or emulator)")
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from ftsmc.envs.hardware import HardwareError, TransportError
    from ftsmc.experiment.session import check_port

    check_port(args.port)  # no such port, or a file that is none: bad input (exit 2)
    try:
        with _Link(args.port) as link:
            info = link.hello()
            print(f"device    id {info.device_id:#010x}, firmware "
                  f"{info.firmware_major}.{info.firmware_minor}.{info.firmware_patch}, protocol "
                  f"{info.protocol_major}.{info.protocol_minor}, encoders "
                  f"{info.pole_counts_per_rev}/{info.cart_counts_per_rev} counts/rev")
            state, faults = link.heartbeat()
            print(f"state     {state}\nfaults    {faults}")
            if args.action == "clear-faults":
                refused = link.clear_faults()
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


class _Link:
    """HELLO / HEARTBEAT / CLEAR_FAULT over one port, each waiting for its answer."""

    def __init__(self, port: str):
        from ftsmc.envs.hardware import (
            HandshakeError,
            SequenceCounter,
            SerialTransport,
            TransportError,
        )

        try:
            self.transport = SerialTransport(port)
        except TransportError as exc:
            raise HandshakeError(f"cannot open {port!r}: {exc}") from exc
        self.seq = SequenceCounter()
        self.nonce = 1 + secrets.randbelow(0xFFFFFFFF)  # this session's (protocol 2.0)

    def __enter__(self) -> _Link:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.transport.close()

    def _answer(self, match, what: str):
        from ftsmc.envs.hardware import HandshakeError

        deadline = time.monotonic() + _ANSWER_TIMEOUT_S
        while time.monotonic() < deadline:
            for m in self.transport.receive(max(0.0, deadline - time.monotonic())):
                if match(m):
                    return m
        raise HandshakeError(f"no {what} from {self.transport.port!r} within "
                             f"{_ANSWER_TIMEOUT_S * 1e3:.0f} ms")

    def hello(self):
        from ftsmc.envs.hardware import DeviceInfo, Hello

        seq = self.seq.next()
        self.transport.send(Hello(seq, session=self.nonce))
        return self._answer(lambda m: isinstance(m, DeviceInfo) and m.hello_seq == seq,
                            "DEVICE_INFO")

    def heartbeat(self) -> tuple[str, str]:
        from ftsmc.envs.hardware import DeviceHeartbeat, DeviceState, Heartbeat
        from ftsmc.envs.hardware.session import fault_names

        seq = self.seq.next()
        self.transport.send(Heartbeat(seq, session=self.nonce))
        m = self._answer(lambda m: isinstance(m, DeviceHeartbeat) and m.echo_seq == seq,
                         "DEVICE_HEARTBEAT")
        return DeviceState(m.device_state).name, fault_names(m.fault_flags)

    def clear_faults(self) -> str | None:
        """CLEAR_FAULT for every bit; the faults the device keeps (None if all cleared)."""
        from ftsmc.envs.hardware import Ack, ClearFault, Nack
        from ftsmc.envs.hardware.session import fault_names

        seq = self.seq.next()
        self.transport.send(ClearFault(seq, 0xFFFF, session=self.nonce))
        m = self._answer(lambda m: (isinstance(m, Ack) and m.acked_seq == seq) or
                         (isinstance(m, Nack) and m.rejected_seq == seq), "answer to CLEAR_FAULT")
        return fault_names(m.detail) if isinstance(m, Nack) else None
