"""Scenarios: a plant, a controller with its gains, a reference and a horizon, as plain data.

A scenario is a dict (a TOML file on disk) with these keys; everything but ``plant`` has a default:

=================  ===========================================================================
key                meaning
=================  ===========================================================================
``base``           name of a built-in scenario to start from (files only)
``description``    one line
``plant``          plant name for :func:`ftsmc.envs.make` (``vdp``, ``pendulum``, ``duffing``, ...)
``plant_options``  keyword options of that plant (validated by :func:`ftsmc.envs.make`)
``state_keys``     observation names of ``(x1, x2)``
``duration_s``     horizon [s]
``seed``           integer seed (passed to the plant if it takes one, and to noise disturbances)
``controller``     ``{law = name, u_limit = ..., <options of that controller>}``
``gains``          ``{preset = "vdp"|"pendulum"|"default", <FTSMCGains fields>}``
``nominal``        parameters of the controller's nominal pendulum model (default: the plant's)
``reference``      ``{kind = "sinusoid"|"constant", <options>}``
=================  ===========================================================================

Overrides ``key.sub=value`` (the CLI's ``--set``) are applied to this dict before it is built;
values are parsed as TOML (``3``, ``0.5``, ``"text"``, ``[1, 2]``, ``inf``), else taken as text.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import ftsmc.envs
from ftsmc.controller import Controller
from ftsmc.envs.interface import CartPolePlant
from ftsmc.errors import ConfigError
from ftsmc.experiment.fileio import parse_toml, read_toml
from ftsmc.experiment.schema import SCENARIO, check_scenario
from ftsmc.experiment.user_law import make_user_controller
from ftsmc.factory import make_controller, plant_limits
from ftsmc.gains import FTSMCGains, paper_gains
from ftsmc.models import CartPoleParameters, NominalModel, ReducedPendulumModel
from ftsmc.references import Reference, make_reference
from ftsmc.user_controller import is_user_law
from ftsmc.validation import choice

__all__ = ["BUILTIN_SCENARIOS", "BuiltScenario", "apply_overrides", "build", "gains_from_config",
           "load_scenario"]

#: Top-level keys of a scenario (declared in :mod:`ftsmc.experiment.schema`).
_KEYS = tuple(SCENARIO)

_VDP = {
    "description": "Example 1: Van der Pol circuit (39) tracking 2 sin 5t, paper disturbance",
    "plant": "vdp",
    "plant_options": {"x0": [1.5, 4.0], "disturbance": "paper-vdp"},
    "state_keys": ["x1", "x2"],
    "duration_s": 20.0,
    "seed": 0,
    "controller": {"law": "remark3"},
    "gains": {"preset": "vdp"},
    "reference": {"kind": "sinusoid", "amplitude": 2.0, "omega_rad_s": 5.0},
}
_PENDULUM = {
    "description": "Example 2: reduced pendulum (42) tracking 0.5 sin t, paper disturbance",
    "plant": "pendulum",
    "plant_options": {"theta0": 0.5, "theta_dot0": -1.0, "disturbance": "paper-pendulum"},
    "state_keys": ["theta", "theta_dot"],
    "duration_s": 20.0,
    "seed": 0,
    "controller": {"law": "remark3"},
    "gains": {"preset": "pendulum"},
    "reference": {"kind": "sinusoid", "amplitude": 0.5, "omega_rad_s": 1.0},
}


def _set_path(config: dict, dotted: str, value) -> None:
    parts = dotted.split(".")
    node = config
    for p in parts[:-1]:
        child = node.get(p)
        if not isinstance(child, dict):
            child = {} if child is None else child
            if not isinstance(child, dict):
                raise ConfigError(dotted, f"{p!r} to be a table", child)
            node[p] = child
        node = child
    node[parts[-1]] = value


def _variant(base: dict, description: str, **changes) -> dict:
    out = copy.deepcopy(base)
    out["description"] = description
    for dotted, value in changes.items():
        _set_path(out, dotted.replace("__", "."), value)
    return out


#: name -> scenario dict of every built-in scenario.
BUILTIN_SCENARIOS: dict[str, dict] = {
    "vdp": _VDP,
    "vdp-triangle": _variant(_VDP, "Example 1 with the triangle-wave disturbance",
                             plant_options__disturbance="triangle"),
    "vdp-square": _variant(_VDP, "Example 1 with the square-wave disturbance",
                           plant_options__disturbance="square"),
    "pendulum": _PENDULUM,
    "pendulum-triangle": _variant(_PENDULUM, "Example 2 with the triangle-wave disturbance",
                                  plant_options__disturbance="triangle"),
    "pendulum-square": _variant(_PENDULUM, "Example 2 with the square-wave disturbance",
                                plant_options__disturbance="square"),
    "paper-track": {
        "description": "MuJoCo rig, unlimited rail: the paper's x(0) = [0.5, -1], "
                       "theta_d = 0.5 sin t, cart free (paper note 15)",
        "plant": "mujoco",
        "plant_options": {"theta0": 0.5, "theta_dot0": -1.0, "rail": "unlimited",
                          "force_limit_n": math.inf, "cart_friction_n": 0.0,
                          "cart_damping_ns_m": 0.0, "pivot_damping_nms_rad": 0.0,
                          "disturbance": "paper-pendulum"},
        "state_keys": ["theta", "theta_dot"],
        "duration_s": 20.0,
        "seed": 0,
        "controller": {"law": "remark3"},
        "gains": {"preset": "pendulum"},
        "reference": {"kind": "sinusoid", "amplitude": 0.5, "omega_rad_s": 1.0},
    },
    "duffing": {
        "description": "A plant the paper never uses: forced Duffing oscillator, same law",
        "plant": "duffing",
        "plant_options": {"x0": [1.0, 0.0], "disturbance": "square"},
        "state_keys": ["x1", "x2"],
        "duration_s": 20.0,
        "seed": 0,
        "controller": {"law": "remark3"},
        "gains": {"preset": "default"},
        "reference": {"kind": "sinusoid", "amplitude": 1.0, "omega_rad_s": 2.0},
    },
}


_SWINGUP = {
    "description": "MuJoCo rig: swing up from hanging at rest, catch, balance with FTSMC "
                   "(the main job)",
    "plant": "mujoco",
    # The force limit is the rig's (20 N, its declared default); the controller takes it from
    # the plant.
    "plant_options": {"theta0": math.pi, "rail": "finite"},
    "state_keys": ["theta", "theta_dot"],
    "duration_s": 20.0,
    "seed": 0,
    "controller": {"law": "supervisor", "inner": "remark3"},
    "gains": {"preset": "rig"},
    "reference": {"kind": "constant", "value": 0.0},
    # Success is the pole upright at the end: a run that drops it exits 1 (task failed).
    "task": "upright",
}
BUILTIN_SCENARIOS["swingup"] = _SWINGUP
BUILTIN_SCENARIOS["balance"] = _variant(
    _SWINGUP, "MuJoCo rig: balance from a 0.1 rad lean with FTSMC and cart centering",
    plant_options__theta0=0.1)
# A cosine from theta0 = 0.1 at rest: the cart velocity it demands has zero mean, so the cart
# does not drift (a sine from rest would demand a mean velocity of 0.42 m/s).
BUILTIN_SCENARIOS["track"] = _variant(
    _SWINGUP, "MuJoCo rig: track a feasible theta_d = 0.1 cos(pi t) on the finite rail with "
    "cart centering", plant_options__theta0=0.1,
    reference={"kind": "sinusoid", "amplitude": 0.1, "omega_rad_s": math.pi,
               "phase_rad": math.pi / 2}, task="none")

# Identification experiment (ftsmc identify): chirp, PRBS and free swing with the pole hanging,
# on a cart-centring loop that keeps the cart off the end stops (ftsmc/excitation.py).
BUILTIN_SCENARIOS["excite"] = _variant(
    _SWINGUP, "MuJoCo rig: excitation for identification (chirp, PRBS, free swing, pole "
    "hanging, cart centred)", controller={"law": "excite", "u_limit": 15.0}, task="none")


@dataclass
class BuiltScenario:
    """Everything a run needs, built and validated from a scenario dict."""

    name: str
    config: dict
    env: Any
    controller: Controller
    reference: Reference
    nominal_model: NominalModel
    state_keys: tuple[str, str]
    duration_s: float
    seed: int


def load_scenario(name_or_path: str) -> dict:
    """A built-in scenario by name, or a TOML file (which may extend one via ``base``)."""
    if name_or_path in BUILTIN_SCENARIOS:
        config = copy.deepcopy(BUILTIN_SCENARIOS[name_or_path])
        config["name"] = name_or_path
        return config
    path = Path(name_or_path)
    if not path.suffix == ".toml" and not path.exists():
        raise ConfigError("scenario", f"a built-in name ({', '.join(BUILTIN_SCENARIOS)}) or a "
                          "TOML file", name_or_path)
    data = read_toml(path, "scenario")
    base = data.pop("base", None)
    if base is not None:
        choice("base", base, BUILTIN_SCENARIOS)
        config = copy.deepcopy(BUILTIN_SCENARIOS[base])
        _merge(config, data)
    else:
        config = data
    # The file's stem names the run (its output folder) unless the file says otherwise.
    # ASCII only: the schema's name is one portable path component (caf\u00e9.toml runs as caf_).
    config.setdefault("name", "".join(c if (c.isascii() and c.isalnum()) or c in "._-" else "_"
                                      for c in path.stem).lstrip(".") or "scenario")
    _check_keys(config, str(path))
    return config


def apply_overrides(config: dict, overrides: list[str]) -> dict:
    """Apply ``key.sub=value`` overrides (TOML-parsed values) to a copy of ``config``."""
    out = copy.deepcopy(config)
    for item in overrides:
        if "=" not in item:
            raise ConfigError("--set", "key=value", item)
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key or key.split(".")[0] not in _KEYS:
            raise ConfigError("--set", f"a key under one of {', '.join(_KEYS)}", key)
        if key == "base":  # read once, when a file is loaded: an override would be ignored
            raise ConfigError("--set", "a key other than base (a scenario file's base is "
                              "read when the file loads; run the built-in by name instead)",
                              item)
        _set_path(out, key, _parse_value(raw.strip()))
    return out


def build(config: dict, *, duration_s: float | None = None, seed: int | None = None,
          plant_overrides: dict | None = None) -> BuiltScenario:
    """Validate ``config`` (:func:`ftsmc.experiment.schema.check_scenario`) and build its plant,
    controller and reference."""
    if duration_s is not None or seed is not None:
        config = {**config, **({} if duration_s is None else {"duration_s": duration_s}),
                  **({} if seed is None else {"seed": seed})}
    checked = check_scenario(config)
    duration = checked.get("duration_s", 20.0)
    run_seed = checked.get("seed", 0)
    plant = checked["plant"]
    options = copy.deepcopy(checked.get("plant_options", {}))
    options.update(plant_overrides or {})
    accepted = ftsmc.envs.plant_options(plant)
    if "seed" in accepted:
        options.setdefault("seed", run_seed)
    if "duration_s" in accepted:
        options["duration_s"] = duration
    if "disturbance" in options:
        options["disturbance"] = _seed_noise(options["disturbance"], run_seed)
    env = ftsmc.envs.make(plant, **options)
    dt = env.control_timestep()
    if int(round(duration / dt)) < 1:
        raise ConfigError("duration_s", f"at least one control period ({dt:g} s)", duration)

    gains = gains_from_config(checked.get("gains", {}))
    nominal = _nominal_model(checked.get("nominal"), env)
    ctrl_cfg = dict(checked.get("controller", {}))
    law = ctrl_cfg.pop("law", "remark3")
    # No u_limit: the plant's force limit (the controller asks the plant it drives).
    u_limit = ctrl_cfg.pop("u_limit", None)
    keys = tuple(checked.get("state_keys", ("theta", "theta_dot")))
    if is_user_law(law):  # the user's class: the plant's period and force limit go to it
        period_s, force_limit_n = plant_limits(env)
        controller = make_user_controller(
            law, dt=period_s,
            force_limit_n=force_limit_n if u_limit is None else min(u_limit, force_limit_n),
            observation_names=tuple(env.observation_spec()), state_keys=keys,
            params=ctrl_cfg.pop("params", {}))
    else:
        controller = make_controller(law, nominal, env, gains=gains, u_limit=u_limit,
                                     **ctrl_cfg)
    ref_cfg = dict(checked.get("reference", {"kind": "constant"}))
    reference = make_reference(ref_cfg.pop("kind", "constant"), **ref_cfg)
    return BuiltScenario(checked.get("name", "scenario"), config, env, controller, reference,
                         nominal, keys, duration, run_seed)


# -- helpers --------------------------------------------------------------------------------
def gains_from_config(cfg: dict) -> FTSMCGains:
    """The :class:`~ftsmc.gains.FTSMCGains` of a scenario's ``gains`` table: its ``preset``
    (``default``, ``vdp``, ``pendulum``, ``rig``) with the other keys replaced."""
    if not isinstance(cfg, dict):
        raise ConfigError("gains", "a table of gains", cfg)
    cfg = dict(cfg)
    preset = choice("gains.preset", cfg.pop("preset", "default"),
                    ("default", "vdp", "pendulum", "rig"))
    base = FTSMCGains() if preset == "default" else paper_gains(preset)
    return base.replace(**cfg) if cfg else base


def _nominal_model(cfg, env) -> NominalModel:
    if cfg is None:
        if isinstance(env, CartPolePlant):
            # The controller believes the paper's parameters (or a rig's calibration) unless
            # told otherwise: a perturbed plant (MuJoCo's mass or length scales) stays unknown.
            return ReducedPendulumModel(env.nominal_params or CartPoleParameters())
        if "theta" in env.observation_spec():
            return ReducedPendulumModel(CartPoleParameters())
        return env.model
    return ReducedPendulumModel(CartPoleParameters(**cfg))  # keys checked by the schema


def _seed_noise(spec, seed: int):
    if isinstance(spec, dict) and spec.get("kind") == "noise":
        spec = dict(spec)
        spec.setdefault("seed", seed)
    elif isinstance(spec, list):
        spec = [_seed_noise(s, seed) for s in spec]
    elif spec == "noise":
        spec = {"kind": "noise", "seed": seed}
    return spec


def _check_keys(config: dict, where: str) -> None:
    unknown = sorted(set(config) - set(_KEYS))
    if unknown:
        raise ConfigError(f"{where}: {unknown[0]}", f"a scenario key ({', '.join(_KEYS)})",
                          config[unknown[0]])


def _merge(dst: dict, src: dict) -> None:
    for k, v in src.items():
        if isinstance(v, dict) and isinstance(dst.get(k), dict):
            _merge(dst[k], v)
        else:
            dst[k] = v


#: A TOML decimal integer or float without underscores (the grammar's own rules: no leading
#: zero, digits on both sides of the point): the values a sweep writes.
_TOML_DECIMAL = re.compile(r"[+-]?(?:0|[1-9][0-9]*)(\.[0-9]+)?([eE][+-]?[0-9]+)?")


def _parse_value(raw: str):
    """``raw`` as a TOML value, else the string itself. A plain decimal number is converted
    the way tomllib converts it (``int``, or ``float`` where it has a point or an exponent)
    without a parser per value: a sweep task of 200 runs has 5,200 of them."""
    decimal = _TOML_DECIMAL.fullmatch(raw)
    if decimal is not None:
        return float(raw) if decimal.group(1) or decimal.group(2) else int(raw)
    try:
        return parse_toml(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw
