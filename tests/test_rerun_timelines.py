"""Timelines and wrapped angles of the Rerun recordings, read back from real ``.rrd`` files.

A live run (``RerunSink`` in save mode, as ``--rerun-save`` uses it) and ``ftsmc view --save``
of an MCAP log: simulation time is a duration timeline starting at 0, wall time a timestamp
timeline where it is known, and ``/display/theta_wrapped`` stays in (-pi, pi] while the raw
``theta`` of ``/controller/position`` equals the log's angle.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_mcap_log import FIELDS, run_info, synthetic_rows, write_run  # noqa: E402

from ftsmc.io.blueprint import TIMELINE  # noqa: E402
from ftsmc.io.rerun_entities import WALL_TIMELINE, wrap_angle  # noqa: E402
from ftsmc.io.rerun_live import RerunSink  # noqa: E402
from ftsmc.io.rerun_view import read_controller, view  # noqa: E402
from ftsmc.io.topics import CONTROLLER_TOPIC, THETA_WRAPPED_ENTITY  # noqa: E402

DURATION_S = 1.0
THETA = FIELDS.index("theta")


def spinning_rows() -> list[list[float]]:
    """Rows whose ``theta`` turns through -4 pi .. 4 pi (a swing-up that spins), with the
    edge values -pi, pi and 3 pi on the way."""
    rows = [list(r) for r in synthetic_rows(DURATION_S)]
    theta = np.linspace(-4 * math.pi, 4 * math.pi, len(rows))
    theta[[10, 20, 30]] = [-math.pi, math.pi, 3 * math.pi]
    for r, th in zip(rows, theta, strict=True):
        r[THETA] = float(th)
    return rows


def columns(rrd: Path, entity: str) -> dict[str, pa.ChunkedArray]:
    """The temporal rows of ``entity``: its timeline columns and components, concatenated."""
    batches = [c.to_record_batch() for c in RrdReader(rrd).stream()
               if c.entity_path == entity and not c.is_static]
    assert batches, f"no temporal chunk of {entity} in {rrd}"
    table = pa.Table.from_batches(batches[:1]).schema
    merged = pa.concat_tables([pa.Table.from_batches([b]).select(table.names) for b in batches])
    return {name: merged.column(name) for name in merged.column_names}


def scalars(cols: dict) -> np.ndarray:
    name = next(n for n in cols if n.endswith("Scalars:scalars"))
    return np.array([np.asarray(v, dtype=np.float64) for v in cols[name].to_pylist()])


def assert_timelines(cols: dict, t_s: np.ndarray, wall: bool) -> None:
    sim = cols[TIMELINE]
    assert pa.types.is_duration(sim.type), sim.type
    sim_s = sim.cast(pa.int64()).to_numpy() * 1e-9
    assert sim_s[0] == 0.0
    np.testing.assert_allclose(sim_s, t_s, atol=1e-9)
    if wall:
        assert pa.types.is_timestamp(cols[WALL_TIMELINE].type), cols[WALL_TIMELINE].type
        wall_ns = cols[WALL_TIMELINE].cast(pa.int64()).to_numpy()
        assert np.all(np.diff(wall_ns) >= 0) and wall_ns[0] > 1.7e18  # after 2023, in order
    else:
        assert WALL_TIMELINE not in cols


def assert_angles(rrd: Path, theta: np.ndarray) -> None:
    raw = scalars(columns(rrd, CONTROLLER_TOPIC + "/position"))[:, THETA - 1]
    np.testing.assert_array_equal(raw, theta)  # the raw angle, as logged
    wrapped = scalars(columns(rrd, THETA_WRAPPED_ENTITY)).ravel()
    assert np.all(wrapped > -math.pi) and np.all(wrapped <= math.pi), (wrapped.min(), wrapped.max())
    # Same angle: a whole number of turns apart.
    turns = (theta - wrapped) / (2 * math.pi)
    np.testing.assert_allclose(turns, np.rint(turns), atol=1e-9)
    assert wrapped[10] == math.pi and wrapped[20] == math.pi  # -pi and pi: both pi
    assert wrapped[30] == pytest.approx(math.pi)  # 3 pi


def test_wrap_angle_is_half_open_and_keeps_the_angle():
    angles = np.array([-math.pi, math.pi, 3 * math.pi, -3 * math.pi, 0.0, -1e-20, 1e-20,
                       2 * math.pi, 1e6, -1e6, np.nan])
    w = wrap_angle(angles)
    assert np.isnan(w[-1])
    w, angles = w[:-1], angles[:-1]
    assert np.all(w > -math.pi) and np.all(w <= math.pi), w
    assert w[0] == math.pi and w[1] == math.pi and w[5] == -1e-20 and w[6] == 1e-20
    np.testing.assert_allclose(np.sin(w), np.sin(angles), atol=1e-9)
    np.testing.assert_allclose(np.cos(w), np.cos(angles), atol=1e-9)


def test_live_recording_has_sim_duration_wall_timestamp_and_wrapped_theta(tmp_path):
    rows = spinning_rows()
    path = tmp_path / "live.rrd"
    sink = RerunSink("save", path=path)
    sink.start(FIELDS, run_info())
    for r in rows:
        sink.log_row(r)
    sink.log_event(0.5, "mode", "swing_up -> balance")
    sink.finish({"ise": 1.0})
    data = np.array(rows)
    assert_timelines(columns(path, CONTROLLER_TOPIC + "/position"), data[:, 0], wall=True)
    assert_timelines(columns(path, THETA_WRAPPED_ENTITY), data[:, 0], wall=True)
    events = columns(path, "/events")
    assert pa.types.is_duration(events[TIMELINE].type)
    assert WALL_TIMELINE in events
    assert_angles(path, data[:, THETA])


@pytest.mark.parametrize("time_base", ["sim", "wall"])
def test_viewed_log_has_sim_duration_from_0_wall_time_where_logged(tmp_path, time_base):
    log = tmp_path / "run.mcap"
    write_run(log, spinning_rows(), [(0.5, "mode", "swing_up -> balance")], time_base=time_base)
    _fields, data = read_controller(log)
    out = view(log, save=tmp_path / "view.rrd")
    wall = time_base == "wall"
    for entity in (CONTROLLER_TOPIC + "/position", THETA_WRAPPED_ENTITY, "/tf", "/events",
                   "/metrics"):
        cols = columns(out, entity)
        assert pa.types.is_duration(cols[TIMELINE].type), (entity, cols[TIMELINE].type)
        assert (WALL_TIMELINE in cols) == wall, entity
    assert_timelines(columns(out, CONTROLLER_TOPIC + "/position"), data[:, 0], wall=wall)
    assert_angles(out, data[:, THETA])
    if wall:  # the wall timeline is the log's own log_time
        from ftsmc.io.mcap_columns import topic_messages
        log_ns, _ = topic_messages(log, CONTROLLER_TOPIC)
        got = columns(out, CONTROLLER_TOPIC + "/position")[WALL_TIMELINE]
        np.testing.assert_array_equal(got.cast(pa.int64()).to_numpy(), log_ns)


def test_run_rerun_save_and_view_of_its_log_have_the_same_timelines(tmp_path):
    """``ftsmc run --rerun-save`` (live) and ``ftsmc view --save`` of that run's log, through
    the CLI: both recordings index the same rows on ``sim_time`` from 0, and the wrapped theta
    of both is the same display series."""
    from ftsmc.cli.main import main

    out, live = tmp_path / "run", tmp_path / "live.rrd"
    assert main(["run", "swingup", "--duration", "0.5", "--set", "task=none", "--no-progress",
                 "--out", str(out),
                 "--rerun-save", str(live)]) == 0
    viewed = tmp_path / "viewed.rrd"
    assert main(["view", str(out / "run.mcap"), "--save", str(viewed)]) == 0
    _fields, data = read_controller(out / "run.mcap")
    live_cols = columns(live, THETA_WRAPPED_ENTITY)
    view_cols = columns(viewed, THETA_WRAPPED_ENTITY)
    assert_timelines(live_cols, data[:, 0], wall=True)  # a live run knows its wall time
    assert_timelines(view_cols, data[:, 0], wall=False)  # a sim-time log does not
    np.testing.assert_array_equal(scalars(live_cols), scalars(view_cols))
    np.testing.assert_array_equal(scalars(view_cols).ravel(), wrap_angle(data[:, THETA]))
