"""``ftsmc compare``: every law on the same cases, at three matched settings and at tuned gains,
with the tuned gains scored again on a held-out set with and without noise, and a study of the
adaptation of Eqs. (35)-(36).

Cases (:data:`CASES`): the paper's disturbances (Van der Pol and pendulum), a parameter mismatch
(true cart, pole mass +20 %, pole length +10 %, the controller keeps the nominal model), 1 mrad
of angle noise (:class:`~ftsmc.reports.cases.AngleNoise`), a step disturbance, and the MuJoCo
rig (``paper-track``: rail unlimited, the rig's own friction-free plant).

Settings per law (each named in the report):

* **equal K**, **equal peak force**, **equal bandwidth**: :mod:`ftsmc.reports.compare_matching`
  (the gain that was set, its value and the measured figure are in ``compare.json``);
* **tuned**: :mod:`ftsmc.reports.compare_tuning` (one cost, one budget, the same kinds of gains
  including the reaching gains, boxes widened until the optimum is interior).

The tuned gains are scored on the held-out draws (seed ``HELD_OUT_SEED``) three ways: as tuned
(the paper disturbance), with 1 mrad of angle noise and with a 5 rad/s^2 step
(:func:`held_out_conditions`). The adaptation study is
:mod:`ftsmc.reports.compare_adaptation`.

Outputs ``OUT/compare.json``, ``OUT/report.md`` and ``OUT/compare_*.png``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from ftsmc.errors import ConfigError
from ftsmc.reports import compare_matching as matching
from ftsmc.reports import compare_tuning as tuning
from ftsmc.reports.cases import Case
from ftsmc.validation import integer

__all__ = ["CASES", "LAWS", "SETTINGS", "compare", "held_out_conditions"]

_STEP = '{kind = "step", amplitude = 5.0, time_s = 5.0}'
_STEP_OVERRIDE = f'plant_options.disturbance=["paper-pendulum", {_STEP}]'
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
    "pendulum-step": Case("pendulum-step", "pendulum", overrides=(_STEP_OVERRIDE,),
                          description="pendulum, paper disturbance + 5 rad/s^2 step at 5 s"),
    "rig": Case("rig", "paper-track", description="MuJoCo rig, paper tracking task"),
}
LAWS = (*tuning.FTSMC_LAWS, "smc", "ntsm", "ntsm-sat", "lqr")
LIMITED = "tuned at the force limit"
SETTINGS = ("equal K", "equal peak force", "equal bandwidth", "tuned", LIMITED)
#: The held-out conditions of the tuned gains: name -> (angle noise [rad], overrides).
HELD_OUT_CONDITIONS = {"as tuned": (0.0, ()), "1 mrad angle noise": (1e-3, ()),
                       "5 rad/s^2 step at 5 s": (0.0, (_STEP_OVERRIDE,))}
#: Where each example's matching is measured (the proposed law at its printed gains).
_MATCH_CASE = {"pendulum": "pendulum-paper", "vdp": "vdp-paper"}


def _laws_for(case: Case, laws: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(law for law in laws if not (law == "lqr" and matching.example_of(case) ==
                                             "vdp"))


def _check(cases, laws, duration_s) -> None:
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        raise ConfigError("compare.cases", f"names from {', '.join(CASES)}", unknown[0])
    bad = [law for law in laws if law not in LAWS]
    if bad or "remark3" not in laws:
        raise ConfigError("compare.laws", f"names from {', '.join(LAWS)}, remark3 among them",
                          bad[0] if bad else ",".join(laws))
    if not (math.isfinite(duration_s) and duration_s > 2.0):
        raise ConfigError("compare.duration_s", "2 < duration_s < inf [s] (the steady-state "
                          "window is the last 2 s)", duration_s)


def compare(out: str | Path, *, cases: tuple[str, ...] = tuple(CASES), duration_s: float = 10.0,
            tune: bool = True, train_samples: int = 3, held_out_samples: int = 8,
            tune_duration_s: float = 5.0, maxiter: int = 6, rounds: int = 3,
            population: int = tuning.POPULATION, laws: tuple[str, ...] = LAWS,
            adaptation: bool = True, progress: bool = True) -> Path:
    """Run the comparison and write ``compare.json``, ``report.md`` and the figures."""
    _check(cases, laws, duration_s)
    for name, value, low in (("train_samples", train_samples, 1),
                             ("held_out_samples", held_out_samples, 1), ("maxiter", maxiter, 1),
                             ("rounds", rounds, 1), ("population", population, 5)):
        integer(f"compare.{name}", value, low=low, high=10_000)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", "a folder (the report's files go into it)", str(out))
    out.mkdir(parents=True, exist_ok=True)
    log = _Log(progress)
    t0 = time.perf_counter()
    tuned = {}
    if tune:
        for law in laws:
            spec = tuning.tune_spec(law, out / "tuning", tune_duration_s, train_samples,
                                    held_out_samples)
            tuned[law] = tuning.search_law(law, spec, maxiter, rounds, population)
            tuned[law]["held_out_conditions"] = held_out_conditions(law, tuned[law]["values"],
                                                                    spec, duration_s)
            log(f"tuned {law}: {tuned[law]['values']} on bound {tuned[law]['on_bound']}")
    limit, limited = _tune_limited(laws, out, duration_s, tune, (
        tune_duration_s, train_samples, held_out_samples, maxiter, rounds, population), log)
    tune_wall = time.perf_counter() - t0
    matched = _matching(cases, laws, duration_s, log)
    rows = _rows(cases, laws, duration_s, matched, {"tuned": tuned, "limited": limited,
                                                     "limit": limit}, log)
    study = None
    if adaptation:
        from ftsmc.reports.compare_adaptation import adaptation_study

        study = adaptation_study()
        log("adaptation study done")
    budget = {"train_samples": train_samples, "held_out_samples": held_out_samples,
              "tune_duration_s": tune_duration_s, "maxiter": maxiter, "rounds": rounds,
              "population": population,
              "evaluations_per_search": population * (maxiter + 1),
              "tuning_wall_s": tune_wall, "objective": tuning.OBJECTIVE,
              "search": {g: list(b) for g, b in tuning.SEARCH.items()},
              "edge": tuning.EDGE, "train_seed": tuning.TRAIN_SEED,
              "held_out_seed": tuning.HELD_OUT_SEED}
    data = {"duration_s": duration_s, "cases": {c: CASES[c].description for c in cases},
            "laws": list(laws), "rows": rows, "matching": matched, "tuned": tuned,
            "force_limit": limit, "tuned_limited": limited,
            "budget": budget if tune else None, "adaptation": study,
            "wall_s": time.perf_counter() - t0}
    (out / "compare.json").write_text(json.dumps(data, indent=2) + "\n")
    from ftsmc.reports.compare_figures import figures
    from ftsmc.reports.compare_report import render

    report = out / "report.md"
    report.write_text(render(data, figures(out, rows)))
    return report


def _matching(cases, laws, duration_s: float, log) -> dict:
    """Per example of the cases: the proposed law's peak force and rate at its printed gains,
    and every other law's matched knob for each."""
    out = {}
    for ex in dict.fromkeys(matching.example_of(CASES[c]) for c in cases):
        case = CASES[_MATCH_CASE[ex]]
        ref = matching.measure(case, "remark3", (), duration_s)
        block = {"case": case.name, "peak_n": ref["max_abs_u"], "rate_per_s": ref["rate_per_s"],
                 "laws": {}}
        for law in _laws_for(case, laws):
            if law == "remark3":
                continue
            block["laws"][law] = {
                "equal peak force": matching.match(case, law, "peak", ref["max_abs_u"],
                                                   duration_s),
                "equal bandwidth": matching.match(case, law, "rate", ref["rate_per_s"],
                                                  duration_s)}
            log(f"matched {law} on {case.name}")
        out[ex] = block
    return out


