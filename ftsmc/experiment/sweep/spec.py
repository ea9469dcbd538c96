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

from ftsmc.distributions import FAMILY_AMPLITUDE, Parameter, parse_parameter  # noqa: F401 (re-exported)
from ftsmc.errors import ConfigError
from ftsmc.experiment.fileio import read_toml

MODES = ("monte-carlo", "grid")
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
