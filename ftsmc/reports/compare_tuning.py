"""The tuning half of ``ftsmc compare``: every law tuned on one cost with one budget over the
same kinds of gains, its search box widened until the optimum is interior.

* **Kinds** (:data:`KINDS`): every law tunes its surface gains, its reaching gains (the linear
  ``k_s`` where the law has one, the switching gain ``kappa`` or ``K``) and a fixed boundary
  layer where it has one (Remark 3's steepness ``J``, SMC's and NTSM-sat's ``Phi``); the LQR
  tunes its state and input weights. Theorem 4's ``phi_hat`` is adapted, not tuned.
* **Budget**: differential evolution in log10 of every gain (the boxes span decades) with the
  same population (:data:`POPULATION` members, a Latin hypercube from the train seed) and the
  same number of generations for every law, ``tol = atol = 0`` so no law stops early: each
  search is exactly ``population x (maxiter + 1)`` evaluations of ``train_samples`` runs.
* **Boxes**: a tuned value within :data:`EDGE` of its box's width (in log10) from an end is on
  that bound; the box is widened 4x on that side (within :data:`HARD_LIMITS`, the gains'
  validated region) and the search runs again with the same budget, up to ``rounds`` times.
  Every round is kept in the report; a value still on a bound after the last is reported so.
* **Cost**: ``ftsmc tune``'s objective (:func:`ftsmc.experiment.tune.evaluate`); a baseline's
  options enter as fixed scenario parameters (:func:`with_options`), so every law is scored by
  the same function on the same draws.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from ftsmc.experiment import tune as tuning

__all__ = ["EDGE", "HARD_LIMITS", "KINDS", "POPULATION", "SEARCH", "FTSMC_LAWS", "on_bounds",
           "search_law", "tune_spec", "tuned_overrides", "widen", "with_options"]

FTSMC_LAWS = ("remark3", "thm4", "thm3", "thm2")
_FTSMC_KINDS = {"surface": ("c1", "c2"), "linear reaching": ("k_s",), "switching": ("kappa",)}
#: law -> kind -> the gains of that kind it tunes.
KINDS: dict[str, dict[str, tuple[str, ...]]] = {
    "remark3": {**_FTSMC_KINDS, "layer": ("tanh_steepness",)},
    "thm4": dict(_FTSMC_KINDS), "thm3": dict(_FTSMC_KINDS), "thm2": dict(_FTSMC_KINDS),
    "smc": {"surface": ("lam",), "linear reaching": ("k_s",), "switching": ("K",),
            "layer": ("Phi",)},
    "ntsm": {"surface": ("beta",), "switching": ("K",)},
    "ntsm-sat": {"surface": ("beta",), "switching": ("K",), "layer": ("Phi",)},
    "lqr": {"state weights": ("q1", "q2"), "input weight": ("r_weight",)},
}
#: The first box of every gain (the previous boxes widened about 4x).
SEARCH: dict[str, tuple[float, float]] = {
    "c1": (0.1, 20.0), "c2": (0.1, 20.0), "k_s": (0.01, 20.0), "kappa": (0.5, 160.0),
    "tanh_steepness": (5.0, 500.0), "lam": (0.2, 40.0), "K": (0.1, 160.0), "Phi": (0.005, 1.0),
    "beta": (0.2, 80.0), "q1": (1.0, 1e4), "q2": (0.01, 100.0), "r_weight": (1e-4, 1.0),
}
#: How far a box may be widened: inside the validated region of every gain.
HARD_LIMITS: dict[str, tuple[float, float]] = {
    "c1": (1e-4, 1e4), "c2": (1e-4, 1e4), "k_s": (1e-4, 1e4), "kappa": (1e-3, 1e4),
    "tanh_steepness": (0.1, 1e4), "lam": (1e-3, 1e4), "K": (1e-3, 1e4), "Phi": (1e-4, 1e3),
    "beta": (1e-3, 1e4), "q1": (1e-3, 1e7), "q2": (1e-4, 1e6), "r_weight": (1e-7, 1e5),
}
POPULATION = 16
EDGE = 0.02
WIDEN = 4.0
TRAIN_SEED, HELD_OUT_SEED = 21, 22
#: The shared cost: ``ftsmc tune``'s objective with these weights.
OBJECTIVE = {"iae_e1": 1.0, "isv": 1e-3, "chattering_tv_per_s": 1e-4, "failure": 100.0}
#: The robustness set of the tuning (and of the held-out set): masses and length drawn.
ROBUSTNESS = {"plant_options.cart_mass_kg": {"uniform": [0.8, 1.2]},
              "plant_options.pole_mass_kg": {"uniform": [0.08, 0.12]},
              "plant_options.pole_length_m": {"uniform": [0.45, 0.55]}}


def gains_of(law: str) -> tuple[str, ...]:
    """The tuned gains of ``law``, kind by kind."""
    return tuple(g for names in KINDS[law].values() for g in names)


def tune_spec(law: str, out: Path, duration_s: float, train: int, held_out: int,
              u_limit: float | None = None) -> tuning.TuneSpec:
    """The shared tuning problem for ``law`` (a scenario file per law under ``out``); with
    ``u_limit`` [unit of u] every run's command is saturated there (``controller.u_limit``)."""
    out.mkdir(parents=True, exist_ok=True)
    scenario = out / f"pendulum-{law}.toml"
    scenario.write_text(f'base = "pendulum"\n\n[controller]\nlaw = "{law}"\n')
    return tuning.load_tune_spec({
        "scenario": str(scenario), "name": f"compare-{law}", "seed": TRAIN_SEED,
        "held_out_seed": HELD_OUT_SEED, "duration_s": duration_s, "train_samples": train,
        "held_out_samples": held_out, "parameters": {
            **ROBUSTNESS, **({} if u_limit is None else {"controller.u_limit": u_limit})},
        "success": {"all": ["stop_reason == 'duration reached'", "iae_e1 < 2.0"]},
        "objective": dict(OBJECTIVE), "search": {"kappa": [1.0, 40.0]},
    })


