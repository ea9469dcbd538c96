"""Where sweep and tuning tasks run: in this process, on a local process pool, or on Ray.

An executor maps a picklable function over tasks. Two ways to use one:

* :meth:`Executor.imap_unordered` yields ``(index, result)`` as tasks finish (sweeps append
  rows as they come, so an interrupted sweep keeps what it finished); with ``on_progress``, what
  a task reports on its way (:func:`ftsmc.experiment.progress.report`) reaches
  ``on_progress(index, amount)`` before its result does, from a worker process too (Ray: results
  only);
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
``ray``        Ray tasks: ``address=None`` always starts a private local Ray instance with
               ``workers`` CPUs in its own temp dir (never joins a cluster found through
               ``RAY_ADDRESS`` or a ``ray_current_cluster`` file, stale or not);
               ``address="auto"`` or ``"ray://host:10001"`` joins a running cluster
=============  ==============================================================================
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from ftsmc.errors import ConfigError, MissingExtraError
from ftsmc.experiment import progress

__all__ = ["EXECUTORS", "POOL_MIN_IDLE_CPUS", "POOL_MIN_SECONDS_PER_WORKER", "Executor",
           "ProcessExecutor", "RayExecutor", "RayNotInstalledError", "SerialExecutor",
           "choose_executor", "cpu_jiffies", "idle_cpus", "make_executor"]

EXECUTORS = ("serial", "process", "ray")


def default_workers() -> int:
    """One worker per CPU this process may use."""
    return max(1, len(_cpus()))


def _cpus() -> set[int]:
    """The CPUs this process may use."""
    try:
        return set(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return set(range(os.cpu_count() or 1))


#: The process pool is chosen only where at least this many CPUs are idle (:func:`idle_cpus`):
#: with fewer, its workers share one CPU's worth of time with each other and with the machine's
#: other work, and the pool's start and pickling are a cost with nothing to set against them
#: (docs/sweeps.md, "Which executor").
POOL_MIN_IDLE_CPUS = 1.5

#: ... and only for sweeps of at least this much estimated work per worker [s] of one CPU,
#: some ten times what starting a spawned worker costs (importing numpy, MuJoCo and the
#: package: 1-3 s here, docs/sweeps.md).
POOL_MIN_SECONDS_PER_WORKER = 20.0


#: How long :func:`idle_cpus` watches the CPUs [s]: 20 clock ticks of each at Linux's 100 Hz.
IDLE_SAMPLE_S = 0.2


def cpu_jiffies(stat_text: str, cpus: set[int]) -> tuple[int, int] | None:
    """``(idle, total)`` clock ticks summed over ``cpus`` from the text of ``/proc/stat`` (its
    ``cpuN`` lines: user, nice, system, idle, iowait, irq, softirq, steal; idle counts idle and
    iowait); ``None`` where none of ``cpus`` is listed."""
    idle = total = seen = 0
    for line in stat_text.splitlines():
        name, _, rest = line.partition(" ")
        if not (name.startswith("cpu") and name[3:].isdigit()) or int(name[3:]) not in cpus:
            continue
        ticks = [int(v) for v in rest.split()[:8]]
        idle += ticks[3] + (ticks[4] if len(ticks) > 4 else 0)
        total += sum(ticks)
        seen += 1
    return (idle, total) if seen else None


def _stat_jiffies(cpus: set[int]) -> tuple[int, int] | None:
    try:
        with open("/proc/stat") as f:
            return cpu_jiffies(f.read(), cpus)
    except OSError:  # not Linux
        return None


def idle_cpus(sample_s: float = IDLE_SAMPLE_S) -> float:
    """CPUs this process may use that are idle now: the idle share of their clock ticks over
    ``sample_s`` (``/proc/stat``, read twice) times their number; where that cannot be read,
    their number less the 1-minute load average (``os.getloadavg``). The load average lags by
    a minute: right after a finished job it still counts the job (measured: 0.8 idle CPUs on a
    quiet machine a few seconds after a sweep, where the pool ran the next sweep 1.4x faster
    than this process)."""
    cpus = _cpus()
    first = _stat_jiffies(cpus)
    if first is not None:
        time.sleep(sample_s)
        second = _stat_jiffies(cpus)
        if second is not None and second[1] > first[1]:
            return len(cpus) * (second[0] - first[0]) / (second[1] - first[1])
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # pragma: no cover - not Unix
        load = 0.0
    return len(cpus) - load


def choose_executor(n_tasks: int, work_s: float, workers: int | None = None,
                    idle: float | None = None) -> tuple[str, str]:
    """The executor for ``n_tasks`` tasks of about ``work_s`` seconds of one CPU in all when
    none is named, and the reason in a few words: ``"process"`` where a pool of ``workers``
    (default: one per CPU) has idle CPUs and enough work to pay for its start, else
    ``"serial"``. ``idle``: idle CPUs (default :func:`idle_cpus`, measured now). Ray is never
    chosen: it pays only on more than one machine."""
    n_workers = min(_workers(workers), max(1, n_tasks))
    idle = idle_cpus() if idle is None else idle
    if n_tasks < 2 or n_workers < 2:
        return "serial", f"{n_tasks} task(s) for {n_workers} worker(s)"
    if idle < POOL_MIN_IDLE_CPUS:
        return "serial", f"{max(idle, 0.0):.1f} idle CPUs (a pool needs {POOL_MIN_IDLE_CPUS:g})"
    per_worker = work_s / n_workers
    if per_worker < POOL_MIN_SECONDS_PER_WORKER:
        return "serial", (f"about {per_worker:.0f} s of work per worker (a pool needs "
                          f"{POOL_MIN_SECONDS_PER_WORKER:g})")
    return "process", f"{n_workers} workers, {idle:.1f} idle CPUs, about {per_worker:.0f} s each"


class Executor:
    """Base class; use :func:`make_executor`. Executors are context managers."""

    name = "executor"
    workers = 1

    def imap_unordered(self, fn: Callable[[Any], Any], tasks: Iterable[Any],
                       on_progress: ProgressCallback | None = None
                       ) -> Iterator[tuple[int, Any]]:
        """``(index, fn(task))`` for every task, in the order they finish; ``on_progress(index,
        amount)`` for each report of a task on its way (where the executor carries them)."""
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

    def let_go(self) -> None:
        """No more tasks will come: the workers may begin to stop while this process does other
        work (writing a sweep's tables); :meth:`close` then waits for what is left. The
        base class has nothing to let go."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SerialExecutor(Executor):
    """Every task in this process, in order."""

    name = "serial"

    def imap_unordered(self, fn, tasks, on_progress=None):
        for i, task in enumerate(tasks):
            sink = None if on_progress is None else _tagged(on_progress, i)
            with progress.reporting_to(sink):
                result = fn(task)
            yield i, result


class ProcessExecutor(Executor):
    """A local :class:`~concurrent.futures.ProcessPoolExecutor` of ``workers`` processes."""

    name = "process"

    #: How often [s] the parent looks for progress reports while no task finishes.
    POLL_S = 0.25

    def __init__(self, workers: int | None = None):
        self.workers = _workers(workers)
        self._pool = None
        self._reports = None
        self._children_before: set = set()
        #: The pool's shutdown after :meth:`let_go`, on a thread of its own; :meth:`close`
        #: joins it.
        self._closing: threading.Thread | None = None
        self._let_go = False

    def _get_pool(self):
        # multiprocessing and concurrent.futures are imported here: 90 ms of the CLI's start.
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        if self._let_go:
            raise RuntimeError("this pool was let go of (let_go): it takes no more tasks")
        if self._pool is None:
            context = multiprocessing.get_context("spawn")
            self._children_before = set(multiprocessing.active_children())
            # Each worker gets the queue at its start (a queue cannot travel with a task).
            self._reports = context.Queue()
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=context,
                                             initializer=_worker_start,
                                             initargs=(self._reports, os.getpid()))
        return self._pool

    def imap_unordered(self, fn, tasks, on_progress=None):
        from concurrent.futures import FIRST_COMPLETED, wait

        pool = self._get_pool()
        futures = {pool.submit(_run_reporting, fn, i, task): i for i, task in enumerate(tasks)}
        timeout = None if on_progress is None else self.POLL_S
        try:
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=timeout, return_when=FIRST_COMPLETED)
                self._forward_reports(on_progress)
                for future in done:
                    yield futures[future], future.result()
        finally:
            for future in futures:
                future.cancel()

    def _forward_reports(self, on_progress: ProgressCallback | None) -> None:
        """Hand every report waiting in the queue to ``on_progress`` (drop them without one)."""
        while True:
            try:
                index, amount = self._reports.get_nowait()
            except queue.Empty:
                return
            if on_progress is not None:
                on_progress(index, amount)

    def let_go(self) -> None:
        """Tell the pool no task follows and leave its workers to exit on their own (the
        end of a 400-run sweep's two workers took 0.27 s here, after their last task);
        :meth:`close` joins them."""
        if self._pool is not None:
            # The pool's own shutdown, waiting, on another thread: it is the one that joins
            # the workers (joining them here as well raced it for their exit status).
            pool, self._pool = self._pool, None
            self._closing = threading.Thread(
                target=pool.shutdown, kwargs={"wait": True, "cancel_futures": True},
                name="process pool shutdown", daemon=True)
            self._closing.start()
        self._let_go = True

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        closing, self._closing, self._let_go = self._closing, None, False
        if closing is not None:
            closing.join()

    def __exit__(self, exc_type=None, *exc):
        if exc_type is not None and self._pool is not None:
            # Interrupted (Ctrl-C, SIGTERM, a failed write): the workers' running tasks are
            # not waited for; they are stopped, so no worker outlives the sweep.
            import multiprocessing

            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
            for child in set(multiprocessing.active_children()) - self._children_before:
                child.terminate()
                child.join(timeout=5.0)
        self.close()


