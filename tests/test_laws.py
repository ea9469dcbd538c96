"""The FTSMC laws (13), (17)-(18), (25)-(28), (34)-(36) in closed loop."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import ftsmc.envs
from ftsmc.errors import ConfigError
from ftsmc.experiment.runner import run_closed_loop
from ftsmc.gains import FTSMCGains, paper_gains
from ftsmc.laws import LAWS, Remark3, Theorem2, literal_eq34
from ftsmc.models import DuffingModel, ReducedPendulumModel, VanDerPolModel
from ftsmc.references import Sinusoid

EXAMPLES = {
    "vdp": (Sinusoid(2.0, 5.0), ("x1", "x2")),
    "pendulum": (Sinusoid(0.5, 1.0), ("theta", "theta_dot")),
}


def closed_loop(example, law_name, duration_s=8.0, **law_options):
    ref, keys = EXAMPLES[example]
    env = ftsmc.envs.make(example, duration_s=duration_s)
    law = LAWS[law_name](env.model, paper_gains(example), dt=env.control_timestep(),
                         **law_options)
    return run_closed_loop(env, law, ref, state_keys=keys, duration_s=duration_s), law


@pytest.mark.parametrize("example", ["vdp", "pendulum"])
@pytest.mark.parametrize("law_name", ["thm2", "thm3", "thm4", "remark3"])
def test_finite_time_convergence(example, law_name):
    """|e1| < 1e-3 and |e2| < 1e-2 for every t >= 8 s, from the paper's initial states and
    under the paper's disturbances (s(0) = e2(0) != 0, so this includes the reaching phase).
    Measured: the bound is entered at 5.3-5.5 s (pendulum) and 6.8-6.9 s (VDP) with the paper's
    gains; the slow part is the sliding phase, whose rate c1 = 0.5, c2 = 1.2 set."""
    result, _ = closed_loop(example, law_name, duration_s=12.0)
    late = result["t"] >= 8.0
    assert np.max(np.abs(result["e1"][late])) < 1e-3
    assert np.max(np.abs(result["e2"][late])) < 1e-2
    assert result["e1"][0] != 0 and result["s"][0] == pytest.approx(result["e2"][0])


@pytest.mark.parametrize("sdot_source", ["model", "difference", "observer"])
def test_remark3_converges_with_either_sdot_source(sdot_source):
    result, law = closed_loop("pendulum", "remark3", duration_s=10.0, sdot_source=sdot_source)
    late = result["t"] >= 7.0
    assert np.max(np.abs(result["e1"][late])) < 1e-3
    assert law.gains.chi_min <= law.chi_hat <= law.gains.chi_max


def test_sliding_lyapunov_function_decreases_outside_a_boundary_layer():
    """V2 = s^2 / 2 (Eq. 14) strictly decreases at every step where |s| > 0.01 under
    Theorem 2 with chi >= D (here D <= 0.3 + 0.2 + 0.1 |u| is bounded by 1.5 for |u| <= 9)."""
    gains = paper_gains("pendulum").replace(chi=1.5)
    env = ftsmc.envs.make("pendulum", duration_s=5.0)
    law = Theorem2(env.model, gains, dt=env.control_timestep())
    result = run_closed_loop(env, law, Sinusoid(0.5, 1.0), state_keys=("theta", "theta_dot"),
                             duration_s=5.0)
    v2 = 0.5 * result["s"] ** 2
    outside = np.abs(result["s"][:-1]) > 0.01
    assert outside.sum() > 50
    assert np.all(np.diff(v2)[outside] < 0)
    assert np.max(np.abs(result["force_n"])) < 9.0


adaptive = st.sampled_from(["thm3", "thm4", "remark3"])
finite = st.floats(-1e6, 1e6)


@given(law_name=adaptive, states=st.lists(st.tuples(finite, finite, finite, finite, finite),
                                          min_size=1, max_size=30),
       source=st.sampled_from(["model", "difference", "observer"]))
def test_adaptation_states_stay_finite_and_inside_their_bounds(law_name, states, source):
    g = paper_gains("pendulum")
    law = LAWS[law_name](ReducedPendulumModel(), g, dt=1e-3, sdot_source=source)
    for x1, x2, r, rd, rdd in states:
        law.compute(0.0, x1, x2, r, rd, rdd)
        assert g.chi_min <= law.chi_hat <= g.chi_max
        assert g.phi_min <= law.phi_hat <= g.phi_max
        assert math.isfinite(law.surface.z) and abs(law.surface.z) <= g.integral_limit


@given(x1=st.floats(-1e300, 1e300), x2=st.floats(-1e300, 1e300))
def test_adaptation_states_survive_extreme_finite_inputs(x1, x2):
    g = FTSMCGains()
    law = Remark3(VanDerPolModel(), g, dt=1e-3, sdot_source="difference")
    for _ in range(3):
        law.compute(0.0, x1, x2, 0.0, 0.0, 0.0)
    assert g.chi_min <= law.chi_hat <= g.chi_max and g.phi_min <= law.phi_hat <= g.phi_max
    assert math.isfinite(law.surface.z)


def test_adaptive_gains_sit_at_their_lower_bounds_with_the_model_sdot():
    """paper note 11: with the model's sdot (which omits d, paper note 10) (35)-(36) only see the
    loop's own reaching terms: phi_hat drops to its floor and chi_hat drifts down."""
    result, law = closed_loop("pendulum", "remark3", duration_s=10.0, sdot_source="model")
    assert law.chi_hat < 0.8 * law.gains.chi0
    assert np.all(result["phi_hat"] == law.gains.phi_min)


