"""Where sweep and tuning tasks run: in this process, on a local process pool, or on Ray.

An executor maps a picklable function over tasks. Two ways to use one:

* :meth:`Executor.imap_unordered` yields ``(index, result)`` as tasks finish (sweeps append
  rows as they come, so an interrupted sweep keeps what it finished);
* :meth:`Executor.map` returns the results in order; it has the ``workers(func, iterable)``
  signature that :func:`scipy.optimize.differential_evolution` accepts as ``workers=``.

Results never depend on the executor: a task is a pure function of its arguments (every seed
is derived from the spec, see :mod:`ftsmc.experiment.sweep`), so the serial, process-pool and Ray
executors give identical results.

=============  ==============================================================================
name           what
=============  ==============================================================================
``serial``     this process, one task after the other (debugging, tiny studies)
``process``    :class:`concurrent.futures.ProcessPoolExecutor` with ``workers`` processes
               (``spawn`` start method: no fork of a process that holds threads)
``ray``        Ray tasks: ``address=None`` starts a local Ray instance with ``workers`` CPUs,
               ``address="auto"`` or ``"ray://host:10001"`` joins a running cluster
=============  ==============================================================================
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from ftsmc.errors import ConfigError

__all__ = ["EXECUTORS", "Executor", "ProcessExecutor", "RayExecutor", "RayNotInstalledError",
           "SerialExecutor", "make_executor"]

EXECUTORS = ("serial", "process", "ray")


def default_workers() -> int:
    """One worker per CPU this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class Executor:
    """Base class; use :func:`make_executor`. Executors are context managers."""

    name = "executor"
    workers = 1

    def imap_unordered(self, fn: Callable[[Any], Any], tasks: Iterable[Any]
                       ) -> Iterator[tuple[int, Any]]:
        """``(index, fn(task))`` for every task, in the order they finish."""
        raise NotImplementedError

    def map(self, fn: Callable[[Any], Any], tasks: Iterable[Any]) -> list[Any]:
        """``[fn(task) for task in tasks]``, computed by the executor, in order."""
        tasks = list(tasks)
        out: list[Any] = [None] * len(tasks)
        for i, result in self.imap_unordered(fn, tasks):
            out[i] = result
        return out

    __call__ = map  # scipy's ``workers=`` calls the map-like object itself

    def close(self) -> None:
        """Release the workers."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SerialExecutor(Executor):
    """Every task in this process, in order."""

    name = "serial"

    def imap_unordered(self, fn, tasks):
        for i, task in enumerate(tasks):
            yield i, fn(task)


class ProcessExecutor(Executor):
    """A local :class:`~concurrent.futures.ProcessPoolExecutor` of ``workers`` processes."""

    name = "process"

    def __init__(self, workers: int | None = None):
        self.workers = _workers(workers)
        self._pool: ProcessPoolExecutor | None = None

    def _get_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers,
                                             mp_context=multiprocessing.get_context("spawn"))
        return self._pool

    def imap_unordered(self, fn, tasks):
        pool = self._get_pool()
        futures = {pool.submit(fn, task): i for i, task in enumerate(tasks)}
        try:
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield futures[future], future.result()
        finally:
            for future in futures:
                future.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class RayExecutor(Executor):
    """Ray tasks, on a local instance (``address=None``) or a cluster (``address``).

    A local instance is started with ``num_cpus=workers`` and shut down by :meth:`close`; a
    cluster that was already running is left running. The package must be importable on the
    cluster's workers (installed there, or shipped with a Ray ``runtime_env``).
    """

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None,
                 runtime_env: dict | None = None):
        try:
            import ray
        except ImportError:
            raise RayNotInstalledError() from None
        self._ray = ray
        self.address = address
        self._started = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if runtime_env:
                kwargs["runtime_env"] = runtime_env
            if address is None:
                kwargs["num_cpus"] = _workers(workers)
            else:
                kwargs["address"] = address
            try:
                ray.init(**kwargs)
            except ConnectionError as exc:
                raise ConnectionError(
                    f"--executor ray could not join the Ray cluster at --address {address!r}: "
                    f"{str(exc).rstrip('.')}. Start one with `ray start --head` (then "
                    "--address auto), or leave --address out for a local Ray instance") from None
            except Exception as exc:  # Ray raises a bare Exception when its node cannot start
                raise RuntimeError(
                    f"--executor ray could not start a local Ray instance: {exc} On a loaded "
                    "machine use --executor process (the default), which has nothing to start"
                    ) from None
            self._started = True
        self.workers = int(ray.cluster_resources().get("CPU", 1))
        self._remote: dict[Callable, Any] = {}

    def imap_unordered(self, fn, tasks):
        ray = self._ray
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._remote[fn] = ray.remote(fn)
        refs = {remote.remote(task): i for i, task in enumerate(tasks)}
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    yield refs[ref], ray.get(ref)
        finally:
            for ref in pending:
                ray.cancel(ref)

    def close(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()
            self._started = False


class RayNotInstalledError(ConfigError):
    """``--executor ray`` without Ray: names the extra that installs it (exit code 2)."""

    #: The one-line fix printed with the error.
    FIX = "pip install 'ftsmc[distributed]' (from a checkout: uv sync --extra distributed)"

    def __init__(self):
        super().__init__("--executor", "Ray installed", "ray")
        # One sentence instead of ConfigError's "must satisfy ..., got ..." form.
        self.args = (f"--executor ray needs Ray, which is not installed: {self.FIX}",)

    def __str__(self) -> str:
        return self.args[0]


def _workers(workers: int | None) -> int:
    if workers is None:
        return default_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError("--workers", "an integer >= 1", workers)
    return workers


def make_executor(name: str = "process", workers: int | None = None,
                  address: str | None = None) -> Executor:
    """The executor ``name`` (one of :data:`EXECUTORS`)."""
    if name == "serial":
        return SerialExecutor()
    if name == "process":
        if address is not None:
            raise ConfigError("--address", "only with --executor ray", address)
        return ProcessExecutor(workers)
    if name == "ray":
        return RayExecutor(workers, address)
    raise ConfigError("--executor", f"one of {', '.join(EXECUTORS)}", name)
