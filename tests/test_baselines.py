"""Baselines behind the controller interface: each converges where it should."""

import math

import numpy as np
import pytest

import ftsmc.envs
from ftsmc.baselines import BoundaryLayerSMC, LinearStateFeedback, NonsingularTSM, linearise
from ftsmc.errors import ConfigError
from ftsmc.experiment.runner import run_closed_loop
from ftsmc.factory import CONTROLLERS, make_controller
from ftsmc.gains import paper_gains
from ftsmc.models import ReducedPendulumModel
from ftsmc.references import Constant, Sinusoid

DT = 1e-3  # control period [s] of the controllers built without a plant


def pendulum_run(controller, duration_s=10.0, ref=None):
    env = ftsmc.envs.make("pendulum", duration_s=duration_s)
    return run_closed_loop(env, controller, ref or Sinusoid(0.5, 1.0),
                           state_keys=("theta", "theta_dot"), duration_s=duration_s)


# Late |e1| bounds [rad] under the paper's disturbance: the saturated NTSM only reaches its
# boundary layer Phi = 0.05 in s = e1 + e2^(5/3), so its bound is wider.
TRACKING_BOUND = {"smc": 0.02, "ntsm": 0.02, "ntsm-sat": 0.05, "lqr": 0.02}


@pytest.mark.parametrize("name", sorted(TRACKING_BOUND))
def test_each_baseline_tracks_the_pendulum_reference(name):
    c = make_controller(name, ReducedPendulumModel(), ftsmc.envs.make("pendulum"))
    result = pendulum_run(c)
    late = result["t"] > 7.0
    assert np.max(np.abs(result["theta"] - result["ref"])[late]) < TRACKING_BOUND[name]


def test_smc_converges_to_its_boundary_layer():
    """On s = e2 + lam e1, |s| enters the boundary layer Phi and stays there."""
    c = BoundaryLayerSMC(ReducedPendulumModel(), DT, lam=2.0, K=1.0, Phi=0.05)
    result = pendulum_run(c)
    assert np.max(np.abs(result["s"][result["t"] > 3.0])) <= 0.05


def test_ntsm_is_non_singular_at_zero_velocity_error():
    """Feng-Yu-Man NTSM: u stays finite for e2 = 0 (the TSM singularity it removes)."""
    c = NonsingularTSM(ReducedPendulumModel(), DT)
    u = c.compute(0.0, 0.2, 0.0, 0.0, 0.0, 0.0)
    assert math.isfinite(u)


def test_ntsm_rejects_even_exponents_and_ratios_outside_1_2():
    with pytest.raises(ConfigError, match="ntsm.q must satisfy an odd positive integer"):
        NonsingularTSM(ReducedPendulumModel(), DT, p=5, q=4)
    with pytest.raises(ConfigError, match="ntsm.p must satisfy 1 < p/q < 2"):
        NonsingularTSM(ReducedPendulumModel(), DT, p=7, q=3)


def test_lqr_gain_solves_the_riccati_equation():
    model = ReducedPendulumModel()
    c = LinearStateFeedback.lqr(model, q=(100.0, 1.0), r_weight=0.01, dt=DT)
    a1, a2, b0 = linearise(model)
    A = np.array([[0, 1], [a1, a2]])
    B = np.array([[0], [b0]])
    K = np.array([[c.k1, c.k2]])
    closed = np.linalg.eigvals(A - B @ K)
    assert np.all(closed.real < 0)
    # K = R^-1 B^T P with P from the Riccati equation: check A^T P + P A - P B R^-1 B^T P + Q = 0
    import scipy.linalg

    P = scipy.linalg.solve_continuous_are(A, B, np.diag([100.0, 1.0]), np.array([[0.01]]))
    np.testing.assert_allclose(K, (B.T @ P) / 0.01, rtol=1e-10)


def test_pd_balances_from_a_small_lean():
    """PD has no integral action: under the paper's d it settles with a small offset
    (measured 1.9e-3 rad)."""
    c = LinearStateFeedback.pd(ReducedPendulumModel(), kp=100.0, kd=10.0, dt=DT)
    result = pendulum_run(c, duration_s=5.0, ref=Constant(0.0))
    assert np.max(np.abs(result["theta"][result["t"] > 3.0])) < 5e-3


def test_every_named_controller_is_built_by_the_factory():
    model = ReducedPendulumModel()
    # Period and force limit come from the plant, none from the factory or the controller.
    rig = ftsmc.envs.make("mujoco", control_timestep_s=2e-3, force_limit_n=17.0)
    for name in CONTROLLERS:
        options = {"kp": 1.0, "kd": 1.0} if name == "pd" else {}
        if name == "excite":
            options["u_limit"] = 15.0  # the excitation's own cap, below the rig's limit
        c = make_controller(name, model, rig, gains=paper_gains("rig"), **options)
        assert c.dt == 2e-3
        assert c.u_limit == (15.0 if name == "excite" else 17.0)
    with pytest.raises(ConfigError, match="controller options of 'smc'"):
        make_controller("smc", model, rig, banana=1)
