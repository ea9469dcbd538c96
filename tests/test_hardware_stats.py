"""Cycle statistics of the hardware adapter (envs/hardware/stats.py): bounded memory, quantiles
to 1 us against numpy's, late cycles counted beyond the records kept (the last ones, in a ring
whose size does not change)."""

from __future__ import annotations

import math
import sys

import numpy as np

from ftsmc.envs.hardware.stats import (
    HISTOGRAM_US,
    MAX_LATE_RECORDS,
    CycleStatistics,
    Histogram,
    LateRing,
)


def test_histogram_quantiles_match_numpy_to_one_microsecond():
    rng = np.random.default_rng(4)
    values = rng.exponential(200e-6, 20_000)
    values[::997] = 0.05  # a few 50 ms stalls
    h = Histogram()
    for v in values:
        h.add(float(v))
    for q in (0.5, 0.9, 0.99, 0.999):
        reference = np.quantile(values * 1e6, q, method="inverted_cdf")
        assert abs(h.quantile_us(q) - math.floor(reference)) <= 1
    assert h.max_us() == values.max() * 1e6 and h.count == values.size


def test_values_beyond_the_range_keep_an_exact_maximum():
    h = Histogram()
    for v in (1e-3, 2.5):  # 2.5 s: beyond the 100 ms range
        h.add(v)
    assert h.quantile_us(1.0) == HISTOGRAM_US and h.max_us() == 2.5e6
    assert math.isnan(Histogram().quantile_us(0.5))


def ring_bytes(ring: LateRing) -> int:
    return sys.getsizeof(ring) + sum(sys.getsizeof(a) for a in vars(ring).values())


def test_late_cycles_are_all_counted_but_only_the_last_are_kept():
    s = CycleStatistics()
    empty = ring_bytes(s.late_records)
    n = MAX_LATE_RECORDS + 500
    for k in range(n):
        s.on_send(response_s=0.002, late_s=0.0005, tick_us=k * 1000, latency_s=k * 1e-6,
                  jitter_s=None)
    assert s.late == s.sent == n and len(s.late_records) == MAX_LATE_RECORDS
    kept = list(s.late_records)
    assert [t for t, _, _ in kept] == [k * 1000 for k in range(500, n)]  # the last, in order
    assert kept[-1][1] == (n - 1) * 1e-6 and kept[0][1] == 500e-6 and kept[0][2] == 0.002
    assert ring_bytes(s.late_records) == empty  # preallocated: adding allocates nothing
    summary = s.summary(1e-3, (0, 0), None)
    assert summary["hw_late_cycles"] == n and summary["hw_response_p50_us"] == 2000
