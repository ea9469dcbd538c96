"""``ftsmc sweep SPEC.toml``: Monte Carlo and grid studies of any scenario.

A spec (TOML, see ``docs/sweeps.md`` and ``examples/sweeps/``) names a scenario, the parameters
to vary (any scenario key: plant uncertainty, disturbance families and amplitudes, sensor noise
and delay, initial conditions, gains), the controllers to compare and what counts as success.
Every run is a scenario plus ``--set`` overrides and a seed, all derived from the spec alone:

* run ``i``'s seed is ``SeedSequence(spec_seed, spawn_key=(i,)).generate_state(1)[0]`` and its
  Monte Carlo draws come from ``default_rng(SeedSequence(spec_seed, spawn_key=(i, 1)))``, so a
  run does not depend on any other (more samples leave the first ones unchanged);
* each row records the overrides and the exact command, ``ftsmc run SCENARIO --seed N
  [--duration D] --set key=value ...``, that reproduces it bit for bit.

Runs go in tasks of ``batch_size`` to an executor (:mod:`ftsmc.experiment.executors`); in a task the
runs the batch engine can take (MuJoCo rig, FTSMC law or supervisor) run as one batch
(`batch_runner`), bit for bit the scalar runner, the others one by one. Finished
rows are appended to ``results.jsonl`` as tasks complete; a restarted sweep skips the run ids
already there. At the end ``results.csv`` (one row per run: every parameter and metric),
``summary.csv``/``summary.json`` (per controller: success rate, median and p95 of each metric)
and the plots are written.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import shlex
import sys
import time
import tomllib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ftsmc.errors import ConfigError
from ftsmc.experiment.fileio import jsonable, read_toml

__all__ = ["SweepSpec", "load_spec", "parameter_columns", "plan_runs", "register", "run_sweep",
           "run_task", "summarise_rows", "toml_value"]

MODES = ("monte-carlo", "grid")
ENGINES = ("auto", "scalar")
#: Columns every row starts with, then the parameters, the metrics and these last ones.
HEAD = ("run_id", "sample", "controller", "seed", "engine", "success", "error")
TAIL = ("overrides", "command")
#: Metric columns that are not results of the study (they differ from run to run).
_NOT_RESULTS = ("wall_s",)
#: Disturbance family -> the option its amplitude sets.
FAMILY_AMPLITUDE = {"square": "amplitude", "triangle": "amplitude", "step": "amplitude",
                    "impulse": "amplitude", "noise": "std"}
_DISTRIBUTIONS = ("uniform", "loguniform", "normal", "integers", "choice", "values", "same_as",
                  "family")
_CONDITION = re.compile(r"^\s*([A-Za-z_][\w.]*)\s*(<=|>=|==|!=|<|>)\s*(.+?)\s*$")
_FINITE = re.compile(r"^\s*finite\(\s*([A-Za-z_][\w.]*)\s*\)\s*$")


# -- TOML values ----------------------------------------------------------------------------


def toml_value(value: Any) -> str:
    """``value`` written as a TOML value that :mod:`tomllib` reads back equal (floats exactly:
    ``repr`` round-trips)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {toml_value(v)}" for k, v in value.items()) \
            + "}"
    raise ConfigError("toml value", "bool, int, float, str, list or table", repr(value))


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)


# -- the spec -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Parameter:
    """One varied scenario key and how its values are chosen."""

    key: str
    kind: str  # one of _DISTRIBUTIONS or "fixed"
    args: Any = None
    clip: tuple[float, float] | None = None
    amplitude: Parameter | None = None  # for "family"

    def draw(self, rng: np.random.Generator, drawn: dict[str, Any]) -> Any:
        """One Monte Carlo value (``drawn``: the values drawn before, for ``same_as``)."""
        k, a = self.kind, self.args
        if k == "fixed":
            return a
        if k == "same_as":
            return drawn[a]
        if k == "uniform":
            v = float(rng.uniform(a[0], a[1]))
        elif k == "loguniform":
            v = float(math.exp(rng.uniform(math.log(a[0]), math.log(a[1]))))
        elif k == "normal":
            v = float(rng.normal(a[0], a[1]))
        elif k == "integers":
            return int(rng.integers(a[0], a[1], endpoint=True))
        elif k in ("choice", "values"):
            return a[int(rng.integers(len(a)))]
        elif k == "family":
            family = a[int(rng.integers(len(a)))]
            amp = None if self.amplitude is None else self.amplitude.draw(rng, drawn)
            return _family_value(family, amp)
        else:  # pragma: no cover - validated
            raise ConfigError(self.key, f"one of {_DISTRIBUTIONS}", k)
        if self.clip is not None:
            v = min(max(v, self.clip[0]), self.clip[1])
        return v

    def grid(self) -> list[Any]:
        """The values of a grid axis."""
        if self.kind == "fixed":
            return [self.args]
        if self.kind in ("values", "choice"):
            return list(self.args)
        if self.kind == "integers":
            return list(range(self.args[0], self.args[1] + 1))
        if self.kind == "family":
            amps = [None] if self.amplitude is None else self.amplitude.grid()
            return [_family_value(f, a) for f in self.args for a in amps]
        raise ConfigError(self.key, "a list of values (values = [...]) in a grid sweep",
                          self.kind)


