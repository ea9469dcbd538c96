"""One period of the FTSMC laws (Theorems 2-4, Remark 3), written once for one controller and
for ``N`` of them: :func:`ftsmc_step` runs on Python floats (``xp`` = :data:`ftsmc.law_ops.SCALAR`,
what :class:`ftsmc.laws.FTSMCLaw` calls) and on numpy arrays of shape ``(N,)``
(:class:`ftsmc.array_ops.ArrayOps`, what :class:`ftsmc.batch.BatchFTSMC` calls), with the same
floats either way.

The law (module docstring of :mod:`ftsmc.laws` for the equations and paper notes):
``u = -b^-1 { f - x2d' + c1 S1 + c2 S2 + k_s s + P(s) + R(s) }`` on the integral surface
``s = e2 + z`` of Eqs. (4)-(5), clamped to ``u_limit``; then, unless clamped (conditional
integration), the surface integral and the adaptive gains of Eqs. (18), (27)-(28) or (35)-(36)
advance one period. A branch is ``xp.where``; ``if xp.count(mask):`` skips a selection no
instance needs (on floats, a count is 0 or 1).

Controller core: numpy and math only.
"""

from __future__ import annotations

import math
from typing import NamedTuple

__all__ = ["LawConstants", "LawState", "StepResult", "ftsmc_step"]

#: The per-instance numbers of a law, as :class:`LawConstants` holds them (floats, or arrays).
CONSTANT_FIELDS = ("c1", "c2", "g1", "g2", "r1", "r2", "eps1", "eps2", "k1", "k2",
                   "integral_limit", "k_s", "kappa", "eta", "tanh_steepness", "chi", "psi",
                   "alpha", "beta", "chi_min", "chi_max", "phi_min", "phi_max",
                   "cosh_argument_limit", "b_min", "s_reg2", "c_reg2", "sdot_blend", "u_limit")


class LawConstants:
    """What a law step reads: its kind (Python values, one for all instances) and its numbers
    (floats for one controller, ``(N,)`` arrays for a batch; :data:`CONSTANT_FIELDS`).

    Kind: ``robust`` is ``"fixed"`` (Theorem 2, ``chi sgn s``), ``"adaptive"`` (Theorem 3,
    ``chi_hat sgn s``) or ``"tanh"`` (Theorem 4 / Remark 3, ``chi_hat tanh(phi_hat s)``);
    ``tanh_power`` the power term ``tanh(J s)|s|^eta`` (else ``sgn(s)|s|^eta``); ``remark3``
    the input-gain factor ``b tanh(J b)`` of (35)-(36) (else ``|b|``); ``sdot_source`` (paper
    note 10); ``dt`` [s]; ``limited`` whether any ``u_limit`` is finite; ``model`` the nominal
    ``f_b(x1, x2, t)``.
    """

    __slots__ = ("robust", "tanh_power", "remark3", "sdot_source", "dt", "limited", "model",
                 "minus_u_limit", "minus_integral_limit", *CONSTANT_FIELDS)

    def __init__(self, *, robust: str, tanh_power: bool, remark3: bool, sdot_source: str,
                 dt: float, model, **numbers):
        self.robust, self.tanh_power, self.remark3 = robust, bool(tanh_power), bool(remark3)
        self.sdot_source, self.dt, self.model = sdot_source, float(dt), model
        for name in CONSTANT_FIELDS:
            setattr(self, name, numbers.pop(name))
        if numbers:
            raise TypeError(f"unknown law constants {sorted(numbers)}")
        self.minus_u_limit = -self.u_limit
        self.minus_integral_limit = -self.integral_limit
        self.limited = bool(math.isfinite(self.u_limit) if isinstance(self.u_limit, float)
                            else (self.u_limit < math.inf).any())


class LawState(NamedTuple):
    """A law's state between periods (floats, or arrays): the surface integral ``z`` (Eq. 4),
    the estimates, and the previous ``s``, ``x2``, model acceleration and filtered sdot."""

    z: object
    chi_hat: object
    phi_hat: object
    s_prev: object
    x2_prev: object
    accel_prev: object
    sdot_f: object

    @classmethod
    def at_reset(cls, z, chi_hat, phi_hat) -> LawState:
        """The state a reset leaves: ``z`` and the start estimates, no previous ``s``, ``x2``
        (nan: the first period has none) and zero model acceleration and filtered sdot."""
        return cls(z, chi_hat, phi_hat, math.nan, math.nan, 0.0, 0.0)


