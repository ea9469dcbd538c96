"""``ftsmc compare``: every law on the same cases, at a matched switching gain and at tuned gains.

Cases (:data:`CASES`): the paper's disturbances (Van der Pol and pendulum), a parameter mismatch
(true cart, pole mass +20 %, pole length +10 %, the controller keeps the nominal model), 1 mrad
of angle noise (:class:`~ftsmc.reports.cases.AngleNoise`), a step disturbance, and the MuJoCo
rig (``paper-track``: rail unlimited, the rig's own friction-free plant).

Two gain settings per law:

(a) **matched**: the switching gains equal, ``K = kappa`` (the printed kappa of the example) for
    SMC, NTSM and NTSM-sat; the FTSMC laws keep the printed gains; the LQR has no switching gain
    and keeps its weights.
(b) **tuned**: every law is tuned on ONE shared cost over the same robustness set (pendulum,
    masses and length drawn uniformly, seed :data:`TRAIN_SEED`) and scored on a held-out set
    (seed :data:`HELD_OUT_SEED`). The FTSMC laws are tuned by ``ftsmc tune``
    (:func:`ftsmc.experiment.tune.tune`) over FTSMC gains; the baselines' gains are controller
    options, which ``ftsmc tune`` does not search, so the same differential evolution (same
    options, seed and budget) runs over them, each candidate scored by ``ftsmc tune``'s own
    objective (:func:`ftsmc.experiment.tune.evaluate`) with the options set as fixed scenario
    parameters. The cost is therefore the same function, on the same runs, for every law.

Outputs ``OUT/compare.json``, ``OUT/report.md`` and ``OUT/compare_*.png``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

from ftsmc.errors import ConfigError
from ftsmc.experiment import tune as tuning
from ftsmc.gains import paper_gains
from ftsmc.reports.cases import Case, run_case, scores

__all__ = ["CASES", "LAWS", "compare", "tune_law", "tune_spec"]

_STEP = '{kind = "step", amplitude = 5.0, time_s = 5.0}'
CASES = {
    "vdp-paper": Case("vdp-paper", "vdp", description="Van der Pol, paper disturbance"),
    "pendulum-paper": Case("pendulum-paper", "pendulum", description="pendulum, paper "
                           "disturbance"),
    "pendulum-mismatch": Case("pendulum-mismatch", "pendulum",
                              plant={"cart_mass_kg": 1.2, "pole_mass_kg": 0.12,
                                     "pole_length_m": 0.55},
                              description="pendulum, true masses +20 %, length +10 %"),
    "pendulum-noise": Case("pendulum-noise", "pendulum", angle_noise_rad=1e-3,
                           description="pendulum, 1 mrad angle noise"),
    "pendulum-step": Case("pendulum-step", "pendulum",
                          overrides=(f'plant_options.disturbance=["paper-pendulum", {_STEP}]',),
                          description="pendulum, paper disturbance + 5 rad/s^2 step at 5 s"),
    "rig": Case("rig", "paper-track", description="MuJoCo rig, paper tracking task"),
}
FTSMC_LAWS = ("remark3", "thm4", "thm3", "thm2")
LAWS = (*FTSMC_LAWS, "smc", "ntsm", "ntsm-sat", "lqr")
#: Options of the baselines that differ from their defaults (as the reproduction uses them).
BASE_OPTIONS = {"vdp": {"ntsm": {"beta": 10.0}, "ntsm-sat": {"beta": 10.0}}}
TRAIN_SEED, HELD_OUT_SEED = 21, 22
#: The shared cost: ``ftsmc tune``'s objective with these weights.
OBJECTIVE = {"iae_e1": 1.0, "isv": 1e-3, "chattering_tv_per_s": 1e-4, "failure": 100.0}
#: Search boxes, three gains per law (the same dimension for every law).
SEARCH = {
    "ftsmc": {"c1": [0.1, 5.0], "c2": [0.2, 5.0], "kappa": [1.0, 40.0]},
    "smc": {"lam": [0.2, 10.0], "k_s": [0.0, 5.0], "K": [0.1, 40.0]},
    "ntsm": {"beta": [0.2, 20.0], "K": [0.1, 40.0], "Phi": [0.01, 0.5]},
    "ntsm-sat": {"beta": [0.2, 20.0], "K": [0.1, 40.0], "Phi": [0.01, 0.5]},
    "lqr": {"q1": [1.0, 1000.0], "q2": [0.1, 100.0], "r_weight": [0.001, 1.0]},
}


def _example(case: Case) -> str:
    return "vdp" if case.scenario.startswith("vdp") else "pendulum"


def matched_overrides(law: str, case: Case) -> tuple[str, ...]:
    """(a): ``K = kappa`` of the case's example for the switching baselines."""
    ex = _example(case)
    opts = dict(BASE_OPTIONS.get(ex, {}).get(law, {}))
    if law in ("smc", "ntsm", "ntsm-sat"):
        opts["K"] = paper_gains(ex).kappa
    return tuple(f"controller.{k}={v!r}" for k, v in opts.items())


