"""The MuJoCo batch's thread count: the rule that picks it, and results that never depend on it."""

import json

import pytest

from ftsmc.envs.batch_mujoco import SIMS_PER_THREAD, BatchMujocoCartPendulum, fastest_nthread
from ftsmc.experiment import scenarios
from ftsmc.experiment.batch_runner import run_batch


def test_one_thread_below_the_measured_size_then_one_per_block_within_the_cpus():
    assert fastest_nthread(1, cpus=16) == 1
    assert fastest_nthread(2 * SIMS_PER_THREAD - 1, cpus=16) == 1
    assert fastest_nthread(2 * SIMS_PER_THREAD, cpus=16) == 2
    assert fastest_nthread(100 * SIMS_PER_THREAD, cpus=4) == 4
    assert fastest_nthread(100 * SIMS_PER_THREAD, cpus=1) == 1
    assert fastest_nthread(4) >= 1


def _builts(n: int):
    base = scenarios.load_scenario("paper-track")
    return [scenarios.build(scenarios.apply_overrides(
        base, [f"plant_options.cart_mass_scale={0.9 + 0.05 * i!r}"]), duration_s=0.3, seed=i)
        for i in range(n)]


@pytest.mark.parametrize("nthread", [0, 2])
def test_a_batch_gives_the_same_summaries_on_any_thread_count(nthread):
    default = run_batch(_builts(4))
    other = run_batch(_builts(4), nthread=nthread)
    # As text: a NaN index (no settling within 0.3 s) is equal to itself there.
    strip = [json.dumps({k: v for k, v in o.summary.items()
                         if "wall" not in k and k != "realtime_factor"}, sort_keys=True)
             for o in (*default, *other)]
    assert strip[:4] == strip[4:]


def test_the_batch_takes_the_fastest_thread_count_unless_told():
    envs = [b.env for b in _builts(2)]
    assert BatchMujocoCartPendulum(envs).nthread == fastest_nthread(2) == 1
    assert BatchMujocoCartPendulum(envs, nthread=2).nthread == 2
