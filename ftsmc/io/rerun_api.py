"""The rerun-sdk API this project calls, checked against the installed release.

Rerun's Python API changes between minor releases (0.45 removed ``TimePanel(play_state=...)``).
:func:`api_mismatches` reads the project's own Rerun modules, collects every ``rr.X(...)`` /
``rrb.X(...)`` call with the keywords it passes, and checks each against the installed
package's signatures. :func:`check_rerun_api` runs before any Rerun path (``--rerun*``,
``ftsmc view``) so a broken install fails with one line naming the calls, not with a traceback
deep in a run; ``tests/test_rerun_api.py`` fails by name on the next API break.
"""

from __future__ import annotations

import ast
import contextlib
import functools
import hashlib
import importlib
import inspect
import json
import os
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

from ftsmc.errors import ConfigError

__all__ = ["RERUN_MODULES", "ApiCall", "api_mismatches", "check_rerun_api", "rerun_calls"]

#: The project's modules that call rerun-sdk (aliases ``rr`` and ``rrb``).
RERUN_MODULES = ("blueprint.py", "rerun_entities.py", "rerun_live.py", "rerun_view.py")
#: Import aliases -> module they stand for; method calls on ``rec``/``self.rec`` are checked
#: against ``rerun.RecordingStream``.
ALIASES = {"rr": "rerun", "rrb": "rerun.blueprint"}


@dataclass(frozen=True)
class ApiCall:
    """One ``alias.attr.attr(...)`` call: where, what, with which keywords."""

    where: str
    path: str  # e.g. "rerun.blueprint.TimePanel"
    keywords: tuple[str, ...]


def _is_recording(node: ast.expr) -> bool:
    """``rec`` or ``self.rec``: the modules' name for their ``rr.RecordingStream``."""
    return ((isinstance(node, ast.Name) and node.id == "rec")
            or (isinstance(node, ast.Attribute) and node.attr == "rec"
                and isinstance(node.value, ast.Name) and node.value.id == "self"))


def _dotted(node: ast.expr) -> str | None:
    if isinstance(node, ast.Attribute) and _is_recording(node.value):
        return f"rerun.RecordingStream.{node.attr}"
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name) and node.id in ALIASES and parts:
        return ".".join([ALIASES[node.id], *reversed(parts)])
    return None


def rerun_calls(folder: Path | None = None) -> list[ApiCall]:
    """Every call through ``rr``/``rrb`` (and every attribute reached through them) in
    :data:`RERUN_MODULES`."""
    folder = folder or Path(__file__).resolve().parent
    calls: list[ApiCall] = []
    for name in RERUN_MODULES:
        tree = ast.parse((folder / name).read_text(), filename=name)
        called = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                path = _dotted(node.func)
                if path:
                    kws = tuple(sorted(k.arg for k in node.keywords if k.arg))
                    calls.append(ApiCall(f"{name}:{node.lineno}", path, kws))
                    called.add(id(node.func))
        for node in ast.walk(tree):  # attributes used without a call (rrb.TimeRangeBoundary)
            if isinstance(node, ast.Attribute) and id(node) not in called:
                path = _dotted(node)
                if path and not any(c.path.startswith(path + ".") for c in calls):
                    calls.append(ApiCall(f"{name}:{node.lineno}", path, ()))
    return calls


def _resolve(path: str):
    module_name, _, rest = path.partition(".")
    obj = importlib.import_module(module_name)
    for part in rest.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            # a submodule not imported by its package (rerun.blueprint)
            obj = importlib.import_module(f"{obj.__name__}.{part}")
    return obj


def _accepted(obj) -> tuple[set[str], bool]:
    """Keyword names a callable accepts, and whether it takes ``**kwargs``."""
    target = obj.__init__ if inspect.isclass(obj) else obj
    try:
        sig = inspect.signature(target)
    except (TypeError, ValueError):  # a builtin without a signature: cannot check keywords
        return set(), True
    params = sig.parameters.values()
    return ({p.name for p in params}, any(p.kind is p.VAR_KEYWORD for p in params))


def api_mismatches(calls: list[ApiCall] | None = None) -> list[str]:
    """One line per call the installed rerun-sdk cannot take (missing name or keyword)."""
    problems = []
    for call in calls if calls is not None else rerun_calls():
        try:
            obj = _resolve(call.path)
        except (AttributeError, ImportError):
            problems.append(f"{call.where}: {call.path} does not exist")
            continue
        if not call.keywords:
            continue
        names, var_kw = _accepted(obj)
        missing = [k for k in call.keywords if k not in names]
        if missing and not var_kw:
            problems.append(f"{call.where}: {call.path}() takes no keyword "
                            f"{', '.join(missing)}")
    return problems


def rerun_requirement() -> str:
    """The rerun-sdk requirement this package was built against (its own metadata)."""
    try:
        requires = metadata.requires("ftsmc") or []
    except metadata.PackageNotFoundError:
        return "rerun-sdk (see pyproject.toml)"
    return next((r.split(";")[0] for r in requires if r.startswith("rerun-sdk")), "rerun-sdk")


def check_rerun_api(calls: list[ApiCall] | None = None) -> None:
    """Raise :class:`~ftsmc.errors.ConfigError` (exit code 2) naming every call the installed
    rerun-sdk cannot take. The project's own calls are scanned once per process."""
    problems = _own_mismatches() if calls is None else api_mismatches(calls)
    if problems:
        import rerun

        raise ConfigError(
            "rerun-sdk", f"{rerun_requirement()} (the tested API; `uv sync --locked` installs it)",
            f"{rerun.__version__}: {'; '.join(problems)}")


@functools.cache
def _own_mismatches() -> tuple[str, ...]:
    """The scan of the project's own calls, kept in ``__pycache__`` beside this module under
    a name made of the rerun-sdk version and the scanned files' sizes and mtimes: parsing the
    modules is a tenth of ``ftsmc view``'s time, and neither input changes between runs."""
    cache = _scan_cache_path()
    if cache is not None:
        with contextlib.suppress(OSError, ValueError):
            return tuple(json.loads(cache.read_text()))
    problems = tuple(api_mismatches())
    if cache is not None:
        with contextlib.suppress(OSError):  # a read-only install: scan every time
            cache.parent.mkdir(exist_ok=True)
            tmp = cache.with_name(f"{cache.name}.{os.getpid()}.tmp")
            tmp.write_text(json.dumps(list(problems)))
            os.replace(tmp, cache)
    return problems


def _scan_cache_path() -> Path | None:
    folder = Path(__file__).resolve().parent
    try:
        stamp = [metadata.version("rerun-sdk")]
        for name in RERUN_MODULES:
            st = (folder / name).stat()
            stamp.append(f"{name}:{st.st_size}:{st.st_mtime_ns}")
    except (OSError, metadata.PackageNotFoundError):
        return None
    digest = hashlib.sha256("\n".join(stamp).encode()).hexdigest()[:16]
    return folder / "__pycache__" / f"rerun_api_scan.{digest}.json"
