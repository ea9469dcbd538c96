"""Analytic plants of the paper, integrated by fixed-step RK4 with a zero-order-held command.

* :class:`VanDerPolPlant`: the forced Van der Pol circuit, Eq. (39), Example 1.
* :class:`ReducedPendulumPlant`: the cart-pendulum whose pole obeys Eq. (42) exactly (plus the
  disturbance ``d`` in the theta channel) and whose cart obeys the full frictionless cart-pole
  equation, so it exposes the same observation (theta, theta_dot, x, x_dot) as the MuJoCo rig
  and the hardware adapter (see :mod:`ftsmc.envs.interface`).

Each control period of ``control_timestep_s`` is integrated in ``physics_substeps`` RK4 steps
with the command held constant (zero-order hold). The disturbance is evaluated at every RK4 stage
with the held command.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from collections import OrderedDict

import dm_env
import numpy as np

from ftsmc.disturbances import Disturbance, make_disturbance
from ftsmc.errors import ConfigError
from ftsmc.models import DuffingModel, ReducedPendulumModel, VanDerPolModel

from .analytic_options import DuffingOptions, PendulumOptions, VdpOptions
from .interface import (
    CART_POLE_OBSERVATIONS,
    VDP_OBSERVATIONS,
    command_from_action,
    force_action_spec,
    scalar_observation_spec,
)
from .plant_params import CONTROL_TIMESTEP_S, DURATION_S, PHYSICS_SUBSTEPS
from .safety import SafetyGuard, stop_cause, stopped_error

# The shared declarations' defaults (ftsmc.envs.plant_params), written once there.
_DT, _SUBSTEPS = CONTROL_TIMESTEP_S.default, PHYSICS_SUBSTEPS.default

__all__ = [
    "DuffingPlant",
    "ReducedPendulumPlant",
    "SecondOrderPlant",
    "VanDerPolPlant",
]


class _AnalyticPlant(dm_env.Environment):
    """Common timing, reset and time-step logic; subclasses give the RK4 right-hand side."""

    _observation_names: tuple[str, ...] = ()

    def __init__(self, control_timestep_s: float, physics_substeps: int, duration_s,
                 disturbance, force_limit_n: float, guard: SafetyGuard | None):
        # The shared declarations' checks: a plant built from its options passes them again
        # unchanged; a SecondOrderPlant built directly gets the same sentences.
        self._dt = CONTROL_TIMESTEP_S.check("control_timestep_s", control_timestep_s)
        self._substeps = PHYSICS_SUBSTEPS.check("physics_substeps", physics_substeps)
        self._h = self._dt / self._substeps
        self._duration = DURATION_S.check("duration_s", duration_s)
        if not (isinstance(force_limit_n, (int, float)) and force_limit_n > 0
                and not math.isnan(force_limit_n)):
            raise ConfigError("force_limit_n", "force_limit_n > 0 (inf allowed)", force_limit_n)
        self._force_limit = float(force_limit_n)
        self.disturbance: Disturbance = make_disturbance(disturbance)
        self.guard = guard if guard is not None else SafetyGuard(force_limit_n=self._force_limit)
        self._obs_spec = scalar_observation_spec(self._observation_names)
        self.time = 0.0
        self.stop_reason: str | None = None
        self._steps = 0
        self._state: list[float] = []
        self._diag: dict[str, float] = {}

    # -- dm_env.Environment -------------------------------------------------------------
    def observation_spec(self):
        return self._obs_spec

    def control_timestep(self) -> float:
        """Control period [s]."""
        return self._dt

    def reset(self) -> dm_env.TimeStep:
        self.time = 0.0
        self._steps = 0
        self.stop_reason = None
        self.guard.reset()
        self._state = list(self._initial_state())
        self._diag = {}
        return dm_env.restart(self._observation())

    def step(self, action) -> dm_env.TimeStep:
        """Hold ``action`` (one real number, checked raw by
        :func:`~ftsmc.envs.safety.command_from_action`) for one control period.

        Raises :class:`~ftsmc.envs.safety.PlantStoppedError` before the first :meth:`reset`,
        after ``LAST`` and after a step that raised (a refused command included): unlike dm_env's
        convention, a stopped plant waits for an explicit reset (:mod:`ftsmc.envs.interface`).
        """
        if self.stop_reason is not None or not self._state:
            raise stopped_error(self.stop_reason)
        try:
            if action.__class__ is not float:
                action = command_from_action(action)
            u, stop = self.guard.filter(action, self._guard_position())
            self._advance(u)
        except BaseException as exc:
            # A refused command or a failure ends the run: step() waits for reset().
            self.stop_reason = stop_cause(exc)
            raise
        self._steps += 1
        self.time = self._steps * self._dt
        obs = self._observation()
        if stop is not None:
            self.stop_reason = stop
        elif not all(math.isfinite(v) for v in self._state):
            self.stop_reason = "non-finite plant state"
        elif self._duration is not None and self.time >= self._duration - 1e-12:
            self.stop_reason = "duration reached"
        if self.stop_reason is not None:
            return dm_env.termination(0.0, obs) if stop or "non-finite" in self.stop_reason \
                else dm_env.truncation(0.0, obs)
        return dm_env.transition(0.0, obs)

    def diagnostics(self) -> dict[str, float]:
        """True accelerations at the start of the last period, the applied command and the
        guard's counters (see :mod:`ftsmc.envs.interface`)."""
        return dict(self._diag)

    # -- integration ----------------------------------------------------------------------
    def _advance(self, u: float) -> None:
        try:
            self._state = self._integrate(u, self._rhs)
        except ValueError:
            # A domain error: the period again, with the stages that overflowed read as nan
            # (the hot path pays nothing for the check)
            self._state = self._integrate(u, self._finite_rhs)

    def _integrate(self, u: float, rhs) -> list:
        """The state after one control period of RK4 substeps from the current one."""
        h = self._h
        y = self._state
        t = self.time
        n = len(y)
        for i in range(self._substeps):
            k1 = rhs(t, y, u)
            if i == 0:
                self._record(y, k1, u)
            k2 = rhs(t + 0.5 * h, [y[j] + 0.5 * h * k1[j] for j in range(n)], u)
            k3 = rhs(t + 0.5 * h, [y[j] + 0.5 * h * k2[j] for j in range(n)], u)
            k4 = rhs(t + h, [y[j] + h * k3[j] for j in range(n)], u)
            y = [y[j] + h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]) for j in range(n)]
            t += h
        return y

    def _finite_rhs(self, t, y, u):
        """:meth:`_rhs`, or nan where an RK stage of a diverging run is no longer finite:
        ``math.sin`` and ``math.cos`` raise on an infinite angle, and the step then ends the
        run as "non-finite plant state", as it does for a state that overflowed at the end of a
        period. A domain error at a finite state is the model's own: raised (:meth:`_advance`
        runs a period with it only after a domain error)."""
        try:
            return self._rhs(t, y, u)
        except ValueError:
            if all(map(math.isfinite, y)):
                raise
            return [math.nan] * len(y)

    def _observation(self) -> OrderedDict[str, np.float64]:
        # The spec's own type (an OrderedDict), as dm_env's conformance tests expect.
        return OrderedDict((name, np.float64(v)) for name, v in zip(
            self._observation_names, self._state, strict=True))

    def _guard_position(self) -> float:
        return 0.0

    def _initial_state(self):
        raise NotImplementedError

    def _rhs(self, t, y, u):
        raise NotImplementedError

    def _record(self, y, dy, u) -> None:
        raise NotImplementedError


