"""The MuJoCo rig environment (envs/mujoco_rig.py): interface, timing, imperfections, errors."""

from __future__ import annotations

import math
import unittest

import mujoco
import numpy as np
import pytest
from dm_control.rl.control import PhysicsError
from plant_contract import StopUntilResetMixin

import ftsmc.envs
from ftsmc.disturbances import make_disturbance
from ftsmc.envs.interface import CART_POLE_OBSERVATIONS
from ftsmc.envs.mujoco_rig import MujocoCartPendulum, MujocoWarningError, rig_model
from ftsmc.envs.safety import PlantStoppedError
from ftsmc.envs.sensors import EncoderQuantizer
from ftsmc.errors import ConfigError
from ftsmc.models import CartPoleParameters, ReducedPendulumModel

FRICTIONLESS = dict(cart_friction_n=0.0, cart_damping_ns_m=0.0, pivot_damping_nms_rad=0.0,
                    rail="unlimited")


def _obs_array(ts):
    return np.array([ts.observation[n] for n in CART_POLE_OBSERVATIONS])


def _run(env, forces):
    """Observations (rows theta, theta_dot, x, x_dot) and diagnostics of a run from reset."""
    obs = [_obs_array(env.reset())]
    diags = []
    for f in forces:
        obs.append(_obs_array(env.step(np.array([f]))))
        diags.append(env.diagnostics())
    return np.array(obs), diags


class DmEnvConformanceTest(StopUntilResetMixin, unittest.TestCase):
    """dm_env's own contract checks (FIRST/MID/LAST sequencing, specs), with the plants'
    stop-until-reset rule in place of dm_env's auto-reset (tests/plant_contract.py)."""

    def make_object_under_test(self):
        return MujocoCartPendulum(duration_s=0.01)

    def make_action_sequence(self):
        for k in range(25):  # crosses the 10-step duration twice: LAST, refused step, reset
            yield np.array([(-1.0) ** k * 3.0])


def test_registered_under_mujoco_and_options_are_listed():
    env = ftsmc.envs.make("mujoco", rail="unlimited", theta0=0.1)
    assert isinstance(env, MujocoCartPendulum)
    assert env.rail == "unlimited"
    assert "physics_substeps" in ftsmc.envs.plant_options("mujoco")
    with pytest.raises(ValueError, match="unknown option.*rail_length"):
        ftsmc.envs.make("mujoco", rail_length=2.0)


def test_specs_and_time_follow_the_interface():
    env = MujocoCartPendulum(control_timestep_s=2e-3, physics_substeps=4)
    assert list(env.observation_spec()) == list(CART_POLE_OBSERVATIONS)
    spec = env.action_spec()
    assert spec.shape == (1,) and spec.name == "force_n"
    assert float(spec.minimum) == -20.0 and float(spec.maximum) == 20.0
    assert env.control_timestep() == 2e-3
    assert env.mj_model.opt.timestep == 5e-4
    ts = env.reset()
    assert ts.first() and ts.reward is None and env.time == 0.0
    for k in range(1, 26):
        ts = env.step(np.array([1.0]))
        assert ts.mid() and ts.reward == 0.0 and ts.discount == 1.0
        assert env.time == k * 2e-3
    assert env.mj_data.time == pytest.approx(env.time, abs=1e-12)
    for name, value in ts.observation.items():
        env.observation_spec()[name].validate(value)


def test_observation_is_the_state_at_env_time():
    env = MujocoCartPendulum(theta0=0.4, theta_dot0=-1.0, x0=0.1, x_dot0=0.2)
    ts = env.reset()
    np.testing.assert_array_equal(_obs_array(ts), [0.4, -1.0, 0.1, 0.2])
    for _ in range(7):
        ts = env.step(np.array([3.0]))
    d = env.mj_data
    np.testing.assert_array_equal(
        _obs_array(ts), [d.qpos[1], d.qvel[1], d.qpos[0], d.qvel[0]])
    # mj_step evaluates sensors before integrating, so sensordata lags by one physics step;
    # after mj_forward at the same state the encoders read exactly the observation.
    lagging = d.sensor("theta").data[0]
    assert lagging != ts.observation["theta"]
    mujoco.mj_forward(env.mj_model, d)
    assert d.sensor("theta").data[0] == ts.observation["theta"]
    assert d.sensor("x_dot").data[0] == ts.observation["x_dot"]


