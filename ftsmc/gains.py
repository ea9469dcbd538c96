"""Validated, frozen gains of the integral terminal sliding mode controllers.

One :class:`FTSMCGains` object carries every constant of Eqs. (4)-(5), (13), (17)-(18), (25)-(28)
and (34)-(36) plus the regularisations of paper note 6-11, each a declared field
(:func:`ftsmc.params.param`). Construction validates the declarations and the paper's
relations and raises :class:`ftsmc.errors.ConfigError` naming the parameter, the constraint and
the value.

Naming (paper note 3): the paper uses ``gamma`` both for the linear reaching gain
(``gamma s`` in Eq. 13) and for the exponents ``gamma_1, gamma_2`` of Eq. (5). Here the
exponents are ``gamma1``, ``gamma2`` and the linear reaching gain is ``k_s``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from .errors import ConfigError
from .params import Options, param

__all__ = ["GAMMA1_TOLERANCE", "FTSMCGains", "paper_gains"]

#: Allowed absolute deviation of ``gamma1`` from ``gamma2 / (2 - gamma2)`` (Eq. 5). Wide enough
#: for a hand-typed 0.3333, tight enough to reject a different exponent.
GAMMA1_TOLERANCE = 1e-3


# The paper's constraints (no upper bounds: a large gain is a design choice, the force limit
# and the projection bounds keep the command finite).
_POSITIVE = {"low": 0.0, "low_open": True}
_UNIT_INTERVAL = {"low": 0.0, "low_open": True, "high": 1.0, "high_open": True}
_FINITE: dict = {}


@dataclass(frozen=True)
class FTSMCGains(Options):
    """Gains of the FTSMC family, one declared field each (:mod:`ftsmc.params`): its doc and
    bounds are in the field; all values are dimensionless.

    Relations between gains are :meth:`check`'s (coupled: one bound depends on another gain):
    ``gamma1 = gamma2 / (2 - gamma2)`` within :data:`GAMMA1_TOLERANCE` (``gamma1=None`` derives
    it), Eq. (5)'s outer gains ``eps_i**(gamma_i - rho_i)`` finite, and
    ``0 < chi_min <= chi0 <= chi_max``, ``0 < phi_min <= phi0 <= phi_max`` (paper note 9).

    Naming (paper note 3): ``gamma1``, ``gamma2`` are Eq. (5)'s exponents; ``k_s`` is the
    paper's linear reaching gain ``gamma s`` of Eq. (13).
    """

    PARAM_PREFIX = "gains."

    # -- surface, Eqs. (4)-(5)
    c1: float = param(0.5, "weight of S1(e1) in the integral term (Eq. 4)", **_POSITIVE)
    c2: float = param(1.2, "weight of S2(e2) in the integral term (Eq. 4)", **_POSITIVE)
    gamma1: float | None = param(None, "exponent of S1 inside the boundary layer (Eq. 5); "
                                 "None derives gamma2 / (2 - gamma2)", optional=True, **_FINITE)
    gamma2: float = param(0.5, "exponent of S2 inside the boundary layer (Eq. 5)",
                          **_UNIT_INTERVAL)
    rho1: float = param(1.1, "exponent of S1 outside the boundary layer (Eq. 5)", low=1.0)
    rho2: float = param(1.05, "exponent of S2 outside the boundary layer (Eq. 5)", low=1.0)
    eps1: float = param(0.05, "boundary-layer half-width of e1 (Eq. 5)", **_UNIT_INTERVAL)
    eps2: float = param(0.08, "boundary-layer half-width of e2 (Eq. 5)", **_UNIT_INTERVAL)
    # -- reaching law, Eqs. (13), (17), (25), (34)
    k_s: float = param(0.3, "linear reaching gain (the paper's gamma s, Eq. 13)", **_POSITIVE)
    kappa: float = param(5.0, "gain of the power reaching term kappa sgn(s)|s|^eta",
                         **_POSITIVE)
    eta: float = param(0.3, "exponent of the power reaching term", **_UNIT_INTERVAL)
    tanh_steepness: float = param(50.0, "J of Remark 3: tanh(J s) and tanh(J ds/du)",
                                  **_POSITIVE)
    # -- robust term
    chi: float = param(1.0, "known disturbance bound of Theorem 2 (chi >= D)", **_POSITIVE)
    psi: float = param(0.7, "adaptation rate of Eq. (18)", **_POSITIVE)
    alpha: float = param(0.01, "adaptation rate of Eqs. (27)/(35)", **_POSITIVE)
    beta: float = param(0.01, "adaptation rate of Eqs. (28)/(36)", **_POSITIVE)
    chi0: float = param(1.0, "initial chi_hat (chi_min <= chi0 <= chi_max)", **_FINITE)
    phi0: float = param(20.0, "initial phi_hat (phi_min <= phi0 <= phi_max)", **_FINITE)
    chi_min: float = param(0.05, "lower projection bound of chi_hat (paper note 9)",
                           **_POSITIVE)
    chi_max: float = param(50.0, "upper projection bound of chi_hat (> chi_min)", **_FINITE)
    phi_min: float = param(1.0, "lower projection bound of phi_hat (paper note 9)",
                           **_POSITIVE)
    phi_max: float = param(200.0, "upper projection bound of phi_hat (> phi_min)", **_FINITE)
    # -- regularisations (paper notes 6-8)
    s_regularisation: float = param(1e-3, "delta in sdot s / (s^2 + delta^2) replacing "
                                    "sdot / s (Eq. 27)", **_POSITIVE)
    coth_regularisation: float = param(0.05, "delta in tanh(x) / (tanh(x)^2 + delta^2) "
                                       "replacing coth(x) (Eq. 28)", **_POSITIVE)
    cosh_argument_limit: float = param(10.0, "cap of |phi_hat s| inside cosh^2 (Eq. 27)",
                                       **_POSITIVE)
    # -- integrator
    integral_limit: float = param(1e6, "bound of the surface integral state (keeps it finite)",
                                  **_POSITIVE)
    b_min: float = param(1e-3, "the input gain is never inverted with |b| below this "
                         "(paper note 14)", **_POSITIVE)

    def check(self) -> None:
        """The coupled checks (each bound depends on another gain), after the declarations'."""
        expected = self.gamma2 / (2.0 - self.gamma2)
        if self.gamma1 is None:
            self._set("gamma1", expected)
        elif abs(self.gamma1 - expected) > GAMMA1_TOLERANCE:
            raise ConfigError(
                "gains.gamma1",
                f"gamma1 = gamma2/(2 - gamma2) = {expected:.6g} within {GAMMA1_TOLERANCE:g}",
                self.gamma1,
            )
        self._check_outer_gains()
        for lo, hi, init in (("chi_min", "chi_max", "chi0"), ("phi_min", "phi_max", "phi0")):
            if not getattr(self, hi) > getattr(self, lo):
                raise ConfigError(f"gains.{hi}", f"{hi} > {lo} = {getattr(self, lo)}",
                                  getattr(self, hi))
            if not getattr(self, lo) <= getattr(self, init) <= getattr(self, hi):
                raise ConfigError(
                    f"gains.{init}",
                    f"{lo} <= {init} <= {hi} ([{getattr(self, lo)}, {getattr(self, hi)}])",
                    getattr(self, init),
                )

    def _check_outer_gains(self) -> None:
        """Eq. (5)'s outer gains ``eps_i**(gamma_i - rho_i)`` must be finite: with eps < 1 a
        large rho overflows them (rho1 = 238 at eps1 = 0.05 does)."""
        for i in (1, 2):
            eps, gamma, rho = (getattr(self, f"{n}{i}") for n in ("eps", "gamma", "rho"))
            try:
                outer = eps ** (gamma - rho)
            except OverflowError:
                outer = math.inf
            if not math.isfinite(outer):
                raise ConfigError(f"gains.rho{i}",
                                  f"eps{i}**(gamma{i} - rho{i}) finite (Eq. 5's outer gain; "
                                  f"eps{i} = {eps:g}, gamma{i} = {gamma:g})", rho)

    def to_dict(self) -> dict[str, float]:
        """All gains as a plain dict (for logs and scenario files)."""
        return asdict(self)

    def replace(self, **changes: Any) -> FTSMCGains:
        """A validated copy with ``changes`` applied; unknown names are rejected."""
        valid = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - valid)
        if unknown:
            raise ConfigError(
                f"gains.{unknown[0]}", f"one of {', '.join(sorted(valid))}", changes[unknown[0]]
            )
        if "gamma2" in changes and "gamma1" not in changes:
            changes["gamma1"] = None
        return replace(self, **changes)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> FTSMCGains:
        """Build from a dict, rejecting unknown names with the list of valid ones."""
        return cls().replace(**values) if values else cls()


