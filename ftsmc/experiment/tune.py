"""``ftsmc tune SPEC.toml``: search FTSMC gains for a weighted objective over a robustness set.

The spec (TOML, see ``docs/sweeps.md`` and ``examples/sweeps/tune_paper_track.toml``) names a
scenario, the uncertainty to be robust against (``[parameters]``, drawn exactly as a Monte Carlo
sweep's), what counts as success, the objective's weights and the box of gains to search:

* ``[search]``: ``gain = [low, high]`` for fields of :class:`ftsmc.gains.FTSMCGains` (e.g. c1,
  c2, k_s, kappa, eta, eps1, eps2, rho1, rho2, gamma2; ``gamma1`` is always derived from
  ``gamma2``, Eq. 5). Both ends of every interval must pass the gains' validation on top of the
  scenario's preset, so the whole box lies in the validated region; a candidate the validation
  still rejects (coupled bounds such as ``chi0 <= chi_max``) scores the failure penalty.
* ``[objective]``: ``metric = weight`` over the runner's summary (ITAE ``itae_e1``, ISV
  ``isv``, chattering ``chattering_tv_per_s``, ...) and ``failure = weight``: a run scores
  ``sum(weight * metric)`` if it succeeds (``[success]``, as in sweeps) with finite metrics, else
  the failure weight; the objective is the mean over the robustness set.
* ``[optimizer]``: :func:`scipy.optimize.differential_evolution` options (``maxiter``,
  ``popsize``, ``tol``, ``mutation``, ``recombination``, ``init``); its ``workers=`` is the
  executor's ``map`` (``updating="deferred"``), so the process pool, Ray and the serial executor
  find the same gains.

The tuned and the preset gains are then compared on a held-out set (the same distribution,
drawn from ``held_out_seed``), and the tuned gains are written as a scenario file
(``base = "<scenario>"`` and a ``[gains]`` table) that ``ftsmc run`` accepts; the report quotes
that file's nominal run, which ``ftsmc run tuned.toml`` reproduces bit for bit.
"""

from __future__ import annotations

import json
import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ftsmc import validation
from ftsmc.errors import ConfigError
from ftsmc.experiment import scenarios
from ftsmc.experiment.fileio import jsonable, read_toml
from ftsmc.experiment.sweep import (
    Condition,
    _parameter,
    load_spec,
    plan_runs,
    run_task,
    toml_value,
)
from ftsmc.experiment.sweep.spec import (
    MAX_BATCH_SIZE,
    as_table,
    check_values,
    file_name,
    parse_success,
    spec_name,
)
from ftsmc.experiment.user_law import constructor_defaults, load_controller_class
from ftsmc.gains import FTSMCGains
from ftsmc.io.output_paths import write_text_atomic
from ftsmc.user_controller import is_user_law

__all__ = ["TuneSpec", "evaluate", "load_tune_spec", "tune", "write_scenario"]

_KNOWN = {"scenario", "name", "description", "seed", "held_out_seed", "duration_s",
          "train_samples", "held_out_samples", "parameters", "success", "objective", "search",
          "optimizer"}
_OPTIMIZER = {"maxiter", "popsize", "tol", "atol", "mutation", "recombination", "init"}
#: Most generations and population multiplier of a search (each member of a generation is
#: ``train_samples`` runs: 1000 x 100 x 8 runs is already weeks of this machine).
MAX_ITER, MAX_POPSIZE = 1000, 100
#: ``init`` values scipy's differential evolution takes by name.
_INITS = ("latinhypercube", "sobol", "halton", "random")


@dataclass(frozen=True)
class TuneSpec:
    """A validated tuning spec."""

    scenario: str
    name: str
    seed: int
    held_out_seed: int
    duration_s: float | None
    train_samples: int
    held_out_samples: int
    parameters: dict
    success: tuple[Condition, ...]
    weights: dict[str, float]
    failure: float
    search: dict[str, tuple[float, float]]
    optimizer: dict
    base_gains: FTSMCGains
    gains_config: dict = field(default_factory=dict)
    source: dict = field(default_factory=dict, compare=False)
    #: A user controller's scenario: its class's parameters (scenario values over the
    #: constructor's defaults) are the search space and go to ``[controller.params]``.
    user_params: dict | None = None