def test_float_and_array_actions_are_the_same():
    a, b = MujocoCartPendulum(theta0=0.2), MujocoCartPendulum(theta0=0.2)
    a.reset(), b.reset()
    for f in (1.0, -2.5, 7.0):
        oa = _obs_array(a.step(f))
        ob = _obs_array(b.step(np.array([f])))
        np.testing.assert_array_equal(oa, ob)
    with pytest.raises(ConfigError, match="action"):
        a.step(np.array([1.0, 2.0]))


def test_diagnostics_are_the_engine_accelerations_at_the_start_of_the_period():
    for substeps in (1, 4):
        env = MujocoCartPendulum(theta0=0.3, theta_dot0=0.5, physics_substeps=substeps)
        env.reset()
        assert env.diagnostics() == {}
        env.step(np.array([4.0]))
        diag = env.diagnostics()
        m = rig_model(timestep_s=env.mj_model.opt.timestep)
        d = mujoco.MjData(m)
        d.qpos[:] = [0.0, 0.3]
        d.qvel[:] = [0.0, 0.5]
        d.ctrl[0] = 4.0
        mujoco.mj_forward(m, d)
        assert diag["theta_ddot"] == pytest.approx(d.qacc[1], rel=1e-12)
        assert diag["x_ddot"] == pytest.approx(d.qacc[0], rel=1e-12)
        assert diag["force_n"] == 4.0
        assert diag["theta_true"] == env.mj_data.qpos[1]
        assert set(diag) == {"theta_ddot", "x_ddot", "force_n", "theta_true", "theta_dot_true",
                             "x_true", "x_dot_true"}


def test_duration_ends_the_run_and_the_next_step_waits_for_reset():
    env = MujocoCartPendulum(duration_s=0.0105)
    ts = env.reset()
    n = 0
    while not ts.last():
        ts = env.step(np.array([0.0]))
        n += 1
    assert n == 11 and env.stop_reason == "duration reached" and ts.discount == 1.0
    with pytest.raises(PlantStoppedError, match="call reset"):
        env.step(np.array([0.0]))
    ts = env.reset()
    assert ts.first() and env.time == 0.0 and env.stop_reason is None


@pytest.mark.parametrize(
    ("option", "value", "constraint"),
    [
        ("control_timestep_s", 0.0, "5e-05 <= control_timestep_s <= 1"),
        ("physics_substeps", 0, "1 <= physics_substeps <= 1000, an integer"),
        ("physics_substeps", 2.0, "an integer"),
        ("rail", "infinite", "one of 'finite', 'unlimited'"),
        ("integrator", "rk4", "one of"),
        ("rail_half_travel_m", -0.5, "0.05 <= rail_half_travel_m <= 10"),
        ("soft_rail_limit_m", 0.6, "soft_rail_limit_m < rail_half_travel_m = 0.5"),
        ("force_limit_n", 0.0, "0 < force_limit_n <= 10000 (inf allowed)"),
        ("force_limit_n", 1e300, "0 < force_limit_n <= 10000 (inf allowed)"),
        ("rate_limit_n_per_s", 1e13, "0 < rate_limit_n_per_s <= 1e+07 (inf allowed)"),
        ("cart_friction_n", -0.1, "0 <= cart_friction_n <= 100"),
        ("pivot_damping_nms_rad", math.nan, "0 <= pivot_damping_nms_rad <= 10, finite"),
        ("theta0", math.inf, "-100 <= theta0 <= 100, finite"),
        ("x0", 0.47, "|x0| < soft_rail_limit_m = 0.45"),
        ("duration_s", -1.0, "0 < duration_s <= 86400"),
        ("pole_counts_per_rev", 0, "4 <= pole_counts_per_rev <= 16777216, an integer"),
        ("pole_counts_per_rev", 1.5, "an integer"),
        ("measurement_delay_steps", -2, "0 <= measurement_delay_steps <= 1000, an integer"),
        ("measurement_delay_steps", 10**13, "measurement_delay_steps <= 1000"),
        ("x_noise_std_m", -1e-3, "0 <= x_noise_std_m <= 1"),
        ("theta_noise_std_rad", 1e300, "0 <= theta_noise_std_rad <= 1"),
        ("actuator_time_constant_s", -0.01, "0 <= actuator_time_constant_s <= 1"),
        ("pole_mass_scale", 0.0, "0.1 <= pole_mass_scale <= 10"),
        ("cart_mass_scale", 1e300, "0.1 <= cart_mass_scale <= 10"),
        ("pole_length_scale", 1e-13, "0.1 <= pole_length_scale <= 10"),
        ("velocity_cutoff_hz", -5.0, "0.1 <= velocity_cutoff_hz <= 10000"),
        ("disturbance_cart_force_n", "big", "a real number"),
        ("seed", 1.5, "an integer"),
        ("nonfinite", "ignore", "one of 'raise', 'stop'"),
        ("scene", "no", "true or false"),
        ("velocity_from_counts", "yes", "true or false"),
        ("model_xml", "/nonexistent/rig.xml", "the path of an existing MJCF file"),
    ],
)
def test_bad_options_raise_config_error_naming_option_constraint_and_value(
        option, value, constraint):
    with pytest.raises(ConfigError) as info:
        MujocoCartPendulum(**{option: value})
    message = str(info.value)
    assert option in message and constraint in message and repr(value) in message


