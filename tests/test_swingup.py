"""Swing-up and balance supervisor on the MuJoCo rig, and the rig's runs (issue: MuJoCo rig)."""

import math

import numpy as np
import pytest
from conftest import load_script

import ftsmc.envs
from ftsmc.errors import ConfigError
from ftsmc.experiment import runner, scenarios
from ftsmc.gains import paper_gains
from ftsmc.laws import Remark3
from ftsmc.models import CartPoleParameters, ReducedPendulumModel
from ftsmc.swingup import SupervisorGains, SwingUpSupervisor, wrap_angle

#: The sink keeping the rig's true pole angle per row, the estimator study's own.
TrueAngle = load_script("robustness_wide").TrueAngle

FORCE_LIMIT_N = 20.0
SWINGUP_WITHIN_S = 6.0  # measured 3.1 s without noise
HOLD_S = 10.0

NOISY_RIG = dict(theta_noise_std_rad=2e-3, theta_dot_noise_std_rad_s=0.02, x_noise_std_m=1e-3,
                 x_dot_noise_std_m_s=0.01, cart_friction_n=0.2, cart_damping_ns_m=0.2)


def run_scenario(name, *overrides, duration_s=None, seed=None, **plant):
    config = scenarios.apply_overrides(scenarios.load_scenario(name), list(overrides))
    built = scenarios.build(config, duration_s=duration_s, seed=seed, plant_overrides=plant)
    result = runner.run_closed_loop(built.env, built.controller, built.reference,
                                    state_keys=built.state_keys, duration_s=built.duration_s,
                                    nominal_model=built.nominal_model)
    return result, built


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_swingup_succeeds_with_noise_and_friction(seed):
    """From theta = pi at rest: upright (|theta| < 0.05 rad) within 6 s and held for 10 s, the
    cart never beyond the soft rail limit, the force never beyond its limit."""
    result, built = run_scenario("swingup", duration_s=SWINGUP_WITHIN_S + HOLD_S, seed=seed,
                                 **NOISY_RIG)
    s = result.summary
    assert result.stop_reason == "duration reached"
    assert s["swingup_time_s"] <= SWINGUP_WITHIN_S
    assert s["upright_held_s"] >= HOLD_S - 1e-3
    assert s["max_abs_x_m"] < built.env.guard.soft_rail_limit_m
    assert np.max(np.abs(result["force_n"])) <= FORCE_LIMIT_N
    assert s["guard"]["soft_limit_stops"] == 0 and s["guard"]["nonfinite"] == 0


def test_ftsmc_is_only_used_where_cos_theta_is_large():
    """The supervisor never hands FTSMC a state with |cos theta| < cos(release angle)."""
    result, built = run_scenario("swingup", duration_s=8.0)
    balance = result["mode"] == 1.0
    assert balance.any() and (~balance).any()
    theta = np.array([wrap_angle(v) for v in result["theta"][balance]])
    release = built.controller.gains.release_angle_rad
    assert np.min(np.abs(np.cos(theta))) >= math.cos(release) - 1e-12
    assert built.controller.law.b_guard_count == 0
    # swing-up rows carry no surface (nan); balance rows do
    assert np.all(np.isnan(result["s"][~balance])) and np.all(np.isfinite(result["s"][balance]))


