"""The closed loop of :mod:`ftsmc.experiment.runner`, for ``N`` MuJoCo runs at once.

:func:`run_batch` takes built scenarios (`scenarios.build`) whose plant is the
MuJoCo rig and whose controller is a plain FTSMC law (Theorems 2-4, Remark 3) or the swing-up
supervisor around one, steps them together (:class:`ftsmc.envs.batch_mujoco.BatchMujocoCartPendulum`
for the rigs, :class:`ftsmc.batch.BatchFTSMC` / :class:`ftsmc.batch_swingup.BatchSwingUp` for the
controllers) and scores each run with the runner's own summary, so a batch run's summary equals
the one :func:`ftsmc.experiment.runner.run_closed_loop` gives for the same scenario (to ~1e-12; the
tests pin 1e-9), except ``wall_s``, which is the batch's wall time shared out per run.

:func:`batch_key` says which scenarios can share a batch; :func:`run_many` groups any list of
built scenarios, runs the batchable groups together and the others one by one.

Both report their progress (:func:`ftsmc.experiment.progress.report`): a scalar run when it
ends, a batch :data:`PROGRESS_REPORTS` times on its way, with the share of its runs' periods
stepped, so a sweep's bar moves while a batch runs.
"""

from __future__ import annotations

import bisect
import mmap
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ftsmc.batch import BatchFTSMC
from ftsmc.batch_swingup import BatchSwingUp
from ftsmc.experiment import runner
from ftsmc.experiment.lane_loop import lane_loop, replaced_reason
from ftsmc.experiment.progress import report as report_progress
from ftsmc.experiment.scenarios import BuiltScenario
from ftsmc.laws import FTSMCLaw, Remark3, Theorem2, Theorem3, Theorem4
from ftsmc.models import ReducedPendulumModel
from ftsmc.swingup import SwingUpSupervisor
from ftsmc.user_controller import (
    BatchUserController,
    CartPoleUserController,
    UserControllerError,
    has_batch_form,
)

__all__ = ["LANE_MIN_RUNS", "BatchOutcome", "batch_key", "batch_lanes", "batch_threads",
           "run_batch", "run_many"]

_LAW_CLASSES = (Theorem2, Theorem3, Theorem4, Remark3)
_OBS = ("theta", "theta_dot", "x", "x_dot")
#: The columns :func:`run_batch` records per period (``mode`` follows for the supervisor).
_RECORDED = (*_OBS, "force_n", "u_raw", "s", "theta_ddot_engine")
_FORCE, _U_RAW, _S, _THETA_DDOT, _MODE = range(4, 9)
#: How many times a batch reports its progress on the way (evenly over its periods).
PROGRESS_REPORTS = 50


@dataclass
class BatchOutcome:
    """One run of a batch: its summary (as ``RunResult.summary``) or the error it ended with."""

    summary: dict[str, Any] = field(default_factory=dict)
    error: str | None = None
    result: runner.RunResult | None = None


def _law_of(controller) -> FTSMCLaw | None:
    law = controller.law if isinstance(controller, SwingUpSupervisor) else controller
    return law if type(law) in _LAW_CLASSES else None


def _user_key(ctrl) -> tuple | None:
    """The batch key's controller part for a user class with the array form ``step_batch``
    (its class and its parameters: one object serves the batch), ``None`` otherwise."""
    if not isinstance(ctrl, CartPoleUserController) or not has_batch_form(type(ctrl.user)):
        return None
    cls = type(ctrl.user)
    return ("user", cls.__module__, cls.__qualname__, repr(sorted(ctrl.params.items())),
            ctrl.dt)


def batch_key(built: BuiltScenario) -> tuple | None:
    """A key shared by the scenarios that can run in one batch, ``None`` if this one cannot
    (not the MuJoCo rig, not an FTSMC law, a supervisor or a user class with ``step_batch``,
    other state keys)."""
    from ftsmc.envs.mujoco_rig import MujocoCartPendulum

    env, ctrl = built.env, built.controller
    if type(env) is not MujocoCartPendulum or tuple(built.state_keys) != ("theta", "theta_dot"):
        return None
    m = env.mj_model
    user = _user_key(ctrl)
    if user is not None:
        return (*user, env.control_timestep(), env.physics_substeps, m.nq, m.nv, m.na, m.nu)
    law = _law_of(ctrl)
    if law is None or not (isinstance(ctrl, SwingUpSupervisor) or ctrl is law):
        return None
    # The physics step is the model's own timestep (control period / substeps).
    return (type(ctrl).__name__, type(law).__name__, law.sdot_source, law.power_term, law.dt,
            env.control_timestep(), env.physics_substeps, m.nq, m.nv, m.na, m.nu)


