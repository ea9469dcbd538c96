"""Open a recorded MCAP log in Rerun with the project's blueprint: :func:`view`.

Plain ``rerun RUN.mcap`` already shows the joint plots, all controller signals and the moving
3D cart-pole (URDF + ``/tf`` + ``/joint_states``), laid out by Rerun's own heuristics, on its
timeline ``message_log_time`` (a timestamp: a sim-time log starts on 1970-01-01).
:func:`view` logs the log itself, with the live sink's code
(:class:`~ftsmc.io.rerun_entities.EntityWriter`) from the ``/controller`` rows read in bulk,
so it shows what a live run shows: simulation time as a duration from 0, wall time as a
second timeline for a ``--log-time wall`` log, ``theta`` wrapped to (-pi, pi] beside the raw
angle, phase portraits and the force arrow, laid out by the blueprint of
:mod:`ftsmc.io.blueprint` (the paper's figures as separate views). The 3D scene is posed at
the display rate; the events and metrics are decoded from ``/events`` and ``/metrics``.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import rerun as rr
from mcap.reader import make_reader

from . import CartPoleGeometry
from .blueprint import build_blueprint
from .cdr import joint_state_layout
from .mcap_columns import topic_messages, topics_messages
from .output_paths import check_output_file, created_folders, remove_created, user_umask
from .rerun_api import check_rerun_api
from .rerun_entities import EntityWriter, metrics_markdown
from .rerun_live import APPLICATION_ID, spawn_viewer, start_web_server, web_viewer_url
from .topics import CONTROLLER_TOPIC, EVENTS_TOPIC, METRICS_TOPIC, ROBOT_NAME, is_cart_pole
from .urdf import cart_pole_urdf

__all__ = ["read_controller", "view"]


def _run_metadata(path: str | os.PathLike) -> dict[str, str]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        for m in reader.iter_metadata():
            if m.name == "run":
                return dict(m.metadata)
    return {}


def _json(text: str | None, default):
    """A metadata value written as JSON; ``default`` when absent or not JSON (another
    writer's ``run`` record)."""
    try:
        return json.loads(text) if text else default
    except ValueError:
        return default


def _decoded_controller(path: str | os.PathLike) -> tuple[list[str], np.ndarray] | None:
    """``/controller`` of another writer, decoded message by message; None unless every
    message is a JointState-like message with one name per position."""
    from mcap_ros2.decoder import DecoderFactory  # noqa: PLC0415

    names, values = None, []
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _s, _c, _m, msg in reader.iter_decoded_messages(topics=[CONTROLLER_TOPIC]):
                n, pos = list(getattr(msg, "name", ())), list(getattr(msg, "position", ()))
                if not n or len(n) != len(pos) or (names is not None and n != names):
                    return None
                names = n
                values.append(pos)
    except Exception:  # noqa: BLE001 - a message the ROS 2 decoder cannot read
        return None
    if names is None:
        return None
    return names, np.asarray(values, dtype=np.float64)


def _reader_messages(path: str | os.PathLike) -> tuple[list[int], list[bytes]]:
    """``/controller`` through the ``mcap`` reader, for a log without a chunk index."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        payloads, times = [], []
        for _schema, _channel, message in reader.iter_messages(topics=[CONTROLLER_TOPIC]):
            payloads.append(message.data)
            times.append(message.log_time)
    return times, payloads


def read_controller(path: str | os.PathLike, messages=None) -> tuple[list[str], np.ndarray]:
    """The ``/controller`` signals of an MCAP log: ``(fields, rows)``.

    ``fields`` starts with ``"t"``; ``rows`` has shape ``(n, len(fields))``, ``t`` [s] from
    the message log times, counted from the run's start (metadata ``run.start_time_ns``, for
    logs on the wall-clock time base). Decoded in one numpy pass with the message's fixed
    layout; another writer's JointState is decoded message by message, and a log with no
    usable ``/controller`` gives ``(["t"], empty)``. The messages are read in bulk through the
    summary's chunk index (:func:`~ftsmc.io.mcap_columns.topic_messages`), by the ``mcap``
    reader where the log has none. ``messages``: ``(log_times, payloads)`` already read.
    """
    times, payloads = messages or topic_messages(path, CONTROLLER_TOPIC) or _reader_messages(path)
    if not payloads:
        return ["t"], np.empty((0, 1))
    meta = _run_metadata(path)
    names = _json(meta.get("fields"), [])[1:]
    layout = joint_state_layout(names) if names else None
    if layout is not None and all(len(p) == layout.size for p in payloads):
        decoded = np.frombuffer(b"".join(payloads), dtype=layout.dtype())
        values = decoded["position"].reshape(len(payloads), len(names))
    else:
        other = _decoded_controller(path)
        if other is None or len(other[1]) != len(times):
            return ["t"], np.empty((0, 1))
        names, values = other
    rows = np.empty((len(payloads), 1 + len(names)))
    rows[:, 1:] = values
    origin = meta.get("start_time_ns", "")
    t0 = int(origin) if origin.isdigit() else 0
    rows[:, 0] = (np.asarray(times, dtype=np.int64) - t0) * 1e-9
    return ["t", *names], rows


def _geometry(meta: dict[str, str]) -> CartPoleGeometry | None:
    """The cart-pole geometry the log's ``run.geometry`` metadata records, or None."""
    recorded = _json(meta.get("geometry"), None)
    if not isinstance(recorded, dict):
        return None
    try:
        return CartPoleGeometry(**{k: tuple(v) if isinstance(v, list) else v
                                   for k, v in recorded.items()})
    except TypeError:  # another writer's or another version's record
        return None