#: ``on_progress(task_index, amount)``: a task's report of work done on its way.
ProgressCallback = Callable[[int, float], None]

#: In a worker process: the queue its tasks' reports go to (set by :func:`_worker_start`).
_worker_reports = None


def _die_with_parent(parent_pid: int) -> None:
    """Linux: SIGTERM to this worker when the process that started it dies, SIGKILL included
    (``prctl(PR_SET_PDEATHSIG)``), so a killed sweep leaves no worker running on."""
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return
    if os.getppid() != parent_pid:  # the parent died before the call above
        os.kill(os.getpid(), signal.SIGTERM)  # what the death signal would have done


def _worker_start(reports, parent_pid: int) -> None:
    global _worker_reports
    _die_with_parent(parent_pid)
    # A worker that ends does not wait for its last reports to be read: they are progress only.
    reports.cancel_join_thread()
    _worker_reports = reports


def _tagged(on_progress: ProgressCallback, index: int) -> Callable[[float], None]:
    return lambda amount: on_progress(index, amount)


def _put_report(index: int, amount: float) -> None:
    _worker_reports.put((index, amount))


def _run_reporting(fn: Callable[[Any], Any], index: int, task: Any) -> Any:
    """``fn(task)`` in a worker, its progress reports sent to the parent tagged with ``index``."""
    with progress.reporting_to(_tagged(_put_report, index)):
        return fn(task)


