"""Start values for the fit: an equation-error least-squares estimate (linear in the unknowns).

The rollout fit (:mod:`.fit`) converges in a few Gauss-Newton iterations from a start near the
answer, and each iteration costs a finite-difference Jacobian (one replay of every chunk per
parameter). The cart-pole's equations of motion are linear in ``M = m_c + m_p``, ``m L``,
``J`` (pole inertia about the pivot), the cart's viscous and Coulomb friction, a force offset
and the pivot damping, given the accelerations; with theta counter-clockwise positive
(``envs/interface.py``) they read

* cart: ``M x'' - m L (cos(theta) theta'' - sin(theta) theta'^2) + c x' + F_c sgn(x') - b
  = F(t - delay)``,
* pole: ``J theta'' - m L (cos(theta) x'' + g sin(theta)) + b_p theta' = 0``.

Velocities and accelerations come from Savitzky-Golay derivatives of the logged positions;
the delay is the whole number of control steps whose shifted force fits the cart equation best.
With the pole a uniform rod, ``l = 3/2 J / (m L)`` and ``m = 2 m L / l``. Every value is clipped
into the fit's bounds: this is a start, the rollout fit decides.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.signal import savgol_filter

from .logdata import RunLog
from .parameters import BY_NAME

__all__ = ["equation_error_start"]

#: Gravity of the rig [m/s^2] (the paper's; models/cart_pendulum.xml).
GRAVITY_M_S2 = 9.8
#: Velocity [m/s] over which the Coulomb term's sign is smoothed (stiction is not modelled).
_SIGN_WIDTH_M_S = 0.01


def _derivatives(log: RunLog) -> dict[str, np.ndarray]:
    window = min(max(7, int(round(0.041 / log.dt_s)) | 1), (len(log.t_s) - 1) | 1)

    def d(values, order):
        return savgol_filter(values, window, 3, deriv=order, delta=log.dt_s)

    return {"x_dot": d(log.x_m, 1), "x_ddot": d(log.x_m, 2),
            "th_dot": d(log.theta_rad, 1), "th_ddot": d(log.theta_rad, 2)}


def _rows(log: RunLog, skip: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cart rows, pole rows (columns M, mL, J, c, F_c, b, b_p) and the samples kept."""
    k = _derivatives(log)
    th = log.theta_rad
    s, c = np.sin(th), np.cos(th)
    keep = slice(skip, len(th) - skip)
    zero = np.zeros_like(th)
    cart = np.column_stack([k["x_ddot"], -(c * k["th_ddot"] - s * k["th_dot"] ** 2), zero,
                            k["x_dot"], np.tanh(k["x_dot"] / _SIGN_WIDTH_M_S),
                            -np.ones_like(th), zero])
    pole = np.column_stack([zero, -(c * k["x_ddot"] + GRAVITY_M_S2 * s), k["th_ddot"], zero,
                            zero, zero, k["th_dot"]])
    return cart[keep], pole[keep], np.arange(len(th))[keep]


def equation_error_start(logs: Sequence[RunLog], max_delay_s: float,
                         defaults: dict[str, float]) -> tuple[dict[str, float], list]:
    """Start values of the physical parameters, the offset and the delay; and the delay grid
    ``[(delay_s, residual norm)]`` it chose from. ``defaults`` fills whatever is not estimable."""
    dt = logs[0].dt_s
    skip = int(round(0.05 / dt))
    parts = [(_rows(log, skip), log) for log in logs]
    grid = []
    best = None
    for steps in range(int(round(max_delay_s / dt)) + 1):
        a_rows, b_rows = [], []
        for (cart, pole, idx), log in parts:
            force = np.concatenate([np.full(steps, log.force_n[0]), log.force_n])[:len(log.t_s)]
            # Pole rows are scaled to the cart rows' size: both equations count.
            w = np.linalg.norm(cart[:, 0]) / max(np.linalg.norm(pole[:, 2]), 1e-12)
            a_rows += [cart, w * pole]
            b_rows += [force[idx], np.zeros(len(idx))]
        a, b = np.concatenate(a_rows), np.concatenate(b_rows)
        theta, *_ = np.linalg.lstsq(a, b, rcond=None)
        norm = float(np.linalg.norm(a @ theta - b))
        grid.append((steps * dt, norm))
        if best is None or norm < best[0]:
            best = (norm, steps * dt, theta)
    _, delay, (M, mL, J, c, fc, offset, bp) = best
    out = dict(defaults)
    if mL > 0 and J > 0:
        length = 1.5 * J / mL
        m = 2.0 * mL / length
        out.update(pole_length_m=length, pole_mass_kg=m, cart_mass_kg=M - m)
    out.update(cart_damping_ns_m=c, cart_friction_n=fc, pivot_damping_nms_rad=bp,
               force_offset_n=offset, delay_s=delay)
    for name, value in out.items():
        p = BY_NAME[name]
        out[name] = float(np.clip(value, p.low, p.high)) if np.isfinite(value) \
            else defaults[name]
    return out, grid
