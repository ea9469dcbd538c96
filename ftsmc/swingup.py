"""Swing-up and balance supervisor for the cart-pendulum (the paper's experiment, Figs. 15-18).

The FTSMC laws act on the reduced theta dynamics (Eq. 42), whose input gain
``b = 2 cos(theta) / (...)`` vanishes at ``|theta| = pi/2`` (paper note 14): they cannot bring the
pole up from hanging. :class:`SwingUpSupervisor` composes

1. an energy-based swing-up (Astrom and Furuta, Automatica 36, 2000) on the pole energy relative
   to upright rest, ``E = 1/2 J theta'^2 + m g L (cos(theta) - 1)`` with ``J = m l^2 / 3`` about
   the pivot: the cart acceleration ``a = sat(k_E (E0 - E) / (m g L) sgn(theta' cos(theta)),
   a_max)`` pumps energy in, since ``dE/dt = m L theta' cos(theta) a`` (theta counter-clockwise
   positive). The target ``E0 = energy_margin * m g L`` starts above upright rest and adapts
   once per swing: down by ``energy_margin_step`` after the pole went over the top without a
   catch (a cart held by friction cannot slow a spinning pole that a disturbance feeds), up
   after it turned back in the upper half outside the catch region (losses the model does not
   know, a pole longer or shorter than nominal), within ``+-energy_margin_max``. A centering
   term ``- k_x x - k_v x'``
   and a rail-approach brake respect the rail; the nominal cart friction is compensated in the
   acceleration-to-force map;
2. a switch to the balance controller when the state is inside its basin of attraction, with
   hysteresis. The catch region is ``|theta| < catch_angle_rad``, ``|theta'| < catch_rate_rad_s``
   and ``|theta + theta' / lambda| < catch_capture_rad``: ``theta + theta'/lambda`` is the
   unstable mode of the upright equilibrium linearised on the nominal model
   (``theta'' = a1 theta + b0 u``, ``lambda = sqrt(a1)``), the part of the state the balance
   controller must fight with a bounded force; a pole falling toward upright on the separatrix
   has almost none of it. The cart needs room too: its stopping point under the outer loop
   (:meth:`SwingUpSupervisor.stopping_point`), with the velocity the catch itself adds
   (:meth:`SwingUpSupervisor.catch_velocity_change`), within ``catch_cart_m`` of the centre.
   The bounds were taken from the FTSMC balance's measured basin on the rig
   (``docs/robustness.md``). A missed catch releases at ``|theta| > release_angle_rad`` and
   the energy controller pumps again. ``release_angle_rad`` is validated to keep
   ``|cos(theta)| >= cos(release_angle)``, so ``b`` is never inverted where it is small;
3. a cart-centering outer loop in balance: the pole reference is the scenario's plus
   ``theta_c = sat(k_cx x + k_cv x' + k_ci int x dt, theta_c_max)`` (leaning toward -x makes the
   cart accelerate toward -x in balance, ``x'' = -g tan(theta)``), smoothed by a critically
   damped second-order filter so the law gets ``(r, r', r'')`` that are continuous. The
   integral term holds the cart at the centre against a constant disturbance, which needs a
   constant lean ``theta*``: without it the cart would settle at ``x = theta* / k_cx``. It is
   frozen while the lean saturates (no wind-up) and bounded by ``theta_c_max / k_ci``. When
   the cart's stopping point comes within ``center_rail_m`` of the rail limit while it heads
   there, the lean brakes with its bound. The inner law gets the pole state predicted
   ``delay_compensation_s`` ahead (:meth:`SwingUpSupervisor.predict_pole`), so a measurement
   delay does not eat its phase margin.

Swing-up commands are cart accelerations turned into forces with the nominal cart-pole model.
Every force is clamped to ``force_limit_n``; the inner law gets the same limit, so saturation
freezes its surface integral and adaptive gains (no wind-up), and it is reset at every catch.
The physical constants (masses, length, gravity, the cart friction to compensate) come from the
nominal parameters and :class:`SupervisorGains`, so identified values replace them there.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from . import swingup_step as _written_once
from . import swingup_step_floats
from .controller import Controller
from .errors import ConfigError
from .law_ops import SCALAR
from .models import CartPoleParameters
from .params import Options, param
from .swingup_step import BALANCE, SWING_UP

__all__ = ["MODES", "SupervisorGains", "SwingUpSupervisor", "upright_linearisation",
           "wrap_angle"]

#: Supervisor modes, as logged (``mode`` column).
MODES = {SWING_UP: "swing-up", BALANCE: "balance"}
#: :func:`ftsmc.swingup_step.supervisor_step` compiled for floats (:mod:`ftsmc.scalar_form`),
#: written into ``ftsmc/swingup_step_floats.py`` by ``scripts/write_float_steps.py``.
_FLOAT_STEP = swingup_step_floats.supervisor_step


def wrap_angle(theta: float) -> float:
    """``theta`` wrapped to ``(-pi, pi]`` [rad]."""
    return math.pi - (math.pi - theta) % (2.0 * math.pi)


def upright_linearisation(params: CartPoleParameters) -> tuple[float, float]:
    """``(a1, b0)`` of Eq. (42) linearised at upright rest: ``theta'' ~= a1 theta + b0 u``
    [1/s^2], [rad/(s^2 N)]."""
    M, m, l = params.total_mass_kg, params.pole_mass_kg, params.pole_length_m
    den = l * (4.0 / 3.0 * M - m)
    return 2.0 * params.gravity_m_s2 * M / den, 2.0 / den


#: Every supervisor constant's bound (the scenario schema's: a bench is metres and seconds).
SUPERVISOR_BOUND = 1e4
_POS = {"low": 0.0, "low_open": True, "high": SUPERVISOR_BOUND}
_NONNEG = {"low": 0.0, "high": SUPERVISOR_BOUND}


@dataclass(frozen=True)
class SupervisorGains(Options):
    """Constants of the supervisor (SI units), one declared field each (:mod:`ftsmc.params`).

    Some need more than their one-line doc:

    energy_margin_step : the target adapts once per swing by this much (in units of ``m g L``):
        down when the pole went over the top without a catch (too much energy: friction or a
        disturbance the model does not know keeps it spinning), up when it turned back in the
        upper half outside the catch region (too little); ``0`` keeps it fixed.
    catch_cart_m : the catch also needs room for its transient: the point where the balance's
        outer loop can stop the cart (:meth:`SwingUpSupervisor.stopping_point`, with the cart
        velocity the catch itself adds) must be within this distance of the centre.
    lean_lag_s : the outer loop's lean needs this long to act on the cart (the pole must first
        lean: non-minimum phase); the stopping point adds ``x' lean_lag_s``.
    delay_compensation_s : in balance the inner law gets the pole state predicted this far
        ahead of the measurement, on the upright linearisation ``theta'' = a1 theta + b0 u``
        driven by the forces of that last stretch (a measurement delay the plan does not know
        otherwise eats the phase margin of the fast inner loop); ``0`` turns it off.
    center_rail_m : rail-aware term of the outer loop: when the cart's stopping point under
        the largest lean, ``x + x'|x'| / (2 g tan(center_max_rad))``, comes within this distance
        of ``rail_limit_m`` while the cart heads there, the lean brakes with its bound (``0``
        turns it off).
    cart_feedforward_rad_s : tracking a theta reference moves the cart: in balance the pole
        follows it only if the cart accelerates by ``a_d = (4/3 L r'' - g sin r) / cos r``.
        The outer loop centres the cart on the trajectory ``a_d / (s + w)^2`` (a doubly
        integrated ``a_d`` washed out at ``w`` = this value, so it cannot drift) instead of on
        x = 0; ``0`` turns the feed-forward off.

    Two relations are :meth:`check`'s (coupled: one bound depends on another field):
    ``energy_margin <= energy_margin_max`` and ``catch_angle_rad < release_angle_rad < 75 deg``.
    """

    PARAM_PREFIX = "supervisor."

    energy_gain: float = param(30.0, "k_E: cart acceleration per unit of missing energy in "
                               "units of m g L", "m/s^2", **_POS)
    energy_margin: float = param(0.05, "E0 / (m g L): the energy target above upright rest at "
                                 "the start", **_NONNEG)
    energy_margin_step: float = param(0.08, "adaptation step of the energy target per swing "
                                      "(units of m g L; 0: fixed)", **_NONNEG)
    energy_margin_max: float = param(0.5, "bound of the adapted energy target (units of m g L, "
                                     ">= energy_margin)", **_NONNEG)
    max_swing_accel_m_s2: float = param(8.0, "a_max of the swing-up", "m/s^2", **_POS)
    swing_center_kx: float = param(12.0, "cart centering stiffness in swing-up", "1/s^2",
                                   **_NONNEG)
    swing_center_kv: float = param(4.0, "cart centering damping in swing-up", "1/s",
                                   **_NONNEG)
    catch_angle_rad: float = param(0.6, "catch region: |theta| below this", "rad", **_POS)
    catch_rate_rad_s: float = param(4.0, "catch region: |theta'| below this", "rad/s", **_POS)
    catch_capture_rad: float = param(0.15, "catch region: |theta + theta'/lambda| below this",
                                     "rad", **_POS)
    catch_cart_m: float = param(0.25, "catch region: the balance's stopping point within this "
                                "of the centre", "m", **_POS)
    release_angle_rad: float = param(0.9, "back to swing-up beyond this |theta| (catch_angle_rad"
                                     " < this < 75 deg)", "rad", **_POS)
    center_kx_rad_m: float = param(0.15, "outer-loop lean per metre of cart offset", "rad/m",
                                   **_NONNEG)
    center_kv_rad_s_m: float = param(0.25, "outer-loop lean per m/s of cart velocity",
                                     "rad s/m", **_NONNEG)
    center_ki_rad_s_m: float = param(0.05, "outer-loop integral gain", "rad/(m s)", **_NONNEG)
    center_max_rad: float = param(0.3, "bound of the outer-loop lean", "rad", **_POS)
    center_rail_m: float = param(0.05, "rail-aware braking band of the outer loop (0: off)",
                                 "m", **_NONNEG)
    lean_lag_s: float = param(0.25, "time the lean needs to act on the cart", "s", **_NONNEG)
    delay_compensation_s: float = param(0.01, "balance predicts the pole state this far ahead "
                                        "(0: off)", "s", **_NONNEG)
    reference_filter_rad_s: float = param(8.0, "natural frequency of the reference smoothing "
                                          "filter", "rad/s", **_POS)
    cart_feedforward_rad_s: float = param(0.2, "wash-out of the cart feed-forward of a theta "
                                          "reference (0: off)", "rad/s", **_NONNEG)
    rail_brake_m: float = param(0.1, "in swing-up, the cart is braked within this of "
                                "rail_limit_m", "m", **_NONNEG)
    rail_limit_m: float = param(0.4, "the soft rail limit the supervisor keeps away from", "m",
                                **_POS)
    cart_friction_n: float = param(0.1, "nominal cart Coulomb friction, compensated in "
                                   "swing-up", "N", **_NONNEG)
    cart_damping_ns_m: float = param(0.1, "nominal cart viscous damping, compensated in "
                                     "swing-up", "N s/m", **_NONNEG)
    friction_velocity_m_s: float = param(0.01, "the Coulomb compensation is F_c tanh(x' / "
                                         "this)", "m/s", **_POS)

    def check(self) -> None:
        """The coupled checks (each bound depends on another field), after the declarations'."""
        if not self.energy_margin_max >= self.energy_margin:
            raise ConfigError("supervisor.energy_margin_max",
                              f"energy_margin ({self.energy_margin}) <= energy_margin_max < inf",
                              self.energy_margin_max)
        if not self.catch_angle_rad < self.release_angle_rad < math.radians(75):
            raise ConfigError(
                "supervisor.release_angle_rad",
                f"catch_angle_rad ({self.catch_angle_rad}) < release_angle_rad < 75 deg "
                "(keeps |cos theta| >= 0.26 where FTSMC inverts b)", self.release_angle_rad)