def paper_gains(example: str) -> FTSMCGains:
    """The gains printed in Section IV for ``example`` ('vdp' or 'pendulum'), or the validated
    rig gains ('rig') for balancing the MuJoCo and hardware cart-pendulum.

    Gains the paper does not give (alpha, beta, J, chi_hat(0), phi_hat(0), bounds; paper note 12)
    keep this module's documented defaults.
    """
    if example == "vdp":
        return FTSMCGains(c1=0.5, c2=1.2, gamma1=1 / 3, gamma2=0.5, rho1=1.1, rho2=1.05,
                          eps1=0.05, eps2=0.08, k_s=0.3, kappa=5.0, eta=0.3, psi=0.7)
    if example == "pendulum":
        return FTSMCGains(c1=0.5, c2=1.2, gamma1=1 / 3, gamma2=0.5, rho1=1.1, rho2=1.05,
                          eps1=0.04, eps2=0.07, k_s=0.5, kappa=15.0, eta=0.3, psi=7.0)
    if example == "rig":
        # Balance on the cart-pendulum rig (swing-up, balance, track): the printed pendulum gains
        # with a faster sliding phase. c1 = 0.5, c2 = 1.2 converge in ~5 s, too slow for the
        # inner loop of the cart-centering cascade; c1 = 20, c2 = 8 keep the cart within
        # 0.36 m of centre from a swing-up (measured on the analytic cart-pole, 20 N limit).
        return paper_gains("pendulum").replace(c1=20.0, c2=8.0)
    raise ConfigError("example", "one of 'vdp', 'pendulum', 'rig'", example)