def _tune_limited(laws, out: Path, duration_s: float, tune: bool, budget: tuple, log):
    """Every law tuned again with its command saturated at Remark 3's peak force at the printed
    gains on pendulum-paper (the same budget): ``(limit, {law: search})``."""
    if not tune:
        return None, {}
    tune_duration_s, train, held_out, maxiter, rounds, population = budget
    limit = matching.measure(CASES["pendulum-paper"], "remark3", (), duration_s)["max_abs_u"]
    limited = {}
    for law in laws:
        spec = tuning.tune_spec(law, out / "tuning-limited", tune_duration_s, train, held_out,
                                u_limit=limit)
        limited[law] = tuning.search_law(law, spec, maxiter, rounds, population)
        log(f"tuned {law} at {limit:.4g}: on bound {limited[law]['on_bound']}")
    return limit, limited


def _settings(case: Case, law: str, matched: dict, tuned: dict) -> list[tuple[str, tuple]]:
    ex = matching.example_of(case)
    sets = [("equal K", matching.equal_k_overrides(law, case))]
    for setting in ("equal peak force", "equal bandwidth"):
        m = matched[ex]["laws"].get(law)
        sets.append((setting, () if m is None else tuple(m[setting]["overrides"])))
    if tuned["tuned"] and ex == "pendulum":
        sets.append(("tuned", tuning.tuned_overrides(law, tuned["tuned"][law]["values"])))
        sets.append((LIMITED, (*tuning.tuned_overrides(law, tuned["limited"][law]["values"]),
                               f"controller.u_limit={tuned['limit']!r}")))
    return sets


