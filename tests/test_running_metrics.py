"""Summaries computed as the rows go by: equal to ftsmc.metrics on the recorded data, named
columns (the ``state_keys`` bug), and a run's memory that does not grow with its duration."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import ftsmc.envs
from ftsmc import metrics
from ftsmc.experiment import runner, scenarios
from ftsmc.factory import make_controller
from ftsmc.gains import paper_gains
from ftsmc.references import Sinusoid
from ftsmc.running_metrics import RunningSummary


def _close(a: dict, b: dict, keys, rtol=1e-12):
    for k in keys:
        x, y = a[k], b[k]
        if isinstance(x, float) and (math.isnan(x) or math.isinf(x)):
            assert (math.isnan(y) if math.isnan(x) else x == y), k
        else:
            assert x == pytest.approx(y, rel=rtol, abs=1e-300), k


@pytest.mark.parametrize("chunk", [1, 2, 3, 100, 4096, 10_001])
def test_running_summary_equals_metrics_summarize_for_any_chunking(chunk):
    rng = np.random.default_rng(3)
    n = 10_001
    t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, n))  # non-uniform instants too
    e1 = np.sin(3 * t) * np.exp(-t) + 1e-3 * rng.standard_normal(n)
    e2 = np.cos(5 * t) * np.exp(-0.3 * t)
    u = rng.standard_normal(n) + 5 * np.sin(2 * t)
    s = np.exp(-t) * np.sin(20 * t)
    ref = metrics.summarize(t, e1, e2, u, s, isv_method="zoh")
    acc = RunningSummary(isv_method="zoh")
    for i in range(0, n, chunk):
        acc.add(t[i:i + chunk], e1[i:i + chunk], e2[i:i + chunk], u[i:i + chunk],
                s[i:i + chunk])
    _close(acc.result(), ref, ref)
    assert acc.n == n


def test_a_band_never_left_gives_the_first_instant_and_one_never_entered_gives_inf():
    t = np.linspace(0.0, 1.0, 50)
    acc = RunningSummary(reaching_band=1.0, cutoff_hz=10.0)
    for i in range(0, 50, 7):
        sl = slice(i, i + 7)
        acc.add(t[sl], 5 + 0 * t[sl], 0 * t[sl], 0 * t[sl], 0.5 + 0 * t[sl])
    out = acc.result()
    assert out["reaching_time"] == 0.0 and out["settling_time"] == math.inf


def _pendulum_run(keep_rows: bool, state_keys=("theta", "theta_dot"), duration_s=3.0):
    env = ftsmc.envs.make("pendulum", duration_s=duration_s)
    law = make_controller("remark3", env.model, env, gains=paper_gains("pendulum"))
    return runner.run_closed_loop(env, law, Sinusoid(0.5, 1.0), state_keys=state_keys,
                                  duration_s=duration_s, keep_rows=keep_rows)


def test_the_runner_summary_without_rows_equals_the_summary_of_the_recorded_rows():
    kept = _pendulum_run(True, duration_s=10.0)  # 10001 rows: three chunks of 4096 and a tail
    flat = _pendulum_run(False, duration_s=10.0)
    assert len(flat.data) == 0 and len(kept.data) == 10_000
    keys = [k for k in kept.summary if k not in ("wall_s", "guard", "stop_reason")]
    _close(flat.summary, kept.summary, keys)
    t = kept["t"]
    e1 = np.mod(kept["theta"] - kept["ref"] + np.pi, 2 * np.pi) - np.pi
    ref = metrics.summarize(t, e1, kept["theta_dot"] - kept["ref_dot"], kept["force_n"],
                            kept["s"], isv_method="zoh")
    _close(flat.summary, ref, ref)


def test_the_scored_columns_are_the_state_keys_not_the_first_observations():
    """Was: ``data[:, 1]`` (theta) scored whatever ``state_keys`` said."""
    result = _pendulum_run(True, state_keys=("x", "x_dot"), duration_s=1.0)
    assert result.fields[1] == "theta"
    t = result["t"]
    e1_x = result["x"] - result["ref"]
    assert result.summary["iae_e1"] == pytest.approx(metrics.iae(t, e1_x), rel=1e-12)
    wrong = np.mod(result["theta"] - result["ref"] + np.pi, 2 * np.pi) - np.pi
    assert abs(result.summary["iae_e1"] - metrics.iae(t, wrong)) > 1e-3
    assert result.summary["iae_e2"] == pytest.approx(
        metrics.iae(t, result["x_dot"] - result["ref_dot"]), rel=1e-12)


def test_batch_and_recorded_summaries_use_the_same_scorer():
    built = scenarios.build(scenarios.load_scenario("balance"), duration_s=1.0)
    result = runner.run_closed_loop(built.env, built.controller, built.reference,
                                    state_keys=built.state_keys, duration_s=1.0,
                                    nominal_model=built.nominal_model)
    again = runner.summarise(result, "force_n", 0.0, 1000, state_keys=built.state_keys)
    again.update(runner.cart_pole_summary(result, built.env))
    keys = [k for k in again if k not in ("wall_s", "stop_reason")]
    _close(again, result.summary, keys, rtol=0)


_RSS_PROBE = """
import json, resource

def rss_kib():
    return int(open("/proc/self/statm").read().split()[1]) * resource.getpagesize() // 1024

import ftsmc.envs
from ftsmc.experiment import runner
from ftsmc.factory import make_controller
from ftsmc.gains import paper_gains
from ftsmc.references import Sinusoid