def run_many(builts: Sequence[BuiltScenario], *, nthread: int | None = None,
             keep_results: bool = False) -> list[BatchOutcome]:
    """Run every scenario; those with equal :func:`batch_key` share a batch, the rest run
    through :func:`ftsmc.experiment.runner.run_closed_loop`. Outcomes are in the order given."""
    out: list[BatchOutcome | None] = [None] * len(builts)
    groups: dict[tuple, list[int]] = {}
    for i, b in enumerate(builts):
        key = batch_key(b)
        if key is None:
            out[i] = run_single(b, keep_result=keep_results)
            report_progress(1)
        else:
            groups.setdefault(key, []).append(i)
    for idx in groups.values():
        for i, o in zip(idx, run_batch([builts[i] for i in idx], nthread=nthread,
                                       keep_results=keep_results), strict=True):
            out[i] = o
    return out  # type: ignore[return-value]


def run_single(built: BuiltScenario, keep_result: bool = False) -> BatchOutcome:
    """One scenario through the scalar runner; an exception becomes the outcome's error."""
    try:
        result = runner.run_closed_loop(
            built.env, built.controller, built.reference, state_keys=built.state_keys,
            duration_s=built.duration_s, nominal_model=built.nominal_model)
    except Exception as exc:  # noqa: BLE001 - a failed run is a result of a study
        return BatchOutcome(error=f"{type(exc).__name__}: {exc}")
    return BatchOutcome(result.summary, None, result if keep_result else None)