def _option_overrides(law: str, values: dict[str, float]) -> dict[str, object]:
    """Scenario keys of a baseline's tuned options (LQR's weights become ``q = [q1, q2]``)."""
    if law == "lqr":
        return {"controller.q": [values["q1"], values["q2"]],
                "controller.r_weight": values["r_weight"]}
    return {f"controller.{k}": v for k, v in values.items()}


def tune_spec(law: str, out: Path, duration_s: float, train: int, held_out: int,
              maxiter: int, popsize: int) -> tuning.TuneSpec:
    """The shared tuning problem for ``law`` (a scenario file per law under ``out``)."""
    out.mkdir(parents=True, exist_ok=True)
    scenario = out / f"pendulum-{law}.toml"
    scenario.write_text(f'base = "pendulum"\n\n[controller]\nlaw = "{law}"\n')
    search = SEARCH["ftsmc"] if law in FTSMC_LAWS else {"kappa": [1.0, 40.0]}
    return tuning.load_tune_spec({
        "scenario": str(scenario), "name": f"compare-{law}", "seed": TRAIN_SEED,
        "held_out_seed": HELD_OUT_SEED, "duration_s": duration_s, "train_samples": train,
        "held_out_samples": held_out,
        "parameters": {"plant_options.cart_mass_kg": {"uniform": [0.8, 1.2]},
                       "plant_options.pole_mass_kg": {"uniform": [0.08, 0.12]},
                       "plant_options.pole_length_m": {"uniform": [0.45, 0.55]}},
        "success": {"all": ["stop_reason == 'duration reached'", "iae_e1 < 2.0"]},
        "objective": dict(OBJECTIVE), "search": search,
        "optimizer": {"maxiter": maxiter, "popsize": popsize, "tol": 0.01},
    })


def with_options(spec: tuning.TuneSpec, law: str, values: dict[str, float]) -> tuning.TuneSpec:
    """``spec`` with a baseline's options as fixed parameters (the random draws, which come
    first, are unchanged: fixed parameters draw nothing)."""
    params = dict(spec.parameters)
    params.update(_option_overrides(law, values))
    return dataclasses.replace(spec, parameters=params)


def tune_law(law: str, spec: tuning.TuneSpec, out: Path) -> dict:
    """Tune ``law``: ``ftsmc tune`` for the FTSMC laws, the same optimiser over the baselines'
    options; returns the tuned values, train and held-out objectives and the budget."""
    t0 = time.perf_counter()
    if law in FTSMC_LAWS:
        res = tuning.tune(spec, out / f"tune-{law}", executor="serial", progress=False)
        return {"values": res.gains, "train": res.train["objective"],
                "held_out": res.held_out["tuned"]["objective"],
                "held_out_preset": res.held_out["scenario"]["objective"],
                "evaluations": res.evaluations, "wall_s": time.perf_counter() - t0,
                "tool": "ftsmc tune", "scenario_file": str(res.scenario_file)}
    from scipy.optimize import differential_evolution

    box = SEARCH[law]
    names = list(box)

    def cost(x):
        values = dict(zip(names, map(float, x), strict=True))
        return tuning.evaluate(with_options(spec, law, values), {})["objective"]

    opts = {"maxiter": 10, "popsize": 8, "tol": 0.01, "init": "latinhypercube"}
    opts.update(spec.optimizer)  # the options ftsmc tune uses, in the same order
    result = differential_evolution(cost, [tuple(box[n]) for n in names], seed=spec.seed,
                                    polish=False, updating="deferred", **opts)
    values = dict(zip(names, map(float, result.x), strict=True))
    held = tuning.evaluate(with_options(spec, law, values), {}, held_out=True)
    preset = tuning.evaluate(spec, {}, held_out=True)
    return {"values": values, "train": float(result.fun), "held_out": held["objective"],
            "held_out_preset": preset["objective"], "evaluations": int(result.nfev),
            "wall_s": time.perf_counter() - t0, "tool": "same optimiser, tune.evaluate"}


def tuned_overrides(law: str, tuned: dict) -> tuple[str, ...]:
    values = tuned["values"]
    if law in FTSMC_LAWS:
        return tuple(tuning.gain_overrides(values))
    return tuple(f"{k}={v!r}" for k, v in _option_overrides(law, values).items())


def _laws_for(case: Case) -> tuple[str, ...]:
    return tuple(law for law in LAWS if not (law == "lqr" and _example(case) == "vdp"))


