"""The C firmware (``firmware/``) as the device on a pseudo-terminal, on the MuJoCo rig.

``device="firmware-host"``: ``firmware/build/firmware-host``, a Linux process, gets the pty's
master end as its protocol UART (it sees the host close the port as ``EIO``, as the Python
emulator does) and a socket to the :class:`~ftsmc.envs.emulator.bridge.PhysicsBridge` as its
HAL. ``device="firmware-qemu"``: the Cortex-M4 image ``firmware/build/firmware-qemu.elf`` runs
in ``qemu-system-arm -M mps2-an386``; its UART0 carries the protocol (relayed here to and from
the pty, which is how this side sees the port close and tells the board with a ``C`` record,
its DTR line) and its UART1 the same HAL stream. ``make firmware`` builds both.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import os
import shutil
import socket
import subprocess
import tempfile
import threading
import time
from pathlib import Path

from ftsmc.errors import ConfigError

from ..hardware.protocol import DeviceState, MessageType
from ..hardware.transport import PtyPair
from .options import EmulatorOptions

__all__ = ["QEMU_MACHINE", "firmware_build_dir", "firmware_image", "serve_firmware"]

QEMU_MACHINE = "mps2-an386"
_IMAGES = {"firmware-host": "firmware-host", "firmware-qemu": "firmware-qemu.elf"}
#: Frames the QEMU relay holds for a host that does not read.
_QUEUE_MAX = 256
#: Longest wait for a shut-down stop (the longest brake time-out plus a margin) [s].
_SHUTDOWN_S = 3.5


def firmware_build_dir() -> Path:
    """``$FTSMC_FIRMWARE_BUILD``, else ``firmware/build`` of this source tree."""
    env = os.environ.get("FTSMC_FIRMWARE_BUILD")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "firmware" / "build"


def firmware_image(device: str) -> Path:
    """The built image of ``device``; ConfigError (exit 2) naming ``make firmware`` if absent."""
    path = firmware_build_dir() / _IMAGES[device]
    if not path.is_file():
        raise ConfigError("emulator.device", f"a built image, and {path} is missing (run "
                          "`make firmware`)", device)
    if device == "firmware-qemu" and shutil.which("qemu-system-arm") is None:
        raise ConfigError("emulator.device", "firmware-qemu needs qemu-system-arm on PATH "
                          "(`make firmware` installs it)", device)
    return path


def serve_firmware(link: str | os.PathLike[str], options: EmulatorOptions,
                   stop: threading.Event, announce) -> int:
    """Run the firmware ``options.device`` behind a new pty at ``link`` until ``stop`` is set;
    ``announce(pty)`` is called once the port exists. Then a braking stop if ARMED (the
    firmware's own, in real time), the stats written, the child ended, the link removed."""
    from .bridge import PhysicsBridge  # imports MuJoCo

    image = firmware_image(options.device)
    with contextlib.ExitStack() as stack:
        pty = stack.enter_context(PtyPair(link))
        workdir = stack.enter_context(tempfile.TemporaryDirectory(prefix="ftsmc-fw-"))
        if options.device == "firmware-host":
            child, hal_fd, uart = _start_host(image, pty)
        else:
            child, hal_fd, uart = _start_qemu(image, Path(workdir))
        stack.callback(_end_child, child)
        bridge = PhysicsBridge(options, hal_fd)
        pty.release_host_end()
        relay = _UartRelay(pty.device_fd, uart, bridge) if uart is not None else None
        announce(pty)
        try:
            while not stop.is_set():
                _step(bridge, relay)
                if child.poll() is not None:
                    raise RuntimeError(f"{options.device} exited with {child.returncode}")
            bridge.send(b"X")
            deadline = time.monotonic() + _SHUTDOWN_S
            while time.monotonic() < deadline and (bridge.state is DeviceState.STOPPING or
                                                   bridge.state is DeviceState.ARMED):
                _step(bridge, relay)
        finally:
            bridge.close()
    return 0


def _step(bridge, relay) -> None:
    ready = bridge.step(relay.fds() if relay is not None else ())
    if relay is not None:
        relay.serve(ready)


def _start_host(image: Path, pty: PtyPair):
    parent, child_end = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    fd = child_end.fileno()
    proc = subprocess.Popen([str(image), "--uart-fd", str(pty.device_fd), "--hal-fd", str(fd)],
                            pass_fds=(pty.device_fd, fd), stdin=subprocess.DEVNULL)
    child_end.close()
    parent.setblocking(False)
    hal_fd = os.dup(parent.fileno())
    parent.close()
    return proc, hal_fd, None


def _start_qemu(image: Path, workdir: Path):
    uart0, uart1 = workdir / "uart0.sock", workdir / "uart1.sock"
    cmd = ["qemu-system-arm", "-M", QEMU_MACHINE, "-nographic", "-monitor", "none",
           "-kernel", str(image)]
    for i, path in enumerate((uart0, uart1)):
        cmd += ["-chardev", f"socket,id=u{i},path={path},server=on,wait=off",
                "-serial", f"chardev:u{i}"]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    socks = [_connect(path, proc) for path in (uart1, uart0)]
    return proc, os.dup(socks[0].detach()), socks[1]


def _connect(path: Path, proc: subprocess.Popen, timeout_s: float = 20.0) -> socket.socket:
    deadline = time.monotonic() + timeout_s
    while True:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            s.connect(str(path))
            s.setblocking(False)
            return s
        except OSError:
            s.close()
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"qemu-system-arm did not open {path}") from None
            time.sleep(0.05)


