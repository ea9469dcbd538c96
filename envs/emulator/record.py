"""The emulator's record file (``--record``): JSON lines written by a thread."""

from __future__ import annotations

import json
import queue
import threading
from typing import IO, Any

__all__ = ["RecordWriter", "RecordedDevice"]


class RecordedDevice:
    """The record events and the final stats file of an emulated device, the same for the
    Python emulator (:class:`~.device.RigEmulator`) and the firmware's simulated board
    (:class:`~.bridge.PhysicsBridge`). The device provides ``options``, ``counters``,
    ``state``, ``faults``, ``rx_errors``, ``physics``, ``now_us()`` and ``_record`` (a
    :class:`RecordWriter`, or None without ``--record``)."""

    def _event(self, event: str, **fields: Any) -> None:
        if self._record is None:
            return
        fields["ev"] = event
        fields["t_us"] = self.now_us()
        self._record.write(json.dumps(fields) + "\n")

    def _close_record(self) -> None:
        """The last event, the record closed, the stats written (``options.stats``)."""
        self._event("shutdown")
        if self._record is not None:
            self._record.close()
            self._record = None
        if self.options.stats:
            with open(self.options.stats, "w") as f:
                json.dump(self.stats(), f, indent=1, sort_keys=True)

    def stats(self) -> dict[str, Any]:
        """Counters plus the device's state, as written to ``options.stats``."""
        out: dict[str, Any] = dict(self.counters)
        out.update(state=int(self.state), faults=self.faults, rx_errors=self.rx_errors,
                   device_time_us=self.now_us(), physics_warning=self.physics.warning,
                   device=self.options.device)
        return out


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
