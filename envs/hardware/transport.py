"""Serial transport for the hardware protocol: whole frames out, decoded messages in.

:class:`SerialTransport` owns one pyserial port (a real ``/dev/ttyACM0``, a pseudo-terminal or
any ``serial_for_url`` URL), writes each frame with one ``write`` call, reads without blocking
longer than the caller's timeout, and feeds a :class:`~ftsmc.envs.hardware.protocol.FrameDecoder`.
Any read or write failure raises :class:`TransportError`; the hardware adapter then leaves the
running state with command zero (and the device's watchdog stops the motor if even that frame
cannot be sent).

:func:`open_pty_pair` and :func:`link_pty` give tests and the device emulator a real serial
line without hardware: a raw pseudo-terminal whose slave path the host opens like a USB port,
optionally behind a stable symlink (as ``socat pty,link=PATH,raw`` does).
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import time
import tty
from dataclasses import dataclass, field

import serial

from .protocol import (
    DEVICE_TO_HOST,
    Direction,
    FrameDecoder,
    Message,
    RejectReason,
    encode_frame,
)

__all__ = [
    "DEFAULT_BAUDRATE",
    "PtyPair",
    "SerialTransport",
    "TransportCounters",
    "TransportError",
    "check_link",
    "link_pty",
    "open_pty_pair",
]

#: Default UART rate [bit/s], the fastest most USB-UART bridges support: at 1 kHz the 35-byte state
#: reports use 38 % of it (8N1, 10 bits per byte); USB CDC ports and ptys ignore the value.
DEFAULT_BAUDRATE = 921_600

_READ_CHUNK = 4096  # bytes per read call: far more than one cycle's traffic (~50 bytes)
#: Most chunks one read takes (256 KiB: 7 s of 1 kHz reports), so that a read always ends.
_READ_MAX_CHUNKS = 64


class TransportError(OSError):
    """The serial line failed or was used after :meth:`SerialTransport.close`.

    Attributes
    ----------
    port : str
        The port the transport was opened on.
    operation : str
        ``"open"``, ``"read"`` or ``"write"``.
    """

    def __init__(self, port: str, operation: str, detail: str):
        self.port = port
        self.operation = operation
        self.detail = detail
        super().__init__(f"serial {operation} on {port!r} failed: {detail}")

    def __str__(self) -> str:  # OSError's own __str__ would print the args tuple
        return self.args[0]


@dataclass(frozen=True)
class TransportCounters:
    """A snapshot of a transport's counters.

    Attributes
    ----------
    bytes_in, bytes_out : int
        Bytes read from / written to the port (the resync delimiters included) [bytes].
    frames_in : int
        Frames decoded into messages.
    frames_out : int
        Frames written completely.
    empty_frames_in : int
        Empty frames (consecutive delimiters) received; not errors.
    rejected : dict[RejectReason, int]
        Received frames dropped, by reason.
    write_failures, read_failures : int
        Failed write / read calls (each raised :class:`TransportError`).
    """

    bytes_in: int
    bytes_out: int
    frames_in: int
    frames_out: int
    empty_frames_in: int
    write_failures: int
    read_failures: int
    rejected: dict[RejectReason, int] = field(default_factory=dict)

    @property
    def rejected_total(self) -> int:
        """Received frames dropped for any reason."""
        return sum(self.rejected.values())


class SerialTransport:
    """Frames over one serial port.

    Parameters
    ----------
    port : str or serial.SerialBase
        Device path (``/dev/ttyACM0``, a pty slave, a symlink to one) or pyserial URL; or an
        already open pyserial port, which the transport then owns and closes.
    baudrate : int
        Line rate [bit/s] (ignored by USB CDC and ptys).
    write_timeout_s : float
        Longest a frame write may block [s] before it fails with :class:`TransportError`.
    expect : Direction or None
        Direction of the messages accepted; the host expects ``DEVICE_TO_HOST`` (its own frames
        echoed back are then rejected as ``WRONG_DIRECTION``), the emulator ``HOST_TO_DEVICE``.
    exclusive : bool
        Lock the port (``flock``) so that a second process cannot drive the same motor.
    resync_on_open : bool
        Discard stale input, and send a 0x00 before the first frame so that the peer's decoder
        drops whatever partial frame it holds.

    Raises
    ------
    TransportError
        The port cannot be opened (``operation == "open"``).
    """

    def __init__(
        self,
        port: str | serial.SerialBase,
        *,
        baudrate: int = DEFAULT_BAUDRATE,
        write_timeout_s: float = 0.010,
        expect: Direction | None = DEVICE_TO_HOST,
        exclusive: bool = True,
        resync_on_open: bool = True,
    ):
        if isinstance(port, serial.SerialBase):
            self.port = str(port.port)
            self._serial = port
            try:
                if not port.is_open:
                    raise serial.SerialException("the pyserial port given is not open")
                port.timeout = 0
                port.write_timeout = write_timeout_s
            except (serial.SerialException, OSError, ValueError) as exc:
                raise TransportError(self.port, "open", str(exc)) from exc
        else:
            self.port = os.fspath(port)
            try:
                self._serial = serial.serial_for_url(
                    self.port,
                    baudrate=baudrate,
                    timeout=0,  # reads return what has arrived; waiting is done with select
                    write_timeout=write_timeout_s,
                    exclusive=exclusive,
                )
            except (serial.SerialException, OSError, ValueError) as exc:
                raise TransportError(self.port, "open", str(exc)) from exc
        try:
            self._fd: int | None = self._serial.fileno()
        except (AttributeError, NotImplementedError, OSError, serial.SerialException):
            self._fd = None  # URL handlers without a file descriptor: wait inside read()
        if self._fd is not None:
            os.set_blocking(self._fd, False)  # writes wait in select, never inside write()
        self._write_timeout_s = write_timeout_s
        self.decoder = FrameDecoder(expect=expect)
        self._closed = False
        self._resync_next_write = False
        self.bytes_out = 0
        self.frames_out = 0
        self.write_failures = 0
        self.read_failures = 0
        if resync_on_open:
            try:
                self._serial.reset_input_buffer()
            except (serial.SerialException, OSError) as exc:
                self.close()
                raise TransportError(self.port, "open", f"cannot flush input: {exc}") from exc
            self._resync_next_write = True

    # ---------------------------------------------------------------------------------------
    def __enter__(self) -> SerialTransport:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"SerialTransport({self.port!r}, {state})"

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has been called."""
        return self._closed

    def close(self) -> None:
        """Close the port. Idempotent; never raises (the port is unusable either way)."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(serial.SerialException, OSError):
            self._serial.close()

    def _require_open(self, operation: str) -> None:
        if self._closed:
            raise TransportError(
                self.port, operation, "the transport is closed (close() was called)"
            )

    # ---------------------------------------------------------------------------------------
    def send(self, message: Message) -> int:
        """Encode ``message`` and write its frame; return the bytes written (a resync 0x00 too).

        Raises
        ------
        ProtocolError
            The message cannot be encoded (e.g. a non-finite command); nothing is written.
        TransportError
            The port is closed, the write failed or timed out.
        """
        self._require_open("write")  # before encoding: a closed port is the louder error
        return self.send_frame(encode_frame(message))

    def send_frame(self, frame: bytes) -> int:
        """Write one complete wire frame (ending in its 0x00 delimiter); return the bytes
        written.

        A frame the kernel accepted whole is sent, however long the call took: the write
        time-out is judged only while bytes remain unsent, and only after one more attempt to
        write them (a host descheduled for longer than the time-out finds the line free when it
        runs again). pyserial's own ``Serial.write`` judges it after the bytes have gone, which
        turned any 10 ms preemption into a lost link.

        After a failed write the peer may hold part of a frame, so the next frame is preceded by
        an extra 0x00: the peer then drops the fragment instead of merging it with that frame.
        """
        self._require_open("write")
        if self._resync_next_write:
            frame = b"\x00" + frame
        if self._fd is not None:
            written = self._write_fd(frame)
        else:
            written = self._write_pyserial(frame)
        self._resync_next_write = False
        self.bytes_out += written
        self.frames_out += 1
        return written

    def _write_fd(self, frame: bytes) -> int:
        """All of ``frame`` to the port's (non-blocking) descriptor, waiting for room while the
        time-out allows."""
        fd = self._fd
        view = memoryview(frame)
        sent = 0
        deadline = None
        while True:
            try:
                sent += os.write(fd, view[sent:])
            except BlockingIOError:
                pass
            except OSError as exc:
                self._write_failed()
                raise TransportError(self.port, "write", f"device error: {exc}") from exc
            if sent == len(frame):
                return sent
            now = time.monotonic()
            if deadline is None:
                deadline = now + self._write_timeout_s
            elif now >= deadline:
                self._write_failed()
                raise TransportError(
                    self.port, "write",
                    f"timed out after {self._write_timeout_s * 1e3:.1f} ms with {len(frame) - sent}"
                    f" of {len(frame)} bytes unsent (is the device reading?)")
            try:
                select.select([], [fd], [], deadline - now)
            except (OSError, ValueError) as exc:
                self._write_failed()
                raise TransportError(self.port, "write", f"select failed: {exc}") from exc

    def _write_pyserial(self, frame: bytes) -> int:
        """URL handlers without a descriptor: pyserial's write (its time-out semantics)."""
        try:
            written = self._serial.write(frame)
        except serial.SerialTimeoutException as exc:
            self._write_failed()
            raise TransportError(
                self.port, "write",
                f"timed out after {self._write_timeout_s * 1e3:.1f} ms with {len(frame)} bytes "
                "to send (is the device reading?)") from exc
        except (serial.SerialException, OSError) as exc:
            self._write_failed()
            raise TransportError(self.port, "write", f"device error: {exc}") from exc
        if written != len(frame):
            self._write_failed()
            raise TransportError(self.port, "write", f"wrote {written} of {len(frame)} bytes")
        return written

    def _write_failed(self) -> None:
        self.write_failures += 1
        self._resync_next_write = True

    # ---------------------------------------------------------------------------------------
    def _read_ready(self) -> bytes:
        """All that has already arrived (up to :data:`_READ_MAX_CHUNKS` chunks), without waiting.

        One ``read`` returns at most what the tty's line discipline holds (4 KiB; the kernel
        buffers more behind it: 8 KiB for a pty, 64 KiB for a USB serial port), so reads are
        repeated until one returns nothing. A host that fell 300 ms behind has ~10 KB of reports
        waiting; taking only the first 4 KiB would make it answer a report 200 ms old as the
        newest (``tests/test_deadline_budget.py::test_one_read_takes_every_report_that_has_
        arrived``)."""
        try:
            data = self._serial.read(_READ_CHUNK)  # timeout 0: only what has already arrived
            if not data:
                return data
            parts = [data]
            while parts[-1] and len(parts) < _READ_MAX_CHUNKS:
                parts.append(self._serial.read(_READ_CHUNK))
            return b"".join(parts)
        except (serial.SerialException, OSError) as exc:
            self.read_failures += 1
            raise TransportError(self.port, "read", f"device error (disconnected?): {exc}") from exc

    def _wait_readable(self, timeout_s: float) -> bytes:
        """Wait up to ``timeout_s`` for input; return what was read while waiting (maybe b"")."""
        if self._fd is not None:
            try:
                ready, _, _ = select.select([self._fd], [], [], timeout_s)
            except (OSError, ValueError) as exc:
                self.read_failures += 1
                raise TransportError(self.port, "read", f"select failed: {exc}") from exc
            return self._read_ready() if ready else b""
        try:  # no descriptor to select on: let pyserial block for the first byte
            self._serial.timeout = timeout_s
            try:
                first = self._serial.read(1)
            finally:
                self._serial.timeout = 0  # every other read must stay non-blocking
        except (serial.SerialException, OSError) as exc:
            self.read_failures += 1
            raise TransportError(self.port, "read", f"device error: {exc}") from exc
        return first + self._read_ready() if first else b""

    def receive(self, timeout_s: float = 0.0) -> list[Message]:
        """Messages completed by the bytes that arrive within ``timeout_s`` [s].

        Returns as soon as at least one message is complete (a partial frame stays buffered),
        or an empty list once ``timeout_s`` has passed; ``timeout_s = 0`` never waits.
        Corrupted frames are dropped and counted (:meth:`counters`), never returned.

        Raises
        ------
        TransportError
            The port is closed or reading failed (e.g. the device was unplugged).
        """
        self._require_open("read")
        feed = self.decoder.feed
        data = self._read_ready()
        if data:
            messages = feed(data)
            if messages:
                return messages
        if timeout_s <= 0:
            return []
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return []
            data = self._wait_readable(remaining)
            if data:
                messages = feed(data)
                if messages:
                    return messages

    def reset_input(self) -> None:
        """Discard unread input and any partial frame (e.g. before a new HELLO)."""
        self._require_open("read")
        try:
            self._serial.reset_input_buffer()
        except (serial.SerialException, OSError) as exc:
            self.read_failures += 1
            raise TransportError(self.port, "read", f"cannot flush input: {exc}") from exc
        self.decoder.reset()

    def counters(self) -> TransportCounters:
        """A snapshot of the byte, frame and failure counters."""
        d = self.decoder
        return TransportCounters(
            bytes_in=d.bytes_in,
            bytes_out=self.bytes_out,
            frames_in=d.frames_ok,
            frames_out=self.frames_out,
            empty_frames_in=d.empty_frames,
            write_failures=self.write_failures,
            read_failures=self.read_failures,
            rejected=dict(d.rejected),
        )


