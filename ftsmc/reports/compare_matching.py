"""The matched settings of ``ftsmc compare``: every law brought to the proposed law's level by
one named gain, three ways.

* **equal K**: the switching gain of SMC, NTSM and NTSM-sat equals the printed kappa (the
  FTSMC laws keep the printed gains; the LQR has no switching gain and keeps its weights).
* **equal peak force**: from the equal-K setting, one gain per law (:data:`PEAK_KNOB`: the
  switching gain, the LQR's input weight) is set so that the run's ``max |u|`` equals Remark 3's
  at the printed gains on the same case.
* **equal bandwidth**: from the equal-K setting, the surface gain (:data:`BANDWIDTH_KNOB`:
  ``c1``, ``lam``, ``beta``, the LQR's angle weight) is set so that the measured closed-loop
  rate ``1 / t63`` (the time the angle error takes to first fall to 1/e of its initial value)
  equals Remark 3's. A rate is measured, not derived: NTSM's surface has no linear bandwidth.

The gain is found on a log grid of :data:`GRID` multipliers around its equal-K value, then by
bisection in log between the first pair that brackets the target; a target no multiplier
reaches is reported as not matched, with the closest value found.
"""

from __future__ import annotations

import math

import numpy as np

from ftsmc.gains import paper_gains
from ftsmc.reports.cases import Case, run_case, scores

__all__ = ["BANDWIDTH_KNOB", "PEAK_KNOB", "GRID", "closed_loop_rate", "equal_k_overrides",
           "match"]

PEAK_KNOB = {"thm4": "kappa", "thm3": "kappa", "thm2": "kappa", "smc": "K", "ntsm": "K",
             "ntsm-sat": "K", "lqr": "r_weight"}
BANDWIDTH_KNOB = {"thm4": "c1", "thm3": "c1", "thm2": "c1", "smc": "lam", "ntsm": "beta",
                  "ntsm-sat": "beta", "lqr": "q1"}
#: Multipliers of the knob's equal-K value tried before the bisection.
GRID = tuple(float(v) for v in 10.0 ** np.linspace(-3.0, 3.0, 25))
BISECTIONS = 8
TOLERANCE = 0.02
#: Baseline options that differ from their defaults on the Van der Pol (as the reproduction).
BASE_OPTIONS = {"vdp": {"ntsm": {"beta": 10.0}, "ntsm-sat": {"beta": 10.0}}}
#: The LQR's and the baselines' defaults the knobs start from.
_LQR_Q = (100.0, 1.0)
_DEFAULTS = {"lam": 2.0, "beta": 1.0, "r_weight": 0.01}


def example_of(case: Case) -> str:
    return "vdp" if case.scenario.startswith("vdp") else "pendulum"


def _equal_k_values(law: str, case: Case) -> dict[str, float]:
    ex = example_of(case)
    opts = dict(BASE_OPTIONS.get(ex, {}).get(law, {}))
    if law in ("smc", "ntsm", "ntsm-sat"):
        opts["K"] = paper_gains(ex).kappa
    return opts


def equal_k_overrides(law: str, case: Case) -> tuple[str, ...]:
    """``K = kappa`` of the case's example for the switching baselines."""
    return tuple(f"controller.{k}={v!r}" for k, v in _equal_k_values(law, case).items())


def _knob_overrides(law: str, case: Case, knob: str, value: float) -> tuple[str, ...]:
    if law in ("remark3", "thm4", "thm3", "thm2"):
        return (f"gains.{knob}={value!r}",)
    opts = _equal_k_values(law, case)
    if law == "lqr" and knob == "q1":
        return (f"controller.q=[{value!r}, {_LQR_Q[1]!r}]",)
    opts[knob] = value
    return tuple(f"controller.{k}={v!r}" for k, v in opts.items())