def _family_value(family: str, amplitude) -> Any:
    if family == "none" or amplitude is None:
        return family
    return {"kind": family, FAMILY_AMPLITUDE[family]: amplitude}


@dataclass(frozen=True)
class Condition:
    """``metric op value`` or ``finite(metric)`` of a success criterion."""

    text: str
    metric: str
    op: str
    value: Any = None

    def holds(self, row: dict[str, Any]) -> bool:
        v = row.get(self.metric)
        if self.op == "finite":
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        if v is None:
            return False
        try:
            return bool({"<": v < self.value, "<=": v <= self.value, ">": v > self.value,
                         ">=": v >= self.value, "==": v == self.value,
                         "!=": v != self.value}[self.op])
        except TypeError:
            return False


def parse_condition(text: str) -> Condition:
    """A success condition: ``"swingup_time_s < 8"``, ``"stop_reason == 'duration reached'"``,
    ``"finite(swingup_time_s)"``."""
    m = _FINITE.match(text)
    if m:
        return Condition(text, m.group(1), "finite")
    m = _CONDITION.match(text) if isinstance(text, str) else None
    if not m:
        raise ConfigError("success", "'metric op value' (op one of < <= > >= == !=) or "
                          "'finite(metric)'", text)
    raw = m.group(3)
    if raw.startswith("'") and raw.endswith("'"):
        raw = '"' + raw[1:-1] + '"'
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        raise ConfigError("success", "a number, inf, true/false or a quoted string after the "
                          "operator", text) from None
    return Condition(text, m.group(1), m.group(2), value)


#: Success when a spec has none: the run finished its horizon without an error.
DEFAULT_SUCCESS = ("stop_reason == 'duration reached'",)


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec (see the module docstring and ``docs/sweeps.md``)."""

    scenario: str
    name: str
    seed: int
    mode: str
    samples: int
    repeats: int
    duration_s: float | None
    parameters: tuple[Parameter, ...]
    controllers: tuple[tuple[str, tuple[str, ...]], ...]
    success: tuple[Condition, ...]
    batch_size: int
    engine: str
    plots: tuple[str, ...] = ()
    source: dict = field(default_factory=dict, compare=False)

    def fingerprint(self) -> str:
        """Hash of what decides the runs (not success, plots, batch size or engine, which do
        not change any run's result)."""
        keys = ("scenario", "seed", "mode", "samples", "repeats", "duration_s", "parameters",
                "controllers")
        data = {k: self.source.get(k) for k in keys}
        return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()
                              ).hexdigest()[:16]


def load_spec(path_or_dict: str | Path | dict) -> SweepSpec:
    """Read and validate a sweep spec (a TOML file or the same content as a dict)."""
    if isinstance(path_or_dict, dict):
        data = dict(path_or_dict)
        where = "spec"
    else:
        path = Path(path_or_dict)
        data = read_toml(path, "sweep spec")
        where = str(path)
        data.setdefault("name", path.stem)
    known = {"scenario", "name", "seed", "mode", "samples", "repeats", "duration_s",
             "parameters", "controllers", "success", "batch_size", "engine", "plots",
             "description"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{where}: {unknown[0]}", f"a sweep key ({', '.join(sorted(known))})",
                          data[unknown[0]])
    if "scenario" not in data:
        raise ConfigError(f"{where}: scenario", "a built-in scenario name or a scenario file",
                          None)
    from ftsmc.experiment import scenarios

    scenarios.load_scenario(data["scenario"])  # fails early on a bad name
    mode = data.get("mode", "monte-carlo")
    if mode not in MODES:
        raise ConfigError("mode", f"one of {MODES}", mode)
    seed = _int("seed", data.get("seed", 0), 0)
    samples = _int("samples", data.get("samples", 1 if mode == "grid" else 10), 1)
    repeats = _int("repeats", data.get("repeats", 1), 1)
    batch_size = _int("batch_size", data.get("batch_size", 64), 1)
    duration = data.get("duration_s")
    if duration is not None and not (isinstance(duration, (int, float))
                                     and math.isfinite(duration) and duration > 0):
        raise ConfigError("duration_s", "0 < duration_s < inf [s]", duration)
    engine = data.get("engine", "auto")
    if engine not in ENGINES:
        raise ConfigError("engine", f"one of {ENGINES}", engine)
    params = tuple(_parameter(k, v) for k, v in dict(data.get("parameters", {})).items())
    seen = set()
    for p in params:
        if p.kind == "same_as" and p.args not in seen:
            raise ConfigError(f"parameters.{p.key}.same_as", "a parameter listed before it",
                              p.args)
        seen.add(p.key)
        if mode == "grid" and p.kind not in ("same_as", "fixed"):
            p.grid()  # raises for continuous distributions
    controllers = _controllers(data.get("controllers"))
    success_cfg = data.get("success", {})
    if isinstance(success_cfg, list):
        success_cfg = {"all": success_cfg}
    if not isinstance(success_cfg, dict) or set(success_cfg) - {"all"}:
        raise ConfigError("success", "a table with all = [conditions]", success_cfg)
    success = tuple(parse_condition(c) for c in success_cfg.get("all", DEFAULT_SUCCESS))
    plots = tuple(data.get("plots", ()))
    source = {k: data.get(k) for k in known}
    source["parameters"] = dict(data.get("parameters", {}))
    return SweepSpec(data["scenario"], str(data.get("name", "sweep")), seed, mode, samples,
                     repeats, None if duration is None else float(duration), params,
                     controllers, success, batch_size, engine, plots, source)