class _UartRelay:
    """The QEMU build's protocol UART0, relayed to and from the pty; the host closing the port
    (the master reads EIO) is sent to the board as a ``C`` record, its DTR line.

    Toward the pty it is the board's USB buffer: whole frames in order; when the host does not
    read and the pty is full, the oldest queued STATE_REPORT is dropped, never an answer and
    never a frame half written (section 8.5 of docs/protocol.md)."""

    def __init__(self, pty_fd: int, uart: socket.socket, bridge):
        self.pty_fd, self.uart, self.bridge = pty_fd, uart, bridge
        os.set_blocking(pty_fd, False)
        self.attached = True
        self._last_poll = 0.0
        self._partial = b""  # UART0 bytes of a frame not yet delimited
        self._queue: collections.deque[bytes] = collections.deque()
        self._head = b""  # the rest of a frame partly written
        self.dropped_reports = 0

    def fds(self) -> tuple[int, ...]:
        return (self.pty_fd, self.uart.fileno()) if self.attached else (self.uart.fileno(),)

    def serve(self, ready: list[int]) -> None:
        if self.uart.fileno() in ready:
            frames = (self._partial + self.uart.recv(65536)).split(b"\x00")
            self._partial = frames.pop()
            if self.attached:
                self._queue.extend(f + b"\x00" for f in frames)
        self._flush()
        now = time.monotonic()
        if self.pty_fd in ready or (not self.attached and now - self._last_poll > 0.05):
            self._last_poll = now
            self._read_host()

    def _flush(self) -> None:
        while self._head or self._queue:
            if not self._head:
                self._head = self._queue.popleft()
            try:
                n = os.write(self.pty_fd, self._head)
            except BlockingIOError:
                self._drop_a_report()
                while len(self._queue) > _QUEUE_MAX and self._drop_a_report():
                    pass
                return
            except OSError as exc:
                if exc.errno != errno.EIO:
                    raise
                self._head, self._queue = b"", collections.deque()
                return
            self._head = self._head[n:]

    def _drop_a_report(self) -> bool:
        """The pty is full: the oldest queued report goes; False if none is queued."""
        for i, frame in enumerate(self._queue):
            if len(frame) > 2 and frame[1] == MessageType.STATE_REPORT:  # COBS: type is byte 1
                del self._queue[i]
                self.dropped_reports += 1
                return True
        return False

    def _read_host(self) -> None:
        try:
            data = os.read(self.pty_fd, 65536)
        except BlockingIOError:
            self.attached = True
            return
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            if self.attached:
                self.attached = False
                self._head, self._queue = b"", collections.deque()
                self.bridge.send(b"C")
            return
        self.attached = True
        if data:
            self.uart.sendall(data)


def _end_child(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