class RayExecutor(Executor):
    """Ray tasks, on a local instance (``address=None``) or a cluster (``address``).

    A local instance is started with ``num_cpus=workers`` (``address="local"``: Ray's own way
    to say "start a new one", so a ``ray_current_cluster`` file left by an earlier instance or
    ``RAY_ADDRESS`` is never read) in a temp dir of its own, and shut down and removed by
    :meth:`close`; a cluster that was already running is left running. The package must be
    importable on the cluster's workers (installed there, or shipped with a Ray ``runtime_env``).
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
        self._temp_dir: str | None = None
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if runtime_env:
                kwargs["runtime_env"] = runtime_env
            if address is None:
                import tempfile

                # Short, under the system temp dir: Ray's socket paths must fit 107 bytes.
                self._temp_dir = tempfile.mkdtemp(prefix="ftsmc-ray-")
                kwargs.update(address="local", num_cpus=_workers(workers),
                              _temp_dir=self._temp_dir)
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
                self._remove_temp_dir()
                raise RuntimeError(
                    f"--executor ray could not start a local Ray instance: {exc} On a loaded "
                    "machine use --executor process (the default), which has nothing to start"
                    ) from None
            self._started = True
        self.workers = int(ray.cluster_resources().get("CPU", 1))
        self._remote: dict[Callable, Any] = {}

    def imap_unordered(self, fn, tasks, on_progress=None):
        # Reports stay on the Ray workers: the bar moves as tasks finish.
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
        self._remove_temp_dir()

    def _remove_temp_dir(self) -> None:
        if self._temp_dir is not None:
            import shutil

            shutil.rmtree(self._temp_dir, ignore_errors=True)
            self._temp_dir = None


class RayNotInstalledError(MissingExtraError):
    """``--executor ray`` without Ray: names the extra that installs it (exit code 2)."""

    def __init__(self):
        super().__init__("--executor ray", "distributed")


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
