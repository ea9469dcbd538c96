"""Cost of MCAP logging: ``log_row`` per call, a stand-in closed loop with and without a log,
the generic ``mcap_ros2`` writer for the same messages, and the chunk CRC-32.

Part of ``ftsmc bench`` (:func:`log_cost_bench`); speed is measured here, never asserted.
"""

from __future__ import annotations

import io
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from ftsmc.envs.plant_params import CONTROL_TIMESTEP_S
from ftsmc.io import RunInfo
from ftsmc.io.cdr import SCHEMAS
from ftsmc.io.mcap_log import McapSink
from ftsmc.io.topics import TF_TOPIC, plan_topics

__all__ = ["TYPICAL_FIELDS", "benchmark_log_cost", "log_cost_bench"]

#: A typical cart-pole field list (what the runner logs for the adaptive FTSMC).
TYPICAL_FIELDS: tuple[str, ...] = (
    "t", "theta", "theta_dot", "x", "x_dot", "force_n", "u_raw", "ref", "ref_dot", "ref_ddot",
    "e1", "e2", "s", "sdot", "chi_hat", "phi_hat", "u_eq", "u_reach", "u_robust", "mode",
    "theta_ddot_model", "theta_ddot_engine", "lumped_disturbance",
)  # fmt: skip


def _pendulum_loop(
    n: int, log=None, dt: float = CONTROL_TIMESTEP_S.default, substeps: int = 1
) -> list[list[float]] | None:
    """A stand-in closed loop: a PD-stabilised reduced pendulum (Eq. 42) with its cart.

    Calls ``log(row)`` with a row of :data:`TYPICAL_FIELDS` every step; with ``log=None`` it
    returns the rows instead. ``substeps`` Euler substeps of the plant per control step make
    the loop as expensive as a real one.
    """
    from ftsmc.models import CartPoleParameters, ReducedPendulumModel  # noqa: PLC0415

    params = CartPoleParameters()
    f_b = ReducedPendulumModel(params).f_b
    m_l = params.pole_mass_kg * params.half_length_m
    M = params.total_mass_kg
    th, om, x, v = 0.3, 0.0, 0.0, 0.0
    rows: list[list[float]] = []
    out = rows.append if log is None else log
    sin, cos = math.sin, math.cos
    h = dt / substeps
    for k in range(n):
        t = k * dt
        f, b = f_b(th, om, t)
        u = max(-20.0, min(20.0, 6.0 * th + 0.8 * om))
        acc = f + b * u - 0.5 * om
        s = om + 5.0 * th
        out([t, th, om, x, v, u, u, 0.0, 0.0, 0.0, th, om, s, acc + 5.0 * om, 1.0, 0.5,
             u, 0.0, 0.0, 1.0, f + b * u, acc, acc - f - b * u])
        for _ in range(substeps):
            f, b = f_b(th, om, t)
            acc = f + b * u - 0.5 * om
            a_x = (u + m_l * (cos(th) * acc - om * om * sin(th))) / M
            th, om, x, v = th + h * om, om + h * acc, x + h * v, v + h * a_x
    return rows if log is None else None


def _timed_calls(method: str, items, out: Path, info_: RunInfo, with_finish: bool = False,
                 **sink_options) -> float:
    """Seconds for calling the sink's ``method`` (``log_row``, ``log_rows``) on each item,
    on a sink started outside the timing and finished inside it ``with_finish``, else
    outside."""
    sink = McapSink(out, **sink_options)
    sink.start(TYPICAL_FIELDS, info_)
    log = getattr(sink, method)
    t0 = time.perf_counter()
    for item in items:
        log(item)
    if with_finish:
        sink.finish({})
    seconds = time.perf_counter() - t0
    sink.finish({})
    return seconds


def _timed_log(rows, out: Path, info_: RunInfo, **sink_options) -> tuple[float, float]:
    """(seconds for ``log_row`` over ``rows``, seconds for the same empty loop)."""
    t0 = time.perf_counter()
    for _r in rows:
        pass
    t_empty = time.perf_counter() - t0
    return _timed_calls("log_row", rows, out, info_, **sink_options), t_empty


def _timed_blocks(rows, out: Path, info_: RunInfo, block: int = 1000) -> float:
    """Seconds for ``log_rows`` over ``rows`` in arrays of ``block`` rows (the closed-loop
    runner's way: one array per second of simulation time, made for its scorer anyway, so
    not timed), ``finish`` included: back to back, each call waits for the writer thread's
    block before, so this is what the rows cost the writer, not what a loop pays."""
    arrays = [np.array(rows[i:i + block]) for i in range(0, len(rows), block)]
    return _timed_calls("log_rows", arrays, out, info_, with_finish=True)


def _worst_call(rows, out: Path, info_: RunInfo) -> float:
    """The longest single ``log_row`` call (one that writes a chunk) [s]."""
    sink = McapSink(out)
    sink.start(TYPICAL_FIELDS, info_)
    worst, clock = 0.0, time.perf_counter
    for r in rows:
        t0 = clock()
        sink.log_row(r)
        worst = max(worst, clock() - t0)
    sink.finish({})
    return worst


def _loops(n: int, out: Path, info_: RunInfo, substeps: int, repeats: int) -> dict[str, float]:
    """Best-of-``repeats`` wall time of the stand-in loop: bare, logged, logged without CRCs.

    Alternated, so that load on a shared machine hits all three alike; the minimum is the
    least disturbed measurement.
    """
    best = {"plain": math.inf, "logged": math.inf, "logged_no_crc": math.inf}
    for _ in range(repeats):
        t0 = time.perf_counter()
        _pendulum_loop(n, lambda row: None, substeps=substeps)
        best["plain"] = min(best["plain"], time.perf_counter() - t0)
        for key, crc in (("logged", True), ("logged_no_crc", False)):
            sink = McapSink(out, chunk_crc=crc)
            sink.start(TYPICAL_FIELDS, info_)
            t0 = time.perf_counter()
            _pendulum_loop(n, sink.log_row, substeps=substeps)
            sink.finish({})
            best[key] = min(best[key], time.perf_counter() - t0)
    return best


