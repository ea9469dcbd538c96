"""Build any controller of the package by name (used by scenario files and the CLI).

A controller asks the plant it drives (as dm_control's Task reads the Physics): its control
period is the plant's ``control_timestep()`` and its force limit the plant's guard's
``force_limit_n`` (:func:`plant_limits`). No controller has a period or a limit of its own.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

from .baselines import BoundaryLayerSMC, LinearStateFeedback, NonsingularTSM
from .controller import U_LIMIT, Controller
from .errors import ConfigError
from .excitation import ExcitationController, ExcitationSignal
from .gains import FTSMCGains
from .laws import LAWS
from .models import CartPoleParameters, NominalModel
from .swingup import SupervisorGains, SwingUpSupervisor
from .validation import choice

__all__ = ["CONTROLLERS", "ForceLimitAboveWarning", "make_controller", "plant_limits",
           "plant_rail_m"]


class ForceLimitAboveWarning(UserWarning):
    """An explicit ``controller.u_limit`` above the plant's force limit (its own class, so that
    a sweep, whose table records both limits of every run, can leave it out)."""

#: Every controller name with a one-line description.
CONTROLLERS: dict[str, str] = {
    "thm2": "FTSMC, Eq. (13): known disturbance bound chi",
    "thm3": "FTSMC, Eqs. (17)-(18): adaptive chi_hat",
    "thm4": "FTSMC, Eqs. (25)-(28): chi_hat tanh(phi_hat s), adaptive",
    "remark3": "FTSMC, Eqs. (34)-(36): chattering-free, adaptive chi_hat and phi_hat",
    "smc": "conventional SMC, linear surface, boundary layer",
    "ntsm": "non-singular TSM (Feng, Yu, Man 2002), sgn switching",
    "ntsm-sat": "non-singular TSM (Feng, Yu, Man 2002), saturated switching",
    "lqr": "LQR on the model linearised at the origin, with feed-forward",
    "pd": "PD on the model linearised at the origin, with feed-forward",
    "supervisor": "cart-pendulum: energy swing-up, catch, FTSMC balance, cart centering",
    "excite": "cart-pendulum identification: chirp, PRBS and free swing on a centring loop",
}


def plant_limits(plant: Any) -> tuple[float, float]:
    """``(control period [s], force limit [N])`` of ``plant``: its ``control_timestep()`` and
    its safety guard's ``force_limit_n`` (``inf`` for a plant without a guard)."""
    guard = getattr(plant, "guard", None)
    return plant.control_timestep(), (math.inf if guard is None else guard.force_limit_n)


def plant_rail_m(plant: Any) -> float:
    """Cart travel either side of the rail centre of ``plant`` [m]: the MuJoCo rig's
    ``rail_half_travel_m``, the hardware calibration's ``end_stop_m``; ``inf`` for a plant
    without a rail (the analytic plants)."""
    rail = getattr(plant, "rail_half_travel_m", None)
    if rail is None:
        rail = getattr(getattr(plant, "calibration", None), "end_stop_m", None)
    return math.inf if rail is None else float(rail)


def _warn_above_plant_limit(u_limit: float, force_limit_n: float) -> None:
    """An explicit ``controller.u_limit`` above the plant's force limit is allowed (a robustness
    study's controller that believes the nominal actuator) but never silent: the guard clamps
    every command the controller believes it may send above the plant's limit."""
    if math.isfinite(force_limit_n) and u_limit > force_limit_n:
        warnings.warn(f"controller.u_limit = {u_limit:g} N is above the plant's force limit "
                      f"plant_options.force_limit_n = {force_limit_n:g} N: the guard clamps "
                      f"every command above {force_limit_n:g} N", ForceLimitAboveWarning,
                      stacklevel=3)


def _check_rail(controller: Controller, plant: Any) -> Controller:
    """Refuse a supervisor or excitation rail brake beyond the plant's rail: a brake the cart
    can never reach never brakes, and the end stop (or the guard) ends the run instead."""
    rail_m = plant_rail_m(plant)
    if isinstance(controller, SwingUpSupervisor):
        name, brake_m = "controller.supervisor.rail_limit_m", controller.gains.rail_limit_m
    elif isinstance(controller, ExcitationController):
        name, brake_m = "controller.rail_limit_m", controller.rail_limit_m
    else:
        return controller
    if brake_m > rail_m:
        raise ConfigError(name, f"rail_limit_m <= the plant's rail half travel {rail_m:g} m",
                          brake_m)
    return controller