class SecondOrderPlant(_AnalyticPlant):
    """Any plant of form (1) given its TRUE model ``(f, b)``: ``x1' = x2``,
    ``x2' = f(x, t) + b(x, t) u + d(t, x, u)``. Observation ``x1``, ``x2``; action ``u``.

    Parameters
    ----------
    model : a :class:`ftsmc.models.NominalModel` used as the plant's truth.
    x0 : initial state ``(x1, x2)``.
    disturbance : a :func:`ftsmc.disturbances.make_disturbance` spec.
    control_timestep_s : control period [s]; physics_substeps : RK4 steps per period.
    duration_s : run length [s] after which the time step is LAST (``None`` = unlimited).
    u_limit : magnitude limit of ``u`` applied by the safety guard (``inf`` = none).
    """

    _observation_names = VDP_OBSERVATIONS

    def __init__(self, model, x0=(0.0, 0.0), disturbance="none",
                 control_timestep_s: float = _DT, physics_substeps: int = _SUBSTEPS,
                 duration_s=None, u_limit: float = math.inf):
        self.model = model
        x0 = tuple(float(v) for v in x0)
        if len(x0) != 2 or not all(math.isfinite(v) for v in x0):
            raise ConfigError("x0", "two finite numbers (x1, x2)", x0)
        self._x0 = x0
        super().__init__(control_timestep_s, physics_substeps, duration_s, disturbance,
                         u_limit, None)
        self._action_spec = force_action_spec(self._force_limit, name="u")

    def action_spec(self):
        return self._action_spec

    def _initial_state(self):
        return self._x0

    def _rhs(self, t, y, u):
        x1, x2 = y
        f, b = self.model.f_b(x1, x2, t)
        return (x2, f + b * u + self.disturbance(t, x1, x2, u))

    def _record(self, y, dy, u):
        self._diag = {"x2_dot": dy[1], "u": u}


