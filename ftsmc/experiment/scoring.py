"""A run's summary, computed as its rows go by: named columns in, the summary dict out.

:class:`RunScorer` takes the rows of :func:`ftsmc.experiment.runner.run_closed_loop` in chunks
(2-D arrays whose columns are named by ``fields``) and keeps only running sums and a few
instants, so the runner never holds a whole run in memory (full-rate rows live in the log).
Scoring a recorded run is the same code fed one chunk: :func:`ftsmc.experiment.runner.summarise`.

Every column is found by name: the tracked state is ``state_keys``, not "the first
observation".
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ftsmc.running_metrics import RunningSummary

__all__ = ["UPRIGHT_RAD", "RunScorer"]

#: |theta| [rad] that counts as upright for the swing-up time.
UPRIGHT_RAD = 0.05
#: Reaching band of the sliding variable [unit of s] (ftsmc.metrics.summarize's default).
REACHING_BAND = 1e-2


def _wrap(angle: np.ndarray) -> np.ndarray:
    return np.mod(angle + np.pi, 2 * np.pi) - np.pi


class RunScorer:
    """Summary of one run from chunks of rows.

    Parameters
    ----------
    fields : column names of every row (``"t"`` first).
    state_keys : names of the tracked ``(x1, x2)`` columns; an angle ``theta`` is compared with
        its reference on the circle.
    command : name of the applied-command column (``force_n`` or ``u``).
    soft_rail_limit_m : the guard's soft rail limit [m] (``inf`` = none), for ``rail_margin_m``.
    has_cart : whether the plant has a cart whose excursion means something (the plant's
        ``has_cart``, True unless it says otherwise: the analytic Eq. (42) pendulum's cart is
        only bookkeeping). The cart metrics appear only where they apply: ``max_abs_x_m``
        with a cart or a finite rail limit, ``rail_margin_m`` with a finite rail limit.
    reaching_band : band of the reaching time of ``s``.
    segment_samples : ``None`` (the exact whole-record chattering share) or the segment length
        that bounds the scorer's memory (:class:`ftsmc.running_metrics.RunningSummary`).
    """

    def __init__(self, fields: tuple[str, ...], state_keys: tuple[str, str], command: str, *,
                 soft_rail_limit_m: float = math.inf, reaching_band: float = REACHING_BAND,
                 segment_samples: int | None = None, has_cart: bool = True):
        index = {name: i for i, name in enumerate(fields)}
        self._x1, self._x2 = index[state_keys[0]], index[state_keys[1]]
        self._angle = state_keys[0] == "theta"
        self._t, self._u = index["t"], index[command]
        self._ref, self._ref_dot = index["ref"], index["ref_dot"]
        self._s = index.get("s")
        self._d = index.get("lumped_disturbance")
        self._theta, self._x = index.get("theta"), index.get("x")
        self._mode = index.get("mode")
        self.soft_rail_limit_m = soft_rail_limit_m
        self.has_cart = bool(has_cart)
        self.metrics = RunningSummary(reaching_band=reaching_band, isv_method="zoh",
                                      segment_samples=segment_samples)
        self.rows = 0
        self._times: list[float] = []  # t of the first two rows and of the last
        self._t_last = math.nan
        self._diverged = False
        self._d_max = 0.0
        self._d_sq = 0.0
        self._swingup = math.nan
        self._swing_pending = False
        self._max_abs_x = 0.0
        self._upright_first = math.inf  # first instant with |theta| < UPRIGHT_RAD
        self._upright_lost = math.nan  # last instant it left that band after being in it
        self._upright_now = False
        self._first_catch = math.inf
        self._mode_last: float | None = None
        self._mode_switches = 0

    @property
    def last_t_s(self) -> float:
        """Time [s] of the last row scored (0 before any)."""
        return self._t_last if self.rows else 0.0

    def add(self, chunk: np.ndarray) -> None:
        """Score the rows ``chunk`` (shape ``(m, len(fields))``), in time order."""
        if len(chunk) == 0:
            return
        t = chunk[:, self._t]
        if len(self._times) < 2:
            self._times.extend(t[:2 - len(self._times)].tolist())
        self._t_last = float(t[-1])
        self.rows += len(chunk)
        self._add_metrics(chunk, t)
        if self._d is not None:
            d = chunk[:, self._d]
            self._d_max = float(np.maximum(self._d_max, np.max(np.abs(d))))
            self._d_sq += float(np.sum(d * d))
        if self._theta is not None:
            self._add_cart_pole(chunk, t)

    def _add_metrics(self, chunk: np.ndarray, t: np.ndarray) -> None:
        if self._diverged:
            return
        e1 = chunk[:, self._x1] - chunk[:, self._ref]
        if self._angle:
            e1 = _wrap(e1)
        e2 = chunk[:, self._x2] - chunk[:, self._ref_dot]
        u = chunk[:, self._u]
        # Off the surface (e.g. while swinging up, s is nan): count as far from it.
        s = e2 if self._s is None else np.where(np.isnan(chunk[:, self._s]), 1e9,
                                                chunk[:, self._s])
        # A diverging run is scored up to its last finite sample (the log keeps everything).
        finite = np.isfinite(t) & np.isfinite(e1) & np.isfinite(e2) & np.isfinite(u) & \
            np.isfinite(s)
        m = len(t)
        if not finite.all():
            m = int(np.argmin(finite))
            self._diverged = True
        self.metrics.add(t[:m], e1[:m], e2[:m], u[:m], s[:m])

    def _add_cart_pole(self, chunk: np.ndarray, t: np.ndarray) -> None:
        if math.isnan(self._swingup) or self._swing_pending:
            self._swingup = float(t[0])
            self._swing_pending = False
        abs_theta = np.abs(_wrap(chunk[:, self._theta]))
        outside = np.flatnonzero(abs_theta >= UPRIGHT_RAD)
        if len(outside):
            k = int(outside[-1])
            if k == len(t) - 1:
                self._swingup, self._swing_pending = math.inf, True
            else:
                self._swingup = float(t[k + 1])
        self._track_upright(abs_theta < UPRIGHT_RAD, t)
        self._max_abs_x = float(np.maximum(self._max_abs_x, np.max(np.abs(chunk[:, self._x]))))
        if self._mode is not None:
            mode = chunk[:, self._mode]
            caught = np.flatnonzero(mode == 1.0)
            if len(caught) and self._first_catch == math.inf:
                self._first_catch = float(t[caught[0]])
            joined = mode if self._mode_last is None else np.concatenate(([self._mode_last],
                                                                          mode))
            self._mode_switches += int(np.count_nonzero(np.diff(joined) != 0))
            self._mode_last = float(mode[-1])

    def _track_upright(self, inside: np.ndarray, t: np.ndarray) -> None:
        """When the pole first came upright, and when it last fell out of the band."""
        if not math.isfinite(self._upright_first) and inside.any():
            self._upright_first = float(t[int(np.argmax(inside))])
        joined = np.concatenate(([self._upright_now], inside))
        fell = np.flatnonzero(joined[:-1] & ~joined[1:])
        if len(fell):
            self._upright_lost = float(t[int(fell[-1])])
        self._upright_now = bool(inside[-1])

    def summary(self, *, wall_s: float, steps_requested: int, stop_reason: str | None
                ) -> dict[str, Any]:
        """The run's summary: the indices of :func:`ftsmc.metrics.summarize` (if at least two
        finite samples), counts, and the cart-pendulum extras (see
        :func:`ftsmc.experiment.runner.cart_pole_summary`)."""
        out: dict[str, Any] = {}
        n_ok = self.metrics.n
        if n_ok >= 2:
            out.update(self.metrics.result())
            if self._s is None:
                # Controllers without a sliding variable (LQR, PD) have no reaching time.
                out["reaching_time"] = math.nan
        times = self._times
        out["finite_samples"] = n_ok
        out.update({
            "steps": self.rows,
            "steps_requested": int(steps_requested),
            "duration_s": self._t_last - times[0] + (times[1] - times[0])
            if len(times) >= 2 else 0.0,
            "wall_s": wall_s,
            "stop_reason": stop_reason,
        })
        if self._d is not None:
            out["lumped_disturbance_max_abs"] = self._d_max if self.rows else 0.0
            out["lumped_disturbance_rms"] = math.sqrt(self._d_sq / self.rows) if self.rows \
                else 0.0
        return out

    def cart_pole_summary(self) -> dict[str, Any]:
        """Swing-up time, supervisor switches and, where they apply, cart excursion and rail
        margin (cart-pole runs; see ``has_cart``)."""
        if self._theta is None or self.rows == 0:
            return {}
        swingup = self._swingup
        out = {"swingup_time_s": swingup,
               "upright_held_s": self._t_last - swingup if math.isfinite(swingup) else 0.0,
               "upright_at_end": self._upright_now,
               "upright_first_s": self._upright_first,
               "upright_lost_s": math.nan if self._upright_now else self._upright_lost}
        rail = math.isfinite(self.soft_rail_limit_m)
        if self.has_cart or rail:
            out["max_abs_x_m"] = self._max_abs_x
        if rail:
            out["rail_margin_m"] = self.soft_rail_limit_m - self._max_abs_x
        if self._mode is not None:
            out["first_catch_time_s"] = self._first_catch
            out["mode_switches"] = self._mode_switches
        return out
