"""Running a sweep: tasks of runs for an executor, the append-only ``results.jsonl`` log a
restarted sweep resumes from, and :func:`run_sweep`, which writes the tables and plots."""

from __future__ import annotations

import functools
import json
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ftsmc.errors import ConfigError
from ftsmc.experiment.progress import RunBar
from ftsmc.experiment.progress import report as report_progress
from ftsmc.experiment.sweep.folder import SweepFolder, read_log
from ftsmc.experiment.sweep.plan import RunSpec, command_line, plan_runs
from ftsmc.experiment.sweep.plots import plot_results
from ftsmc.experiment.sweep.spec import SweepSpec
from ftsmc.experiment.sweep.tables import (
    _columns,
    _has_pyarrow,
    _write_parquet,
    evaluate_success,
    summarise_rows,
    write_summary,
    write_table,
)

#: Metric columns that are not results of the study (they differ from run to run).
_NOT_RESULTS = ("wall_s",)


def batch_form_notes(spec: SweepSpec) -> list[str]:
    """One line per controller of ``spec`` that is a user class (``controller.law =
    "module:Class"``) without the array form ``step_batch``: such runs go one by one to the
    executor's workers, not to the batch engine (a class with it runs there, on the MuJoCo
    rig). Loading the class here also refuses a bad one before any run starts."""
    from ftsmc.experiment import scenarios
    from ftsmc.experiment.user_law import load_controller_class
    from ftsmc.user_controller import has_batch_form, is_user_law

    base = scenarios.load_scenario(spec.scenario)
    notes = []
    for label, overrides in spec.controllers:
        law = scenarios.apply_overrides(base, list(overrides)).get("controller", {}).get("law")
        if not is_user_law(law):
            continue
        cls = load_controller_class(law)
        if has_batch_form(cls):
            continue
        notes.append(f"note: controller {label} ({cls.__name__}) runs one by one on the "
                     "executor's workers: it has no batch form (step_batch)")
    return notes


def run_task(task: dict) -> list[dict[str, Any]]:
    """Run one task (picklable: module-level, plain data in and out): build every run of it,
    run them (batched where the batch engine applies) and return one row each."""
    from ftsmc.experiment import scenarios
    from ftsmc.experiment.batch_runner import BatchOutcome, run_many, run_single
    from ftsmc.factory import ForceLimitAboveWarning

    base = scenarios.load_scenario(task["scenario"])
    builts, outcomes, slots = [], {}, []
    for i, run in enumerate(task["runs"]):
        try:
            config = scenarios.apply_overrides(base, list(run["overrides"]))
            # A sweep's controller keeps its u_limit against drawn plant limits on purpose
            # (robustness.toml); results.csv records each run's plant limit.
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ForceLimitAboveWarning)
                builts.append(scenarios.build(config, duration_s=task["duration_s"],
                                              seed=run["seed"]))
            slots.append(i)
        except Exception as exc:  # noqa: BLE001 - a run that cannot be built is a failed run
            outcomes[i] = (BatchOutcome(error=f"{type(exc).__name__}: {exc}"), "scalar")
    report_progress(len(task["runs"]) - len(builts))  # the runs that could not be built
    engine = task["engine"]
    if engine == "scalar":
        results = []
        for b in builts:
            results.append((run_single(b), "scalar"))
            report_progress(1)
    else:
        from ftsmc.experiment.batch_runner import batch_key

        ran = run_many(builts, nthread=task.get("nthread", 0))
        results = [(o, "batch" if batch_key(b) is not None else "scalar")
                   for o, b in zip(ran, builts, strict=True)]
    for i, r in zip(slots, results, strict=True):
        outcomes[i] = r
    rows = []
    for i, run in enumerate(task["runs"]):
        outcome, used = outcomes[i]
        row = {"run_id": run["run_id"], "sample": run["sample"], "controller": run["controller"],
               "seed": run["seed"], "engine": used, "error": outcome.error or ""}
        for k, v in run["params"]:
            row[k] = v
        for k, v in outcome.summary.items():
            if k in _NOT_RESULTS:
                continue
            if isinstance(v, dict):
                for kk, vv in v.items():
                    row[f"{k}.{kk}"] = vv
            else:
                row[k] = v
        row["overrides"] = list(run["overrides"])
        row["command"] = run["command"]
        rows.append(row)
    return rows


def sweep_tasks(spec: SweepSpec, nthread: int = 1) -> list[dict]:
    """Every task of ``spec`` (the runs of :func:`~ftsmc.experiment.sweep.plan.plan_runs`, as
    :func:`run_sweep` hands them to an executor), each batch on ``nthread`` MuJoCo threads:
    what :func:`run_task` takes, e.g. to run a sweep's tasks on an executor of one's own."""
    return _tasks(spec, plan_runs(spec), nthread)


