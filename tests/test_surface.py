"""The integral surface of Eqs. (4)-(5)."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import ftsmc.envs
from ftsmc.gains import FTSMCGains, paper_gains
from ftsmc.laws import Remark3
from ftsmc.references import Sinusoid
from ftsmc.surface import IntegralSlidingSurface, piecewise_power, piecewise_power_array

exponent = st.floats(0.05, 0.95)


@given(gamma=exponent, rho=st.floats(1.0, 3.0), eps=st.floats(0.01, 0.99),
       e=st.floats(-50, 50))
def test_S_is_odd(gamma, rho, eps, e):
    assert piecewise_power(-e, gamma, rho, eps) == -piecewise_power(e, gamma, rho, eps)


@given(gamma=exponent, rho=st.floats(1.0, 3.0), eps=st.floats(0.01, 0.99))
def test_S_is_continuous_at_the_boundary(gamma, rho, eps):
    inner = piecewise_power(eps, gamma, rho, eps)
    outer = piecewise_power(eps * (1 + 1e-12), gamma, rho, eps)
    assert inner == pytest.approx(eps**gamma, rel=1e-12)
    # Lipschitz near eps: the jump across the boundary is O(1e-12) relative.
    assert abs(outer - inner) <= 1e-9 * inner
    assert piecewise_power(-eps * (1 + 1e-12), gamma, rho, eps) == pytest.approx(-inner, rel=1e-9)


def test_vectorised_S_equals_scalar():
    e = np.linspace(-2, 2, 401)
    ref = [piecewise_power(v, 0.5, 1.05, 0.08) for v in e]
    np.testing.assert_allclose(piecewise_power_array(e, 0.5, 1.05, 0.08), ref, rtol=1e-15)


def test_remark1_is_backwards_raising_eps_lowers_the_outer_gain():
    # paper note 5: eps^(gamma - rho) decreases as eps grows when gamma < rho.
    gains = [0.05 ** (1 / 3 - 1.1), 0.2 ** (1 / 3 - 1.1), 0.5 ** (1 / 3 - 1.1)]
    assert gains[0] > gains[1] > gains[2]


def test_surface_derivative_matches_finite_difference():
    """ds/dt = de2/dt + c1 S1 + c2 S2 (Eq. 7), checked against a central difference of s(t)
    recorded on the VDP plant under a smooth control."""
    gains = paper_gains("vdp")
    dt = 1e-4
    env = ftsmc.envs.make("vdp", control_timestep_s=dt, physics_substeps=1, disturbance="none")
    ref = Sinusoid(2.0, 5.0)
    surface = IntegralSlidingSurface(gains)
    ts = env.reset()
    s_hist, sdot_pred = [], []
    for k in range(3000):
        t = k * dt
        x1, x2 = float(ts.observation["x1"]), float(ts.observation["x2"])
        r, rd, rdd = ref.sample(t)
        e1, e2 = x1 - r, x2 - rd
        S1, S2 = surface.terms(e1, e2)
        s_hist.append(surface.value(e2))
        u = 3.0 * math.sin(2 * t)  # smooth open-loop input
        ts = env.step(u)
        e2_dot = env.diagnostics()["x2_dot"] - rdd
        sdot_pred.append(e2_dot + surface.integrand(S1, S2))
        surface.integrate(S1, S2, dt)
    s = np.array(s_hist)
    fd = (s[2:] - s[:-2]) / (2 * dt)
    pred = np.array(sdot_pred)[1:-1]
    # Euler integration of z and the central difference agree to O(dt) of the signal scale.
    assert np.max(np.abs(fd - pred)) < 5e-3 * np.max(np.abs(pred))


def test_reset_and_initial_value_is_e2():
    surface = IntegralSlidingSurface(FTSMCGains())
    surface.integrate(*surface.terms(1.0, 1.0), 0.1)
    assert surface.z != 0
    surface.reset()
    assert surface.z == 0.0 and surface.value(-1.5) == -1.5  # paper note 4: s(0) = e2(0)


@given(e1=st.floats(-1e300, 1e300), e2=st.floats(-1e300, 1e300))
def test_integral_stays_finite_and_bounded(e1, e2):
    g = FTSMCGains(integral_limit=100.0)
    surface = IntegralSlidingSurface(g)
    for _ in range(5):
        surface.integrate(*surface.terms(e1, e2), 0.01)
    assert math.isfinite(surface.z) and abs(surface.z) <= 100.0


def test_no_integral_windup_while_saturated():
    env = ftsmc.envs.make("pendulum", duration_s=2.0)
    law = Remark3(env.model, paper_gains("pendulum"), dt=env.control_timestep(), u_limit=0.5)
    ts = env.reset()
    saturated_steps = 0
    for k in range(200):
        z_before, chi_before, phi_before = law.surface.z, law.chi_hat, law.phi_hat
        o = ts.observation
        u = law.compute(k * 1e-3, float(o["theta"]), float(o["theta_dot"]), 0.0, 0.0, 0.0)
        assert abs(u) <= 0.5
        if law.saturated:
            saturated_steps += 1
            assert (law.surface.z, law.chi_hat, law.phi_hat) == (z_before, chi_before, phi_before)
        ts = env.step(u)
    assert saturated_steps > 100