#: The :class:`SupervisorGains` fields, read by the step under their own names.
SUPERVISOR_GAIN_NAMES = tuple(f.name for f in dataclasses.fields(SupervisorGains))


class SupervisorConstants:
    """What a supervisor step reads (floats for one supervisor, ``(N,)`` arrays for a batch):
    every :class:`SupervisorGains` field, the nominal constants (``m, M, L, g, J, mgl``,
    ``upright_rate_s``, the stopping gain ``stop_gain``, the upright linearisation ``a1, b0``),
    the force limit ``u_limit``, ``dt`` [s], each instance's prediction periods ``steps`` and
    their largest ``horizon`` (a Python int; ``uniform_steps`` when every instance predicts
    over all of it), and ``feedforward`` / ``integral`` (whether the
    cart feed-forward and the centering integral are on) with the integral's bound."""

    def __init__(self, *, dt: float, horizon: int, uniform_steps: bool, **numbers):
        self.dt, self.horizon, self.uniform_steps = float(dt), int(horizon), bool(uniform_steps)
        for name, value in numbers.items():
            setattr(self, name, value)
        self.minus_u_limit = -self.u_limit
        self.minus_int_bound = -self.int_bound
        self.minus_energy_margin_max = -self.energy_margin_max


class _InnerLaw:
    """The inner law of one supervisor as the step calls it (``step_where`` / ``reset_where``
    with a mask that is a plain bool here: the step calls them only where it holds)."""

    __slots__ = ("law",)

    def __init__(self, law):
        self.law = law

    def reset_where(self, mask) -> None:
        self.law.reset()

    def step_where(self, mask, t, x1, x2, r, r_dot, r_ddot):
        law = self.law
        return law.compute(t, x1, x2, r, r_dot, r_ddot), law.internals()


