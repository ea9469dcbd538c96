"""Real-time and link figures of one hardware run: :class:`CycleStatistics`.

Memory does not grow with the run, and is all allocated when the run starts: jitter and
response times go into 1 us histograms (up to :data:`HISTOGRAM_US`, 100 ms: a quantile beyond
it reads 100 000 us; the maximum is exact), and the last :data:`MAX_LATE_RECORDS` late cycles
are kept in a preallocated ring (:class:`LateRing`; all are counted).
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field

import numpy as np

__all__ = ["HISTOGRAM_US", "MAX_LATE_RECORDS", "CycleStatistics", "Histogram", "LateRing"]

#: Range of the 1 us histograms [us]; longer values are counted as over it.
HISTOGRAM_US = 100_000
#: Late cycles kept one by one (``late_cycles``: the last ones); the count has no limit.
MAX_LATE_RECORDS = 1_000


class LateRing:
    """The last ``size`` late cycles ``(tick_us, latency_s, response_s)`` in preallocated
    arrays: its size does not depend on how many were added."""

    def __init__(self, size: int = MAX_LATE_RECORDS):
        self._ticks = array("q", [0]) * size
        self._values = array("d", [0.0]) * (2 * size)
        self._size = size
        self.added = 0

    def append(self, record: tuple[int, float, float]) -> None:
        i = self.added % self._size
        self._ticks[i] = record[0]
        self._values[2 * i] = record[1]
        self._values[2 * i + 1] = record[2]
        self.added += 1

    def __len__(self) -> int:
        return min(self.added, self._size)

    def __iter__(self):
        """Oldest first."""
        n = len(self)
        start = self.added - n
        for k in range(start, self.added):
            i = k % self._size
            yield self._ticks[i], self._values[2 * i], self._values[2 * i + 1]


class Histogram:
    """Non-negative durations [s] binned at 1 us: quantiles to 1 us, the maximum exact."""

    def __init__(self, range_us: int = HISTOGRAM_US):
        self._bins = array("q", [0]) * (range_us + 1)
        self._range = range_us
        self.count = 0
        self.max_s = -math.inf

    def add(self, value_s: float) -> None:
        us = int(value_s * 1e6)
        self._bins[min(max(us, 0), self._range)] += 1
        self.count += 1
        if value_s > self.max_s:
            self.max_s = value_s

    def quantile_us(self, q: float) -> float:
        """The ``q``-quantile (``0 <= q <= 1``) [us], the lower edge of its 1 us bin; NaN when
        empty."""
        if not self.count:
            return math.nan
        cumulative = np.cumsum(np.frombuffer(self._bins, dtype=np.int64))
        rank = max(1, math.ceil(q * self.count))
        return float(np.searchsorted(cumulative, rank))

    def max_us(self) -> float:
        return self.max_s * 1e6 if self.count else math.nan


@dataclass
class CycleStatistics:
    """Counters of one run since :meth:`~ftsmc.envs.hardware.HardwareCartPendulum.reset`.

    Attributes
    ----------
    cycles : reports answered; sent, confirmed : commands sent and echoed by the next report;
    late : commands that left more than ``late_threshold_s`` after their report's sampling
    instant; missed : ticks without a command (skipped or lost reports); skipped : reports
    received while a newer one was waiting; faults, fault_flags : latched faults (OR-ed device
    bits); jitter, response : :class:`Histogram` of ``|s_k - s_{k-1} - n T|`` and of departure
    after the sampling instant; late_records : :class:`LateRing` of the last late cycles'
    ``(tick_us, latency_s, response_s)``; rejected0, lost0, rx_errors0 : link counters at the
    start; end : ``(rejected, lost)`` at the run's last report.
    """

    rejected0: int = 0
    lost0: int = 0
    rx_errors0: int | None = None
    cycles: int = 0
    sent: int = 0
    confirmed: int = 0
    late: int = 0
    missed: int = 0
    skipped: int = 0
    faults: int = 0
    fault_flags: int = 0
    jitter: Histogram = field(default_factory=Histogram)
    response: Histogram = field(default_factory=Histogram)
    late_records: LateRing = field(default_factory=LateRing)
    end: tuple[int, int] | None = None

    def on_report(self, ticks: int, stale: int) -> None:
        """A report answered, ``ticks`` periods after the previous one; ``stale`` older ones
        were waiting behind it."""
        self.cycles += 1
        self.missed += max(0, ticks - 1)
        self.skipped += stale

    def on_send(self, response_s: float, late_s: float, tick_us: int, latency_s: float,
                jitter_s: float | None) -> None:
        """A command left ``response_s`` after its report's sampling instant."""
        self.sent += 1
        self.response.add(response_s)
        if response_s > late_s:
            self.late += 1
            self.late_records.append((tick_us, latency_s, response_s))
        if jitter_s is not None:
            self.jitter.add(jitter_s)

    def on_fault(self, flags: int) -> None:
        self.faults += 1
        self.fault_flags |= flags

    def summary(self, period_s: float, link_now: tuple[int, int],
                rx_errors_now: int | None) -> dict[str, float]:
        """The flat ``hw_*`` figures (see
        :meth:`~ftsmc.envs.hardware.HardwareCartPendulum.run_statistics`)."""
        end = self.end or link_now
        rx_errors = 0
        if rx_errors_now is not None and self.rx_errors0 is not None:
            rx_errors = (rx_errors_now - self.rx_errors0) & 0xFFFF
        j, r = self.jitter, self.response
        return {
            "hw_control_period_s": period_s,
            "hw_cycles": float(self.cycles),
            "hw_jitter_p50_us": j.quantile_us(0.50),
            "hw_jitter_p99_us": j.quantile_us(0.99),
            "hw_jitter_max_us": j.max_us(),
            "hw_response_p50_us": r.quantile_us(0.50),
            "hw_response_p99_us": r.quantile_us(0.99),
            "hw_response_max_us": r.max_us(),
            "hw_late_cycles": float(self.late),
            "hw_missed_cycles": float(self.missed),
            "hw_skipped_reports": float(self.skipped),
            "hw_commands_sent": float(self.sent),
            "hw_commands_confirmed": float(self.confirmed),
            "hw_command_success_rate": self.confirmed / self.sent if self.sent else math.nan,
            "hw_reports_lost": float(end[1] - self.lost0),
            "hw_frames_rejected": float(end[0] - self.rejected0),
            "hw_device_rx_errors": float(rx_errors),
            "hw_faults": float(self.faults),
            "hw_fault_flags": float(self.fault_flags),
        }
