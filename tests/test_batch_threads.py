"""The MuJoCo batch's thread count: the rule that picks it, and results that never depend on it."""

import json

import pytest

from ftsmc.envs.batch_mujoco import BatchMujocoCartPendulum, fastest_nthread
from ftsmc.experiment import scenarios
from ftsmc.experiment.batch_runner import run_batch


def test_the_threads_are_the_idle_cpus_within_the_cpus_and_the_simulations():
    assert fastest_nthread(256, cpus=2, load=0.0) == 2  # quiet: both cores
    assert fastest_nthread(256, cpus=2, load=0.3) == 2
    assert fastest_nthread(256, cpus=2, load=1.7) == 1  # one busy process beside: one thread
    assert fastest_nthread(256, cpus=2, load=6.0) == 1  # never fewer than one
    assert fastest_nthread(1, cpus=16, load=0.0) == 1  # never more than the simulations
    assert fastest_nthread(3, cpus=16, load=0.0) == 3
    assert fastest_nthread(4096, cpus=16, load=4.2) == 12
    assert 1 <= fastest_nthread(4) <= 4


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
    assert 1 <= BatchMujocoCartPendulum(envs).nthread <= 2  # fastest_nthread(2) now
    assert BatchMujocoCartPendulum(envs, nthread=2).nthread == 2


def test_a_batch_takes_the_load_average_s_word_only_where_it_says_the_cpus_are_idle():
    """The load average lags by a minute; where it says the CPUs are busy, a batch looks at
    what they do now (``idle_cpus``, here given) before it gives up threads."""
    from ftsmc.experiment.batch_runner import batch_threads
    from ftsmc.experiment.executors import default_workers

    cpus = default_workers()

    def never():
        raise AssertionError("a quiet load average needs no sample")

    assert batch_threads(256, cpus=2, load=0.2, idle_cpus=never) == 2
    assert batch_threads(256, cpus=1, load=5.0, idle_cpus=never) == 1  # one CPU: nothing to ask
    # the load average still counts a job that has ended: the CPUs are idle now
    assert batch_threads(256, cpus=2, load=1.8, idle_cpus=lambda: cpus - 0.1) == 2
    # a process beside this one keeps a CPU busy now: one thread
    assert batch_threads(256, cpus=2, load=1.8, idle_cpus=lambda: cpus - 1.1) == 1
    assert batch_threads(256, cpus=2, load=1.8, idle_cpus=lambda: 0.0) == 1  # never fewer than 1
