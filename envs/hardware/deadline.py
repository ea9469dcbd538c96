"""The control loop's deadline budget, in device time: :class:`DeadlineBudget`.

Every tick ``t_k`` of the device clock needs a command before the next tick ``t_{k+1}``; a tick
without one holds the previous command for another period. The budget counts, per report the
adapter answers:

* the ticks since the previous answered report minus one: reports lost on the link or skipped by
  a host that fell behind (the *missed* cycles of
  :meth:`~ftsmc.envs.hardware.HardwareCartPendulum.run_statistics`);
* one more when the previous command, answering the report just before, was not echoed by this
  one (``last_command_seq``): it reached the device after the tick it was due for (a *late*
  cycle in device time; ``hw_late_cycles`` judges the host's own departure time instead, which a
  device in lockstep, whose clock waits for the host, makes meaningless).

The run ends (:class:`ftsmc.errors.DeadlineMissedError`) when more than ``missed_max`` such
cycles follow each other, or when more than ``late_max_fraction`` of the ticks of the last
``window_us`` of device time were late or missed. Both are judged on the device's clock, so a
host stall lengthens neither, and a device in lockstep (its clock stands still while it waits
for the host) never sees a late cycle. Each late or missed cycle is counted in the window at
its own tick (the ticks of a gap leave the window one by one), so a window never holds more
cycles than it has ticks. Memory: one entry per report with a late or missed cycle inside the
window, at most the window's ticks.
"""

from __future__ import annotations

from collections import deque

__all__ = ["DeadlineBudget"]


def _rate(period_us: int) -> str:
    hz = 1e6 / period_us
    return f"{hz / 1000:g} kHz" if hz >= 1000 else f"{hz:g} Hz"


class DeadlineBudget:
    """Late and missed control cycles against their budget (see the module docstring).

    Parameters
    ----------
    missed_max : int
        Most late or missed cycles in a row that the run survives.
    late_max_fraction : float
        Most late or missed share of the ticks of one window, in (0, 1].
    window_us, period_us : int
        The window and the control period [us of device time].

    Attributes
    ----------
    late : int
        Commands the next report did not echo (reached the device after their tick).
    streak, streak_max : int
        Late or missed cycles in a row now, and the most in the run.
    window_max : int
        The most late or missed cycles seen in one window.
    cause : str or None
        Why the budget broke (``"deadline: ..."``), None while it holds.
    """

    def __init__(self, missed_max: int, late_max_fraction: float, window_us: int,
                 period_us: int):
        self.missed_max = int(missed_max)
        self.late_max_fraction = float(late_max_fraction)
        self.window_us = int(window_us)
        self.period_us = int(period_us)
        self.window_ticks = max(1, self.window_us // self.period_us)
        self.window_allowed = int(self.late_max_fraction * self.window_ticks + 1e-9)
        # [first tick_us, late or missed cycles]: the cycles of one report, consecutive ticks
        # from the first (the ticks before the report that no command answered in time)
        self._events: deque[list[int]] = deque()
        self._in_window = 0
        self.late = self.streak = self.streak_max = self.window_max = 0
        self.cause: str | None = None

    def update(self, tick_us: int, ticks: int, confirmed: bool) -> str | None:
        """The report of ``tick_us`` [us], ``ticks`` periods after the one answered before;
        ``confirmed``: it echoes the command that answered that one. Returns the cause once
        the budget is broken (and keeps returning it), else None."""
        late = 1 if ticks == 1 and not confirmed else 0
        bad = max(0, ticks - 1) + late
        self.late += late
        events = self._events
        period = self.period_us
        if bad:
            self.streak += bad
            events.append([tick_us - bad * period, bad])
            self._in_window += bad
        else:
            self.streak = 0
        # Ticks at or before the horizon have left the window: a long gap leaves it tick by
        # tick, so the window never holds more cycles than it has ticks.
        horizon = tick_us - self.window_us
        while events and events[0][0] <= horizon:
            first = events[0]
            gone = min(first[1], (horizon - first[0]) // period + 1)
            self._in_window -= gone
            if gone == first[1]:
                events.popleft()
            else:
                first[0] += gone * period
                first[1] -= gone
        self.streak_max = max(self.streak_max, self.streak)
        self.window_max = max(self.window_max, self._in_window)
        if self.cause is None:
            if self.streak > self.missed_max:
                self.cause = (f"deadline: {self.streak} control cycles missed in a row (budget "
                              f"{self.missed_max} = {self.missed_max * self.period_us / 1e3:g} "
                              f"ms at {_rate(self.period_us)})")
            elif self._in_window > self.window_allowed:
                self.cause = (f"deadline: {self._in_window} of the last {self.window_ticks} "
                              f"control cycles late or missed (budget "
                              f"{self.late_max_fraction:.0%} = {self.window_allowed} in "
                              f"{self.window_us / 1e6:g} s)")
        return self.cause

    def summary(self) -> dict[str, float]:
        """The ``hw_deadline_*`` figures of ``run_statistics()``."""
        return {
            "hw_deadline_missed_max": float(self.missed_max),
            "hw_deadline_late_max_fraction": self.late_max_fraction,
            "hw_deadline_window_s": self.window_us / 1e6,
            "hw_deadline_late_cycles": float(self.late),
            "hw_deadline_in_row_max": float(self.streak_max),
            "hw_deadline_window_max": float(self.window_max),
            "hw_deadline_held": 0.0 if self.cause else 1.0,
        }
