"""One run of a scenario from start to files: what ``ftsmc run`` does, as a library call.

:func:`run_session` loads the scenario, applies the overrides, moves it onto the hardware
backend if asked (:func:`ftsmc.experiment.hardware_backend.hardware_scenario`), builds it, takes
the output folder (:class:`OutputFolder`), runs the closed loop with the sinks (MCAP, Rerun)
and writes ``summary.json`` and ``scenario.json``. A run that stops before its duration still
writes both, then raises :class:`ftsmc.errors.RunStoppedError` naming the cause.

The run's memory does not grow with its duration: rows go to the sinks, the summary is
computed as they pass (``keep_rows=False``).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import stat
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ftsmc.errors import ConfigError, stop_error
from ftsmc.experiment import runner, scenarios
from ftsmc.experiment.fileio import jsonable
from ftsmc.experiment.schema import check_scenario
from ftsmc.io.output_paths import (
    FolderLock,
    check_input_file,
    check_output_file,
    created_folders,
    remove_created,
    write_text_atomic,
)

__all__ = ["OUTPUT_FILES", "OutputFolder", "RunRequest", "SessionOutcome", "run_session"]

#: Files a run writes into its output folder (``--overwrite`` replaces them).
OUTPUT_FILES = ("run.mcap", "summary.json", "scenario.json")
#: Lock file a running run holds in its output folder (removed when the run ends: see
#: OutputFolder).
LOCK_FILE = ".ftsmc-run.lock"
#: Where runs go unless ``out`` is given (``runs/<scenario name>``).
DEFAULT_ROOT = Path("runs")


@dataclass(frozen=True)
class RunRequest:
    """What ``ftsmc run`` was asked: the scenario, overrides, backend, output and viewers."""

    scenario: str
    overrides: tuple[str, ...] = ()
    duration_s: float | None = None
    seed: int | None = None
    out: str | None = None
    overwrite: bool = False
    log: bool = True
    log_rate_hz: float | None = None
    log_time: str = "sim"
    progress: bool = False
    backend: str = "scenario"
    port: str | None = None
    arm: bool = False
    calibration: str | None = None
    watchdog_timeout_s: float | None = None
    link_timeout_s: float | None = None
    realtime_priority: int | None = None
    rerun_spawn: bool = False
    rerun_connect: str | None = None
    rerun_serve: bool = False
    rerun_save: str | None = None
    rerun_grpc_port: int | None = None
    rerun_web_port: int | None = None


@dataclass
class SessionOutcome:
    """A finished session: where its files are and what it measured."""

    name: str
    out: Path
    summary: dict[str, Any]
    config: dict
    log_path: Path | None
    events: list = field(default_factory=list)


def resolve_config(request: RunRequest) -> dict:
    """The scenario dict of ``request``: loaded, overridden, on the requested backend."""
    config = scenarios.apply_overrides(scenarios.load_scenario(request.scenario),
                                       list(request.overrides))
    if request.backend == "hardware":
        if not request.port:
            raise ConfigError("--port", "a serial port path with --backend hardware",
                              request.port)
        from ftsmc.experiment.hardware_backend import hardware_scenario, session_options

        session = session_options(request.watchdog_timeout_s, request.link_timeout_s,
                                  request.realtime_priority)
        moved = hardware_scenario(config, port=request.port, arm=bool(request.arm),
                                  calibration=request.calibration, session=session)
        check_port(request.port)
        if request.calibration:
            check_input_file(request.calibration, "--calibration", "calibration TOML file")
        return moved
    if request.backend != "scenario":
        raise ConfigError("--backend", "one of 'scenario', 'hardware'", request.backend)
    if request.port or request.arm or request.calibration or link_flags(request):
        raise ConfigError("--port/--arm/--calibration/--watchdog-timeout/--link-timeout/"
                          "--realtime-priority", "only with --backend hardware",
                          request.backend)
    return config


def check_port(port: str, flag: str = "--port") -> str:
    """``port`` as a serial port to open: a pyserial URL (``socket://``, ``rfc2217://``: no
    file), or an existing character device (a regular file, a folder or a FIFO is not one;
    nothing is opened here: opening a USB serial port resets many boards)."""
    if "://" in port:
        return port
    try:
        mode = os.stat(port).st_mode
    except FileNotFoundError:
        raise ConfigError(flag, "an existing serial port (no such file)", port) from None
    except OSError as exc:
        raise ConfigError(flag, f"a serial port this user can reach ({exc.strerror})",
                          port) from None
    if not stat.S_ISCHR(mode):
        raise ConfigError(flag, "a serial port (a character device; this path is not one)",
                          port)
    return port


def link_flags(request: RunRequest) -> dict[str, Any]:
    """The hardware link flags given (``--watchdog-timeout`` ...), by flag."""
    flags = {"--watchdog-timeout": request.watchdog_timeout_s,
             "--link-timeout": request.link_timeout_s,
             "--realtime-priority": request.realtime_priority}
    return {k: v for k, v in flags.items() if v is not None}


class OutputFolder:
    """Exclusive use of a run's output folder, whose old results survive a failed new run.

    The folder is created if needed (and removed again, with every parent made for it, when the
    run is refused: nothing is left by a run that never ran); a path that exists and is not a
    folder is refused. An exclusive lock (:class:`~ftsmc.io.output_paths.FolderLock` on
    :data:`LOCK_FILE`) keeps a second run out while this one writes; it is removed when the
    run ends, so a finished folder holds only the run's files. A folder that already holds
    files is refused unless ``overwrite``; then the new run writes into a fresh hidden folder
    beside the old files (:attr:`write_to`), and :meth:`commit` moves its files over the old
    ones only once they are all written. A run refused on the way (a bad value only the build
    sees, a full disk) leaves the old ``run.mcap`` and ``summary.json`` as they were.
    """

    #: Prefix of the hidden folder an ``--overwrite`` run writes into until it commits.
    STAGING_PREFIX = ".ftsmc-new-"

    def __init__(self, path: Path, overwrite: bool = False):
        self.path = Path(path)
        self.overwrite = overwrite
        self.write_to = self.path
        self._lock: FolderLock | None = None
        self._made: list[Path] = []

    @property
    def lock_fd(self) -> int | None:
        """The descriptor holding the folder's lock (None once released)."""
        return None if self._lock is None else self._lock.fd

    def __enter__(self) -> OutputFolder:
        path = self.path
        if path.exists() and not path.is_dir():
            raise ConfigError("--out", "a folder (this path is a file)", str(path))
        self._made = created_folders(path)
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError("--out", f"a folder this user can write ({exc.strerror})",
                              str(path)) from None
        try:
            self._lock = FolderLock(path, LOCK_FILE).acquire()
            self._claim()
        except BaseException as exc:
            self.__exit__(type(exc), exc, None)
            raise
        return self

    def _claim(self) -> None:
        present = sorted(p.name for p in self.path.iterdir() if p.name != LOCK_FILE)
        if present and not self.overwrite:
            raise ConfigError("--out", f"an empty folder, or --overwrite (it holds "
                              f"{', '.join(present[:3])}{', ...' if len(present) > 3 else ''})",
                              str(self.path))
        if not present:
            return
        for name in present:  # what a killed --overwrite run left: never committed
            if name.startswith(self.STAGING_PREFIX):
                shutil.rmtree(self.path / name, ignore_errors=True)
        self.write_to = Path(tempfile.mkdtemp(dir=self.path, prefix=self.STAGING_PREFIX))

    def commit(self) -> None:
        """Move the new run's files over the old ones (a file the new run did not write, as
        ``run.mcap`` of a ``--no-log`` run, is removed: nothing stale stays beside it)."""
        if self.write_to == self.path:
            return
        for name in OUTPUT_FILES:
            new, old = self.write_to / name, self.path / name
            if new.exists():
                os.replace(new, old)
            else:
                with contextlib.suppress(FileNotFoundError):
                    old.unlink()
        shutil.rmtree(self.write_to, ignore_errors=True)
        self.write_to = self.path

    def __exit__(self, exc_type=None, exc=None, tb=None) -> None:
        if self.write_to != self.path:  # not committed: the old results stay as they were
            shutil.rmtree(self.write_to, ignore_errors=True)
            self.write_to = self.path
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        if exc_type is not None:
            remove_created(self._made)  # a refused run leaves no folder behind (only empty ones go)

    def write_json(self, name: str, value: Any) -> Path:
        """Write ``value`` as strict JSON (non-finite numbers as ``null``) to ``name`` (in
        :attr:`write_to`), through a temporary file and a rename, so a reader never sees half
        a file."""
        text = json.dumps(jsonable(value), indent=2, allow_nan=False) + "\n"
        return write_text_atomic(self.write_to / name, text, name)


