"""Running the emulator: on a pseudo-terminal in this process (:func:`serve`, what
``ftsmc rig-emulator`` does), as a child process (:class:`EmulatorProcess`, what the tests use) or
on a thread (:class:`EmulatorThread`, for the measurements in ``docs/hardware.md``).

A child process is what the tests use: the device and the host control loop then run in
separate processes (on separate cores of a 2-core machine) and never wait for each other's GIL;
``docs/hardware.md`` compares the two.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ftsmc.errors import ConfigError

from ..hardware.transport import PtyPair
from ..signals import stop_requested
from .options import EmulatorOptions

__all__ = ["READY_PREFIX", "EmulatorProcess", "EmulatorThread", "serve"]

#: First line the emulator prints on stdout once its port exists.
READY_PREFIX = "rig-emulator: ready"


def serve(link: str | os.PathLike[str], options: EmulatorOptions) -> int:
    """Expose the emulated device on a new pty whose slave ``link`` points to (like socat's
    ``link=``); run until SIGINT or SIGTERM, then brake the cart to rest if it was armed (in
    real time), switch the motor off, write the stats and remove the link -- the link is
    removed on every exit, an exception included. Returns the exit status (0)."""
    from .device import RigEmulator  # imports MuJoCo: not needed to build the CLI parser

    # SIGINT and SIGTERM only set ``stop`` (the process's one signal module, ftsmc.envs.signals):
    # the loop ends its tick and brakes.
    with stop_requested() as stop:
        scheduling = "normal"
        if options.realtime_priority and set_realtime_priority(options.realtime_priority,
                                                               "rig-emulator"):
            scheduling = f"SCHED_FIFO:{options.realtime_priority}"
        if options.device != "python":
            from .firmware import serve_firmware

            def announce(pty):
                gc.collect()
                gc.freeze()
                print(f"{READY_PREFIX} link={pty.link} port={pty.host_port} pid={os.getpid()} "
                      f"scheduling={scheduling} device={options.device}", flush=True)

            return serve_firmware(link, options, stop, announce)
        with PtyPair(link) as pty:
            device = RigEmulator(options, pty.device_fd)
            pty.release_host_end()
            # Firmware has no garbage collector: move what setup built (MuJoCo, numpy, the
            # model) out of the collector's reach, so a full pass scans only what the loop made
            # since, not tens of milliseconds' worth in the middle of the tick schedule.
            gc.collect()
            gc.freeze()
            print(f"{READY_PREFIX} link={pty.link} port={pty.host_port} pid={os.getpid()} "
                  f"scheduling={scheduling}", flush=True)
            try:
                device.serve(stop.is_set)
            finally:
                device.shutdown()
    return 0


def set_realtime_priority(priority: int, who: str) -> bool:
    """SCHED_FIFO at ``priority`` for the calling process; one line on stderr if refused (no
    root or CAP_SYS_NICE): it then runs under normal scheduling."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        print(f"{who}: SCHED_FIFO {priority} refused ({exc}); normal scheduling, so the "
              "device's own stalls may trip its watchdog", file=sys.stderr, flush=True)
        return False
    return True


def remove_stale_link(link: str, port: str) -> bool:
    """Remove ``link`` if it still points to ``port`` (a pty whose emulator is gone, which the
    kernel may give to another process); True if removed."""
    try:
        if os.readlink(link) != port:
            return False
        os.unlink(link)
    except OSError:
        return False
    return True