# -------------------------------------------------------------------------------------------
# Pseudo-terminals for tests and the device emulator
# -------------------------------------------------------------------------------------------


def check_link(port: str) -> str | None:
    """Why the symlink ``port`` no longer leads to the device that made it, else None.

    A link (``socat``'s ``link=``, the emulator's ``--link``, a udev ``/dev/serial/by-id``
    name) is made after the port it points to. A target that is gone means the device is gone;
    a target whose inode changed after the link was made (``st_ctime`` of the target later
    than the link's own) is another port that took the name: a pseudo-terminal number is reused
    by the next process that opens one, so a link left behind by a killed emulator leads to
    whatever opened a pty next. A path that is no symlink is not checked. Changing the
    target's owner or mode after the link was made (``chmod``) also changes its ``st_ctime``:
    make the link again after such a change.
    """
    try:
        link = os.lstat(port)
    except OSError:
        return None  # opening it will say what is wrong
    if not os.path.islink(port):
        return None
    target = os.path.realpath(port)
    try:
        device = os.stat(target)
    except OSError:
        return f"{port!r} links to {target!r}, which does not exist: the device that made the " \
               "link is gone"
    if device.st_ctime_ns > link.st_ctime_ns:
        late_ms = (device.st_ctime_ns - link.st_ctime_ns) / 1e6
        return (f"{port!r} links to {target!r}, which is {late_ms:.0f} ms newer than the link: "
                "the device that made the link is gone and another port took its name")
    return None


