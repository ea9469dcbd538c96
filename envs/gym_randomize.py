"""Domain randomisation of the Gymnasium task: rig options drawn at every ``reset()``.

:class:`Randomization` takes the same parameter tables as a sweep spec's ``[parameters]``
(``docs/sweeps.md``; parsed by :func:`ftsmc.distributions.parse_parameter`, the one
implementation the sweep uses too) and draws them from the env's ``np_random``, in the order
given, so ``reset(seed=s)`` draws the same values every time. The keys are MuJoCo rig options
(:data:`RANDOMIZABLE`), bare (``"cart_mass_scale"``) or as a sweep spec writes them
(``"plant_options.cart_mass_scale"``); a TOML sweep spec's path takes its ``plant_options.*``
parameters (``examples/sweeps/robustness.toml``: the swing-up's robustness box).
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from typing import Any

import numpy as np

from ftsmc.distributions import Parameter, parse_parameter
from ftsmc.errors import ConfigError

__all__ = ["RANDOMIZABLE", "Randomization"]

#: Rig options a ``randomize`` table may draw: masses, length, friction, damping, armature,
#: actuator lag and rate limit, force limit, sensor noise, encoders, delay, disturbances and
#: the initial state (see :class:`ftsmc.envs.mujoco_rig.MujocoCartPendulum` for units).
RANDOMIZABLE = (
    "cart_mass_scale", "pole_mass_scale", "pole_length_scale", "friction_scale", "damping_scale",
    "cart_friction_n", "cart_damping_ns_m", "pivot_damping_nms_rad", "cart_armature_kg",
    "pivot_armature_kgm2", "actuator_time_constant_s", "rate_limit_n_per_s", "force_limit_n",
    "theta_noise_std_rad", "theta_dot_noise_std_rad_s", "x_noise_std_m", "x_dot_noise_std_m_s",
    "pole_counts_per_rev", "cart_counts_per_m", "velocity_from_counts", "velocity_cutoff_hz",
    "measurement_delay_steps", "disturbance", "disturbance_cart_force_n",
    "disturbance_pole_force_n", "disturbance_pole_torque_nm", "theta0", "theta_dot0", "x0",
    "x_dot0",
)
_PREFIX = "plant_options."
#: The largest noise seed drawn for a randomised episode (the rig's ``seed`` bound).
_SEED_HIGH = 2**63 - 1


class Randomization:
    """The parameters of a ``randomize`` option (see the module docstring).

    Parameters
    ----------
    randomize : dict or str or os.PathLike
        ``{option: table}`` with sweep-spec tables (``{uniform = [0.8, 1.2]}``, ...) or fixed
        values, or the path of a TOML sweep spec.
    """

    def __init__(self, randomize: Mapping[str, Any] | str | os.PathLike):
        table = _spec_parameters(randomize) if isinstance(randomize, (str, os.PathLike)) \
            else randomize
        if not isinstance(table, Mapping) or not table:
            raise ConfigError("randomize", "a non-empty dict of rig options -> sweep-spec "
                              "distributions, or a sweep spec's path", randomize)
        params = []
        for key, value in table.items():
            name = key[len(_PREFIX):] if isinstance(key, str) and key.startswith(_PREFIX) \
                else key
            if name not in RANDOMIZABLE:
                raise ConfigError(f"randomize.{key}", "a rig option of RANDOMIZABLE", value)
            params.append(parse_parameter(name, value))
        #: The parsed parameters, in the order they are drawn.
        self.parameters: tuple[Parameter, ...] = tuple(params)

    @property
    def names(self) -> tuple[str, ...]:
        """The options drawn, in order."""
        return tuple(p.key for p in self.parameters)

    def draw(self, rng: np.random.Generator) -> tuple[dict[str, Any], int]:
        """One draw: the option values by name, and the episode's measurement-noise seed (drawn
        last from the same generator)."""
        drawn: dict[str, Any] = {}
        for p in self.parameters:
            drawn[p.key] = p.draw(rng, drawn)
        return drawn, int(rng.integers(_SEED_HIGH))


def _spec_parameters(path: str | os.PathLike) -> dict[str, Any]:
    """The ``plant_options.*`` entries of a sweep spec's ``[parameters]`` table."""
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError("randomize", "the path of a readable TOML sweep spec",
                          f"{os.fspath(path)} ({exc})") from None
    params = data.get("parameters")
    if not isinstance(params, dict):
        raise ConfigError("randomize", "a sweep spec with a [parameters] table", os.fspath(path))
    return {k: v for k, v in params.items() if k.startswith(_PREFIX)}