def _default_out(name: str) -> Path:
    # The name was checked by the scenario schema (one safe path component), so this stays
    # inside the output root whatever the scenario says.
    out = (DEFAULT_ROOT / name).resolve()
    if DEFAULT_ROOT.resolve() not in out.parents:
        raise ConfigError("name", "a file name that stays inside runs/", name)
    return DEFAULT_ROOT / name


def _run_with_sinks(request: RunRequest, built, config: dict, out: Path, run_info,
                    handle_sigterm: bool):
    from ftsmc.io import make_sink, run_guard

    log_path = out / "run.mcap" if request.log else None
    sink = make_sink(log_path, rerun_spawn=request.rerun_spawn,
                     rerun_connect=request.rerun_connect, rerun_serve=request.rerun_serve,
                     rerun_save=request.rerun_save, log_rate_hz=request.log_rate_hz,
                     time_base=request.log_time, rerun_ports=serve_ports(request))
    with run_guard(sink, handle_sigterm=handle_sigterm):
        result = runner.run_closed_loop(
            built.env, built.controller, built.reference, state_keys=built.state_keys,
            duration_s=built.duration_s, nominal_model=built.nominal_model,
            progress=request.progress, sinks=[sink], keep_rows=False,
            run_info=run_info(built, config) if run_info is not None else None)
    return result, log_path


