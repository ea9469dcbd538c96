"""Closed-loop runs shared by the reproduction report and ``ftsmc compare``.

Every run is a built-in scenario plus ``--set`` overrides (and plant overrides), so each row of a
report names the exact ``ftsmc run`` command that reproduces it. The one addition is
:class:`AngleNoise`, which feeds the controller a noisy angle while the metrics are taken on the
true state (the runner scores the plant's observation, the controller sees the noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ftsmc import metrics
from ftsmc.controller import Controller
from ftsmc.experiment import runner, scenarios

__all__ = ["AngleNoise", "Case", "CaseRun", "reaching_band", "run_case", "scores",
           "steady_state_error"]


class AngleNoise(Controller):
    """``inner`` fed ``x1 + n``, ``n ~ N(0, std_rad^2)`` drawn fresh every period (seeded).

    Models a noisy angle sensor in front of any controller; ``x2`` (the rate) is left exact, so
    the comparison isolates what angle noise does to the command. Every attribute the runner
    reads (``internal_fields``, ``internals``, ``model``) is the inner controller's.
    """

    def __init__(self, inner: Controller, std_rad: float, seed: int = 0):
        super().__init__(inner.dt, inner.u_limit)
        if not (math.isfinite(std_rad) and std_rad >= 0):
            from ftsmc.errors import ConfigError

            raise ConfigError("noise.std_rad", "0 <= std_rad < inf [rad]", std_rad)
        self.inner = inner
        self.std_rad = float(std_rad)
        self.seed = int(seed)
        self.name = f"{inner.name}+noise"
        self.internal_fields = inner.internal_fields
        self.model = getattr(inner, "model", None)
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        self._rng = np.random.default_rng(self.seed)

    def compute(self, t, x1, x2, r, r_dot, r_ddot):
        noisy = x1 + self.std_rad * float(self._rng.standard_normal())
        u = self.inner.compute(t, noisy, x2, r, r_dot, r_ddot)
        self.saturated = self.inner.saturated
        return u

    def internals(self):
        return self.inner.internals()


@dataclass(frozen=True)
class Case:
    """A scenario, its overrides and plant overrides, and an optional angle noise [rad]."""

    name: str
    scenario: str
    overrides: tuple[str, ...] = ()
    plant: dict = field(default_factory=dict)
    angle_noise_rad: float = 0.0
    description: str = ""

    def command(self, law_overrides: tuple[str, ...], duration_s: float) -> str:
        """The ``ftsmc run`` command of this case (the noise wrapper has no CLI form)."""
        sets = list(self.overrides) + [f"plant_options.{k}={_toml(v)}"
                                       for k, v in self.plant.items()] + list(law_overrides)
        cmd = f"ftsmc run {self.scenario} " + " ".join(f"--set '{s}'" for s in sets)
        cmd += f" --duration {duration_s:g}"
        if self.angle_noise_rad:
            cmd += f"  (plus {self.angle_noise_rad:g} rad angle noise: AngleNoise)"
        return cmd


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)


@dataclass
class CaseRun:
    """One run of a case under one controller configuration."""

    case: Case
    law: str
    overrides: tuple[str, ...]
    result: runner.RunResult
    built: scenarios.BuiltScenario

    @property
    def command(self) -> str:
        return self.case.command(self.overrides, self.built.duration_s)


def run_case(case: Case, law: str, overrides: tuple[str, ...] = (),
             duration_s: float | None = None) -> CaseRun:
    """Run ``law`` (a controller name) with ``overrides`` on ``case``."""
    sets = (f'controller.law="{law}"', *overrides)
    config = scenarios.apply_overrides(scenarios.load_scenario(case.scenario),
                                       list(case.overrides) + list(sets))
    built = scenarios.build(config, duration_s=duration_s, plant_overrides=dict(case.plant))
    controller = built.controller
    if case.angle_noise_rad:
        controller = AngleNoise(controller, case.angle_noise_rad, seed=built.seed)
    result = runner.run_closed_loop(built.env, controller, built.reference,
                                    state_keys=built.state_keys, duration_s=built.duration_s,
                                    nominal_model=built.nominal_model)
    return CaseRun(case, law, tuple(sets), result, built)


def steady_state_error(t, e, window_s: float) -> float:
    """``max |e|`` over the last ``window_s`` seconds of the record [unit of e]."""
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    if not (math.isfinite(window_s) and 0 < window_s < t[-1] - t[0]):
        from ftsmc.errors import ConfigError

        raise ConfigError("window_s", f"0 < window_s < {t[-1] - t[0]} [s]", window_s)
    return float(np.max(np.abs(e[t >= t[-1] - window_s])))


#: Reaching bands [unit of s]: a sgn switching law is scored on |s| <= 0.01; a law whose
#: switching is a boundary layer only reaches the band where its switching term leaves the
#: layer, so its band is that width (SMC and NTSM-sat: Phi; Remark 3's tanh(J s): 2/J, where
#: tanh = 0.96). Controllers without a sliding variable have no reaching time.
SGN_BAND = 0.01


def reaching_band(built: scenarios.BuiltScenario) -> float | None:
    """The reaching band of the built controller, or ``None`` where it has no ``s``."""
    ctrl = built.controller
    name = ctrl.name
    if name in ("lqr", "pd", "linear"):
        return None
    if name in ("smc", "ntsm-sat"):
        return float(ctrl.Phi)
    if getattr(ctrl, "power_term", "sgn") == "tanh":
        return max(SGN_BAND, 2.0 / ctrl.gains.tanh_steepness)
    return SGN_BAND


def scores(run: CaseRun, ss_window_s: float = 2.0) -> dict[str, float | None]:
    """IAE, ISV, total variation, settling time, steady-state error, max |u| and the reaching
    time in the law's own band (``None`` where it does not apply or is never reached)."""
    s = run.result.summary
    res = run.result
    n = int(s.get("finite_samples", len(res["t"])))
    diverged = n < len(res["t"]) or res.stop_reason not in (None, "duration reached")
    out: dict[str, float | None] = {
        "iae_e1": s.get("iae_e1"), "iae_e2": s.get("iae_e2"), "itae_e1": s.get("itae_e1"),
        "isv": s.get("isv"), "tv_per_s": s.get("chattering_tv_per_s"),
        "settling_time": _finite(s.get("settling_time")), "max_abs_u": s.get("max_abs_u"),
        "diverged": bool(diverged),
    }
    t = res["t"][:n]
    # The error of the plant's state (the controller's own e1 would carry the sensor noise).
    e1 = res.data[:n, 1] - res["ref"][:n]
    out["ss_error"] = steady_state_error(t, e1, ss_window_s) \
        if n > 2 and t[-1] - t[0] > ss_window_s else None
    band = reaching_band(run.built)
    out["reaching_band"] = band
    if band is None or "s" not in res or n < 2:
        out["reaching_time"] = None
    else:
        out["reaching_time"] = _finite(metrics.reaching_time(t, res["s"][:n], band=band))
    return out


def _finite(v):
    return None if v is None or not math.isfinite(v) else float(v)