def load_tune_spec(path_or_dict: str | Path | dict) -> TuneSpec:
    """Read and validate a tuning spec."""
    if isinstance(path_or_dict, dict):
        data = dict(path_or_dict)
    else:
        path = Path(path_or_dict)
        data = read_toml(path, "tune spec")
        data.setdefault("name", file_name(path.stem))
    unknown = sorted(set(data) - _KNOWN)
    if unknown:
        raise ConfigError(f"tune spec: {unknown[0]}", f"a tune key ({', '.join(sorted(_KNOWN))})",
                          data[unknown[0]])
    if "scenario" not in data:
        raise ConfigError("tune spec: scenario", "a built-in scenario or a scenario file", None)
    config = scenarios.load_scenario(data["scenario"])
    name = spec_name(data.get("name", "tune"))
    seed = data.get("seed", 0)
    held = data.get("held_out_seed", seed + 1 if isinstance(seed, int) else 1)
    for key, v in (("seed", seed), ("held_out_seed", held)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ConfigError(key, "an integer >= 0", v)
    if held == seed:
        raise ConfigError("held_out_seed", f"a seed other than seed = {seed}", held)
    samples = {}
    for key, default in (("train_samples", 8), ("held_out_samples", 16)):
        samples[key] = validation.integer(key, data.get(key, default), low=1, high=MAX_BATCH_SIZE)
    params = [_parameter(key, value)  # validates
              for key, value in as_table("parameters", data.get("parameters", {})).items()]
    check_values(config, params, ())
    success = parse_success(data.get("success", {}))
    objective = as_table("objective", data.get("objective", {"itae_e1": 1.0, "failure": 100.0}))
    failure = objective.pop("failure", 100.0)
    for k, w in (*objective.items(), ("failure", failure)):
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not (
                math.isfinite(w) and w >= 0):
            raise ConfigError(f"objective.{k}", "a weight, 0 <= weight < inf", w)
    if not objective:
        raise ConfigError("objective", "at least one metric = weight", objective)
    gains_cfg = dict(config.get("gains", {}))
    base = scenarios.gains_from_config(dict(gains_cfg or {}))
    law = config.get("controller", {}).get("law")
    user_params = _user_params(law, config) if is_user_law(law) else None
    search = (_search_box(data.get("search"), base) if user_params is None
              else _user_search_box(data.get("search"), law, user_params))
    optimizer = _optimizer(as_table("optimizer", data.get("optimizer", {})))
    duration = data.get("duration_s")
    if duration is not None and not (isinstance(duration, (int, float))
                                     and math.isfinite(duration) and duration > 0):
        raise ConfigError("duration_s", "0 < duration_s < inf [s]", duration)
    return TuneSpec(data["scenario"], name, seed, held,
                    None if duration is None else float(duration), samples["train_samples"],
                    samples["held_out_samples"], dict(data.get("parameters", {})), success,
                    {k: float(v) for k, v in objective.items()}, float(failure), search,
                    optimizer, base, gains_cfg, data, user_params)


def _user_params(law: str, config: dict) -> dict[str, Any]:
    """The user class's keyword parameters: its constructor's defaults, then the scenario's
    ``[controller.params]``."""
    params = dict(constructor_defaults(load_controller_class(law)))
    params.update(config.get("controller", {}).get("params", {}) or {})
    return params


def _user_search_box(cfg, law: str, params: dict) -> dict[str, tuple[float, float]]:
    """``[search]`` for a user class: ``param = [low, high]`` over its real parameters."""
    if not isinstance(cfg, dict) or not cfg:
        raise ConfigError("search", "a table param = [low, high]", cfg)
    box = {}
    for name, bounds in cfg.items():
        if name not in params:
            raise ConfigError(f"search.{name}", f"a parameter of {law} "
                              f"({', '.join(sorted(params)) or 'none with a default'})", bounds)
        if not (isinstance(bounds, list) and len(bounds) == 2 and all(
                isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b)
                for b in bounds) and bounds[0] < bounds[1]):
            raise ConfigError(f"search.{name}", "[low, high], finite, low < high", bounds)
        box[name] = (float(bounds[0]), float(bounds[1]))
    return box