def test_switch_has_hysteresis():
    law = Remark3(ReducedPendulumModel(), paper_gains("rig"), dt=1e-3)
    sup = SwingUpSupervisor(law, CartPoleParameters(), SupervisorGains(), force_limit_n=20.0)
    g = sup.gains
    sup.compute_cart_pole(0.0, 0.5 * g.catch_capture_rad, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert sup.mode == 1
    between = 0.5 * (g.catch_angle_rad + g.release_angle_rad)
    sup.compute_cart_pole(0.0, between, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert sup.mode == 1  # stays in balance between the two thresholds
    sup.compute_cart_pole(0.0, 1.1 * g.release_angle_rad, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert sup.mode == 0
    sup.compute_cart_pole(0.0, between, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert sup.mode == 0  # and does not re-catch there
    assert sup.switches == 2


def test_catch_region_is_the_unstable_mode_and_the_cart_room():
    """The catch needs the unstable mode theta + theta'/lambda of upright (lambda from the
    nominal model) and the cart's stopping point inside their bounds, not only a small angle."""
    law = Remark3(ReducedPendulumModel(), paper_gains("rig"), dt=1e-3)
    p = CartPoleParameters()
    sup = SwingUpSupervisor(law, p, SupervisorGains(), force_limit_n=20.0)
    g = sup.gains
    M, m, l = p.total_mass_kg, p.pole_mass_kg, p.pole_length_m
    lam = math.sqrt(2 * p.gravity_m_s2 * M / (l * (4 / 3 * M - m)))
    assert sup.upright_rate_s == pytest.approx(lam, rel=1e-12)
    theta = 0.9 * g.catch_angle_rad
    # Falling toward upright on the separatrix (theta' = -lambda theta): caught.
    assert sup.in_catch_region(theta, -lam * theta, 0.0, 0.0)
    # Same angle at rest: the unstable mode is theta itself, beyond the capture bound.
    assert not sup.in_catch_region(theta, 0.0, 0.0, 0.0)
    # On the separatrix but with the cart running at the rail: not caught.
    assert not sup.in_catch_region(theta, -lam * theta, 0.1, 1.5)
    assert sup.in_catch_region(theta, -lam * theta, 0.1, -0.2)


def test_outer_loop_integral_keeps_the_cart_centred_against_a_constant_disturbance():
    """A constant 1.0 rad/s^2 on the pole needs a constant lean; the integral of the cart
    error lets the cart come back to the centre instead of settling at theta*/k_x."""
    dist = 'plant_options.disturbance={kind = "step", amplitude = 1.0, time_s = 0.0}'
    result, built = run_scenario("balance", dist, duration_s=20.0)
    late = result["t"] > 15.0
    assert result.stop_reason == "duration reached"
    assert np.max(np.abs(result["x"][late])) < 0.03
    # Without the integral, the cart sits near theta*/k_x: far off centre.
    off, _ = run_scenario("balance", dist, "controller.supervisor.center_ki_rad_s_m=0.0",
                          duration_s=20.0)
    assert np.mean(np.abs(off["x"][off["t"] > 15.0])) > 5 * np.max(np.abs(result["x"][late]))


def _supervisor(**gains):
    law = Remark3(ReducedPendulumModel(), paper_gains("rig"), dt=1e-3)
    return SwingUpSupervisor(law, CartPoleParameters(), SupervisorGains(**gains),
                             force_limit_n=20.0)


def test_energy_target_adapts_once_per_swing_and_stays_bounded():
    """Over the top without a catch lowers the target by one step, a turning point in the upper
    half outside the catch region raises it by one; noise around the turning point adapts once
    (the pole must pass the lower half in between), and the target stays within
    +-energy_margin_max."""
    sup = _supervisor()
    g = sup.gains
    start = sup.energy_margin

    def feed(states):
        for th, rate in states:
            sup.compute_cart_pole(0.0, th, rate, 0.0, 0.0, 0.0, 0.0, 0.0)

    fast = 1.5 * g.catch_rate_rad_s  # too fast to be caught
    feed([(2.0, fast), (0.01, fast), (-0.01, fast)])  # through the bottom, over the top
    assert sup.mode == 0 and sup.energy_margin == pytest.approx(start - g.energy_margin_step)
    feed([(0.01, -fast), (-0.01, -fast)])  # over again without the lower half: no change
    assert sup.energy_margin == pytest.approx(start - g.energy_margin_step)
    # Through the bottom, then stalling at 1 rad (outside the catch region), with noise.
    feed([(2.5, 1.0), (1.0, 0.01), (1.0, -0.01), (1.0, 0.01), (1.0, -0.01)])
    assert sup.energy_margin == pytest.approx(start)
    for _ in range(40):
        feed([(2.5, 1.0), (1.0, 0.01), (1.0, -0.01)])
    assert sup.energy_margin == pytest.approx(g.energy_margin_max)
    for _ in range(40):
        feed([(2.5, fast), (0.01, fast), (-0.01, fast)])
    assert sup.energy_margin == pytest.approx(-g.energy_margin_max)
    sup.reset()
    assert sup.energy_margin == start


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_an_encoder_angle_that_reads_exactly_zero_at_the_top_still_counts_as_a_crossing(
        direction):
    """A quantised angle steps -1 count, 0, +1 count over the top (a 1024-count encoder at
    4 rad/s moves less than a count per period): that is one crossing, the target falls by one
    step; the product test of signs (-c * 0 = 0) saw none and left the pole spinning."""
    sup = _supervisor()
    g = sup.gains
    count = 2.0 * math.pi / 1024
    fast = direction * 1.5 * g.catch_rate_rad_s
    for th in (-direction * 2.0, -direction * 0.3, -direction * count, 0.0, direction * count,
               2.0 * direction * count):
        sup.compute_cart_pole(0.0, th, fast, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert sup.energy_margin == pytest.approx(g.energy_margin - g.energy_margin_step)


#: A corner of the box where a fixed energy target spins the pole over the top for the whole
#: run: 1.5 N of Coulomb friction holds the cart, a 1 rad/s^2 step disturbance feeds the pole.
SPINNING = dict(cart_mass_scale=1.2, pole_mass_scale=0.8, pole_length_scale=1.1,
                cart_friction_n=1.5, damping_scale=0.5, force_limit_n=16.0, x_noise_std_m=0.001,
                theta0=3.4916)


def test_adapted_energy_target_catches_a_pole_a_fixed_target_leaves_spinning():
    dist = 'plant_options.disturbance={kind = "step", amplitude = 1.0}'
    fixed, _ = run_scenario("swingup", dist, "controller.supervisor.energy_margin_step=0.0",
                            duration_s=15.0, seed=4078727247, **SPINNING)
    assert not math.isfinite(fixed.summary["first_catch_time_s"])
    adapted, built = run_scenario("swingup", dist, duration_s=15.0, seed=4078727247, **SPINNING)
    assert adapted.summary["first_catch_time_s"] < 10.0
    assert adapted.summary["swingup_time_s"] < 10.0
    assert adapted.stop_reason == "duration reached"
    assert adapted.summary["max_abs_x_m"] < built.env.guard.soft_rail_limit_m


def test_catch_needs_room_for_the_cart_velocity_the_catch_adds():
    """A pole falling back fast toward upright from the -x side pushes the cart toward +x while
    it is caught: with the cart at rest 0.16 m right of the centre (room enough for a cart at
    rest) the catch is refused, at the mirrored position accepted; the predicted velocity change
    is -4L/3 theta' - g int theta along the reference's glide."""
    sup = _supervisor()
    g, p = sup.gains, sup.params
    theta, rate = 0.3, -2.3  # unstable mode theta + theta'/lambda = -0.11 rad: catchable
    assert abs(theta + rate / sup.upright_rate_s) < g.catch_capture_rad
    w = g.reference_filter_rad_s
    dv = sup.catch_velocity_change(theta, rate)
    assert dv == pytest.approx(-4 / 3 * p.half_length_m * rate
                               - p.gravity_m_s2 * (2 * theta / w + rate / w**2), rel=1e-12)
    assert dv > 0.3
    assert abs(sup.stopping_point(0.16, 0.0)) < g.catch_cart_m < sup.stopping_point(0.16, dv)
    assert not sup.in_catch_region(theta, rate, 0.16, 0.0)
    assert sup.in_catch_region(theta, rate, -0.16, 0.0)


def test_rail_aware_lean_brakes_with_the_largest_lean_near_the_rail():
    """In balance with the cart heading for the rail (its stopping point beyond rail_limit -
    center_rail_m) the lean target is center_max_rad toward the cart's side: the smoothed
    reference reaches it; without the term it stays at the linear loop's value."""
    refs = {}
    for rail in (0.05, 0.0):
        sup = _supervisor(center_rail_m=rail)
        sup.compute_cart_pole(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        assert sup.mode == 1
        for k in range(1000):  # 1 s at a state the plant would not hold: the loop alone
            sup.compute_cart_pole(k * 1e-3, 0.0, 0.0, 0.3, 0.4, 0.0, 0.0, 0.0)
        refs[rail] = sup.internals()[sup.internal_fields.index("theta_ref")]
    g = SupervisorGains()
    assert abs(_supervisor().stopping_point(0.3, 0.4)) > g.rail_limit_m - g.center_rail_m
    assert refs[0.05] == pytest.approx(g.center_max_rad, abs=1e-3)
    assert refs[0.0] < 0.8 * g.center_max_rad


def test_predicted_pole_state_follows_the_upright_linearisation():
    """With no force the prediction over n periods is explicit Euler of theta'' = a1 theta:
    within 1e-3 of the exact exp(lambda t) solution on the unstable mode."""
    sup = _supervisor(delay_compensation_s=0.02)
    assert sup.prediction_steps == 20
    lam = sup.upright_rate_s
    th, rate = sup.predict_pole(0.01, lam * 0.01)
    exact = 0.01 * math.exp(lam * 0.02)
    assert th == pytest.approx(exact, rel=1e-2) and rate == pytest.approx(lam * exact, rel=1e-2)
    assert _supervisor(delay_compensation_s=0.0).predict_pole(0.01, 0.5) == (0.01, 0.5)


def test_delay_compensation_removes_the_limit_cycle_of_a_30_ms_delay():
    """Balancing through a 30 ms measurement delay: without the prediction the inner loop
    rings at the force limit (measured 0.032 rad, 20 N); with the 10 ms prediction it settles
    (measured 0.011 rad, 6.9 N)."""
    out = {}
    for dc in (0.01, 0.0):
        r, _ = run_scenario("balance", f"controller.supervisor.delay_compensation_s={dc}",
                            duration_s=8.0, measurement_delay_steps=30)
        late = r["t"] > 4.0
        assert r.stop_reason == "duration reached"
        out[dc] = (np.max(np.abs(r["theta"][late])), np.max(np.abs(r["force_n"][late])))
    assert out[0.01][0] < 0.02 and out[0.01][1] < 15.0
    assert out[0.0][0] > 2 * out[0.01][0] and out[0.0][1] >= FORCE_LIMIT_N - 1e-9


#: 1024 counts per revolution on the pole and on the cart's 1 cm pulley [counts/m].
COARSE_ENCODERS = dict(pole_counts_per_rev=1024, cart_counts_per_m=1024 / (2 * math.pi * 0.01),
                       velocity_from_counts=True, measurement_delay_steps=0,
                       actuator_time_constant_s=0.0)


@pytest.mark.parametrize("theta0", [math.pi, 2.5])
def test_observer_keeps_a_1024_count_balance_out_of_the_low_pass_limit_cycle(theta0):
    """1024 counts/rev, velocities from the counts, no delay, no lag, both estimators at their
    50 Hz: after the swing-up (6 s on) the true pole angle stays within 0.01 rad with the
    alpha-beta observer (measured 0.0044 rad, less than one count, 6.1 mrad), while the
    low-pass of the backward difference limit-cycles at the force limit (measured 0.08-0.26
    rad, 20 N)."""
    late_amplitude = {}
    for estimator in ("observer", "lowpass"):
        config = scenarios.load_scenario("swingup")
        built = scenarios.build(config, duration_s=12.0, seed=0, plant_overrides=dict(
            COARSE_ENCODERS, velocity_estimator=estimator, theta0=theta0))
        sink = TrueAngle(built.env)
        r = runner.run_closed_loop(built.env, built.controller, built.reference,
                                   state_keys=built.state_keys, duration_s=12.0, sinks=[sink])
        assert r.stop_reason == "duration reached"
        late = r["t"] > 6.0
        theta = np.array([wrap_angle(a) for a in sink.theta])
        late_amplitude[estimator] = float(np.max(np.abs(theta[late])))
        if estimator == "observer":
            assert r.summary["swingup_time_s"] < 6.0
    assert late_amplitude["observer"] < 0.01, late_amplitude
    assert late_amplitude["lowpass"] > 0.05, late_amplitude


def test_energy_margin_max_must_cover_the_start_target():
    with pytest.raises(ConfigError, match="supervisor.energy_margin_max must satisfy"):
        SupervisorGains(energy_margin=0.2, energy_margin_max=0.1)
    with pytest.raises(ConfigError, match="supervisor.delay_compensation_s"):
        SupervisorGains(delay_compensation_s=-0.01)


def test_release_angle_must_keep_b_away_from_zero():
    with pytest.raises(ConfigError, match="supervisor.release_angle_rad must satisfy"):
        SupervisorGains(release_angle_rad=1.4)


def test_energy_is_zero_upright_and_negative_hanging():
    law = Remark3(ReducedPendulumModel(), paper_gains("rig"), dt=1e-3)
    sup = SwingUpSupervisor(law, force_limit_n=20.0)
    p = CartPoleParameters()
    assert sup.energy(0.0, 0.0) == 0.0
    assert sup.energy(math.pi, 0.0) == pytest.approx(-2 * p.pole_mass_kg * p.gravity_m_s2
                                                     * p.half_length_m)


def test_force_for_acceleration_inverts_the_cart_pole_model():
    """The swing-up's acceleration-to-force map agrees with the frictionless MuJoCo rig."""
    env = ftsmc.envs.make("mujoco", cart_friction_n=0.0, cart_damping_ns_m=0.0,
                    pivot_damping_nms_rad=0.0, theta0=2.0, theta_dot0=1.0, force_limit_n=1e3,
                    rail="unlimited")
    law = Remark3(ReducedPendulumModel(), paper_gains("rig"), dt=1e-3)
    sup = SwingUpSupervisor(law, force_limit_n=1e3)
    env.reset()
    force = sup.force_for_acceleration(2.0, 1.0, 3.0)
    env.step(force)
    assert env.diagnostics()["x_ddot"] == pytest.approx(3.0, rel=1e-6)


def test_saturation_freezes_the_inner_law():
    """Balancing with a 2 N limit from a 0.3 rad lean (falling back toward upright, inside the
    catch region) saturates: while saturated, neither the surface integral nor the adaptive
    gains move (no wind-up)."""
    env = ftsmc.envs.make("mujoco", theta0=0.3, theta_dot0=-1.2, force_limit_n=2.0)
    law = Remark3(ReducedPendulumModel(), paper_gains("rig"), dt=1e-3)
    sup = SwingUpSupervisor(law, force_limit_n=2.0)
    ts = env.reset()
    saturated = 0
    for k in range(300):
        o = {n: float(v) for n, v in ts.observation.items()}
        before = (law.surface.z, law.chi_hat, law.phi_hat, sup.mode)
        u = sup.compute_cart_pole(k * 1e-3, o["theta"], o["theta_dot"], o["x"], o["x_dot"],
                                  0.0, 0.0, 0.0)
        assert abs(u) <= 2.0
        if law.saturated and sup.mode == 1 and before[3] == 1:
            saturated += 1
            assert (law.surface.z, law.chi_hat, law.phi_hat) == before[:3]
        ts = env.step(u)
        if ts.last():
            break
    assert saturated > 10


def test_balance_holds_and_centres_the_cart():
    result, _ = run_scenario("balance", duration_s=15.0)
    late = result["t"] > 10.0
    assert np.max(np.abs(result["theta"][late])) < 1e-2
    assert np.max(np.abs(result["x"][late])) < 2e-2


def test_track_follows_a_feasible_reference_on_the_finite_rail():
    result, built = run_scenario("track", duration_s=15.0)
    late = result["t"] > 5.0
    err = np.abs(result["theta"] - result["ref"])[late]
    assert np.max(err) < 0.03  # measured 0.016 rad on a 0.1 rad reference
    assert result.summary["max_abs_x_m"] < built.env.guard.soft_rail_limit_m


def test_paper_track_on_mujoco_is_within_a_factor_of_the_analytic_run():
    """The paper's tracking run on the unlimited, frictionless MuJoCo rail versus the analytic
    Eq. (42) plant, both with the paper's d(x, t): IAE and ITAE within a factor 1.5 (measured
    within 2 %), late errors small on both."""
    mj, _ = run_scenario("paper-track", duration_s=10.0)
    an, _ = run_scenario("pendulum", duration_s=10.0)
    for key in ("iae_e1", "iae_e2", "itae_e1", "itae_e2"):
        ratio = mj.summary[key] / an.summary[key]
        assert 1 / 1.5 < ratio < 1.5, (key, ratio)
    late = mj["t"] > 8.0
    assert np.max(np.abs(mj["theta"] - mj["ref"])[late]) < 1e-3
    assert mj.summary["max_abs_x_m"] > 1.0  # the paper's reference needs metres of rail


def test_rig_runs_are_deterministic_for_a_seed():
    a, _ = run_scenario("swingup", duration_s=3.0, seed=7, **NOISY_RIG)
    b, _ = run_scenario("swingup", duration_s=3.0, seed=7, **NOISY_RIG)
    c, _ = run_scenario("swingup", duration_s=3.0, seed=8, **NOISY_RIG)
    assert np.array_equal(a.data, b.data, equal_nan=True)
    assert not np.array_equal(a.data, c.data, equal_nan=True)


def test_summary_reports_the_lumped_disturbance():
    result, _ = run_scenario("balance", duration_s=2.0)
    d = result["theta_ddot_engine"] - result["theta_ddot_model"]
    np.testing.assert_allclose(result["lumped_disturbance"], d)
    assert result.summary["lumped_disturbance_rms"] == pytest.approx(
        float(np.sqrt(np.mean(d**2))))


#: Successes of the 32 corner draws the suite requires (docs/robustness.md lists the failing
#: draw with its rerun command).
CORNER_SUCCESSES = 31


@pytest.mark.slow
def test_swingup_survives_the_corners_of_the_uncertainty_box(tmp_path):
    """The 32 corner draws of examples/sweeps/robustness_corners.toml (every factor of the box at
    an extreme, disturbances at full amplitude) through ``ftsmc sweep``'s engine: swung up
    before 10 s, held to 15 s, no safety stop, cart off the end stops, force within limits."""
    from pathlib import Path

    from ftsmc.experiment.sweep import load_spec, run_sweep

    spec = load_spec(Path(__file__).parents[1] / "examples" / "sweeps"
                     / "robustness_corners.toml")
    result = run_sweep(spec, tmp_path, executor="serial", progress=False, plots=False)
    assert len(result.rows) == 32 and all(r["engine"] == "batch" for r in result.rows)
    successes = sum(r["success"] for r in result.rows)
    assert successes >= CORNER_SUCCESSES, [r["command"] for r in result.rows
                                           if not r["success"]]
    assert all(r["max_abs_u"] <= 20.0 for r in result.rows)
    assert result.summary["controllers"]["scenario"]["success_ci95"][1] <= 1.0


#: Of the wide box's 32 corners (examples/sweeps/robustness_wide_corners.toml): the measured
#: count (docs/robustness.md: 23 of 32 with the wide box's supervisor gains) less a margin of
#: two draws.
WIDE_CORNER_SUCCESSES = 21


@pytest.mark.slow
def test_swingup_survives_the_corners_of_the_wide_box(tmp_path):
    """The 32 corner draws of the wide box (every factor at an extreme: cart x0.6/1.6, pole
    x0.6/1.8 and x0.85/1.15, 0/2 N friction, 12/24 N motor, 0/8 ms lag, 1024/4096 counts,
    0/15 ms delay, a horizontal start 0.1 m off centre, disturbances at full amplitude) through
    ``ftsmc sweep``'s engine, with the force within the motor's limit."""
    from pathlib import Path

    from ftsmc.experiment.sweep import load_spec, run_sweep

    spec = load_spec(Path(__file__).parents[1] / "examples" / "sweeps"
                     / "robustness_wide_corners.toml")
    result = run_sweep(spec, tmp_path, executor="serial", progress=False, plots=False)
    assert len(result.rows) == 32 and all(r["engine"] == "batch" for r in result.rows)
    successes = sum(r["success"] for r in result.rows)
    assert successes >= WIDE_CORNER_SUCCESSES, [r["command"] for r in result.rows
                                                if not r["success"]]
    assert all(r["max_abs_u"] <= r["plant_options.force_limit_n"] for r in result.rows)


def test_lqr_can_be_the_inner_law_of_the_swingup_scenario():
    """``controller.inner = "lqr"`` passes the scenario schema and swings up (measured 3.0 s
    from hanging at rest) under the same supervisor."""
    from ftsmc.baselines import LinearStateFeedback

    result, built = run_scenario("swingup", 'controller.inner="lqr"', duration_s=8.0)
    assert isinstance(built.controller.law, LinearStateFeedback)
    assert result.stop_reason == "duration reached"
    assert result.summary["swingup_time_s"] < SWINGUP_WITHIN_S