def make_controller(name: str, model: NominalModel, plant: Any,
                    gains: FTSMCGains | None = None, u_limit: float | None = None,
                    **options: Any) -> Controller:
    """Controller ``name`` (see :data:`CONTROLLERS`) for ``model``, driving ``plant``.

    The period is the plant's, and so is the force limit unless ``u_limit`` says otherwise: an
    explicit ``u_limit`` is a controller that believes another actuator (a robustness study's
    "the controller keeps 20 N" while the plant's limit is drawn), checked once, by the
    controller (``controller.u_limit``). ``gains`` configures the FTSMC laws; ``options`` are
    the constructor keywords of the chosen class (e.g. ``sdot_source`` for the FTSMC laws,
    ``K`` for ``smc``). Unknown names or options raise :class:`~ftsmc.errors.ConfigError`
    listing the valid ones.
    """
    choice("controller.law", name, CONTROLLERS)
    dt, force_limit_n = plant_limits(plant)
    if u_limit is None:
        u_limit = force_limit_n
    else:
        u_limit = U_LIMIT.check("controller.u_limit", u_limit)
        _warn_above_plant_limit(u_limit, force_limit_n)
    return _check_rail(_build(name, model, dt, gains, u_limit, options), plant)


def _build(name: str, model: NominalModel, dt: float, gains: FTSMCGains | None,
           u_limit: float, options: dict[str, Any]) -> Controller:
    """Controller ``name`` with the period ``dt`` [s] and the limit ``u_limit`` resolved."""
    try:
        if name in LAWS:
            return LAWS[name](model, gains, dt=dt, u_limit=u_limit, **options)
        if name == "supervisor":
            return _supervisor(model, dt, gains, u_limit, **options)
        if name == "excite":
            return _excite(dt, u_limit, **options)
        if name == "smc":
            return BoundaryLayerSMC(model, dt=dt, u_limit=u_limit, **options)
        if name in ("ntsm", "ntsm-sat"):
            switching = "sat" if name == "ntsm-sat" else "sgn"
            return NonsingularTSM(model, dt=dt, u_limit=u_limit, switching=switching, **options)
        if name == "lqr":
            return LinearStateFeedback.lqr(model, dt=dt, u_limit=u_limit, **options)
        return LinearStateFeedback.pd(model, dt=dt, u_limit=u_limit, **options)
    except TypeError as exc:
        raise ConfigError(f"controller options of {name!r}", "known keyword options",
                          f"{sorted(options)} ({exc})") from None


def _supervisor(model: NominalModel, dt: float, gains: FTSMCGains | None, u_limit: float,
                inner: str = "remark3", supervisor: dict | None = None,
                **inner_options: Any) -> SwingUpSupervisor:
    """Swing-up supervisor around the FTSMC law ``inner`` (options of the law pass through;
    ``supervisor`` holds :class:`~ftsmc.swingup.SupervisorGains` fields). ``inner = "lqr"``
    puts the LQR baseline inside the same supervisor, for comparison."""
    if inner not in LAWS and inner != "lqr":
        raise ConfigError("controller.inner", f"one of {', '.join(LAWS)}, lqr", inner)
    params = getattr(model, "params", None)
    if not isinstance(params, CartPoleParameters):
        raise ConfigError("controller.law", "a cart-pendulum nominal model for 'supervisor'",
                          type(model).__name__)
    valid = set(SupervisorGains.__dataclass_fields__)
    supervisor = dict(supervisor or {})
    unknown = sorted(set(supervisor) - valid)
    if unknown:
        raise ConfigError(f"controller.supervisor.{unknown[0]}",
                          f"one of {', '.join(sorted(valid))}", supervisor[unknown[0]])
    if inner == "lqr":
        law = LinearStateFeedback.lqr(model, dt=dt, u_limit=u_limit, **inner_options)
    else:
        law = LAWS[inner](model, gains, dt=dt, u_limit=u_limit, **inner_options)
    return SwingUpSupervisor(law, params, SupervisorGains(**supervisor), dt=dt,
                             force_limit_n=u_limit)


def _excite(dt: float, u_limit: float, **options: Any) -> ExcitationController:
    """Excitation controller; :class:`~ftsmc.excitation.ExcitationSignal` fields and the
    controller's own keywords share the ``controller`` table."""
    signal_keys = set(ExcitationSignal.__dataclass_fields__)
    signal = ExcitationSignal(**{k: v for k, v in options.items() if k in signal_keys})
    rest = {k: v for k, v in options.items() if k not in signal_keys}
    return ExcitationController(signal, dt=dt, u_limit=u_limit, **rest)