class EmulatorProcess:
    """``ftsmc rig-emulator`` as a child process, for tests and scripts.

    Parameters
    ----------
    link : path
        Where the port's symlink goes (the host opens this path).
    options : EmulatorOptions, optional
        The rig and its injections; keyword ``changes`` are applied on top.
    workdir : path, optional
        Folder for the record and stats files (default: next to ``link``).

    Use it as a context manager; :meth:`stop` sends SIGTERM and waits, so the stats are
    complete afterwards.
    """

    def __init__(self, link: str | os.PathLike[str], options: EmulatorOptions | None = None,
                 *, workdir: str | os.PathLike[str] | None = None, **changes: Any):
        self.link = str(link)
        folder = Path(workdir) if workdir is not None else Path(self.link).parent
        base = options or EmulatorOptions()
        changes.setdefault("record", str(folder / f"{Path(self.link).name}.record.jsonl"))
        changes.setdefault("stats", str(folder / f"{Path(self.link).name}.stats.json"))
        self.options = dataclasses.replace(base, **changes)
        self.process: subprocess.Popen | None = None
        self.returncode: int | None = None
        self.ready_line = ""
        self.port = ""  # the pty the child announced (``port=`` of its ready line)

    def start(self, timeout_s: float = 60.0) -> EmulatorProcess:
        """Start the child and wait until its port exists."""
        cmd = [sys.executable, "-m", "ftsmc.cli.main", "rig-emulator", "--link", self.link,
               *self.options.to_args()]
        self.process = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        text=True)
        deadline = time.monotonic() + timeout_s
        out = self.process.stdout
        while time.monotonic() < deadline:
            ready, _, _ = select.select([out], [], [], 0.1)
            if ready:
                line = out.readline()
                if line.startswith(READY_PREFIX):
                    self.ready_line = line.strip()
                    fields = dict(f.split("=", 1) for f in self.ready_line.split() if "=" in f)
                    self.port = fields.get("port", "")
                    return self
                if not line and self.process.poll() is not None:
                    break
        err = self.process.stderr.read() if self.process.poll() is not None else ""
        self.stop()
        raise RuntimeError(f"rig emulator did not start within {timeout_s} s: {err[-2000:]}")

    @property
    def pid(self) -> int:
        assert self.process is not None
        return self.process.pid

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM, wait (kill after ``timeout_s``); returns the exit status. Idempotent."""
        p = self.process
        if p is None:
            return -1
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for stream in (p.stdout, p.stderr):
            if stream is not None:
                stream.close()
        self.returncode = p.returncode
        self._remove_stale_link()
        return p.returncode

    def kill(self) -> None:
        """SIGKILL: the device vanishes without a word (an unplugged cable); its link, which
        it could not remove, is removed here."""
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        self._remove_stale_link()

    def _remove_stale_link(self) -> None:
        if self.port and (self.process is None or self.process.poll() is not None):
            remove_stale_link(self.link, self.port)

    def __enter__(self) -> EmulatorProcess:
        return self.start() if self.process is None else self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def records(self) -> list[dict[str, Any]]:
        """The record file's events so far (flushed at least every 0.1 s and at each fault)."""
        path = self.options.record
        if not path or not os.path.exists(path):
            return []
        out = []
        with open(path) as f:
            for line in f:
                with contextlib.suppress(json.JSONDecodeError):  # a line being written
                    out.append(json.loads(line))
        return out

    def stats(self) -> dict[str, Any]:
        """The final counters (written when the emulator stops)."""
        if not os.path.exists(self.options.stats):
            raise RuntimeError(f"the rig emulator wrote no stats to {self.options.stats} (exit "
                               f"status {self.returncode}: killed before it could?)")
        with open(self.options.stats) as f:
            return json.load(f)


class EmulatorThread:
    """The emulator on a thread of this process (same pty, same device code).

    ``with EmulatorThread(link, options) as emu: ...``; ``emu.device`` is the live
    :class:`~ftsmc.envs.emulator.device.RigEmulator` (its counters can be read directly).
    """

    def __init__(self, link: str | os.PathLike[str], options: EmulatorOptions | None = None,
                 **changes: Any):
        self.link = str(link)
        self.options = dataclasses.replace(options or EmulatorOptions(), **changes)
        self._stop = threading.Event()
        self._pty: PtyPair | None = None
        self._thread: threading.Thread | None = None
        self.device = None

    def start(self) -> EmulatorThread:
        from .device import RigEmulator

        if self.options.device != "python":
            raise ConfigError("emulator.device", "python on a thread (the firmware runs as its "
                              "own process: EmulatorProcess)", self.options.device)

        self._pty = PtyPair(self.link)
        self.device = RigEmulator(self.options, self._pty.device_fd)
        self._pty.release_host_end()
        self._thread = threading.Thread(target=self.device.serve, args=(self._stop.is_set,),
                                        name="rig-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self._pty is not None:
            self._pty.close()

    def __enter__(self) -> EmulatorThread:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()


@contextlib.contextmanager
def running(link: str | os.PathLike[str], **changes: Any) -> Iterator[EmulatorProcess]:
    """``with running(link, drop_rate=0.01) as emu:`` -- an :class:`EmulatorProcess`."""
    with EmulatorProcess(link, **changes) as emu:
        yield emu
