"""The closed loop's fast paths read the same numbers as the plain interface, and the bench's
split of a step adds up to the step."""

import math

import pytest

from ftsmc.envs.mujoco_rig import MujocoCartPendulum


@pytest.mark.parametrize("substeps", [1, 2])
@pytest.mark.parametrize("names", [("force_n", "theta_ddot"), ("force_n",),
                                   ("x_ddot", "theta_true")])
def test_the_rigs_diagnostic_reader_gives_what_diagnostics_gives(names, substeps):
    env = MujocoCartPendulum(theta0=math.pi - 0.3, physics_substeps=substeps,
                             actuator_time_constant_s=0.004, rate_limit_n_per_s=2000.0)
    read = env.diagnostic_reader(names)
    env.reset()
    for k in range(300):
        env.step(15.0 * math.sin(0.05 * k))
        diag = env.diagnostics()
        assert read() == tuple(diag[name] for name in names)
    assert env.diagnostic_reader(("force_n", "no_such_name")) is None


def test_the_step_split_adds_up_to_the_closed_loops_step():
    from ftsmc.bench.step_split import PARTS, step_split_bench

    out = step_split_bench(quick=True)
    block = out["step_split"]
    total = block["closed_loop_step_us"]
    assert sum(block[f"{name}_us"] for name in PARTS) == pytest.approx(total, rel=1e-9)
    assert sum(block[f"{name}_share"] for name in PARTS) == pytest.approx(1.0, rel=1e-9)
    for name in ("physics", "supervisor", "sensor", "guard", "metrics"):
        assert 0 < block[f"{name}_us"] < total
    assert block["closed_loop_over_mj_step"] == block["physics_us"] / total
    target = out["step_split_targets"]["closed_loop_over_mj_step"]
    assert target["target"] == 0.3
    assert target["met"] == (target["measured"] >= 0.3)
