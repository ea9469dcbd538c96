"""Validated, frozen gains of the integral terminal sliding mode controllers.

One :class:`FTSMCGains` object carries every constant of Eqs. (4)-(5), (13), (17)-(18), (25)-(28)
and (34)-(36) plus the regularisations of paper note 6-11. Construction validates the paper's
constraints and raises :class:`ftsmc.errors.ConfigError` naming the parameter, the constraint and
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
from .validation import positive, real

__all__ = ["GAMMA1_TOLERANCE", "FTSMCGains", "paper_gains"]

#: Allowed absolute deviation of ``gamma1`` from ``gamma2 / (2 - gamma2)`` (Eq. 5). Wide enough
#: for a hand-typed 0.3333, tight enough to reject a different exponent.
GAMMA1_TOLERANCE = 1e-3


@dataclass(frozen=True)
class FTSMCGains:
    """Gains of the FTSMC family. All values are dimensionless unless a unit is given.

    Surface, Eqs. (4)-(5)
        c1, c2 : > 0, weights of S1(e1) and S2(e2) in the integral term.
        gamma1, gamma2 : exponents inside the boundary layer; 0 < gamma2 < 1 and
            gamma1 = gamma2 / (2 - gamma2) (within :data:`GAMMA1_TOLERANCE`). ``gamma1=None``
            derives it.
        rho1, rho2 : >= 1, exponents outside the boundary layer.
        eps1, eps2 : in (0, 1), boundary-layer half-widths of e1 and e2.
    Reaching law, Eqs. (13), (17), (25), (34)
        k_s : > 0, linear reaching gain (the paper's ``gamma s`` term).
        kappa : > 0, gain of the power reaching term ``kappa sgn(s)|s|^eta``.
        eta : in (0, 1), its exponent.
        tanh_steepness : > 0, J of Remark 3 (``tanh(J s)`` and ``tanh(J ds/du)``).
    Robust term
        chi : > 0, known disturbance bound of Theorem 2 (chi >= D).
        psi : > 0, adaptation rate of Eq. (18).
        alpha, beta : > 0, adaptation rates of Eqs. (27)/(35) and (28)/(36).
        chi0, phi0 : initial chi_hat and phi_hat, inside their bounds.
        chi_min, chi_max, phi_min, phi_max : projection bounds (paper note 9), 0 < min < max < inf.
    Regularisations (paper note 6-8)
        s_regularisation : > 0, delta in ``sdot s / (s^2 + delta^2)`` replacing sdot / s (Eq. 27).
        coth_regularisation : > 0, delta in ``tanh(x) / (tanh(x)^2 + delta^2)`` replacing coth(x)
            (Eq. 28).
        cosh_argument_limit : > 0, |phi_hat s| is capped here inside cosh^2 (Eq. 27).
    Integrator
        integral_limit : > 0, bound of the surface integral state (keeps it finite).
        b_min : > 0, the input gain is never inverted with |b| below this (paper note 14).
    """

    c1: float = 0.5
    c2: float = 1.2
    gamma1: float | None = None
    gamma2: float = 0.5
    rho1: float = 1.1
    rho2: float = 1.05
    eps1: float = 0.05
    eps2: float = 0.08
    k_s: float = 0.3
    kappa: float = 5.0
    eta: float = 0.3
    tanh_steepness: float = 50.0
    chi: float = 1.0
    psi: float = 0.7
    alpha: float = 0.01
    beta: float = 0.01
    chi0: float = 1.0
    phi0: float = 20.0
    chi_min: float = 0.05
    chi_max: float = 50.0
    phi_min: float = 1.0
    phi_max: float = 200.0
    s_regularisation: float = 1e-3
    coth_regularisation: float = 0.05
    cosh_argument_limit: float = 10.0
    integral_limit: float = 1e6
    b_min: float = 1e-3

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "gamma1" and v is None:
                continue
            object.__setattr__(self, f.name, real(f"gains.{f.name}", v))
        g2 = real("gains.gamma2", self.gamma2, low=0.0, high=1.0, low_open=True, high_open=True)
        expected = g2 / (2.0 - g2)
        if self.gamma1 is None:
            object.__setattr__(self, "gamma1", expected)
        elif abs(self.gamma1 - expected) > GAMMA1_TOLERANCE:
            raise ConfigError(
                "gains.gamma1",
                f"gamma1 = gamma2/(2 - gamma2) = {expected:.6g} within {GAMMA1_TOLERANCE:g}",
                self.gamma1,
            )
        for name in ("rho1", "rho2"):
            real(f"gains.{name}", getattr(self, name), low=1.0)
        for name in ("eps1", "eps2", "eta"):
            real(f"gains.{name}", getattr(self, name), low=0.0, high=1.0, low_open=True,
                 high_open=True)
        self._check_outer_gains()
        for name in (
            "c1", "c2", "k_s", "kappa", "tanh_steepness", "chi", "psi", "alpha", "beta",
            "chi_min", "phi_min", "s_regularisation", "coth_regularisation",
            "cosh_argument_limit", "integral_limit", "b_min",
        ):  # fmt: skip
            positive(f"gains.{name}", getattr(self, name))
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