def _decoded(path: str | os.PathLike, topic: str, messages) -> tuple[np.ndarray, list]:
    """``(log_times [ns], decoded messages)`` of ``topic``, from the bulk ``messages`` when
    given, else through the ``mcap`` reader; empty when the messages cannot be decoded."""
    from mcap_ros2.decoder import DecoderFactory  # noqa: PLC0415

    empty = (np.empty(0, np.int64), [])
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        try:
            if messages is None:
                pairs = [(m.log_time, d) for _s, _c, m, d in
                         reader.iter_decoded_messages(topics=[topic])]
                return np.asarray([t for t, _ in pairs], np.int64), [d for _, d in pairs]
            times, payloads = messages
            channel = next(c for c in reader.get_summary().channels.values() if c.topic == topic)
            schema = reader.get_summary().schemas[channel.schema_id]
            decode = DecoderFactory().decoder_for(channel.message_encoding, schema)
            return times, [decode(p) for p in payloads]
        except Exception:  # noqa: BLE001 - another writer's message the decoder cannot read
            return empty


def _log_text(writer: EntityWriter, path, bulk: dict | None, t0: int, wall: bool) -> None:
    """``/events`` and ``/metrics`` of the log, as the live sink logs them."""
    levels = {10: "DEBUG", 20: "INFO", 30: "WARN", 40: "ERROR", 50: "CRITICAL"}
    times, logs = _decoded(path, EVENTS_TOPIC, bulk and bulk[EVENTS_TOPIC])
    if logs:
        writer.send_events((times - t0) * 1e-9,
                           [f"[{getattr(m, 'name', '')}] {getattr(m, 'msg', '')}" for m in logs],
                           [levels.get(getattr(m, "level", 20), "INFO") for m in logs],
                           times if wall else None)
    times, texts = _decoded(path, METRICS_TOPIC, bulk and bulk[METRICS_TOPIC])
    for t_ns, m in zip(times, texts, strict=True):
        data = str(getattr(m, "data", ""))
        metrics = _json(data, None)
        document = metrics_markdown(metrics) if isinstance(metrics, dict) else data
        writer.send_metrics((int(t_ns) - t0) * 1e-9, document, int(t_ns) if wall else None)


def _log_recording(rec: rr.RecordingStream, path, bulk: dict | None, fields, rows,
                   display_rate_hz: float) -> None:
    """The log's entities (:class:`~ftsmc.io.rerun_entities.EntityWriter`, as a live run
    has them): every row, the display-rate scene and phase portraits, events and metrics;
    ``bulk``: the messages :func:`~ftsmc.io.mcap_columns.topics_messages` read."""
    meta = _run_metadata(path)
    geometry = _geometry(meta)
    writer = EntityWriter(rec, fields, geometry)
    writer.log_static(cart_pole_urdf(geometry, name=ROBOT_NAME) if writer.cart else None)
    origin = meta.get("start_time_ns", "")
    t0 = int(origin) if origin.isdigit() else 0
    wall = t0 > 0  # a log on the wall-clock time base: log_time is the Unix time of each row
    if rows.shape[0]:
        wall_ns = t0 + np.rint(rows[:, 0] * 1e9).astype(np.int64) if wall else None
        writer.send_rows(rows, wall_ns)
        frame = np.floor(rows[:, 0] * display_rate_hz)
        keep = np.flatnonzero(np.diff(frame, prepend=-np.inf) > 0)
        writer.send_display(rows[keep], None if wall_ns is None else wall_ns[keep])
    _log_text(writer, path, bulk, t0, wall)


