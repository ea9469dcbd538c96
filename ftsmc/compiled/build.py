"""Compile a generated C source once and load it: a shared library per source, kept in a cache
directory under the hash of the source, the flags and the compiler, so that every later
process (a sweep's workers, the next run) only loads it.

Where: ``$FTSMC_KERNEL_CACHE``, else ``$XDG_CACHE_HOME/ftsmc/kernels``, else
``~/.cache/ftsmc/kernels``. The compiler: ``$CC``, else ``cc``. ``FTSMC_KERNEL=0`` turns the
compiled kernels off (every law then runs its numpy step, with the same floats).

A library is written under a temporary name and renamed into place, so processes compiling the
same source at once never load a half-written file; within a process (the lanes of a batch,
each building its kernel) one thread compiles it and the others wait for it.

Controller core: the standard library only.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

__all__ = ["FLAGS", "KernelUnavailable", "cache_dir", "kernels_enabled", "load_library"]

#: No fused multiply-add and no replaced or folded C library call: the program's floats are
#: the numpy step's (ftsmc/compiled/c_source.py). -O1: the step's time is mostly the C
#: library's functions, and -O2 took 1.6x as long to compile the supervisor's step.
FLAGS = ("-O1", "-fPIC", "-shared", "-fno-builtin", "-ffp-contract=off", "-fno-fast-math")
#: Seconds a compilation may take before the numpy step is kept.
COMPILE_TIMEOUT_S = 60.0


class KernelUnavailable(RuntimeError):
    """No compiled kernel here (kernels turned off, no compiler, a failed compilation); the
    reason is the message."""


def kernels_enabled() -> bool:
    """Whether compiled kernels may be used (``FTSMC_KERNEL`` is not ``0``)."""
    return os.environ.get("FTSMC_KERNEL", "1").strip() not in ("0", "false", "no", "off")


def compiler_found() -> bool:
    """Whether compiled kernels are on and a C compiler is on the PATH (what they need to
    build; a cached library loads without one, but this asks what a fresh machine can do)."""
    return kernels_enabled() and shutil.which(os.environ.get("CC") or "cc") is not None


def cache_dir() -> Path:
    """The directory of the compiled libraries (module docstring)."""
    explicit = os.environ.get("FTSMC_KERNEL_CACHE")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ftsmc" / "kernels"


def _compiler() -> str:
    cc = os.environ.get("CC") or "cc"
    path = shutil.which(cc)
    if path is None:
        raise KernelUnavailable(f"no C compiler: {cc!r} is not on PATH (set CC)")
    return path


_LOADED: dict[str, ctypes.CDLL] = {}
_PATHS: dict[str, Path] = {}  # where each loaded library lies
_HOLDING: dict[str, ctypes.PyDLL] = {}  # the loaded libraries as PyDLL (hold_gil)
_LOADING = threading.Lock()


def load_library(source: str, *, hold_gil: bool = False) -> ctypes.CDLL:
    """The shared library of ``source``, compiled on first use (module docstring); raises
    :class:`KernelUnavailable` with the reason where there is none. ``hold_gil``: its
    functions are called holding the interpreter (``ctypes.PyDLL``), for short calls (the
    kernels' 2-40 us, the batch glue's 1-3 us) whose thread would otherwise wait to take the
    interpreter back from another (docs/performance.md, round thirteen)."""
    if not kernels_enabled():
        raise KernelUnavailable("compiled kernels are off (FTSMC_KERNEL=0)")
    cc = _compiler()
    stat = os.stat(cc)
    key = hashlib.sha256("\0".join((source, *FLAGS, cc, str(stat.st_size),
                                    str(stat.st_mtime_ns))).encode()).hexdigest()[:32]
    lib = _LOADED.get(key)
    if lib is None:
        with _LOADING:  # another thread may have loaded it meanwhile
            lib = _LOADED.get(key)
            lib = lib if lib is not None else _load(cc, source, key)
    if not hold_gil:
        return lib
    held = _HOLDING.get(key)
    if held is None:  # the same library opened again, its functions called holding it
        held = _HOLDING.setdefault(key, ctypes.PyDLL(str(_PATHS[key])))
    return held


def _load(cc: str, source: str, key: str) -> ctypes.CDLL:
    directory = cache_dir()
    path = directory / f"kernel-{key}.so"
    if not path.exists():
        _compile(cc, source, directory, path)
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as exc:
        raise KernelUnavailable(f"the compiled kernel {path} does not load: {exc}") from exc
    _PATHS[key] = path  # first: a thread that finds the library loaded then finds its path
    _LOADED[key] = lib
    return lib


def _compile(cc: str, source: str, directory: Path, path: Path) -> None:
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise KernelUnavailable(f"the kernel cache {directory} cannot be made: {exc}") from exc
    with tempfile.TemporaryDirectory(dir=directory, prefix=".build-") as tmp:
        c_file = Path(tmp) / "kernel.c"
        c_file.write_text(source)
        out = Path(tmp) / "kernel.so"
        try:
            done = subprocess.run([cc, *FLAGS, "-o", str(out), str(c_file), "-lm"],
                                  capture_output=True, text=True, timeout=COMPILE_TIMEOUT_S,
                                  check=False)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise KernelUnavailable(f"{cc} did not compile the kernel: {exc}") from exc
        if done.returncode != 0:
            raise KernelUnavailable(f"{cc} failed on the kernel (exit {done.returncode}): "
                                    f"{done.stderr.strip()[:500]}")
        os.replace(out, path)  # atomic: a concurrent process loads the old file or this one