def _rows(cases, laws, duration_s: float, matched: dict, tuned: dict, log) -> list[dict]:
    rows = []
    for name in cases:
        case = CASES[name]
        for law in _laws_for(case, laws):
            for setting, sets in _settings(case, law, matched, tuned):
                m = matching.measure(case, law, sets, duration_s)
                run = m.pop("run")
                gain = None if run is None else _switching_gain(run.built.controller)
                rows.append({"case": name, "law": law, "setting": setting,
                             "switching_gain": gain, **m, "rerun": m.pop("command")})
        log(f"case {name} done")
    return rows


def held_out_conditions(law: str, values: dict[str, float], spec, duration_s: float) -> dict:
    """The tuned gains on every held-out draw under each of :data:`HELD_OUT_CONDITIONS`: the
    mean IAE e1, total variation of u and steady-state error over the runs that did not
    diverge, and how many diverged."""
    draws = tuning.held_out_draws(spec)
    sets = tuning.tuned_overrides(law, values)
    out = {}
    for name, (noise, overrides) in HELD_OUT_CONDITIONS.items():
        runs = [matching.measure(Case(f"held-out-{i}", "pendulum", overrides=overrides,
                                      plant=draw, angle_noise_rad=noise), law, sets,
                                 duration_s) for i, draw in enumerate(draws)]
        ok = [r for r in runs if not r["diverged"]]
        out[name] = {"runs": len(runs), "diverged": len(runs) - len(ok),
                     **{k: tuning.mean_finite([r[k] for r in ok])
                        for k in ("iae_e1", "tv_per_s", "ss_error", "max_abs_u")}}
    return out


def _switching_gain(ctrl) -> float | None:
    if hasattr(ctrl, "K"):
        return float(ctrl.K)
    gains = getattr(ctrl, "gains", None)
    return None if gains is None else float(gains.kappa)


class _Log:
    """One line per finished stage on stderr (the runs take minutes)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.t0 = time.perf_counter()

    def __call__(self, text: str) -> None:
        if self.enabled:
            import sys

            print(f"[{time.perf_counter() - self.t0:7.1f} s] {text}", file=sys.stderr,
                  flush=True)