def _optimizer(cfg: dict) -> dict:
    """``[optimizer]`` checked key by key (what scipy would take, within documented bounds:
    ``maxiter`` or ``popsize`` of 0 or a ``tol`` that is a word would otherwise run on)."""
    bad = sorted(set(cfg) - _OPTIMIZER)
    if bad:
        raise ConfigError(f"optimizer.{bad[0]}", f"one of {', '.join(sorted(_OPTIMIZER))}",
                          cfg[bad[0]])
    out = dict(cfg)
    if "maxiter" in cfg:
        out["maxiter"] = validation.integer("optimizer.maxiter", cfg["maxiter"], low=1,
                                            high=MAX_ITER)
    if "popsize" in cfg:
        out["popsize"] = validation.integer("optimizer.popsize", cfg["popsize"], low=1,
                                            high=MAX_POPSIZE)
    for key in ("tol", "atol"):
        if key in cfg:
            out[key] = validation.nonnegative(f"optimizer.{key}", cfg[key], high=1e6)
    if "recombination" in cfg:
        out["recombination"] = validation.real("optimizer.recombination",
                                               cfg["recombination"], low=0.0, high=1.0)
    if "mutation" in cfg:
        m = cfg["mutation"]
        if isinstance(m, list):
            lo, hi = validation.vector("optimizer.mutation", m, 2, low=0.0, high=2.0)
            if lo > hi:
                raise ConfigError("optimizer.mutation", "[low, high] with low <= high", m)
            out["mutation"] = [lo, hi]
        else:
            out["mutation"] = validation.real("optimizer.mutation", m, low=0.0, high=2.0)
    if "init" in cfg:
        out["init"] = validation.choice("optimizer.init", cfg["init"], _INITS)
    return out


def _search_box(cfg, base: FTSMCGains) -> dict[str, tuple[float, float]]:
    if not isinstance(cfg, dict) or not cfg:
        raise ConfigError("search", "a table gain = [low, high]", cfg)
    valid = set(FTSMCGains.__dataclass_fields__)
    box = {}
    for name, bounds in cfg.items():
        if name == "gamma1":
            raise ConfigError("search.gamma1", "not searched: gamma1 = gamma2 / (2 - gamma2) is "
                              "derived (search gamma2)", bounds)
        if name not in valid:
            raise ConfigError(f"search.{name}", f"a gain ({', '.join(sorted(valid))})", bounds)
        if not (isinstance(bounds, list) and len(bounds) == 2 and all(
                isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b)
                for b in bounds) and bounds[0] < bounds[1]):
            raise ConfigError(f"search.{name}", "[low, high], finite, low < high", bounds)
        for end in bounds:
            try:
                base.replace(**{name: float(end)})
            except ConfigError as exc:
                raise ConfigError(f"search.{name}", "bounds inside the validated region "
                                  f"({exc})", bounds) from None
        box[name] = (float(bounds[0]), float(bounds[1]))
    return box


# -- evaluation -----------------------------------------------------------------------------


def _sweep_spec(spec: TuneSpec, seed: int, samples: int):
    data = {"scenario": spec.scenario, "name": spec.name, "seed": seed, "mode": "monte-carlo",
            "samples": samples, "parameters": spec.parameters,
            "success": {"all": [c.text for c in spec.success]}, "batch_size": samples}
    if spec.duration_s is not None:
        data["duration_s"] = spec.duration_s
    return load_spec(data)


def gain_overrides(gains: dict[str, float], table: str = "gains") -> tuple[str, ...]:
    """``<table>.<name>=<value>`` overrides (TOML values that read back exactly): ``gains``,
    or ``controller.params`` for a user class."""
    return tuple(f"{table}.{k}={toml_value(float(v))}" for k, v in gains.items())


