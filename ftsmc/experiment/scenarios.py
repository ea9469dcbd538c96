"""Scenarios: a plant, a controller with its gains, a reference and a horizon, as plain data.

A scenario is a dict (a TOML file on disk) with these keys; everything but ``plant`` has a default:

=================  ===========================================================================
key                meaning
=================  ===========================================================================
``base``           name of a built-in scenario to start from (files only)
``description``    one line
``plant``          plant name for :func:`envs.make` (``vdp``, ``pendulum``, ``duffing``, ...)
``plant_options``  keyword options of that plant (validated by :func:`envs.make`)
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
import inspect
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import envs
from ftsmc.controller import Controller
from ftsmc.errors import ConfigError
from ftsmc.experiment.fileio import read_toml
from ftsmc.factory import make_controller
from ftsmc.gains import FTSMCGains, paper_gains
from ftsmc.models import CartPoleParameters, NominalModel, ReducedPendulumModel
from ftsmc.references import Reference, make_reference

__all__ = ["BUILTIN_SCENARIOS", "BuiltScenario", "apply_overrides", "build", "load_scenario"]

_KEYS = ("name", "base", "description", "plant", "plant_options", "state_keys", "duration_s",
         "seed", "controller", "gains", "nominal", "reference")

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
    "plant_options": {"theta0": math.pi, "rail": "finite", "force_limit_n": 20.0},
    "state_keys": ["theta", "theta_dot"],
    "duration_s": 20.0,
    "seed": 0,
    "controller": {"law": "supervisor", "inner": "remark3", "u_limit": 20.0},
    "gains": {"preset": "rig"},
    "reference": {"kind": "constant", "value": 0.0},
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
               "phase_rad": math.pi / 2})

# Identification experiment (ftsmc identify): chirp, PRBS and free swing with the pole hanging,
# on a cart-centring loop that keeps the cart off the end stops (ftsmc/excitation.py).
BUILTIN_SCENARIOS["excite"] = _variant(
    _SWINGUP, "MuJoCo rig: excitation for identification (chirp, PRBS, free swing, pole "
    "hanging, cart centred)", controller={"law": "excite", "u_limit": 15.0})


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
        if base not in BUILTIN_SCENARIOS:
            raise ConfigError(f"{path}: base", f"one of {', '.join(BUILTIN_SCENARIOS)}", base)
        config = copy.deepcopy(BUILTIN_SCENARIOS[base])
        _merge(config, data)
    else:
        config = data
    config.setdefault("name", path.stem)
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
        _set_path(out, key, _parse_value(raw.strip()))
    return out


def build(config: dict, *, duration_s: float | None = None, seed: int | None = None,
          plant_overrides: dict | None = None) -> BuiltScenario:
    """Validate ``config`` and build its plant, controller and reference."""
    _check_keys(config, config.get("name", "scenario"))
    if "plant" not in config:
        raise ConfigError("scenario.plant", f"one of {', '.join(envs.PLANTS)}", None)
    duration = float(duration_s if duration_s is not None else config.get("duration_s", 20.0))
    if not (math.isfinite(duration) and duration > 0):
        raise ConfigError("duration_s", "0 < duration_s < inf [s]", duration)
    run_seed = seed if seed is not None else config.get("seed", 0)
    if isinstance(run_seed, bool) or not isinstance(run_seed, int) or run_seed < 0:
        raise ConfigError("seed", "an integer >= 0", run_seed)

    plant = config["plant"]
    options = copy.deepcopy(config.get("plant_options", {}))
    if not isinstance(options, dict):
        raise ConfigError("plant_options", "a table of plant options", options)
    options.update(plant_overrides or {})
    accepted = envs.plant_options(plant)
    if "seed" in accepted:
        options.setdefault("seed", run_seed)
    if "duration_s" in accepted:
        options["duration_s"] = duration
    if "disturbance" in options:
        options["disturbance"] = _seed_noise(options["disturbance"], run_seed)
    env = envs.make(plant, **options)

    gains = _gains(config.get("gains", {}))
    nominal = _nominal_model(config.get("nominal"), env)
    ctrl_cfg = dict(config.get("controller", {}))
    law = ctrl_cfg.pop("law", "remark3")
    u_limit = float(ctrl_cfg.pop("u_limit", math.inf))
    controller = make_controller(law, nominal, env.control_timestep(), gains=gains,
                                 u_limit=u_limit, **ctrl_cfg)
    ref_cfg = dict(config.get("reference", {"kind": "constant"}))
    reference = make_reference(ref_cfg.pop("kind", "constant"), **ref_cfg)
    keys = tuple(config.get("state_keys", ("theta", "theta_dot")))
    if len(keys) != 2:
        raise ConfigError("state_keys", "two observation names", list(keys))
    return BuiltScenario(config.get("name", "scenario"), config, env, controller, reference,
                         nominal, keys, duration, run_seed)


# -- helpers --------------------------------------------------------------------------------
def _gains(cfg: dict) -> FTSMCGains:
    if not isinstance(cfg, dict):
        raise ConfigError("gains", "a table of gains", cfg)
    cfg = dict(cfg)
    preset = cfg.pop("preset", "default")
    if preset == "default":
        base = FTSMCGains()
    elif preset in ("vdp", "pendulum", "rig"):
        base = paper_gains(preset)
    else:
        raise ConfigError("gains.preset", "one of 'default', 'vdp', 'pendulum', 'rig'", preset)
    return base.replace(**cfg) if cfg else base


def _nominal_model(cfg, env) -> NominalModel:
    if cfg is None:
        if "theta" in env.observation_spec():
            # The controller believes the paper's parameters unless told otherwise: a perturbed
            # plant (MuJoCo's mass or length scales) stays unknown to it.
            params = getattr(env, "nominal_params", None) or CartPoleParameters()
            return ReducedPendulumModel(params)
        return env.model
    if not isinstance(cfg, dict):
        raise ConfigError("nominal", "a table of CartPoleParameters fields", cfg)
    valid = list(inspect.signature(CartPoleParameters).parameters)
    unknown = sorted(set(cfg) - set(valid))
    if unknown:
        raise ConfigError(f"nominal.{unknown[0]}", f"one of {', '.join(valid)}", cfg[unknown[0]])
    return ReducedPendulumModel(CartPoleParameters(**cfg))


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


def _parse_value(raw: str):
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw
