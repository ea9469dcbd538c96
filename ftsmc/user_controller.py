"""A user's own controller class, run wherever a built-in law runs.

The contract (docs/scenarios.md, "Your own controller"): a class named as
``package.module:Class`` or ``path/to/file.py:Class`` with

* ``__init__(**params)``: keyword parameters from the scenario's ``[controller.params]``; if
  the constructor accepts ``dt`` and/or ``force_limit_n`` (by name or ``**kwargs``) it also
  gets the plant's control period [s] and force limit [N] (``inf`` = none);
* ``reset()``: back to the initial state, called before every run;
* ``step(t, obs) -> float``: the command (the cart force in N on the cart-pole) at time ``t``
  [s]. ``obs`` is a named tuple: ``x, x_dot, theta, theta_dot`` [m, m/s, rad, rad/s] on the
  cart-pole plants, the two state names (``x1, x2``) on the analytic ones, followed by the
  reference sample ``r, r_dot, r_ddot`` on every plant.

The adapter below turns such an object into a :class:`~ftsmc.controller.Controller`, so the
runner, the sweep's process pool and the hardware loop need nothing new. Everything a user class
returns goes through the same command saturation as a built-in law, then through the plant's
safety guard. A class that breaks the contract is named in one line: a missing method at load
(:class:`~ftsmc.errors.ConfigError`, exit 2), a wrong return type or an exception inside
``step`` during the run (:class:`UserControllerError`, a stopped run: exit 1, and the hardware
backend disarms as for any other stop).
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import math
import numbers
import sys
from collections import namedtuple
from pathlib import Path
from typing import Any

from .controller import Controller
from .errors import ConfigError, RunStoppedError

__all__ = ["CART_POLE_FIELDS", "REFERENCE_FIELDS", "UserControllerError", "is_user_law",
           "load_controller_class", "make_user_controller"]

#: The named fields of ``obs`` on a cart-pole plant, in order.
CART_POLE_FIELDS = ("x", "x_dot", "theta", "theta_dot")
#: The reference sample appended to ``obs`` on every plant.
REFERENCE_FIELDS = ("r", "r_dot", "r_ddot")
_REQUIRED_METHODS = ("reset", "step")
_PLANT_KEYWORDS = ("dt", "force_limit_n")


class UserControllerError(RunStoppedError):
    """A user controller broke the contract during a run (wrong return type, an exception in
    ``step`` or ``reset``): the run stops, exit code 1."""


def is_user_law(law: object) -> bool:
    """True when ``controller.law`` names a user class (``module:Class`` or ``file.py:Class``)
    rather than a built-in law."""
    return isinstance(law, str) and ":" in law


def load_controller_class(spec: str) -> type:
    """The class ``spec`` names (``package.module:Class`` or ``path/to/file.py:Class``), checked
    for the contract's methods."""
    where, sep, class_name = spec.rpartition(":")
    if not sep or not where or not class_name.isidentifier():
        raise ConfigError("controller.law", "'package.module:Class' or 'path/to/file.py:Class'",
                          spec)
    module = _import_module(where, spec)
    cls = getattr(module, class_name, None)
    if not isinstance(cls, type):
        raise ConfigError("controller.law", f"a class named {class_name!r} in {where!r}", spec)
    for method in _REQUIRED_METHODS:
        if not callable(getattr(cls, method, None)):
            raise ConfigError(f"controller class {class_name}",
                              f"a {method}() method (the contract: reset(), step(t, obs))",
                              f"no {method}")
    return cls


def _import_module(where: str, spec: str):
    if where.endswith(".py"):
        path = Path(where)
        if not path.is_file():
            raise ConfigError("controller.law", "an existing Python file before ':'", spec)
        # One module name per resolved path: a sweep's runs in one worker share the import.
        name = "ftsmc_user_" + "".join(c if c.isalnum() else "_" for c in str(path.resolve()))
        if name in sys.modules:
            return sys.modules[name]
        loader_spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[name] = module
        try:
            loader_spec.loader.exec_module(module)
        except Exception as exc:
            del sys.modules[name]
            raise ConfigError("controller.law", "a file that imports",
                              f"{spec}: {type(exc).__name__}: {exc}") from None
        return module
    try:
        return importlib.import_module(where)
    except Exception as exc:
        raise ConfigError("controller.law", "an importable module before ':'",
                          f"{spec}: {type(exc).__name__}: {exc}") from None


