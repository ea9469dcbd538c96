"""Generated from ``ftsmc/ftsmc_step.py`` by ``scripts/write_float_steps.py``: the
float copy of its functions, the namespace calls inlined (:mod:`ftsmc.scalar_form`). Do not edit;
regenerate (tests/test_law_once.py checks it is current)."""
# ruff: noqa

import math

from .ftsmc_step import LawConstants


def ftsmc_step(xp, k: LawConstants, state: tuple, t, x1, x2, r, r_dot, r_ddot) -> tuple:
    """One period from ``state`` (:class:`LawState`) at ``t`` [s], ``(x1, x2)``, ``(r, r',
    r'')``: Eqs. (4)-(5), (13)/(17)/(25)/(34), the adaptation. Returns :class:`StepResult`'s
    fields as a plain tuple (a named tuple costs 0.2 us to build, a tenth of a float step)."""
    z, chi, phi, s_prev, x2_prev, accel_prev, sdot_f = state
    e1 = x1 - r
    e2 = x2 - r_dot
    s = e2 + z
    a1, a2 = (abs(e1), abs(e2))
    inner1, inner2 = (a1 <= k.eps1, a2 <= k.eps2)
    p1, p2, s_pow = (a1 ** (k.g1 if inner1 else k.r1), a2 ** (k.g2 if inner2 else k.r2), abs(s) ** k.eta)
    m1 = p1 if inner1 else k.k1 * p1
    m2 = p2 if inner2 else k.k2 * p2
    cs1 = k.c1 * (m1 if e1 >= 0.0 else -m1)
    cs2 = k.c2 * (m2 if e2 >= 0.0 else -m2)
    f, b = k.model.f_b(x1, x2, t)
    floored = abs(b) < k.b_min
    if floored:
        b = (k.b_min if b >= 0.0 else -k.b_min) if floored else b
    equivalent = f - r_ddot + cs1 + cs2
    robust_kind = k.robust
    if robust_kind == 'tanh':
        tanh_js, tanh_phis, tanh_jb = _tanhs(xp, k, s, phi, b)
    else:
        tanh_phis = tanh_jb = None
        tanh_js = math.tanh(k.tanh_steepness * s) if k.tanh_power else None
    direction = tanh_js if k.tanh_power else 1.0 if s > 0.0 else -1.0 if s < 0.0 else 0.0
    reach = k.k_s * s + k.kappa * direction * s_pow
    if robust_kind == 'tanh':
        robust = chi * tanh_phis
    else:
        robust = (k.chi if robust_kind == 'fixed' else chi) * (1.0 if s > 0.0 else -1.0 if s < 0.0 else 0.0)
    inv_b = -1.0 / b
    u = (equivalent + reach + robust) * inv_b
    saturated = False
    if k.limited:
        high = u > k.u_limit
        low = u < k.minus_u_limit
        saturated = high | low
        if saturated:
            u = k.u_limit if high else k.minus_u_limit if low else u
    bu = b * u
    model_sdot = equivalent + bu
    source = k.sdot_source
    if source == 'model':
        sdot = model_sdot
    elif source == 'observer':
        d_hat = sdot_f + k.sdot_blend * ((x2 - x2_prev) / k.dt - accel_prev - sdot_f)
        first = x2_prev != x2_prev
        sdot_f = (sdot_f if first else d_hat) if first else d_hat
        sdot = model_sdot + sdot_f
        accel_prev = f + bu
    else:
        raw = (s - s_prev) / k.dt
        first = s_prev != s_prev
        if first:
            raw = model_sdot if first else raw
        sdot = sdot_f = sdot_f + k.sdot_blend * (raw - sdot_f)
    z_new = z + k.dt * (cs1 + cs2)
    if abs(z_new) > k.integral_limit:
        z_new = k.minus_integral_limit if z_new < k.minus_integral_limit else k.integral_limit if z_new > k.integral_limit else z_new
    hold = (z_new != z_new) | saturated
    z = (z if hold else z_new) if hold else z_new
    if robust_kind == 'adaptive':
        chi_new = chi + k.dt * k.psi * abs(s)
        chi_new = k.chi_max if chi_new > k.chi_max else chi_new
        chi = (chi if saturated else chi_new) if saturated else chi_new
    elif robust_kind == 'tanh':
        chi, phi = _adapt_tanh(xp, k, chi, phi, s, sdot, b, tanh_phis, tanh_jb, saturated)
    internals = (e1, e2, s, sdot, chi, phi if robust_kind == 'tanh' else math.nan, equivalent * inv_b, reach * inv_b, robust * inv_b)
    return (u, saturated, floored, (z, chi, phi, s, x2, accel_prev, sdot_f), internals)


def _tanhs(xp, k, s, phi, b):
    """``tanh(J s)`` (where the power term is ``tanh``), ``tanh(phi_hat s)`` and Remark 3's
    ``tanh(J b)`` (else ``None``) of the laws with ``R(s) = chi_hat tanh(phi_hat s)``, in one
    call."""
    if k.remark3:
        if k.tanh_power:
            return (math.tanh(k.tanh_steepness * s), math.tanh(phi * s), math.tanh(k.tanh_steepness * b))
        tanh_phis, tanh_jb = (math.tanh(phi * s), math.tanh(k.tanh_steepness * b))
        return (None, tanh_phis, tanh_jb)
    if k.tanh_power:
        tanh_js, tanh_phis = (math.tanh(k.tanh_steepness * s), math.tanh(phi * s))
        return (tanh_js, tanh_phis, None)
    return (None, math.tanh(phi * s), None)


def _adapt_tanh(xp, k, chi, phi, s, sdot, b, tanh_phis, tanh_jb, saturated):
    """Eqs. (27)-(28) / (35)-(36), regularised (paper notes 6-8) and projected (paper note 9);
    ``b sgn(ds/du) = |b|`` (Theorem 4, from Eq. 3) or ``b tanh(J b)`` (Remark 3)."""
    gain = b * tanh_jb if k.remark3 else abs(b)
    xc = min(abs(phi * s), k.cosh_argument_limit)
    cosh2, sdot_pow = (math.cosh(xc) ** 2.0, abs(sdot) ** k.eta)
    ratio = sdot * s / (s * s + k.s_reg2)
    phi_rate = k.alpha * gain * cosh2 * ratio / max(chi, k.chi_min)
    th = tanh_phis
    coth = th / (th * th + k.c_reg2)
    chi_rate = k.beta * gain * coth * (1.0 if sdot > 0.0 else -1.0 if sdot < 0.0 else 0.0) * sdot_pow
    phi_new = phi + k.dt * phi_rate
    chi_new = chi + k.dt * chi_rate
    phi_ok = math.isfinite(phi_new)
    chi_ok = math.isfinite(chi_new)
    if k.limited:
        unclamped = not saturated
        phi_ok = phi_ok & unclamped
        chi_ok = chi_ok & unclamped
    phi_new = min(max(phi_new, k.phi_min), k.phi_max)
    chi_new = min(max(chi_new, k.chi_min), k.chi_max)
    return (chi_new if chi_ok else chi_new if chi_ok else chi, phi_new if phi_ok else phi_new if phi_ok else phi)
