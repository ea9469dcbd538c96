"""The batch's per-period C glue (ftsmc.envs.batch_glue) against the batch's numpy path: the
same observations, forces, accelerations, counters, stops and errors, period by period, and
only finite commands within the limits in MuJoCo's ``ctrl``."""

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import ftsmc.envs
from ftsmc.envs.batch_glue import numpy_cos_is_libm
from ftsmc.envs.batch_mujoco import BatchMujocoCartPendulum
from ftsmc.experiment import scenarios

pytestmark = pytest.mark.skipif(not numpy_cos_is_libm(), reason="numpy's cos is not libm's")


def _scenario_envs(name, n, overrides=()):
    base = scenarios.load_scenario(name)
    return [scenarios.build(scenarios.apply_overrides(base, [
        f"plant_options.cart_mass_scale={0.9 + 0.2 * i / (n - 1)!r}", *overrides]),
        duration_s=1.0, seed=i).env for i in range(n)]


def _box_envs(n):
    from ftsmc.bench import sweep_box

    return [b.env for b in sweep_box._builts(1.0)[:n]]


def _limited_envs(n):
    """Rate-limited, clamped rigs on two physics substeps with a square and a triangle wave
    (the disturbance values given to the glue), all measured two periods late (one delay
    line), one with position noise."""
    waves = [{"kind": "square", "amplitude": 0.5 + 0.1 * i, "period_s": 0.3} for i in range(n)]
    waves[1] = {"kind": "triangle", "amplitude": 0.7, "period_s": 0.4}
    return [ftsmc.envs.make("mujoco", seed=i, physics_substeps=2, force_limit_n=9.0,
                            rate_limit_n_per_s=4000.0, soft_rail_limit_m=0.3,
                            disturbance=waves[i], theta0=0.3 * i, measurement_delay_steps=2,
                            **({"x_noise_std_m": 1e-3} if i == 2 else {}))
            for i in range(n)]


CASES = {
    "paper disturbance, unlimited": lambda: _scenario_envs("paper-track", 6),
    "swing-up, finite rail": lambda: _scenario_envs("swingup", 6),
    "wide box draws": lambda: _box_envs(12),
    "rate limit, two substeps, waves": lambda: _limited_envs(5),
}


def _state(batch):
    return (batch.observation_array(), batch.applied_force_n, batch.theta_ddot, batch.x_ddot,
            batch.steps, batch.active, batch.guard.last_force_n,
            *batch.guard.counters.values())


@pytest.mark.parametrize("case", list(CASES))
def test_the_glue_steps_the_batch_as_numpy_does_bit_for_bit(case):
    glued = _glued_against_numpy(case)
    # every case ends runs by refusal and by duration or soft stop; the guard clamps
    reasons = {r.split(" ")[0] for r in glued.stop_reason if r}
    assert "action" in reasons and reasons & {"duration", "safe"}


def _glued_against_numpy(case):
    """The case's rigs stepped on the glue and on numpy's path, compared after every
    period; the glued batch."""
    envs = CASES[case]()
    glued, numpy_path = (BatchMujocoCartPendulum(envs, nthread=1, native=native)
                         for native in (True, False))
    for batch in (glued, numpy_path):
        batch.reset()
    assert glued.glue_reason is None and numpy_path.glue_reason == "native=False"
    n = len(envs)
    rng = np.random.default_rng(7)
    drift = np.where(np.arange(n) % 3 == 0, 6.0, 0.0)  # carts pushed to the soft limit
    for k in range(1500):
        u = rng.normal(0.0, 25.0, n) + 10.0 * np.sin(k / 40.0) + drift
        if k % 331 == 17:
            u[k % n] = (np.nan, np.inf, -np.inf)[k % 3]
        for batch in (glued, numpy_path):
            batch.step_array(u)
        for a, b in zip(_state(glued), _state(numpy_path), strict=True):
            np.testing.assert_array_equal(a, b, err_msg=f"period {k}")
        assert glued.stop_reason == numpy_path.stop_reason and glued.error == numpy_path.error
        if not glued.any_active:
            break
    # the glue ran most periods (numpy's guard: a refused command or a soft-limit stop)
    assert glued._glue.periods > 0.95 * k
    return glued


def test_the_glue_says_why_a_batch_keeps_the_numpy_path(monkeypatch):
    forced = BatchMujocoCartPendulum([ftsmc.envs.make("mujoco", disturbance_cart_force_n=0.3)
                                      for _ in range(2)])
    forced.reset()
    assert forced.glue_reason == "a cart force, pole force or pole torque disturbance"
    monkeypatch.setenv("FTSMC_KERNEL", "0")
    off = BatchMujocoCartPendulum([ftsmc.envs.make("mujoco") for _ in range(2)])
    off.reset()
    assert off.glue_reason == "compiled kernels are off (FTSMC_KERNEL=0)"


@settings(max_examples=40, deadline=None)
@example([0.0, -1.0, 0.0, 0.0, 0.0, -4.0, 0.0, 0.0, 0.0, np.inf, 0.0, 0.0])  # a stop: 0 N at once
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=12,
                max_size=12))
def test_only_finite_guarded_forces_reach_mujoco_on_the_glue(values):
    """Any command, through the glue: MuJoCo's ctrl holds finite forces within each rig's
    limit and rate limit, and the batch ends exactly the rigs numpy's guard ends."""
    envs = [ftsmc.envs.make("mujoco", force_limit_n=5.0 + i, rate_limit_n_per_s=3000.0,
                            nonfinite="stop" if i % 2 else "raise", seed=i) for i in range(4)]
    glued, numpy_path = (BatchMujocoCartPendulum(envs, nthread=1, native=native)
                         for native in (True, False))
    limits = np.array([5.0 + i for i in range(4)])
    for batch in (glued, numpy_path):
        batch.reset()
    for k in range(3):
        u = np.array(values[4 * k:4 * k + 4])
        last = glued.guard.last_force_n.copy()
        for batch in (glued, numpy_path):
            batch.step_array(u)
        ctrl = glued._ctrl[:, 0]
        assert np.isfinite(ctrl).all() and (np.abs(ctrl) <= limits).all()
        moved = np.abs(glued.guard.last_force_n - last)
        # within the rate limit, but for a rig stopped now: a safe stop sends 0 N at once
        running = np.array([r is None for r in glued.stop_reason])
        assert (moved[running] <= 3000.0 * glued.dt * (1 + 1e-12)).all()
        for a, b in zip(_state(glued), _state(numpy_path), strict=True):
            np.testing.assert_array_equal(a, b)
        assert glued.stop_reason == numpy_path.stop_reason