def run_batch(builts: Sequence[BuiltScenario], *, nthread: int | None = None,
              keep_results: bool = False, timing: dict | None = None, exact: bool = True,
              lanes: int | None = None, native: bool = True) -> list[BatchOutcome]:
    """Run scenarios that share one :func:`batch_key` as one batch.

    Parameters
    ----------
    builts : built scenarios, all with the same :func:`batch_key` (not ``None``).
    nthread : threads the batch runs on (0 = one per CPU; ``None``: the fastest for the
        batch's size, :func:`ftsmc.envs.batch_mujoco.fastest_nthread`).
    lanes : parts of the batch stepped at once, each in its own thread with its own MuJoCo
        batch on ``nthread // lanes`` threads (``None``: :func:`batch_lanes`). A lane's law,
        guard and record then run while another lane's physics does; the runs are
        independent, so every result is the same bit for bit on any number of lanes.
    keep_results : also return each run's recorded :class:`~ftsmc.experiment.runner.RunResult`
        (the columns the summary needs: t, the observation, force_n, u_raw, the references,
        s, mode for the supervisor, and the acceleration columns).
    timing : a dict to fill with ``setup_s`` (batch construction and reset), ``loop_s`` (the
        stepping loop), ``physics_s`` (of which MuJoCo's batched step), ``score_s``
        (summaries) [s] and ``env_steps`` (control periods run, summed over the runs).
    exact : bit-for-bit the scalar controllers (see :class:`ftsmc.batch.BatchFTSMC`);
        ``False`` uses numpy's SIMD elementary functions (equal within an ulp) and never the
        compiled step, which is faster below about 1,000 runs (docs/performance.md, round
        nine).
    native : run a lane's periods in one C loop where it can (:mod:`.lane_loop` says where;
        the same floats); ``False``: always the Python loop.

    ``timing`` then also holds ``lanes``, ``lane_loop`` (``"C"`` where the first lane ran
    its periods in C, else why not), ``lane_loop_periods`` (the lanes' periods run so) and
    ``physics_s`` is the lanes' mean.
    """
    builts = list(builts)
    if not builts:
        return []
    keys = {batch_key(b) for b in builts}
    if None in keys or len(keys) != 1:
        raise ValueError("run_batch needs scenarios with one batch key, got "
                         f"{sorted(map(str, keys))}")
    threads = _threads(len(builts), nthread)
    n_lanes = batch_lanes(len(builts), threads, _user_controlled(builts)) if lanes is None \
        else _given_lanes(lanes, len(builts))
    wall0 = time.perf_counter()
    loops = [_BatchLoop(list(part), max(1, threads // n_lanes), exact, native)
             for part in _parts(builts, n_lanes)]
    loop0 = time.perf_counter()
    try:
        lengths = _run_lanes(loops)
    except UserControllerError as exc:  # a user class broke the contract: every run failed
        return [BatchOutcome(error=f"{type(exc).__name__}: {exc}") for _ in builts]
    loop_end = time.perf_counter()
    share = (loop_end - wall0) / len(builts)
    outcomes = [o for loop, runs in zip(loops, lengths, strict=True)
                for o in loop.outcomes(runs, share, keep_results)]
    if timing is not None:
        timing.update(setup_s=loop0 - wall0, loop_s=loop_end - loop0,
                      score_s=time.perf_counter() - loop_end,
                      env_steps=int(sum(int(runs.sum()) for runs in lengths)),
                      physics_s=sum(loop.env.physics_time_s for loop in loops) / n_lanes,
                      lanes=n_lanes, lane_loop=loops[0].lane_reason or "C",
                      lane_loop_periods=sum(0 if loop.lane is None else loop.lane.periods
                                            for loop in loops))
    return outcomes


#: The fewest runs a lane of a batch steps. Below it two lanes lose to one: their numpy calls
#: per period, whose cost does not fall with the lane's size, fill the time the interpreter
#: would share. Measured on the project's 2-core machine (scripts/batch_lanes_bench.py,
#: docs/performance.md, round ten): from 64 runs a lane, 1.04-1.31 of one batch's rate on
#: both cores; below, the tracked law's lanes took 0.47-0.95 of it (the swing-up's lose only
#: below 32 a lane: this bound is the tracked law's).
LANE_MIN_RUNS = 64


def batch_lanes(n_runs: int, threads: int, user_controlled: bool = False) -> int:
    """How many lanes :func:`run_batch` steps ``n_runs`` runs as on ``threads`` threads: one
    per thread while each has at least :data:`LANE_MIN_RUNS` runs; one where a user's
    controller class runs (its code is not known to be safe in two threads at once)."""
    if user_controlled:
        return 1
    return max(1, min(int(threads), int(n_runs) // LANE_MIN_RUNS))


def batch_threads(n_runs: int, cpus: int | None = None, *, load: float | None = None,
                  idle_cpus=None) -> int:
    """The threads a batch of ``n_runs`` runs is fastest on within ``cpus`` (default: the CPUs
    this process may use): :func:`ftsmc.envs.batch_mujoco.fastest_nthread` of the 1-minute load
    average (``load``: the runnable processes beside this one), and where that says some CPUs
    are busy, of what they do now instead: ``idle_cpus()`` (default
    :func:`ftsmc.experiment.executors.idle_cpus`, a 0.2 s sample of ``/proc/stat``).

    The load average lags by a minute. Measured: right after a sweep on the process pool, a
    serial sweep of the wide box got one thread from it, so one lane, and took 19 s. After a
    quiet minute it got two, and took 13.1 s. A quiet machine pays no sample."""
    from ftsmc.envs.batch_mujoco import fastest_nthread
    from ftsmc.experiment import executors

    threads = fastest_nthread(n_runs, cpus=cpus, load=load)
    if threads >= fastest_nthread(n_runs, cpus=cpus, load=0.0):
        return threads
    idle = (idle_cpus or executors.idle_cpus)()
    # the CPUs the others keep busy: the idle share was sampled while this process slept
    busy = max(0.0, executors.default_workers() - idle)
    return fastest_nthread(n_runs, cpus=cpus, load=busy)


def _threads(n_runs: int, nthread: int | None) -> int:
    """The threads a batch runs on, as the MuJoCo batch counts them (0: one per CPU)."""
    from ftsmc.envs.batch_mujoco import fastest_nthread

    if nthread is None:
        # a batch that could run in lanes looks at what the CPUs do now (batch_threads)
        return batch_threads(n_runs) if n_runs >= 2 * LANE_MIN_RUNS else fastest_nthread(n_runs)
    if nthread == 0:
        return fastest_nthread(n_runs, load=0.0)  # every CPU, at most one per run
    return int(nthread)


def _given_lanes(lanes, n_runs: int) -> int:
    if isinstance(lanes, bool) or not isinstance(lanes, int) or not 1 <= lanes <= n_runs:
        raise ValueError(f"lanes must be an integer from 1 to the number of runs ({n_runs}), "
                         f"got {lanes!r}")
    return lanes


def _user_controlled(builts: Sequence[BuiltScenario]) -> bool:
    return isinstance(builts[0].controller, CartPoleUserController)


def _parts(items: Sequence, n: int) -> list[Sequence]:
    """``items`` in ``n`` consecutive parts, their sizes differing by at most one."""
    bounds = [len(items) * j // n for j in range(n + 1)]
    return [items[a:b] for a, b in zip(bounds, bounds[1:], strict=False)]


class _LaneStopped(Exception):
    """A lane stopped because another one failed (whose error is the one raised)."""


def _run_lanes(loops: list[_BatchLoop], stop: threading.Event | None = None
               ) -> list[np.ndarray]:
    """Each loop's :meth:`_BatchLoop.run`, the first in this thread and the others in their
    own, all at once (MuJoCo's step and the compiled law's call release the interpreter).
    The first error of any lane sets ``stop`` (a new event unless given), which stops the
    others, and is raised; so is an interrupt of this thread, once every lane has stopped."""
    if len(loops) == 1:
        return [loops[0].run()]
    stop = threading.Event() if stop is None else stop
    lengths: list = [None] * len(loops)
    errors: list[BaseException | None] = [None] * len(loops)

    def lane(j: int) -> None:
        try:
            lengths[j] = loops[j].run(stop)
        except BaseException as exc:  # noqa: BLE001 - raised in the caller's thread below
            errors[j] = exc
            stop.set()

    others = [threading.Thread(target=lane, args=(j,), name=f"ftsmc-batch-lane-{j}",
                               daemon=True) for j in range(1, len(loops))]
    for thread in others:
        thread.start()
    try:
        lengths[0] = loops[0].run(stop)
    except _LaneStopped:
        pass  # another lane failed: its error is raised below
    except BaseException:
        stop.set()
        raise
    finally:
        _join(others, stop)
    for error in errors:
        if error is not None and not isinstance(error, _LaneStopped):
            raise error
    return lengths


def _join(threads: list[threading.Thread], stop: threading.Event) -> None:
    """Wait for ``threads``; an interrupt meanwhile sets ``stop``, waits for them to stop and
    is raised."""
    try:
        for thread in threads:
            thread.join()
    except BaseException:
        stop.set()
        for thread in threads:
            thread.join()
        raise


def _reference_tables(references: Sequence, dt: float, horizon: int
                      ) -> tuple[np.ndarray, np.ndarray]:
    """``(r, r', r'')`` of each distinct reference at every period, sampled with its own scalar
    code ((distinct, 3, horizon)), and each run's row in that table."""
    distinct: list = []
    index = np.empty(len(references), dtype=np.int64)
    for i, reference in enumerate(references):
        for j, known in enumerate(distinct):
            if known is reference or known == reference:
                index[i] = j
                break
        else:
            index[i] = len(distinct)
            distinct.append(reference)
    tables = np.empty((len(distinct), 3, horizon))
    for j, reference in enumerate(distinct):
        tables[j] = np.array([reference.sample(k * dt) for k in range(horizon)]).T
    return tables, index


#: Runs whose record :meth:`_BatchLoop.outcomes` copies out at once: 16 runs' floats of one
#: period and column are 128 contiguous bytes, two cache lines.
_SCORE_BLOCK_RUNS = 16
#: Periods per tile of that copy (16 runs x the swing-up's 9 columns x 512 periods: 0.6 MB).
_SCORE_TILE_PERIODS = 512


class _BatchLoop:
    """The batched closed loop of one :func:`run_batch` call: the batch controller and rigs,
    the reference tables and the record, preallocated as ``(period, column, run)``."""

    def __init__(self, builts: list[BuiltScenario], nthread: int, exact: bool,
                 native: bool = True):
        from ftsmc.envs.batch_mujoco import BatchMujocoCartPendulum

        self.builts = builts
        self.n = len(builts)
        self.supervised = isinstance(builts[0].controller, SwingUpSupervisor)
        controllers = [b.controller for b in builts]
        if isinstance(controllers[0], CartPoleUserController):
            self.ctrl = BatchUserController(controllers)
            self.ctrl.reset()
        elif self.supervised:
            self.ctrl = BatchSwingUp(controllers, exact=exact)
        else:
            self.ctrl = BatchFTSMC(controllers, exact=exact)
        #: Whether the controller has a sliding variable to record (a user class has none).
        self.has_s = "s" in self.ctrl.internal_fields
        self.env = BatchMujocoCartPendulum([b.env for b in builts], nthread=nthread)
        self.dt = self.env.dt
        self.n_steps = np.array([int(round(b.duration_s / self.dt)) for b in builts],
                                dtype=np.int64)
        self.horizon = int(self.n_steps.max())
        self.tables, self.ref_index = _reference_tables([b.reference for b in builts],
                                                        self.dt, self.horizon)
        self.cols = _RECORDED + (("mode",) if self.supervised else ())
        # (period, column, run): a period's row is one contiguous block. Filled here (nan: a
        # period a run never reached), so that the loop does not pay the first touch of every
        # page of the record: 6-14 us of a 256-run period in a line profile, 1.8 us after.
        self.rec = _filled_record((self.horizon, len(self.cols), self.n))
        self.env.reset()
        #: The lane's periods in C where it can have them (:mod:`.lane_loop`), else None and
        #: why not.
        self.lane, self.lane_reason = lane_loop(self) if native else (None, "native=False")

    def _references(self):
        """A function of the period ``k`` giving ``(r, r', r'')``: Python floats when every run
        tracks one reference, else arrays (N,)."""
        if len(self.tables) == 1:
            rows = self.tables[0].T.tolist()
            return rows.__getitem__
        tables, index = self.tables, self.ref_index
        return lambda k: tables[index, :, k].T

    def run(self, stop: threading.Event | None = None) -> np.ndarray:
        """Step every run to its end; the number of periods each recorded. ``stop`` (another
        lane failed) is looked at with each progress report: :class:`_LaneStopped` if set."""
        ctrl, env, rec, dt = self.ctrl, self.env, self.rec, self.dt
        internal = ctrl.internal_fields
        s_row = internal.index("s") if self.has_s else -1
        mode_row = internal.index("mode") if self.supervised else -1
        cart_state = getattr(ctrl, "uses_cart_state", False)
        compute = ctrl.compute_cart_pole if cart_state else ctrl.compute
        n_state = 4 if cart_state else 2
        references = self._references()
        # Rows each run recorded; runs still going at the end of the loop recorded every step.
        lengths = np.full(self.n, -1, dtype=np.int64)
        limits = set(self.n_steps.tolist())
        stride = max(1, self.horizon // PROGRESS_REPORTS)
        lane = self.lane
        replaced = None if lane is None else replaced_reason(self)
        if replaced is not None:
            lane, self.lane, self.lane_reason = None, None, replaced
        ends = sorted(set(limits) | set(range(stride, self.horizon, stride)) | {self.horizon})
        obs = env.observation_array()
        k = 0  # periods done
        while k < self.horizon:
            if lane is not None:
                if lane.can_run(k):
                    # a block up to the next run's end, progress report or the batch's own
                    # end of a run (a period of Python's)
                    end = min(ends[bisect.bisect_right(ends, k)], env.next_end)
                    done = lane.run(k, end) if end > k else 0
                    if done:
                        k += done
                        obs = env.observation_array()
                        if not self._after_period(k, limits, lengths, stride, stop):
                            break
                        continue
                lane.before_python()  # this period is Python's
            r, r_dot, r_ddot = references(k)
            u = compute(k * dt, *obs[:n_state], r, r_dot, r_ddot)
            row = rec[k]
            row[:4] = obs  # theta, theta_dot, x, x_dot
            row[_U_RAW] = u
            internals = ctrl.internals()
            if s_row >= 0:
                row[_S] = internals[s_row]
            if mode_row >= 0:
                row[_MODE] = internals[mode_row]
            before = env.active
            obs = env.step_array(u)
            row[_FORCE] = env.applied_force_n
            row[_THETA_DDOT] = env.theta_ddot
            k += 1
            if env.changed:
                # A run that failed raised in the single env: its last row was never recorded.
                lengths[env.last] = k
                lengths[before & ~env.active & ~env.last] = k - 1
            if not self._after_period(k, limits, lengths, stride, stop):
                break
        lengths[lengths < 0] = k
        return lengths

    def _after_period(self, k: int, limits: set, lengths: np.ndarray, stride: int,
                      stop: threading.Event | None) -> bool:
        """After ``k`` periods: the runs of ``k`` periods end, the progress report; False
        where no run is left."""
        env = self.env
        if k in limits:
            done = env.active & (self.n_steps == k)
            lengths[done] = k
            env.deactivate(done)
        if not env.any_active:
            return False
        if k % stride == 0:
            if stop is not None and stop.is_set():
                raise _LaneStopped
            # The periods the running rigs stepped since the last report, in runs.
            report_progress(np.count_nonzero(env.active) * stride / self.horizon)
        return True

    def outcomes(self, lengths: np.ndarray, wall_s: float, keep_result: bool
                 ) -> list[BatchOutcome]:
        """Every run's :meth:`outcome`, from the record copied out a block of runs at a time.

        The record is (period, column, run): a run's column is one value every
        ``columns * runs`` floats. Read a run at a time, each value costs a cache line of its
        own, which the next run needs again after the whole record went through the cache.
        A block of runs copied at once reads whole lines instead, and gives each run its
        columns contiguous (the same floats)."""
        out = []
        horizon, n_cols, _ = self.rec.shape
        for start in range(0, self.n, _SCORE_BLOCK_RUNS):
            stop = min(start + _SCORE_BLOCK_RUNS, self.n)
            block = np.empty((stop - start, n_cols, horizon))
            # in tiles of periods whose source stays in the cache while it is transposed
            # (numpy's copy of the whole transposed block does not tile: 2-3x slower here)
            for k in range(0, horizon, _SCORE_TILE_PERIODS):
                k_end = k + _SCORE_TILE_PERIODS
                block[:, :, k:k_end] = self.rec[k:k_end, :, start:stop].transpose(2, 1, 0)
            out += [self.outcome(i, int(lengths[i]), wall_s, keep_result, block[i - start])
                    for i in range(start, stop)]
        return out

    def outcome(self, i: int, length: int, wall_s: float, keep_result: bool,
                columns: np.ndarray) -> BatchOutcome:
        """Run ``i``'s outcome: its summary as the scalar runner's, from its ``length`` rows
        (``columns``: run ``i``'s record as (column, period), copied out by :meth:`outcomes`)."""
        env, built = self.env, self.builts[i]
        if env.error[i] is not None:
            return BatchOutcome(error=env.error[i])
        data = dict(zip(self.cols, columns[:, :length], strict=True))
        t = np.arange(length) * self.dt
        f, b_gain = _nominal_f_b(built.nominal_model, data["theta"], data["theta_dot"], t)
        predicted = f + b_gain * data["force_n"]
        engine = data["theta_ddot_engine"]
        mode = ("mode",) if self.supervised else ()
        s = ("s",) if self.has_s else ()
        fields = ("t", *_OBS, "force_n", "u_raw", "ref", "ref_dot", "ref_ddot", *s, *mode,
                  "theta_ddot_model", "theta_ddot_engine", "lumped_disturbance")
        columns = [t, *(data[c] for c in _OBS), data["force_n"], data["u_raw"],
                   *self.tables[self.ref_index[i], :, :length], *(data[c] for c in s),
                   *(data[c] for c in mode), predicted, engine, engine - predicted]
        # Column by column (Fortran order): the scorer reads it a column at a time.
        table = np.empty((len(columns), length))
        for j, column in enumerate(columns):
            table[j] = column
        result = runner.RunResult(fields, table.T, {}, env.stop_reason[i])
        # One pass over the rows for both: runner.summarise's and runner.cart_pole_summary's.
        scorer = runner.record_scorer(result, built.env, tuple(built.state_keys), "force_n")
        summary = scorer.summary(wall_s=wall_s, steps_requested=int(self.n_steps[i]),
                                 stop_reason=result.stop_reason)
        summary["guard"] = env.guard_counters(i)
        summary.update(scorer.cart_pole_summary())
        result.summary = summary
        return BatchOutcome(summary, None, result if keep_result else None)


def _filled_record(shape: tuple[int, ...]) -> np.ndarray:
    """A float64 array of ``shape`` filled with nan, on pages of its own mapping.

    numpy asks for transparent huge pages for large arrays (``madvise``); where the kernel has
    to compact memory to find them, filling the 216 MB record of a wide-box task of 200 runs
    took 0.20-0.67 s in a process that had just built the scenarios, against 0.14-0.17 s on
    an anonymous mapping of ordinary pages (three alternating pairs of fresh processes)."""
    size = int(np.prod(shape))
    if size == 0:
        return np.full(shape, np.nan)
    mapping = mmap.mmap(-1, 8 * size)
    record = np.frombuffer(mapping, dtype=np.float64).reshape(shape)
    record.fill(np.nan)
    return record


def _nominal_f_b(model, theta, theta_dot, t):
    """``f, b`` of the nominal model along a record, in the scalar ``f_b``'s arithmetic."""
    from ftsmc.batch import pendulum_f_b

    if type(model) is ReducedPendulumModel:
        return pendulum_f_b(model, theta, theta_dot)
    return model.f(theta, theta_dot, t), model.b(theta, theta_dot, t)