def run_session(request: RunRequest, *,
                run_info: Callable[[scenarios.BuiltScenario, dict], Any] | None = None,
                on_built: Callable[[scenarios.BuiltScenario, Path], None] | None = None,
                handle_sigterm: bool = True) -> SessionOutcome:
    """Run ``request`` end to end (see the module docstring).

    Parameters
    ----------
    request : what to run and where.
    run_info : ``f(built, config) -> ftsmc.io.RunInfo`` recorded in the log (the command line
        adds the command that reproduces the run).
    on_built : called with the built scenario and the output folder before the run starts.
    handle_sigterm : let :func:`ftsmc.io.run_guard` turn SIGTERM into ``SystemExit(143)``
        (``False`` when the caller has its own handler, as the command line does).

    Raises
    ------
    ftsmc.errors.ConfigError
        Bad scenario, override, backend option or output folder (nothing was run).
    ftsmc.errors.RunStoppedError
        The run stopped before its duration (files written, log finished).
    """
    _check_viewers(request)  # first: no display or a busy port is said within a second
    config = resolve_config(request)
    checked = check_scenario(config)
    name = checked.get("name", "scenario")
    out = Path(request.out) if request.out else _default_out(name)
    _check_recording(request, out)
    # The folder first: a busy or non-empty one is refused before a rig is even connected.
    with OutputFolder(out, overwrite=request.overwrite) as folder:
        built = scenarios.build(config, duration_s=request.duration_s, seed=request.seed)
        # What ran, not what the file said: --duration and --seed win (scenario.json and the
        # log's config rerun exactly this run).
        config = {**config, "duration_s": built.duration_s, "seed": built.seed}
        log_path = out / "run.mcap" if request.log else None
        try:
            # Every way out closes the plant (a rig: zero force, disarm) and finishes the log.
            with built.env:
                if on_built is not None:
                    on_built(built, out)
                result, _ = _run_with_sinks(request, built, config, folder.write_to,
                                            run_info, handle_sigterm)
        except BaseException as exc:
            # A lost link, a device fault, Ctrl-C, SIGTERM: the runner attached what it
            # scored; the stop gets its summary.json like any other.
            stopped = getattr(exc, "result", None)
            if stopped is None:
                raise
            summary = _judged_summary(built, config, checked, stopped)
            # A writer that failed (a full disk) left no whole run: the old one stays.
            _write_outputs(folder, summary, config,
                           commit=not isinstance(exc, OSError) and "log_error" not in summary)
            exc.outcome = SessionOutcome(built.name, out, summary, config,  # type: ignore
                                         log_path, stopped.events)
            raise
        summary = _judged_summary(built, config, checked, result)
        _write_outputs(folder, summary, config, commit="log_error" not in summary)
    outcome = SessionOutcome(built.name, out, summary, config, log_path, result.events)
    reason = result.stop_reason
    if reason is None or reason == "duration reached":
        reason = summary.get("task_failure")
    if reason is not None and reason != "duration reached":
        error = stop_error(reason)
        error.outcome = outcome  # the files were written: the caller may still report them
        raise error
    return outcome


