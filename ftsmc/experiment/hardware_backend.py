"""Run a cart-pendulum scenario on the real rig: scenario plant options -> hardware options.

``ftsmc run swingup --backend hardware --port /dev/ttyACM0 --arm --calibration rig.toml``
turns the scenario's simulated-plant options into :class:`ftsmc.envs.hardware.HardwareCartPendulum`
options with :func:`hardware_plant_options`. What a rig cannot do is refused with a
:class:`ftsmc.errors.ConfigError` naming the option: an unlimited rail, an initial state that
is neither hanging nor (near) upright at rest and centred, injected disturbances, noise, delay,
parameter perturbations, friction settings, encoder resolutions (those come from the
calibration). Options that only restate the physical rig (``rail = "finite"``, no disturbance,
scale factors of 1, zero noise) are accepted and dropped.
"""

from __future__ import annotations

import copy
import math
from typing import Any

from ftsmc import validation
from ftsmc.errors import ConfigError

__all__ = ["SESSION_OPTIONS", "hardware_plant_options", "hardware_scenario", "session_options"]

#: Options of the link to the rig (``--watchdog-timeout``, ``--link-timeout``,
#: ``--realtime-priority``; also accepted as scenario ``plant_options``).
SESSION_OPTIONS = ("watchdog_timeout_s", "link_timeout_s", "realtime_priority")
#: Options passed through unchanged (same name, same meaning on the rig).
PASSED = ("force_limit_n", "soft_rail_limit_m", "rate_limit_n_per_s", "nonfinite",
          "control_timestep_s", "velocity_cutoff_hz", "velocity_estimator", "duration_s",
          *SESSION_OPTIONS)
#: Simulation options accepted only at the value that describes the physical rig.
NEUTRAL: dict[str, Any] = {
    "rail": "finite", "theta_dot0": 0.0, "x_dot0": 0.0, "velocity_from_counts": True,
    "disturbance": "none", "disturbance_cart_force_n": 0.0, "disturbance_pole_force_n": 0.0,
    "disturbance_pole_torque_nm": 0.0, "theta_noise_std_rad": 0.0,
    "theta_dot_noise_std_rad_s": 0.0, "x_noise_std_m": 0.0, "x_dot_noise_std_m_s": 0.0,
    "measurement_delay_steps": 0, "actuator_time_constant_s": 0.0, "cart_mass_scale": 1.0,
    "pole_mass_scale": 1.0, "pole_length_scale": 1.0, "friction_scale": 1.0,
    "damping_scale": 1.0, "scene": False, "physics_substeps": 1,
}
#: Simulation options a rig has no counterpart for, with the reason given in the error.
REFUSED: dict[str, str] = {
    "rail_half_travel_m": "the rail is the rig's (calibration limits.end_stop_m)",
    "pole_counts_per_rev": "encoder resolutions come from the calibration",
    "cart_counts_per_m": "encoder resolutions come from the calibration",
    "cart_friction_n": "friction is the rig's own",
    "cart_damping_ns_m": "damping is the rig's own",
    "pivot_damping_nms_rad": "damping is the rig's own",
    "cart_armature_kg": "inertia is the rig's own",
    "pivot_armature_kgm2": "inertia is the rig's own",
    "integrator": "there is no integrator on a rig",
    "seed": "a rig has no random generator to seed",
}
#: ``|theta0 - pi|`` [rad] (mod 2 pi) that still means "hanging at rest".
HANGING_TOLERANCE_RAD = 0.05
#: ``|theta0|`` [rad] that means "upright" (an operator holds the pole; the adapter's default
#: ``upright_tolerance_rad``).
UPRIGHT_TOLERANCE_RAD = 0.15
#: ``|x0|`` [m] accepted as "centred" (the adapter's default ``home_tolerance_m``).
CENTRED_TOLERANCE_M = 0.005


def _wrapped(theta: float) -> float:
    return math.remainder(theta, 2.0 * math.pi)


def session_options(watchdog_timeout_s: float | None = None,
                    link_timeout_s: float | None = None,
                    realtime_priority: int | None = None) -> dict[str, Any]:
    """The link options given (``None``: the adapter's default), checked: a watchdog and a
    link time-out in seconds, a SCHED_FIFO priority in [0, 99] (0: real-time settings off).
    The adapter checks them again against the control period when it is built."""
    out: dict[str, Any] = {}
    if watchdog_timeout_s is not None:
        out["watchdog_timeout_s"] = validation.positive("--watchdog-timeout",
                                                        watchdog_timeout_s, high=1.0)
    if link_timeout_s is not None:
        out["link_timeout_s"] = validation.positive("--link-timeout", link_timeout_s,
                                                    high=10.0)
    if realtime_priority is not None:
        out["realtime_priority"] = validation.integer("--realtime-priority",
                                                      realtime_priority, low=0, high=99)
    return out