def evaluate(spec: TuneSpec, gains: dict[str, float], *, held_out: bool = False,
             nthread: int = 1) -> dict[str, Any]:
    """The objective of ``gains`` (``{}`` = the scenario's own) on the robustness set (or the
    held-out set): ``objective``, ``success_rate``, ``invalid`` (True when the gains fail
    validation) and the median of every weighted metric."""
    sweep = _sweep_spec(spec, spec.held_out_seed if held_out else spec.seed,
                        spec.held_out_samples if held_out else spec.train_samples)
    try:
        if gains and spec.user_params is None:
            spec.base_gains.replace(**gains)
    except ConfigError as exc:
        return {"objective": 10.0 * spec.failure, "success_rate": 0.0, "invalid": str(exc)}
    extra = gain_overrides(gains, "gains" if spec.user_params is None else "controller.params")
    runs = plan_runs(sweep)
    task = {"scenario": spec.scenario, "duration_s": spec.duration_s, "engine": "auto",
            "nthread": nthread,
            "runs": [{"run_id": r.run_id, "sample": r.sample, "controller": r.controller,
                      "seed": r.seed, "params": list(r.params),
                      "overrides": list(r.overrides) + list(extra), "command": ""}
                     for r in runs]}
    rows = run_task(task)
    from ftsmc.experiment.sweep import evaluate_success

    scores, ok = [], 0
    for row in rows:
        success = evaluate_success(sweep, row)
        values = [row.get(m) for m in spec.weights]
        finite = all(isinstance(v, (int, float)) and not isinstance(v, bool)
                     and math.isfinite(v) for v in values)
        if success and finite:
            ok += 1
            scores.append(sum(w * float(v) for w, v in zip(spec.weights.values(), values,
                                                           strict=True)))
        else:
            scores.append(spec.failure)
    out: dict[str, Any] = {"objective": float(np.mean(scores)), "success_rate": ok / len(rows),
                           "invalid": None}
    for m in spec.weights:
        v = np.array([float(r[m]) if isinstance(r.get(m), (int, float)) else math.nan
                      for r in rows])
        out[f"median_{m}"] = float(np.nanmedian(v)) if np.isfinite(v).any() else math.nan
    return out


def check_metric_names(spec: TuneSpec) -> None:
    """Every objective and success metric is one the runs report, checked on one run of the
    robustness set's first sample before the search starts (a misspelt metric would make
    every candidate score the failure weight, and the search run on to its end)."""
    sweep = _sweep_spec(spec, spec.seed, 1)
    run = plan_runs(sweep)[0]
    row = run_task({"scenario": spec.scenario, "duration_s": spec.duration_s,
                    "engine": "scalar", "runs": [{
                        "run_id": run.run_id, "sample": run.sample, "controller": run.controller,
                        "seed": run.seed, "params": list(run.params),
                        "overrides": list(run.overrides), "command": ""}]})[0]
    if row["error"]:
        return  # a run that fails reports no metrics: the search scores it as a failure
    reported = ", ".join(sorted(k for k, v in row.items() if isinstance(v, (int, float))
                                and not isinstance(v, bool)))
    for metric in spec.weights:
        if metric not in row:
            raise ConfigError(f"objective.{metric}", f"a metric the runs report ({reported})",
                              metric)
    for condition in spec.success:
        if condition.metric not in row:
            raise ConfigError("success", f"a condition on a metric the runs report "
                              f"({reported})", condition.text)


class Objective:
    """``x -> objective`` for :func:`scipy.optimize.differential_evolution` (picklable)."""

    def __init__(self, spec: TuneSpec, nthread: int = 1):
        self.spec = spec
        self.names = list(spec.search)
        self.nthread = nthread

    def gains(self, x) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.names, x, strict=True)}

    def __call__(self, x) -> float:
        return evaluate(self.spec, self.gains(x), nthread=self.nthread)["objective"]


# -- output ---------------------------------------------------------------------------------


def write_scenario(path: Path, spec: TuneSpec, gains: dict[str, float], header: str = ""
                   ) -> Path:
    """A scenario file with ``gains`` over the scenario's own (``base = ...`` for a built-in
    scenario; a scenario file is copied with its ``[gains]`` updated)."""
    if spec.scenario in scenarios.BUILTIN_SCENARIOS:
        data: dict[str, Any] = {"base": spec.scenario}
        gains_table = dict(spec.gains_config)
    else:
        data = tomllib.loads(Path(spec.scenario).read_text())
        gains_table = dict(data.pop("gains", {}))
    if spec.duration_s is not None:
        data["duration_s"] = spec.duration_s
    if spec.user_params is not None:  # a user class: its parameters, not the FTSMC gains
        controller = data.setdefault("controller", {})
        controller["params"] = {**controller.get("params", {}),
                                **{k: float(v) for k, v in gains.items()}}
        if gains_table:
            data["gains"] = gains_table
        gains = {}
    gains_table.update({k: float(v) for k, v in gains.items()})
    if "gamma2" in gains:
        gains_table.pop("gamma1", None)  # derived from gamma2
    if gains or spec.user_params is None:
        data["gains"] = gains_table
    lines = [f"# {line}" for line in header.splitlines()]
    tables = []
    for k, v in data.items():
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {toml_value(v)}")
    for k, table in tables:
        lines.append("")
        lines.append(f"[{k}]")
        lines += [f"{kk} = {toml_value(vv)}" for kk, vv in table.items()]
    write_text_atomic(path, "\n".join(lines) + "\n", path.name)
    return path


