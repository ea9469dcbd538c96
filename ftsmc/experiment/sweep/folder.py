"""A sweep's folder: its lock, the ``sweep.json`` that says which sweep its rows belong to, and
the append-only ``results.jsonl`` a restarted sweep resumes from.

What a resume may trust: rows whose folder's ``sweep.json`` carries this spec's fingerprint.
A folder with rows and no readable ``sweep.json`` (deleted, or left at 0 bytes by a full disk)
is refused, since its rows could be another sweep's (another seed's, say): ``--fresh`` or
another ``--out`` says what to do. A damaged line of ``results.jsonl`` costs that line only
(its run is done again), never the rows after it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ftsmc.errors import ConfigError
from ftsmc.io.output_paths import FolderLock, check_output_file, write_text_atomic

__all__ = ["LOCK_FILE", "SweepFolder", "read_log"]

#: Lock a running sweep holds in its folder (removed when it ends).
LOCK_FILE = ".ftsmc-sweep.lock"


def read_log(path: Path) -> list[dict]:
    """Rows of ``results.jsonl``. A line that is not a JSON object (a flipped byte, half a
    line cut by an interruption) is dropped and the file rewritten without it, so the rows
    after it are kept and only its run is done again."""
    path = Path(path)
    if not path.exists():
        return []
    check_output_file(path, "results.jsonl")
    raw = path.read_bytes()
    rows, good, dropped = [], [], 0
    for line in raw.splitlines(keepends=True):
        row = _row(line)
        if row is None:
            dropped += 1
            continue
        rows.append(row)
        good.append(line)
    if dropped:
        write_text_atomic(path, b"".join(good).decode(), "results.jsonl")
    return rows


def _row(line: bytes) -> dict | None:
    """The row of one complete line, or None for a damaged or cut one."""
    if not line.endswith(b"\n"):
        return None
    try:
        row = json.loads(line)
    except (UnicodeDecodeError, ValueError):
        return None
    return row if isinstance(row, dict) and isinstance(row.get("run_id"), str) else None


class SweepFolder:
    """Exclusive use of a sweep's output folder (``with SweepFolder(out, fingerprint):``).

    Creates the folder (a path that is a file is refused), takes its lock (a second sweep into
    the same folder fails at once, exit 2), checks ``sweep.json`` against the spec's
    fingerprint before any row is trusted, and writes it atomically.
    """

    def __init__(self, path: str | os.PathLike, fingerprint: str, spec_source: dict,
                 fresh: bool = False):
        self.path = Path(path)
        self.fingerprint = fingerprint
        self.spec_source = spec_source
        self.fresh = fresh
        self.log = self.path / "results.jsonl"
        self.meta = self.path / "sweep.json"
        self._lock = FolderLock(self.path, LOCK_FILE, holder="another ftsmc sweep")

    def __enter__(self) -> SweepFolder:
        if self.path.exists() and not self.path.is_dir():
            raise ConfigError("--out", "a folder (this path is a file)", str(self.path))
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError("--out", f"a folder this user can write ({exc.strerror})",
                              str(self.path)) from None
        self._lock.acquire()
        try:
            self._claim()
        except BaseException:
            self._lock.release()
            raise
        return self

    def _claim(self) -> None:
        check_output_file(self.log, "results.jsonl")
        if self.fresh and self.log.exists():
            self.log.unlink()
        if self.log.exists():
            stored = self._stored_fingerprint()
            if stored != self.fingerprint:
                raise ConfigError(str(self.path), f"a folder of this sweep (fingerprint "
                                  f"{self.fingerprint}); use --fresh or another --out", stored)
        from ftsmc.experiment.fileio import jsonable

        write_text_atomic(self.meta, json.dumps(
            {"fingerprint": self.fingerprint, "spec": jsonable(self.spec_source)}, indent=2,
            default=str) + "\n", "sweep.json")

    def _stored_fingerprint(self) -> str | None:
        """The fingerprint ``sweep.json`` records; a folder with rows whose ``sweep.json`` is
        missing or unreadable is refused (its rows could be another sweep's)."""
        what = (f"a folder whose {self.meta.name} says which sweep its results.jsonl belongs "
                "to; use --fresh or another --out")
        try:
            data = json.loads(self.meta.read_text())
        except FileNotFoundError:
            raise ConfigError(str(self.path), what, f"{self.meta.name} missing") from None
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise ConfigError(str(self.path), what,
                              f"{self.meta.name} unreadable: {type(exc).__name__}: {exc}") \
                from None
        if not isinstance(data, dict) or not isinstance(data.get("fingerprint"), str):
            raise ConfigError(str(self.path), what, f"{self.meta.name} has no fingerprint")
        return data["fingerprint"]

    def __exit__(self, *exc) -> None:
        self._lock.release()
