"""A service session with the device: status and latched faults, never configured, never armed.

:class:`ServiceSession` is the one protocol client (:class:`~ftsmc.envs.hardware.session.
DeviceSession`: its port opening, HELLO handshake with retries, sequence numbers, session nonce
and answer matching) used for what ``ftsmc rig`` does: HELLO (which ends any other session, so
the motor is off), HEARTBEAT for the state and the latched faults, CLEAR_FAULT. It never sends
CONFIGURE or ARM, so it needs no calibration: it checks only the protocol version and that the
DEVICE_INFO answers its own HELLO.
"""

from __future__ import annotations

import time

from .calibration import load_calibration
from .lifecycle import HandshakeError
from .options import HardwareOptions
from .protocol import (
    PROTOCOL_MAJOR,
    Ack,
    ClearFault,
    DeviceHeartbeat,
    DeviceInfo,
    DeviceState,
    Heartbeat,
    Nack,
)
from .session import DeviceSession, fault_names

__all__ = ["ServiceSession"]


class ServiceSession(DeviceSession):
    """HELLO, HEARTBEAT and CLEAR_FAULT over ``port`` (a context manager that closes it).

    Raises :class:`~ftsmc.envs.hardware.lifecycle.HandshakeError` when the port cannot be opened
    or the device does not answer, :class:`~ftsmc.envs.hardware.lifecycle.LinkLostError` when a
    request goes unanswered for the link time-out.
    """

    def __init__(self, port: str):
        # No signal guard and no real-time settings: nothing is driven, nothing to stop.
        options = HardwareOptions(port=port, calibration=load_calibration(None),
                                  calibration_given=False, handle_signals=False,
                                  realtime_priority=0)
        super().__init__(options, on_fault=lambda reason, flags: None)

    def __enter__(self) -> ServiceSession:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._drop_transport()

    def hello(self) -> DeviceInfo:
        """Open the port and handshake; the device's DEVICE_INFO."""
        self._open_port()
        try:
            self._handshake()
        except BaseException:
            self._drop_transport()
            raise
        return self.device_info

    def _check_device(self, info: DeviceInfo) -> None:
        # Without CONFIGURE there is no calibration to hold the device to: only the protocol.
        if info.protocol_major != PROTOCOL_MAJOR:
            raise HandshakeError(f"device protocol {info.protocol_major}.{info.protocol_minor}, "
                                 f"host {PROTOCOL_MAJOR}.x: incompatible")
        if info.session != self.nonce:
            raise HandshakeError(f"DEVICE_INFO names session {info.session:#010x}, not this "
                                 f"host's {self.nonce:#010x}: another host shares the link")

    def heartbeat(self) -> tuple[str, str]:
        """``(device state, latched faults)`` by name, from the answer to one HEARTBEAT."""
        seq = self.seq.next()
        self.send(Heartbeat(seq, session=self.nonce))
        deadline = time.monotonic() + self.options.link_timeout_s
        while time.monotonic() < deadline:
            for m in self.receive(max(0.0, deadline - time.monotonic())):
                if isinstance(m, DeviceHeartbeat) and m.echo_seq == seq:
                    return DeviceState(m.device_state).name, fault_names(m.fault_flags)
        self.lose_link(f"no DEVICE_HEARTBEAT from {self.options.port!r} within "
                       f"{self.options.link_timeout_s * 1e3:.0f} ms")
        raise AssertionError("unreachable")  # lose_link raises

    def request_clear_faults(self) -> str | None:
        """CLEAR_FAULT for every bit; the faults the device keeps (``None``: all cleared)."""
        seq = self.seq.next()
        self.send(ClearFault(seq, 0xFFFF, session=self.nonce))
        answer = self.await_answer(ClearFault.TYPE, seq)
        assert isinstance(answer, (Ack, Nack))
        return fault_names(answer.detail) if isinstance(answer, Nack) else None