#: Env-steps per second of one CPU that a batched swing-up sweep ran serially here
#: (examples/sweeps/swingup_mc.toml: 41,647; docs/sweeps.md), rounded: the executor rule's
#: estimate of a sweep's work.
ENV_STEPS_PER_CPU_S = 50_000.0


def _chosen_executor(spec: SweepSpec, todo: Sequence[RunSpec], workers: int | None,
                     idle: float) -> tuple[str, str]:
    """:func:`~ftsmc.experiment.executors.choose_executor` for the runs to do, with ``idle``
    CPUs."""
    from ftsmc.experiment.executors import choose_executor

    n_tasks = len(_tasks(spec, todo, 1))
    work_s = len(todo) * spec.duration_s / 1e-3 / ENV_STEPS_PER_CPU_S
    return choose_executor(n_tasks, work_s, workers, idle=idle)


#: Tasks per worker where a batch runs its periods in C (a C compiler, kernels on) and the
#: executor has more than one worker: a worker that finishes early takes the next task, so a
#: CPU slower than the other (this machine's two move between speed levels) holds the sweep
#: up by one small task, not half of it. Measured on the wide box, 400 runs on two workers,
#: alternating fresh sweeps (docs/sweeps.md, "The batch size"): tasks of 50 took 12.4-16.6 s
#: (mean 14.7 s, nine sweeps), tasks of 200 took 14.3-18.8 s (mean 15.8 s, nine).
TASKS_PER_WORKER = 4
#: The fewest runs a task is split down to: below about 50 a batch's per-period calls,
#: whose cost does not fall with its size, outweigh what the balance wins.
TASK_MIN_RUNS = 50