def _nominal(path: Path) -> dict[str, Any]:
    """The summary of ``ftsmc run <path>`` (same loading, building and runner)."""
    from ftsmc.experiment import runner

    built = scenarios.build(scenarios.load_scenario(str(path)))
    return runner.run_closed_loop(built.env, built.controller, built.reference,
                                  state_keys=built.state_keys, duration_s=built.duration_s,
                                  nominal_model=built.nominal_model).summary


@dataclass
class TuneResult:
    """What :func:`tune` found and wrote."""

    gains: dict[str, float]
    base: dict[str, float]
    train: dict[str, Any]
    held_out: dict[str, dict[str, Any]]
    nominal: dict[str, Any]
    scenario_file: Path
    report: Path
    evaluations: int
    optimizer: dict[str, Any]


class TuneProgress:
    """The progress bar of :func:`tune`: one tick per finished evaluation of the objective (a
    candidate's ``train_samples`` runs), so it moves every few seconds, not once per generation;
    the postfix shows the generation and the best objective so far.

    The total is the most evaluations differential evolution may make, ``popsize * dims`` for
    the initial population and as many per generation, plus the two held-out evaluations; a
    search that converges early (``tol``) ends the bar before it is full.
    """

    def __init__(self, spec: TuneSpec, dims: int, opts: dict, enabled: bool = True):
        self.population = int(opts["popsize"]) * dims
        self.maxiter = int(opts["maxiter"])
        self.total = self.population * (self.maxiter + 1) + 2
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, unit="eval", desc=f"tune {spec.name}",
                            mininterval=0.5)
            self.bar.set_postfix_str(f"initial population of {self.population}")
        self._generation = 0

    def mapper(self, ex):
        """``map(fn, tasks)`` on the executor ``ex`` that ticks as each result arrives (the
        ``workers=`` of :func:`scipy.optimize.differential_evolution`)."""
        def map_with_progress(fn, tasks):
            tasks = list(tasks)
            out = [None] * len(tasks)
            for i, value in ex.imap_unordered(fn, tasks):
                out[i] = value
                if self.bar is not None:
                    self.bar.update(1)
            return out
        return map_with_progress

    def generation(self, intermediate_result=None) -> None:
        """Differential evolution's ``callback``: a generation is done."""
        self._generation += 1
        if self.bar is not None and intermediate_result is not None:
            self.bar.set_postfix_str(f"generation {self._generation}/{self.maxiter}, best "
                                     f"objective {float(intermediate_result.fun):.4g}")

    def held_out(self) -> None:
        """The search is over; the held-out comparison (two evaluations) follows."""
        if self.bar is not None:
            self.bar.total = self.bar.n + 2  # an early stop leaves generations unused
            self.bar.set_postfix_str("held-out comparison")

    def __enter__(self) -> TuneProgress:
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.close()


