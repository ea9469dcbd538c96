"""The project's Rerun entities from a block of rows, sent in columns.

One code path for the live sink (:class:`~ftsmc.io.rerun_live.RerunSink`, a batch at a time)
and for ``ftsmc view`` of an MCAP log (:func:`~ftsmc.io.rerun_view.view`, the whole log at
once), so a live run, its ``.rrd`` and a viewed log have the same entities on the same
timelines:

- ``sim_time`` (:data:`~ftsmc.io.blueprint.TIMELINE`): simulation time ``t`` as a *duration*
  from 0 (Rerun shows ``0 s`` ... ``20 s``, not a date in 1970);
- ``wall_time`` (:data:`WALL_TIMELINE`): the wall-clock instant of each row as a timestamp,
  where it is known (a live run; a log written with ``--log-time wall``).

Angles are shown twice: the raw ``theta`` stays a series of ``/controller/position`` (what the
log holds), and :data:`THETA_WRAPPED_ENTITY` is ``theta`` wrapped to (-pi, pi] [rad] for
display (a swing-up's pendulum turns through several multiples of 2 pi).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence

import numpy as np
import rerun as rr

from . import CartPoleGeometry
from .blueprint import TIMELINE
from .topics import (
    CART_POLE_FRAMES,
    CONTROLLER_TOPIC,
    EVENTS_TOPIC,
    FORCE_ENTITY,
    JOINT_STATES_TOPIC,
    METRICS_TOPIC,
    PHASE_E_ENTITY,
    PHASE_S_ENTITY,
    ROBOT_DESCRIPTION_TOPIC,
    ROBOT_NAME,
    TF_TOPIC,
    THETA_WRAPPED_ENTITY,
    is_cart_pole,
    plan_topics,
)
from .urdf import COLORS

__all__ = ["WALL_TIMELINE", "EntityWriter", "time_columns", "wrap_angle"]

#: Timeline of the wall-clock instant of each row (a timestamp, Unix epoch).
WALL_TIMELINE = "wall_time"
#: Length of the force arrow per newton [m/N].
FORCE_ARROW_M_PER_N = 0.02
_TWO_PI = 2.0 * np.pi


def wrap_angle(angle_rad) -> np.ndarray:
    """``angle_rad`` wrapped to (-pi, pi] [rad]; an angle already there is kept exactly, NaN
    stays NaN."""
    angle = np.asarray(angle_rad, dtype=np.float64)
    wrapped = np.pi - np.mod(np.pi - angle, _TWO_PI)
    # np.mod of a tiny negative number rounds to 2 pi itself: -pi, outside the half-open range.
    wrapped = np.where(wrapped <= -np.pi, wrapped + _TWO_PI, wrapped)
    # pi - (pi - a) rounds small angles (1e-20 -> 0): keep those in range as they are.
    return np.where((angle > -np.pi) & (angle <= np.pi), angle, wrapped)


def time_columns(t_s, wall_ns=None) -> list[rr.TimeColumn]:
    """The index columns of rows at simulation times ``t_s`` [s]: ``sim_time`` (a duration
    from 0), and ``wall_time`` from ``wall_ns`` [ns since the Unix epoch] when given."""
    columns = [rr.TimeColumn(TIMELINE, duration=np.rint(np.asarray(t_s) * 1e9)
                             .astype("timedelta64[ns]"))]
    if wall_ns is not None:
        columns.append(rr.TimeColumn(
            WALL_TIMELINE, timestamp=np.asarray(wall_ns, dtype=np.int64).astype("datetime64[ns]")))
    return columns


def metrics_markdown(metrics: Mapping[str, float]) -> str:
    """The ``/metrics`` document: a markdown table and the JSON the MCAP log holds."""
    clean = {str(k): float(v) for k, v in metrics.items()}
    table = "\n".join(f"| {k} | {v:.6g} |" for k, v in sorted(clean.items()))
    return (f"| metric | value |\n|---|---|\n{table}\n\n```json\n"
            f"{json.dumps(clean, sort_keys=True)}\n```")


class EntityWriter:
    """Sends rows of ``fields`` to ``rec`` as the project's entities.

    Parameters
    ----------
    rec : rerun.RecordingStream
    fields : sequence of str
        The row's field names (``fields[0] == "t"``).
    geometry : CartPoleGeometry, optional
        The cart-pole's dimensions: with cart-pole fields, the 3D scene (URDF, ``/tf``,
        ``/force``) and ``/joint_states`` are logged too.
    """

    def __init__(self, rec: rr.RecordingStream, fields: Sequence[str],
                 geometry: CartPoleGeometry | None):
        self.rec = rec
        self.fields = tuple(fields)
        self.col = {f: i for i, f in enumerate(self.fields)}
        self.geometry = geometry if is_cart_pole(self.fields) else None
        self.joint_topic = plan_topics(self.fields)[0] if self.geometry is not None else None

    @property
    def cart(self) -> bool:
        return self.geometry is not None

    def log_static(self, urdf: str | None) -> None:
        """Series names, point styles and the URDF (``urdf``: its text, for a cart-pole)."""
        rec = self.rec
        rec.log(CONTROLLER_TOPIC + "/position", rr.SeriesLines(names=list(self.fields[1:])),
                static=True)
        if "theta" in self.col:
            rec.log(THETA_WRAPPED_ENTITY, rr.SeriesLines(names=["theta wrapped"]), static=True)
        if self.joint_topic is not None:
            for name in self.joint_topic.arrays():
                rec.log(f"{JOINT_STATES_TOPIC}/{name}",
                        rr.SeriesLines(names=list(self.joint_topic.names)), static=True)
        if self.cart and urdf is not None:
            rec.log_file_from_contents(f"{ROBOT_NAME}.urdf", urdf.encode(), static=True)
            rec.log(ROBOT_DESCRIPTION_TOPIC, rr.TextDocument(urdf), static=True)
        if self.cart:
            rec.log(FORCE_ENTITY, rr.CoordinateFrame("cart"), static=True)
        for entity, color in ((PHASE_E_ENTITY, COLORS["cart"]), (PHASE_S_ENTITY, COLORS["pole"])):
            rec.log(entity, rr.Points2D.from_fields(
                colors=[tuple(int(255 * c) for c in color)], radii=[-1.5]), static=True)

    def column(self, data: np.ndarray, source) -> np.ndarray:
        """Field ``source`` of ``data`` (NaN where absent), or the constant ``source``."""
        if isinstance(source, str):
            i = self.col.get(source)
            return data[:, i] if i is not None else np.full(data.shape[0], np.nan)
        return np.full(data.shape[0], float(source))

    def send_rows(self, data: np.ndarray, wall_ns=None) -> None:
        """Every row at full rate: ``/controller/position``, the wrapped angle and
        ``/joint_states``."""
        rec = self.rec
        times = time_columns(data[:, 0], wall_ns)
        rec.send_columns(CONTROLLER_TOPIC + "/position", times,
                         rr.Scalars.columns(scalars=data[:, 1:]))
        if "theta" in self.col:
            rec.send_columns(THETA_WRAPPED_ENTITY, times, rr.Scalars.columns(
                scalars=wrap_angle(data[:, self.col["theta"]])))
        if self.joint_topic is not None:
            for name, sources in self.joint_topic.arrays().items():
                values = np.column_stack([self.column(data, s) for s in sources])
                rec.send_columns(f"{JOINT_STATES_TOPIC}/{name}", times,
                                 rr.Scalars.columns(scalars=values))

    def send_display(self, d: np.ndarray, wall_ns=None) -> None:
        """Rows decimated to the display rate: phase portraits and the 3D scene."""
        times = time_columns(d[:, 0], wall_ns)
        for entity, a, b in ((PHASE_E_ENTITY, "e1", "e2"), (PHASE_S_ENTITY, "s", "sdot")):
            if a in self.col and b in self.col:
                self.rec.send_columns(entity, times, rr.Points2D.columns(
                    positions=np.column_stack([d[:, self.col[a]], d[:, self.col[b]]])))
        if self.cart:
            self._send_scene(d, times, wall_ns)

    def _send_scene(self, d: np.ndarray, times, wall_ns) -> None:
        n = d.shape[0]
        x, theta = d[:, self.col["x"]], d[:, self.col["theta"]]
        translation = np.zeros((2 * n, 3))
        translation[0::2, 0] = x
        translation[1::2] = self.geometry.pivot_offset_m
        quaternion = np.zeros((2 * n, 4))
        quaternion[0::2, 3] = 1.0
        quaternion[1::2, 1] = -np.sin(0.5 * theta)
        quaternion[1::2, 3] = np.cos(0.5 * theta)
        parents, children = zip(*CART_POLE_FRAMES, strict=True)
        # Two transforms per instant, as Rerun's importer turns one TFMessage into two rows.
        self.rec.send_columns(
            TF_TOPIC,
            time_columns(np.repeat(d[:, 0], 2), None if wall_ns is None else np.repeat(wall_ns, 2)),
            rr.Transform3D.columns(translation=translation, quaternion=quaternion,
                                   parent_frame=list(parents) * n,
                                   child_frame=list(children) * n),
        )
        vectors = np.zeros((n, 3))
        vectors[:, 0] = np.nan_to_num(self.column(d, "force_n")) * FORCE_ARROW_M_PER_N
        self.rec.send_columns(FORCE_ENTITY, times, rr.Arrows3D.columns(
            origins=np.zeros((n, 3)), vectors=vectors,
            colors=np.tile(np.array([230, 70, 60, 255], np.uint8), (n, 1)),
            radii=np.full(n, 0.008)))

    def send_events(self, t_s, texts: Sequence[str], levels: Sequence[str], wall_ns=None) -> None:
        """Text log lines on ``/events`` at ``t_s`` [s]."""
        if len(texts):
            self.rec.send_columns(EVENTS_TOPIC, time_columns(np.maximum(0.0, t_s), wall_ns),
                                  rr.TextLog.columns(text=list(texts), level=list(levels)))

    def send_metrics(self, t_s: float, document: str, wall_ns=None) -> None:
        """The metrics document on ``/metrics`` at ``t_s`` [s]."""
        self.rec.send_columns(
            METRICS_TOPIC, time_columns([t_s], None if wall_ns is None else [wall_ns]),
            rr.TextDocument.columns(text=[document], media_type=["text/markdown"]))
