"""The FTSMC control laws of the paper over the integral surface of Eqs. (4)-(5).

All four laws share ``u = -b^-1 { f - x2d' + c1 S1 + c2 S2 + k_s s + P(s) + R(s) }`` and differ in
the power reaching term ``P`` and the robust term ``R``:

===================  ================================  ========================================
law                  P(s)                              R(s) and adaptation
===================  ================================  ========================================
:class:`Theorem2`    kappa sgn(s)|s|^eta  (Eq. 13)     chi sgn(s), chi >= D known
:class:`Theorem3`    kappa sgn(s)|s|^eta  (Eq. 17)     chi_hat sgn(s), chi_hat' = psi |s| (18)
:class:`Theorem4`    kappa sgn(s)|s|^eta  (Eq. 25)     chi_hat tanh(phi_hat s), (27)-(28)
:class:`Remark3`     kappa tanh(J s)|s|^eta (Eq. 34)   chi_hat tanh(phi_hat s), (35)-(36)
===================  ================================  ========================================

Corrections and regularisations (each pinned by a test and stated in the reproduction report):

* paper note 1 -- Eqs. (25) and (34) lost an opening brace: as printed,
  ``u = -b^-1 f - x2d' + c1 S1 + ...`` (see :func:`literal_eq34`) diverges. We implement the form
  consistent with (13), (17) and the proof (31): the whole bracket is multiplied by ``-b^-1``.
* paper note 2 -- :class:`Remark3` takes ``power_term="tanh"`` (the paper's Eq. 34, used for its
  figures) or ``"sgn"`` (the stronger finite-time term of Eq. 25).
* paper note 6 -- ``0.25 (e^x + e^-x)^2 = cosh^2(x)`` is evaluated with ``|x|`` capped at
  ``gains.cosh_argument_limit`` so it cannot overflow.
* paper note 7 -- ``sdot / s`` becomes ``sdot s / (s^2 + delta_s^2)``; ``coth(x)`` becomes
  ``tanh(x) / (tanh(x)^2 + delta_c^2)`` (odd, bounded by ``1 / (2 delta_c)``, equal to coth for
  ``|tanh x| >> delta_c``); ``chi_hat^-1`` uses ``max(chi_hat, chi_min)``.
* paper note 8 -- ``sdot^eta`` becomes ``sgn(sdot)|sdot|^eta`` (what the proof step (33) needs).
* paper note 9 -- chi_hat and phi_hat are projected onto ``[chi_min, chi_max]`` and
  ``[phi_min, phi_max]`` after every Euler step; a non-finite rate (only possible when finite
  inputs overflow) leaves the estimate unchanged.
* paper note 10 -- ``sdot`` comes from ``sdot_source``: ``"model"`` uses
  ``f + b u - x2d' + c1 S1 + c2 S2`` with the command being issued; it omits d, so along the
  loop it equals ``-(k_s s + P(s) + R(s))`` and the adaptation never sees the disturbance.
  ``"observer"`` (the default) adds a disturbance estimate to the model's sdot:
  ``d_hat`` is the first-order low-pass (time constant ``sdot_filter_s``, default 20 ms) of the
  residual ``(x2[k] - x2[k-1]) / dt - (f + b u)[k-1]``, so the model part has no lag and only d
  is filtered. ``"difference"`` low-passes the backward difference of ``s`` (contains d, lags
  everything). Measured (``ftsmc reproduce``, "sdot source" table): on the noise-free plants
  the observer's RMS sdot error is 2.7-5x below the model's and below the difference's at the
  same filter; with encoder-derived velocity and 1 mrad angle noise every d-seeing estimate is
  noise-dominated and ``"model"`` is the better choice.
* paper note 11 -- (27)-(28)/(35)-(36) descend on ``sdot^2``: while ``s`` converges they shrink the
  robust gains, so chi_hat and phi_hat tend to sit at their lower bounds. phi_hat falls on the
  first step: ``phi_hat' ~ cosh^2(phi_hat s) sdot / s`` and ``s sdot < 0`` whenever the reaching
  law works, with ``cosh^2`` of the capped argument (``cosh(10)^2 = 1.2e8``) at
  ``phi_hat(0) s(0) = -30``: one Euler step overshoots the floor. We report it, not hide it.
* paper note 14 -- ``b`` is never inverted with ``|b| < gains.b_min`` (its magnitude is floored
  there and ``b_guard_count`` counts it). The cart-pendulum supervisor never hands such states
  to FTSMC.

Saturation: with a finite ``u_limit`` the command is clamped and, while clamped, neither the
surface integral nor the adaptive gains are integrated (conditional integration).
"""