def _int(name: str, v, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ConfigError(name, f"an integer >= {lo}", v)
    return v


def _pair(key: str, kind: str, a, positive=False) -> tuple[float, float]:
    if not (isinstance(a, list) and len(a) == 2 and all(isinstance(x, (int, float))
                                                         and not isinstance(x, bool)
                                                         and math.isfinite(x) for x in a)):
        raise ConfigError(f"parameters.{key}.{kind}", "[low, high], two finite numbers", a)
    if kind in ("uniform", "loguniform", "integers") and not a[0] <= a[1]:
        raise ConfigError(f"parameters.{key}.{kind}", "low <= high", a)
    if kind == "normal" and not a[1] >= 0:
        raise ConfigError(f"parameters.{key}.normal", "[mean, std] with std >= 0", a)
    if positive and not a[0] > 0:
        raise ConfigError(f"parameters.{key}.{kind}", "0 < low", a)
    return (a[0], a[1])


def _parameter(key: str, value) -> Parameter:
    from ftsmc.experiment.scenarios import _KEYS

    if key.split(".")[0] not in _KEYS:
        raise ConfigError(f"parameters.{key}", f"a key under one of {', '.join(_KEYS)}", key)
    if not isinstance(value, dict):
        return Parameter(key, "fixed", value)
    kinds = [k for k in value if k in _DISTRIBUTIONS]
    if len(kinds) != 1 or set(value) - set(_DISTRIBUTIONS) - {"clip", "amplitude"}:
        # a plain table value (e.g. a disturbance spec) is a fixed value
        if not kinds:
            return Parameter(key, "fixed", value)
        raise ConfigError(f"parameters.{key}", f"one of {', '.join(_DISTRIBUTIONS)} (with "
                          "clip for normal, amplitude for family)", value)
    kind = kinds[0]
    a = value[kind]
    clip = None
    if "clip" in value:
        clip = _pair(key, "clip", value["clip"])
    if kind in ("uniform", "normal"):
        a = _pair(key, kind, a)
    elif kind == "loguniform":
        a = _pair(key, kind, a, positive=True)
    elif kind == "integers":
        if not (isinstance(a, list) and len(a) == 2 and all(isinstance(x, int)
                                                             and not isinstance(x, bool)
                                                             for x in a) and a[0] <= a[1]):
            raise ConfigError(f"parameters.{key}.integers", "[low, high], integers, low <= high",
                              a)
        a = (a[0], a[1])
    elif kind in ("choice", "values"):
        if not isinstance(a, list) or not a:
            raise ConfigError(f"parameters.{key}.{kind}", "a non-empty list of values", a)
        a = tuple(a)
    elif kind == "same_as":
        if not isinstance(a, str):
            raise ConfigError(f"parameters.{key}.same_as", "the key of another parameter", a)
    elif kind == "family":
        if not isinstance(a, list) or not a or any(f not in (*FAMILY_AMPLITUDE, "none")
                                                   for f in a):
            raise ConfigError(f"parameters.{key}.family", "a list of disturbance families "
                              f"({', '.join((*FAMILY_AMPLITUDE, 'none'))})", a)
        amp = value.get("amplitude")
        amplitude = None if amp is None else _parameter(f"{key}.amplitude", amp) \
            if isinstance(amp, dict) else Parameter(f"{key}.amplitude", "fixed", amp)
        return Parameter(key, kind, tuple(a), None, amplitude)
    return Parameter(key, kind, a, clip)


def _controllers(cfg) -> tuple[tuple[str, tuple[str, ...]], ...]:
    if cfg is None:
        return (("scenario", ()),)
    if not isinstance(cfg, dict) or not cfg:
        raise ConfigError("controllers", "a table: label = {key = value, ...}", cfg)
    out = []
    for label, sets in cfg.items():
        if not re.fullmatch(r"[A-Za-z0-9_.+-]+", label):
            raise ConfigError(f"controllers.{label}", "a label of letters, digits, _ . + -",
                              label)
        if not isinstance(sets, dict):
            raise ConfigError(f"controllers.{label}", "a table of scenario overrides", sets)
        out.append((label, tuple(f"{k}={toml_value(v)}" for k, v in _flatten(sets))))
    return tuple(out)


def _flatten(table: dict, prefix: str = "") -> Iterable[tuple[str, Any]]:
    for k, v in table.items():
        key = f"{prefix}{k}"
        # A dotted key names a scenario path; a nested table without "kind" is a path too.
        if isinstance(v, dict) and "kind" not in v:
            yield from _flatten(v, key + ".")
        else:
            yield key, v


# -- runs -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: everything a worker needs, and nothing that depends on others."""

    index: int
    run_id: str
    sample: int
    controller: str
    seed: int
    params: tuple[tuple[str, Any], ...]
    overrides: tuple[str, ...]


def run_seed(spec_seed: int, sample: int) -> int:
    """The seed of sample ``sample``: ``SeedSequence(spec_seed, spawn_key=(sample,))``'s first
    32-bit word (a valid ``--seed``)."""
    ss = np.random.SeedSequence(spec_seed, spawn_key=(sample,))
    return int(ss.generate_state(1, np.uint32)[0])


def _draws(spec: SweepSpec, sample: int) -> dict[str, Any]:
    if spec.mode == "grid":
        axes = [p for p in spec.parameters if p.kind not in ("same_as",)]
        point = sample // spec.repeats
        values: dict[str, Any] = {}
        combo = _grid_point([p.grid() for p in axes], point)
        for p, v in zip(axes, combo, strict=True):
            values[p.key] = v
        out = {}
        for p in spec.parameters:
            out[p.key] = values[p.key] if p.kind != "same_as" else out[p.args]
        return out
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(sample, 1)))
    drawn: dict[str, Any] = {}
    for p in spec.parameters:
        drawn[p.key] = p.draw(rng, drawn)
    return drawn