def run(duration_s):
    env = ftsmc.envs.make("vdp", duration_s=duration_s)
    law = make_controller("remark3", env.model, env, gains=paper_gains("vdp"))
    r = runner.run_closed_loop(env, law, Sinusoid(2.0, 5.0), state_keys=("x1", "x2"),
                               duration_s=duration_s, keep_rows=False)
    return r.summary["steps"]

run(5.0)  # imports, caches and the first chunks
before, peak_before = rss_kib(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
steps = run(600.0)
after, peak_after = rss_kib(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"growth_kib": after - before, "peak_growth_kib": peak_after - peak_before,
                  "steps": steps}))
"""


@pytest.mark.slow
def test_a_ten_minute_run_grows_resident_memory_by_less_than_20_mb():
    proc = subprocess.run([sys.executable, "-c", _RSS_PROBE], capture_output=True, text=True,
                          timeout=1200, check=True)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["steps"] == 600_000
    # Resident set after the 10-minute run over the one after a 5 s run. The rows used to stay
    # in RAM: about 0.9 kB per step, 540 MB here. What is left is the command kept for the
    # chattering share (8 B per step, 4.8 MB) and allocator slack.
    assert out["growth_kib"] < 20 * 1024, out
    # The peak adds the DCT of that command at the end of the run (about 4 copies of it).
    assert out["peak_growth_kib"] < 40 * 1024, out


@pytest.mark.parametrize("chunk", [64, 4096])
def test_instants_that_stop_being_uniform_midway_still_match(chunk):
    rng = np.random.default_rng(5)
    n = 9000
    # A plant's clock (k dt, as the plants compute it), then a jittery stretch.
    t = np.arange(n) * 1e-3
    t[6000:] += np.cumsum(rng.uniform(0.0, 2e-4, n - 6000))
    u = np.sin(40 * t) + 0.1 * rng.standard_normal(n)
    e = np.cos(t)
    ref = metrics.summarize(t, e, e, u, e, isv_method="zoh")
    acc = RunningSummary(isv_method="zoh")
    for i in range(0, n, chunk):
        acc.add(t[i:i + chunk], e[i:i + chunk], e[i:i + chunk], u[i:i + chunk], e[i:i + chunk])
    _close(acc.result(), ref, ref)


def _feed(summary: RunningSummary, t, u, chunk: int) -> int:
    """Feed ``u`` at ``t`` in chunks; returns the most samples the summary held at once."""
    held = 0
    for i in range(0, len(t), chunk):
        sl = slice(i, i + chunk)
        zero = np.zeros(len(t[sl]))
        summary.add(t[sl], zero, zero, u[sl], zero)
        held = max(held, summary.samples_held)
    return held


def test_segmented_share_equals_the_exact_one_for_a_run_within_one_segment():
    rng = np.random.default_rng(5)
    t = np.arange(20_000) * 1e-3
    u = np.sin(2 * np.pi * 3 * t) + 0.2 * rng.standard_normal(len(t))
    exact, segmented = RunningSummary(), RunningSummary(segment_samples=1 << 16)
    _feed(exact, t, u, 4096)
    _feed(segmented, t, u, 4096)
    assert segmented.result() == exact.result()  # bit for bit: nothing was folded


def test_segmented_summary_holds_bounded_memory_and_measures_the_tone_share():
    # 10 minutes at 1 kHz on a rig's clock (jittered instants): a 2 Hz tone of amplitude 1 and
    # a 200 Hz tone of amplitude 0.1 hold 1 % of the fluctuating energy above the 50 Hz cutoff.
    rng = np.random.default_rng(7)
    n = 600_000
    t = np.arange(n) * 1e-3 + rng.uniform(-2e-5, 2e-5, n)
    u = np.sin(2 * np.pi * 2 * t) + 0.1 * np.sin(2 * np.pi * 200 * t)
    segment = 1 << 16
    summary = RunningSummary(segment_samples=segment)
    held = _feed(summary, t, u, 4096)
    assert held < segment + 4096  # never more than one segment and one chunk
    share = summary.result()["chattering_hf_share"]
    assert share == pytest.approx(0.01 / 1.01, rel=0.02)
    exact = RunningSummary()
    _feed(exact, t, u, 4096)
    assert share == pytest.approx(exact.result()["chattering_hf_share"], rel=0.02)


def test_segment_samples_is_checked():
    with pytest.raises(ValueError, match="segment_samples must satisfy 1024 <= segment_samples"):
        RunningSummary(segment_samples=10)


def test_a_record_too_coarse_for_the_cutoff_leaves_the_share_unmeasured():
    """A rig's host that answered only every 17th report (a shadow run on a loaded machine)
    samples the command at 60 Hz: a 50 Hz cutoff cannot be resolved, so the high-frequency
    share is NaN and every other figure stands (the run is scored, not refused)."""
    t = np.arange(0.0, 2.0, 0.0166)
    u = np.sin(2 * np.pi * 3.0 * t)
    for segment in (None, 1024):
        acc = RunningSummary(cutoff_hz=50.0, segment_samples=segment)
        for k in range(0, len(t), 7):
            chunk = slice(k, k + 7)
            acc.add(t[chunk], u[chunk], u[chunk], u[chunk], u[chunk])
        out = acc.result()
        assert math.isnan(out["chattering_hf_share"])
        assert out["max_abs_u"] == pytest.approx(float(np.max(np.abs(u))))
        assert math.isfinite(out["iae_e1"]) and math.isfinite(out["chattering_tv_per_s"])