def link_pty(target: str, link_path: str | os.PathLike[str]) -> str:
    """Point the symlink ``link_path`` at ``target`` (a pty slave), like socat's ``link=``.

    An existing symlink is replaced atomically; any other existing file is left alone.

    Raises
    ------
    FileExistsError
        ``link_path`` exists and is not a symlink.
    """
    link = os.fspath(link_path)
    if os.path.lexists(link) and not os.path.islink(link):
        raise FileExistsError(errno.EEXIST, "exists and is not a symlink; not replacing it", link)
    tmp = f"{link}.{os.getpid()}.tmp"
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)
    os.symlink(target, tmp)
    os.replace(tmp, link)
    return link


class PtyPair:
    """A raw pseudo-terminal: the device end (master fd) and the host port (slave path).

    The emulator or a test reads and writes :attr:`device_fd` (or :meth:`read_device` /
    :meth:`write_device`); the host opens :attr:`host_port` (or :attr:`link`) with
    :class:`SerialTransport` exactly as it would open ``/dev/ttyACM0``. Both ends are in raw
    mode (no echo, no CR/LF translation, no signal characters), which a binary protocol needs.
    The pair keeps the slave open itself so that the device end does not see a hang-up
    before the host opens the port. Closing the pair is what unplugging the device looks like
    to the host: its next read fails.

    Attributes
    ----------
    device_fd : int
        Master file descriptor (the device's end of the line).
    host_port : str
        Path of the slave, e.g. ``/dev/pts/7``.
    link : str or None
        Stable symlink to ``host_port``, if one was requested.
    """

    def __init__(self, link: str | os.PathLike[str] | None = None):
        master, slave = os.openpty()
        try:
            tty.setraw(master)
            tty.setraw(slave)
            self.host_port = os.ttyname(slave)
            self.link = link_pty(self.host_port, link) if link is not None else None
        except BaseException:
            os.close(master)
            os.close(slave)
            raise
        self.device_fd = master
        self._slave_fd: int | None = slave
        self._closed = False

    def __enter__(self) -> PtyPair:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"PtyPair(host_port={self.host_port!r}, link={self.link!r})"

    def release_host_end(self) -> None:
        """Stop holding the slave open: from now on the device end reads ``EIO`` whenever no
        host has the port open (the emulator takes that as the host closing the port)."""
        if self._slave_fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._slave_fd)
            self._slave_fd = None

    def write_device(self, data: bytes) -> int:
        """Write all of ``data`` to the device end; return its length [bytes]."""
        view = memoryview(data)
        while view:
            view = view[os.write(self.device_fd, view) :]
        return len(data)

    def read_device(self, timeout_s: float = 0.0, max_bytes: int = 65536) -> bytes:
        """Bytes the host has written, waiting up to ``timeout_s`` [s] for the first one."""
        ready, _, _ = select.select([self.device_fd], [], [], timeout_s)
        if not ready:
            return b""
        try:
            return os.read(self.device_fd, max_bytes)
        except OSError as exc:
            if exc.errno == errno.EIO:  # Linux: no slave open any more
                return b""
            raise

    def close(self) -> None:
        """Close both ends and remove the symlink. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self.link is not None:
            with contextlib.suppress(OSError):
                if os.readlink(self.link) == self.host_port:
                    os.unlink(self.link)
        for fd in (self.device_fd, self._slave_fd):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._slave_fd = None


def open_pty_pair(link: str | os.PathLike[str] | None = None) -> PtyPair:
    """Open a raw pty pair, optionally with a symlink ``link`` to its slave (see :class:`PtyPair`).

    Use it as a context manager: ``with open_pty_pair() as pty: SerialTransport(pty.host_port)``.
    """
    return PtyPair(link)