class VanDerPolPlant(SecondOrderPlant):
    """Forced Van der Pol circuit, Eq. (39):
    ``x1' = x2``, ``x2' = -2 x1 + 3 (1 - x1^2) x2 + u + d``.

    Options: :class:`~ftsmc.envs.analytic_options.VdpOptions` (``x0`` defaults to the paper's
    ``(1.5, 4)`` and ``disturbance`` to its sinusoid ``"paper-vdp"``; ``mu`` and ``stiffness``
    are the ``3`` and ``2`` of Eq. (38)), as :class:`SecondOrderPlant`.
    """

    def __init__(self, **plant_options):
        o = VdpOptions(**plant_options)
        super().__init__(VanDerPolModel(mu=o.mu, stiffness=o.stiffness), o.x0, o.disturbance,
                         o.control_timestep_s, o.physics_substeps, o.duration_s, o.u_limit)


class DuffingPlant(SecondOrderPlant):
    """Forced Duffing oscillator (:class:`ftsmc.models.DuffingModel`), a plant the paper never
    uses: it shows the laws drive a new plant of form (1) with no controller change. Options:
    :class:`~ftsmc.envs.analytic_options.DuffingOptions`."""

    def __init__(self, **plant_options):
        o = DuffingOptions(**plant_options)
        super().__init__(DuffingModel(o.delta, o.linear_stiffness, o.cubic_stiffness,
                                      o.input_gain), o.x0, o.disturbance, o.control_timestep_s,
                         o.physics_substeps, o.duration_s, o.u_limit)


