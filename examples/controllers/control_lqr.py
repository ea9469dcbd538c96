"""Balance with python-control's ``lqr`` (``pip install 'ftsmc[control]'``).

Run it on the MuJoCo rig:
    ftsmc run balance --set controller.law=examples/controllers/control_lqr.py:ControlLQR

``obs.x, obs.x_dot, obs.theta, obs.theta_dot`` [m, m/s, rad, rad/s], theta = 0 upright,
counter-clockwise positive; ``step`` returns the cart force [N]. The linear model is the
uniform-rod cart-pole linearised upright (see energy_lqr.py for the equations).
"""

import math

import control
import numpy as np


class ControlLQR:
    def __init__(self, force_limit_n, cart_mass_kg=1.0, pole_mass_kg=0.1, pole_length_m=0.5,
                 gravity_m_s2=9.8, q_x=10.0, q_theta=100.0, r_force=0.1):
        m_total = cart_mass_kg + pole_mass_kg
        mL = pole_mass_kg * 0.5 * pole_length_m               # m L [kg m]
        J = pole_mass_kg * pole_length_m ** 2 / 3.0           # [kg m^2] about the pivot
        den = m_total * J - mL ** 2
        A = [[0, 1, 0, 0], [0, 0, mL ** 2 * gravity_m_s2 / den, 0],
             [0, 0, 0, 1], [0, 0, m_total * mL * gravity_m_s2 / den, 0]]
        B = [[0], [J / den], [0], [mL / den]]
        K, _, _ = control.lqr(A, B, np.diag([q_x, 1.0, q_theta, 1.0]), [[r_force]])
        self.K = np.asarray(K)[0]
        self.force_limit_n = min(force_limit_n, 1e3)

    def reset(self):
        pass

    def step(self, t, obs):
        theta = math.remainder(obs.theta, 2 * math.pi)
        force = -float(self.K @ np.array([obs.x, obs.x_dot, theta, obs.theta_dot]))
        return max(-self.force_limit_n, min(self.force_limit_n, force))
