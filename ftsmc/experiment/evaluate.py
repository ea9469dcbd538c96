"""``ftsmc evaluate CONTROLLER... --out DIR``: a score card for any controller, in the spirit of
the dfki double_pendulum leaderboards (docs/evaluate.md).

Every controller, the built-ins it is ranked against and a user class (``file.py:Class``) alike,
runs the same task (the ``swingup`` scenario unless told otherwise) through the sweep machinery:

* a nominal run: swing-up time, IAE e1, ISV, max |u| and the actuator's work ``int |u x'| dt``;
* one-factor robustness curves: one plant option at a time over levels of rising severity, with
  the first level where the success rate falls below 90 %;
* the Monte Carlo box of ``examples/sweeps/robustness.toml`` (all factors at once), the success
  rate with its 95 % Wilson interval.

The card (:mod:`ftsmc.reports.scorecard`) is ``scorecard.json``, ``scorecard.md`` and
``scorecard.html`` (the curves as plots); every sentence on it is generated from these runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ftsmc.experiment import scenarios
from ftsmc.experiment.runner import run_closed_loop
from ftsmc.experiment.sweep import load_spec, run_sweep, toml_value
from ftsmc.experiment.user_law import load_controller_class
from ftsmc.user_controller import is_user_law
from ftsmc.validation import choice

__all__ = ["BUILTINS", "FACTORS", "MC_BOX", "QUICK_BUILTINS", "SUCCESS", "Factor",
           "controller_overrides", "evaluate_controllers", "labelled_controllers"]

#: The built-ins a card ranks against: label -> scenario overrides. The FTSMC laws and the
#: LQR run inside the swing-up supervisor; SMC, NTSM and PD have no supervisor form, so they
#: run as they are (a law that cannot swing up scores what it scores).
BUILTINS: dict[str, dict[str, Any]] = {
    "remark3": {"controller.law": "supervisor", "controller.inner": "remark3"},
    "thm4": {"controller.law": "supervisor", "controller.inner": "thm4"},
    "lqr": {"controller.law": "supervisor", "controller.inner": "lqr"},
    "smc": {"controller.law": "smc"},
    "ntsm": {"controller.law": "ntsm"},
    # PD has no default gains: the LQR's at its default weights (q = (100, 1), r = 0.01) on
    # the rig's nominal model, rounded (k1 = 111.36 N/rad, k2 = 13.27 N s/rad).
    "pd": {"controller.law": "pd", "controller.kp": 111.4, "controller.kd": 13.3},
}
QUICK_BUILTINS = ("remark3", "lqr")

#: What counts as success (the robustness box's: up before 10 s, held, rail kept).
SUCCESS = ("swingup_time_s < 10.0", "stop_reason == 'duration reached'", "rail_margin_m > 0.0")
DURATION_S = 15.0


@dataclass(frozen=True)
class Factor:
    """One robustness factor: a plant option and its levels, mildest first."""

    name: str
    key: str
    unit: str
    levels: tuple[float, ...]
    quick_levels: tuple[float, ...]


FACTORS: tuple[Factor, ...] = (
    Factor("model error (pole length scale)", "plant_options.pole_length_scale", "",
           (1.0, 1.15, 1.3, 1.5, 1.75, 2.0), (1.0, 1.5, 2.0)),
    Factor("sensor noise (theta std)", "plant_options.theta_noise_std_rad", "rad",
           (0.0, 0.002, 0.005, 0.01, 0.02, 0.05), (0.0, 0.01, 0.05)),
    Factor("measurement delay", "plant_options.measurement_delay_steps", "steps of 1 ms",
           (0, 5, 10, 20, 40, 80), (0, 20, 80)),
    Factor("Coulomb friction (cart)", "plant_options.cart_friction_n", "N",
           (0.0, 1.0, 2.0, 4.0, 8.0), (0.0, 2.0, 8.0)),
    # The swing-up pumps its energy over more swings under a lower limit: at 4 N every
    # controller still swings up (the guard and u_limit both clamp at the level, max |u| is
    # the level), so the levels go on down to 1 N, where none does.
    Factor("force limit", "plant_options.force_limit_n", "N",
           (20.0, 12.0, 8.0, 4.0, 2.0, 1.0), (20.0, 4.0, 2.0)),
    Factor("actuator lag (time constant)", "plant_options.actuator_time_constant_s", "s",
           (0.0, 0.005, 0.01, 0.02, 0.05, 0.1), (0.0, 0.02, 0.1)),
    Factor("encoder resolution (pole)", "plant_options.pole_counts_per_rev", "counts/rev",
           (2**24, 4096, 1024, 512, 256, 128), (2**24, 1024, 128)),
    Factor("disturbance (cart force)", "plant_options.disturbance_cart_force_n", "N",
           (0.0, 0.5, 1.0, 2.0, 4.0, 8.0), (0.0, 2.0, 8.0)),
)

#: The Monte Carlo box: examples/sweeps/robustness.toml's parameters.
MC_BOX: dict[str, Any] = {
    "plant_options.cart_mass_scale": {"uniform": [0.8, 1.2]},
    "plant_options.pole_mass_scale": {"uniform": [0.8, 1.2]},
    "plant_options.pole_length_scale": {"uniform": [0.9, 1.1]},
    "plant_options.cart_friction_n": {"uniform": [0.0, 1.5]},
    "plant_options.damping_scale": {"loguniform": [0.5, 5.0]},
    "plant_options.force_limit_n": {"uniform": [16.0, 24.0]},
    "plant_options.theta_noise_std_rad": {"uniform": [0.0, 0.002]},
    "plant_options.x_noise_std_m": {"uniform": [0.0, 0.001]},
    "plant_options.measurement_delay_steps": {"integers": [0, 10]},
    "plant_options.theta0": {"uniform": [2.7916, 3.4916]},
    "plant_options.disturbance": {"family": ["none", "square", "triangle", "noise", "step",
                                             "impulse"], "amplitude": {"uniform": [0.0, 1.0]}},
}


def controller_overrides(name: str) -> tuple[str, dict[str, str]]:
    """``(label, scenario overrides)`` of a built-in name or a user class."""
    if is_user_law(name):  # loaded here, so a bad class is refused before any run
        return load_controller_class(name).__name__, {"controller.law": name}
    choice("controller", name, BUILTINS)
    return name, dict(BUILTINS[name])


def labelled_controllers(names: list[str], baselines: tuple[str, ...]
                         ) -> dict[str, dict[str, str]]:
    """``label -> scenario overrides`` of ``names`` then ``baselines`` (each controller once;
    a second class of the same name gets its place as a suffix)."""
    controllers: dict[str, dict[str, str]] = {}
    for name in [*names, *baselines]:
        label, overrides = controller_overrides(name)
        if overrides not in controllers.values():
            controllers[label if label not in controllers else f"{label}-{len(controllers)}"] = \
                overrides
    return controllers


def card_scenario(scenario: str, out: Path) -> str:
    """``out/scenario.toml``: ``scenario`` with its controller table cut to its law. Every
    controller of the card names its own law (and the supervisor's ``inner``); a scenario's
    supervisor options would otherwise reach SMC, NTSM and PD, which take none of them."""
    config = scenarios.load_scenario(scenario)
    config["controller"] = {"law": config.get("controller", {}).get("law", "remark3")}
    path = out / "scenario.toml"
    path.write_text("".join(f"{k} = {toml_value(v)}\n" for k, v in config.items()
                            if v is not None))
    return str(path)


def evaluate_controllers(names: list[str], out: str | Path, *, quick: bool = False,
                         scenario: str = "swingup", executor: str = "process",
                         workers: int | None = None, seed: int = 0,
                         baselines: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Score ``names`` (built-ins or user classes) and the built-ins beside them, the sweeps'
    folders under ``out/runs``; return the card (:mod:`ftsmc.reports.scorecard` writes it).
    ``baselines``: the built-ins beside them (default: all, or Remark 3 and LQR when
    ``quick``)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if baselines is None:
        baselines = QUICK_BUILTINS if quick else tuple(BUILTINS)
    controllers = labelled_controllers(names, baselines)
    scenario_file = card_scenario(scenario, out)
    settings = {"scenario": scenario, "scenario_file": scenario_file, "seed": seed,
                "duration_s": DURATION_S,
                "repeats": 1 if quick else 4, "mc_samples": 8 if quick else 100,
                "success": list(SUCCESS), "quick": quick}
    sweep = {"executor": executor, "workers": workers}
    card = {"settings": settings, "controllers": {label: {"overrides": o, "user": any(
        is_user_law(v) for v in o.values())} for label, o in controllers.items()}}
    for label, overrides in controllers.items():
        card["controllers"][label]["nominal"] = _nominal(scenario_file, overrides, settings)
    curves = {}
    for i, factor in enumerate(FACTORS):
        curves[factor.name] = _factor_curve(factor, controllers, settings, sweep,
                                            out / "runs" / f"factor{i}")
    card["factors"] = [{"name": f.name, "key": f.key, "unit": f.unit,
                        "levels": list(f.quick_levels if quick else f.levels)} for f in FACTORS]
    for label in controllers:
        block = card["controllers"][label]
        block["curves"] = {f: curves[f][label] for f in curves}
        block["first_level_below_90"] = {f: _first_below(curves[f][label]) for f in curves}
    mc = _monte_carlo(controllers, settings, sweep, out / "runs" / "box")
    for label in controllers:
        card["controllers"][label]["box"] = mc[label]
    card["ranking"] = sorted(controllers, key=lambda c: _rank_key(card["controllers"][c]))
    return card


def _nominal(scenario: str, overrides: dict[str, str], settings: dict) -> dict[str, Any]:
    """The nominal run: the runner's summary metrics and the actuator's work [J]."""
    config = scenarios.apply_overrides(scenarios.load_scenario(scenario),
                                       [f"{k}={_toml(v)}" for k, v in overrides.items()])
    built = scenarios.build(config, duration_s=settings["duration_s"], seed=settings["seed"])
    try:
        result = run_closed_loop(built.env, built.controller, built.reference,
                                 state_keys=built.state_keys, duration_s=built.duration_s,
                                 nominal_model=built.nominal_model)
    except RuntimeError as exc:  # a stopped run (a user class that breaks the contract)
        return {"error": str(exc)}
    s = result.summary
    fields = result.fields
    data = result.data
    # The applied command is the column before the controller's own (``u_raw``): ``force_n``
    # on the cart-pole.
    u = data[:, fields.index("u_raw") - 1]
    x_dot, t = data[:, fields.index("x_dot")], data[:, 0]
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    spec = load_spec({"scenario": scenario, "success": {"all": list(SUCCESS)}})
    from ftsmc.experiment.sweep import evaluate_success

    return {"success": bool(evaluate_success(spec, s)), "swingup_time_s": s.get("swingup_time_s"),
            "iae_e1": s.get("iae_e1"), "isv": s.get("isv"), "max_abs_u": s.get("max_abs_u"),
            "work_j": float(np.sum(np.abs(u * x_dot)) * dt), "stop_reason": s.get("stop_reason")}


def _toml(value: Any) -> str:
    return toml_value(value)


def _sweep_rows(spec_data: dict, sweep: dict, folder: Path):
    spec = load_spec(spec_data)
    result = run_sweep(spec, folder, executor=sweep["executor"], workers=sweep["workers"],
                       progress=False, fresh=True, plots=False)
    from ftsmc.experiment.sweep import evaluate_success, read_log

    rows = read_log(folder / "results.jsonl")
    for row in rows:
        row["success"] = evaluate_success(spec, row)
    return result, rows


def _factor_curve(factor: Factor, controllers: dict, settings: dict, sweep: dict,
                  folder: Path) -> dict[str, list[dict[str, float]]]:
    """Per controller: ``[{level, success_rate, runs}]`` over the factor's levels."""
    levels = list(factor.quick_levels if settings["quick"] else factor.levels)
    _, rows = _sweep_rows({
        "scenario": settings["scenario_file"], "name": "factor", "seed": settings["seed"],
        "mode": "grid", "repeats": settings["repeats"], "duration_s": settings["duration_s"],
        "controllers": controllers, "parameters": {factor.key: {"values": levels}},
        "success": {"all": list(SUCCESS)}, "engine": "auto"}, sweep, folder)
    out: dict[str, list[dict[str, float]]] = {}
    for label in controllers:
        curve = []
        for level in levels:
            mine = [r for r in rows if r["controller"] == label and r[factor.key] == level]
            ok = sum(bool(r["success"]) for r in mine)
            curve.append({"level": level, "success_rate": ok / len(mine), "runs": len(mine)})
        out[label] = curve
    return out


def _first_below(curve: list[dict[str, float]], rate: float = 0.9) -> float | None:
    """The mildest level whose success rate is below ``rate`` (None: none is)."""
    return next((p["level"] for p in curve if p["success_rate"] < rate), None)


def _monte_carlo(controllers: dict, settings: dict, sweep: dict, folder: Path) -> dict:
    result, _ = _sweep_rows({
        "scenario": settings["scenario_file"], "name": "box", "seed": settings["seed"] + 12,
        "mode": "monte-carlo", "samples": settings["mc_samples"],
        "duration_s": settings["duration_s"], "controllers": controllers,
        "parameters": MC_BOX, "success": {"all": list(SUCCESS)}}, sweep, folder)
    blocks = result.summary["controllers"]
    return {label: {k: blocks[label][k] for k in ("runs", "successes", "success_rate",
                                                  "success_ci95")} for label in controllers}


def _rank_key(block: dict) -> tuple[float, float]:
    """Higher box success first, then lower nominal IAE e1 (a missing one last)."""
    iae = block["nominal"].get("iae_e1")
    finite = isinstance(iae, (int, float)) and math.isfinite(iae)
    return (-block["box"]["success_rate"], iae if finite else math.inf)
