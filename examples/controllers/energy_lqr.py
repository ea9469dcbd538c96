"""Energy swing-up with an LQR catch, written from scratch (numpy and scipy only).

Run it on the MuJoCo rig:
    ftsmc run swingup --set controller.law=examples/controllers/energy_lqr.py:EnergyLQR

The contract (docs/controllers.md): ``reset()``, ``step(t, obs) -> float`` (cart force [N]);
``obs.x, obs.x_dot, obs.theta, obs.theta_dot`` in m, m/s, rad, rad/s with theta = 0 upright and
counter-clockwise positive. The keyword parameters come from ``[controller.params]``; ``dt`` [s]
and ``force_limit_n`` [N] come from the plant.

Model: a cart of mass m_c and a uniform rod of mass m and full length l (centre of mass at
L = l / 2, inertia J = m l^2 / 3 about the pivot), so that
    J theta'' = m g L sin(theta) + m L cos(theta) x''                       (pole)
    (m_c + m) x'' = F + m L (theta'' cos(theta) - theta'^2 sin(theta))      (cart)
"""

import math

import numpy as np
from scipy.linalg import solve_continuous_are


class EnergyLQR:
    def __init__(self, dt, force_limit_n, cart_mass_kg=1.0, pole_mass_kg=0.1,
                 pole_length_m=0.5, gravity_m_s2=9.8, energy_gain=20.0, max_accel_m_s2=6.0,
                 center_kx=4.0, center_kv=4.0, catch_angle_rad=0.35, release_angle_rad=0.7):
        self.m_total = cart_mass_kg + pole_mass_kg
        self.mL = pole_mass_kg * 0.5 * pole_length_m          # m L [kg m]
        self.J = pole_mass_kg * pole_length_m ** 2 / 3.0      # [kg m^2] about the pivot
        self.g = gravity_m_s2
        self.force_limit_n = min(force_limit_n, 1e3)
        self.energy_gain, self.max_accel = energy_gain, max_accel_m_s2
        self.center_kx, self.center_kv = center_kx, center_kv
        self.catch, self.release = catch_angle_rad, release_angle_rad
        self.K = self._lqr_gain()
        self.reset()

    def _lqr_gain(self):
        """K of u = -K [x, x', theta, theta'] on the model linearised upright."""
        # Upright, theta'' = (m g L theta + m L x'') / J and x'' = (F + m L theta'') / m_total.
        den = self.m_total * self.J - self.mL ** 2
        a_tt = self.m_total * self.mL * self.g / den          # theta'' per theta
        b_t = self.mL / den                                   # theta'' per newton
        a_xt = self.mL ** 2 * self.g / den                    # x'' per theta
        b_x = self.J / den                                    # x'' per newton
        A = np.array([[0, 1, 0, 0], [0, 0, a_xt, 0], [0, 0, 0, 1], [0, 0, a_tt, 0]], float)
        B = np.array([[0.0], [b_x], [0.0], [b_t]])
        Q, R = np.diag([10.0, 1.0, 100.0, 1.0]), np.array([[0.1]])
        P = solve_continuous_are(A, B, Q, R)
        return np.linalg.solve(R, B.T @ P)[0]

    def reset(self):
        self.balancing = False

    def step(self, t, obs):
        theta = math.remainder(obs.theta, 2 * math.pi)        # wrapped to [-pi, pi]
        if abs(theta) < self.catch:
            self.balancing = True
        elif abs(theta) > self.release:
            self.balancing = False
        if self.balancing:
            state = np.array([obs.x, obs.x_dot, theta, obs.theta_dot])
            force = -float(self.K @ state)
        else:
            force = self._swing_force(obs.x, obs.x_dot, theta, obs.theta_dot)
        return max(-self.force_limit_n, min(self.force_limit_n, force))

    def _swing_force(self, x, x_dot, theta, theta_dot):
        """Astrom-Furuta: dE/dt = m L theta' cos(theta) x'', so x'' = -k E sgn(theta' cos(theta))
        pumps the energy E (0 upright at rest) up to zero (sgn(0) = 1 starts a pole hanging at
        rest); a spring keeps the cart centred."""
        s, c = math.sin(theta), math.cos(theta)
        energy = 0.5 * self.J * theta_dot ** 2 + self.mL * self.g * (c - 1.0)
        accel = -self.energy_gain * energy / (self.mL * self.g) * math.copysign(1.0,
                                                                             theta_dot * c)
        accel = max(-self.max_accel, min(self.max_accel, accel))
        accel -= self.center_kx * x + self.center_kv * x_dot
        # The force that gives this cart acceleration, pole reaction included.
        theta_ddot = (self.mL * self.g * s + self.mL * c * accel) / self.J
        return self.m_total * accel - self.mL * (theta_ddot * c - theta_dot ** 2 * s)