class StepResult(NamedTuple):
    """One period: the command, whether it was clamped, whether ``|b|`` was floored (paper
    note 14), the next state and the internals (``FTSMCLaw.internal_fields``, in order)."""

    u: object
    saturated: object
    b_floored: object
    state: LawState
    internals: tuple


def ftsmc_step(xp, k: LawConstants, state: tuple, t, x1, x2, r, r_dot, r_ddot) -> tuple:
    """One period from ``state`` (:class:`LawState`) at ``t`` [s], ``(x1, x2)``, ``(r, r',
    r'')``: Eqs. (4)-(5), (13)/(17)/(25)/(34), the adaptation. Returns :class:`StepResult`'s
    fields as a plain tuple (a named tuple costs 0.2 us to build, a tenth of a float step)."""
    z, chi, phi, s_prev, x2_prev, accel_prev, sdot_f = state
    e1 = x1 - r
    e2 = x2 - r_dot
    s = e2 + z
    # c1 S1(e1), c2 S2(e2) of Eq. (5) and |s|^eta, one power call: |e_i| to the exponent of
    # its branch (outside eps the outer gain eps^(gamma - rho)); an overflow is inf
    a1, a2 = xp.abs(e1), xp.abs(e2)
    inner1, inner2 = a1 <= k.eps1, a2 <= k.eps2
    p1, p2, s_pow = xp.pow3(a1, xp.where(inner1, k.g1, k.r1), a2, xp.where(inner2, k.g2, k.r2),
                            xp.abs(s), k.eta)
    m1 = xp.where(inner1, p1, k.k1 * p1)
    m2 = xp.where(inner2, p2, k.k2 * p2)
    cs1 = k.c1 * xp.where(e1 >= 0.0, m1, -m1)
    cs2 = k.c2 * xp.where(e2 >= 0.0, m2, -m2)
    f, b = k.model.f_b(x1, x2, t)
    floored = xp.abs(b) < k.b_min
    if xp.count(floored):  # paper note 14: never invert a vanishing input gain
        b = xp.where(floored, xp.where(b >= 0.0, k.b_min, -k.b_min), b)
    equivalent = f - r_ddot + cs1 + cs2
    robust_kind = k.robust
    if robust_kind == "tanh":
        tanh_js, tanh_phis, tanh_jb = _tanhs(xp, k, s, phi, b)
    else:
        tanh_phis = tanh_jb = None
        tanh_js = xp.tanh(k.tanh_steepness * s) if k.tanh_power else None
    direction = tanh_js if k.tanh_power else xp.sign(s)
    reach = k.k_s * s + k.kappa * direction * s_pow
    if robust_kind == "tanh":
        robust = chi * tanh_phis
    else:
        robust = (k.chi if robust_kind == "fixed" else chi) * xp.sign(s)
    inv_b = -1.0 / b
    u = (equivalent + reach + robust) * inv_b
    saturated = False
    if k.limited:
        high = u > k.u_limit
        low = u < k.minus_u_limit
        saturated = high | low
        if xp.count(saturated):
            u = xp.where(high, k.u_limit, xp.where(low, k.minus_u_limit, u))
    bu = b * u
    model_sdot = equivalent + bu
    source = k.sdot_source  # sdot's (paper note 10), here: one Python call fewer on floats
    if source == "model":
        sdot = model_sdot
    elif source == "observer":
        # d_hat: low-passed residual of the measured x2 increment against the model's
        # prediction f + b u of the previous period; the model part of sdot has no lag.
        d_hat = sdot_f + k.sdot_blend * ((x2 - x2_prev) / k.dt - accel_prev - sdot_f)
        first = xp.isnan(x2_prev)  # no previous x2 (the first step after a reset)
        sdot_f = xp.where(first, sdot_f, d_hat) if xp.count(first) else d_hat
        sdot = model_sdot + sdot_f
        accel_prev = f + bu
    else:
        raw = (s - s_prev) / k.dt
        first = xp.isnan(s_prev)  # no previous s (the first step after a reset)
        if xp.count(first):
            raw = xp.where(first, model_sdot, raw)
        sdot = sdot_f = sdot_f + k.sdot_blend * (raw - sdot_f)
    # the surface integral (Eq. 4), forward Euler, clipped; held where it would become nan
    # (inf - inf from overflowing finite inputs) or while clamped (conditional integration)
    z_new = z + k.dt * (cs1 + cs2)
    if xp.count(xp.abs(z_new) > k.integral_limit):  # nan is never beyond: it is held below
        z_new = xp.clip(z_new, k.minus_integral_limit, k.integral_limit)
    hold = xp.isnan(z_new) | saturated
    z = xp.where(hold, z, z_new) if xp.count(hold) else z_new
    if robust_kind == "adaptive":  # Eq. (18): chi_hat' = psi |s|, capped at chi_max
        chi_new = chi + k.dt * k.psi * xp.abs(s)
        chi_new = xp.where(chi_new > k.chi_max, k.chi_max, chi_new)
        chi = xp.where(saturated, chi, chi_new) if xp.count(saturated) else chi_new
    elif robust_kind == "tanh":
        chi, phi = _adapt_tanh(xp, k, chi, phi, s, sdot, b, tanh_phis, tanh_jb, saturated)
    internals = (e1, e2, s, sdot, chi, phi if robust_kind == "tanh" else math.nan,
                 equivalent * inv_b, reach * inv_b, robust * inv_b)
    return u, saturated, floored, (z, chi, phi, s, x2, accel_prev, sdot_f), internals