class ReducedPendulumPlant(_AnalyticPlant):
    """Cart-pendulum with the pole on Eq. (42) plus ``d``, and the frictionless cart equation.

    ``theta'' = f(theta, theta') + b(theta) F + d(t, theta, theta', F)`` and
    ``x'' = (F + m L (cos(theta) theta'' - theta'^2 sin(theta))) / M`` (see
    :meth:`ftsmc.models.CartPoleParameters.cart_acceleration`). The rail is unlimited.

    Options (:class:`~ftsmc.envs.analytic_options.PendulumOptions`)
    ---------------------------------------------------------------
    theta0, theta_dot0, x0, x_dot0 : initial state [rad, rad/s, m, m/s]; the paper's
        ``x(0) = [0.5, -1]`` for the pole and a centred cart at rest by default.
    disturbance : disturbance spec, default the paper's ``"paper-pendulum"``.
    cart_mass_kg, pole_mass_kg, pole_length_m, gravity_m_s2 : the plant's TRUE parameters
        (full rod length, paper note 13); the controller's nominal model may differ.
    force_limit_n : force magnitude limit [N] of the safety guard (``inf`` = none).
    soft_rail_limit_m : the guard stops the run when ``|x|`` exceeds it (``inf`` = never).
    control_timestep_s, physics_substeps, duration_s : as for :class:`VanDerPolPlant`.
    """

    _observation_names = CART_POLE_OBSERVATIONS
    #: Eq. (42) has no cart: ``x`` and ``x_dot`` are the frictionless cart equation's
    #: bookkeeping, so a run's summary leaves out cart metrics (``max_abs_x_m``,
    #: ``rail_margin_m``) unless a finite ``soft_rail_limit_m`` makes ``x`` matter.
    has_cart = False

    def __init__(self, **plant_options):
        o = PendulumOptions(**plant_options)
        self.params = o.cart_pole
        self.model = ReducedPendulumModel(self.params)
        self._init = (o.theta0, o.theta_dot0, o.x0, o.x_dot0)
        guard = SafetyGuard(force_limit_n=o.force_limit_n, soft_rail_limit_m=o.soft_rail_limit_m)
        super().__init__(o.control_timestep_s, o.physics_substeps, o.duration_s, o.disturbance,
                         o.force_limit_n, guard)
        self._action_spec = force_action_spec(self._force_limit)
        self._mL = self.params.pole_mass_kg * self.params.half_length_m
        self._inv_M = 1.0 / self.params.total_mass_kg

    def action_spec(self):
        return self._action_spec

    def _initial_state(self):
        return self._init

    def _guard_position(self) -> float:
        return self._state[2]

    def _integrate(self, u: float, rhs) -> list:
        """One control period of RK4 substeps, as the base class integrates it, unrolled for
        the four states with Eq. (42) inline: the same floating-point operations in the same
        order (bit for bit, ``tests/test_analytic_integrator.py``), without the calls and lists
        per stage, which were about half of the paper's 20 s run. The four stages are written
        out: one local function called per stage made 20,000 steps 25 % slower here (346 ms
        against 276 ms, best of eight alternating). Another ``rhs`` (the domain
        error's :meth:`_finite_rhs`) or a subclass's own :meth:`_rhs` takes the base class's
        loop."""
        if rhs != self._rhs or self._rhs != self._inlined_rhs:
            return super()._integrate(u, rhs)
        two_g_M, m_l, l, four_thirds_M, m = self.model.f_b_constants
        disturbance, mL, inv_M = self.disturbance, self._mL, self._inv_M
        sin, cos = math.sin, math.cos
        h = self._h
        half, sixth = 0.5 * h, h / 6.0
        th, w, x, v = self._state
        t = self.time
        for i in range(self._substeps):
            # each stage: Eq. (42) at (a, b) as ReducedPendulumModel.f_b, then _rhs
            s, c = sin(th), cos(th)
            den = l * (four_thirds_M - m * c * c)
            a1 = (two_g_M * s - m_l * w * w * s * c) / den + 2.0 * c / den * u \
                + disturbance(t, th, w, u)
            xa1 = (u + mL * (c * a1 - w * w * s)) * inv_M
            if i == 0:
                self._record((th, w, x, v), (w, a1, v, xa1), u)
            th2, w2, v2 = th + half * w, w + half * a1, v + half * xa1
            s, c = sin(th2), cos(th2)
            den = l * (four_thirds_M - m * c * c)
            a2 = (two_g_M * s - m_l * w2 * w2 * s * c) / den + 2.0 * c / den * u \
                + disturbance(t + half, th2, w2, u)
            xa2 = (u + mL * (c * a2 - w2 * w2 * s)) * inv_M
            th3, w3, v3 = th + half * w2, w + half * a2, v + half * xa2
            s, c = sin(th3), cos(th3)
            den = l * (four_thirds_M - m * c * c)
            a3 = (two_g_M * s - m_l * w3 * w3 * s * c) / den + 2.0 * c / den * u \
                + disturbance(t + half, th3, w3, u)
            xa3 = (u + mL * (c * a3 - w3 * w3 * s)) * inv_M
            th4, w4, v4 = th + h * w3, w + h * a3, v + h * xa3
            s, c = sin(th4), cos(th4)
            den = l * (four_thirds_M - m * c * c)
            a4 = (two_g_M * s - m_l * w4 * w4 * s * c) / den + 2.0 * c / den * u \
                + disturbance(t + h, th4, w4, u)
            xa4 = (u + mL * (c * a4 - w4 * w4 * s)) * inv_M
            th, w, x, v = (th + sixth * (w + 2.0 * w2 + 2.0 * w3 + w4),
                           w + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4),
                           x + sixth * (v + 2.0 * v2 + 2.0 * v3 + v4),
                           v + sixth * (xa1 + 2.0 * xa2 + 2.0 * xa3 + xa4))
            t += h
        return [th, w, x, v]

    def _rhs(self, t, y, u):
        th, w, _, v = y
        f, b = self.model.f_b(th, w, t)
        th_dd = f + b * u + self.disturbance(t, th, w, u)
        x_dd = (u + self._mL * (math.cos(th) * th_dd - w * w * math.sin(th))) * self._inv_M
        return (w, th_dd, v, x_dd)

    #: The equations :meth:`_integrate` inlines (a subclass's own ``_rhs`` differs from it).
    _inlined_rhs = _rhs

    def _record(self, y, dy, u):
        self._diag = {"theta_ddot": dy[1], "x_ddot": dy[3], "force_n": u}


def _keyword_signature(options: type) -> inspect.Signature:
    """``__init__(self, *, <field>=<default>, ...)`` of a plant built from ``options``."""
    params = [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD)]
    params += [inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=f.default)
               for f in dataclasses.fields(options)]
    return inspect.Signature(params)


# ``ftsmc.envs.plant_options`` lists each plant's keywords: its options' fields.
for _plant, _options in ((VanDerPolPlant, VdpOptions), (DuffingPlant, DuffingOptions),
                         (ReducedPendulumPlant, PendulumOptions)):
    _plant.__init__.__signature__ = _keyword_signature(_options)
