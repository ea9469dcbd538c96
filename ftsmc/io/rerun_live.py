"""Live view of a run in Rerun: :class:`RerunSink`.

The sink logs what Rerun's own MCAP importer makes of an :class:`~ftsmc.io.mcap_log.McapSink`
log, under the same entity paths, so the project blueprint (:mod:`ftsmc.io.blueprint`) lays
out a live run, its ``.rrd`` file and a recorded MCAP log alike. The entities are written by
:class:`~ftsmc.io.rerun_entities.EntityWriter`, which ``ftsmc view`` uses too, on the
timelines ``sim_time`` (a duration from t = 0) and ``wall_time`` (the wall-clock instant each
row reached the sink):

- ``/controller/position``: every field but ``t`` as one multi-series scalar entity, named;
- ``/joint_states/{position,velocity,effort}``: slider and hinge (cart-pole runs);
- ``/cart_pendulum/...``: the URDF (:mod:`ftsmc.io.urdf`), posed by ``/tf`` transforms
  world -> cart -> pole; ``/robot_description``: its text;
- ``/force``: the applied force as an arrow on the cart;
- ``/phase/e1_e2``, ``/phase/s_sdot``: phase portraits (points, accumulated by the blueprint);
- ``/display/theta_wrapped``: ``theta`` wrapped to (-pi, pi] for display (raw on ``/controller``);
- ``/events`` (text log) and ``/metrics`` (text document).

Scalars are sent in columns (``send_columns``) once per ``batch_period_s`` of simulation time,
at the full control rate; the 3D scene and the phase portraits are decimated to
``display_rate_hz``.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import rerun as rr

from . import RunInfo
from .blueprint import build_blueprint
from .rerun_api import check_rerun_api
from .rerun_entities import EntityWriter, metrics_markdown
from .topics import (
    ROBOT_NAME,
    is_cart_pole,
)
from .urdf import cart_pole_urdf

__all__ = ["MODES", "RerunSink", "rerun_binary", "spawn_viewer", "start_web_server",
           "wait_for_port", "web_viewer_url"]

#: ``mode`` values of :class:`RerunSink` and the CLI flag each stands for.
MODES = {
    "spawn": "spawn a native viewer (default of --rerun)",
    "connect": "--rerun-connect URL: stream to a running viewer or server",
    "serve": "--rerun-serve: host a gRPC server and the web viewer on 127.0.0.1",
    "save": "--rerun-save FILE.rrd: write a recording",
}
#: Metadata keys (MCAP ``run`` record) that RerunSink also records as recording properties.
APPLICATION_ID = "ftsmc"


def rerun_binary() -> str:
    """Path of the ``rerun`` CLI binary shipped with the installed ``rerun-sdk``."""
    import rerun_cli  # noqa: PLC0415 - only needed to locate the binary

    path = Path(rerun_cli.__file__).with_name("rerun")
    if path.exists():
        return str(path)
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("the rerun CLI binary was not found (is rerun-sdk installed?)")
    return found


def spawn_viewer(rec: rr.RecordingStream, *, port: int = 9876, blueprint=None) -> None:
    """Spawn a native viewer listening on ``port`` and stream ``rec`` to it.

    Uses the viewer binary of the installed ``rerun-sdk`` explicitly: the SDK's own lookup
    searches ``PATH``, which lacks it when the virtual env is not activated.
    """
    rr.spawn(
        port=port,
        connect=True,
        executable_path=rerun_binary(),
        default_blueprint=blueprint,
        recording=rec,
    )


def start_web_server(bind: str, grpc_port: int, web_port: int) -> tuple[subprocess.Popen, str]:
    """Start ``rerun --serve-web`` on ``bind`` (its own session: it outlives the run and a
    Ctrl-C of it) and wait until both ports answer; ``(process, gRPC URL)``. A server that
    exits first (a port taken meanwhile) is a RuntimeError, not a URL that does not answer."""
    server = subprocess.Popen(
        [rerun_binary(), "--serve-web", "--bind", bind, "--port", str(grpc_port),
         "--web-viewer-port", str(web_port)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        for port in (grpc_port, web_port):
            wait_for_port(bind, port, process=server)
    except BaseException:
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGTERM)
        raise
    return server, f"rerun+http://{bind}:{grpc_port}/proxy"


def web_viewer_url(bind: str, web_port: int, grpc_url: str) -> str:
    """The address a browser opens to see what the server at ``grpc_url`` holds."""
    return f"http://{bind}:{web_port}/?url={grpc_url}"


def wait_for_port(host: str, port: int, timeout_s: float = 15.0,
                  process: subprocess.Popen | None = None) -> None:
    """Wait until something accepts TCP connections on ``host:port``."""
    deadline = time.monotonic() + timeout_s
    while True:
        if process is not None and process.poll() is not None:
            raise RuntimeError(f"the Rerun server exited (status {process.returncode}) before "
                               f"{host}:{port} answered")
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"nothing listens on {host}:{port} after {timeout_s} s"
                ) from None
            time.sleep(0.05)


class RerunSink:
    """:class:`~ftsmc.io.RunSink` that streams a run to Rerun.

    Parameters
    ----------
    mode : {"spawn", "connect", "serve", "save"}
        ``spawn`` a native viewer; ``connect`` to ``url``; ``serve`` a gRPC server and the web
        viewer bound to ``bind`` (default 127.0.0.1), left running after the run so the data
        can still be browsed (stop it with :meth:`stop_server`); ``save`` to ``path`` (.rrd).
    url : str, optional
        ``rerun+http://HOST:PORT/proxy`` for ``connect`` (default: the local viewer).
    path : str or Path, optional
        Output file for ``save``.
    grpc_port, web_port : int
        Ports for ``serve`` (the viewer then is ``http://127.0.0.1:WEB?url=rerun+http://
        127.0.0.1:GRPC/proxy``); ``grpc_port`` is also the port of a spawned viewer.
    bind : str
        Address the ``serve`` server binds to.
    display_rate_hz : float
        Rate of the 3D scene and the phase portraits [Hz].
    batch_period_s, max_latency_s : float
        The buffered rows are sent once ``batch_period_s`` of simulation time or
        ``max_latency_s`` of wall time has passed since the last send [s]. Each send costs a
        few milliseconds whatever its size, so long batches keep the cost per row low
        (about 4 us at 1 kHz and 0.5 s) while the wall-time bound keeps a real-time run live.
    recording_id : str, optional
        Rerun recording id (default: scenario name plus a random suffix).
    """

    def __init__(
        self,
        mode: str = "spawn",
        *,
        url: str | None = None,
        path: str | os.PathLike | None = None,
        grpc_port: int = 9876,
        web_port: int = 9090,
        bind: str = "127.0.0.1",
        display_rate_hz: float = 50.0,
        batch_period_s: float = 0.5,
        max_latency_s: float = 0.1,
        recording_id: str | None = None,
    ):
        check_rerun_api()
        if mode not in MODES:
            raise ValueError(f"mode must be one of {sorted(MODES)}, got {mode!r}")
        if mode == "save" and path is None:
            raise ValueError("mode 'save' needs path=FILE.rrd, got path=None")
        for name, v in (("display_rate_hz", display_rate_hz), ("batch_period_s", batch_period_s),
                        ("max_latency_s", max_latency_s)):
            if not (isinstance(v, (int, float)) and 0 < v < math.inf):
                raise ValueError(f"{name} must satisfy 0 < {name} < inf, got {v!r}")
        self.mode = mode
        self.url = url
        self.path = None if path is None else Path(path)
        self.grpc_port = grpc_port
        self.web_port = web_port
        self.bind = bind
        self.display_rate_hz = float(display_rate_hz)
        self.batch_period_s = float(batch_period_s)
        self.max_latency_s = float(max_latency_s)
        self.recording_id = recording_id
        self.server: subprocess.Popen | None = None
        self.last_t_s = 0.0
        self._started = False
        self._finished = False

    # ------------------------------------------------------------------ RunSink
    def start(self, fields: Sequence[str], run_info: RunInfo) -> None:
        """Connect, send the blueprint and the static scene."""
        if self._started:
            raise RuntimeError("RerunSink was already started")
        if run_info is None:
            run_info = RunInfo("unnamed")
        self.fields = tuple(fields)
        self.run_info = run_info
        self._col = {f: i for i, f in enumerate(self.fields)}
        self._cart = is_cart_pole(self.fields) and run_info.geometry is not None
        rid = self.recording_id or f"{run_info.scenario}-{uuid.uuid4().hex[:8]}"
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=rid)
        rec.set_log_tick_enabled(False)
        rec.set_log_time_enabled(False)
        self.rec = rec
        blueprint = build_blueprint(self.fields, cart_pole=self._cart)
        if self.mode == "save":
            self.path.parent.mkdir(parents=True, exist_ok=True)
            rec.save(self.path, default_blueprint=blueprint)
        elif self.mode == "spawn":
            spawn_viewer(rec, port=self.grpc_port, blueprint=blueprint)
        elif self.mode == "connect":
            rec.connect_grpc(self.url, default_blueprint=blueprint)
        else:
            self.server, self.url = start_web_server(self.bind, self.grpc_port, self.web_port)
            rec.connect_grpc(self.url, default_blueprint=blueprint)
            print(f"Rerun web viewer: {web_viewer_url(self.bind, self.web_port, self.url)}"
                  f" (server pid {self.server.pid})", file=sys.stderr)
        rec.send_recording_name(f"{run_info.scenario} (seed {run_info.seed})")
        rec.send_property("run", rr.AnyValues(
            scenario=run_info.scenario,
            seed=-1 if run_info.seed is None else int(run_info.seed),
            rerun_command=run_info.rerun_command,
            git_commit=run_info.git_commit,
            package_version=run_info.package_version,
        ))
        self._writer = EntityWriter(rec, self.fields, run_info.geometry if self._cart else None)
        self._writer.log_static(
            cart_pole_urdf(run_info.geometry, name=ROBOT_NAME) if self._cart else None)
        self._rows: list[tuple] = []
        self._wall_ns: list[int] = []
        self._next_send_t = -math.inf
        self._next_send_wall = -math.inf
        self._last_frame = -math.inf
        self._started = True

    def log_row(self, row: Sequence[float]) -> None:
        """Buffer one control step; send the buffer every ``batch_period_s``."""
        self._rows.append(tuple(row))
        self._wall_ns.append(time.time_ns())
        t = row[0]
        if t >= self._next_send_t or time.monotonic() >= self._next_send_wall:
            self._next_send_t = t + self.batch_period_s
            self._next_send_wall = time.monotonic() + self.max_latency_s
            self._send()

    def log_event(self, t_s: float, kind: str, detail: str) -> None:
        """An event on ``/events`` at ``t_s`` [s]."""
        self._send()
        level = "ERROR" if kind == "aborted" else "WARN" if kind.startswith(
            ("safety", "limit", "clamp", "stop", "fault")) else "INFO"
        # "[kind] detail", as Rerun's importer renders an rcl_interfaces/msg/Log.
        self._writer.send_events([t_s], [f"[{kind}] {detail}"], [level], [time.time_ns()])

    def finish(self, metrics: Mapping[str, float]) -> None:
        """Send what is buffered and the metrics, then flush and disconnect. Idempotent."""
        if not self._started or self._finished:
            return
        self._finished = True
        self._send()
        self._writer.send_metrics(self.last_t_s, metrics_markdown(metrics), time.time_ns())
        self.rec.flush()
        self.rec.disconnect()

    def stop_server(self) -> None:
        """Stop the ``serve`` mode server (it outlives :meth:`finish` on purpose)."""
        if self.server is not None and self.server.poll() is None:
            os.killpg(self.server.pid, signal.SIGTERM)
            self.server.wait(timeout=10)
        self.server = None

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.finish({})

    # ------------------------------------------------------------------ logging
    def _send(self) -> None:
        if not self._rows:
            return
        data = np.array(self._rows, dtype=np.float64)
        wall_ns = np.array(self._wall_ns, dtype=np.int64)
        self._rows, self._wall_ns = [], []
        t = data[:, 0]
        self.last_t_s = float(t[-1])
        self._writer.send_rows(data, wall_ns)
        # Display-rate decimation: the first row of every new display frame.
        frame = np.floor(t * self.display_rate_hz)
        keep = np.flatnonzero(np.diff(frame, prepend=self._last_frame) > 0)
        if keep.size == 0:
            return
        self._last_frame = frame[keep[-1]]
        self._writer.send_display(data[keep], wall_ns[keep])