from __future__ import annotations

import math

from . import ftsmc_step as _written_once
from . import ftsmc_step_floats
from .controller import Controller
from .errors import ConfigError
from .ftsmc_step import LawConstants, LawState
from .gains import FTSMCGains
from .law_ops import SCALAR
from .models import NominalModel
from .params import Param
from .surface import IntegralSlidingSurface

__all__ = ["LAW_PARAMS", "LAWS", "FTSMCLaw", "Remark3", "Theorem2", "Theorem3", "Theorem4",
           "literal_eq34"]

SDOT_SOURCES = ("model", "difference", "observer")
#: The FTSMC laws' keywords beside the gains (the scenario's ``controller`` keys), declared
#: once: the constructors' defaults and checks, and the schema's keys.
LAW_PARAMS = {
    "sdot_source": Param("where s' comes from (paper note 10)", kind="choice",
                         options=SDOT_SOURCES, default="observer"),
    "sdot_filter_s": Param("time constant of the s' filter (0: none)", "s", low=0.0, high=1.0,
                           default=0.02),
    "power_term": Param("Remark 3 power term", kind="choice", options=("tanh", "sgn"),
                        default="tanh"),
}


#: :func:`ftsmc.ftsmc_step.ftsmc_step` compiled for floats (:mod:`ftsmc.scalar_form`), written into
#: ``ftsmc/ftsmc_step_floats.py`` by ``scripts/write_float_steps.py``.
_FLOAT_STEP = ftsmc_step_floats.ftsmc_step

#: The gains :func:`ftsmc.ftsmc_step.ftsmc_step` reads under their own names.
_GAIN_CONSTANTS = ("k_s", "kappa", "eta", "tanh_steepness", "chi", "psi", "alpha", "beta",
                   "chi_min", "chi_max", "phi_min", "phi_max", "cosh_argument_limit", "b_min")


