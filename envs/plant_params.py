"""The parameters every plant shares, declared once: the control period, the substeps, the
horizon and the safety guard's limits (:class:`ftsmc.params.Param`).

The MuJoCo rig's and the hardware adapter's options dataclasses declare these fields with
:meth:`~ftsmc.params.Param.field`, the analytic plants and the guard take their defaults from
here, and the scenario schema generates its tables from them, so each default, unit and bound is
written in this file only. Controllers take the period and the force limit from the plant they
drive (:func:`ftsmc.factory.make_controller`), never a default of their own.

Bounds are physical: a control period is 50 us to 1 s, a run at most a day, a bench's force
tens of newtons (10 kN is a typo, not an experiment).
"""

from __future__ import annotations

import math

from ftsmc.params import Param

__all__ = ["CONTROL_TIMESTEP_S", "DURATION_S", "FORCE_LIMIT_N", "NONFINITE", "PHYSICS_SUBSTEPS",
           "RATE_LIMIT_N_PER_S", "SOFT_RAIL_LIMIT_M", "THETA0", "THETA_DOT0", "VELOCITY_CUTOFF_HZ",
           "VELOCITY_ESTIMATOR",
           "X0", "X_DOT0"]

#: The control period [s]: 1 kHz, the rig's and the paper's step.
#: The rigs of one batch step together, so they share the period and the substeps.
CONTROL_TIMESTEP_S = Param("control period", "s", low=5e-5, high=1.0, hardware="passed",
                           per_rig=False, default=1e-3)
PHYSICS_SUBSTEPS = Param("integration steps per control period", kind="integer", low=1,
                         high=1000, hardware="neutral", hardware_value=1, per_rig=False,
                         default=1)
#: ``None``: the plant never ends an episode by itself (a scenario sets its duration).
DURATION_S = Param("horizon (set from the scenario's duration_s)", "s", low=0.0, low_open=True,
                   high=86_400.0, optional=True, hardware="passed", default=None)
#: The guard's force limit [N] on the MuJoCo rig and the rig (the analytic cart-pole: ``inf``).
FORCE_LIMIT_N = Param("force limit of the safety guard", "N", low=0.0, low_open=True,
                      high=1e4, allow_inf=True, hardware="passed", default=20.0)
#: ``None``: the plant's own default (5 cm inside the end stops on the finite rail).
SOFT_RAIL_LIMIT_M = Param("|x| beyond which the guard stops the run", "m", low=0.0,
                          low_open=True, high=1e3, allow_inf=True, optional=True,
                          hardware="passed", default=None)
RATE_LIMIT_N_PER_S = Param("force rate limit of the guard", "N/s", low=0.0, low_open=True,
                           high=1e7, allow_inf=True, hardware="passed", imperfection=True,
                           default=math.inf)
NONFINITE = Param("what a NaN/inf command does", kind="choice", options=("raise", "stop"),
                  hardware="passed", default="raise")

# The initial state of a cart-pendulum (a rig starts it hanging or upright: ``initial``).
_POSITION = {"low": -100.0, "high": 100.0, "hardware": "initial", "default": 0.0}
# The initial rates reach MuJoCo's divergence check (1e10) on purpose in the tests.
_RATE = {"low": -1e12, "high": 1e12, "hardware": "neutral", "hardware_value": 0.0,
         "default": 0.0}
THETA0 = Param("pole angle from upright", "rad", **_POSITION)
THETA_DOT0 = Param("pole rate", "rad/s", **_RATE)
X0 = Param("cart position", "m", **_POSITION)
X_DOT0 = Param("cart velocity", "m/s", **_RATE)

#: The velocity-from-counts filter of the rig's sensors and the hardware adapter's estimator
#: (``None``: no filter).
VELOCITY_CUTOFF_HZ = Param("velocity filter cutoff", "Hz", low=0.1, high=1e4, optional=True,
                           imperfection=True, hardware="passed", default=50.0)
#: How velocities come from encoder counts (:data:`ftsmc.envs.sensors.VELOCITY_ESTIMATORS`):
#: ``lowpass``, the first-order filter at the cutoff, or ``observer``, the critically damped
#: alpha-beta observer with both poles at the cutoff (coarse encoders).
VELOCITY_ESTIMATOR = Param("velocity estimator of the counts", kind="choice",
                           options=("lowpass", "observer"), imperfection=True,
                           hardware="passed", default="lowpass")
