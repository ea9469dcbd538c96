"""A user's own controller class, run wherever a built-in law runs.

The contract (docs/controllers.md): a class named as
``package.module:Class`` or ``path/to/file.py:Class`` with

* ``__init__(**params)``: keyword parameters from the scenario's ``[controller.params]``; if
  the constructor accepts ``dt`` and/or ``force_limit_n`` (by name or ``**kwargs``) it also
  gets the plant's control period [s] and force limit [N] (``inf`` = none);
* ``reset()``: back to the initial state, called before every run;
* ``step(t, obs) -> float``: the command (the cart force in N on the cart-pole) at time ``t``
  [s]. ``obs`` is a named tuple: ``x, x_dot, theta, theta_dot`` [m, m/s, rad, rad/s] on the
  cart-pole plants, the two state names (``x1, x2``) on the analytic ones, followed by the
  reference sample ``r, r_dot, r_ddot`` on every plant.

Loading the class is :mod:`ftsmc.experiment.user_law`'s job (the core imports no code); the
adapter below turns such an object into a :class:`~ftsmc.controller.Controller`, so the runner,
the sweep's process pool and the hardware loop need nothing new. Everything a user class
returns goes through the same command saturation as a built-in law, then through the plant's
safety guard. A class that breaks the contract is named in one line: a missing method at load
(:class:`~ftsmc.errors.ConfigError`, exit 2), a wrong return type or an exception inside
``step`` during the run (:class:`UserControllerError`, a stopped run: exit 1, and the hardware
backend disarms as for any other stop).
"""

from __future__ import annotations

import math
import numbers
from collections import namedtuple
from typing import Any

from .controller import Controller
from .errors import RunStoppedError

__all__ = ["CART_POLE_FIELDS", "PLANT_KEYWORDS", "REFERENCE_FIELDS", "BatchUserController",
           "CartPoleUserController", "StateUserController", "UserControllerError",
           "has_batch_form", "is_user_law"]

#: The named fields of ``obs`` on a cart-pole plant, in order.
CART_POLE_FIELDS = ("x", "x_dot", "theta", "theta_dot")
#: The reference sample appended to ``obs`` on every plant.
REFERENCE_FIELDS = ("r", "r_dot", "r_ddot")
#: Constructor keywords the plant fills in (its control period [s] and force limit [N]).
PLANT_KEYWORDS = ("dt", "force_limit_n")


class UserControllerError(RunStoppedError):
    """A user controller broke the contract during a run (wrong return type, an exception in
    ``step`` or ``reset``): the run stops, exit code 1."""


def is_user_law(law: object) -> bool:
    """True when ``controller.law`` names a user class (``module:Class`` or ``file.py:Class``)
    rather than a built-in law."""
    return isinstance(law, str) and ":" in law


def has_batch_form(user_class: type) -> bool:
    """Whether a user class has the optional array form ``step_batch(t, obs)``."""
    return callable(getattr(user_class, "step_batch", None))


class StateUserController(Controller):
    """A user object behind the :class:`~ftsmc.controller.Controller` interface, on a plant
    whose observation is its two state values (``state_keys``). ``params`` are the keyword
    parameters it was built with (runs share a batch only with equal ones)."""

    def __init__(self, user: Any, dt: float, force_limit_n: float,
                 state_keys: tuple[str, str] = ("x1", "x2"), params: dict | None = None):
        super().__init__(dt, force_limit_n)
        self.user = user
        self.params = dict(params or {})
        self.name = type(user).__name__
        self.observation_type = namedtuple("Observation", (*state_keys, *REFERENCE_FIELDS))

    def reset(self) -> None:
        _reset_user(self.user, self.name)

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

    def __init__(self, user: Any, dt: float, force_limit_n: float, params: dict | None = None):
        super().__init__(user, dt, force_limit_n, params=params)
        self.observation_type = namedtuple("Observation", (*CART_POLE_FIELDS,
                                                           *REFERENCE_FIELDS))

    def compute_cart_pole(self, t: float, theta: float, theta_dot: float, x: float,
                          x_dot: float, r: float, r_dot: float, r_ddot: float) -> float:
        return self.checked_step(t, self.observation_type(x, x_dot, theta, theta_dot, r,
                                                          r_dot, r_ddot))


class BatchUserController:
    """``N`` runs of one user class with equal parameters, stepped together through its
    optional array form ``step_batch(t, obs) -> (N,) forces``: ``obs`` has the fields of
    :class:`CartPoleUserController`'s, each an array of shape ``(N,)`` (the references too).

    The first run's object serves the batch (reset once, before the first period): a class
    whose ``step_batch`` keeps state keeps it as arrays. Each force is checked (a real, finite
    number per run, one line naming the class otherwise: :class:`UserControllerError`) and
    clamped to its run's limit, as :meth:`StateUserController.checked_step` does for one run.
    """

    uses_cart_state = True
    internal_fields: tuple[str, ...] = ()

    def __init__(self, controllers: list[CartPoleUserController]):
        import numpy as np

        first = controllers[0]
        self.user = first.user
        self.name = first.name
        self.n = len(controllers)
        self.u_limit = np.array([c.u_limit for c in controllers], dtype=float)
        self.observation_type = first.observation_type
        self._internals = np.empty((0, self.n))

    def reset(self) -> None:
        _reset_user(self.user, self.name)

    def internals(self):
        return self._internals

    def compute_cart_pole(self, t, theta, theta_dot, x, x_dot, r, r_dot, r_ddot):
        """Forces [N] (N,) of ``step_batch``, checked and clamped."""
        import numpy as np

        n = self.n
        obs = self.observation_type(x, x_dot, theta, theta_dot,
                                    *(np.broadcast_to(np.asarray(v, dtype=float), (n,))
                                      for v in (r, r_dot, r_ddot)))
        try:
            raw = self.user.step_batch(t, obs)
        except Exception as exc:
            raise UserControllerError(f"controller {self.name}: step_batch() raised "
                                      f"{type(exc).__name__}: {exc} at t = {t:g} s") from exc
        u = _real_array(raw)
        if u is None or u.shape != (n,):
            raise UserControllerError(f"controller {self.name}: step_batch() must return {n} "
                                      f"real numbers (the forces in N), got {_short(raw)} at "
                                      f"t = {t:g} s")
        if not np.isfinite(u).all():
            raise UserControllerError(f"controller {self.name}: step_batch() must return "
                                      f"finite numbers, got {u[~np.isfinite(u)][0]} at "
                                      f"t = {t:g} s")
        lim = self.u_limit
        return np.where(u > lim, lim, np.where(u < -lim, -lim, u))


def _real_array(value: object):
    """``value`` as float64 when it is real numbers (a plain int or float array, or a list or
    tuple of real numbers), else ``None``: checked before any conversion, as a single run's
    ``step`` is, so text (``"5"``), booleans and complex numbers are refused, not converted."""
    import numpy as np

    if value.__class__ is np.ndarray:
        return value.astype(float) if value.dtype.kind in "fiu" else None
    if value.__class__ in (list, tuple) and all(
            isinstance(v, numbers.Real) and not isinstance(v, bool) for v in value):
        return np.array(value, dtype=float)
    return None


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _reset_user(user, name: str) -> None:
    """``user.reset()``; an exception becomes :class:`UserControllerError` naming the class."""
    try:
        user.reset()
    except Exception as exc:
        raise UserControllerError(f"controller {name}: reset() raised "
                                  f"{type(exc).__name__}: {exc}") from exc
