"""Declare each parameter once: :class:`Param`, the field factory :func:`param` and the base
class :class:`Options` of every frozen options dataclass.

A parameter is a typed field of its owner's frozen dataclass whose ``metadata["param"]`` is a
:class:`Param`: the unit, the bounds, the doc and the policies (may a rig set it, may a
Gymnasium ``imperfections`` dict set it). The default is the field's own. Everything else is
derived from that one declaration:

* validation: :meth:`Options.__post_init__` runs :func:`validate`, which checks (and
  normalises) every declared field with :mod:`ftsmc.validation` at construction, whatever the
  entry (the library, a scenario file, ``--set``, a sweep, Gymnasium, hardware);
* the scenario schema and ``docs/scenarios.md`` (:mod:`ftsmc.experiment.schema` turns
  :func:`params_of` into its tables);
* the option lists of Gymnasium, the hardware backend and the batch engine's shared fields
  (:func:`names_where`).

A field declared with ``dataclasses.field`` and no :class:`Param` is the owner's own business
(a derived value, an object): :func:`validate` leaves it alone.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from . import validation as v
from .errors import ConfigError

__all__ = ["HARDWARE_POLICIES", "Options", "Param", "defaults_of", "names_where", "param",
           "params_of", "validate"]

#: What the hardware backend does with a rig option a scenario sets: ``passed`` (same name and
#: meaning on the rig), ``neutral`` (accepted only at :attr:`Param.hardware_value`, the value
#: that describes the physical rig, then dropped), ``refused`` (never: :attr:`Param.
#: hardware_reason` says why), ``initial`` (turned into the rig's ``initial`` option), ``""``
#: (unknown to the rig).
HARDWARE_POLICIES = ("passed", "neutral", "refused", "initial", "")
_KINDS = ("real", "integer", "boolean", "choice", "text", "path", "vector", "disturbance")
_OWN = object()  # Param.field(): the declaration's own default


@dataclass(frozen=True)
class Param:
    """One parameter's declaration (everything but its name and default, which are the
    dataclass field's).

    ``kind`` is ``real``, ``integer``, ``boolean``, ``choice`` (one of ``options``), ``text`` (a
    non-empty string), ``path`` (a file path; ``""`` like ``None`` means none), ``vector``
    (``length`` reals, returned as a tuple) or ``disturbance`` (a
    :func:`ftsmc.disturbances.make_disturbance` spec). Bounds apply to reals, integers and
    vector elements; ``allow_inf`` lets ``+inf`` ("no limit") through;
    ``optional`` lets ``None`` through (the owner resolves it); ``allow_callable`` lets a
    function of time through (a force ``f(t)``, library only).
    """

    doc: str
    unit: str = ""
    kind: str = "real"
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    allow_inf: bool = False
    options: tuple = ()
    length: int = 0
    optional: bool = False
    allow_callable: bool = False
    #: The hardware policy (:data:`HARDWARE_POLICIES`).
    hardware: str = ""
    hardware_value: Any = None
    hardware_reason: str = ""
    #: Whether a Gymnasium ``imperfections`` dict may set it (sensing, actuation, parameters).
    imperfection: bool = False
    #: Whether the rigs of one batch (:mod:`ftsmc.envs.batch_mujoco`) may differ in it.
    per_rig: bool = True
    #: The default (a field built by :meth:`field` starts there).
    default: Any = None
    #: The name messages use where it differs from the field's (a calibration file's
    #: ``section.key`` for a flat field); ``""``: the field's name.
    key: str = ""

    def __post_init__(self):
        if self.kind not in _KINDS:
            raise ValueError(f"Param.kind must be one of {_KINDS}, got {self.kind!r}")
        if self.hardware not in HARDWARE_POLICIES:
            raise ValueError(f"Param.hardware must be one of {HARDWARE_POLICIES}, "
                             f"got {self.hardware!r}")

    def check(self, name: str, value: Any) -> Any:
        """``value`` checked and normalised for the parameter called ``name`` (a dotted key);
        a violation raises :class:`ftsmc.errors.ConfigError` naming it."""
        if value is None and self.optional:
            return None
        if self.allow_callable and callable(value):
            return value
        kind = self.kind
        if kind == "real":
            return v.real(name, value, low=self.low, high=self.high, low_open=self.low_open,
                          high_open=self.high_open, allow_inf=self.allow_inf)
        if kind == "integer":
            return v.integer(name, value, low=int(self.low) if self.low > -math.inf else None,
                             high=int(self.high) if self.high < math.inf else None)
        if kind == "boolean":
            return v.boolean(name, value)
        if kind == "choice":
            return v.choice(name, value, self.options)
        if kind == "text":
            return v.text(name, value)
        if kind == "path":  # a file to write; "" (like None) writes none
            if hasattr(value, "__fspath__"):  # a pathlib.Path (no os import in the core)
                value = value.__fspath__()
            if not isinstance(value, str):
                raise ConfigError(name, "a file path", value)
            return value
        if kind == "vector":
            return v.vector(name, value, self.length, low=self.low, high=self.high,
                            low_open=self.low_open, high_open=self.high_open)
        from .disturbances import make_disturbance

        make_disturbance(value)  # raises naming the spec
        return value

    def field(self, default: Any = _OWN) -> Any:
        """A dataclass field declared by this parameter (its default and its metadata), so
        that owners sharing a parameter (every plant's control period) share one
        declaration; ``default`` replaces the declaration's where an owner's differs (the
        analytic cart-pole has no force limit by default, the rig 20 N)."""
        return dataclasses.field(default=self.default if default is _OWN else default,
                                 metadata={"param": self})

    def constraint(self) -> str:
        """The constraint in words (the docs' "type and bounds" column)."""
        kind = self.kind
        if kind in ("real", "integer", "vector"):
            fmt = (lambda x: str(int(x))) if kind == "integer" else (lambda x: f"{x:g}")
            op = "<" if self.low_open else "<="
            lo = "" if self.low == -math.inf else f"{fmt(self.low)} {op} "
            hi = "" if self.high == math.inf else \
                f" {'<' if self.high_open else '<='} {fmt(self.high)}"
            bounds = f"{lo}x{hi}" if lo or hi else "finite"
            what = f"{self.length} reals" if kind == "vector" else kind
            return f"{what}, {bounds}" + (", inf allowed" if self.allow_inf else "")
        if kind == "choice":
            return "one of " + ", ".join(f"`{o}`" for o in self.options)
        return {"boolean": "true or false", "text": "string", "path": "file path",
                "disturbance": "disturbance spec"}[kind]


def param(default: Any, doc: str, unit: str = "", **declaration: Any) -> Any:
    """A dataclass field with ``default`` declared by :class:`Param` (``doc``, ``unit`` and the
    other :class:`Param` keywords)::

        force_limit_n: float = param(20.0, "force limit of the safety guard", "N", low=0.0,
                                     low_open=True, high=1e4, allow_inf=True, hardware="passed")
    """
    return Param(doc, unit, default=default, **declaration).field()


def _declared(owner: Any) -> tuple[tuple[dataclasses.Field, Param], ...]:
    return _declared_in(owner if isinstance(owner, type) else type(owner))


@functools.cache
def _declared_in(cls: type) -> tuple[tuple[dataclasses.Field, Param], ...]:
    """The (field, declaration) pairs of a class, once per class: an options instance is
    validated at every construction (ten of them per scenario build, 200 builds a sweep task)."""
    return tuple((f, f.metadata["param"]) for f in dataclasses.fields(cls)
                 if f.metadata.get("param") is not None)


def params_of(owner: Any) -> dict[str, Param]:
    """The declared parameters of an options dataclass (or instance), in declaration order."""
    return {f.name: spec for f, spec in _declared(owner)}


def defaults_of(owner: Any) -> dict[str, Any]:
    """The declared parameters' defaults, by name."""
    return {f.name: f.default for f, _ in _declared(owner)}


def names_where(owners: tuple, predicate: Callable[[Param], bool]) -> tuple[str, ...]:
    """The names of the parameters of ``owners`` whose :class:`Param` satisfies
    ``predicate``, owner by owner in declaration order."""
    return tuple(name for owner in owners for name, spec in params_of(owner).items()
                 if predicate(spec))


def validate(options: Any, prefix: str = "") -> None:
    """Check every declared field of the frozen dataclass instance ``options`` in declaration
    order and store its normalised value (``prefix`` is prepended to the names in messages)."""
    for f, spec in _declared(options):
        value = getattr(options, f.name)
        object.__setattr__(options, f.name, spec.check(prefix + (spec.key or f.name), value))


class Options:
    """Base of a frozen options dataclass: :func:`validate` at construction, then the owner's
    own cross-field checks in :meth:`check` (override it; the default has none).

    A subclass whose messages name its parameters under a section (``gains.kappa``) sets the
    class attribute ``PARAM_PREFIX`` (``"gains."``); the plant options have none (the scenario
    adds ``plant_options.``)."""

    PARAM_PREFIX = ""

    def __post_init__(self):
        validate(self, self.PARAM_PREFIX)
        self.check()

    def check(self) -> None:
        """Relations between fields (e.g. a soft limit inside the end stops)."""

    def _set(self, name: str, value: object) -> None:
        object.__setattr__(self, name, value)

    def as_dict(self) -> dict[str, Any]:
        """The fields by name (normalised)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

