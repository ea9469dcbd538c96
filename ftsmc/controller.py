"""The controller interface shared by the FTSMC laws, the baselines and the supervisor.

A controller maps the plant state of form (1), ``(x1, x2)``, and a reference sample
``(r, r_dot, r_ddot)`` = ``(x1d, x2d, dx2d/dt)`` at time ``t`` [s] to the command ``u``. It is
called once per control period ``dt`` [s] (fixed at construction) and advances its own internal
states (integrals, adaptive gains) by that period. Everything is plain floats: this is the hot
path of every closed loop.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, Protocol, runtime_checkable

from .params import Param

__all__ = ["U_LIMIT", "CartStateController", "Controller", "ModelBasedController", "saturate",
           "sgn"]

#: A controller's command limit, declared once: the library's check and the scenario key
#: ``controller.u_limit`` (an explicit limit: a controller that believes another actuator than
#: the plant's; without one, :func:`ftsmc.factory.make_controller` takes the plant's).
U_LIMIT = Param("command magnitude limit (N for the cart-pole)", low=0.0, low_open=True,
                high=1e6, allow_inf=True, default=math.inf)


def sgn(v: float) -> float:
    """Sign with ``sgn(0) = 0``."""
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


def saturate(v: float) -> float:
    """``sat(v) = min(1, max(-1, v))`` (boundary-layer replacement of sgn)."""
    return 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)


class Controller(ABC):
    """Base class: ``compute`` returns ``u``; ``internals`` exposes what the loggers plot.

    Parameters common to all controllers
    ------------------------------------
    dt : control period [s], > 0.
    u_limit : magnitude limit of the command (same unit as ``u``; ``inf`` = none). A controller
        saturates its own output and stops integrating its internal states while saturated
        (no wind-up). The safety guard in front of the actuator is a separate, second line.
    """

    #: Short name used in tables and logs.
    name: str = "controller"
    #: Names of the values returned by :meth:`internals`, in order.
    internal_fields: tuple[str, ...] = ()

    def __init__(self, dt: float, u_limit: float = math.inf):
        from .validation import positive

        self.dt = positive("controller.dt", dt)  # [s]
        self.u_limit = U_LIMIT.check("controller.u_limit", u_limit)
        self.saturated = False

    @abstractmethod
    def reset(self) -> None:
        """Return every internal state to its initial value."""

    @abstractmethod
    def compute(self, t: float, x1: float, x2: float, r: float, r_dot: float,
                r_ddot: float) -> float:
        """Command ``u`` at time ``t`` for state ``(x1, x2)`` and reference ``(r, r', r'')``."""

    def internals(self) -> tuple[float, ...]:
        """Values of :attr:`internal_fields` after the last :meth:`compute`."""
        return ()

    def _limit(self, u: float) -> float:
        lim = self.u_limit
        if u > lim:
            self.saturated = True
            return lim
        if u < -lim:
            self.saturated = True
            return -lim
        self.saturated = False
        return u


@runtime_checkable
class CartStateController(Protocol):
    """A cart-pendulum controller that needs the cart state too (the swing-up supervisor):
    the runner calls :meth:`compute_cart_pole` instead of :meth:`Controller.compute`."""

    def compute_cart_pole(self, t: float, theta: float, theta_dot: float, x: float,
                          x_dot: float, r: float, r_dot: float, r_ddot: float) -> float:
        """Command [N] from the pole angle [rad], its rate [rad/s], the cart position [m] and
        velocity [m/s] and the reference sample."""
        ...


@runtime_checkable
class ModelBasedController(Protocol):
    """A controller built on a nominal model (``f_b(x1, x2, t) -> (f, b)`` of form (1)): the
    runner logs that model's acceleration prediction beside the plant's."""

    model: Any
