"""Load a user's controller class (``package.module:Class`` or ``path/to/file.py:Class``),
check it against the contract of :mod:`ftsmc.user_controller` and build it with its
``[controller.params]`` and the plant's control period and force limit (docs/controllers.md)."""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import numbers
import sys
from pathlib import Path

from ftsmc.controller import Controller
from ftsmc.errors import ConfigError
from ftsmc.user_controller import (
    PLANT_KEYWORDS,
    CartPoleUserController,
    StateUserController,
)

__all__ = ["constructor_defaults", "load_controller_class", "make_user_controller"]

_REQUIRED_METHODS = ("reset", "step")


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
        return CartPoleUserController(instance, dt, force_limit_n, params=params)
    return StateUserController(instance, dt, force_limit_n, state_keys, params=params)


def constructor_defaults(cls: type) -> dict[str, float]:
    """The constructor's real-valued keyword defaults (what ``ftsmc tune`` may search), without
    ``dt`` and ``force_limit_n``, which the plant gives."""
    return {name: float(p.default) for name, p in inspect.signature(cls).parameters.items()
            if name not in PLANT_KEYWORDS and isinstance(p.default, numbers.Real)
            and not isinstance(p.default, bool)}


def _plant_keywords(cls: type, dt: float, force_limit_n: float) -> dict[str, float]:
    """``dt`` and ``force_limit_n`` for the constructor parameters that take them."""
    parameters = inspect.signature(cls).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values())
    values = {"dt": float(dt), "force_limit_n": float(force_limit_n)}
    return {k: values[k] for k in PLANT_KEYWORDS if takes_any or k in parameters}
