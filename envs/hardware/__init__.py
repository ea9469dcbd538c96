"""Hardware backend: the real rig behind the plant interface, over the serial protocol.

:class:`HardwareCartPendulum` (``ftsmc.envs.make("hardware", port=...)``) is the adapter; the wire
protocol is documented in ``docs/protocol.md`` (:mod:`.protocol`, :mod:`.transport`), the
calibration file in :mod:`.calibration`, the states in :mod:`.lifecycle`, the user guide in
``docs/hardware.md``. This package never imports MuJoCo, the simulated rig or the emulator.
"""

from __future__ import annotations

from . import protocol
from .adapter import INITIAL_STATES, HardwareCartPendulum, SignalExit
from .calibration import REFERENCE_CALIBRATION, Calibration, load_calibration
from .lifecycle import (
    AdapterState,
    CalibrationMismatchError,
    DeviceFaultError,
    DeviceRefusedError,
    FaultLatchedError,
    ForeignFramesError,
    HandshakeError,
    HardwareError,
    LinkLostError,
)
from .options import DEFAULT_LINK_TIMEOUT_S, DEFAULT_WATCHDOG_TIMEOUT_S, HardwareOptions

# The protocol's names are its own list (protocol.__all__), re-exported here, not copied.
from .protocol import *  # noqa: F403
from .transport import (
    PtyPair,
    SerialTransport,
    TransportCounters,
    TransportError,
    link_pty,
    open_pty_pair,
)

__all__ = [
    "INITIAL_STATES",
    "REFERENCE_CALIBRATION",
    "DEFAULT_LINK_TIMEOUT_S",
    "DEFAULT_WATCHDOG_TIMEOUT_S",
    "AdapterState",
    "Calibration",
    "CalibrationMismatchError",
    "DeviceFaultError",
    "DeviceRefusedError",
    "FaultLatchedError",
    "ForeignFramesError",
    "HandshakeError",
    "HardwareCartPendulum",
    "HardwareError",
    "HardwareOptions",
    "LinkLostError",
    "SignalExit",
    "load_calibration",
    "PtyPair",
    "SerialTransport",
    "TransportCounters",
    "TransportError",
    "link_pty",
    "open_pty_pair",
    *protocol.__all__,
]
