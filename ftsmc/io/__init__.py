"""Logging and viewing: MCAP logs of every run, Rerun live views, and the types they share.

The runner talks to every logger through one small interface, :class:`RunSink`: ``start`` once
with the field names and a :class:`RunInfo`, ``log_row`` once per control step, ``log_event``
for safety events and mode switches, ``finish`` once (idempotent). Implementations:

- :class:`ftsmc.io.mcap_log.McapSink`: a crash-safe MCAP file in ROS 2 CDR encoding that plain
  ``rerun RUN.mcap`` and Foxglove open (see ``docs/logging.md``);
- :class:`ftsmc.io.rerun_live.RerunSink`: a live Rerun viewer (spawn, connect, serve, save);
- :class:`TeeSink`: several sinks behind one.

:func:`run_guard` makes sure ``finish`` runs on normal exit, on an exception, on SIGINT and on
SIGTERM. The controller core (``ftsmc/*.py``) never imports this package.

Heavy submodules are imported lazily: ``from ftsmc.io import McapSink`` works, but
``import ftsmc.io`` alone pulls in neither ``mcap`` nor ``rerun``.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import importlib.metadata
import json
import math
import subprocess
import sys
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

__all__ = [
    "CartPoleGeometry",
    "RunInfo",
    "RunSink",
    "TeeSink",
    "collect_versions",
    "git_commit_of",
    "make_sink",
    "run_guard",
    # lazily imported
    "McapSink",
    "RerunSink",
    "info",
    "format_info",
    "recover",
    "view",
]

_LAZY = {
    "McapSink": "ftsmc.io.mcap_log",
    "info": "ftsmc.io.mcap_info",
    "format_info": "ftsmc.io.mcap_info",
    "recover": "ftsmc.io.mcap_recover",
    "RerunSink": "ftsmc.io.rerun_live",
    "view": "ftsmc.io.rerun_view",
}

#: Distributions whose versions every run records (those that change what a run computes or
#: how its log is written).
TRACKED_DEPENDENCIES: tuple[str, ...] = (
    "numpy",
    "scipy",
    "mujoco",
    "dm-control",
    "dm-env",
    "mcap",
    "mcap-ros2-support",
    "rerun-sdk",
)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class CartPoleGeometry:
    """What the 3D scene (URDF, Rerun) needs to draw the cart-pole, SI units.

    The defaults are the MJCF model ``models/cart_pendulum.xml``'s numbers (a test compares them
    with ``ftsmc.envs.rig_physics.RigGeometry`` read from the compiled model): ``pole_length_m`` is
    the full rod length l_p, the cart centre travels ``[-rail_half_travel_m, +rail_half_travel_m]``
    between the end stops, ``cart_size_m`` is the cart box (x, y, z) and the hinge sits at
    ``pivot_offset_m`` from the cart centre.
    """

    pole_length_m: float = 0.5
    rail_half_travel_m: float = 0.5
    cart_size_m: tuple[float, float, float] = (0.2, 0.1, 0.08)
    pole_radius_m: float = 0.006
    pivot_offset_m: tuple[float, float, float] = (0.0, -0.062, 0.0)
    cart_mass_kg: float = 1.0
    pole_mass_kg: float = 0.1

    @classmethod
    def from_parameters(cls, params, **overrides) -> CartPoleGeometry:
        """Geometry of a :class:`ftsmc.models.CartPoleParameters` (lengths and masses)."""
        values = dict(
            pole_length_m=params.pole_length_m,
            cart_mass_kg=params.cart_mass_kg,
            pole_mass_kg=params.pole_mass_kg,
        )
        values.update(overrides)
        return cls(**values)


@dataclass
class RunInfo:
    """Everything a log needs to say what ran and how to run it again.

    Parameters
    ----------
    scenario : str
        Scenario name (``"swingup"``, ``"vdp"``, ...).
    config : dict
        The full scenario configuration, JSON-serialisable.
    gains : dict
        Controller gains, JSON-serialisable.
    seed : int or None
        Seed of every random source of the run.
    package_version, git_commit : str
        ``ftsmc`` version and the commit of the tree it ran from (``"+dirty"`` if modified).
    dependencies : dict
        ``distribution -> version`` of the dependencies that matter (see
        :func:`collect_versions`).
    model_xml : str or None
        Text of the MJCF model the run simulated (attached to the MCAP log, hashed in its
        metadata); None for analytic plants and hardware.
    geometry : CartPoleGeometry or None
        Cart-pole geometry for the URDF and the 3D scene; None for plants that are not a
        cart-pole (Van der Pol): no ``/tf`` and no URDF then.
    mode_names : dict
        ``code -> name`` of the supervisor modes that the float field ``mode`` encodes.
    command : str or None
        The command line that reproduces the run (e.g. ``"ftsmc run swingup --seed 3"``);
        if None, the sinks record ``ftsmc run <scenario> --seed <seed>``.
    control_period_s : float or None
        Control period [s], for the record.
    """

    scenario: str
    config: dict = field(default_factory=dict)
    gains: dict = field(default_factory=dict)
    seed: int | None = None
    package_version: str = ""
    git_commit: str = ""
    dependencies: dict = field(default_factory=dict)
    model_xml: str | None = None
    geometry: CartPoleGeometry | None = field(default_factory=CartPoleGeometry)
    mode_names: dict = field(default_factory=dict)
    command: str | None = None
    control_period_s: float | None = None

    @classmethod
    def from_environment(cls, scenario: str, **kwargs) -> RunInfo:
        """A :class:`RunInfo` with version, commit and dependencies filled in from this process
        (see :func:`collect_versions`); keywords as for the constructor."""
        versions = collect_versions()
        kwargs.setdefault("package_version", versions["package_version"])
        kwargs.setdefault("git_commit", versions["git_commit"])
        kwargs.setdefault("dependencies", versions["dependencies"])
        return cls(scenario, **kwargs)

    @property
    def rerun_command(self) -> str:
        """The command line that reproduces the run."""
        if self.command:
            return self.command
        cmd = f"ftsmc run {self.scenario}"
        return cmd + (f" --seed {self.seed}" if self.seed is not None else "")

    def to_json_dict(self) -> dict[str, Any]:
        """All fields as JSON-serialisable values (the model XML replaced by its length)."""
        d = asdict(self)
        d["model_xml"] = None if self.model_xml is None else f"<{len(self.model_xml)} chars>"
        d["mode_names"] = {str(k): v for k, v in self.mode_names.items()}
        d["rerun_command"] = self.rerun_command
        return d


def git_commit_of(repo: str | Path) -> str:
    """``HEAD``'s hash, with ``+dirty`` when a tracked file changed; ``"unknown"`` outside a
    repository, before its first commit or without git. One ``git status`` gives both (the
    ``branch.oid`` header and a line per changed file): a process start costs 5-10 ms here."""
    try:
        lines = subprocess.run(
            ["git", "-C", str(repo), "status", "--porcelain=v2", "--branch",
             "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.splitlines()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    sha = next((line.split()[2] for line in lines if line.startswith("# branch.oid ")), None)
    if sha is None or sha == "(initial)":
        return "unknown"
    dirty = any(not line.startswith("#") for line in lines)
    return sha + ("+dirty" if dirty else "")


def collect_versions() -> dict[str, Any]:
    """Package version, git commit (best effort) and dependency versions of this process.

    Looked up once a process (a copy each call): they describe the code the process imported,
    and the lookups (nine package metadata files and a ``git status``) cost 20-30 ms, which
    every logged run paid before its first period.

    Returns
    -------
    dict
        ``{"package_version": str, "git_commit": str, "dependencies": {name: version},
        "python": str}``; unknown values are ``"unknown"``, a distribution that is not
        installed is left out.
    """
    versions = _process_versions()
    return {**versions, "dependencies": dict(versions["dependencies"])}


@functools.cache
def _process_versions() -> dict[str, Any]:
    try:
        version = importlib.metadata.version("ftsmc")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    deps = {}
    for name in TRACKED_DEPENDENCIES:
        try:
            deps[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return {
        "package_version": version,
        "git_commit": git_commit_of(Path(__file__).resolve().parents[2]),
        "dependencies": deps,
        "python": sys.version.split()[0],
    }


@runtime_checkable
class RunSink(Protocol):
    """What the closed-loop runner logs to (one instance per run)."""

    def start(self, fields: Sequence[str], run_info: RunInfo) -> None:
        """Begin a run. ``fields[0]`` is ``"t"`` [s]; every row of :meth:`log_row` aligns
        with ``fields``."""
        ...

    def log_row(self, row: Sequence[float]) -> None:
        """One control step, floats aligned with the ``fields`` given to :meth:`start`.

        A sink may also take its rows in blocks: with a method ``log_rows(rows)`` (an array
        ``(n, len(fields))`` of consecutive steps) and an attribute ``block_period_s`` (the
        longest stretch of time [s] a block may span), the runner gives it a block at least
        that often, in simulation and in wall time, and never calls ``log_row``. An optional
        ``block_wall_s`` bounds the wall time apart (the MCAP log: 1 s of simulation time,
        at most one 0.1 s chunk period of wall time)."""
        ...

    def log_event(self, t_s: float, kind: str, detail: str) -> None:
        """A discrete event at time ``t_s`` [s]: safety events, mode switches."""
        ...

    def finish(self, metrics: Mapping[str, float]) -> None:
        """End the run with its final metrics. Idempotent."""
        ...


class TeeSink:
    """Several sinks behind one :class:`RunSink`; ``finish`` reaches every sink even if one
    fails (the first error is re-raised afterwards)."""

    def __init__(self, *sinks: RunSink):
        self.sinks = tuple(sinks)

    def start(self, fields: Sequence[str], run_info: RunInfo) -> None:
        for s in self.sinks:
            s.start(fields, run_info)

    def log_row(self, row: Sequence[float]) -> None:
        for s in self.sinks:
            s.log_row(row)

    @property
    def block_period_s(self) -> float | None:
        """The shortest ``block_period_s`` of the sinks if each takes blocks, else None (the
        runner then gives rows one by one: a live viewer stamps each as it comes)."""
        periods = [getattr(s, "block_period_s", None) for s in self.sinks]
        if not periods or any(p is None or not hasattr(s, "log_rows")
                              for s, p in zip(self.sinks, periods, strict=True)):
            return None
        return min(periods)

    @property
    def block_wall_s(self) -> float | None:
        """The shortest wall time a block may wait for any of the sinks (each one's
        ``block_wall_s``, else its ``block_period_s``), or None as :attr:`block_period_s`."""
        if self.block_period_s is None:
            return None
        walls = [getattr(s, "block_wall_s", None) for s in self.sinks]
        return min(s.block_period_s if w is None else w
                   for s, w in zip(self.sinks, walls, strict=True))

    def log_rows(self, rows) -> None:
        """A block of rows to every sink (each takes blocks: see :attr:`block_period_s`)."""
        for s in self.sinks:
            s.log_rows(rows)

    def log_event(self, t_s: float, kind: str, detail: str) -> None:
        for s in self.sinks:
            s.log_event(t_s, kind, detail)

    def finish(self, metrics: Mapping[str, float]) -> None:
        error = None
        for s in self.sinks:
            try:
                s.finish(metrics)
            except Exception as e:  # noqa: BLE001 - finish every sink, then report
                error = error or e
        if error is not None:
            raise error

    @property
    def last_t_s(self) -> float:
        """Latest row time any sink has seen [s]."""
        return max((getattr(s, "last_t_s", 0.0) for s in self.sinks), default=0.0)


def make_sink(
    mcap: str | Path | None = None,
    *,
    rerun_spawn: bool = False,
    rerun_connect: str | None = None,
    rerun_serve: bool = False,
    rerun_save: str | Path | None = None,
    log_rate_hz: float | None = None,
    time_base: str = "sim",
    rerun_ports: tuple[int, int] | None = None,
) -> TeeSink:
    """The sinks a CLI run asks for, behind one :class:`TeeSink`.

    Parameters
    ----------
    mcap : path, optional
        MCAP log (``--out``); see :class:`~ftsmc.io.mcap_log.McapSink`.
    rerun_spawn : bool
        ``--rerun``: spawn a native Rerun viewer.
    rerun_connect : str, optional
        ``--rerun-connect URL``: stream to a running viewer or server.
    rerun_serve : bool
        ``--rerun-serve``: serve gRPC and the web viewer on 127.0.0.1.
    rerun_save : path, optional
        ``--rerun-save FILE.rrd``: write a Rerun recording.
    log_rate_hz : float, optional
        ``--log-rate HZ``: the MCAP log keeps at most this many rows per second of run.
    time_base : {"sim", "wall"}
        ``--log-time``: MCAP message times from ``t = 0`` or on the wall clock.
    rerun_ports : (int, int), optional
        ``--rerun-grpc-port``, ``--rerun-web-port`` of ``--rerun-serve`` (default: Rerun's).
    """
    sinks: list[RunSink] = []
    if mcap is not None:
        from .mcap_log import McapSink

        # Compacted at finish into chunks of at most 1 MiB: fewer chunks for plain Rerun to
        # import, and one damaged byte still costs one chunk.
        sinks.append(McapSink(mcap, log_rate_hz=log_rate_hz, time_base=time_base, compact=True))
    rerun_modes = [
        ("spawn", {}) if rerun_spawn else None,
        ("connect", {"url": rerun_connect}) if rerun_connect else None,
        ("serve", {} if rerun_ports is None else {"grpc_port": rerun_ports[0],
                                                  "web_port": rerun_ports[1]})
        if rerun_serve else None,
        ("save", {"path": rerun_save}) if rerun_save else None,
    ]
    for mode in filter(None, rerun_modes):
        from .rerun_live import RerunSink

        sinks.append(RerunSink(mode[0], **mode[1]))
    return TeeSink(*sinks)


@contextlib.contextmanager
def run_guard(sink: RunSink, *, handle_sigterm: bool = True) -> Iterator[RunSink]:
    """Finish ``sink`` however the ``with`` block ends.

    On normal exit nothing is done (the runner calls ``finish(metrics)`` itself; if it did not,
    ``finish({})`` is called). On an exception, including ``KeyboardInterrupt`` (SIGINT) and
    SIGTERM (turned into :class:`ftsmc.envs.signals.Terminated`, ``SystemExit(143)``, by the
    process's one SIGTERM guard while the block runs, in the main thread only), an ``"aborted"``
    event naming the cause is logged and ``finish({})`` is called before the exception propagates.
    The previous SIGTERM handler is restored when the last guard holder exits.

    Examples
    --------
    >>> with run_guard(McapSink("run.mcap")) as sink:          # doctest: +SKIP
    ...     sink.start(fields, info)
    ...     for row in rows: sink.log_row(row)
    ...     sink.finish(metrics)
    """
    from ftsmc.envs.signals import Terminated, sigterm_guard

    with sigterm_guard(handle_sigterm):
        try:
            yield sink
        except BaseException as exc:
            cause = "SIGTERM" if isinstance(exc, Terminated) else type(exc).__name__
            with contextlib.suppress(Exception):
                t = float(getattr(sink, "last_t_s", 0.0))
                sink.log_event(t if math.isfinite(t) else 0.0, "aborted", f"{cause}: {exc}")
            # A failing finish must not hide why the run stopped.
            with contextlib.suppress(Exception):
                sink.finish({})
            raise
        else:
            sink.finish({})


def json_dumps(value: Any) -> str:
    """Deterministic JSON (sorted keys) of a run's config or gains; non-JSON values (numpy
    scalars, tuples, dataclasses) are converted to their closest JSON form."""

    def default(o):
        if hasattr(o, "tolist"):
            return o.tolist()
        if hasattr(o, "__dataclass_fields__"):
            return asdict(o)
        return repr(o)

    return json.dumps(value, sort_keys=True, default=default)
