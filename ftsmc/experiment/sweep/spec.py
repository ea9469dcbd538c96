"""Sweep specs: the TOML format of ``ftsmc sweep`` (``docs/sweeps.md``), validated into a
:class:`SweepSpec` of :class:`Parameter` s (how each varied scenario key is drawn) and success
:class:`Condition` s, and the TOML writer that turns drawn values into ``--set`` overrides."""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ftsmc.distributions import (  # noqa: F401 (re-exported)
    FAMILY_AMPLITUDE,
    Parameter,
    family_value,
    parse_parameter,
)
from ftsmc.errors import ConfigError
from ftsmc.experiment.fileio import parse_toml, read_toml

MODES = ("monte-carlo", "grid")
#: Most runs one sweep may plan (samples or grid points x repeats x controllers): a sweep is
#: planned in memory before it starts, and 100,000 runs of 2 s are a day of this project's
#: largest study anyway.
MAX_RUNS = 100_000
#: Most runs of one task (one batch of the batch engine).
MAX_BATCH_SIZE = 10_000
ENGINES = ("auto", "scalar")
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
    if not isinstance(text, str):
        raise ConfigError("success", "'metric op value' (op one of < <= > >= == !=) or "
                          "'finite(metric)'", text)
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
        value = parse_toml(f"v = {raw}")["v"]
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
        data.setdefault("name", file_name(path.stem))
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

    base = scenarios.load_scenario(data["scenario"])  # fails early on a bad name
    name = spec_name(data.get("name", "sweep"))
    mode = data.get("mode", "monte-carlo")
    if mode not in MODES:
        raise ConfigError("mode", f"one of {MODES}", mode)
    seed = _int("seed", data.get("seed", 0), 0, 2**63 - 1)
    samples = _int("samples", data.get("samples", 1 if mode == "grid" else 10), 1, MAX_RUNS)
    repeats = _int("repeats", data.get("repeats", 1), 1, MAX_RUNS)
    batch_size = _int("batch_size", data.get("batch_size", 64), 1, MAX_BATCH_SIZE)
    _text("description", data.get("description", ""))
    duration = data.get("duration_s")
    if duration is not None and not (isinstance(duration, (int, float))
                                     and math.isfinite(duration) and duration > 0):
        raise ConfigError("duration_s", "0 < duration_s < inf [s]", duration)
    engine = data.get("engine", "auto")
    if engine not in ENGINES:
        raise ConfigError("engine", f"one of {ENGINES}", engine)
    params = tuple(_parameter(k, v) for k, v in as_table("parameters",
                                                       data.get("parameters", {})).items())
    seen = set()
    for p in params:
        if p.kind == "same_as" and p.args not in seen:
            raise ConfigError(f"parameters.{p.key}.same_as", "a parameter listed before it",
                              p.args)
        seen.add(p.key)
        if mode == "grid" and p.kind not in ("same_as", "fixed"):
            axis_length(p)  # raises for continuous distributions
    controllers = _controllers(data.get("controllers"))
    _check_size(mode, samples, repeats, params, controllers)
    check_values(base, params, controllers)
    success = parse_success(data.get("success", {}))
    plots = tuple(_strings("plots", data.get("plots", []), "metric names"))
    source = {k: data.get(k) for k in known}
    source["parameters"] = dict(data.get("parameters", {}))
    return SweepSpec(data["scenario"], name, seed, mode, samples,
                     repeats, None if duration is None else float(duration), params,
                     controllers, success, batch_size, engine, plots, source)


