"""Open a recorded MCAP log in Rerun with the project's blueprint: :func:`view`.

Plain ``rerun RUN.mcap`` already shows the joint plots, all controller signals and the moving
3D cart-pole (URDF + ``/tf`` + ``/joint_states``), laid out by Rerun's own heuristics.
:func:`view` adds what only the project knows: the blueprint of :mod:`ftsmc.io.blueprint`
(the paper's figures as separate views), and the derived entities a live run has too (phase
portraits, force arrow), computed from the log's ``/controller`` messages.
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

from .blueprint import TIMELINE, build_blueprint
from .cdr import joint_state_layout
from .mcap_columns import topic_messages
from .output_paths import check_output_file, created_folders, remove_created, user_umask
from .rerun_api import check_rerun_api
from .rerun_live import (
    APPLICATION_ID,
    FORCE_ARROW_M_PER_N,
    _timestamps,
    spawn_viewer,
    start_web_server,
    web_viewer_url,
)
from .topics import (
    CONTROLLER_TOPIC,
    FORCE_ENTITY,
    PHASE_E_ENTITY,
    PHASE_S_ENTITY,
    is_cart_pole,
)
from .urdf import COLORS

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


def read_controller(path: str | os.PathLike) -> tuple[list[str], np.ndarray]:
    """The ``/controller`` signals of an MCAP log: ``(fields, rows)``.

    ``fields`` starts with ``"t"``; ``rows`` has shape ``(n, len(fields))``, ``t`` [s] from
    the message log times, counted from the run's start (metadata ``run.start_time_ns``, for
    logs on the wall-clock time base). Decoded in one numpy pass with the message's fixed
    layout; another writer's JointState is decoded message by message, and a log with no
    usable ``/controller`` gives ``(["t"], empty)``. The messages are read in bulk through the
    summary's chunk index (:func:`~ftsmc.io.mcap_columns.topic_messages`), by the ``mcap``
    reader where the log has none.
    """
    times, payloads = topic_messages(path, CONTROLLER_TOPIC) or _reader_messages(path)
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


def _log_derived(rec: rr.RecordingStream, fields, rows, display_rate_hz: float, cart: bool):
    col = {f: i for i, f in enumerate(fields)}
    t = rows[:, 0]
    frame = np.floor(t * display_rate_hz)
    keep = np.flatnonzero(np.diff(frame, prepend=-np.inf) > 0)
    d = rows[keep]
    times = [rr.TimeColumn(TIMELINE, timestamp=_timestamps(d[:, 0]))]
    for entity, a, b, color in (
        (PHASE_E_ENTITY, "e1", "e2", COLORS["cart"]),
        (PHASE_S_ENTITY, "s", "sdot", COLORS["pole"]),
    ):
        if a in col and b in col:
            rec.log(entity, rr.Points2D.from_fields(
                colors=[tuple(int(255 * c) for c in color)], radii=[-1.5]), static=True)
            rec.send_columns(entity, times, rr.Points2D.columns(
                positions=np.column_stack([d[:, col[a]], d[:, col[b]]])))
    if cart and "force_n" in col:
        n = d.shape[0]
        vectors = np.zeros((n, 3))
        vectors[:, 0] = np.nan_to_num(d[:, col["force_n"]]) * FORCE_ARROW_M_PER_N
        rec.log(FORCE_ENTITY, rr.CoordinateFrame("cart"), static=True)
        rec.send_columns(FORCE_ENTITY, times, rr.Arrows3D.columns(
            origins=np.zeros((n, 3)), vectors=vectors,
            colors=np.tile(np.array([230, 70, 60, 255], np.uint8), (n, 1)),
            radii=np.full(n, 0.008)))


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
    fields, rows = read_controller(mcap_path)
    meta = _run_metadata(mcap_path)
    cart = is_cart_pole(fields) and _json(meta.get("geometry"), None) is not None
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
        rec.log_file_from_path(mcap_path)
        if rows.shape[0]:
            _log_derived(rec, fields, rows, display_rate_hz, cart)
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
