"""One SIGTERM guard for the whole process: SIGTERM becomes :class:`Terminated` in the main thread.

A run may hold several things that must be stopped on SIGTERM (a hardware rig: zero force,
DISARM; a log: finished). Each of them enters :func:`sigterm_guard` (or holds a
:class:`SigtermGuard`); the first one in installs the handler, nested ones only count, and the
last one out restores the handler that was there before. So there is exactly one handler, one
exception per signal, and ``with``/``finally`` blocks run in order as it unwinds.

Outside the main thread nothing is installed (Python delivers signals to the main thread only).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ["SigtermGuard", "Terminated", "sigterm_guard"]


class Terminated(SystemExit):
    """Raised in the main thread on SIGTERM while a guard is held (exit status 128 + 15 = 143)."""


_lock = threading.Lock()
_depth = 0
_previous: Any = None


def _on_sigterm(signum, frame):
    raise Terminated(128 + signum)


class SigtermGuard:
    """A hold on the process's SIGTERM guard; :meth:`acquire` and :meth:`release` pair up.

    Idempotent per object: acquiring twice holds once, releasing an unheld guard does nothing.
    Use it where the holder's lifetime is not one ``with`` block (an open hardware adapter).
    """

    def __init__(self) -> None:
        self.held = False

    def acquire(self) -> bool:
        """Hold the guard (installing the handler if this is the first hold); returns whether
        a hold was taken (not outside the main thread)."""
        global _depth, _previous
        if self.held or threading.current_thread() is not threading.main_thread():
            return False
        with _lock:
            if _depth == 0:
                _previous = signal.signal(signal.SIGTERM, _on_sigterm)
            _depth += 1
        self.held = True
        return True

    def release(self) -> None:
        """Drop the hold; the last hold out restores the previous handler."""
        global _depth, _previous
        if not self.held:
            return
        self.held = False
        with _lock:
            _depth -= 1
            if _depth == 0 and threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGTERM, _previous if _previous is not None
                              else signal.SIG_DFL)
                _previous = None

    def __enter__(self) -> SigtermGuard:
        self.acquire()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.release()


@contextlib.contextmanager
def sigterm_guard(enabled: bool = True) -> Iterator[SigtermGuard]:
    """``with sigterm_guard():`` -- SIGTERM raises :class:`Terminated` inside the block."""
    guard = SigtermGuard()
    if enabled:
        guard.acquire()
    try:
        yield guard
    finally:
        guard.release()


def handlers_installed() -> int:
    """How many holds the guard has now (0: the previous handler is in place)."""
    return _depth