def _generic_cost(rows) -> float:
    """Seconds per row of the generic ``mcap_ros2`` writer for the same per-step messages."""
    from mcap_ros2.writer import Writer as Ros2Writer  # noqa: PLC0415

    w = Ros2Writer(io.BytesIO())
    schema = {name: w.register_msgdef(name, text) for name, text in SCHEMAS.items()}
    topics = plan_topics(TYPICAL_FIELDS)
    col = {f: i for i, f in enumerate(TYPICAL_FIELDS)}

    def val(r, s):
        return r[col[s]] if isinstance(s, str) else s

    t0 = time.perf_counter()
    for r in rows:
        ns = int(round(r[0] * 1e9))
        stamp = {"sec": ns // 10**9, "nanosec": ns % 10**9}
        for tp in topics:
            msg = {"header": {"stamp": stamp, "frame_id": ""}, "name": list(tp.names)}
            for k, srcs in tp.arrays().items():
                msg[k] = [val(r, s) for s in srcs]
            w.write_message(tp.topic, schema["sensor_msgs/msg/JointState"], msg, log_time=ns)
        th = r[col["theta"]]
        tf = {"transforms": [
            {"header": {"stamp": stamp, "frame_id": "world"}, "child_frame_id": "cart",
             "transform": {"translation": {"x": r[col["x"]], "y": 0.0, "z": 0.0},
                           "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}},
            {"header": {"stamp": stamp, "frame_id": "cart"}, "child_frame_id": "pole",
             "transform": {"translation": {"x": 0.0, "y": 0.0, "z": 0.0},
                           "rotation": {"x": 0.0, "y": -math.sin(th / 2), "z": 0.0,
                                        "w": math.cos(th / 2)}}},
        ]}
        w.write_message(TF_TOPIC, schema["tf2_msgs/msg/TFMessage"], tf, log_time=ns)
    t = time.perf_counter() - t0
    w.finish()
    return t / len(rows)


def benchmark_log_cost(
    n: int = 20000,
    path: str | os.PathLike | None = None,
    substeps: int = 20,
    repeats: int = 3,
) -> dict[str, float]:
    """Cost of :meth:`McapSink.log_row` for ``n`` rows of :data:`TYPICAL_FIELDS`.

    Returns
    -------
    dict
        ``us_per_log_row``: mean time per ``log_row`` call [us], chunk writing included (a
        loop over precomputed rows with logging minus the same loop without);
        ``us_per_log_row_no_crc``: the same without chunk CRCs; ``us_crc_per_row``: their
        difference, the chunk CRC-32's cost per row [us]; ``us_per_row_in_blocks``: the
        same rows given to :meth:`McapSink.log_rows` in arrays of 1000 (as the closed-loop
        runner gives them), ``finish`` included, per row [us];
        ``us_log_row_max``: the longest single call (one that writes a chunk) [us];
        ``loop_us_per_step`` and ``loop_us_per_step_logged``: wall time per step of a
        stand-in closed loop (a pendulum integrated in Python with ``substeps`` plant
        substeps per step, about as costly as the real loop) without and with an
        :class:`McapSink`, ``finish`` included [us], best of ``repeats``; ``slowdown``:
        their ratio minus one (the budget: 0.10, issue #31); ``slowdown_crc``: what the CRCs
        add to it; ``us_per_row_generic_ros2``: the generic ``mcap_ros2`` writer for the same
        messages [us]; ``bytes_per_row``: file size per row; ``rows``.
    """
    rows = _pendulum_loop(n)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(path) if path is not None else Path(tmp) / "bench.mcap"
        info_ = RunInfo("benchmark", seed=0)
        t_crc, t_plain, t_blocks = math.inf, math.inf, math.inf
        for _ in range(max(1, repeats)):
            t_log, t_empty = _timed_log(rows, out, info_, chunk_crc=False)
            t_plain = min(t_plain, t_log - t_empty)
            t_log, t_empty = _timed_log(rows, out, info_)
            t_crc = min(t_crc, t_log - t_empty)
            t_blocks = min(t_blocks, _timed_blocks(rows, out, info_))
        size = out.stat().st_size
        worst = _worst_call(rows, out, info_)
        loops = _loops(n, out, info_, substeps, repeats)
        generic = _generic_cost(rows[: min(n, 2000)])
    return {
        "rows": float(n),
        "us_per_log_row": t_crc / n * 1e6,
        "us_per_log_row_no_crc": t_plain / n * 1e6,
        "us_crc_per_row": (t_crc - t_plain) / n * 1e6,
        "us_per_row_in_blocks": t_blocks / n * 1e6,
        "us_log_row_max": worst * 1e6,
        "loop_us_per_step": loops["plain"] / n * 1e6,
        "loop_us_per_step_logged": loops["logged"] / n * 1e6,
        "slowdown": loops["logged"] / loops["plain"] - 1.0,
        "slowdown_crc": (loops["logged"] - loops["logged_no_crc"]) / loops["plain"],
        "us_per_row_generic_ros2": generic * 1e6,
        "bytes_per_row": size / n,
    }


def log_cost_bench(quick: bool = False) -> dict:
    """The ``ftsmc bench`` block: :func:`benchmark_log_cost`, fewer rows with ``quick``."""
    r = benchmark_log_cost(n=5000 if quick else 20000, repeats=1 if quick else 3)
    return {"mcap_log_cost": r}
