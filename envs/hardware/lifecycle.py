"""The hardware adapter's explicit states, its legal transitions and its errors.

::

    DISCONNECTED --connect: open port, HELLO/DEVICE_INFO, CONFIGURE/ACK--> CONFIGURED
    CONFIGURED   --reset(), arm=True: ARM/ACK----------------------------> ARMED
    ARMED        --initial state reached (homed, at rest)----------------> RUNNING
    ARMED/RUNNING --end of run, guard stop, reset(), exception, signal,
                    close(): zero force, DISARM/ACK----------------------> CONFIGURED
    CONFIGURED/ARMED/RUNNING --device fault in a report, encoder glitch,
                    lost link, read/write failure: zero, DISARM-------> FAULT (latched)
    FAULT        --clear_faults(): CLEAR_FAULT/ACK (never arms)----------> CONFIGURED
    any state    --close()-------------------------------------------> DISCONNECTED

* ``CONFIGURED``: handshake done, the device streams state reports, the motor is off. A run
  with ``arm=False`` (a shadow run) stays here throughout.
* ``ARMED``: the device may drive the motor; :meth:`reset` homes the cart and waits for rest.
* ``RUNNING``: :meth:`step` answers every state report with a force command.
* ``FAULT``: latched; nothing drives until :meth:`clear_faults`.

Every way out of ``ARMED``/``RUNNING`` sends a zero force command, then DISARM.
"""

from __future__ import annotations

import enum
import time
from collections import deque

from ftsmc.errors import ConfigError, HardwareError

__all__ = [
    "CalibrationMismatchError",
    "TRANSITIONS",
    "AdapterState",
    "DeviceFaultError",
    "DeviceRefusedError",
    "FaultLatchedError",
    "ForeignFramesError",
    "HandshakeError",
    "HardwareError",
    "Lifecycle",
    "LinkLostError",
]


class AdapterState(enum.Enum):
    """State of :class:`~ftsmc.envs.hardware.adapter.HardwareCartPendulum` (see the module
    diagram)."""

    DISCONNECTED = "disconnected"
    CONFIGURED = "configured"
    ARMED = "armed"
    RUNNING = "running"
    FAULT = "fault"


_S = AdapterState
#: state -> the states it may go to.
TRANSITIONS: dict[AdapterState, frozenset[AdapterState]] = {
    _S.DISCONNECTED: frozenset({_S.CONFIGURED}),
    _S.CONFIGURED: frozenset({_S.ARMED, _S.FAULT, _S.DISCONNECTED}),
    _S.ARMED: frozenset({_S.RUNNING, _S.CONFIGURED, _S.FAULT, _S.DISCONNECTED}),
    _S.RUNNING: frozenset({_S.CONFIGURED, _S.FAULT, _S.DISCONNECTED}),
    _S.FAULT: frozenset({_S.CONFIGURED, _S.DISCONNECTED}),
}


class HandshakeError(HardwareError):
    """No compatible device answered, or it is not the rig the calibration describes."""


class CalibrationMismatchError(HandshakeError, ConfigError):
    """The device on the port is not the rig the calibration describes (its ``device_id`` or
    an encoder's counts per revolution differ): a wrong calibration file or port, found at
    connect before anything was configured or armed, so a :class:`~ftsmc.errors.ConfigError`
    (exit code 2) as well as a :class:`HandshakeError`. The message is one sentence naming the
    calibration key, the device's value and the calibration's."""

    def __init__(self, parameter: str, sentence: str, value: object):
        ConfigError.__init__(self, parameter, sentence, value)
        self.cause = f"{parameter}: {sentence}"
        self.args = (self.cause,)

    def __str__(self) -> str:
        return self.args[0]


class DeviceRefusedError(HardwareError):
    """The device answered a request with NACK; ``code`` and ``detail`` are its fields."""

    def __init__(self, message: str, code: int, detail: int):
        super().__init__(message)
        self.code = code
        self.detail = detail


class FaultLatchedError(HardwareError):
    """A fault is latched (host or device): nothing drives until :meth:`clear_faults`."""


class DeviceFaultError(FaultLatchedError):
    """A run stopped by a fault: one the device reported (``"device fault: WATCHDOG"``) or one
    the host's sensor checks found (an encoder glitch, a stuck encoder). The motor was stopped
    (zero, DISARM) and the fault is latched."""


class LinkLostError(HardwareError):
    """The serial link failed (read/write error, or no state report within the link timeout)."""


class ForeignFramesError(FaultLatchedError):
    """Frames of another session reached the device during an armed run (it dropped them, and
    counts them in ``StateReport.foreign_frames``): another process writes to this link, and
    may read its reports. The run stopped (zero, DISARM) and the fault is latched."""


#: Transitions and notes a :class:`Lifecycle` keeps (the oldest go first): its record must not
#: grow with the number of runs of a long-lived adapter.
HISTORY_MAX = 256


class Lifecycle:
    """The current :class:`AdapterState` and the record of how it got there.

    Attributes
    ----------
    state : AdapterState
    history : deque of (t_s, from, to, reason)
        The last :data:`HISTORY_MAX` transitions, ``t_s`` on :func:`time.monotonic`, and the
        notes of :meth:`note` (``from is to``: e.g. how a DISARM was confirmed).
    """

    def __init__(self) -> None:
        self.state = AdapterState.DISCONNECTED
        self.history: deque[tuple[float, AdapterState, AdapterState, str]] = deque(
            maxlen=HISTORY_MAX)

    def to(self, new: AdapterState, reason: str) -> None:
        """Go to ``new``; a transition the diagram does not have is a bug and raises."""
        old = self.state
        if new is old:
            return
        if new not in TRANSITIONS[old]:
            raise RuntimeError(f"illegal adapter transition {old.value} -> {new.value} ({reason})")
        self.state = new
        self.history.append((time.monotonic(), old, new, reason))

    def note(self, text: str) -> None:
        """Record an event that changes no state (``history`` entry with ``from is to``)."""
        self.history.append((time.monotonic(), self.state, self.state, text))

    def notes(self) -> list[str]:
        """The texts of :meth:`note` still in the history, oldest first."""
        return [reason for _, old, new, reason in self.history if old is new]

    @property
    def armed(self) -> bool:
        """True in ``ARMED`` and ``RUNNING`` (the device may drive the motor)."""
        return self.state in (AdapterState.ARMED, AdapterState.RUNNING)

    def path(self) -> list[str]:
        """The states visited, in order, starting at ``disconnected`` (or, once the history is
        full, at the state its oldest entry left)."""
        first = self.history[0][1] if len(self.history) == HISTORY_MAX else \
            AdapterState.DISCONNECTED
        out = [first.value]
        out += [new.value for _, old, new, _ in self.history if old is not new]
        return out