def _tanhs(xp, k, s, phi, b):
    """``tanh(J s)`` (where the power term is ``tanh``), ``tanh(phi_hat s)`` and Remark 3's
    ``tanh(J b)`` (else ``None``) of the laws with ``R(s) = chi_hat tanh(phi_hat s)``, in one
    call."""
    if k.remark3:
        if k.tanh_power:
            return xp.tanh_n(k.tanh_steepness * s, phi * s, k.tanh_steepness * b)
        tanh_phis, tanh_jb = xp.tanh_n(phi * s, k.tanh_steepness * b)
        return None, tanh_phis, tanh_jb
    if k.tanh_power:
        tanh_js, tanh_phis = xp.tanh_n(k.tanh_steepness * s, phi * s)
        return tanh_js, tanh_phis, None
    return None, xp.tanh(phi * s), None


def _adapt_tanh(xp, k, chi, phi, s, sdot, b, tanh_phis, tanh_jb, saturated):
    """Eqs. (27)-(28) / (35)-(36), regularised (paper notes 6-8) and projected (paper note 9);
    ``b sgn(ds/du) = |b|`` (Theorem 4, from Eq. 3) or ``b tanh(J b)`` (Remark 3)."""
    gain = b * tanh_jb if k.remark3 else xp.abs(b)
    xc = xp.minimum(xp.abs(phi * s), k.cosh_argument_limit)
    cosh2, sdot_pow = xp.pow2(xp.cosh(xc), 2.0, xp.abs(sdot), k.eta)  # paper notes 6 and 8
    ratio = sdot * s / (s * s + k.s_reg2)  # sdot / s, paper note 7
    phi_rate = k.alpha * gain * cosh2 * ratio / xp.maximum(chi, k.chi_min)
    th = tanh_phis
    coth = th / (th * th + k.c_reg2)  # coth(x), paper note 7
    chi_rate = k.beta * gain * coth * xp.sign_nan(sdot) * sdot_pow
    phi_new = phi + k.dt * phi_rate
    chi_new = chi + k.dt * chi_rate
    # paper note 9: projection; a non-finite rate leaves the estimate unchanged
    phi_ok = xp.isfinite(phi_new)
    chi_ok = xp.isfinite(chi_new)
    if k.limited:
        unclamped = xp.logical_not(saturated)
        phi_ok = phi_ok & unclamped
        chi_ok = chi_ok & unclamped
    phi_new = xp.minimum(xp.maximum(phi_new, k.phi_min), k.phi_max)
    chi_new = xp.minimum(xp.maximum(chi_new, k.chi_min), k.chi_max)
    # (no selection where every estimate moved: the usual step)
    return (chi_new if xp.all(chi_ok) else xp.where(chi_ok, chi_new, chi),
            phi_new if xp.all(phi_ok) else xp.where(phi_ok, phi_new, phi))
