"""A sink's writer thread: :class:`WriterThread`, one job at a time, in order.

Why a thread: a chunk of the native loop's rows is built in one C call that lets go of the
interpreter's lock (:mod:`ftsmc.io.chunk_builder`) and written with a system call that does
too, so on a machine with a second core the loop's next block runs while the last one is
written. Only one job is ever in flight: :meth:`WriterThread.submit` first waits for the one
before it, which bounds both the memory held and what a SIGKILL can lose (the chunk being
written as well as the rows since).

A job's exception is not lost: the next :meth:`~WriterThread.submit`, :meth:`~WriterThread.wait`
or :meth:`~WriterThread.close` raises it on the caller's thread.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable

__all__ = ["WriterThread"]


class WriterThread:
    """Runs each submitted job on a daemon thread of its own (module docstring)."""

    def __init__(self, name: str):
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._idle = threading.Event()
        self._idle.set()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._serve, name=name, daemon=True)
        self._thread.start()

    def submit(self, job: Callable[[], None]) -> None:
        """Run ``job`` once the job before it is done (raising that one's exception, if any;
        ``job`` is then not run)."""
        self.wait()
        self._idle.clear()
        self._jobs.put(job)

    def wait(self) -> None:
        """Block until no job runs; raise the exception of the last job, if it raised."""
        self._idle.wait()
        error, self._error = self._error, None
        if error is not None:
            raise error

    def close(self) -> None:
        """Wait for the last job, then end the thread (raising that job's exception)."""
        try:
            self.wait()
        finally:
            self._jobs.put(None)
            self._thread.join()

    def _serve(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            try:
                job()
            except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
                self._error = exc
            finally:
                self._idle.set()