def tune(spec: TuneSpec, out: str | Path, *, executor: str = "process",
         workers: int | None = None, address: str | None = None, progress: bool = True
         ) -> TuneResult:
    """Run the search and write ``out/tuned.toml``, ``out/tune.json`` and ``out/report.md``."""
    from scipy.optimize import differential_evolution

    from ftsmc.experiment.executors import default_workers, make_executor

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", "a folder (this path is a file)", str(out))
    out.mkdir(parents=True, exist_ok=True)
    n_workers = 1 if executor == "serial" else (workers or default_workers())
    objective = Objective(spec, nthread=max(1, default_workers() // n_workers))
    bounds = [spec.search[n] for n in objective.names]
    opts = {"maxiter": 10, "popsize": 8, "tol": 0.01, "init": "latinhypercube"}
    opts.update(spec.optimizer)
    for k in ("mutation",):
        if isinstance(opts.get(k), list):
            opts[k] = tuple(opts[k])
    check_metric_names(spec)
    t0 = time.perf_counter()
    with make_executor(executor, workers, address) as ex, \
            TuneProgress(spec, len(bounds), opts, enabled=progress) as bar:
        result = differential_evolution(objective, bounds, workers=bar.mapper(ex),
                                        updating="deferred", seed=spec.seed, polish=False,
                                        callback=bar.generation, **opts)
        tuned = objective.gains(result.x)
        # Held-out comparison, the two gain sets side by side (on the executor too).
        bar.held_out()
        held = bar.mapper(ex)(_held_out, [(spec, tuned), (spec, {})])
    base_values = {n: (getattr(spec.base_gains, n) if spec.user_params is None
                       else float(spec.user_params[n])) for n in objective.names}
    train = {"objective": float(result.fun), "evaluations": int(result.nfev),
             "generations": int(result.nit), "message": str(result.message),
             "wall_s": time.perf_counter() - t0}
    what = "FTSMC gains" if spec.user_params is None else "Controller parameters"
    header = (f"{what} tuned by `ftsmc tune` ({spec.name}) for {spec.scenario}:\n"
              f"objective {train['objective']:.6g} on {spec.train_samples} robustness runs "
              f"(seed {spec.seed}); held-out ({spec.held_out_samples} runs, seed "
              f"{spec.held_out_seed}): tuned {held[0]['objective']:.6g}, scenario gains "
              f"{held[1]['objective']:.6g}.\nRun it: ftsmc run tuned.toml")
    scenario_file = write_scenario(out / "tuned.toml", spec, tuned, header)
    nominal = _nominal(scenario_file)
    report = _report(out, spec, tuned, base_values, train, held, nominal)
    write_text_atomic(out / "tune.json", json.dumps(jsonable({
        "spec": spec.name, "scenario": spec.scenario, "search": spec.search,
        "weights": spec.weights, "failure": spec.failure, "tuned": tuned, "scenario_gains":
        base_values, "train": train, "held_out": {"tuned": held[0], "scenario": held[1]},
        "nominal": {k: v for k, v in nominal.items() if not isinstance(v, dict)},
        "scenario_file": str(scenario_file)}), indent=2) + "\n", "tune.json")
    return TuneResult(tuned, base_values, train, {"tuned": held[0], "scenario": held[1]},
                      nominal, scenario_file, report, int(result.nfev),
                      {k: (list(v) if isinstance(v, tuple) else v) for k, v in opts.items()})


def _held_out(args) -> dict[str, Any]:
    spec, gains = args
    return evaluate(spec, gains, held_out=True)


def _report(out: Path, spec: TuneSpec, tuned, base, train, held, nominal) -> Path:
    lines = [f"# ftsmc tune: {spec.name}", "",
             f"Scenario `{spec.scenario}`, objective = mean over runs of "
             + " + ".join(f"{w:g} {m}" for m, w in spec.weights.items())
             + f" (a failed run scores {spec.failure:g}); success: "
             + ", ".join(f"`{c.text}`" for c in spec.success) + ".", "",
             f"Differential evolution: {train['evaluations']} evaluations of "
             f"{spec.train_samples} runs, {train['generations']} generations, "
             f"{train['wall_s']:.1f} s; {train['message']}", "",
             "| gain | scenario | tuned | search box |", "| --- | --- | --- | --- |"]
    for n, v in tuned.items():
        lo, hi = spec.search[n]
        lines.append(f"| {n} | {base[n]:.6g} | {v:.6g} | [{lo:g}, {hi:g}] |")
    lines += ["", f"Held-out set: {spec.held_out_samples} runs, seed {spec.held_out_seed} "
              "(not seen by the search).", "",
              "| gains | objective | success rate | " + " | ".join(
                  f"median {m}" for m in spec.weights) + " |",
              "| --- | --- | --- |" + " --- |" * len(spec.weights)]
    for label, h in (("scenario", held[1]), ("tuned", held[0])):
        lines.append(f"| {label} | {h['objective']:.6g} | {h['success_rate']:.3f} | " + " | ".join(
            f"{h.get(f'median_{m}', math.nan):.6g}" for m in spec.weights) + " |")
    lines += ["", "Nominal run of `tuned.toml` (`ftsmc run tuned.toml` reproduces it): "
              + ", ".join(f"{m} = {nominal.get(m)!r}" for m in spec.weights), ""]
    path = out / "report.md"
    write_text_atomic(path, "\n".join(lines), path.name)
    return path