def _int(name: str, v, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ConfigError(name, f"an integer, {lo} <= {name} <= {hi:,}", v)
    return v


def file_name(stem: str) -> str:
    """A spec file's stem as a default name: ASCII letters, digits, ``._-`` (others ``_``),
    so ``übung.toml`` runs (as ``_bung``)."""
    name = "".join(c if (c.isascii() and c.isalnum()) or c in "._-" else "_" for c in stem)
    return name.lstrip(".") or "sweep"


def spec_name(value) -> str:
    """A sweep's or tune's ``name``: one safe path component (the scenario schema's ``name``
    check), so ``sweeps/<name>`` stays inside ``sweeps/`` (``../../x`` and ``""`` refused)."""
    from ftsmc.experiment.schema import SCENARIO

    return SCENARIO["name"].check("name", value)


def _text(name: str, value) -> str:
    if not isinstance(value, str):
        raise ConfigError(name, "a string", value)
    return value


def as_table(name: str, value) -> dict:
    if not isinstance(value, dict):
        raise ConfigError(name, "a table", value)
    return dict(value)


def _strings(name: str, value, what: str) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
        raise ConfigError(name, f"a list of {what} (strings)", value)
    return list(value)


def parse_success(cfg) -> tuple[Condition, ...]:
    """``[success]``: ``all = [conditions]`` (or the list itself) as conditions."""
    if isinstance(cfg, list):
        cfg = {"all": cfg}
    if not isinstance(cfg, dict) or set(cfg) - {"all"}:
        raise ConfigError("success", "a table with all = [conditions]", cfg)
    texts = _strings("success.all", cfg.get("all", list(DEFAULT_SUCCESS)), "conditions")
    return tuple(parse_condition(c) for c in texts)


def _extremes(p: Parameter) -> list:
    """Values of ``p`` that bound what it can draw (both ends of a range, every listed value;
    a normal's clip or its mean)."""
    if p.kind in ("uniform", "loguniform", "integers"):
        return list(p.args)
    if p.kind == "normal":
        return list(p.clip) if p.clip is not None else [p.args[0]]
    if p.kind in ("choice", "values"):
        return list(p.args)
    if p.kind == "family":
        amps = [None] if p.amplitude is None else _extremes(p.amplitude)
        return [family_value(f, a) for f in p.args for a in amps]
    if p.kind == "fixed":
        return [p.args]
    return []  # same_as: its parameter's values


def check_values(base: dict, params, controllers) -> None:
    """Every value a sweep can give a scenario key, checked by the scenario schema itself
    (:func:`ftsmc.experiment.schema.check_scenario`) on the sweep's scenario: the same bad
    value gets the same line as ``ftsmc run --set`` would print, before any run starts."""
    from ftsmc.experiment.scenarios import apply_overrides, gains_from_config
    from ftsmc.experiment.schema import check_scenario

    def check(sets: list[str]) -> None:
        config = apply_overrides(base, sets)
        check_scenario(config)
        if any(s.startswith("gains.") for s in sets):  # the gains' coupled bounds too
            gains_from_config(dict(config.get("gains", {})))

    for _label, sets in controllers:
        check(list(sets))
    for p in params:
        for value in _extremes(p):
            check([f"{p.key}={toml_value(value)}"])


def axis_length(p: Parameter) -> int:
    """Values of a grid axis, counted without listing them (``integers = [0, 2e9]``)."""
    if p.kind == "integers":
        return p.args[1] - p.args[0] + 1
    if p.kind == "family":
        return len(p.args) * (1 if p.amplitude is None else axis_length(p.amplitude))
    return len(p.grid())


def _check_size(mode: str, samples: int, repeats: int, params, controllers) -> None:
    """At most :data:`MAX_RUNS` runs, counted before any is planned (a grid's count stops
    growing once it is over the bound: "at least")."""
    points, at_least = samples, ""
    if mode == "grid":
        points = repeats
        for p in params:
            if p.kind != "same_as":
                points *= axis_length(p)
                if points > MAX_RUNS:
                    at_least = "at least "
                    break
    runs = points * len(controllers)
    if runs > MAX_RUNS:
        raise ConfigError("samples" if mode != "grid" else "parameters",
                          f"a sweep of at most {MAX_RUNS:,} runs (samples or grid points x "
                          "repeats x controllers)", f"{at_least}{runs:,} runs")


def _parameter(key: str, value) -> Parameter:
    """One ``parameters`` entry, its key under a scenario key (:func:`ftsmc.distributions.
    parse_parameter` validates the distribution)."""
    from ftsmc.experiment.scenarios import _KEYS

    if key.split(".")[0] not in _KEYS:
        raise ConfigError(f"parameters.{key}", f"a key under one of {', '.join(_KEYS)}", key)
    return parse_parameter(key, value)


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