class SwingUpSupervisor(Controller):
    """Swing-up, catch and balance with an inner law on the reduced theta dynamics.

    Parameters
    ----------
    law : the law used near upright (an FTSMC law of :mod:`ftsmc.laws`, or any controller with
        ``compute(t, x1, x2, r, r', r'')``, ``reset``, ``internals`` and ``internal_fields``,
        e.g. an LQR baseline for comparison); its model is the reduced pendulum.
    params : nominal cart-pole parameters (energy, catch region, acceleration-to-force map).
    gains : :class:`SupervisorGains`.
    dt : control period [s]; force_limit_n : actuator limit [N]. Neither has a default of its
        own: ``None`` takes the inner law's (which :func:`ftsmc.factory.make_controller` took from
        the plant), so the supervisor, its law and the plant run on one period and one limit.

    Call :meth:`compute_cart_pole` with the full observation; ``compute`` (theta only) is not
    enough for this controller and raises.
    """

    name = "supervisor"
    uses_cart_state = True

    def __init__(self, law, params: CartPoleParameters | None = None,
                 gains: SupervisorGains | None = None, dt: float | None = None,
                 force_limit_n: float | None = None):
        dt = law.dt if dt is None else dt
        force_limit_n = law.u_limit if force_limit_n is None else force_limit_n
        if not math.isfinite(force_limit_n):
            raise ConfigError("controller.u_limit", "a finite force limit [N] for 'supervisor' "
                              "(default: the plant's force_limit_n)", force_limit_n)
        super().__init__(dt, force_limit_n)
        self.law = law
        self.model = law.model
        if law.u_limit > force_limit_n:
            law.u_limit = float(force_limit_n)
        self.params = params if params is not None else CartPoleParameters()
        self.gains = gains if gains is not None else SupervisorGains()
        p = self.params
        self._m, self._M, self._L, self._g = (p.pole_mass_kg, p.total_mass_kg, p.half_length_m,
                                              p.gravity_m_s2)
        self._J = p.pole_inertia_pivot_kgm2
        self._mgl = self._m * self._g * self._L
        a1, b0 = upright_linearisation(p)
        self._a1, self._b0 = a1, b0
        #: Control periods the balance's pole state is predicted ahead.
        self.prediction_steps = int(round(self.gains.delay_compensation_s / dt))
        #: Rate [1/s] of the unstable mode of upright rest on the nominal model.
        self.upright_rate_s = math.sqrt(a1)
        # 1 / (2 a) of the cart's stopping distance, with a the acceleration the largest lean
        # of the outer loop gives in balance (x'' = -g tan(theta)).
        self._stop_gain = 0.5 / (self._g * math.tan(self.gains.center_max_rad))
        self.name = f"supervisor+{law.name}"
        self.internal_fields = ("mode", "energy_j", "theta_ref", "theta_ref_dot",
                                *law.internal_fields)
        self.reset()

    @property
    def upright_linearisation(self) -> tuple[float, float]:
        """``(a1, b0)`` of :func:`upright_linearisation` on the nominal parameters, which the
        delay prediction integrates (read-only)."""
        return self._a1, self._b0

    def supervisor_constants(self) -> SupervisorConstants:
        """The numbers :func:`ftsmc.swingup_step.supervisor_step` reads, as floats."""
        g = self.gains
        numbers = {name: float(getattr(g, name)) for name in SUPERVISOR_GAIN_NAMES}
        return SupervisorConstants(
            dt=self.dt, horizon=self.prediction_steps, feedforward=g.cart_feedforward_rad_s > 0.0,
            integral=g.center_ki_rad_s_m > 0.0, m=self._m, M=self._M, L=self._L, g=self._g,
            J=self._J, mgl=self._mgl, upright_rate_s=self.upright_rate_s,
            stop_gain=self._stop_gain, a1=self._a1, b0=self._b0, u_limit=self.u_limit,
            steps=float(self.prediction_steps), uniform_steps=True,
            int_bound=(g.center_max_rad / g.center_ki_rad_s_m if g.center_ki_rad_s_m > 0.0
                       else math.inf), **numbers)

    def reset(self) -> None:
        self.law.reset()
        self.saturated = False
        self._constants = self.supervisor_constants()
        self._inner = _InnerLaw(self.law)
        g = self.gains
        # mode, switches, the smoothed lean and its rate, the cart trajectory the reference
        # demands (x, x'), the integral of the centering error [m s], the last forces oldest
        # first [N], the adapted energy target E0 / (m g L), whether the pole went through the
        # lower half since the last adaptation, and the last wrapped theta and theta' in
        # swing-up
        self._state = (SWING_UP, 0, 0.0, 0.0, 0.0, 0.0, 0.0, (0.0,) * self.prediction_steps,
                       g.energy_margin, False, math.pi, 0.0)
        self._last = (0.0,) * len(self.internal_fields)
        self._nan_law = (math.nan,) * len(self.law.internal_fields)

    @property
    def mode(self) -> int:
        """``0`` swing-up, ``1`` balance (:data:`MODES`)."""
        return self._state[0]

    @property
    def switches(self) -> int:
        """Mode switches since the last reset."""
        return self._state[1]

    @property
    def energy_margin(self) -> float:
        """The adapted energy target E0 / (m g L)."""
        return self._state[8]

    def energy(self, theta: float, theta_dot: float) -> float:
        """Pole energy relative to upright rest [J] (:func:`ftsmc.swingup_step.pole_energy`)."""
        return _written_once.pole_energy(SCALAR, self._constants, theta, theta_dot)

    def in_catch_region(self, theta: float, theta_dot: float, x: float, x_dot: float) -> bool:
        """Whether the balance controller takes over at this state (theta wrapped;
        :func:`ftsmc.swingup_step.in_catch_region`)."""
        return bool(_written_once.in_catch_region(SCALAR, self._constants, theta, theta_dot,
                                                  x, x_dot))

    def stopping_point(self, x: float, x_dot: float) -> float:
        """Where the balance's outer loop can stop the cart [m]
        (:func:`ftsmc.swingup_step.stopping_point`)."""
        return _written_once.stopping_point(SCALAR, self._constants, x, x_dot)

    def catch_velocity_change(self, theta: float, theta_dot: float) -> float:
        """Cart velocity change [m/s] that bringing the pole from ``(theta, theta')`` to
        upright rest costs (:func:`ftsmc.swingup_step.catch_velocity_change`). The catch needs
        the cart's stopping point after it inside the rail room, not only before it."""
        return _written_once.catch_velocity_change(SCALAR, self._constants, theta, theta_dot)

    def force_for_acceleration(self, theta: float, theta_dot: float, accel: float) -> float:
        """Cart force [N] that gives cart acceleration ``accel`` [m/s^2] on the nominal model
        (:func:`ftsmc.swingup_step.force_for_acceleration`)."""
        return _written_once.force_for_acceleration(SCALAR, self._constants, math.cos(theta),
                                                    math.sin(theta), theta_dot, accel)

    def compute(self, t, x1, x2, r, r_dot, r_ddot):
        raise TypeError("SwingUpSupervisor needs the cart state: call compute_cart_pole()")

    def compute_cart_pole(self, t: float, theta: float, theta_dot: float, x: float,
                          x_dot: float, r: float, r_dot: float, r_ddot: float) -> float:
        """Force [N] for the full state and the pole reference ``(r, r', r'')`` [rad...]:
        :func:`ftsmc.swingup_step.supervisor_step`, written once, compiled for floats."""
        try:
            u, self.saturated, self._state, signals, law_internals = _FLOAT_STEP(
                SCALAR, self._constants, self._state, self._inner, t, theta, theta_dot, x,
                x_dot, r, r_dot, r_ddot)
        except OverflowError:  # a float ** overflowed: as written, where a power gives inf
            u, self.saturated, self._state, signals, law_internals = _written_once.supervisor_step(
                SCALAR, self._constants, self._state, self._inner, t, theta, theta_dot, x,
                x_dot, r, r_dot, r_ddot)
        self._last = (float(self._state[0]), *signals,
                      *(self._nan_law if law_internals is None else law_internals))
        return u

    def flat_state(self) -> list[float]:
        """The supervisor's state and its law's (:meth:`FTSMCLaw.flat_state`) as floats, in
        the order of the compiled step's state
        (:class:`ftsmc.compiled.supervisor_kernel.SupervisorKernel`)."""
        s = self._state
        return [float(v) for v in (*s[:7], *s[7], *s[8:])] + self.law.flat_state()

    def set_flat_state(self, values, saturated: bool, internals) -> None:
        """The inverse of :meth:`flat_state`, with the last period's ``saturated`` and
        :meth:`internals` (the native loop's periods written back)."""
        h = self.prediction_steps
        s = values[:11 + h]
        self._state = (int(s[0]), int(s[1]), *s[2:7], tuple(s[7:7 + h]), s[7 + h],
                       bool(s[8 + h]), s[9 + h], s[10 + h])
        self.law.set_flat_state(values[11 + h:])
        self.saturated = bool(saturated)
        self._last = tuple(internals)

    def predict_pole(self, th: float, theta_dot: float) -> tuple[float, float]:
        """``(theta, theta')`` [rad, rad/s] ``prediction_steps`` periods after the measured
        ones, on the upright linearisation driven by the forces of those periods (explicit
        Euler at ``dt``), as the balance predicts them."""
        a1, b0, dt = self._a1, self._b0, self.dt
        for u in self._state[7]:
            th, theta_dot = th + dt * theta_dot, theta_dot + dt * (a1 * th + b0 * u)
        return th, theta_dot

    def internals(self):
        return self._last