class FTSMCLaw(Controller):
    """Common machinery of the four laws; use one of the subclasses.

    Parameters
    ----------
    model : nominal ``(f, b)`` of the plant, form (1).
    gains : validated :class:`FTSMCGains`.
    dt : control period [s].
    u_limit : command magnitude limit (``inf`` = none).
    sdot_source : ``"observer"`` (default), ``"model"`` or ``"difference"`` (paper note 10); used
        by the adaptive laws.
    sdot_filter_s : time constant [s] of the low-pass on the disturbance residual (observer) or
        on the differenced ``s`` (difference).
    """

    internal_fields = ("e1", "e2", "s", "sdot", "chi_hat", "phi_hat", "u_eq", "u_reach",
                       "u_robust")
    #: ``"sgn"`` or ``"tanh"``: the power reaching term.
    power_term = "sgn"

    def __init__(self, model: NominalModel, gains: FTSMCGains | None = None, *, dt: float,
                 u_limit: float = math.inf,
                 sdot_source: str = LAW_PARAMS["sdot_source"].default,
                 sdot_filter_s: float = LAW_PARAMS["sdot_filter_s"].default):
        self._constants = None
        super().__init__(dt, u_limit)
        if not isinstance(model, NominalModel):
            raise ConfigError("controller.model", "an object with f_b(x1, x2, t), f and b", model)
        sdot_source = LAW_PARAMS["sdot_source"].check("controller.sdot_source", sdot_source)
        sdot_filter_s = LAW_PARAMS["sdot_filter_s"].check("controller.sdot_filter_s",
                                                          sdot_filter_s)
        self.model = model
        self.gains = gains if gains is not None else FTSMCGains()
        self.surface = IntegralSlidingSurface(self.gains)
        self.sdot_source = sdot_source
        self.sdot_filter_s = float(sdot_filter_s)
        self._sdot_blend = self.dt / (self.sdot_filter_s + self.dt)
        self.b_guard_count = 0
        self._constants = self.law_constants()
        self.reset()

    @property
    def u_limit(self) -> float:
        """Command magnitude limit (``inf`` = none); setting it (the supervisor lowers its
        law's to its own) updates the step's constants."""
        return self._u_limit

    @u_limit.setter
    def u_limit(self, value: float) -> None:
        self._u_limit = float(value)
        if self._constants is not None:
            self._constants = self.law_constants()

    #: ``R(s)`` of the law: ``"fixed"`` (Theorem 2), ``"adaptive"`` (Theorem 3) or ``"tanh"``.
    robust_term = "tanh"

    def law_constants(self) -> LawConstants:
        """The numbers :func:`ftsmc.ftsmc_step.ftsmc_step` reads, as floats: the surface's
        (its outer gains eps^(gamma - rho) computed there once) and the gains'."""
        g, sf = self.gains, self.surface
        numbers = {name: float(getattr(g, name)) for name in _GAIN_CONSTANTS}
        return LawConstants(
            robust=self.robust_term, tanh_power=self.power_term == "tanh",
            remark3=isinstance(self, Remark3), sdot_source=self.sdot_source, dt=self.dt,
            model=self.model, c1=sf.c1, c2=sf.c2, g1=sf.g1, g2=sf.g2, r1=sf.r1, r2=sf.r2,
            eps1=sf.eps1, eps2=sf.eps2, k1=sf.k1, k2=sf.k2, integral_limit=sf.limit,
            s_reg2=g.s_regularisation**2, c_reg2=g.coth_regularisation**2,
            sdot_blend=self._sdot_blend, u_limit=self._u_limit, **numbers)

    def reset(self) -> None:
        g = self.gains
        self.surface.reset()
        # z, chi_hat, phi_hat, and the previous s, x2, model acceleration and filtered sdot
        # (LawState's fields): the step's state, kept as the tuple the step takes and returns
        self._state = tuple(LawState.at_reset(
            self.surface.z, g.chi if self.robust_term == "fixed" else g.chi0, g.phi0))
        self.saturated = False
        self.b_guard_count = 0
        self._last = (0.0,) * len(self.internal_fields)

    @property
    def sdot_blend(self) -> float:
        """Weight ``dt / (sdot_filter_s + dt)`` of the first-order low-pass on the sdot residual
        (observer) or on the differenced ``s`` (difference), per period (read-only)."""
        return self._sdot_blend

    def state(self) -> LawState:
        """The state the next period starts from (floats)."""
        return LawState(*self._state)

    def flat_state(self) -> list[float]:
        """Everything the next period reads or reports, as floats, in the order of the
        compiled step's state (:class:`ftsmc.compiled.supervisor_kernel.SupervisorKernel`):
        :class:`LawState`'s fields, ``saturated``, ``b_guard_count``, the last internals."""
        return [float(v) for v in (*self._state, self.saturated, self.b_guard_count,
                                   *self._last)]

    def set_flat_state(self, values) -> None:
        """The inverse of :meth:`flat_state` (the native loop's periods written back)."""
        n = len(LawState._fields)
        self._state = tuple(values[:n])
        self.saturated = bool(values[n])
        self.b_guard_count = int(values[n + 1])
        self._last = tuple(values[n + 2:n + 2 + len(self.internal_fields)])
        self.surface.z = self._state[0]

    @property
    def chi_hat(self) -> float:
        """The robust gain estimate (``chi`` itself for Theorem 2)."""
        return self._state[1]

    @property
    def phi_hat(self) -> float:
        """The tanh steepness estimate (``phi0`` where the law does not adapt it)."""
        return self._state[2]

    # -- the law: written once, in ftsmc/ftsmc_step.py ------------------------------------
    def compute(self, t, x1, x2, r, r_dot, r_ddot):
        try:
            u, self.saturated, floored, self._state, self._last = _FLOAT_STEP(
                SCALAR, self._constants, self._state, t, x1, x2, r, r_dot, r_ddot)
        except OverflowError:  # a float ** overflowed: as written, where a power gives inf
            u, self.saturated, floored, self._state, self._last = _written_once.ftsmc_step(
                SCALAR, self._constants, self._state, t, x1, x2, r, r_dot, r_ddot)
        self.surface.z = self._state[0]  # the surface's integral, for its readers
        if floored:
            self.b_guard_count += 1
        return u

    def internals(self) -> tuple[float, ...]:
        return self._last