def test_same_seed_gives_bit_identical_noisy_observations():
    options = dict(seed=123, theta_noise_std_rad=0.01, theta_dot_noise_std_rad_s=0.1,
                   x_noise_std_m=1e-3, x_dot_noise_std_m_s=0.01, theta0=0.2)
    forces = np.sin(np.arange(300) * 0.05) * 5.0
    a, _ = _run(MujocoCartPendulum(**options), forces)
    b, _ = _run(MujocoCartPendulum(**options), forces)
    assert np.array_equal(a, b)
    c, _ = _run(MujocoCartPendulum(**{**options, "seed": 124}), forces)
    assert not np.array_equal(a, c)


def test_noise_has_the_configured_spread_around_the_true_state():
    std = (0.02, 0.3, 0.004, 0.05)
    env = MujocoCartPendulum(seed=5, theta0=math.pi, theta_noise_std_rad=std[0],
                             theta_dot_noise_std_rad_s=std[1], x_noise_std_m=std[2],
                             x_dot_noise_std_m_s=std[3])
    obs, diags = _run(env, np.zeros(4000))
    true = np.array([[d["theta_true"], d["theta_dot_true"], d["x_true"], d["x_dot_true"]]
                     for d in diags])
    err = obs[1:] - true
    np.testing.assert_allclose(err.std(axis=0), std, rtol=0.05)
    np.testing.assert_allclose(err.mean(axis=0) / np.array(std), 0.0, atol=0.05)


def test_encoder_quantisation_step_sizes():
    env = MujocoCartPendulum(pole_counts_per_rev=4096, cart_counts_per_m=10000, theta0=0.5,
                             rail="unlimited")
    obs, diags = _run(env, 8.0 * np.sin(np.arange(1500) * 0.01))
    q_theta, q_x = 2 * math.pi / 4096, 1e-4
    for col, q, key in ((0, q_theta, "theta_true"), (2, q_x, "x_true")):
        counts = obs[1:, col] / q
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
        true = np.array([d[key] for d in diags])
        assert np.max(np.abs(obs[1:, col] - true)) <= 0.5 * q * (1 + 1e-9)
        steps = np.diff(np.unique(obs[:, col]))
        assert np.min(steps) == pytest.approx(q, rel=1e-9)
    # The velocities are still the engine's (velocity_from_counts is off).
    assert obs[-1, 1] == diags[-1]["theta_dot_true"]


def test_velocity_from_counts_tracks_the_true_velocity():
    env = MujocoCartPendulum(pole_counts_per_rev=4096, cart_counts_per_m=20000,
                             velocity_from_counts=True, velocity_cutoff_hz=30.0, theta0=2.0)
    obs, diags = _run(env, np.zeros(2000))  # free swing of the hanging-down pendulum
    true_w = np.array([d["theta_dot_true"] for d in diags])
    err = obs[1:, 1] - true_w
    # A 30 Hz filter lags a ~1 Hz swing by ~1/(2 pi 30) s: small against a ~6 rad/s swing.
    assert np.max(np.abs(true_w)) > 4.0
    assert np.sqrt(np.mean(err[200:] ** 2)) < 0.25
    # Without the filter the estimate is the raw difference: multiples of one count per step.
    raw = MujocoCartPendulum(pole_counts_per_rev=4096, velocity_from_counts=True,
                             velocity_cutoff_hz=None, theta0=2.0)
    obs_raw, _ = _run(raw, np.zeros(300))
    unit = EncoderQuantizer.rotary(4096).step / 1e-3
    np.testing.assert_allclose(obs_raw[1:, 1] / unit, np.round(obs_raw[1:, 1] / unit), atol=1e-6)


