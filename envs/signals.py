"""One SIGTERM guard for the whole process: SIGTERM becomes :class:`Terminated` in the main thread.

A run may hold several things that must be stopped on SIGTERM (a hardware rig: zero force,
DISARM; a log: finished). Each of them enters :func:`sigterm_guard` (or holds a
:class:`SigtermGuard`); the first one in installs the handler, nested ones only count, and the
last one out restores the handler that was there before. So there is exactly one handler, one
exception per signal, and ``with``/``finally`` blocks run in order as it unwinds.

Outside the main thread nothing is installed (Python delivers signals to the main thread only).

A process that must finish its own loop before it stops (the rig emulator brakes the cart to
rest) asks for :func:`stop_requested` instead: SIGINT and SIGTERM only set an event that its
loop polls, so no exception can land in the middle of a tick.

:func:`signals_deferred` holds SIGTERM's :class:`Terminated` and Ctrl-C's ``KeyboardInterrupt``
until a block ends, for writes that must not stop half done: an exception raised by a signal
handler lands wherever the main thread is, and one inside a log's chunk write left a file that
its own ``finish`` could no longer complete (seen once in a `make test` run).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from _signal import getsignal as _getsignal
from _signal import signal as _set_handler
from collections.abc import Iterator
from typing import Any

from ftsmc.errors import Terminated  # the one class: SystemExit(143), raised here

__all__ = ["SigtermGuard", "Terminated", "sigterm_guard", "signals_deferred", "stop_requested"]


_SIGINT = int(signal.SIGINT)
_lock = threading.Lock()
_depth = 0
_previous: Any = None
#: Open :func:`signals_deferred` blocks, and the signals that arrived inside them.
_deferring = 0
_pending_sigterm = False
_pending_sigint = False


def _on_sigterm(signum, frame):
    global _pending_sigterm
    if _deferring:
        _pending_sigterm = True
        return
    raise Terminated(128 + signum)


def _on_sigint_deferred(signum, frame):
    global _pending_sigint
    _pending_sigint = True


def signals_deferred() -> _DeferredSignals:
    """Inside the block, SIGTERM (with a guard held) and SIGINT (with Python's own handler in
    place) are only noted; at its end the first of them is raised once (:class:`Terminated`,
    ``KeyboardInterrupt``). Nested blocks raise at the outermost end; outside the main thread
    nothing changes. Costs two handler swaps per outermost block, about 1 us."""
    return _DeferredSignals()


class _DeferredSignals:
    """The block of :func:`signals_deferred`. A class, not a generator, and the handlers
    swapped through ``_signal`` (the C module under ``signal``): ``signal.signal`` and
    ``signal.getsignal`` convert every handler and number to an enum, which made a block cost
    17 us, and the native loop opens one every block of rows."""

    __slots__ = ("active", "outermost", "previous_int")

    def __enter__(self) -> None:
        global _deferring
        self.active = threading.current_thread() is threading.main_thread()
        if not self.active:
            return
        self.outermost = _deferring == 0
        self.previous_int = None
        if self.outermost and _getsignal(_SIGINT) is signal.default_int_handler:
            self.previous_int = _set_handler(_SIGINT, _on_sigint_deferred)
        _deferring += 1

    def __exit__(self, exc_type, exc, tb) -> None:
        global _deferring, _pending_sigterm, _pending_sigint
        if not self.active:
            return
        _deferring -= 1
        if self.outermost:
            if self.previous_int is not None:
                _set_handler(_SIGINT, self.previous_int)
            term, interrupted = _pending_sigterm, _pending_sigint
            _pending_sigterm = _pending_sigint = False
            if term:
                raise Terminated(128 + signal.SIGTERM)
            if interrupted:
                raise KeyboardInterrupt


@contextlib.contextmanager
def stop_requested() -> Iterator[threading.Event]:
    """Inside the block SIGINT and SIGTERM set the event it yields (and raise nothing); the
    handlers that were there before come back at its end. Outside the main thread nothing is
    installed and the event is only set by the caller."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def on_signal(signum, frame):
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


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