class Theorem2(FTSMCLaw):
    """Eq. (13): known disturbance bound, ``R(s) = chi sgn(s)`` with ``chi = gains.chi >= D``."""

    name = "ftsmc-thm2"
    robust_term = "fixed"


class Theorem3(FTSMCLaw):
    """Eqs. (17)-(18): ``R(s) = chi_hat sgn(s)``, ``chi_hat' = psi |s|``, capped at chi_max."""

    name = "ftsmc-thm3"
    robust_term = "adaptive"


class Theorem4(FTSMCLaw):
    """Eqs. (25)-(28): ``R(s) = chi_hat tanh(phi_hat s)`` with the adaptation laws (27)-(28).

    ``sgn(ds/du) = sgn(b)`` (from Eq. 3), so ``b sgn(ds/du) = |b|``. Regularised as listed in the
    module docstring (paper note 6-9).
    """

    name = "ftsmc-thm4"


class Remark3(Theorem4):
    """Eqs. (34)-(36), chattering-free: ``tanh(J s)`` in the power term (``power_term="tanh"``,
    the paper's choice) and ``tanh(J ds/du)`` instead of ``sgn(ds/du)`` in (35)-(36).

    ``power_term="sgn"`` keeps Eq. (25)'s ``sgn(s)|s|^eta`` (paper note 2).
    """

    name = "ftsmc-remark3"
    power_term = "tanh"

    def __init__(self, model, gains=None, *, dt, u_limit=math.inf,
                 sdot_source=LAW_PARAMS["sdot_source"].default,
                 sdot_filter_s=LAW_PARAMS["sdot_filter_s"].default,
                 power_term: str = LAW_PARAMS["power_term"].default):
        self.power_term = LAW_PARAMS["power_term"].check("controller.power_term", power_term)
        super().__init__(model, gains, dt=dt, u_limit=u_limit, sdot_source=sdot_source,
                         sdot_filter_s=sdot_filter_s)


def literal_eq34(law: Remark3, t, x1, x2, r, r_dot, r_ddot) -> float:
    """Eq. (34) exactly as printed (missing brace, paper note 1), for the test that pins the fix.

    ``u = -b^-1 f - x2d' + c1 S1 + c2 S2 + gamma s + kappa tanh(J s)|s|^eta
    + chi_hat tanh(phi_hat s)``, using ``law``'s surface and gains. Advances the surface
    integral like the real law so a closed loop can be run with it.
    """
    g = law.gains
    surf = law.surface
    e1, e2 = x1 - r, x2 - r_dot
    s1, s2 = surf.terms(e1, e2)
    s = e2 + surf.z
    f, b = law.model.f_b(x1, x2, t)
    u = (-f / b - r_ddot + surf.c1 * s1 + surf.c2 * s2 + g.k_s * s
         + g.kappa * math.tanh(g.tanh_steepness * s) * abs(s) ** g.eta
         + law.chi_hat * math.tanh(law.phi_hat * s))
    surf.integrate(s1, s2, law.dt)
    return u


#: name -> class of every FTSMC law.
LAWS: dict[str, type[FTSMCLaw]] = {
    "thm2": Theorem2,
    "thm3": Theorem3,
    "thm4": Theorem4,
    "remark3": Remark3,
}