def _grid_point(axes: list[list[Any]], index: int) -> tuple:
    out = []
    for values in reversed(axes):
        index, j = divmod(index, len(values))
        out.append(values[j])
    return tuple(reversed(out))


def n_samples(spec: SweepSpec) -> int:
    """Samples of the study (each is run once per controller)."""
    if spec.mode == "grid":
        points = 1
        for p in spec.parameters:
            if p.kind != "same_as":
                points *= len(p.grid())
        return points * spec.repeats
    return spec.samples


def plan_runs(spec: SweepSpec) -> list[RunSpec]:
    """Every run of the study, in order: sample by sample, each under every controller (paired:
    the same draws and seed for every controller)."""
    runs = []
    width = max(5, len(str(n_samples(spec) - 1)))
    for sample in range(n_samples(spec)):
        values = _draws(spec, sample)
        seed = run_seed(spec.seed, sample)
        param_sets = tuple(f"{k}={toml_value(v)}" for k, v in values.items())
        columns = list(values.items())
        for p in spec.parameters:
            if p.kind == "family":
                family, amplitude = _family_columns(values[p.key])
                columns += [(f"{p.key}.family", family), (f"{p.key}.amplitude", amplitude)]
        for label, ctrl_sets in spec.controllers:
            runs.append(RunSpec(len(runs), f"{sample:0{width}d}-{label}", sample, label, seed,
                                tuple(columns), ctrl_sets + param_sets))
    return runs


def _family_columns(value) -> tuple[str, float]:
    """``(family, amplitude)`` of a drawn disturbance (``"none"`` has amplitude 0)."""
    if isinstance(value, dict):
        kind = value["kind"]
        return kind, float(value.get(FAMILY_AMPLITUDE.get(kind, "amplitude"), 0.0))
    return str(value), 0.0


def parameter_columns(spec: SweepSpec) -> list[str]:
    """The table's parameter columns: each varied key, and for a disturbance family its
    ``.family`` and ``.amplitude``."""
    out = []
    for p in spec.parameters:
        out.append(p.key)
        if p.kind == "family":
            out += [f"{p.key}.family", f"{p.key}.amplitude"]
    return out


def command_line(spec: SweepSpec, run: RunSpec) -> str:
    """The ``ftsmc run`` command that reproduces ``run``."""
    args = ["ftsmc", "run", spec.scenario, "--seed", str(run.seed)]
    if spec.duration_s is not None:
        args += ["--duration", repr(spec.duration_s)]
    for item in run.overrides:
        args += ["--set", item]
    return shlex.join(args)


