"""A batch in lanes (:func:`ftsmc.experiment.batch_runner.run_batch`'s ``lanes``): parts of it
stepped at once in their own threads. The rule that picks their number, results that never
depend on it, and a failing or interrupted lane that stops the others. The failures are
injected into a real lane's controller and wait on events, never on the clock."""

import json
import threading

import numpy as np
import pytest

from ftsmc.experiment import batch_runner, scenarios
from ftsmc.experiment.batch_runner import LANE_MIN_RUNS, _BatchLoop, _run_lanes, batch_lanes
from ftsmc.experiment.batch_runner import run_batch as batch

WAIT_S = 30.0  # what an injected lane waits at most for the event it needs (a failed test)


def _builts(name: str, n: int, duration_s: float = 0.3):
    base = scenarios.load_scenario(name)
    return [scenarios.build(scenarios.apply_overrides(
        base, [f"plant_options.cart_mass_scale={0.9 + 0.2 * i / max(n - 1, 1)!r}"]),
        duration_s=duration_s, seed=i) for i in range(n)]


def _lane_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("ftsmc-batch-lane-")]


def test_lanes_are_one_per_thread_while_each_has_its_minimum_of_runs():
    assert batch_lanes(256, threads=2) == 2
    assert batch_lanes(2 * LANE_MIN_RUNS, threads=2) == 2
    assert batch_lanes(2 * LANE_MIN_RUNS - 1, threads=2) == 1  # a lane would have too few
    assert batch_lanes(4096, threads=1) == 1  # a busy machine: one thread, one lane
    assert batch_lanes(1000, threads=16) == 1000 // LANE_MIN_RUNS
    assert batch_lanes(4096, threads=2, user_controlled=True) == 1  # a user's class: one


@pytest.mark.parametrize("lanes", [0, 8, 1.5, True, "2"])
def test_a_lane_count_outside_one_to_the_runs_is_refused_by_name(lanes):
    with pytest.raises(ValueError, match=rf"lanes must be an integer from 1 to the number of "
                                         rf"runs \(7\), got {lanes!r}"):
        batch(_builts("paper-track", 7, 0.01), lanes=lanes)


@pytest.mark.parametrize("name", ["paper-track", "swingup"])
def test_every_record_and_summary_is_the_same_bit_for_bit_on_any_number_of_lanes(name):
    one = batch(_builts(name, 7), lanes=1, keep_results=True)
    for lanes in (2, 3):
        timing: dict = {}
        other = batch(_builts(name, 7), lanes=lanes, keep_results=True, timing=timing)
        assert timing["lanes"] == lanes
        assert timing["env_steps"] == 7 * 300
        for a, b in zip(one, other, strict=True):
            assert a.result.fields == b.result.fields
            assert np.array_equal(a.result.data, b.result.data, equal_nan=True)
            assert _text(a.summary) == _text(b.summary)


def _text(summary: dict) -> str:
    """A summary as text, less its wall times: a NaN (no settling) equals itself there."""
    return json.dumps({k: v for k, v in summary.items()
                       if "wall" not in k and k != "realtime_factor"}, sort_keys=True)


def _loops(n_lanes: int, runs_per_lane: int = 2, duration_s: float = 1.0) -> list[_BatchLoop]:
    builts = _builts("paper-track", n_lanes * runs_per_lane, duration_s)
    return [_BatchLoop(builts[j::n_lanes], 1, True) for j in range(n_lanes)]


def _inject(loop: _BatchLoop, at_period: int, action) -> None:
    """``action()`` at the controller's call of period ``at_period`` of ``loop``."""
    compute, calls = loop.ctrl.compute, [0]

    def injected(*args, **kwargs):
        calls[0] += 1
        if calls[0] == at_period + 1:
            action()
        return compute(*args, **kwargs)

    loop.ctrl.compute = injected


def test_a_lane_that_fails_stops_the_others_and_its_error_is_raised():
    loops = _loops(2)
    stride = max(1, loops[0].horizon // batch_runner.PROGRESS_REPORTS)

    def fail():
        raise RuntimeError("lane 1 broke at period 3")

    def wait_for_the_failure():  # lane 0 goes on once lane 1 has failed and ended
        for thread in _lane_threads():
            thread.join(WAIT_S)

    _inject(loops[1], 3, fail)
    _inject(loops[0], 5, wait_for_the_failure)
    stop = threading.Event()
    with pytest.raises(RuntimeError, match="lane 1 broke at period 3"):
        _run_lanes(loops, stop)
    assert stop.is_set() and _lane_threads() == []
    # lane 0 stopped at its first progress check after period 5, not at its end
    assert int(loops[0].env.steps.max()) <= 5 + stride < loops[0].horizon


def test_an_interrupt_in_the_callers_lane_stops_every_other_lane_before_it_goes_on():
    loops = _loops(2)
    stride = max(1, loops[0].horizon // batch_runner.PROGRESS_REPORTS)
    stop = threading.Event()

    def interrupt():
        raise KeyboardInterrupt

    def wait_for_the_stop():  # lane 1 goes on once the interrupt has set the stop
        assert stop.wait(WAIT_S)

    _inject(loops[0], 4, interrupt)
    _inject(loops[1], 2, wait_for_the_stop)
    with pytest.raises(KeyboardInterrupt):
        _run_lanes(loops, stop)
    assert _lane_threads() == []
    assert int(loops[1].env.steps.max()) <= 2 + stride < loops[1].horizon


def test_the_lanes_report_the_progress_of_one_lane_in_their_parts():
    from ftsmc.experiment.progress import reporting_to

    one: list[float] = []
    three: list[float] = []
    for lanes, reports in ((1, one), (3, three)):
        with reporting_to(reports.append):
            batch(_builts("paper-track", 6, 0.5), lanes=lanes)
    assert len(three) == 3 * len(one) >= 3 * (batch_runner.PROGRESS_REPORTS - 1)
    assert sum(three) == pytest.approx(sum(one), rel=1e-12)
    assert 5.5 < sum(one) <= 6.0  # the runs' periods stepped, in runs, up to the last report
