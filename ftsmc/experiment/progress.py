"""Progress of long work, from the code doing it to the bar the user sees.

Work running in a task (a sweep's runs, in this process or in an executor's worker) calls
:func:`report` with the amount it has just finished: ``1`` for a run that ended, a fraction of
the runs for a batch part of the way through (the batch engine steps all its runs together, so
none of them ends before the last period). :func:`reporting_to` points :func:`report` at a
function for the duration of one task; the executors do that, in the worker, with the task's
index (:mod:`ftsmc.experiment.executors`). With no sink set, :func:`report` does nothing.

:class:`RunBar` is the bar over those reports: tqdm on a terminal, with runs per second and the
time left; silent when disabled or when stderr is not a terminal, so scripts get clean output.
"""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable, Iterator

__all__ = ["RunBar", "report", "reporting_to"]

_sink: Callable[[float], None] | None = None
_reporting = threading.RLock()  # reentrant: a sink may report itself


def report(amount: float) -> None:
    """Count ``amount`` units of work (runs) as done; thread-safe (the lanes of a batch
    report from their threads, and a sink sees one report at a time)."""
    if _sink is not None and amount:
        with _reporting:
            _sink(amount)


@contextlib.contextmanager
def reporting_to(sink: Callable[[float], None] | None) -> Iterator[None]:
    """Send :func:`report` to ``sink`` inside the block (the previous sink after it)."""
    global _sink
    previous, _sink = _sink, sink
    try:
        yield
    finally:
        _sink = previous


class RunBar:
    """The progress over the tasks of a study, fed by their reports and their results.

    A task's partial reports move the count on its way; when its result arrives the task counts
    exactly its rows (:meth:`finished`), whatever its reports summed to, and a late report of a
    finished task is ignored. ``on_update(amount)`` (if given) sees every change of the count,
    for tests and callers that draw their own progress.
    """

    def __init__(self, total: int, done: int, desc: str, *, show: bool = True,
                 on_update: Callable[[float], None] | None = None):
        self.n = float(done)
        self._runs = done
        self._credited: dict[int, float] = {}
        self._finished: set[int] = set()
        self._on_update = on_update
        self._bar = None
        if show:
            from tqdm import tqdm

            # disable=None: no bar when stderr is not a terminal (a script's log stays clean).
            # n to one decimal: a batch on its way holds fractions of its runs.
            self._bar = tqdm(total=total, initial=done, unit="run", desc=desc, file=sys.stderr,
                             disable=None, mininterval=0.5, smoothing=0.1,
                             bar_format="{l_bar}{bar}| {n:.1f}/{total_fmt} "
                                        "[{elapsed}<{remaining}, {rate_fmt}]")

    def _add(self, amount: float) -> None:
        if amount == 0:
            return
        # Finished runs are counted exactly; only the open tasks' shares are fractions.
        self.n = self._runs + sum(self._credited.values())
        if self._bar is not None:
            self._bar.n = self.n
            self._bar.update(0)  # redraws when its interval has passed
        if self._on_update is not None:
            self._on_update(amount)

    def partial(self, task: int, amount: float) -> None:
        """Task ``task`` reported ``amount`` runs' worth of work."""
        if task in self._finished:
            return
        self._credited[task] = self._credited.get(task, 0.0) + amount
        self._add(amount)

    def finished(self, task: int, runs: int) -> None:
        """Task ``task`` returned its ``runs`` rows."""
        self._finished.add(task)
        self._runs += runs
        self._add(runs - self._credited.pop(task, 0.0))

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()

    def __enter__(self) -> RunBar:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