def run_task(task: dict) -> list[dict[str, Any]]:
    """Run one task (picklable: module-level, plain data in and out): build every run of it,
    run them (batched where the batch engine applies) and return one row each."""
    from ftsmc.experiment import scenarios
    from ftsmc.experiment.batch_runner import BatchOutcome, run_many, run_single

    base = scenarios.load_scenario(task["scenario"])
    builts, outcomes, slots = [], {}, []
    for i, run in enumerate(task["runs"]):
        try:
            config = scenarios.apply_overrides(base, list(run["overrides"]))
            builts.append(scenarios.build(config, duration_s=task["duration_s"],
                                          seed=run["seed"]))
            slots.append(i)
        except Exception as exc:  # noqa: BLE001 - a run that cannot be built is a failed run
            outcomes[i] = (BatchOutcome(error=f"{type(exc).__name__}: {exc}"), "scalar")
    engine = task["engine"]
    if engine == "scalar":
        results = [(run_single(b), "scalar") for b in builts]
    else:
        from ftsmc.experiment.batch_runner import batch_key

        ran = run_many(builts, nthread=task.get("nthread", 0))
        results = [(o, "batch" if batch_key(b) is not None else "scalar")
                   for o, b in zip(ran, builts, strict=True)]
    for i, r in zip(slots, results, strict=True):
        outcomes[i] = r
    rows = []
    for i, run in enumerate(task["runs"]):
        outcome, used = outcomes[i]
        row = {"run_id": run["run_id"], "sample": run["sample"], "controller": run["controller"],
               "seed": run["seed"], "engine": used, "error": outcome.error or ""}
        for k, v in run["params"]:
            row[k] = v
        for k, v in outcome.summary.items():
            if k in _NOT_RESULTS:
                continue
            if isinstance(v, dict):
                for kk, vv in v.items():
                    row[f"{k}.{kk}"] = vv
            else:
                row[k] = v
        row["overrides"] = list(run["overrides"])
        row["command"] = run["command"]
        rows.append(row)
    return rows


def _tasks(spec: SweepSpec, runs: Sequence[RunSpec], nthread: int) -> list[dict]:
    """Tasks of up to ``batch_size`` runs of one controller (runs of one controller share a
    batch); the partition depends on the spec and the runs to do only."""
    tasks = []
    chunks = []
    for label, _ in spec.controllers:
        mine = [r for r in runs if r.controller == label]
        chunks += [mine[i:i + spec.batch_size] for i in range(0, len(mine), spec.batch_size)]
    for chunk in chunks:
        tasks.append({
            "scenario": spec.scenario, "duration_s": spec.duration_s, "engine": spec.engine,
            "nthread": nthread,
            "runs": [{"run_id": r.run_id, "sample": r.sample, "controller": r.controller,
                      "seed": r.seed, "params": list(r.params), "overrides": list(r.overrides),
                      "command": command_line(spec, r)} for r in chunk]})
    return tasks


# -- results --------------------------------------------------------------------------------


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(type(v).__name__)


def read_log(path: Path) -> list[dict]:
    """Rows of ``results.jsonl``; a last line cut off by an interruption is dropped (and the file
    truncated to its last complete row)."""
    if not path.exists():
        return []
    rows, good = [], 0
    with path.open("rb") as fh:
        for line in fh:
            if not line.endswith(b"\n"):
                break
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                break
            good += len(line)
    if good != path.stat().st_size:
        with path.open("r+b") as fh:
            fh.truncate(good)
    return rows


def evaluate_success(spec: SweepSpec, row: dict) -> bool:
    """All of the spec's success conditions hold (a run with an error never succeeds)."""
    if row.get("error"):
        return False
    return all(c.holds(row) for c in spec.success)


def _columns(spec: SweepSpec, rows: Sequence[dict]) -> list[str]:
    params = parameter_columns(spec)
    seen = set(HEAD) | set(params) | set(TAIL)
    metrics = []
    for row in rows:
        for k in row:
            if k not in seen:
                seen.add(k)
                metrics.append(k)
    return [*HEAD, *params, *metrics, *TAIL]


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return toml_value(v)
    if isinstance(v, (list, dict)):
        return json.dumps(v) if isinstance(v, list) else toml_value(v)
    return str(v)


def write_table(path: Path, columns: Sequence[str], rows: Sequence[dict]) -> None:
    """CSV, one row per run; floats as ``repr`` (they read back exactly), inf/nan as TOML."""
    import csv

    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_cell(row.get(c)) for c in columns])


