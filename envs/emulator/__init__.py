"""Device emulator: the cart-pendulum microcontroller of ``docs/protocol.md``, on the MuJoCo rig.

``ftsmc rig-emulator --link PATH`` exposes the device side of the protocol on a pseudo-terminal
(``PATH`` becomes a symlink to its port, as socat's ``link=`` does), backed by
``models/cart_pendulum.xml`` in real time: encoder quantisation, end-stop switches, a force
limit, the device watchdog and injectable faults. The hardware adapter (``ftsmc.envs.hardware``)
never imports this package; it talks to the emulator through the serial port, as to a real rig.

* :mod:`.options` -- :class:`EmulatorOptions` (the rig and its fault injections; one CLI flag
  per field). Importing it does not import MuJoCo.
* :mod:`.device` -- :class:`RigEmulator`, the device state machine and its real-time loop.
* :mod:`.physics` -- :class:`EmulatorPhysics`, the MuJoCo model integrated to each event's instant.
* :mod:`.bridge` -- :class:`PhysicsBridge`, the same rig behind the C firmware's HAL stream.
* :mod:`.firmware` -- :func:`serve_firmware`, the host or QEMU firmware build on the link.
* :mod:`.process` -- :func:`serve` (the CLI), :class:`EmulatorProcess` (a child process for
  tests), :class:`EmulatorThread`.
"""

from __future__ import annotations

from .options import DEVICES, FLAG_HELP, STUCK_SENSORS, EmulatorOptions
from .process import READY_PREFIX, EmulatorProcess, EmulatorThread, serve

__all__ = [
    "DEVICES",
    "FLAG_HELP",
    "READY_PREFIX",
    "STUCK_SENSORS",
    "EmulatorOptions",
    "EmulatorProcess",
    "EmulatorThread",
    "serve",
]