def serve_ports(request: RunRequest) -> tuple[int, int]:
    """``(gRPC, web)`` ports of ``--rerun-serve``."""
    from ftsmc.io.viewer_checks import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT

    return (DEFAULT_GRPC_PORT if request.rerun_grpc_port is None else request.rerun_grpc_port,
            DEFAULT_WEB_PORT if request.rerun_web_port is None else request.rerun_web_port)


def _check_viewers(request: RunRequest) -> None:
    """The viewers' needs, before anything runs: a display for ``--rerun``, free ports for
    ``--rerun-serve``."""
    from ftsmc.io.viewer_checks import check_free_port, require_display

    if request.rerun_spawn:
        require_display("--rerun")
    given = [(f, v) for f, v in (("--rerun-grpc-port", request.rerun_grpc_port),
                                 ("--rerun-web-port", request.rerun_web_port)) if v is not None]
    if given and not request.rerun_serve:
        raise ConfigError(given[0][0], "only with --rerun-serve", given[0][1])
    if request.rerun_serve:
        grpc, web = serve_ports(request)
        check_free_port(grpc, "--rerun-grpc-port")
        check_free_port(web, "--rerun-web-port")
        if grpc == web:
            raise ConfigError("--rerun-web-port", "a port other than --rerun-grpc-port", web)


def _check_recording(request: RunRequest, out: Path) -> None:
    """A ``--rerun-save`` recording that would land on the run's own files or its scenario
    file is refused before anything runs (it would have turned the log into a recording)."""
    if not request.rerun_save:
        return
    scenario = Path(request.scenario)
    others = [(f"the run's {name}", out / name) for name in OUTPUT_FILES]
    if scenario.suffix == ".toml" or scenario.exists():
        others.append(("the scenario file", scenario))
    check_output_file(request.rerun_save, "--rerun-save", others)


def _write_outputs(folder: OutputFolder, summary: dict, config: dict, commit: bool) -> None:
    """The run's record, then (``--overwrite``) the old one replaced by the new one when it is
    whole (``commit``; else the new files are dropped on exit and the old ones stay)."""
    folder.write_json("summary.json", summary)
    folder.write_json("scenario.json", config)
    if commit:
        folder.commit()


def _judged_summary(built, config: dict, checked: dict, result) -> dict:
    """The run's summary with the verdicts a script needs without reading metrics: whether a
    hardware run drove the motor (a shadow run never does) and whether the scenario's task
    held (``task_failure`` names why not)."""
    summary = {"scenario": built.name, "plant": config["plant"],
               "controller": built.controller.name, "seed": built.seed, **result.summary}
    shadow = config["plant"] == "hardware" and not checked.get("plant_options", {}).get("arm")
    if config["plant"] == "hardware":
        summary["shadow_run"] = shadow
        summary["motor_driven"] = not shadow and bool(summary.get("hw_commands_sent", 0))
    task = checked.get("task", "none")
    summary["task"] = task
    if task == "none":
        return summary
    if shadow:
        summary["task_held"] = None  # not attempted: the motor was never driven
        return summary
    held = bool(summary.get("upright_at_end", False)) and result.stop_reason in (
        None, "duration reached")
    summary["task_held"] = held
    if not held and result.stop_reason in (None, "duration reached"):
        summary["task_failure"] = _task_failure(summary)
    return summary


def _task_failure(summary: dict) -> str:
    """``task failed: ...`` for an upright task that did not hold at the end."""
    first, lost = summary.get("upright_first_s"), summary.get("upright_lost_s")
    if first is None or first == float("inf"):
        return "task failed: the pole never came upright (|theta| < 0.05 rad)"
    return (f"task failed: the pole is not upright at the end (upright at {first:.3g} s, "
            f"lost at {lost:.3g} s)")