def make_user_controller(spec: str, *, dt: float, force_limit_n: float,
                         observation_names: tuple[str, ...], state_keys: tuple[str, str],
                         params: dict | None = None) -> Controller:
    """The user class ``spec`` built with ``params`` (plus ``dt`` [s] and ``force_limit_n``
    [N] where its constructor takes them) and wrapped for the runner. ``observation_names``
    are the plant's; a plant with ``x`` and ``x_dot`` gets the cart-pole form of ``obs``,
    others ``state_keys``."""
    cls = load_controller_class(spec)
    if not isinstance(params, dict | None):
        raise ConfigError("controller.params", "a table of keyword parameters", params)
    params = dict(params or {})
    kwargs = {**params, **_plant_keywords(cls, dt, force_limit_n)}
    try:
        instance = cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"controller class {cls.__name__}",
                          "a constructor taking the keywords of [controller.params]",
                          f"{sorted(params)} ({exc})") from None
    if all(n in observation_names for n in ("x", "x_dot")):
        return CartPoleUserController(instance, dt, force_limit_n)
    return StateUserController(instance, dt, force_limit_n, state_keys)


def _plant_keywords(cls: type, dt: float, force_limit_n: float) -> dict[str, float]:
    """``dt`` and ``force_limit_n`` for the constructor parameters that take them."""
    parameters = inspect.signature(cls).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values())
    values = {"dt": float(dt), "force_limit_n": float(force_limit_n)}
    return {k: values[k] for k in _PLANT_KEYWORDS if takes_any or k in parameters}


class StateUserController(Controller):
    """A user object behind the :class:`~ftsmc.controller.Controller` interface, on a plant
    whose observation is its two state values (``state_keys``)."""

    def __init__(self, user: Any, dt: float, force_limit_n: float,
                 state_keys: tuple[str, str] = ("x1", "x2")):
        super().__init__(dt, force_limit_n)
        self.user = user
        self.name = type(user).__name__
        self.observation_type = namedtuple("Observation", (*state_keys, *REFERENCE_FIELDS))

    def reset(self) -> None:
        try:
            self.user.reset()
        except Exception as exc:
            raise UserControllerError(f"controller {self.name}: reset() raised "
                                      f"{type(exc).__name__}: {exc}") from exc

    def compute(self, t: float, x1: float, x2: float, r: float, r_dot: float,
                r_ddot: float) -> float:
        return self.checked_step(t, self.observation_type(x1, x2, r, r_dot, r_ddot))

    def checked_step(self, t: float, obs: tuple) -> float:
        """The user's ``step(t, obs)``, checked to be a finite real number, then saturated."""
        try:
            u = self.user.step(t, obs)
        except Exception as exc:
            raise UserControllerError(f"controller {self.name}: step() raised "
                                      f"{type(exc).__name__}: {exc} at t = {t:g} s") from exc
        if isinstance(u, bool) or not isinstance(u, numbers.Real):
            raise UserControllerError(f"controller {self.name}: step() must return a real "
                                      f"number (the force in N), got {type(u).__name__} "
                                      f"{_short(u)} at t = {t:g} s")
        u = float(u)
        if not math.isfinite(u):
            raise UserControllerError(f"controller {self.name}: step() must return a finite "
                                      f"number, got {u} at t = {t:g} s")
        return self._limit(u)


class CartPoleUserController(StateUserController):
    """The cart-pole form: the runner passes the cart state too, and ``obs`` is
    ``(x, x_dot, theta, theta_dot, r, r_dot, r_ddot)``."""

    def __init__(self, user: Any, dt: float, force_limit_n: float):
        super().__init__(user, dt, force_limit_n)
        self.observation_type = namedtuple("Observation", (*CART_POLE_FIELDS,
                                                           *REFERENCE_FIELDS))

    def compute_cart_pole(self, t: float, theta: float, theta_dot: float, x: float,
                          x_dot: float, r: float, r_dot: float, r_ddot: float) -> float:
        return self.checked_step(t, self.observation_type(x, x_dot, theta, theta_dot, r,
                                                          r_dot, r_ddot))


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
