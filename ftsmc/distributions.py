"""Parameter distributions of a sweep spec (``docs/sweeps.md``): how one varied value is drawn.

:func:`parse_parameter` validates one ``parameters`` entry of a spec into a :class:`Parameter`
(uniform, loguniform, normal with clip, integers, choice, values, same_as, a disturbance family
with its amplitude, or a fixed value); :meth:`Parameter.draw` draws it from a NumPy generator.
The sweep (:mod:`ftsmc.experiment.sweep.spec`) and the Gymnasium env's domain randomisation
(:mod:`ftsmc.envs.gym_env`, ``randomize=``) share this one implementation, so the same table
draws the same values in both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ConfigError

__all__ = ["DISTRIBUTIONS", "FAMILY_AMPLITUDE", "Parameter", "parse_parameter"]

#: Disturbance family -> the option its amplitude sets.
FAMILY_AMPLITUDE = {"square": "amplitude", "triangle": "amplitude", "step": "amplitude",
                    "impulse": "amplitude", "noise": "std"}
DISTRIBUTIONS = ("uniform", "loguniform", "normal", "integers", "choice", "values", "same_as",
                 "family")


@dataclass(frozen=True)
class Parameter:
    """One varied scenario key and how its values are chosen."""

    key: str
    kind: str  # one of DISTRIBUTIONS or "fixed"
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
            return family_value(family, amp)
        else:  # pragma: no cover - validated
            raise ConfigError(self.key, f"one of {DISTRIBUTIONS}", k)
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
            return [family_value(f, a) for f in self.args for a in amps]
        raise ConfigError(self.key, "a list of values (values = [...]) in a grid sweep",
                          self.kind)


def family_value(family: str, amplitude) -> Any:
    if family == "none" or amplitude is None:
        return family
    return {"kind": family, FAMILY_AMPLITUDE[family]: amplitude}


def _pair(key: str, kind: str, a, positive=False) -> tuple[float, float]:
    if not (isinstance(a, list) and len(a) == 2 and all(isinstance(x, (int, float))
                                                         and not isinstance(x, bool)
                                                         and math.isfinite(x) for x in a)):
        raise ConfigError(f"parameters.{key}.{kind}", "[low, high], two finite numbers", a)
    if kind in ("uniform", "loguniform", "integers", "clip") and not a[0] <= a[1]:
        raise ConfigError(f"parameters.{key}.{kind}", "low <= high", a)
    if kind == "normal" and not a[1] >= 0:
        raise ConfigError(f"parameters.{key}.normal", "[mean, std] with std >= 0", a)
    if positive and not a[0] > 0:
        raise ConfigError(f"parameters.{key}.{kind}", "0 < low", a)
    return (a[0], a[1])


def parse_parameter(key: str, value) -> Parameter:
    """The :class:`Parameter` of a sweep spec's ``parameters`` entry ``key = value``: a table
    with one distribution (``{uniform = [lo, hi]}``, ...) or a fixed value; a bad table raises
    :class:`ftsmc.errors.ConfigError` naming ``parameters.KEY``."""
    if not isinstance(value, dict):
        return Parameter(key, "fixed", value)
    kinds = [k for k in value if k in DISTRIBUTIONS]
    if len(kinds) != 1 or set(value) - set(DISTRIBUTIONS) - {"clip", "amplitude"}:
        # a plain table value (e.g. a disturbance spec) is a fixed value
        if not kinds:
            return Parameter(key, "fixed", value)
        raise ConfigError(f"parameters.{key}", f"one of {', '.join(DISTRIBUTIONS)} (with "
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
        amplitude = None if amp is None else parse_parameter(f"{key}.amplitude", amp) \
            if isinstance(amp, dict) else Parameter(f"{key}.amplitude", "fixed", amp)
        return Parameter(key, kind, tuple(a), None, amplitude)
    return Parameter(key, kind, a, clip)