def read_table(path: Path) -> list[dict[str, str]]:
    """``results.csv`` back as dicts of strings (see :func:`column` for numbers)."""
    import csv

    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def column(rows: Sequence[dict], name: str) -> np.ndarray:
    """A numeric column of a table read by :func:`read_table` (empty cells -> nan)."""
    out = []
    for row in rows:
        v = row.get(name, "")
        try:
            out.append(float(v) if v != "" else math.nan)
        except ValueError:
            out.append(math.nan)
    return np.array(out, dtype=float)


def numeric_metrics(rows: Sequence[dict], columns: Sequence[str], spec: SweepSpec) -> list[str]:
    """Metric columns that hold numbers (not parameters, ids or text)."""
    skip = set(HEAD) | set(TAIL) | set(parameter_columns(spec))
    out = []
    for c in columns:
        if c in skip:
            continue
        values = [r.get(c) for r in rows if r.get(c) not in (None, "")]
        if values and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                          for v in values):
            out.append(c)
    return out


def summarise_rows(spec: SweepSpec, rows: Sequence[dict], columns: Sequence[str]
                   ) -> dict[str, Any]:
    """Per controller: runs, successes, success rate, errors, and for every numeric metric
    ``median = np.nanmedian`` and ``p95 = np.nanpercentile(.., 95, method="higher")`` over its
    rows (inf kept,
    nan -- a metric a run did not produce -- left out), with ``n`` the finite-or-inf count.
    ``method="higher"`` makes p95 a value some run had, never an interpolation between a finite
    value and inf (or two infs, which would give nan)."""
    metrics = numeric_metrics(rows, columns, spec)
    out: dict[str, Any] = {"spec": spec.name, "scenario": spec.scenario, "runs": len(rows),
                           "controllers": {}}
    for label, _ in spec.controllers:
        mine = [r for r in rows if r["controller"] == label]
        if not mine:
            continue
        ok = sum(bool(r["success"]) for r in mine)
        block: dict[str, Any] = {"runs": len(mine), "successes": ok,
                                 "success_rate": ok / len(mine),
                                 "errors": sum(bool(r.get("error")) for r in mine),
                                 "metrics": {}}
        for m in metrics:
            values = np.array([_num(r.get(m)) for r in mine], dtype=float)
            present = ~np.isnan(values)
            if not present.any():
                continue
            with np.errstate(invalid="ignore"):
                block["metrics"][m] = {"median": float(np.nanmedian(values)),
                                       "p95": float(np.nanpercentile(values, 95,
                                                                     method="higher")),
                                       "n": int(present.sum())}
        out["controllers"][label] = block
    return out


def _num(v) -> float:
    if v is None or v == "" or isinstance(v, bool):
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def format_summary(summary: dict) -> str:
    """The summary as a text table (success rate, then median/p95 of the main metrics)."""
    lines = [f"sweep {summary['spec']} on {summary['scenario']}: {summary['runs']} runs"]
    for label, block in summary["controllers"].items():
        lines.append(f"  {label}: success {block['successes']}/{block['runs']} "
                     f"({100 * block['success_rate']:.1f} %), errors {block['errors']}")
        for m, st in block["metrics"].items():
            if m in _MAIN_METRICS:
                lines.append(f"    {m:<28} median {st['median']:<12.6g} p95 {st['p95']:.6g}")
    return "\n".join(lines)


_MAIN_METRICS = ("iae_e1", "itae_e1", "isv", "max_abs_u", "chattering_tv_per_s",
                 "swingup_time_s", "settling_time", "max_abs_x_m", "rail_margin_m")