def option_overrides(law: str, values: dict[str, float]) -> dict[str, object]:
    """Scenario keys of a baseline's options (LQR's weights become ``q = [q1, q2]``)."""
    if law == "lqr":
        return {"controller.q": [values["q1"], values["q2"]],
                "controller.r_weight": values["r_weight"]}
    return {f"controller.{k}": v for k, v in values.items()}


def with_options(spec: tuning.TuneSpec, law: str, values: dict[str, float]) -> tuning.TuneSpec:
    """``spec`` with a baseline's options as fixed parameters (the random draws, which come
    first, are unchanged: fixed parameters draw nothing)."""
    params = dict(spec.parameters)
    params.update(option_overrides(law, values))
    return dataclasses.replace(spec, parameters=params)


def objective(spec: tuning.TuneSpec, law: str, values: dict[str, float], *,
              held_out: bool = False) -> float:
    """``ftsmc tune``'s objective of ``law`` at ``values`` (FTSMC gains or baseline options)."""
    if law in FTSMC_LAWS:
        return tuning.evaluate(spec, values, held_out=held_out)["objective"]
    return tuning.evaluate(with_options(spec, law, values), {}, held_out=held_out)["objective"]


def tuned_overrides(law: str, values: dict[str, float]) -> tuple[str, ...]:
    """``--set`` overrides of tuned values (``gains.*`` or ``controller.*``)."""
    if law in FTSMC_LAWS:
        return tuple(tuning.gain_overrides(values))
    return tuple(f"{k}={v!r}" for k, v in option_overrides(law, values).items())


def on_bounds(values: dict[str, float], box: dict[str, tuple[float, float]]) -> dict[str, str]:
    """``gain -> "low" | "high"`` for every value within :data:`EDGE` of its box's log10
    width from that end."""
    flags = {}
    for name, v in values.items():
        lo, hi = (math.log10(b) for b in box[name])
        x = math.log10(v)
        if x - lo <= EDGE * (hi - lo):
            flags[name] = "low"
        elif hi - x <= EDGE * (hi - lo):
            flags[name] = "high"
    return flags


