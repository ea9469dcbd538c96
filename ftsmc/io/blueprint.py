"""The project's Rerun blueprint: 3D scene, phase portraits and the paper's time series.

One blueprint serves a live run (:class:`ftsmc.io.rerun_live.RerunSink`), its ``.rrd`` file
and a recorded MCAP log opened with :func:`ftsmc.io.rerun_view.view`, because all three have
the same entities: the MCAP topics as Rerun's importer names them (``/joint_states/position``,
``/controller/position``, ``/tf``, ``/cart_pendulum/...``, ``/events``, ``/metrics``) plus the
few derived ones both viewers add (``/force``, ``/phase/e1_e2``, ``/phase/s_sdot``,
``/display/theta_wrapped``), all on the timeline ``sim_time`` (simulation time, a duration
from ``t = 0``; :mod:`ftsmc.io.rerun_entities`). Plain ``rerun RUN.mcap`` (Rerun's importer,
no blueprint) has the same entities on ``message_log_time`` instead.

Every controller signal is a series of ``/controller/position`` (see :mod:`ftsmc.io.topics`);
each figure below is a time-series view of that entity that shows only its own series
(``SeriesLines.visible_series``), with fixed colours named in the view title.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import rerun as rr
import rerun.blueprint as rrb

from .topics import (
    CONTROLLER_TOPIC,
    EVENTS_TOPIC,
    FORCE_ENTITY,
    METRICS_TOPIC,
    PHASE_E_ENTITY,
    PHASE_S_ENTITY,
    ROBOT_NAME,
    TF_TOPIC,
    THETA_WRAPPED_ENTITY,
    is_cart_pole,
)

__all__ = ["FIGURES", "Figure", "TIMELINE", "build_blueprint", "figure_series"]

#: The timeline every entity is logged on: simulation time, a duration from t = 0.
TIMELINE = "sim_time"

#: Series colours, in the order a figure lists its signals.
PALETTE: tuple[tuple[str, tuple[int, int, int]], ...] = (
    ("orange", (250, 150, 30)),
    ("cyan", (60, 200, 230)),
    ("magenta", (220, 80, 200)),
    ("green", (110, 200, 90)),
    ("yellow", (235, 220, 60)),
    ("red", (230, 70, 60)),
)


@dataclass(frozen=True)
class Figure:
    """A time-series view: a title and the fields it plots (those the run logs)."""

    key: str
    title: str
    fields: tuple[str, ...]


#: The paper's figures (plus cart, model check and mode), in layout order.
FIGURES: tuple[Figure, ...] = (
    Figure("theta", "θ and reference [rad]", ("theta", "x1", "ref")),
    Figure("theta_dot", "dθ/dt and reference [rad/s]", ("theta_dot", "x2", "ref_dot")),
    Figure("u", "control u [N]", ("force_n", "u", "u_raw", "u_eq", "u_reach", "u_robust")),
    Figure("s", "sliding variable s", ("s", "sdot")),
    Figure("adaptation", "adaptive estimates χ̂ and φ̂", ("chi_hat", "phi_hat")),
    Figure(
        "model",
        "model prediction of the acceleration vs the plant's, lumped disturbance",
        ("theta_ddot_model", "theta_ddot_engine", "x2_dot_model", "x2_dot_engine",
         "lumped_disturbance"),
    ),
    Figure("cart", "cart position [m] and velocity [m/s]", ("x", "x_dot")),
    Figure("mode", "supervisor mode", ("mode",)),
)


def figure_series(fields: Sequence[str]) -> list[tuple[Figure, list[str]]]:
    """The figures a run with ``fields`` has, each with the fields it shows.

    Fields no figure names (``e1``, ``e2``, ``ref_ddot``, extras) go to a last figure,
    ``other``.
    """
    present = list(fields[1:]) if fields and fields[0] == "t" else list(fields)
    out, used = [], set()
    for fig in FIGURES:
        shown = [f for f in fig.fields if f in present]
        if shown:
            out.append((fig, shown))
            used.update(shown)
    rest = [f for f in present if f not in used]
    if rest:
        out.append((Figure("other", "other signals", tuple(rest)), rest))
    return out


def _series_view(fig: Figure, shown: list[str], names: list[str]) -> rrb.TimeSeriesView:
    colors = [(128, 128, 128)] * len(names)
    labels = []
    for k, f in enumerate(shown):
        cname, rgb = PALETTE[k % len(PALETTE)]
        colors[names.index(f)] = rgb
        labels.append(f"{f} ({cname})")
    title = f"{fig.title}: " + ", ".join(labels)
    return rrb.TimeSeriesView(
        origin=CONTROLLER_TOPIC + "/position",
        name=title,
        overrides={
            CONTROLLER_TOPIC + "/position": rr.SeriesLines(
                visible_series=[n in shown for n in names], colors=colors
            )
        },
        plot_legend=rrb.PlotLegend(visible=False),
    )


def build_blueprint(
    fields: Sequence[str],
    *,
    cart_pole: bool | None = None,
    timeline: str = TIMELINE,
) -> rrb.Blueprint:
    """The project blueprint for a run that logs ``fields`` (``fields[0] == "t"``).

    Parameters
    ----------
    fields : sequence of str
        The run's field names, as given to :meth:`RunSink.start`.
    cart_pole : bool, optional
        Whether to include the 3D scene; default: if the fields are a cart-pole's.
    timeline : str
        Timeline the phase portraits accumulate over (from the start to the time cursor).
    """
    names = list(fields[1:])
    cart = is_cart_pole(fields) if cart_pole is None else cart_pole
    trail = rrb.VisibleTimeRanges(
        [
            rrb.VisibleTimeRange(
                timeline,
                start=rrb.TimeRangeBoundary.infinite(),
                end=rrb.TimeRangeBoundary.cursor_relative(),
            )
        ]
    )
    phase = rrb.Horizontal(
        rrb.Spatial2DView(origin=PHASE_E_ENTITY, name="phase e1 - e2", time_ranges=trail),
        rrb.Spatial2DView(origin=PHASE_S_ENTITY, name="phase s - ds/dt", time_ranges=trail),
    )
    logs = rrb.Tabs(
        rrb.TextLogView(origin=EVENTS_TOPIC, name="events"),
        rrb.TextDocumentView(origin=METRICS_TOPIC, name="metrics"),
    )
    left: list = [phase, logs]
    shares = [2.0, 1.0]
    if cart:
        scene = rrb.Spatial3DView(
            origin="/",
            contents=[f"/{ROBOT_NAME}/**", TF_TOPIC, FORCE_ENTITY],
            name="cart-pole (front view: x right, z up, theta counter-clockwise)",
            # From -y, so the picture is the front view of the sign convention.
            eye_controls=rrb.EyeControls3D(
                position=(0.0, -1.6, 0.3), look_target=(0.0, 0.0, 0.05), eye_up=(0.0, 0.0, 1.0)
            ),
        )
        left.insert(0, scene)
        shares.insert(0, 3.0)
    views = [_series_view(fig, shown, names) for fig, shown in figure_series(fields)]
    if "theta" in names:
        views.insert(1, rrb.TimeSeriesView(
            origin=THETA_WRAPPED_ENTITY, name="theta wrapped to (-pi, pi] [rad] (display only)",
            plot_legend=rrb.PlotLegend(visible=False)))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(*left, row_shares=shares),
            rrb.Grid(*views, grid_columns=2),
            column_shares=[2.0, 3.0],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=timeline),
    )