def test_the_first_step_fall_of_phi_hat_is_eq_27_at_the_capped_cosh():
    """The first-step fall of phi_hat: at t = 0, s = e2(0) = -1.5 and phi_hat s = -30, so the
    capped cosh^2 is cosh(10)^2 = 1.2e8 and s sdot < 0 (the reaching law works), so one Euler
    step of Eq. (35) moves phi_hat by more than phi0 - phi_min: projection puts it on the floor.
    Recomputes that step from the law's own internals."""
    g = paper_gains("pendulum")
    law = Remark3(ReducedPendulumModel(), g, dt=1e-3, sdot_source="model")
    law.compute(0.0, 0.5, -1.0, 0.0, 0.5, 0.0)  # x(0) = [0.5, -1], 0.5 sin t
    _, _, s, sdot, chi, phi = law.internals()[:6]
    b = ReducedPendulumModel().b(0.5, -1.0, 0.0)
    cosh2 = math.cosh(min(abs(g.phi0 * s), g.cosh_argument_limit)) ** 2
    rate = g.alpha * b * math.tanh(g.tanh_steepness * b) * cosh2 * sdot * s / (
        s * s + g.s_regularisation**2) / g.chi0
    assert s == pytest.approx(-1.5) and s * sdot < 0
    assert cosh2 > 1e8 and rate * law.dt < -(g.phi0 - g.phi_min)
    assert phi == g.phi_min


def _pendulum_truth_sdot(result, law):
    """sdot from the plant's own acceleration: x2'' - x2d'' + c1 S1 + c2 S2."""
    terms = np.array([law.surface.terms(a, c) for a, c in zip(result["e1"], result["e2"],
                                                              strict=True)])
    return (result["theta_ddot_engine"] - result["ref_ddot"] + law.surface.c1 * terms[:, 0]
            + law.surface.c2 * terms[:, 1])


def test_the_observer_sdot_contains_the_disturbance_and_the_model_sdot_does_not():
    """paper note 10: under the square disturbance (|d| = 0.5 rad/s^2 on top of the paper's), the
    model's sdot misses d entirely (its error is d); the observer's error is a fraction of it.
    Measured: RMS error 0.5 (model) against 0.09 (observer, 20 ms filter) over 5 s."""
    errors = {}
    for source in ("model", "observer"):
        env = ftsmc.envs.make("pendulum", duration_s=5.0, disturbance="square")
        law = Remark3(env.model, paper_gains("pendulum"), dt=1e-3, sdot_source=source)
        result = run_closed_loop(env, law, Sinusoid(0.5, 1.0),
                                 state_keys=("theta", "theta_dot"), duration_s=5.0)
        late = result["t"] > 0.05
        err = (result["sdot"] - _pendulum_truth_sdot(result, law))[late]
        errors[source] = float(np.sqrt(np.mean(err**2)))
    assert errors["model"] == pytest.approx(0.5, rel=0.02)
    assert errors["observer"] < 0.25 * errors["model"]


