"""The one plant interface every cart-pendulum backend implements.

Every cart-pendulum plant -- the analytic reduced pendulum (Eq. 42), the MuJoCo rig and the
hardware adapter -- is a :class:`dm_env.Environment` with exactly this interface. This module is
the single place where it is written down; the conformance tests in
``tests/test_interface_conformance.py`` check every backend against it.

Observation (``observation_spec()``), an ``OrderedDict`` of scalar ``float64`` arrays, shape ``()``:

============  ======  ==========================================================================
name          unit    meaning
============  ======  ==========================================================================
``theta``     rad     pole angle from upright, counter-clockwise positive in the front view
                      (x to the right, z up): positive when the tip leans toward -x.
                      Hanging down is ``theta = pi``. Not wrapped by the plant.
``theta_dot`` rad/s   pole angular velocity.
``x``         m       cart position along the rail, 0 at the rail centre, +x to the right.
``x_dot``     m/s     cart velocity.
============  ======  ==========================================================================

Action (``action_spec()``): shape ``(1,)``, ``float64``, name ``force_n``: the horizontal force on
the cart along +x in newtons. A ``BoundedArray`` with bounds ``[-force_limit_n, +force_limit_n]``
when the force limit is finite, a plain ``Array`` when it is ``inf`` (dm_env has no unbounded
``BoundedArray``: its bounds would be ``-inf``/``inf``, which is not a valid command).
Every plant checks the raw action before any conversion with
:func:`ftsmc.envs.safety.command_from_action`: a real number, a plain float or integer numpy array
of shape ``(1,)`` or a list or tuple of one real number; anything else (complex, string, bytes,
bool, masked, object, ``None``, a wrong shape) raises :class:`ftsmc.envs.safety.UnsafeCommandError`
and nothing is sent (``docs/guard.md``).
With this sign convention the paper's Eq. (42) holds with ``u = force_n`` (see paper note 13): a
positive force accelerates the cart toward +x and swings the pole toward positive theta.

Timing: ``control_timestep()`` returns the control period in seconds (default 1 ms). The
observation returned by ``reset()`` and by each ``step(action)`` is the (measured) state at the
time ``env.time`` that the step ends on, as on hardware; the action is held (zero-order hold)
over the following control period.

Time steps: ``reward`` is ``0.0`` (these are control plants, not RL tasks; the Gymnasium task
``ftsmc.envs.gym_env`` defines one). A ``FIRST`` step (``reset()``) has reward and discount
``None``. ``discount`` is ``1.0`` on every ``MID`` step and on a ``LAST`` step that ends the run at
the configured duration (a truncation: the plant could go on). It is ``0.0`` on a ``LAST`` step that
ends the run for any other reason -- a safety stop of the guard, a non-finite plant state -- a
termination: the plant may not go on. A run ends (``StepType.LAST``) when the plant reports
``stop_reason``; ``env.stop_reason`` then holds a one-line reason, else ``None``. The hardware
adapter follows the same rule (``tests/test_dm_env_conformance.py`` checks every plant).

Stopped until reset (one rule for every plant, a deliberate deviation from dm_env, whose
convention makes a ``step()`` on a fresh plant or after ``LAST`` a reset): ``step()`` before the
first ``reset()``, after a ``LAST`` step, after a refused command or after any ``step()`` that
raised raises :class:`ftsmc.envs.safety.PlantStoppedError` ("stopped: call reset() before
step() (...)", a :class:`ftsmc.errors.RunStoppedError`) and sends nothing. On hardware an
automatic reset would re-arm the motor and drive the cart home with nobody asking for it, so
only an explicit ``reset()`` arms and homes; the simulated plants follow the same rule so that
code tested in simulation behaves the same on the rig (``tests/test_interface_conformance.py``).

Diagnostics: ``env.diagnostics()`` returns a dict of floats about the last step: always
``force_n`` (the force actually applied after the safety guard; on hardware the device's echo);
simulated backends add what a real rig cannot measure (``theta_ddot`` [rad/s^2] and ``x_ddot``
[m/s^2] of the true plant at the start of the period, ...), the hardware adapter adds link
figures instead. Controllers never read it; loggers and metrics may. Real-time backends also
offer ``env.run_statistics()`` (jitter, late and missed cycles, command success rate), which the
runner merges into the run summary.

The Van der Pol plant (Eq. 39) is not a cart-pendulum: its observation is ``x1`` and ``x2`` and
its action is ``u`` (shape ``(1,)``, unbounded by default: a plain ``Array``), otherwise the same
conventions; so is the Duffing plant's.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np
from dm_env import specs

from ftsmc.errors import ConfigError

# The one check of a raw action (re-exported here, where the action is specified).
from .safety import SafetyGuard, command_from_action

__all__ = [
    "CART_POLE_OBSERVATIONS",
    "CartPolePlant",
    "GuardedPlant",
    "Plant",
    "RealTimePlant",
    "OBSERVATION_UNITS",
    "VDP_OBSERVATIONS",
    "cart_pole_observation_spec",
    "command_from_action",
    "validate_timing",
    "force_action_spec",
    "scalar_observation_spec",
]

@runtime_checkable
class Plant(Protocol):
    """What the experiment layer needs of every plant (a ``dm_env.Environment`` with a clock).

    ``time`` [s] is the plant's clock at the current observation (``k dt`` in simulation, the
    device's tick on hardware); ``stop_reason`` is ``None`` while the run may go on.
    """

    time: float
    stop_reason: str | None

    def reset(self) -> Any: ...

    def step(self, action) -> Any: ...

    def observation_spec(self) -> Mapping[str, specs.Array]: ...

    def action_spec(self) -> specs.Array: ...

    def control_timestep(self) -> float: ...

    def diagnostics(self) -> dict[str, float]: ...


@runtime_checkable
class GuardedPlant(Plant, Protocol):
    """A plant whose commands pass a :class:`~ftsmc.envs.safety.SafetyGuard` (every backend
    here)."""

    guard: SafetyGuard


@runtime_checkable
class RealTimePlant(Plant, Protocol):
    """A plant on a real-time clock (the hardware adapter): it reports cycle statistics
    (jitter, late and missed cycles, link quality), which the runner adds to the summary."""

    def run_statistics(self) -> dict[str, float]: ...


@runtime_checkable
class CartPolePlant(Plant, Protocol):
    """A cart-pendulum plant: observations :data:`CART_POLE_OBSERVATIONS`, action ``force_n``,
    and the nominal parameters a controller should believe unless told otherwise (the paper's,
    or a rig's calibration), an ``ftsmc.models.CartPoleParameters``."""

    nominal_params: Any


#: Observation names of every cart-pendulum backend, in order.
CART_POLE_OBSERVATIONS: tuple[str, ...] = ("theta", "theta_dot", "x", "x_dot")
#: Observation names of the Van der Pol plant, in order.
VDP_OBSERVATIONS: tuple[str, ...] = ("x1", "x2")
#: Unit of every observation name used by any backend.
OBSERVATION_UNITS: dict[str, str] = {
    "theta": "rad",
    "theta_dot": "rad/s",
    "x": "m",
    "x_dot": "m/s",
    "x1": "1",
    "x2": "1/s",
}


def scalar_observation_spec(names: tuple[str, ...]) -> OrderedDict[str, specs.Array]:
    """Observation spec: one scalar float64 array per name, in order."""
    return OrderedDict((n, specs.Array(shape=(), dtype=np.float64, name=n)) for n in names)


def cart_pole_observation_spec() -> OrderedDict[str, specs.Array]:
    """The observation spec every cart-pendulum backend returns."""
    return scalar_observation_spec(CART_POLE_OBSERVATIONS)


def force_action_spec(force_limit_n: float, name: str = "force_n") -> specs.Array:
    """Action spec: the cart force [N] (or the VDP input ``u``), shape ``(1,)``: bounded by
    ``+-force_limit_n``, or a plain :class:`dm_env.specs.Array` when the limit is ``inf``."""
    if force_limit_n == float("inf"):
        return specs.Array(shape=(1,), dtype=np.float64, name=name)
    return specs.BoundedArray(
        shape=(1,), dtype=np.float64, minimum=-force_limit_n, maximum=force_limit_n, name=name
    )


def validate_timing(control_timestep_s, physics_substeps) -> tuple[float, int, float]:
    """``(control period [s], substeps, physics step [s])``, validated for every backend."""
    import math

    dt = control_timestep_s
    if not (isinstance(dt, (int, float)) and not isinstance(dt, bool) and math.isfinite(dt)
            and dt > 0):
        raise ConfigError("control_timestep_s", "0 < control_timestep_s < inf [s]", dt)
    if isinstance(physics_substeps, bool) or not isinstance(physics_substeps, int) \
            or physics_substeps < 1:
        raise ConfigError("physics_substeps", "an integer >= 1", physics_substeps)
    dt = float(control_timestep_s)
    return dt, physics_substeps, dt / physics_substeps
