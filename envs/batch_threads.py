"""How many threads MuJoCo's batched step of a batch runs on: :func:`fastest_nthread`."""

from __future__ import annotations

import os

__all__ = ["fastest_nthread"]


def fastest_nthread(n_sims: int, cpus: int | None = None, load: float | None = None) -> int:
    """Threads of :class:`mujoco.batch.Batch` that step ``n_sims`` simulations fastest: the CPUs
    no other process is using, at least one, at most ``cpus`` (default: the CPUs this process
    may use) and ``n_sims``. ``load``: the runnable processes beside this one (default: the
    1-minute load average less this process's own 1).

    Measured on the project's 2-core machine (the swing-up model, ``Batch.step`` alone, best
    of five alternating rounds, docs/performance.md): quiet (load average 1.0-1.2) two threads
    took 0.50-0.65 of one thread's time at every N from 2 to 1024; beside other work (load
    4-9) MuJoCo's second thread, which spins while it waits, made N = 4 14x and N = 16 3.8x
    slower than one thread. Results never depend on it (MuJoCo's batch is bit-identical at any
    thread count)."""
    if cpus is None:
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else \
            (os.cpu_count() or 1)
    if load is None:
        load = max(0.0, os.getloadavg()[0] - 1.0) if hasattr(os, "getloadavg") else 0.0
    idle = int(cpus - load + 0.5)
    return max(1, min(int(cpus), int(n_sims), idle))