def write_summary(out: Path, summary: dict) -> None:
    import csv

    (out / "summary.json").write_text(json.dumps(jsonable(summary), indent=2) + "\n")
    with (out / "summary.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["controller", "runs", "success_rate", "metric", "median", "p95", "n"])
        for label, block in summary["controllers"].items():
            for m, st in block["metrics"].items():
                w.writerow([label, block["runs"], toml_value(block["success_rate"]), m,
                            toml_value(st["median"]), toml_value(st["p95"]), st["n"]])


# -- plots ----------------------------------------------------------------------------------


def plot_results(out: Path, spec: SweepSpec, rows: Sequence[dict], columns: Sequence[str]
                 ) -> list[Path]:
    """``distributions.png`` (histograms of the main metrics per controller) and
    ``success.png`` (success rate over each varied numeric parameter, per controller; with two
    or more, ``success_map.png`` scatters the first two coloured by success)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    labels = [c for c, _ in spec.controllers]
    metrics = list(spec.plots) or [m for m in _MAIN_METRICS
                                   if m in numeric_metrics(rows, columns, spec)]
    metrics = metrics[:6]
    if metrics:
        ncols = min(3, len(metrics))
        nrows = math.ceil(len(metrics) / ncols)
        fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.2 * nrows), squeeze=False)
        for ax, m in zip(axes.flat, metrics, strict=False):
            for label in labels:
                v = np.array([_num(r.get(m)) for r in rows if r["controller"] == label])
                v = v[np.isfinite(v)]
                if v.size:
                    ax.hist(v, bins=min(30, max(5, v.size // 3)), alpha=0.5, label=label)
            ax.set_title(m, fontsize=9)
            ax.set_ylabel("runs")
        paths.append(_finish_grid(fig, axes, len(metrics),
                                  f"{spec.name}: metric distributions (finite values)",
                                  out / "distributions.png"))

    keys = [p.key for p in spec.parameters if p.kind != "same_as"]
    keys += [f"{p.key}.amplitude" for p in spec.parameters if p.kind == "family"]
    numeric = [k for k in keys if all(isinstance(r.get(k), (int, float))
                                      and not isinstance(r.get(k), bool) for r in rows)]
    if numeric:
        ncols = min(3, len(numeric))
        nrows = math.ceil(len(numeric) / ncols)
        fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.0 * nrows), squeeze=False)
        for ax, key in zip(axes.flat, numeric, strict=False):
            for label in labels:
                mine = [r for r in rows if r["controller"] == label]
                x = np.array([float(r[key]) for r in mine])
                ok = np.array([bool(r["success"]) for r in mine], dtype=float)
                centres, rates = _binned_rate(x, ok)
                ax.plot(centres, rates, marker="o", label=label)
            ax.set_ylim(-0.05, 1.05)
            ax.set_xlabel(key, fontsize=8)
            ax.set_ylabel("success rate")
        paths.append(_finish_grid(fig, axes, len(numeric),
                                  f"{spec.name}: success over the parameter space",
                                  out / "success.png"))
    if len(numeric) >= 2:
        kx, ky = numeric[:2]
        fig, axes = plt.subplots(1, len(labels), figsize=(4.2 * len(labels), 3.6),
                                 squeeze=False)
        for ax, label in zip(axes.flat, labels, strict=True):
            mine = [r for r in rows if r["controller"] == label]
            ok = np.array([bool(r["success"]) for r in mine])
            x = np.array([float(r[kx]) for r in mine])
            y = np.array([float(r[ky]) for r in mine])
            ax.scatter(x[ok], y[ok], s=14, c="tab:green", label="success")
            ax.scatter(x[~ok], y[~ok], s=14, c="tab:red", marker="x", label="failure")
            ax.set_xlabel(kx, fontsize=8)
            ax.set_ylabel(ky, fontsize=8)
            ax.set_title(label, fontsize=9)
        axes.flat[0].legend(fontsize=8)
        fig.tight_layout()
        paths.append(out / "success_map.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def _finish_grid(fig, axes, used: int, title: str, path: Path) -> Path:
    """Hide the unused panels of a figure grid, add the legend and title, save and close it."""
    import matplotlib.pyplot as plt

    for ax in list(axes.flat)[used:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _binned_rate(x: np.ndarray, ok: np.ndarray, bins: int = 8):
    values = np.unique(x)
    if values.size <= bins:
        return values, np.array([ok[x == v].mean() for v in values])
    edges = np.quantile(x, np.linspace(0, 1, bins + 1))
    edges = np.unique(edges)
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    centres, rates = [], []
    for j in range(len(edges) - 1):
        sel = idx == j
        if sel.any():
            centres.append(float(x[sel].mean()))
            rates.append(float(ok[sel].mean()))
    return np.array(centres), np.array(rates)


# -- the sweep ------------------------------------------------------------------------------


@dataclass
class SweepResult:
    """What :func:`run_sweep` did and wrote."""

    out: Path
    executed: int
    skipped: int
    rows: list[dict]
    columns: list[str]
    summary: dict
    plots: list[Path]


def run_sweep(spec: SweepSpec, out: str | Path, *, executor: str = "process",
              workers: int | None = None, address: str | None = None, progress: bool = True,
              fresh: bool = False, plots: bool = True, max_runs: int | None = None
              ) -> SweepResult:
    """Run (or resume) the sweep ``spec`` into the folder ``out``.

    Parameters
    ----------
    executor, workers, address : see :func:`ftsmc.experiment.executors.make_executor`.
    progress : a tqdm bar over the runs.
    fresh : discard rows a previous sweep left in ``out`` (else they are kept and skipped).
    plots : write the PNG plots.
    max_runs : stop after this many new runs (tasks are still whole; for tests and trials).
    """
    from ftsmc.experiment.executors import default_workers, make_executor

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    log = out / "results.jsonl"
    meta = out / "sweep.json"
    fingerprint = spec.fingerprint()
    if fresh and log.exists():
        log.unlink()
    if log.exists() and meta.exists():
        stored = json.loads(meta.read_text()).get("fingerprint")
        if stored != fingerprint:
            raise ConfigError(f"{out}", f"a folder of this sweep (fingerprint {fingerprint}); "
                              "use --fresh or another --out", stored)
    meta.write_text(json.dumps({"fingerprint": fingerprint, "spec": jsonable(spec.source)},
                               indent=2, default=str) + "\n")
    runs = plan_runs(spec)
    done_rows = read_log(log)
    done = {r["run_id"] for r in done_rows}
    todo = [r for r in runs if r.run_id not in done]
    if max_runs is not None:
        todo = todo[:max_runs]
    n_workers = 1 if executor == "serial" else (workers or default_workers())
    # Threads of each batch: the CPUs a worker has to itself (results do not depend on it).
    nthread = max(1, default_workers() // n_workers)
    tasks = _tasks(spec, todo, nthread)
    executed = 0
    bar = None
    if progress and tasks:
        from tqdm import tqdm

        planned = {r.run_id for r in runs}
        bar = tqdm(total=len(runs), initial=len(done & planned), unit="run", desc=spec.name,
                   file=sys.stderr)
    if tasks:
        with make_executor(executor, workers, address) as ex, log.open("a") as fh:
            for _, rows in ex.imap_unordered(run_task, tasks):
                for row in rows:
                    fh.write(json.dumps(row, default=_json_default) + "\n")
                fh.flush()
                executed += len(rows)
                if bar is not None:
                    bar.update(len(rows))
    if bar is not None:
        bar.close()
    order = {r.run_id: r.index for r in runs}
    by_id = {r["run_id"]: r for r in read_log(log)}
    rows = sorted((r for r in by_id.values() if r["run_id"] in order),
                  key=lambda r: order[r["run_id"]])
    for row in rows:
        row["success"] = evaluate_success(spec, row)
    columns = _columns(spec, rows)
    write_table(out / "results.csv", columns, rows)
    if _has_pyarrow():
        _write_parquet(out / "results.parquet", columns, rows)
    summary = summarise_rows(spec, rows, columns)
    summary["complete"] = len(rows) == len(runs)
    write_summary(out, summary)
    paths = plot_results(out, spec, rows, columns) if plots and rows else []
    return SweepResult(out, executed, len(runs) - len(todo), rows, columns, summary, paths)


def _has_pyarrow() -> bool:
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    return True


def _write_parquet(path: Path, columns: Sequence[str], rows: Sequence[dict]) -> None:
    """The table as Parquet (numbers typed, everything else as text)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = {}
    for c in columns:
        values = [r.get(c) for r in rows]
        if all(isinstance(v, bool) for v in values if v is not None):
            data[c] = pa.array(values, type=pa.bool_())
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values
                 if v is not None) and any(v is not None for v in values):
            data[c] = pa.array([math.nan if v is None else float(v) for v in values],
                               type=pa.float64())
        else:
            data[c] = pa.array([_cell(v) for v in values], type=pa.string())
    pq.write_table(pa.table(data), path)


