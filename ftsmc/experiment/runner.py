"""The closed loop: one plant (any ``dm_env`` backend), one controller, one reference.

:func:`run_closed_loop` steps the plant at its control period, records one row per step (time,
measured state, applied and requested command, reference, controller internals, the reduced
model's acceleration prediction beside the plant's and their difference, the lumped disturbance),
streams the rows to the sinks (MCAP, Rerun) and returns a :class:`RunResult` with the metrics.

The row at time ``t_k`` holds the observation at ``t_k`` and the command held over
``[t_k, t_k + dt)``; ``t_k`` is the plant's own clock ``env.time``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ftsmc import metrics
from ftsmc.controller import Controller
from ftsmc.models import NominalModel
from ftsmc.references import Reference

__all__ = ["RunResult", "cart_pole_summary", "run_closed_loop", "summarise"]

_ACCELERATION_KEYS = {"theta_dot": "theta_ddot", "x2": "x2_dot"}


@dataclass
class RunResult:
    """Recorded run: ``data[:, fields.index(name)]`` is the column ``name``."""

    fields: tuple[str, ...]
    data: np.ndarray
    summary: dict[str, Any]
    stop_reason: str | None
    events: list[tuple[float, str, str]] = field(default_factory=list)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[:, self.fields.index(name)]

    def __contains__(self, name: str) -> bool:
        return name in self.fields


def run_closed_loop(env, controller: Controller, reference: Reference, *,
                    state_keys: tuple[str, str], duration_s: float,
                    nominal_model: NominalModel | None = None, sinks: Sequence[Any] = (),
                    run_info: Any = None, progress: bool = False,
                    summary_extras: Callable[[RunResult, Any], dict] | None = None) -> RunResult:
    """Run ``controller`` on ``env`` for ``duration_s`` [s] (or until the plant stops).

    Parameters
    ----------
    env : a ``dm_env.Environment`` of :mod:`envs` (``control_timestep()``, ``time``,
        ``diagnostics()``, ``stop_reason``).
    controller : any :class:`~ftsmc.controller.Controller`.
    reference : gives ``(x1d, x2d, x2d')`` at each step.
    state_keys : the observation names of ``(x1, x2)``, e.g. ``("theta", "theta_dot")``.
    duration_s : run length [s].
    nominal_model : the model whose ``f + b u`` is logged beside the plant's acceleration
        (default: the controller's model).
    sinks : objects with ``start(fields, run_info)``, ``log_row(row)``, ``log_event(t, kind,
        detail)`` and ``finish(metrics)`` (see :mod:`ftsmc.io`).
    progress : show a progress bar (it appears only if the run lasts more than a second).
    summary_extras : ``f(result, env) -> dict`` merged into the summary (backend specifics).
    """
    dt = env.control_timestep()
    n_steps = int(round(duration_s / dt))
    obs_names = tuple(env.observation_spec())
    k1, k2 = state_keys
    for key in state_keys:
        if key not in obs_names:
            raise ValueError(f"state key {key!r} is not an observation; valid: {obs_names}")
    command = "force_n" if "theta" in obs_names else "u"
    cart_state = getattr(controller, "uses_cart_state", False)
    accel_key = _ACCELERATION_KEYS.get(k2)
    model = nominal_model if nominal_model is not None else getattr(controller, "model", None)
    prefix = "theta_ddot" if accel_key == "theta_ddot" else "x2_dot"
    accel_fields = (f"{prefix}_model", f"{prefix}_engine", "lumped_disturbance") \
        if model is not None and accel_key is not None else ()
    fields = ("t", *obs_names, command, "u_raw", "ref", "ref_dot", "ref_ddot",
              *controller.internal_fields, *accel_fields)
    for sink in sinks:
        sink.start(fields, run_info)

    rows: list[tuple] = []
    append = rows.append
    events: list[tuple[float, str, str]] = []
    bar = _progress_bar(n_steps, progress)
    wall0 = time.perf_counter()
    controller.reset()
    ts = env.reset()
    # After reset: it zeroes the guard's counters. Counters are checked every 10 ms.
    watcher = _EventWatcher(env, fields, every=max(1, int(round(0.01 / dt))))
    stop_reason = None
    try:
        for k in range(n_steps):
            # The plant's clock: k * dt in simulation, the device's tick on hardware (where a
            # missed cycle advances it by more than one period).
            t = env.time
            obs = ts.observation
            x1 = float(obs[k1])
            x2 = float(obs[k2])
            r, r_dot, r_ddot = reference.sample(t)
            if cart_state:
                u = controller.compute_cart_pole(t, x1, x2, float(obs["x"]), float(obs["x_dot"]),
                                                 r, r_dot, r_ddot)
            else:
                u = controller.compute(t, x1, x2, r, r_dot, r_ddot)
            ts = env.step(u)
            diag = env.diagnostics()
            applied = diag.get(command, u)
            row = (t, *[float(obs[n]) for n in obs_names], applied, u, r, r_dot, r_ddot,
                   *controller.internals())
            if accel_fields:
                f, b = model.f_b(x1, x2, t)
                predicted = f + b * applied
                engine = diag.get(accel_key, math.nan)
                row = (*row, predicted, engine, engine - predicted)
            append(row)
            for sink in sinks:
                sink.log_row(row)
            if watcher.active:
                for event in watcher.check(t, row):
                    events.append(event)
                    for sink in sinks:
                        sink.log_event(*event)
            if bar is not None and k % 500 == 499:
                bar.update(500)
            if ts.last():
                stop_reason = env.stop_reason
                break
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall0
    data = np.array(rows, dtype=float).reshape(len(rows), len(fields))
    result = RunResult(fields, data, {}, stop_reason, events)
    result.summary = summarise(result, command, wall, n_steps)
    guard = getattr(env, "guard", None)
    if guard is not None:
        result.summary["guard"] = dict(guard.counters)
    if "theta" in obs_names:
        result.summary.update(cart_pole_summary(result, env))
    run_statistics = getattr(env, "run_statistics", None)
    if run_statistics is not None:  # real-time backends: jitter, late cycles, link quality
        result.summary.update(run_statistics())
    if summary_extras is not None:
        result.summary.update(summary_extras(result, env))
    if stop_reason and stop_reason != "duration reached":
        for sink in sinks:
            sink.log_event(float(data[-1, 0]) if len(rows) else 0.0, "stop", stop_reason)
        result.events.append((float(data[-1, 0]) if len(rows) else 0.0, "stop", stop_reason))
    for sink in sinks:
        sink.finish({k: v for k, v in result.summary.items() if isinstance(v, (int, float))})
    return result


def summarise(result: RunResult, command: str, wall_s: float, n_steps: int) -> dict[str, Any]:
    t = result["t"]
    x1 = result.data[:, 1]
    # Errors against the scenario's reference (a supervisor may track a shifted one inside);
    # the pole angle is compared on the circle.
    e1 = x1 - result["ref"]
    if result.fields[1] == "theta":
        e1 = np.mod(e1 + np.pi, 2 * np.pi) - np.pi
    e2 = result.data[:, 2] - result["ref_dot"]
    summary: dict[str, Any] = {}
    s = result["s"] if "s" in result else e2
    # Off the surface (e.g. while swinging up, s is nan): count as far from it.
    s = np.where(np.isnan(s), 1e9, s)
    u = result[command]
    # A diverging run is scored up to its last finite sample (the record keeps everything).
    finite = np.isfinite(t) & np.isfinite(e1) & np.isfinite(e2) & np.isfinite(u) & np.isfinite(s)
    n_ok = int(np.argmin(finite)) if not finite.all() else len(t)
    if n_ok >= 2:
        # The command is held over each period, so the zero-order-hold ISV is exact.
        summary.update(metrics.summarize(t[:n_ok], e1[:n_ok], e2[:n_ok], u[:n_ok], s[:n_ok],
                                         isv_method="zoh"))
        if "s" not in result:
            # Controllers without a sliding variable (LQR, PD) have no reaching time.
            summary["reaching_time"] = math.nan
    summary["finite_samples"] = n_ok
    summary.update({
        "steps": int(len(t)),
        "steps_requested": int(n_steps),
        "duration_s": float(t[-1] - t[0] + (t[1] - t[0])) if len(t) >= 2 else 0.0,
        "wall_s": wall_s,
        "stop_reason": result.stop_reason,
    })
    if "lumped_disturbance" in result:
        d = result["lumped_disturbance"]
        summary["lumped_disturbance_max_abs"] = float(np.max(np.abs(d))) if len(d) else 0.0
        summary["lumped_disturbance_rms"] = float(np.sqrt(np.mean(d**2))) if len(d) else 0.0
    return summary


class _EventWatcher:
    """Turns the safety guard's counters and the supervisor's mode into events.

    A counter that keeps rising (a saturated command clamped at every step) gives one event when
    it starts and one when it stops, not one per step; mode switches give one each. Counters are
    looked at every ``every`` steps (10 ms at 1 kHz), which keeps the watcher off the hot path's
    budget; mode switches are seen at the step they happen.
    """

    def __init__(self, env, fields: tuple[str, ...], every: int = 10):
        self.every = every
        self._tick = 0
        from ftsmc.swingup import MODES

        self.guard = getattr(env, "guard", None)
        counters = getattr(self.guard, "counters", None)
        self.last = dict(counters) if counters is not None else {}
        self.rising: dict[str, bool] = dict.fromkeys(self.last, False)
        self.mode_index = fields.index("mode") if "mode" in fields else None
        self.mode = None
        self.mode_names = MODES
        self.active = counters is not None or self.mode_index is not None

    def check(self, t: float, row: tuple) -> list[tuple[float, str, str]]:
        out = []
        self._tick += 1
        counters = None
        if self._tick >= self.every:
            self._tick = 0
            counters = getattr(self.guard, "counters", None)  # a reset() replaces the dict
        if counters is not None and (counters != self.last or any(self.rising.values())):
            for name, value in counters.items():
                rose = value != self.last.get(name, 0)
                if rose and not self.rising[name]:
                    out.append((t, "safety", f"{name} began (count {value})"))
                elif not rose and self.rising[name]:
                    out.append((t, "safety", f"{name} ended (count {value})"))
                self.rising[name] = rose
            self.last = dict(counters)
        if self.mode_index is not None:
            mode = row[self.mode_index]
            if mode != self.mode:
                if self.mode is not None:
                    out.append((t, "mode", f"{self.mode_names.get(int(self.mode), self.mode)} -> "
                                           f"{self.mode_names.get(int(mode), mode)}"))
                self.mode = mode
        return out


#: |theta| [rad] that counts as upright for the swing-up time.
UPRIGHT_RAD = 0.05


def cart_pole_summary(result: RunResult, env) -> dict[str, Any]:
    """Cart-pendulum extras: swing-up time, cart excursion, rail margin, supervisor switches.

    ``swingup_time_s`` is the first instant after which ``|theta| < UPRIGHT_RAD`` (wrapped)
    holds until the end of the run (``inf`` if it never settles there); ``rail_margin_m`` is the
    soft rail limit minus the largest ``|x|`` (``inf`` on an unlimited rail).
    """
    t = result["t"]
    if len(t) == 0:
        return {}
    theta = np.mod(result["theta"] + np.pi, 2 * np.pi) - np.pi
    outside = np.nonzero(np.abs(theta) >= UPRIGHT_RAD)[0]
    if len(outside) == 0:
        swingup = float(t[0])
    elif outside[-1] == len(t) - 1:
        swingup = math.inf
    else:
        swingup = float(t[outside[-1] + 1])
    max_x = float(np.max(np.abs(result["x"])))
    guard = getattr(env, "guard", None)
    soft = getattr(guard, "soft_rail_limit_m", math.inf)
    out = {"swingup_time_s": swingup, "upright_held_s": float(t[-1] - swingup)
           if math.isfinite(swingup) else 0.0, "max_abs_x_m": max_x,
           "rail_margin_m": soft - max_x}
    if "mode" in result:
        mode = result["mode"]
        caught = np.nonzero(mode == 1.0)[0]
        out["first_catch_time_s"] = float(t[caught[0]]) if len(caught) else math.inf
        out["mode_switches"] = int(np.count_nonzero(np.diff(mode) != 0))
    return out


def _progress_bar(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    # delay=1: the bar appears only for runs that take more than a second.
    return tqdm(total=total, unit="step", delay=1.0, mininterval=0.25, leave=False)