def view(
    mcap_path: str | os.PathLike,
    save: str | os.PathLike | None = None,
    *,
    display_rate_hz: float = 50.0,
    port: int = 9876,
    serve_ports: tuple[int, int] | None = None,
) -> Path | str | None:
    """Open a recorded MCAP log in the Rerun viewer with the project's blueprint.

    Parameters
    ----------
    mcap_path : str or Path
        An MCAP log written by :class:`~ftsmc.io.mcap_log.McapSink` (any MCAP file opens; the
        blueprint then only has the views whose signals the log has).
    save : str or Path, optional
        Write a ``.rrd`` recording (blueprint included) instead of spawning a viewer; for
        headless machines and for sharing.
    display_rate_hz : float
        Rate of the derived phase-portrait points and force arrows [Hz].
    port : int
        Port of the spawned viewer (an already running viewer on that port is reused).
    serve_ports : (int, int), optional
        Serve the log to the web viewer on 127.0.0.1 on these (gRPC, web) ports instead of
        spawning a viewer (headless machines); the server keeps running after the call.

    Returns
    -------
    Path, str or None
        The ``.rrd`` written, the web viewer's URL, or None when a viewer was spawned.

    Raises
    ------
    ConfigError
        ``FILE`` when the file is not an MCAP log, or is cut short or damaged.
    """
    from ftsmc.errors import ConfigError  # noqa: PLC0415

    from .mcap_info import info  # noqa: PLC0415
    from .mcap_scan import intact_by_crcs  # noqa: PLC0415
    from .viewer_checks import require_display  # noqa: PLC0415

    check_rerun_api()
    mcap_path = Path(mcap_path)
    if save is not None:  # before the log is read: a bad output is refused at once
        save = check_output_file(save, "--save", [("FILE", mcap_path)])
    elif serve_ports is None:
        require_display("view")
    # A finished log its own CRCs vouch for needs no record-by-record scan (seconds).
    checked = {"complete": True} if intact_by_crcs(mcap_path) else info(mcap_path)
    if not checked["complete"]:
        raise ConfigError("FILE", "a complete MCAP log (ftsmc log recover FILE FIXED.mcap "
                          "makes one of a cut or damaged log)",
                          f"{mcap_path} ({checked['status']}: {checked['stopped_at']})")
    bulk = topics_messages(mcap_path, [CONTROLLER_TOPIC, EVENTS_TOPIC, METRICS_TOPIC])
    fields, rows = read_controller(mcap_path, bulk and bulk[CONTROLLER_TOPIC])
    cart = is_cart_pole(fields) and _geometry(_run_metadata(mcap_path)) is not None
    blueprint = build_blueprint(fields, cart_pole=cart)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"{mcap_path.stem}")
    rec.set_log_tick_enabled(False)
    rec.set_log_time_enabled(False)
    shown: Path | str | None = save
    with contextlib.ExitStack() as stack:
        if save is not None:
            rec.save(stack.enter_context(_partial_rrd(save)), default_blueprint=blueprint)
        elif serve_ports is not None:
            server, url = start_web_server("127.0.0.1", *serve_ports)
            rec.connect_grpc(url, default_blueprint=blueprint)
            shown = web_viewer_url("127.0.0.1", serve_ports[1], url)
            print(f"Rerun web viewer: {shown} (server pid {server.pid}; kill {server.pid} "
                  "stops it)", file=sys.stderr)
        else:
            spawn_viewer(rec, port=port, blueprint=blueprint)
        _log_recording(rec, mcap_path, bulk, fields, rows, display_rate_hz)
        rec.flush()
        rec.disconnect()  # closes the file sink: the recording is whole before its rename
    return shown


@contextlib.contextmanager
def _partial_rrd(save: Path):
    """A temporary path beside ``save`` for the recording, renamed over ``save`` when the
    block ends normally and removed otherwise: a failed conversion leaves no partial ``.rrd``
    (and no folder made for it)."""
    made = created_folders(save.parent)
    save.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=save.parent, prefix=f".{save.name}.", suffix=".partial")
    os.fchmod(fd, 0o666 & ~user_umask())  # the user's umask, as a plain open() gives
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, save)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        remove_created(made)
        raise