@pytest.mark.parametrize("k", [1, 3])
def test_measurement_delay_is_exactly_k_steps(k):
    forces = 5.0 * np.cos(np.arange(100) * 0.1)
    plain, _ = _run(MujocoCartPendulum(theta0=0.3), forces)
    delayed, _ = _run(MujocoCartPendulum(theta0=0.3, measurement_delay_steps=k), forces)
    np.testing.assert_array_equal(delayed[k:], plain[:-k])
    np.testing.assert_array_equal(delayed[:k], np.repeat(plain[:1], k, axis=0))


def test_actuator_lag_has_the_configured_time_constant():
    tau = 0.02
    env = MujocoCartPendulum(actuator_time_constant_s=tau, physics_substeps=2)
    env.reset()
    t, force = [], []
    for k in range(1, 80):
        env.step(np.array([10.0]))
        t.append(k * 1e-3)
        force.append(env.mj_data.act[0])
    t, force = np.array(t), np.array(force)
    # First-order step response f = F (1 - exp(-t / tau)): ln(1 - f/F) is a line of slope -1/tau.
    slope = np.polyfit(t, np.log(1.0 - force / 10.0), 1)[0]
    assert -1.0 / slope == pytest.approx(tau, rel=1e-9)
    assert force[19] == pytest.approx(10.0 * (1 - math.exp(-1)), rel=1e-9)  # at t = tau
    assert env.diagnostics()["force_n"] < 10.0


def test_parameter_perturbation_changes_the_simulated_plant_consistently():
    env = MujocoCartPendulum(pole_mass_scale=1.5, cart_mass_scale=0.8, pole_length_scale=1.2,
                             friction_scale=2.0, damping_scale=3.0)
    named = env.physics.named.model
    assert named.body_mass["pole"] == pytest.approx(0.15, rel=1e-15)
    assert named.body_mass["cart"] == pytest.approx(0.8, rel=1e-15)
    assert named.body_ipos["pole", "z"] == pytest.approx(0.3, rel=1e-15)
    assert named.body_inertia["pole", "y"] == pytest.approx(0.15 * 0.6**2 / 12, rel=1e-14)
    assert named.dof_frictionloss["slider"] == pytest.approx(0.2)
    assert named.dof_damping["slider"] == pytest.approx(0.3)
    assert named.dof_damping["hinge"] == pytest.approx(3e-4)
    assert env.params.pole_mass_kg == pytest.approx(0.15, rel=1e-15)
    assert env.params.cart_mass_kg == pytest.approx(0.8, rel=1e-15)
    assert env.params.pole_length_m == pytest.approx(0.6, rel=1e-15)
    assert env.nominal_params == CartPoleParameters()  # what a controller believes
    # The perturbed rig still obeys Eq. (42) for its own (true) parameters.
    free = MujocoCartPendulum(pole_mass_scale=1.5, cart_mass_scale=0.8, pole_length_scale=1.2,
                              theta0=0.7, theta_dot0=1.0, **FRICTIONLESS)
    free.reset()
    free.step(np.array([6.0]))
    f, b = ReducedPendulumModel(free.params).f_b(0.7, 1.0, 0.0)
    assert free.diagnostics()["theta_ddot"] == pytest.approx(f + b * 6.0, rel=1e-9)


