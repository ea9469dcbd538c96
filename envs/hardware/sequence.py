"""Sequence numbers and motor-command units (``docs/protocol.md`` sections 3 and 5); see
:mod:`ftsmc.envs.hardware.protocol`."""

from __future__ import annotations

import math

from .messages import check_int
from .wire import MOTOR_COMMAND_MAX, SEQ_MODULUS, ProtocolError, RejectReason

# --------------------------------------------------------------------------------------------
# Sequence numbers and motor-command units
# --------------------------------------------------------------------------------------------


def seq_delta(new: int, old: int) -> int:
    """Signed distance ``new - old`` modulo 2**16, in ``[-32768, 32767]`` (1 = the next frame)."""
    return ((new - old + 0x8000) & 0xFFFF) - 0x8000


class SequenceCounter:
    """The sender's sequence numbers: 0, 1, ..., 65535, 0, ... (one counter per direction)."""

    __slots__ = ("_next",)

    def __init__(self, start: int = 0):
        check_int("SequenceCounter.start", start, 0, SEQ_MODULUS - 1)
        self._next = start

    def next(self) -> int:
        """The sequence number for the next frame (then advance, wrapping at 65536)."""
        seq = self._next
        self._next = (seq + 1) & 0xFFFF
        return seq

    def peek(self) -> int:
        """The sequence number :meth:`next` will return, without advancing."""
        return self._next


class SequenceTracker:
    """Receiver-side bookkeeping of one direction's sequence numbers.

    Frames are never rejected for their sequence number (a lost frame must not make the next
    one unusable); the tracker counts what the gaps imply.

    Attributes
    ----------
    received : int
        Frames observed.
    lost : int
        Frames missing between observed ones (sum of ``delta - 1`` over forward steps).
    out_of_order : int
        Frames whose sequence number did not advance (a duplicate or a restarted sender);
        counting resumes from such a frame.
    """

    __slots__ = ("received", "lost", "out_of_order", "last")

    def __init__(self) -> None:
        self.received = 0
        self.lost = 0
        self.out_of_order = 0
        self.last: int | None = None

    def observe(self, seq: int) -> int:
        """Record ``seq``; return how many frames were lost just before it (0 if none)."""
        gap = 0
        if self.last is not None:
            delta = seq_delta(seq, self.last)
            if delta >= 1:
                gap = delta - 1
                self.lost += gap
            else:
                self.out_of_order += 1
        self.received += 1
        self.last = seq
        return gap


def motor_command_from_fraction(fraction: float) -> int:
    """Motor command for ``fraction`` of the driver's full-scale output (``-1 <= fraction <= 1``).

    Rounds to the nearest unit (error <= 0.5 / 32767 of full scale). This is the last step of
    the host-side calibration newtons -> fraction -> motor command.

    Raises
    ------
    ProtocolError
        ``NON_FINITE`` for NaN or infinity, ``OUT_OF_RANGE`` for ``|fraction| > 1``.
    """
    f = float(fraction)
    if not math.isfinite(f):
        raise ProtocolError(
            RejectReason.NON_FINITE, f"motor command fraction must be finite, got {fraction!r}"
        )
    if not -1.0 <= f <= 1.0:
        raise ProtocolError(
            RejectReason.OUT_OF_RANGE, f"motor command fraction must satisfy -1 <= f <= 1, got {f}"
        )
    return round(f * MOTOR_COMMAND_MAX)


def fraction_from_motor_command(motor_command: int) -> float:
    """Fraction of the driver's full-scale output of ``motor_command`` [1]."""
    return motor_command / MOTOR_COMMAND_MAX

