"""Analytic plants: RK4 with zero-order hold, the cart equation, the factory."""

import math

import numpy as np
import pytest

import ftsmc.envs
from ftsmc.envs.safety import UnsafeCommandError
from ftsmc.errors import ConfigError
from ftsmc.models import CartPoleParameters, ReducedPendulumModel


def simulate(env, u_of_t, n):
    ts = env.reset()
    out = [dict(ts.observation)]
    for k in range(n):
        ts = env.step(u_of_t(k * env.control_timestep()))
        out.append(dict(ts.observation))
    return out


def test_rk4_is_fourth_order():
    """Halving the RK4 step divides the error (against a fine reference) by ~16."""
    def final_x1(substeps):
        env = ftsmc.envs.make("vdp", physics_substeps=substeps, control_timestep_s=0.01,
                        disturbance="paper-vdp")
        return float(simulate(env, lambda t: math.sin(t), 200)[-1]["x1"])

    ref = final_x1(64)
    e1, e2 = abs(final_x1(1) - ref), abs(final_x1(2) - ref)
    assert 12 < e1 / e2 < 20


def test_command_is_held_over_the_control_period():
    """With a ZOH command the result does not depend on how the period is subdivided beyond
    RK4's own error: a 10 ms step with 10 substeps equals ten 1 ms steps of the same command."""
    a = ftsmc.envs.make("vdp", control_timestep_s=0.01, physics_substeps=10, disturbance="none")
    b = ftsmc.envs.make("vdp", control_timestep_s=0.001, physics_substeps=1, disturbance="none")
    sa = simulate(a, lambda t: 5.0 if t < 0.05 else -3.0, 10)
    sb = simulate(b, lambda t: 5.0 if t < 0.05 - 1e-12 else -3.0, 100)
    assert sa[-1]["x1"] == pytest.approx(sb[-1]["x1"], abs=1e-12)


def test_pendulum_theta_obeys_eq42_and_cart_the_full_equations():
    env = ftsmc.envs.make("pendulum", disturbance="none", theta0=0.3, theta_dot0=0.7)
    env.reset()
    env.step(2.5)
    d = env.diagnostics()
    model = ReducedPendulumModel()
    f, b = model.f_b(0.3, 0.7, 0.0)
    assert d["theta_ddot"] == pytest.approx(f + b * 2.5, rel=1e-14)
    expected_x = CartPoleParameters().cart_acceleration(0.3, 0.7, d["theta_ddot"], 2.5)
    assert d["x_ddot"] == pytest.approx(expected_x, rel=1e-14)


def test_frictionless_free_cart_pole_conserves_energy_and_momentum():
    """No force, no disturbance: horizontal momentum and total energy are invariants of the
    cart-pole, so they pin Eq. (42) and the cart equation together (incl. the sign of theta)."""
    p = CartPoleParameters()
    env = ftsmc.envs.make("pendulum", disturbance="none", theta0=0.4, theta_dot0=1.0, x_dot0=0.2,
                    control_timestep_s=1e-3)
    states = simulate(env, lambda t: 0.0, 2000)
    m, M, L = p.pole_mass_kg, p.total_mass_kg, p.half_length_m
    inertia = m * p.pole_length_m**2 / 12

    def invariants(s):
        th, w, v = s["theta"], s["theta_dot"], s["x_dot"]
        # Pole centre of mass at (x - L sin th, L cos th): theta counter-clockwise positive.
        vx, vz = v - L * math.cos(th) * w, -L * math.sin(th) * w
        momentum = p.cart_mass_kg * v + m * vx
        energy = (0.5 * p.cart_mass_kg * v**2 + 0.5 * m * (vx**2 + vz**2)
                  + 0.5 * inertia * w**2 + m * p.gravity_m_s2 * L * math.cos(th))
        return momentum, energy

    p0, e0 = invariants(states[0])
    for s in states[::100]:
        pk, ek = invariants(s)
        assert pk == pytest.approx(p0, abs=1e-10)
        assert ek == pytest.approx(e0, rel=1e-8)
    assert M > 0


def test_positive_force_tips_the_pole_toward_positive_theta():
    env = ftsmc.envs.make("pendulum", disturbance="none", theta0=0.0, theta_dot0=0.0)
    states = simulate(env, lambda t: 1.0, 50)
    assert states[-1]["x"] > 0 and states[-1]["theta"] > 0


def test_nonfinite_action_never_reaches_the_plant():
    env = ftsmc.envs.make("pendulum", disturbance="none")
    for bad in (math.nan, math.inf, -math.inf):
        env.reset()  # a refusal stops the plant until an explicit reset (docs/guard.md)
        before = env._state[:]
        with pytest.raises(UnsafeCommandError, match="never sent"):
            env.step(bad)
        assert env._state == before and env.guard.counters["nonfinite"] == 1


def test_force_limit_clamps_and_counts():
    env = ftsmc.envs.make("pendulum", disturbance="none", force_limit_n=2.0)
    env.reset()
    env.step(np.array([50.0]))
    assert env.diagnostics()["force_n"] == 2.0 and env.guard.counters["clamped"] == 1


def test_duration_ends_the_episode():
    env = ftsmc.envs.make("vdp", duration_s=0.01)
    ts = env.reset()
    n = 0
    while not ts.last():
        ts = env.step(0.0)
        n += 1
    assert n == 10 and env.stop_reason == "duration reached"


def test_factory_rejects_unknown_names_and_options_listing_the_valid_ones():
    with pytest.raises(ValueError, match="unknown plant 'cartpole'; valid plants: duffing"):
        ftsmc.envs.make("cartpole")
    with pytest.raises(ValueError, match="unknown option.*theta_0.*valid options: theta0"):
        ftsmc.envs.make("pendulum", theta_0=1.0)


def test_bad_plant_options_are_named():
    # The declared bounds (ftsmc.envs.analytic_options), the schema's own sentences.
    with pytest.raises(ConfigError, match=r"^physics_substeps must satisfy 1 <= physics_substeps "
                       r"<= 1000, an integer, got 0$"):
        ftsmc.envs.make("vdp", physics_substeps=0)
    with pytest.raises(ConfigError, match=r"^control_timestep_s must satisfy 5e-05 <= "
                       r"control_timestep_s <= 1, got -1$"):
        ftsmc.envs.make("pendulum", control_timestep_s=-1)
    with pytest.raises(ConfigError, match=r"^pole_mass_kg must satisfy 0.0001 <= pole_mass_kg "
                       r"<= 1000, got 0.0$"):
        ftsmc.envs.make("pendulum", pole_mass_kg=0.0)
    with pytest.raises(ConfigError, match=r"^plant.pole_mass_kg must satisfy"):
        CartPoleParameters(pole_mass_kg=0.0)  # the model's own check, on the same declaration
