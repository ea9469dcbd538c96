"""A sink's writer thread: :class:`WriterThread`, one job at a time, in order.

Why a thread: a chunk of the native loop's rows is built in one C call that lets go of the
interpreter's lock (:mod:`ftsmc.io.chunk_builder`) and written with a system call that does
too, so on a machine with a second core the loop's next block runs while the last one is
written. Only one job is ever in flight: :meth:`WriterThread.submit` first waits for the one
before it, which bounds both the memory held and what a SIGKILL can lose (the chunk being
written as well as the rows since).

A job's exception is not lost: the next :meth:`~WriterThread.submit`, :meth:`~WriterThread.wait`
or :meth:`~WriterThread.close` raises it on the caller's thread.

A closed writer's thread is parked for the next writer (:data:`_PARKED`) instead of ended:
a writer's life with one job took 220 us here, of which a job's round trip is 57 us, the rest
starting the thread and joining it, once every logged run. Each open writer still has a
thread of its own. A forked child forgets the parked
threads, which did not come with it.
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Callable

__all__ = ["WriterThread"]


class _Worker:
    """A daemon thread running the jobs of its queue, one at a time."""

    def __init__(self, name: str):
        self.jobs: queue.SimpleQueue = queue.SimpleQueue()
        self.thread = threading.Thread(target=self._serve, name=name, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while True:
            job = self.jobs.get()
            if job is None:
                return
            job()


#: Threads of closed writers, waiting for the next writer (module docstring).
_PARKED: list[_Worker] = []
_PARKED_LOCK = threading.Lock()
#: At most this many threads are kept parked; a writer closed beyond that ends its thread.
PARKED_MAX = 4


def _forget_parked() -> None:
    """In a forked child: its parent's threads are not there to run anything."""
    global _PARKED_LOCK
    _PARKED.clear()
    _PARKED_LOCK = threading.Lock()


os.register_at_fork(after_in_child=_forget_parked)


class WriterThread:
    """Runs each submitted job on a daemon thread of its own (module docstring)."""

    def __init__(self, name: str):
        self._idle = threading.Event()
        self._idle.set()
        self._error: BaseException | None = None
        with _PARKED_LOCK:
            worker = _PARKED.pop() if _PARKED else None
        if worker is None or not worker.thread.is_alive():
            worker = _Worker(name)
        else:
            worker.thread.name = name
        self._worker: _Worker | None = worker

    def submit(self, job: Callable[[], None]) -> None:
        """Run ``job`` once the job before it is done (raising that one's exception, if any;
        ``job`` is then not run)."""
        self.wait()
        if self._worker is None:
            raise RuntimeError("submit() on a closed WriterThread")
        self._idle.clear()
        self._worker.jobs.put(lambda: self._run(job))

    def wait(self) -> None:
        """Block until no job runs; raise the exception of the last job, if it raised."""
        self._idle.wait()
        error, self._error = self._error, None
        if error is not None:
            raise error

    def close(self) -> None:
        """Wait for the last job, then give the thread back (raising that job's exception)."""
        try:
            self.wait()
        finally:
            worker, self._worker = self._worker, None
            if worker is not None:
                with _PARKED_LOCK:
                    park = len(_PARKED) < PARKED_MAX
                    if park:
                        worker.thread.name = "mcap writer (parked)"
                        _PARKED.append(worker)
                if not park:
                    worker.jobs.put(None)
                    worker.thread.join()

    def _run(self, job: Callable[[], None]) -> None:
        try:
            job()
        except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
            self._error = exc
        finally:
            self._idle.set()
