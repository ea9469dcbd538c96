"""One guard for every file the project writes and every input file it reads.

Every writer (a run's folder and its JSON files, a log's recovery, a viewer's ``.rrd``, a
sweep's tables, identify's report, the examples) goes through these functions, so each refuses
the same things with the same line (a :class:`~ftsmc.errors.ConfigError`, exit 2):

* an output that is a symbolic link, a folder, or not a regular file (a FIFO, a device node:
  renaming over ``/dev/null`` as root would replace it);
* an output that is one of the command's inputs or another of its outputs (``ftsmc view
  LOG.mcap --save LOG.mcap`` would have replaced the log by a recording);
* an input that is not a regular file (a FIFO given as a scenario file blocks a reader forever).

Files are written to a fresh temporary name beside the target (``mkstemp``: created
exclusively, so never through a link planted there) and renamed over it only when complete, so
a failed write leaves neither a partial file nor a changed target. They get the user's umask,
as a plain ``open`` would give them.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import stat
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from ftsmc.errors import ConfigError

__all__ = ["FolderLock", "atomic_output", "check_input_file", "check_output_file",
           "created_folders", "remove_created", "same_file", "user_umask",
           "write_text_atomic"]

#: The kinds of non-regular file, by their ``stat`` test, for the error line.
_KINDS = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """``a`` and ``b`` name one file: the same resolved path, or (hard links, bind mounts)
    the same inode."""
    a, b = Path(a), Path(b)
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def user_umask() -> int:
    """The process's umask, read without changing it where Linux says it (``/proc``)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # elsewhere: set and restore, as the standard library does
    os.umask(mask)
    return mask


def _kind(mode: int) -> str | None:
    for test, kind in _KINDS:
        if test(mode):
            return kind
    return None


def check_output_file(path: str | os.PathLike, name: str,
                      others: Iterable[tuple[str, str | os.PathLike | None]] = ()) -> Path:
    """``path`` as an output the command may replace: absent or a regular file, not a
    symbolic link, and not the same file as any of ``others`` (``(name, path)`` of the
    command's inputs and other outputs; ``None`` paths are skipped)."""
    out = Path(path)
    if out.is_symlink():
        raise ConfigError(name, "a path that is not a symbolic link (the link would be "
                          "replaced, or followed)", str(out))
    try:
        mode = out.stat().st_mode
    except FileNotFoundError:
        mode = None
    except OSError as exc:
        raise ConfigError(name, f"a path this user can reach ({exc.strerror})", str(out)) \
            from None
    if mode is not None:
        if stat.S_ISDIR(mode):
            raise ConfigError(name, "a file path, not a folder", str(out))
        kind = _kind(mode)
        if kind is not None:
            raise ConfigError(name, f"a regular file (this path is {kind})", str(out))
    for other_name, other in others:
        if other is not None and same_file(out, other):
            raise ConfigError(name, f"a different file than {other_name} (it would be "
                              "overwritten)", str(out))
    return out


def check_input_file(path: str | os.PathLike, name: str, what: str = "file") -> Path:
    """``path`` as an input to read: an existing regular file (a FIFO would block the reader,
    a folder cannot be read)."""
    src = Path(path)
    try:
        mode = src.stat().st_mode
    except FileNotFoundError:
        raise ConfigError(name, f"an existing {what}", str(src)) from None
    except OSError as exc:
        raise ConfigError(name, f"a readable {what} ({exc.strerror})", str(src)) from None
    if stat.S_ISDIR(mode):
        raise ConfigError(name, f"a {what} (this path is a folder)", str(src))
    kind = _kind(mode)
    if kind is not None:
        raise ConfigError(name, f"a regular {what} (this path is {kind})", str(src))
    return src


def created_folders(path: str | os.PathLike) -> list[Path]:
    """The folders ``path.mkdir(parents=True)`` would create, deepest first (for
    :func:`remove_created` when the command is refused after all)."""
    out, p = [], Path(path)
    while not p.exists() and not p.is_symlink() and p != p.parent:
        out.append(p)
        p = p.parent
    return out


def remove_created(folders: Iterable[Path]) -> None:
    """Remove the folders of :func:`created_folders` that are still empty, deepest first: a
    refused command leaves no folder behind."""
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:  # not empty (something was written), or already gone
            return


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, name: str = "OUT",
                  others: Iterable[tuple[str, str | os.PathLike | None]] = ()) -> Iterator:
    """Open a temporary file next to ``path`` for binary writing; rename it over ``path``
    when the block ends normally, delete it otherwise (``path`` is then untouched). ``path``
    is checked first (:func:`check_output_file`, against ``others``)."""
    out = check_output_file(path, name, others)
    made = created_folders(out.parent)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".partial")
    try:
        # mkstemp makes the file private (0600); the output gets the mode a plain open()
        # would give it, from the user's umask (0644 under the usual 022).
        os.fchmod(fd, 0o666 & ~user_umask())
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, out)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        remove_created(made)
        raise


def write_text_atomic(path: str | os.PathLike, text: str, name: str = "OUT") -> Path:
    """Write ``text`` (UTF-8) to ``path`` through :func:`atomic_output`."""
    with atomic_output(path, name) as f:
        f.write(text.encode())
    return Path(path)


class FolderLock:
    """An exclusive ``flock`` on ``folder / name`` while a command writes into ``folder``.

    A second holder fails at once with a :class:`~ftsmc.errors.ConfigError` naming ``what``
    (``"--out"``). The lock file is opened without following a link (``O_NOFOLLOW``) and
    removed, still locked, on release, so a finished folder holds no lock file; a holder that
    locked a file another one has since removed sees that the path no longer names it and
    locks afresh (the usual lock-then-check of ``flock`` lock files).
    """

    def __init__(self, folder: str | os.PathLike, name: str, what: str = "--out",
                 holder: str = "another ftsmc run"):
        self.folder = Path(folder)
        self.path = self.folder / name
        self.what = what
        self.holder = holder
        self._fd: int | None = None

    @property
    def fd(self) -> int | None:
        """The descriptor that holds the lock (None when not held)."""
        return self._fd

    def acquire(self) -> FolderLock:
        if self.path.is_symlink():
            raise ConfigError(self.what, f"a folder whose {self.path.name} is not a symbolic "
                              "link (a lock never follows one)", str(self.folder))
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o666)
            except OSError as exc:
                raise ConfigError(self.what, f"a folder this user can write ({exc.strerror})",
                                  str(self.folder)) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise ConfigError(self.what, f"a folder no other run is writing to "
                                  f"({self.holder} holds it)", str(self.folder)) from None
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path, follow_symlinks=False))
            except FileNotFoundError:  # the holder before removed it as it ended
                same = False
            if same:
                self._fd = fd
                return self
            os.close(fd)

    def release(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()  # while still holding it
            os.close(self._fd)  # releases the lock
            self._fd = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