def hardware_plant_options(scenario_plant_options: dict, port: str, arm: bool,
                           calibration: str | None, session: dict | None = None) -> dict:
    """:class:`~ftsmc.envs.hardware.HardwareCartPendulum` options for a cart-pendulum scenario.

    Parameters
    ----------
    scenario_plant_options : dict
        The scenario's ``plant_options`` (written for the MuJoCo rig).
    port : str
        Serial port of the rig (or of ``ftsmc rig-emulator --link``).
    arm : bool
        Drive the motor (``--arm``); without it the run is a shadow run (nothing sent).
    calibration : str or None
        Calibration TOML path (``--calibration``).
    session : dict, optional
        Link options (:func:`session_options`); they override the scenario's.

    Returns
    -------
    dict
        ``port``, ``arm``, ``initial`` (``"hanging"`` for ``theta0 = pi``, ``"upright"`` for
        ``|theta0| <= 0.15 rad``), ``calibration`` when given, and the options of
        :data:`PASSED` found in the scenario.

    Raises
    ------
    ftsmc.errors.ConfigError
        For any option the rig cannot honour (named, with the reason), a missing port, or a
        non-boolean ``arm``.
    """
    if not isinstance(port, str) or not port:
        raise ConfigError("--port", "the rig's serial port (e.g. /dev/ttyACM0)", port)
    if not isinstance(arm, bool):
        raise ConfigError("--arm", "True or False", arm)
    if not isinstance(scenario_plant_options, dict):
        raise ConfigError("plant_options", "a table of plant options", scenario_plant_options)
    out: dict[str, Any] = {"port": port, "arm": arm}
    if calibration is not None:
        out["calibration"] = calibration
    opts = dict(scenario_plant_options)
    theta0 = opts.pop("theta0", 0.0)
    x0 = opts.pop("x0", 0.0)
    if not isinstance(theta0, (int, float)) or isinstance(theta0, bool) or \
            not math.isfinite(theta0):
        raise ConfigError("plant_options.theta0", "a finite angle [rad]", theta0)
    if abs(_wrapped(theta0 - math.pi)) <= HANGING_TOLERANCE_RAD:
        out["initial"] = "hanging"
    elif abs(_wrapped(theta0)) <= UPRIGHT_TOLERANCE_RAD:
        out["initial"] = "upright"
    else:
        raise ConfigError("plant_options.theta0", f"pi (hanging at rest, +-"
                          f"{HANGING_TOLERANCE_RAD} rad) or |theta0| <= {UPRIGHT_TOLERANCE_RAD} "
                          "rad (held upright) on hardware: a rig cannot start elsewhere", theta0)
    if not isinstance(x0, (int, float)) or isinstance(x0, bool) or \
            not abs(x0) <= CENTRED_TOLERANCE_M:
        raise ConfigError("plant_options.x0", f"|x0| <= {CENTRED_TOLERANCE_M} m on hardware "
                          "(reset() centres the cart)", x0)
    for name, value in opts.items():
        if name in PASSED:
            if name == "force_limit_n" and not (isinstance(value, (int, float))
                                                and math.isfinite(value)):
                raise ConfigError("plant_options.force_limit_n",
                                  "a finite force limit [N] on hardware", value)
            out[name] = value
        elif name in NEUTRAL:
            if value != NEUTRAL[name]:
                raise ConfigError(f"plant_options.{name}", f"{NEUTRAL[name]!r} on hardware (a "
                                  "simulation option the rig cannot do)", value)
        elif name in REFUSED:
            raise ConfigError(f"plant_options.{name}", f"absent on hardware: {REFUSED[name]}",
                              value)
        else:
            raise ConfigError(f"plant_options.{name}", "an option the hardware backend knows",
                              value)
    out.update(session or {})
    return out


def hardware_scenario(config: dict, port: str, arm: bool, calibration: str | None,
                      session: dict | None = None) -> dict:
    """A copy of the scenario ``config`` whose plant is the rig (``plant = "hardware"``);
    ``session`` holds link options (:func:`session_options`) that override the scenario's.

    Raises :class:`~ftsmc.errors.ConfigError` for a scenario that is not a cart-pendulum one.
    """
    if config.get("plant") not in ("mujoco", "hardware"):
        raise ConfigError("scenario.plant", "a cart-pendulum rig scenario (plant 'mujoco') for "
                          "--backend hardware", config.get("plant"))
    out = copy.deepcopy(config)
    options = dict(out.get("plant_options", {}))
    if out["plant"] == "hardware":  # written for the rig already: only the session changes
        options.update(port=port, arm=arm)
        if calibration is not None:
            options["calibration"] = calibration
        options.update(session or {})
        out["plant_options"] = options
        return out
    out["plant"] = "hardware"
    out["plant_options"] = hardware_plant_options(options, port, arm, calibration, session)
    return out