def task_size(spec: SweepSpec, runs: Sequence[RunSpec], workers: int,
              compiled: bool | None = None) -> int:
    """Runs per task for ``runs`` on ``workers`` workers: ``batch_size``, or fewer (at least
    :data:`TASK_MIN_RUNS`) so that each worker gets :data:`TASKS_PER_WORKER` tasks where
    batches run in C (``compiled``; default :func:`ftsmc.compiled.build.compiler_found`).
    Without C a batch's numpy calls cost about the same at 50 rigs as at 200, so it keeps
    ``batch_size``. Results do not depend on it (the runs are independent, bit for bit)."""
    if compiled is None:
        from ftsmc.compiled.build import compiler_found

        compiled = compiler_found()
    if workers < 2 or not compiled:
        return spec.batch_size
    largest = max((sum(1 for r in runs if r.controller == label) for label, _ in
                   spec.controllers), default=0)
    split = -(-largest // (workers * TASKS_PER_WORKER))  # ceil
    return max(1, min(spec.batch_size, max(TASK_MIN_RUNS, split)))


def _tasks(spec: SweepSpec, runs: Sequence[RunSpec], nthread: int,
           size: int | None = None) -> list[dict]:
    """Tasks of up to ``size`` runs (default ``batch_size``) of one controller (runs of one
    controller share a batch); the partition depends on the spec, the runs to do and
    ``size`` only."""
    size = spec.batch_size if size is None else size
    tasks = []
    chunks = []
    for label, _ in spec.controllers:
        mine = [r for r in runs if r.controller == label]
        chunks += [mine[i:i + size] for i in range(0, len(mine), size)]
    for chunk in chunks:
        tasks.append({
            "scenario": spec.scenario, "duration_s": spec.duration_s, "engine": spec.engine,
            "nthread": nthread,
            "runs": [{"run_id": r.run_id, "sample": r.sample, "controller": r.controller,
                      "seed": r.seed, "params": list(r.params), "overrides": list(r.overrides),
                      "command": command_line(spec, r)} for r in chunk]})
    return tasks


# -- results --------------------------------------------------------------------------------


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(type(v).__name__)


# -- the sweep ------------------------------------------------------------------------------


@dataclass
class SweepResult:
    """What :func:`run_sweep` did and wrote."""

    out: Path
    executed: int
    skipped: int
    rows: list[dict]
    columns: list[str]
    summary: dict
    plots: list[Path]
    #: The executor the runs went to, and why it was chosen ("given" when it was named).
    executor: str = "serial"
    executor_reason: str = "given"
    #: The tasks the runs went in, and their largest number of runs (:func:`task_size`).
    tasks: int = 0
    task_runs: int = 0


def run_sweep(spec: SweepSpec, out: str | Path, *, executor: str | None = None,
              workers: int | None = None, address: str | None = None, progress: bool = True,
              fresh: bool = False, plots: bool = True, max_runs: int | None = None,
              on_progress: Callable[[float], None] | None = None) -> SweepResult:
    """Run (or resume) the sweep ``spec`` into the folder ``out``.

    Parameters
    ----------
    executor, workers, address : see :func:`ftsmc.experiment.executors.make_executor`;
        ``executor=None`` (default) picks the fastest for the sweep's size on this machine
        (:func:`ftsmc.experiment.executors.choose_executor`; docs/sweeps.md).
    progress : a bar over the runs on stderr (a terminal only): it moves per finished run,
        and for the batch engine part of the way through a batch, with runs/s and time left.
    fresh : discard rows a previous sweep left in ``out`` (else they are kept and skipped).
    plots : write the PNG plots.
    max_runs : stop after this many new runs (tasks are still whole; for tests and trials).
    on_progress : called with each step of the count of runs done (:class:`RunBar`).
    """
    from ftsmc.experiment.batch_runner import batch_threads
    from ftsmc.experiment.executors import default_workers, idle_cpus, make_executor

    out = Path(out)
    runs = plan_runs(spec)
    with SweepFolder(out, spec.fingerprint(), spec.source, fresh=fresh) as folder:
        log = folder.log
        done_rows = read_log(log)
        done = {r["run_id"] for r in done_rows}
        todo = [r for r in runs if r.run_id not in done]
        if max_runs is not None:
            todo = todo[:max_runs]
        reason = "given"
        # One sample of the CPUs (0.2 s) for the executor and the batches' threads, if either
        # asks for one.
        idle_now = functools.cache(idle_cpus)
        if executor is None:
            if address is not None:  # as make_executor says it for the pool
                raise ConfigError("--address", "only with --executor ray", address)
            executor, reason = _chosen_executor(spec, todo, workers, idle_now())
        n_workers = 1 if executor == "serial" else (workers or default_workers())
        size = task_size(spec, todo, n_workers)
        # Threads of each batch: the fastest for its size within the CPUs a worker has to
        # itself, from what the CPUs do now (results do not depend on it).
        nthread = batch_threads(size, cpus=max(1, default_workers() // n_workers),
                                idle_cpus=idle_now)
        tasks = _tasks(spec, todo, nthread, size)
        executed = 0
        if tasks:
            planned = {r.run_id for r in runs}
            with make_executor(executor, workers, address) as ex:
                with RunBar(len(runs), len(done & planned), spec.name, show=progress,
                            on_update=on_progress) as bar, log.open("a") as fh:
                    for i, rows in ex.imap_unordered(run_task, tasks, on_progress=bar.partial):
                        for row in rows:
                            fh.write(json.dumps(row, default=_json_default) + "\n")
                        fh.flush()
                        executed += len(rows)
                        bar.finished(i, len(rows))
                ex.let_go()  # the workers end while the tables are written
                result = _write_results(spec, out, runs, todo, executed, plots)
        else:
            result = _write_results(spec, out, runs, todo, executed, plots)
        result.executor, result.executor_reason = executor, reason
        result.tasks, result.task_runs = len(tasks), max((len(t["runs"]) for t in tasks),
                                                         default=0)
        return result


def warn_unknown_metrics(spec: SweepSpec, rows: list[dict]) -> list[str]:
    """Warn (one line each) of a success condition or plot on a metric no run without an error
    reported: a misspelt name, which would otherwise read as 0 successes. Returns the lines."""
    import warnings

    ran = [r for r in rows if not r.get("error")]
    if not ran:
        return []
    known = set().union(*ran)
    lines = [f"success condition {c.text!r} names {c.metric!r}, which no run reported; "
             "every run fails it" for c in spec.success if c.metric not in known]
    lines += [f"plot {m!r} names a metric no run reported; it is not drawn"
              for m in spec.plots if m not in known]
    for line in lines:
        warnings.warn(line, stacklevel=2)
    return lines


def _write_results(spec: SweepSpec, out: Path, runs: list[RunSpec], todo: list[RunSpec],
                   executed: int, plots: bool) -> SweepResult:
    """The tables, the summary and the plots of the rows in ``out/results.jsonl``."""
    log = out / "results.jsonl"
    order = {r.run_id: r.index for r in runs}
    by_id = {r["run_id"]: r for r in read_log(log)}
    rows = sorted((r for r in by_id.values() if r["run_id"] in order),
                  key=lambda r: order[r["run_id"]])
    for row in rows:
        row["success"] = evaluate_success(spec, row)
    warn_unknown_metrics(spec, rows)
    columns = _columns(spec, rows)
    write_table(out / "results.csv", columns, rows)
    if _has_pyarrow():
        _write_parquet(out / "results.parquet", columns, rows)
    summary = summarise_rows(spec, rows, columns)
    summary["complete"] = len(rows) == len(runs)
    write_summary(out, summary)
    paths = plot_results(out, spec, rows, columns) if plots and rows else []
    return SweepResult(out, executed, len(runs) - len(todo), rows, columns, summary, paths)