def test_theta_channel_disturbance_adds_exactly_d_to_theta_ddot():
    env = MujocoCartPendulum(disturbance="paper-pendulum", theta0=0.5, theta_dot0=-1.0,
                             **FRICTIONLESS)
    model = ReducedPendulumModel(env.params)
    d = make_disturbance("paper-pendulum")
    ts = env.reset()
    for k in range(200):
        u = 3.0 * math.sin(0.05 * k)
        th, w = float(ts.observation["theta"]), float(ts.observation["theta_dot"])
        ts = env.step(np.array([u]))
        f, b = model.f_b(th, w, 0.0)
        expected = f + b * u + d(k * 1e-3, th, w, u)
        assert env.diagnostics()["theta_ddot"] == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_external_forces_on_cart_and_pole():
    # A force on the cart is the same as the same motor force.
    a, _ = _run(MujocoCartPendulum(theta0=0.3, disturbance_cart_force_n=2.0, **FRICTIONLESS),
                np.zeros(50))
    b, _ = _run(MujocoCartPendulum(theta0=0.3, **FRICTIONLESS), np.full(50, 2.0))
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    # A horizontal force F at the pole's centre of mass has generalised forces
    # (F on the slider, -F L cos(theta) on the hinge).
    F, theta0, L = 1.5, 0.3, 0.25
    env = MujocoCartPendulum(theta0=theta0, disturbance_pole_force_n=F, **FRICTIONLESS)
    env.reset()
    env.step(np.array([0.0]))
    pushed = env.diagnostics()
    ref = MujocoCartPendulum(theta0=theta0, disturbance_cart_force_n=F,
                             disturbance_pole_torque_nm=-F * L * math.cos(theta0), **FRICTIONLESS)
    ref.reset()
    ref.step(np.array([0.0]))
    assert pushed["theta_ddot"] == pytest.approx(ref.diagnostics()["theta_ddot"], rel=1e-12)
    assert pushed["x_ddot"] == pytest.approx(ref.diagnostics()["x_ddot"], rel=1e-12)
    # A callable is evaluated at the time of each step (zero before 5 ms here).
    late = MujocoCartPendulum(theta0=0.3, disturbance_cart_force_n=lambda t: 2.0 * (t >= 0.005),
                              **FRICTIONLESS)
    c, _ = _run(late, np.zeros(50))
    quiet, _ = _run(MujocoCartPendulum(theta0=0.3, **FRICTIONLESS), np.zeros(50))
    np.testing.assert_array_equal(c[:6], quiet[:6])
    assert c[7, 3] > quiet[7, 3]


def test_mujoco_warnings_raise_an_error_naming_them(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo may log the warnings to ./MUJOCO_LOG.TXT
    env = MujocoCartPendulum(disturbance_cart_force_n=lambda t: math.nan if t > 0.0015 else 0.0)
    env.reset()
    env.step(np.array([0.0]))
    env.step(np.array([0.0]))
    # MuJoCo 4.0 warned mjWARN_BADQACC on this step; 4.1 warns a step later, and the rig
    # refuses the non-finite state on the step it appears either way.
    with pytest.raises(MujocoWarningError, match="mjWARN_BADQACC|non-finite physics state") as info:
        env.step(np.array([0.0]))
    assert isinstance(info.value, PhysicsError)
    assert env.stop_reason == str(info.value)
    with pytest.raises(PlantStoppedError, match="call reset"):
        env.step(np.array([0.0]))

    fast = MujocoCartPendulum(theta_dot0=1e12)
    fast.reset()
    with pytest.raises(MujocoWarningError, match="mjWARN_BADQVEL"):
        fast.step(np.array([0.0]))


def test_unlimited_rail_lets_the_cart_travel_metres():
    env = MujocoCartPendulum(theta0=0.0, **FRICTIONLESS)
    env.reset()
    for _ in range(2000):
        ts = env.step(np.array([20.0]))
    assert ts.mid() and env.stop_reason is None
    assert ts.observation["x"] > 5.0
    assert env.guard.counters["soft_limit_stops"] == 0


def test_benchmark_reports_rates_for_all_three_loops():
    from ftsmc.bench.mujoco_loop import benchmark_step_rates

    rates = benchmark_step_rates(seconds=0.05)
    for key in ("mj_step_per_s", "env_step_per_s", "env_step_diagnostics_per_s",
                "dm_control_cartpole_step_per_s"):
        assert rates[key] > 0
    assert rates["env_step_median_us"] > 0
    assert rates["env_over_mj_step"] == pytest.approx(
        rates["env_step_per_s"] / rates["mj_step_per_s"])


def test_the_model_xml_is_the_compiled_specs_and_kept():
    """``model_xml()`` is the spec's MJCF as it compiled, taken once (the run log's
    attachment, :func:`ftsmc.experiment.run_record.run_info`), and it compiles back to the
    same physics."""
    from ftsmc.experiment import scenarios
    from ftsmc.experiment.run_record import run_info

    env = MujocoCartPendulum(pole_mass_scale=1.3, rail="finite")
    xml = env.model_xml()
    assert xml == env.spec.to_xml() and env.model_xml() is xml
    again = mujoco.MjModel.from_xml_string(xml)
    assert np.array_equal(again.body_mass, env.mj_model.body_mass)
    assert np.array_equal(again.jnt_range, env.mj_model.jnt_range)
    built = scenarios.build(scenarios.load_scenario("swingup"), duration_s=0.1)
    assert run_info(built, built.config).model_xml is built.env.model_xml()
