"""The emulator's record file (``--record``): JSON lines written by a thread."""

from __future__ import annotations

import queue
import threading
from typing import IO

__all__ = ["RecordWriter"]


class RecordWriter:
    """The record file, written by a thread: a write that blocks on a busy disk must not stall
    the device loop (it did, for 100 ms at a time, on a machine shared with other writers).
    Lines are flushed whenever the queue runs empty, so a reader sees them within milliseconds."""

    def __init__(self, path: str):
        self._file: IO[str] = open(path, "w")  # noqa: SIM115
        self._queue: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="rig-emulator-record",
                                        daemon=True)
        self._thread.start()

    def write(self, line: str) -> None:
        self._queue.put(line)

    def _run(self) -> None:
        while True:
            line = self._queue.get()
            while line is not None:
                self._file.write(line)
                try:
                    line = self._queue.get_nowait()
                except queue.Empty:
                    break
            self._file.flush()
            if line is None:
                return

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join()
        self._file.close()
