"""Real-time settings of the host's control loop: SCHED_FIFO, locked memory, no garbage
collection inside the armed loop.

:class:`RealtimeSettings` is what :class:`~ftsmc.envs.hardware.session.DeviceSession` holds:

* :meth:`~RealtimeSettings.acquire` (at connect): the calling thread to ``SCHED_FIFO`` at the
  priority asked for (with ``SCHED_RESET_ON_FORK``, so that a child it starts runs under
  normal scheduling), and ``mlockall(MCL_CURRENT | MCL_FUTURE)`` through libc (a page fault
  on swapped-out memory is a disk read in the middle of a cycle). Each needs a permission
  (root, ``CAP_SYS_NICE`` or ``ulimit -r`` for the scheduler, ``CAP_IPC_LOCK`` or a large
  enough ``ulimit -l`` for the lock); whatever is refused is said in exactly **one** plain line
  on stderr (``ftsmc: real-time scheduling not permitted (...): the control loop runs under
  normal scheduling``), not a Python warning, and the loop runs on. A holder says it once: a
  reconnect (``clear_faults()`` after a lost link) asks again, silently.
* :meth:`~RealtimeSettings.pause_gc` (at ARM) / :meth:`~RealtimeSettings.resume_gc` (when the
  motor stops): ``gc.freeze()`` then ``gc.disable()``, so that no collection pass (tens of
  milliseconds in a process holding MuJoCo and a plotting stack) lands inside the armed loop;
  the collector's previous state is restored afterwards. The adapter's armed cycle creates no
  reference cycles (``tests/test_deadline_budget.py::test_the_armed_cycle_creates_no_reference_
  cycles``: ``gc.collect()`` finds nothing unreachable after 3000 armed steps), so nothing
  accumulates.
* :meth:`~RealtimeSettings.release` (at close): the thread's previous policy and priority back,
  ``munlockall``.

The settings are per process (memory lock, collector) and per thread (scheduler); nested
holders (two adapters open at once) count, and the last one out restores.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import sys
import threading
from typing import Any

__all__ = ["RealtimeSettings", "refusal_line"]

_MCL_CURRENT, _MCL_FUTURE = 1, 2
_lock = threading.Lock()
_memory_holders = 0
_gc_holders = 0
_gc_was_enabled = True


def _libc() -> Any:
    name = ctypes.util.find_library("c")
    return ctypes.CDLL(name, use_errno=True)


def refusal_line(refused: list[str]) -> str:
    """The one line printed when some real-time setting is refused."""
    return (f"ftsmc: real-time scheduling not permitted ({'; '.join(refused)}): the control loop "
            "runs under normal scheduling")


class RealtimeSettings:
    """One holder's real-time settings (see the module docstring).

    Attributes
    ----------
    priority : int
        SCHED_FIFO priority asked for (0: nothing is changed at all).
    scheduler_set, memory_locked : bool
        What :meth:`acquire` obtained.
    refused : list of str
        What it was refused, with the reason (empty when everything was granted).
    """

    def __init__(self, priority: int, stream=None):
        self.priority = int(priority)
        self._stream = stream
        self._previous: tuple[int, int, Any] | None = None  # (tid, policy, param)
        self.scheduler_set = self.memory_locked = False
        self.refused: list[str] = []
        self._told = False  # the refusal line is said once per holder, not at each reconnect
        self._gc_paused = False

    @property
    def enabled(self) -> bool:
        return self.priority > 0

    def acquire(self) -> None:
        """Ask for SCHED_FIFO and locked memory; one stderr line if either is refused.
        Idempotent."""
        if not self.enabled or self._previous is not None or self.memory_locked:
            return
        self.refused = []
        # Memory first: locking a few hundred MB takes a quarter of a second, which must not
        # run at real-time priority (it held off the emulator's loop on a 2-core machine).
        self._lock_memory()
        self._set_scheduler()
        if self.refused and not self._told:
            self._told = True
            stream = self._stream if self._stream is not None else sys.stderr
            print(refusal_line(self.refused), file=stream, flush=True)

    def _set_scheduler(self) -> None:
        tid = threading.get_native_id()
        try:
            previous = (tid, os.sched_getscheduler(tid), os.sched_getparam(tid))
            policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
            os.sched_setscheduler(tid, policy, os.sched_param(self.priority))
        except (OSError, AttributeError) as exc:  # PermissionError: no CAP_SYS_NICE
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            self.refused.append(f"SCHED_FIFO {self.priority}: {reason}")
            return
        self._previous = previous
        self.scheduler_set = True

    def _lock_memory(self) -> None:
        global _memory_holders
        with _lock:
            if _memory_holders:
                _memory_holders += 1
                self.memory_locked = True
                return
            try:
                libc = _libc()
                failed = libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0
                errno = ctypes.get_errno()
            except (OSError, AttributeError) as exc:
                self.refused.append(f"mlockall: {exc}")
                return
            if failed:
                self.refused.append(f"mlockall: {os.strerror(errno)}")
                return
            _memory_holders = 1
            self.memory_locked = True

    def release(self) -> None:
        """Restore the thread's scheduler, unlock memory (the last holder), resume the
        collector. Idempotent; never raises."""
        global _memory_holders
        self.resume_gc()
        if self._previous is not None:
            tid, policy, param = self._previous
            self._previous = None
            self.scheduler_set = False
            with contextlib.suppress(OSError):
                os.sched_setscheduler(tid, policy, param)
        if self.memory_locked:
            self.memory_locked = False
            with _lock:
                _memory_holders -= 1
                if _memory_holders == 0:
                    with contextlib.suppress(OSError, AttributeError):
                        _libc().munlockall()

    def pause_gc(self) -> None:
        """No garbage collection from now on (``gc.freeze()``, ``gc.disable()``) until
        :meth:`resume_gc`; nothing when real-time settings are off. Idempotent."""
        global _gc_holders, _gc_was_enabled
        if not self.enabled or self._gc_paused:
            return
        with _lock:
            if _gc_holders == 0:
                _gc_was_enabled = gc.isenabled()
                gc.freeze()  # all that exists now moves out of the collector's generations
                gc.disable()
            _gc_holders += 1
        self._gc_paused = True

    def resume_gc(self) -> None:
        """The collector as it was before :meth:`pause_gc` (the last holder out)."""
        global _gc_holders
        if not self._gc_paused:
            return
        self._gc_paused = False
        with _lock:
            _gc_holders -= 1
            if _gc_holders == 0:
                gc.unfreeze()
                if _gc_was_enabled:
                    gc.enable()
