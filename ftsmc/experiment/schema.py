"""The scenario schema, declared once: every key, its type, unit, physical bounds and meaning.

:func:`check_scenario` validates a scenario dict against it before anything is built (every
error is a :class:`ftsmc.errors.ConfigError` naming the dotted key, e.g.
``plant_options.pole_length_scale must satisfy 0.1 <= pole_length_scale <= 10, got 1e+300``),
and :func:`markdown` writes the key tables of ``docs/scenarios.md`` from the same declaration
(a test keeps that file in step).

The bounds are physical, not numerical: a cart-pendulum bench is metres, kilograms and tens of
newtons; a run is at most a day; a control period is 50 us to 1 s. A key whose owner declares it
(:mod:`ftsmc.params`) is checked by that declaration; relations between keys (``chi_min <
chi_max``) stay with the owner (:meth:`ftsmc.gains.FTSMCGains.check`).

Plant options of the hardware backend are checked by the adapter itself
(:class:`ftsmc.envs.hardware.HardwareCartPendulum`), which knows its calibration.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from ftsmc import validation as v
from ftsmc.baselines import BASELINE_PARAMS
from ftsmc.controller import U_LIMIT
from ftsmc.disturbances import DISTURBANCES
from ftsmc.envs import PLANTS
from ftsmc.envs.analytic_options import ANALYTIC_OPTIONS
from ftsmc.envs.rig_options import GROUPS as MUJOCO_GROUPS
from ftsmc.errors import ConfigError
from ftsmc.excitation import CONTROLLER_PARAMS as EXCITE_CONTROLLER
from ftsmc.excitation import ExcitationSignal
from ftsmc.factory import CONTROLLERS
from ftsmc.gains import FTSMCGains
from ftsmc.laws import LAW_PARAMS, LAWS
from ftsmc.models import CartPoleParameters
from ftsmc.params import Param, params_of
from ftsmc.references import REFERENCES
from ftsmc.swingup import SupervisorGains
from ftsmc.user_controller import is_user_law

__all__ = ["Field", "SCENARIO", "check_scenario", "markdown"]

#: The ``controller.law`` constraint: a built-in name or a user class (docs/scenarios.md).
USER_LAW_NOTE = ("a built-in (`ftsmc list`) or your class: `package.module:Class` or "
                 "`path/to/file.py:Class`")
_NAME_CHARS = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-"


@dataclass(frozen=True)
class Field:
    """One key of the schema.

    ``kind`` is ``real``, ``integer``, ``boolean``, ``text`` (any string), ``name`` (one safe
    path component), ``choice``, ``vector`` (``length`` reals), ``names`` (``length`` choices),
    ``table`` (``fields``), ``disturbance`` (a disturbance spec), ``param`` (a declared
    :class:`ftsmc.params.Param`, checked by its own :meth:`~ftsmc.params.Param.check`, the very
    check its owner runs at construction) or ``passed`` (checked by the plant). Bounds apply to
    reals, integers and vector elements.
    """

    kind: str
    doc: str
    unit: str = ""
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    allow_inf: bool = False
    options: tuple = ()
    length: int = 0
    fields: Mapping[str, Field] = field(default_factory=dict)
    #: The constraint in the docs, where the kind alone does not say it.
    note: str = ""
    #: The declaration of a ``param`` key.
    param: Param | None = None

    @classmethod
    def of(cls, declared: Param) -> Field:
        """The key of a declared parameter (a disturbance spec keeps the schema's own check,
        which names the bad key inside the spec)."""
        if declared.kind == "disturbance":
            return cls("disturbance", declared.doc)
        return cls("param", declared.doc, declared.unit, param=declared)

    def check(self, name: str, value: Any) -> Any:
        """``value`` checked (and normalised) for the dotted key ``name``."""
        kind = self.kind
        if kind == "param":
            return self.param.check(name, value)
        if kind == "real":
            return v.real(name, value, low=self.low, high=self.high, low_open=self.low_open,
                          allow_inf=self.allow_inf)
        if kind == "integer":
            return v.integer(name, value, low=int(self.low) if self.low > -math.inf else None,
                             high=int(self.high) if self.high < math.inf else None)
        if kind == "boolean":
            return v.boolean(name, value)
        if kind == "text":
            if not isinstance(value, str):
                raise ConfigError(name, "a string", value)
            return value
        if kind == "name":
            v.text(name, value, allowed=_NAME_CHARS, pattern_doc="a file name of letters, "
                   "digits, '.', '_' and '-' not starting with '.'")
            if value.startswith("."):
                raise ConfigError(name, "a file name not starting with '.'", value)
            return value
        if kind == "choice":
            if self.note == USER_LAW_NOTE and is_user_law(value):
                return value  # a user class: ftsmc.user_controller loads and checks it
            return v.choice(name, value, self.options)
        if kind == "vector":
            return list(v.vector(name, value, self.length, low=self.low, high=self.high,
                                 low_open=self.low_open))
        if kind == "names":
            if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)) or \
                    len(value) != self.length:
                raise ConfigError(name, f"a list of {self.length} names", value)
            return [v.choice(f"{name}[{i}]", x, self.options) for i, x in enumerate(value)]
        if kind == "table":
            return check_table(name, value, self.fields)
        if kind == "disturbance":
            return check_disturbance(name, value)
        return value  # "passed": the plant checks it

    def constraint(self) -> str:
        """The constraint in words, for the docs."""
        kind = self.kind
        if self.note:
            return self.note
        if kind == "param":
            return self.param.constraint()
        if kind in ("real", "integer", "vector"):
            fmt = (lambda x: str(int(x))) if kind == "integer" else (lambda x: f"{x:g}")
            op = "<" if self.low_open else "<="
            lo = "" if self.low == -math.inf else f"{fmt(self.low)} {op} "
            hi = "" if self.high == math.inf else f" <= {fmt(self.high)}"
            bounds = f"{lo}x{hi}" if lo or hi else "finite"
            what = {"real": "real", "integer": "integer",
                    "vector": f"{self.length} reals"}[kind]
            return f"{what}, {bounds}" + (", inf allowed" if self.allow_inf else "")
        if kind in ("choice", "names"):
            return ("one of " if kind == "choice" else f"{self.length} of ") + \
                ", ".join(f"`{o}`" for o in self.options)
        return {"boolean": "true or false", "text": "string", "name": "file name",
                "table": "table", "disturbance": "disturbance spec",
                "passed": "see the plant"}[kind]


def _real(doc: str, unit: str, low: float = -math.inf, high: float = math.inf, *,
          low_open: bool = False, allow_inf: bool = False) -> Field:
    return Field("real", doc, unit, low, high, low_open, allow_inf)


def _pos(doc: str, unit: str, high: float, *, allow_inf: bool = False) -> Field:
    return _real(doc, unit, 0.0, high, low_open=True, allow_inf=allow_inf)


def _choice(doc: str, options) -> Field:
    return Field("choice", doc, options=tuple(options))


def check_table(name: str, value: Any, fields: Mapping[str, Field]) -> dict:
    """A table whose keys are all in ``fields``, each checked."""
    if not isinstance(value, Mapping):
        raise ConfigError(name, "a table", value)
    out = {}
    for key, item in value.items():
        dotted = f"{name}.{key}" if name else str(key)
        spec = fields.get(key) if isinstance(key, str) else None
        if spec is None:
            raise ConfigError(dotted, f"a key of {name or 'the scenario'} "
                              f"({', '.join(fields)})", item)
        out[key] = spec.check(dotted, item)
    return out


# -- disturbances ---------------------------------------------------------------------------
# Each disturbance's keys are its class's declarations (ftsmc.disturbances).
DISTURBANCE_OPTIONS: dict[str, dict[str, Field]] = {
    kind: {name: Field.of(spec) for name, spec in params_of(cls).items()}
    for kind, cls in DISTURBANCES.items()}


def check_disturbance(name: str, value: Any) -> Any:
    """A disturbance name, a ``{kind = ..., <options>}`` table, or a list of those (summed)."""
    if isinstance(value, str):
        return v.choice(name, value, DISTURBANCES)
    if isinstance(value, list):
        return [check_disturbance(f"{name}[{i}]", x) for i, x in enumerate(value)]
    if not isinstance(value, Mapping) or "kind" not in value:
        raise ConfigError(name, "a disturbance name, a {kind = ...} table or a list of them",
                          value)
    kind = v.choice(f"{name}.kind", value["kind"], DISTURBANCES)
    fields = {"kind": _choice("disturbance", DISTURBANCES), **DISTURBANCE_OPTIONS[kind]}
    return check_table(name, value, fields)


# -- plants ----------------------------------------------------------------------------------


def _declared(*owners) -> dict[str, Field]:
    """The keys of options dataclasses, each checked by its own declaration."""
    return {name: Field.of(spec) for owner in owners for name, spec in params_of(owner).items()}


# Every plant's table is generated from its options dataclass (a plant without one checks its
# own options at construction, as the hardware adapter does).
PLANT_OPTIONS: dict[str, dict[str, Field]] = {
    **{plant: _declared(options) for plant, options in ANALYTIC_OPTIONS.items()},
    # Generated from the rig's option dataclasses: each key is checked by its declaration.
    "mujoco": _declared(*MUJOCO_GROUPS),
}
_OBSERVATIONS = {"vdp": ("x1", "x2"), "duffing": ("x1", "x2")}
_CART_POLE_OBS = ("theta", "theta_dot", "x", "x_dot")

# -- controller, gains, nominal, reference ----------------------------------------------------
GAINS: dict[str, Field] = {
    "preset": _choice("starting gains", ("default", "vdp", "pendulum", "rig")),
    # Each gain checked by its declaration; relations (gamma1 from gamma2, chi_min < chi_max)
    # are FTSMCGains.check's.
    **_declared(FTSMCGains),
}

CONTROLLER: dict[str, Field] = {
    "law": Field("choice", "controller (ftsmc list) or your own class", options=tuple(CONTROLLERS),
                 note=USER_LAW_NOTE),
    "params": Field("passed", "keyword parameters of your controller class (law = "
                    "\"module:Class\")", note="table"),
    "u_limit": Field.of(U_LIMIT),  # the controllers' own declaration
    "inner": _choice("law inside the supervisor: an FTSMC law, or lqr (the LQR baseline)",
                     (*LAWS, "lqr")),
    # The FTSMC laws' keywords, checked by their declarations (ftsmc.laws).
    **{name: Field.of(spec) for name, spec in LAW_PARAMS.items()},
    "supervisor": Field("table", "SwingUpSupervisor gains", fields=_declared(SupervisorGains)),
    # The baselines' keywords, checked by their declarations (ftsmc.baselines); q is NTSM's
    # exponent and LQR's weights (below).
    **{name: Field.of(spec) for name, spec in BASELINE_PARAMS.items()
       if name in ("lam", "k_s", "K", "Phi", "b_min", "beta", "p")},
    "q": Field("passed", ""),
    **{name: Field.of(BASELINE_PARAMS[name]) for name in ("r_weight", "kp", "kd")},
    # law = "excite" (ftsmc.excitation): the signal's segments and the centring loop, each
    # checked by its declaration there.
    **_declared(ExcitationSignal),
    **{name: Field.of(spec) for name, spec in EXCITE_CONTROLLER.items()},
}
CONTROLLER["q"] = Field("passed", "NTSM: odd integer exponent denominator; LQR: two state "
                        "weights", note="NTSM: odd integer in [1, 99]; LQR: 2 positive reals")
#: The controller's nominal cart-pole: :class:`~ftsmc.models.CartPoleParameters`' own fields.
NOMINAL: dict[str, Field] = _declared(CartPoleParameters)
REFERENCE: dict[str, Field] = {
    "kind": _choice("reference", tuple(REFERENCES)),
    # Each reference's keys are its class's declarations (ftsmc.references).
    **{name: Field.of(spec) for cls in REFERENCES.values()
       for name, spec in params_of(cls).items()},
}

#: Values of the scenario key ``task`` (judged by :func:`ftsmc.experiment.session.run_session`).
TASKS = ("none", "upright")

SCENARIO: dict[str, Field] = {
    "name": Field("name", "run name: the default output folder is runs/<name>"),
    "base": Field("passed", "built-in scenario a file starts from (files only)",
                  note="a built-in scenario name (`ftsmc list`)"),
    "description": Field("text", "one line"),
    # The registry itself: a plant registered in ftsmc.envs.PLANTS is a valid name.
    "plant": Field("choice", "plant for ftsmc.envs.make", options=PLANTS),
    "plant_options": Field("passed", "options of that plant (tables below)",
                           note="table, by plant (below)"),
    "state_keys": Field("names", "observation names of (x1, x2)", length=2,
                        options=_CART_POLE_OBS + ("x1", "x2")),
    "duration_s": _pos("horizon", "s", 86_400.0),
    "seed": Field("integer", "seed of the plant's noise and of noise disturbances", low=0,
                  high=2**63 - 1),
    "controller": Field("table", "law and its options", fields=CONTROLLER),
    "gains": Field("table", "FTSMC gains", fields=GAINS),
    "nominal": Field("table", "the controller's nominal cart-pole parameters",
                     fields=NOMINAL),
    "reference": Field("table", "x1 reference", fields=REFERENCE),
    "task": _choice("what counts as success: 'upright' = the pole is upright (|theta| < 0.05 "
                    "rad, wrapped) at the end of the run, else the run exits 1 (task failed); "
                    "'none' = reaching the duration is success", TASKS),
}


def check_scenario(config: Any) -> dict:
    """``config`` checked key by key against :data:`SCENARIO` (and its plant's options).

    Returns the checked dict (numbers normalised to ``float``, vectors to lists). Raises
    :class:`~ftsmc.errors.ConfigError` naming the first bad dotted key.
    """
    if not isinstance(config, Mapping):
        raise ConfigError("scenario", "a table", config)
    out = check_table("", config, SCENARIO)
    if "plant" not in out:
        raise ConfigError("plant", f"one of {', '.join(SCENARIO['plant'].options)}", None)
    plant = out["plant"]
    options = out.get("plant_options", {})
    if plant in PLANT_OPTIONS:
        out["plant_options"] = check_table("plant_options", options, PLANT_OPTIONS[plant])
    elif not isinstance(options, Mapping):
        raise ConfigError("plant_options", "a table", options)
    if "state_keys" in out and plant in PLANT_OPTIONS:  # a new plant's: checked by the runner
        valid = _OBSERVATIONS.get(plant, _CART_POLE_OBS)
        for i, key in enumerate(out["state_keys"]):
            v.choice(f"state_keys[{i}]", key, valid)
        if len(set(out["state_keys"])) != len(out["state_keys"]):
            raise ConfigError("state_keys", "two different observations (x1, x2)",
                              out["state_keys"])
    law = out.get("controller", {}).get("law", "remark3")
    if law == "supervisor" and plant in _OBSERVATIONS:
        raise ConfigError("controller.law", "a controller for a plant without a cart "
                          f"(plant {plant!r} has no cart state)", law)
    if "nominal" in out and plant in _OBSERVATIONS:
        # It would switch the controller to a cart-pendulum model of a plant that has none.
        raise ConfigError("nominal", f"no nominal table for plant {plant!r} (its controller "
                          "uses the plant's own model; nominal is a cart-pendulum's)",
                          out["nominal"])
    return out


def _table_markdown(title: str, fields: Mapping[str, Field]) -> list[str]:
    lines = [f"### {title}", "", "| key | type and bounds | unit | meaning |", "|---|---|---|---|"]
    for key, spec in fields.items():
        doc = spec.doc.replace("|", "\\|")  # a |x| inside a cell would end it
        lines.append(f"| `{key}` | {spec.constraint()} | {spec.unit} | {doc} |")
    return [*lines, ""]


DOC_HEADER = """# Scenario keys

Every key a scenario file (or `ftsmc run --set KEY=VALUE`) may set, with its type, physical
bounds and unit. A value outside them is refused before anything runs, with one line naming the
dotted key (`ftsmc: error: plant_options.pole_length_scale must satisfy 0.1 <= pole_length_scale
<= 10, got 1e+300`, exit code 2). Each key of `controller`, `gains` and `plant_options` is
checked by its owner's declaration, the same check (and message) as the library's; relations
between keys (`gamma1 = gamma2/(2 - gamma2)`, `chi_min < chi_max`, ...) are checked where the
owner is built (`ftsmc.gains.FTSMCGains`); the hardware backend's options by the adapter
(docs/hardware.md).

Values of `--set` are parsed as TOML (`3`, `0.5`, `"text"`, `[1, 2]`, `inf`, `{kind = "step"}`).
JSON files a run writes (`summary.json`, `scenario.json`) are strict JSON: a number that is
not finite is `null` (an instant that never happened, such as a swing-up time that was not
reached; an unlimited margin; an undefined index).

Property-based fuzzing (`tests/test_schema.py`, run by `make test`): hypothesis generates 200
scenario trees (random values, lists and tables put at declared keys of the vdp, pendulum,
duffing and balance scenarios) and 200 sets of `--set` strings per run. Every case either runs
or is refused with one `ConfigError` naming a key; nothing else is allowed. In one run we
counted 18 trees and 27 override sets that were valid and ran; the other 182 and 173 were
refused.

This file is generated from `ftsmc/experiment/schema.py`
(`python -c "from ftsmc.experiment.schema import markdown; print(markdown(), end='')"`);
a test keeps it in step.

"""


def markdown() -> str:
    """``docs/scenarios.md``, generated from this schema."""
    out = [DOC_HEADER.rstrip("\n"), "",
           "<!-- generated by ftsmc.experiment.schema.markdown(); do not edit by hand -->", ""]
    out += _table_markdown("Scenario keys", SCENARIO)
    out += _table_markdown("controller", {k: f for k, f in CONTROLLER.items()
                                          if k != "supervisor"})
    out += _table_markdown("controller.supervisor", CONTROLLER["supervisor"].fields)
    out += _table_markdown("gains", GAINS)
    out += _table_markdown("nominal", NOMINAL)
    out += _table_markdown("reference", REFERENCE)
    for plant, fields in PLANT_OPTIONS.items():
        out += _table_markdown(f"plant_options for plant `{plant}`", fields)
    for kind, fields in DISTURBANCE_OPTIONS.items():
        if fields:
            out += _table_markdown(f"disturbance `{{kind = \"{kind}\"}}`", fields)
    return "\n".join(out).rstrip() + "\n"