def widen(box: dict[str, tuple[float, float]], flags: dict[str, str]
          ) -> dict[str, tuple[float, float]]:
    """``box`` widened :data:`WIDEN` x on every flagged side, within :data:`HARD_LIMITS`."""
    out = dict(box)
    for name, side in flags.items():
        lo, hi = box[name]
        floor, ceiling = HARD_LIMITS[name]
        out[name] = (max(floor, lo / WIDEN), hi) if side == "low" else \
            (lo, min(ceiling, hi * WIDEN))
    return out


def _search(spec: tuning.TuneSpec, law: str, box: dict[str, tuple[float, float]],
            maxiter: int, population: int) -> dict:
    """One differential evolution over ``box`` in log10: exactly ``population x (maxiter + 1)``
    evaluations (no early stop)."""
    from scipy.optimize import differential_evolution
    from scipy.stats import qmc

    names = list(box)
    bounds = [(math.log10(box[n][0]), math.log10(box[n][1])) for n in names]
    unit = qmc.LatinHypercube(d=len(names), seed=spec.seed).random(population)
    init = qmc.scale(unit, [b[0] for b in bounds], [b[1] for b in bounds])

    def cost(x):
        return objective(spec, law, {n: float(10.0 ** v) for n, v in zip(names, x,
                                                                          strict=True)})

    res = differential_evolution(cost, bounds, init=init, maxiter=maxiter, tol=0.0, atol=0.0,
                                 seed=spec.seed, polish=False, updating="deferred")
    values = {n: float(10.0 ** v) for n, v in zip(names, res.x, strict=True)}
    return {"box": {n: list(box[n]) for n in names}, "values": values,
            "train": float(res.fun), "evaluations": int(res.nfev),
            "on_bound": on_bounds(values, box)}


def search_law(law: str, spec: tuning.TuneSpec, maxiter: int, rounds: int,
               population: int = POPULATION) -> dict:
    """Tune ``law``, widening its box until the optimum is interior (at most ``rounds``
    searches of the same budget); the last round's values are the tuned ones."""
    t0 = time.perf_counter()
    box = {g: SEARCH[g] for g in gains_of(law)}
    history = []
    for _ in range(rounds):
        result = _search(spec, law, box, maxiter, population)
        history.append(result)
        wider = widen(box, result["on_bound"])
        if not result["on_bound"] or wider == box:
            break
        box = wider
    last = history[-1]
    at_limit = {g: s for g, s in last["on_bound"].items()
                if HARD_LIMITS[g][0 if s == "low" else 1] == box[g][0 if s == "low" else 1]}
    return {"values": last["values"], "kinds": {k: list(v) for k, v in KINDS[law].items()},
            "train": last["train"], "held_out": objective(spec, law, last["values"],
                                                          held_out=True),
            "held_out_preset": tuning.evaluate(spec, {}, held_out=True)["objective"],
            "evaluations": last["evaluations"], "rounds": history,
            "on_bound": last["on_bound"], "at_hard_limit": at_limit,
            "wall_s": time.perf_counter() - t0}


def held_out_draws(spec: tuning.TuneSpec) -> list[dict[str, float]]:
    """The plant options of the held-out set's draws (the ones ``ftsmc tune`` scores)."""
    from ftsmc.experiment.sweep import load_spec, plan_runs

    sweep = load_spec({"scenario": spec.scenario, "name": spec.name,
                       "seed": spec.held_out_seed, "mode": "monte-carlo",
                       "samples": spec.held_out_samples, "parameters": dict(ROBUSTNESS)})
    return [{k.split(".", 1)[1]: float(v) for k, v in run.params} for run in plan_runs(sweep)]


def mean_finite(values: list[float | None]) -> float | None:
    """Mean of the finite values (``None`` when there is none)."""
    ok = [float(v) for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    return float(np.mean(ok)) if ok else None
