"""Integral terminal sliding surface, Eqs. (4)-(5).

``s(t) = e2(t) + z(t)`` with ``z(t) = int_0^t (c1 S1(e1) + c2 S2(e2)) dtau`` (Eq. 4) and the
piecewise power function ``S_i`` of Eq. (5). Along trajectories,
``ds/dt = de2/dt + c1 S1(e1) + c2 S2(e2)`` (Eq. 7): the fractional powers sit behind the
integrator, so the controller never differentiates them (the paper's non-singularity argument).

Notes on Eq. (5) (paper note 5): ``S_i`` is continuous at ``|e| = eps_i`` by construction
(``eps^(gamma - rho) eps^rho = eps^gamma``); Remark 1 is backwards -- with ``gamma < 1 <= rho``
and ``eps < 1``, raising ``eps`` LOWERS the outer gain ``eps^(gamma - rho)``. In the proof of
Theorem 1, Eq. (12) should read ``dV1/dt = -c2 |e2|^(gamma2 + 1)`` inside the boundary layer
(Eq. 11 uses the inner exponent gamma2 there, not rho2).
"""

from __future__ import annotations

import math

import numpy as np

from .gains import FTSMCGains

__all__ = ["IntegralSlidingSurface", "piecewise_power", "piecewise_power_array"]


def piecewise_power(e: float, gamma: float, rho: float, eps: float) -> float:
    """``S_i(e)`` of Eq. (5) for a scalar ``e``.

    ``sgn(e)|e|^gamma`` for ``|e| <= eps``, else ``eps^(gamma - rho) sgn(e)|e|^rho``. Odd in
    ``e`` and continuous everywhere.
    """
    a = abs(e)
    try:
        m = a**gamma if a <= eps else eps ** (gamma - rho) * a**rho
    except OverflowError:  # float ** raises where * would give inf
        m = math.inf
    return m if e >= 0.0 else -m


def piecewise_power_array(e, gamma: float, rho: float, eps: float) -> np.ndarray:
    """Vectorised ``S_i(e)`` of Eq. (5)."""
    e = np.asarray(e, dtype=float)
    a = np.abs(e)
    with np.errstate(over="ignore"):
        m = np.where(a <= eps, a**gamma, eps ** (gamma - rho) * a**rho)
    return np.sign(e) * m


class IntegralSlidingSurface:
    """Integral sliding surface of Eq. (4) with its integrator state ``z`` [units of e2].

    The integral is advanced by forward Euler at the control period, ``z += dt (c1 S1 + c2 S2)``,
    only when :meth:`integrate` is called: controllers skip it while the actuator saturates
    (conditional integration, so the integral does not wind up). ``z`` is clipped to
    ``[-gains.integral_limit, gains.integral_limit]`` so it stays finite for any finite input.
    """

    __slots__ = ("c1", "c2", "g1", "g2", "r1", "r2", "eps1", "eps2", "k1", "k2", "limit", "z")

    def __init__(self, gains: FTSMCGains):
        self.c1, self.c2 = gains.c1, gains.c2
        self.g1, self.g2 = gains.gamma1, gains.gamma2
        self.r1, self.r2 = gains.rho1, gains.rho2
        self.eps1, self.eps2 = gains.eps1, gains.eps2
        # Outer gains eps^(gamma - rho) of Eq. (5), precomputed once.
        self.k1 = gains.eps1 ** (gains.gamma1 - gains.rho1)
        self.k2 = gains.eps2 ** (gains.gamma2 - gains.rho2)
        self.limit = gains.integral_limit
        self.z = 0.0

    def reset(self, z0: float = 0.0) -> None:
        """Reset the integral (``z(0) = 0`` in Eq. 4, so ``s(0) = e2(0)``; paper note 4)."""
        self.z = float(z0)

    def terms(self, e1: float, e2: float) -> tuple[float, float]:
        """``(S1(e1), S2(e2))`` of Eq. (5)."""
        a1 = abs(e1)
        a2 = abs(e2)
        try:
            m1 = a1**self.g1 if a1 <= self.eps1 else self.k1 * a1**self.r1
        except OverflowError:  # float ** raises where * would give inf
            m1 = math.inf
        try:
            m2 = a2**self.g2 if a2 <= self.eps2 else self.k2 * a2**self.r2
        except OverflowError:
            m2 = math.inf
        return (m1 if e1 >= 0.0 else -m1), (m2 if e2 >= 0.0 else -m2)

    def value(self, e2: float) -> float:
        """``s = e2 + z`` (Eq. 4) with the current integral."""
        return e2 + self.z

    def integrand(self, s1: float, s2: float) -> float:
        """``c1 S1 + c2 S2``, the integrand of Eq. (4)."""
        return self.c1 * s1 + self.c2 * s2

    def integrate(self, s1: float, s2: float, dt: float) -> None:
        """Advance ``z`` by ``dt`` [s] (forward Euler), clipped to the integral limit."""
        z = self.z + dt * (self.c1 * s1 + self.c2 * s2)
        if z != z:  # nan only when overflowing finite inputs give inf - inf: hold the integral
            return
        lim = self.limit
        self.z = -lim if z < -lim else (lim if z > lim else z)