# -- CLI ------------------------------------------------------------------------------------


def _sweep_command(args) -> int:
    spec = load_spec(args.spec)
    out = Path(args.out or f"sweeps/{spec.name}")
    t0 = time.perf_counter()
    result = run_sweep(spec, out, executor=args.executor, workers=args.workers,
                       address=args.address, progress=not args.no_progress, fresh=args.fresh,
                       plots=not args.no_plots)
    print(format_summary(result.summary))
    print(f"ran {result.executed} runs, skipped {result.skipped} already done, "
          f"{time.perf_counter() - t0:.1f} s")
    print(f"results: {out / 'results.csv'}")
    print(f"summary: {out / 'summary.csv'}")
    for p in result.plots:
        print(f"plot:    {p}")
    return 0


def add_executor_arguments(parser) -> None:
    """``--executor``, ``--workers``, ``--address`` (shared by sweep and tune)."""
    from ftsmc.experiment.executors import EXECUTORS

    parser.add_argument("--executor", choices=EXECUTORS, default="process",
                        help="where runs go (default: a local process pool)")
    parser.add_argument("--workers", type=int, help="worker processes / local Ray CPUs "
                        "(default: one per CPU)")
    parser.add_argument("--address", help="Ray cluster address (with --executor ray), e.g. "
                        "auto or ray://host:10001")


def register(subparsers) -> None:
    """Add ``ftsmc sweep`` to the CLI (see ``EXTENSIONS`` in :mod:`ftsmc.cli.main`)."""
    p = subparsers.add_parser("sweep", help="Monte Carlo / grid study of a scenario from a spec",
                              description=__doc__.splitlines()[0])
    p.add_argument("spec", help="sweep spec (TOML), see docs/sweeps.md")
    p.add_argument("--out", help="output folder (default sweeps/<spec name>); a sweep resumes "
                   "there")
    add_executor_arguments(p)
    p.add_argument("--fresh", action="store_true", help="discard finished runs in --out")
    p.add_argument("--no-plots", action="store_true", help="no PNG plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_sweep_command)