def _start(law: str, case: Case, knob: str) -> float:
    if law in ("remark3", "thm4", "thm3", "thm2"):
        return float(getattr(paper_gains(example_of(case)), knob))
    if knob == "q1":
        return _LQR_Q[0]
    return float(_equal_k_values(law, case).get(knob, _DEFAULTS.get(knob, 1.0)))


def closed_loop_rate(t, e1) -> float | None:
    """``1 / t63`` [1/s]: the inverse of the first time ``|e1|`` falls to ``|e1(0)| / e``
    (``None`` if it never does or starts at 0)."""
    e = np.abs(np.asarray(e1, dtype=float))
    t = np.asarray(t, dtype=float)
    if not (e.size and e[0] > 0):
        return None
    below = np.nonzero(e <= e[0] / math.e)[0]
    if not below.size or t[below[0]] <= t[0]:
        return None
    return float(1.0 / (t[below[0]] - t[0]))


def measure(case: Case, law: str, sets: tuple[str, ...], duration_s: float) -> dict:
    """A run's scores plus its peak force and its measured closed-loop rate. A run whose
    state leaves the reals inside the plant's integrator (the analytic plants raise
    ``ValueError`` on ``sin(inf)``) is scored as diverged, with the error kept."""
    try:
        run = run_case(case, law, sets, duration_s)
    except (ValueError, OverflowError, FloatingPointError) as exc:
        return {**dict.fromkeys(("iae_e1", "iae_e2", "itae_e1", "isv", "tv_per_s",
                                 "settling_time", "max_abs_u", "ss_error", "reaching_band",
                                 "reaching_time", "rate_per_s")),
                "diverged": True, "error": f"{type(exc).__name__}: {exc}", "run": None,
                "command": case.command(tuple(sets), duration_s)}
    out = scores(run)
    res = run.result
    n = int(res.summary.get("finite_samples", len(res["t"])))
    out["rate_per_s"] = closed_loop_rate(res["t"][:n], res.data[:n, 1] - res["ref"][:n])
    out["run"] = run
    out["error"] = None
    out["command"] = run.command
    return out


def _metric(m: dict, what: str) -> float:
    v = m["max_abs_u"] if what == "peak" else m["rate_per_s"]
    if m["diverged"] or v is None or not math.isfinite(v):
        return math.nan
    return float(v)


def match(case: Case, law: str, what: str, target: float, duration_s: float) -> dict:
    """Set ``law``'s knob so its ``what`` (``"peak"`` [N] or ``"rate"`` [1/s]) equals
    ``target``; returns the knob, its value, the measured value and whether it matched."""
    knob = (PEAK_KNOB if what == "peak" else BANDWIDTH_KNOB)[law]
    start = _start(law, case, knob)

    def at(mult: float) -> float:
        m = measure(case, law, _knob_overrides(law, case, knob, start * mult), duration_s)
        return _metric(m, what)

    tried = [(mult, at(mult)) for mult in GRID]
    ok = [(a, v) for a, v in tried if math.isfinite(v)]
    best = min(ok, key=lambda p: abs(p[1] - target)) if ok else (1.0, math.nan)
    for (a0, v0), (a1, v1) in zip(ok, ok[1:], strict=False):
        if (v0 - target) * (v1 - target) <= 0:
            lo, hi, vlo = math.log(a0), math.log(a1), v0
            for _ in range(BISECTIONS):
                mid = 0.5 * (lo + hi)
                vm = at(math.exp(mid))
                if math.isfinite(vm) and abs(vm - target) < abs(best[1] - target):
                    best = (math.exp(mid), vm)
                if not math.isfinite(vm) or (vm - target) * (vlo - target) > 0:
                    lo, vlo = mid, vm if math.isfinite(vm) else vlo
                else:
                    hi = mid
            break
    mult, value = best
    matched = math.isfinite(value) and abs(value - target) <= TOLERANCE * abs(target)
    return {"knob": knob, "value": start * mult, "start": start, "measured": value,
            "target": target, "matched": bool(matched),
            "overrides": list(_knob_overrides(law, case, knob, start * mult))}