@pytest.mark.parametrize("beta", [0.01, 1.0])
def test_chi_hat_responds_to_a_step_disturbance_only_when_sdot_sees_it(beta):
    """A step of 5 rad/s^2 at t = 8 s (after convergence): with the observer chi_hat rises above
    its value before the step (Eq. 36 sees the jump in sdot); with the model's sdot it never
    rises (it only falls). beta = 1 makes the response large (measured 0.26 -> 5.9)."""
    peaks = {}
    for source in ("model", "observer"):
        env = ftsmc.envs.make("pendulum", duration_s=12.0,
                        disturbance=["paper-pendulum", {"kind": "step", "amplitude": 5.0,
                                                        "time_s": 8.0}])
        law = Remark3(env.model, paper_gains("pendulum").replace(beta=beta), dt=1e-3,
                      sdot_source=source)
        result = run_closed_loop(env, law, Sinusoid(0.5, 1.0),
                                 state_keys=("theta", "theta_dot"), duration_s=12.0)
        t, chi = result["t"], result["chi_hat"]
        before = chi[np.searchsorted(t, 8.0) - 1]
        peaks[source] = float(np.max(chi[t >= 8.0]) - before)
    assert peaks["model"] <= 0.0
    assert peaks["observer"] > (0.02 if beta < 0.1 else 2.0)


def test_a_plant_the_laws_have_never_seen_is_tracked_without_controller_change():
    env = ftsmc.envs.make("duffing", duration_s=15.0, disturbance="square")
    law = Remark3(DuffingModel(), FTSMCGains(), dt=env.control_timestep())
    result = run_closed_loop(env, law, Sinusoid(1.0, 2.0), state_keys=("x1", "x2"),
                             duration_s=15.0)
    late = result["t"] >= 10.0
    assert np.max(np.abs(result["e1"][late])) < 1e-3


def test_literal_equation_34_diverges_and_the_corrected_law_does_not():
    """paper note 1: Eq. (34) as printed (missing brace) loses the pendulum; the corrected law holds
    it. Pins the correction."""
    ref = Sinusoid(0.5, 1.0)
    env = ftsmc.envs.make("pendulum", duration_s=5.0)
    law = Remark3(env.model, paper_gains("pendulum"), dt=1e-3)
    law.reset()
    ts = env.reset()
    worst = 0.0
    for k in range(5000):
        t = k * 1e-3
        o = ts.observation
        u = literal_eq34(law, t, float(o["theta"]), float(o["theta_dot"]), *ref.sample(t))
        ts = env.step(u)
        worst = max(worst, abs(float(ts.observation["theta"]) - ref.sample(t + 1e-3)[0]))
        if ts.last() or worst > 3.0:
            break
    assert worst > 1.5  # the pole falls over (|e1| > 1.5 rad)
    corrected, _ = closed_loop("pendulum", "remark3", duration_s=5.0)
    assert np.max(np.abs(corrected["e1"])) <= 0.5 + 1e-9  # never worse than e1(0) = 0.5


def test_b_is_never_inverted_near_horizontal():
    law = Remark3(ReducedPendulumModel(), paper_gains("pendulum"), dt=1e-3)
    u = law.compute(0.0, math.pi / 2, 0.0, 0.0, 0.0, 0.0)
    assert math.isfinite(u) and law.b_guard_count == 1
    assert abs(u) <= 1.0 / law.gains.b_min * 1e3


def test_runs_are_bit_for_bit_deterministic_for_a_seed():
    def once(seed):
        env = ftsmc.envs.make("pendulum", duration_s=2.0,
                        disturbance=[{"kind": "noise", "std": 0.5, "seed": seed},
                                     "paper-pendulum"])
        law = Remark3(env.model, paper_gains("pendulum"), dt=1e-3, sdot_source="difference")
        return run_closed_loop(env, law, Sinusoid(0.5, 1.0), state_keys=("theta", "theta_dot"),
                               duration_s=2.0).data

    a, b, c = once(3), once(3), once(4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_bad_law_options_are_named():
    with pytest.raises(ConfigError, match="controller.sdot_source must satisfy"):
        Remark3(ReducedPendulumModel(), dt=1e-3, sdot_source="guess")
    with pytest.raises(ConfigError, match="controller.power_term must satisfy"):
        Remark3(ReducedPendulumModel(), dt=1e-3, power_term="cubic")
    with pytest.raises(ConfigError, match="controller.dt must satisfy"):
        Remark3(ReducedPendulumModel(), dt=0.0)