def compare(out: str | Path, *, cases: tuple[str, ...] = tuple(CASES), duration_s: float = 10.0,
            tune: bool = True, train_samples: int = 2, held_out_samples: int = 6,
            tune_duration_s: float = 5.0, maxiter: int = 2, popsize: int = 3,
            progress: bool = True) -> Path:
    """Run the comparison and write ``compare.json``, ``report.md`` and the figures."""
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        raise ConfigError("compare.cases", f"names from {', '.join(CASES)}", unknown[0])
    if not (math.isfinite(duration_s) and duration_s > 2.0):
        raise ConfigError("compare.duration_s", "2 < duration_s < inf [s] (the steady-state "
                          "window is the last 2 s)", duration_s)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tuned: dict[str, dict] = {}
    bar = _bar(progress, (len(LAWS) if tune else 0)
               + sum(len(_laws_for(CASES[c])) * (2 if tune else 1) for c in cases))
    t0 = time.perf_counter()
    if tune:
        for law in LAWS:
            spec = tune_spec(law, out / "tuning", tune_duration_s, train_samples,
                             held_out_samples, maxiter, popsize)
            tuned[law] = tune_law(law, spec, out / "tuning")
            _tick(bar)
    tune_wall = time.perf_counter() - t0
    rows = []
    for name in cases:
        case = CASES[name]
        for law in _laws_for(case):
            settings = [("matched", matched_overrides(law, case))]
            if tune and _example(case) == "pendulum":
                settings.append(("tuned", tuned_overrides(law, tuned[law])))
            for setting, sets in settings:
                run = run_case(case, law, sets, duration_s)
                rows.append({"case": name, "law": law, "setting": setting,
                             "switching_gain": _switching_gain(run.built.controller),
                             **scores(run), "rerun": run.command})
                _tick(bar)
    if bar is not None:
        bar.close()
    budget = {"train_samples": train_samples, "held_out_samples": held_out_samples,
              "tune_duration_s": tune_duration_s, "maxiter": maxiter, "popsize": popsize,
              "tuning_wall_s": tune_wall, "objective": OBJECTIVE, "search": SEARCH,
              "train_seed": TRAIN_SEED, "held_out_seed": HELD_OUT_SEED}
    data = {"duration_s": duration_s, "cases": {c: CASES[c].description for c in cases},
            "rows": rows, "tuned": tuned, "budget": budget if tune else None}
    (out / "compare.json").write_text(json.dumps(data, indent=2) + "\n")
    figures = _figures(out, rows)
    report = out / "report.md"
    from ftsmc.reports.compare_report import render

    report.write_text(render(data, figures))
    return report


def _switching_gain(ctrl) -> float | None:
    if hasattr(ctrl, "K"):
        return float(ctrl.K)
    gains = getattr(ctrl, "gains", None)
    return None if gains is None else float(gains.kappa)


def _bar(progress: bool, total: int):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="step", delay=1.0, leave=False, desc="compare")


def _tick(bar) -> None:
    if bar is not None:
        bar.update(1)


def _figures(out: Path, rows: list[dict]) -> list[tuple[str, str]]:
    """Per metric, grouped bars: law by case, one figure per gain setting."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    written = []
    metrics = (("iae_e1", "IAE e1"), ("tv_per_s", "total variation of u [u/s]"),
               ("ss_error", "steady-state error"), ("isv", "ISV"))
    for setting in ("matched", "tuned"):
        sub = [r for r in rows if r["setting"] == setting]
        if not sub:
            continue
        cases = list(dict.fromkeys(r["case"] for r in sub))
        laws = list(dict.fromkeys(r["law"] for r in sub))
        fig, axes = plt.subplots(len(metrics), 1, figsize=(9, 2.4 * len(metrics)), sharex=True)
        width = 0.8 / len(laws)
        for ax, (key, label) in zip(axes, metrics, strict=True):
            for i, law in enumerate(laws):
                vals = []
                for c in cases:
                    r = next((r for r in sub if r["case"] == c and r["law"] == law), None)
                    v = None if r is None else r[key]
                    vals.append(np.nan if v is None or r["diverged"] else max(float(v), 1e-9))
                ax.bar(np.arange(len(cases)) + i * width, vals, width, label=law)
            ax.set_yscale("log")
            ax.set_ylabel(label, fontsize=8)
        axes[0].legend(fontsize=6, ncol=4)
        axes[-1].set_xticks(np.arange(len(cases)) + 0.4 - width / 2, cases, fontsize=7,
                            rotation=15)
        fig.suptitle(f"{setting} gains (missing bar: diverged or not defined)", fontsize=9)
        fig.tight_layout()
        name = f"compare_{setting}.png"
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        written.append((name, f"Every law on every case, {setting} gains"))
    return written
