"""``ftsmc evaluate CONTROLLER... --backend hardware --port P --arm``: a score card from armed
runs on a rig (or on ``ftsmc rig-emulator``), docs/evaluate.md.

Each controller gets ``runs`` armed runs of the ``swingup`` scenario, one after the other on the
same link, each exactly what ``ftsmc run swingup --backend hardware --arm`` does (the adapter
homes the cart and waits for the pole to hang at rest before every run; every stop zeroes the
force and disarms). A run succeeds on the card's criteria (:data:`ftsmc.experiment.evaluate.
SUCCESS`, the swing-up deadline shortened to ``duration - 2 s`` for runs shorter than 12 s);
a run the rig stopped early (a safety stop, a lost link, a user class that broke the contract)
counts as a failure with its reason, and the card is still written. Per controller: the
success rate with its 95 % Wilson interval and the medians of the swing-up time, IAE e1,
max |u| and the loop's timing (p99 jitter, late cycles) over the runs.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ftsmc.errors import ConfigError, RunStoppedError
from ftsmc.experiment.sweep import evaluate_success, load_spec, toml_value, wilson_interval
from ftsmc.validation import integer

__all__ = ["HARDWARE_METRICS", "hardware_scores", "hardware_success"]

#: Summary metrics whose median over the runs the card shows.
HARDWARE_METRICS = ("swingup_time_s", "iae_e1", "max_abs_u", "rail_margin_m",
                    "hw_jitter_p99_us", "hw_late_cycles")


def hardware_success(duration_s: float) -> list[str]:
    """The card's success conditions for runs of ``duration_s`` [s]."""
    deadline = min(10.0, duration_s - 2.0)
    return [f"swingup_time_s < {deadline!r}", "stop_reason == 'duration reached'",
            "rail_margin_m > 0.0"]


def hardware_scores(controllers: dict[str, dict[str, str]], out: Path, *, port: str,
                    arm: bool, calibration: str | None = None, runs: int = 3,
                    duration_s: float = 15.0, session: dict | None = None) -> dict[str, Any]:
    """Every controller's ``runs`` armed runs under ``out/runs``; the card's data. A shadow
    card (no ``arm``) is refused: it would score runs that drove nothing."""
    if arm is not True:
        raise ConfigError("--arm", "given: a hardware card scores armed runs", arm)
    runs = integer("--runs", runs, low=1, high=1000)
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s)
            and duration_s > 2.0):
        raise ConfigError("--duration", "2 < duration < inf [s] (the swing-up deadline is "
                          "duration - 2 s below 12 s)", duration_s)
    success = hardware_success(float(duration_s))
    spec = load_spec({"scenario": "swingup", "success": {"all": success}})
    card: dict[str, Any] = {"backend": "hardware", "port": port, "calibration": calibration,
                            "runs": runs, "duration_s": float(duration_s), "success": success,
                            "controllers": {}}
    for label, overrides in controllers.items():
        rows = [_one_run(label, overrides, out / "runs" / f"{label}-{i}", port, calibration,
                         float(duration_s), session or {}) for i in range(runs)]
        for row in rows:
            row["success"] = bool(row["stopped"] is None and evaluate_success(spec, row))
        ok = sum(r["success"] for r in rows)
        card["controllers"][label] = {
            "overrides": overrides, "runs": rows, "successes": ok, "success_rate": ok / runs,
            "success_ci95": list(wilson_interval(ok, runs)),
            "median": {m: _median([r.get(m) for r in rows]) for m in HARDWARE_METRICS}}
    card["ranking"] = sorted(card["controllers"], key=lambda c: (
        -card["controllers"][c]["success_rate"],
        _or_inf(card["controllers"][c]["median"]["iae_e1"])))
    return card


def _one_run(label: str, overrides: dict[str, str], out: Path, port: str,
             calibration: str | None, duration_s: float, session: dict) -> dict[str, Any]:
    from ftsmc.experiment.session import RunRequest, run_session

    request = RunRequest(
        scenario="swingup", overrides=tuple(f"{k}={toml_value(v)}" for k, v in overrides.items()),
        duration_s=duration_s, out=str(out), overwrite=True, backend="hardware", port=port,
        arm=True, calibration=calibration, **session)
    try:
        summary, stopped = run_session(request).summary, None
    except RunStoppedError as exc:
        outcome = getattr(exc, "outcome", None)
        summary, stopped = ({} if outcome is None else outcome.summary), str(exc)
    row = {k: v for k, v in summary.items() if isinstance(v, (int, float, str, bool))}
    return {**row, "controller": label, "folder": str(out), "stopped": stopped}


def _median(values: list) -> float | None:
    ok = [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)
          and math.isfinite(v)]
    return float(np.median(ok)) if ok else None


def _or_inf(v: float | None) -> float:
    return math.inf if v is None else v
