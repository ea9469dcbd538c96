"""The closed loop: one plant (any ``dm_env`` backend), one controller, one reference.

:func:`run_closed_loop` steps the plant at its control period, records one row per step (time,
measured state, applied and requested command, reference, controller internals, the reduced
model's acceleration prediction beside the plant's and their difference, the lumped disturbance),
streams the rows to the sinks (MCAP, Rerun) and returns a :class:`RunResult` with the metrics.

The row at time ``t_k`` holds the observation at ``t_k`` and the command held over
``[t_k, t_k + dt)``; ``t_k`` is the plant's own clock ``env.time``.
"""

from __future__ import annotations

import math
import operator
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import dm_env
import numpy as np

from ftsmc.controller import CartStateController, Controller, ModelBasedController
from ftsmc.envs.interface import GuardedPlant, Plant, RealTimePlant
from ftsmc.envs.signals import signals_deferred
from ftsmc.errors import ConfigError
from ftsmc.experiment import native_loop as _native
from ftsmc.experiment.scoring import UPRIGHT_RAD, RunScorer
from ftsmc.models import NominalModel
from ftsmc.references import Reference

__all__ = ["CHUNK_ROWS", "UPRIGHT_RAD", "RunResult", "cart_pole_summary", "record_scorer",
           "run_closed_loop", "stop_cause", "summarise"]

_ACCELERATION_KEYS = {"theta_dot": "theta_ddot", "x2": "x2_dot"}
_MID = dm_env.StepType.MID


@dataclass
class RunResult:
    """Recorded run: ``data[:, fields.index(name)]`` is the column ``name``."""

    fields: tuple[str, ...]
    data: np.ndarray
    summary: dict[str, Any]
    stop_reason: str | None
    events: list[tuple[float, str, str]] = field(default_factory=list)
    #: Which loop ran the periods: "native" (:mod:`ftsmc.experiment.native_loop`) or
    #: "python (why not native)".
    loop: str = "python"

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[:, self.fields.index(name)]

    def __contains__(self, name: str) -> bool:
        return name in self.fields


#: Rows scored (and sent to the sinks' consumers) per chunk: bounded memory, numpy speed.
CHUNK_ROWS = 4096
#: Samples a real-time plant's scorer keeps at most (65.5 s at 1 kHz, 1 MiB for the command
#: and its instants): the chattering share of a longer run is folded segment by segment, so
#: an hour on a rig costs the memory of a minute.
BOUNDED_SEGMENT = 1 << 16


def run_closed_loop(env: Plant, controller: Controller, reference: Reference, *,
                    state_keys: tuple[str, str], duration_s: float,
                    nominal_model: NominalModel | None = None, sinks: Sequence[Any] = (),
                    run_info: Any = None, progress: bool = False,
                    summary_extras: Callable[[RunResult, Any], dict] | None = None,
                    keep_rows: bool = True, native_loop: bool = True) -> RunResult:
    """Run ``controller`` on ``env`` for ``duration_s`` [s] (or until the plant stops).

    Parameters
    ----------
    env : a plant of :mod:`envs` (:class:`ftsmc.envs.interface.Plant`).
    controller : any :class:`~ftsmc.controller.Controller`; a
        :class:`~ftsmc.controller.CartStateController` gets the cart state too.
    reference : gives ``(x1d, x2d, x2d')`` at each step.
    state_keys : the observation names of ``(x1, x2)``, e.g. ``("theta", "theta_dot")``.
    duration_s : run length [s], at least one control period.
    nominal_model : the model whose ``f + b u`` is logged beside the plant's acceleration
        (default: the controller's model, if it is a
        :class:`~ftsmc.controller.ModelBasedController`).
    sinks : objects with ``start(fields, run_info)``, ``log_row(row)``, ``log_event(t, kind,
        detail)`` and ``finish(metrics)`` (see :mod:`ftsmc.io`).
    progress : show a progress bar (it appears only if the run lasts more than a second).
    summary_extras : ``f(result, env) -> dict`` merged into the summary (backend specifics).
    keep_rows : return every row in ``RunResult.data``. With ``False`` the run's memory does
        not grow with its duration: the summary is computed as the rows go by (chunks of
        :data:`CHUNK_ROWS`), the rows go only to the sinks, and ``data`` has no rows.
    native_loop : let the periods run in the native loop where the run allows it
        (:mod:`ftsmc.experiment.native_loop`: the same rows bit for bit, about 5x as fast);
        ``False`` keeps the Python loop. ``RunResult.loop`` says which ran, and why.
    """
    layout = _layout(env, controller, state_keys, duration_s, nominal_model)
    guard = env.guard if isinstance(env, GuardedPlant) else None
    # A real rig may run for hours: its scorer keeps at most BOUNDED_SEGMENT samples.
    scorer = RunScorer(layout.fields, layout.state_keys, layout.command,
                       soft_rail_limit_m=guard.soft_rail_limit_m
                       if guard is not None else math.inf,
                       segment_samples=BOUNDED_SEGMENT if isinstance(env, RealTimePlant)
                       else None, has_cart=getattr(env, "has_cart", True))
    for sink in sinks:
        sink.start(layout.fields, run_info)
    buffer = _RowBuffer(len(layout.fields), scorer, keep_rows, sinks,
                        layout.control_timestep_s)
    bar = _progress_bar(layout.n_steps, progress)
    events: list[tuple[float, str, str]] = []
    wall0 = time.perf_counter()
    try:
        stop_reason = _step_loop(env, controller, reference, layout, guard, sinks, buffer,
                                 bar, events, native_loop)
    except BaseException as exc:
        # Every stop leaves a record: a lost link, a device fault raised by the plant, Ctrl-C
        # or SIGTERM still get their summary and a finished log, then the exception goes on
        # with the result attached (``exc.result``) for the caller's summary.json.
        _record_interrupted_run(exc, layout, scorer, env, guard, buffer, events, sinks,
                                time.perf_counter() - wall0, summary_extras)
        raise
    finally:
        if bar is not None:
            bar.close()
    buffer.flush()
    wall = time.perf_counter() - wall0
    result = RunResult(layout.fields, buffer.data(), {}, stop_reason, events, buffer.loop)
    _summarise_run(result, scorer, env, guard, layout.n_steps, wall, summary_extras)
    _close_sinks(result, scorer.last_t_s, sinks)
    return result


def stop_cause(exc: BaseException) -> str:
    """The one-line cause of a run that ``exc`` ended (what the CLI prints after
    ``run stopped:``)."""
    from ftsmc.errors import RunStoppedError, Terminated

    if isinstance(exc, RunStoppedError):
        return exc.cause
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (SIGINT)"
    if isinstance(exc, Terminated):
        return "terminated (SIGTERM)"
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


def _record_interrupted_run(exc: BaseException, layout: _RunLayout, scorer: RunScorer,
                            env: Plant, guard, buffer: _RowBuffer, events: list, sinks,
                            wall_s: float, summary_extras) -> None:
    """Score and close a run that an exception ended; attach the result to ``exc``. Nothing
    here may hide ``exc``: a failure while recording is itself recorded in the summary."""
    result = RunResult(layout.fields, np.empty((0, len(layout.fields))), {},
                       stop_cause(exc), events, buffer.loop)
    try:
        buffer.flush()
        _summarise_run(result, scorer, env, guard, layout.n_steps, wall_s, summary_extras)
    except Exception as inner:  # e.g. a plant whose statistics need the lost link
        result.summary.setdefault("stop_reason", result.stop_reason)
        result.summary["summary_error"] = f"{type(inner).__name__}: {inner}"
    try:
        _close_sinks(result, scorer.last_t_s, sinks)
    except Exception as inner:
        result.summary["log_error"] = f"{type(inner).__name__}: {inner}"
    try:
        exc.result = result  # type: ignore[attr-defined]
    except AttributeError:  # an exception type with __slots__: the caller gets no record
        pass


@dataclass(frozen=True)
class _RunLayout:
    """What a run records and for how long: checked once, before the plant moves."""

    n_steps: int
    control_timestep_s: float
    fields: tuple[str, ...]
    obs_names: tuple[str, ...]
    state_keys: tuple[str, str]
    command: str
    #: The plant's acceleration diagnostic beside the model's prediction; both None when the
    #: run logs no prediction (no nominal model, or no acceleration for ``x2``).
    accel_key: str | None
    model: NominalModel | None


def _layout(env: Plant, controller: Controller, state_keys: tuple[str, str],
            duration_s: float, nominal_model: NominalModel | None) -> _RunLayout:
    """Check the run's arguments against the plant and name the row's columns."""
    dt = env.control_timestep()
    n_steps = int(round(duration_s / dt))
    if n_steps < 1:
        raise ConfigError("duration_s", f"at least one control period ({dt:g} s)", duration_s)
    obs_names = tuple(env.observation_spec())
    k1, k2 = state_keys
    for key in state_keys:
        if key not in obs_names:
            raise ConfigError("state_keys", f"observation names of the plant {obs_names}", key)
    # The applied command's column is named after the action (force_n, or u for Eq. 39).
    command = env.action_spec().name or "u"
    accel_key = _ACCELERATION_KEYS.get(k2)
    model = nominal_model if nominal_model is not None else \
        (controller.model if isinstance(controller, ModelBasedController) else None)
    prefix = "theta_ddot" if accel_key == "theta_ddot" else "x2_dot"
    predicts = model is not None and accel_key is not None
    accel_fields = (f"{prefix}_model", f"{prefix}_engine", "lumped_disturbance") \
        if predicts else ()
    fields = ("t", *obs_names, command, "u_raw", "ref", "ref_dot", "ref_ddot",
              *controller.internal_fields, *accel_fields)
    return _RunLayout(n_steps, dt, fields, obs_names, (k1, k2), command,
                      accel_key if predicts else None, model if predicts else None)


def _block_period_s(sink) -> float | None:
    """How long [s] a block of rows given to ``sink.log_rows`` may span, or None for a sink
    that takes its rows one by one (``log_row``)."""
    period = getattr(sink, "block_period_s", None)
    return None if period is None or not callable(getattr(sink, "log_rows", None)) \
        else float(period)


def _block_wall_s(sink, period_s: float) -> float:
    """How long [s] of wall time a block for ``sink`` may wait: its ``block_wall_s`` (the MCAP
    log takes blocks of 1 s of simulation time, but at most one chunk period late), else its
    ``block_period_s``."""
    wall = getattr(sink, "block_wall_s", None)
    return period_s if wall is None else float(wall)


class _RowBuffer:
    """The rows since the last block. A block is one array: it goes to the sinks that take
    blocks (``log_rows``: one call per block, none per row) and is scored in chunks of
    :data:`CHUNK_ROWS` rows (kept too, with ``keep_rows``), so memory stays bounded and the
    metrics run at numpy speed; the scorer sees the same chunks whatever the block size.

    A block holds at most the shortest ``block_period_s`` of the block sinks in simulation
    time, and their shortest ``block_wall_s`` (where a sink has none: its ``block_period_s``)
    in wall time, looked at every 10 ms of simulation time: without block sinks a block is a
    chunk."""

    def __init__(self, n_fields: int, scorer: RunScorer, keep_rows: bool,
                 sinks: Sequence[Any] = (), control_timestep_s: float = 1.0):
        self.rows: list[tuple] = []
        self._n_fields = n_fields
        self._scorer = scorer
        self._keep_rows = keep_rows
        self._kept: list[np.ndarray] = []
        # Pairs, not a dict: a sink need not be hashable (a dataclass with eq is not).
        periods = [(sink, _block_period_s(sink)) for sink in sinks]
        self.block_sinks = tuple(s for s, p in periods if p is not None)
        #: The sinks given every row as it comes (``log_row``).
        self.row_sinks = tuple(s for s, p in periods if p is None)
        shortest = min((p for _, p in periods if p is not None), default=math.inf)
        dt = control_timestep_s
        self.block_rows = CHUNK_ROWS if shortest == math.inf else \
            max(1, min(CHUNK_ROWS, int(shortest / dt + 1e-9)))
        #: The loop asks :meth:`due` every this many rows: a divisor of ``block_rows`` (so a
        #: block is ``block_rows`` rows long, not a few more) of at most 10 ms, or once a chunk
        #: without block sinks (whose wall time nothing waits for).
        every = self.block_rows if shortest == math.inf else max(1, int(round(0.01 / dt)))
        self.check_every = next(d for d in range(min(every, self.block_rows), 0, -1)
                                if self.block_rows % d == 0)
        self._block_wall_s = min((_block_wall_s(s, p) for s, p in periods if p is not None),
                                 default=math.inf)
        self._next_wall = time.monotonic() + self._block_wall_s
        self._unscored: list[np.ndarray] = []
        self._n_unscored = 0
        # Blocks of the native loop since the last block (before any row of ``rows``).
        self._arrays: list[np.ndarray] = []
        self._n_array_rows = 0
        #: Which loop ran the periods: "native" (:mod:`ftsmc.experiment.native_loop`) or
        #: "python (why not native)".
        self.loop = "python"

    def add_block(self, rows: np.ndarray) -> None:
        """Rows of the native loop, an array ``(n, fields)`` (kept as it is)."""
        self._arrays.append(rows)
        self._n_array_rows += len(rows)

    def due(self) -> bool:
        """Whether the rows since the last block make a block (by rows or by wall time)."""
        return (len(self.rows) + self._n_array_rows >= self.block_rows
                or time.monotonic() >= self._next_wall)

    def push(self) -> None:
        """The rows since the last block as one block: scored (full chunks), then to the
        block sinks; a signal meanwhile waits for the block to reach them."""
        self._next_wall = time.monotonic() + self._block_wall_s
        if not self.rows and not self._arrays:
            return
        with signals_deferred():
            block = np.array(self.rows, dtype=float).reshape(len(self.rows), self._n_fields)
            if self._arrays:  # the native loop's blocks come before any row of rows
                pieces = [*self._arrays, block] if len(block) else self._arrays
                block = pieces[0] if len(pieces) == 1 else np.concatenate(pieces)
                self._arrays, self._n_array_rows = [], 0
            try:
                self._unscored.append(block)
                self._n_unscored += len(block)
                if self._n_unscored >= CHUNK_ROWS:
                    self._score(full_chunks_only=True)
                for sink in self.block_sinks:
                    sink.log_rows(block)
            finally:  # once only, even if a sink failed (the rows are scored)
                self.rows.clear()

    def _score(self, full_chunks_only: bool) -> None:
        rows = self._unscored[0] if len(self._unscored) == 1 else \
            np.concatenate(self._unscored)
        end = len(rows) // CHUNK_ROWS * CHUNK_ROWS if full_chunks_only else len(rows)
        for start in range(0, end, CHUNK_ROWS):
            chunk = rows[start:min(start + CHUNK_ROWS, end)]
            self._scorer.add(chunk)
            if self._keep_rows:
                self._kept.append(chunk)
        self._unscored = [rows[end:]] if end < len(rows) else []
        self._n_unscored = len(rows) - end

    def flush(self) -> None:
        """Everything since the last block to the sinks and the scorer (the run's end)."""
        self.push()
        if self._n_unscored:
            self._score(full_chunks_only=False)

    def data(self) -> np.ndarray:
        """Every kept row (none without ``keep_rows``), call after the last :meth:`flush`."""
        return np.concatenate(self._kept) if self._kept else np.empty((0, self._n_fields))


def _step_loop(env: Plant, controller: Controller, reference: Reference, layout: _RunLayout,
               guard, sinks: Sequence[Any], buffer: _RowBuffer, bar,
               events: list[tuple[float, str, str]], use_native: bool = True) -> str | None:
    """Reset, then step the plant until the duration or its own stop: one row per step to the
    buffer and the sinks, events appended to ``events``. Returns the stop reason (None at the
    duration). With ``use_native``, the periods that :mod:`ftsmc.experiment.native_loop` can do
    are done there (the same rows), and this loop goes on from the first it cannot.

    This loop runs at the control rate, so everything it calls is bound once before it: the
    observation is read with one ``itemgetter`` call, the diagnostics through the plant's
    :func:`_diagnostic_reader`, the watcher only on the steps where it has something to look at.
    """
    read_obs, i1, i2, ix, ixd = _observation_reader(layout, controller)
    cart_state = ix is not None
    compute = controller.compute_cart_pole if cart_state else controller.compute
    internals, sample, step = controller.internals, reference.sample, env.step
    f_b = layout.model.f_b if layout.model is not None else None
    read_diag = _diagnostic_reader(env, layout.command, layout.accel_key)
    append, row_sinks, check_every = buffer.rows.append, buffer.row_sinks, buffer.check_every
    next_check = check_every - 1
    controller.reset()
    ts = env.reset()
    # After reset: it zeroes the guard's counters. Counters are checked every 10 ms.
    every = max(1, int(round(0.01 / layout.control_timestep_s)))
    watcher = _EventWatcher(guard, layout.fields)
    watching, mode_index, countdown = watcher.active, watcher.mode_index, every
    native, why = _native.native_loop(env, controller, reference, layout, buffer) \
        if use_native else (None, "native_loop=False")
    buffer.loop, k0 = "native" if native is not None else f"python ({why})", 0
    if native is not None:  # its periods; this loop goes on from the first it cannot do
        k0, countdown = _native_periods(native, ts, layout, buffer, bar, watcher, every,
                                        countdown, events, sinks)
        if k0 == layout.n_steps:
            return None
        ts, next_check = native.time_step(), (k0 // check_every + 1) * check_every - 1
    for k in range(k0, layout.n_steps):
        # The plant's clock: k * dt in simulation, the device's tick on hardware (where a
        # missed cycle advances it by more than one period).
        t = env.time
        values = read_obs(ts.observation)
        x1 = float(values[i1])
        x2 = float(values[i2])
        r, r_dot, r_ddot = sample(t)
        if cart_state:
            u = compute(t, x1, x2, float(values[ix]), float(values[ixd]), r, r_dot, r_ddot)
        else:
            u = compute(t, x1, x2, r, r_dot, r_ddot)
        ts = step(u)
        applied, engine = read_diag(u)
        if f_b is not None:
            f, b = f_b(x1, x2, t)
            predicted = f + b * applied
            row = (t, *map(float, values), applied, u, r, r_dot, r_ddot, *internals(),
                   predicted, engine, engine - predicted)
        else:
            row = (t, *map(float, values), applied, u, r, r_dot, r_ddot, *internals())
        append(row)
        for sink in row_sinks:
            sink.log_row(row)
        if watching:
            countdown -= 1
            due = countdown == 0
            if due:
                countdown = every
            if due or (mode_index is not None and row[mode_index] != watcher.mode):
                for event in watcher.check(t, row, counters_due=due):
                    events.append(event)
                    for sink in sinks:
                        sink.log_event(*event)
        if k == next_check:
            next_check += check_every
            if buffer.due():
                buffer.push()
        if bar is not None and k % 500 == 499:
            bar.update(500)
        # MID by identity first: ``last()`` compares enums, which costs more than the test.
        if ts.step_type is not _MID and ts.last():
            return env.stop_reason
    return None


def _native_periods(native, ts, layout: _RunLayout, buffer: _RowBuffer, bar,
                    watcher: _EventWatcher, every: int, countdown: int,
                    events: list[tuple[float, str, str]], sinks: Sequence[Any]
                    ) -> tuple[int, int]:
    """The periods of :mod:`ftsmc.experiment.native_loop`, a block at a time, from the reset's
    observation ``ts``: their rows to the buffer, their events as :func:`_step_loop` finds
    them. Returns the first period it did not do (``layout.n_steps`` when it did all) and the
    watcher's countdown there; raises what the plant raises."""
    native.start(ts.observation)
    n_steps, span = layout.n_steps, buffer.block_rows
    k = 0
    while k < n_steps:
        # a signal waits until the block's rows are in the buffer and its state written back
        # (and, where the block is due, with the sinks: one deferral a block)
        with signals_deferred():
            rows, counts, status = native.run(min(span, n_steps - k))
            if len(rows):
                buffer.add_block(rows)
                if watcher.active:
                    countdown = _watch_block(watcher, rows, counts, every, countdown, events,
                                             sinks)
            if buffer.due():
                buffer.push()
        if bar is not None:
            bar.update(500 * ((k + len(rows)) // 500 - k // 500))
        k += len(rows)
        if status == 1:
            break
        if status == 4:
            native.refill_noise()
        elif status:
            native.raise_plant_error(status)
    return k, countdown


def _watch_block(watcher: _EventWatcher, rows: np.ndarray, counts: np.ndarray, every: int,
                 countdown: int, events: list[tuple[float, str, str]],
                 sinks: Sequence[Any]) -> int:
    """The watcher on a block of rows as :func:`_step_loop` calls it (counters every ``every``
    periods, with the guard's counts after that period; a row whose mode changed), its events
    appended and logged. Returns the countdown after the block."""
    n = len(rows)
    due = np.zeros(n, dtype=bool)
    due[countdown - 1::every] = True
    # the rows whose mode differs from the row before (the first: from the watcher's)
    changed = np.zeros(n, dtype=bool)
    if watcher.mode_index is not None:
        mode = rows[:, watcher.mode_index]
        changed[0] = watcher.mode is None or mode[0] != watcher.mode
        np.not_equal(mode[1:], mode[:-1], out=changed[1:])
    counters = watcher.guard.counters if watcher.guard is not None else None
    if counters is not None and not changed.any() and not any(watcher.rising.values()):
        # The counts only grow: where the last due row's are the watcher's last, so are every
        # due row's, and the loop below would skip them all (the usual block).
        due_at = np.flatnonzero(due)
        if not len(due_at) or counts[due_at[-1]].tolist() == [
                watcher.last["clamped"], watcher.last["rate_limited"]]:
            return (countdown - 1 - n) % every + 1
    final = (counters["clamped"], counters["rate_limited"]) if counters is not None else None
    for j in np.flatnonzero(due | changed).tolist():
        is_due = bool(due[j])
        if is_due and counters is not None:
            clamped, rate_limited = counts[j].tolist()
            if (clamped == watcher.last["clamped"] and rate_limited
                    == watcher.last["rate_limited"] and not any(watcher.rising.values())
                    and not changed[j]):
                continue  # nothing to report: the call would find no event
            counters["clamped"], counters["rate_limited"] = clamped, rate_limited
        row = tuple(rows[j].tolist())
        for event in watcher.check(row[0], row, counters_due=is_due):
            events.append(event)
            for sink in sinks:
                sink.log_event(*event)
    if counters is not None:
        counters["clamped"], counters["rate_limited"] = final
    return (countdown - 1 - n) % every + 1


def _observation_reader(layout: _RunLayout, controller: Controller):
    """``(read, i1, i2, ix, ixd)``: ``read(observation)`` gives the values of
    ``layout.obs_names`` in order (one C call); ``i1``, ``i2`` index the tracked state in
    them, ``ix``, ``ixd`` the cart's (``None`` unless the controller takes the cart state)."""
    names = layout.obs_names
    get = operator.itemgetter(*names)
    read = get if len(names) > 1 else (lambda obs: (get(obs),))
    k1, k2 = layout.state_keys
    ix = ixd = None
    if isinstance(controller, CartStateController):
        for name in ("x", "x_dot"):
            if name not in names:  # what reading it at the first step raised
                raise KeyError(name)
        ix, ixd = names.index("x"), names.index("x_dot")
    return read, names.index(k1), names.index(k2), ix, ixd


def _diagnostic_reader(env: Plant, command: str, accel_key: str | None
                       ) -> Callable[[float], tuple[float, float]]:
    """``read(u) -> (applied, engine)`` after a step: the applied command (``u`` where the plant
    does not report it) and the plant's acceleration ``accel_key`` (NaN where it has none), as
    ``env.diagnostics()`` gives them. A plant with ``diagnostic_reader(names)`` (the MuJoCo
    rig) reads them without building the dict."""
    names = (command,) if accel_key is None else (command, accel_key)
    fast = getattr(env, "diagnostic_reader", None)
    fast = fast(names) if fast is not None else None
    if fast is not None:
        if accel_key is None:
            return lambda u: (fast()[0], math.nan)
        return lambda u: fast()
    diagnostics = env.diagnostics

    def read(u: float) -> tuple[float, float]:
        diag = diagnostics()
        return diag.get(command, u), (math.nan if accel_key is None
                                      else diag.get(accel_key, math.nan))

    return read


def _summarise_run(result: RunResult, scorer: RunScorer, env: Plant, guard, n_steps: int,
                   wall_s: float, summary_extras) -> None:
    """Fill ``result.summary``: the scorer's metrics, then the backend's own figures, then the
    caller's extras (which see everything before them in ``result.summary``)."""
    result.summary = scorer.summary(wall_s=wall_s, steps_requested=n_steps,
                                    stop_reason=result.stop_reason)
    if guard is not None:
        result.summary["guard"] = dict(guard.counters)
    result.summary.update(scorer.cart_pole_summary())
    if isinstance(env, RealTimePlant):  # real-time backends: jitter, late cycles, link quality
        result.summary.update(env.run_statistics())
    if summary_extras is not None:
        result.summary.update(summary_extras(result, env))


def _close_sinks(result: RunResult, t_end: float, sinks: Sequence[Any]) -> None:
    """Record an early stop (at ``t_end`` [s], the last row's time) and finish every sink."""
    stop_reason = result.stop_reason
    if stop_reason and stop_reason != "duration reached":
        # "aborted" is what the logs' run_end reports: the run did not reach its duration.
        for sink in sinks:
            sink.log_event(t_end, "aborted", f"run stopped: {stop_reason}")
        result.events.append((t_end, "stop", stop_reason))
    for sink in sinks:
        sink.finish({k: v for k, v in result.summary.items() if isinstance(v, (int, float))})


def summarise(result: RunResult, command: str, wall_s: float, n_steps: int,
              state_keys: tuple[str, str] | None = None) -> dict[str, Any]:
    """The summary of a recorded run (what :func:`run_closed_loop` computes as it goes).

    ``state_keys`` name the tracked columns (default: the first two observations after
    ``t``).
    """
    keys = tuple(state_keys) if state_keys is not None else result.fields[1:3]
    scorer = RunScorer(result.fields, keys, command)
    scorer.add(result.data)
    return scorer.summary(wall_s=wall_s, steps_requested=n_steps,
                          stop_reason=result.stop_reason)


class _EventWatcher:
    """Turns the safety guard's counters and the supervisor's mode into events.

    A counter that keeps rising (a saturated command clamped at every step) gives one event when
    it starts and one when it stops, not one per step; mode switches give one each. Counters are
    looked at when the loop says so (every 10 ms), which keeps the watcher off the hot path's
    budget; mode switches are seen at the step they happen (the loop calls :meth:`check` on a
    step whose mode differs from :attr:`mode`).
    """

    def __init__(self, guard, fields: tuple[str, ...]):
        from ftsmc.swingup import MODES

        self.guard = guard
        counters = guard.counters if guard is not None else None
        self.last = dict(counters) if counters is not None else {}
        self.rising: dict[str, bool] = dict.fromkeys(self.last, False)
        self.mode_index = fields.index("mode") if "mode" in fields else None
        self.mode = None
        self.mode_names = MODES
        self.active = counters is not None or self.mode_index is not None

    def check(self, t: float, row: tuple, counters_due: bool) -> list[tuple[float, str, str]]:
        """The events of the step at ``t`` whose row is ``row``; the guard's counters are
        looked at only when ``counters_due``."""
        out = []
        counters = None
        if counters_due and self.guard is not None:
            # A reset() replaces the dict: read it through the guard each time.
            counters = self.guard.counters
        if counters is not None and (counters != self.last or any(self.rising.values())):
            for name, value in counters.items():
                rose = value != self.last.get(name, 0)
                if rose and not self.rising[name]:
                    out.append((t, "safety", f"{name} began (count {value})"))
                elif not rose and self.rising[name]:
                    out.append((t, "safety", f"{name} ended (count {value})"))
                self.rising[name] = rose
            self.last = dict(counters)
        if self.mode_index is not None:
            mode = row[self.mode_index]
            if mode != self.mode:
                if self.mode is not None:
                    out.append((t, "mode", f"{self.mode_names.get(int(self.mode), self.mode)} -> "
                                           f"{self.mode_names.get(int(mode), mode)}"))
                self.mode = mode
        return out


def cart_pole_summary(result: RunResult, env) -> dict[str, Any]:
    """Cart-pendulum extras of a recorded run: swing-up time, cart excursion, rail margin,
    supervisor switches (the cart's only where they apply: see
    :class:`~ftsmc.experiment.scoring.RunScorer`'s ``has_cart``).

    ``swingup_time_s`` is the first instant after which ``|theta| < UPRIGHT_RAD`` (wrapped)
    holds until the end of the run (``inf`` if it never settles there); ``rail_margin_m`` is the
    soft rail limit minus the largest ``|x|`` (absent on an unlimited rail).
    """
    return record_scorer(result, env, ("theta", "theta_dot"), "force_n").cart_pole_summary()


def record_scorer(result: RunResult, env, state_keys: tuple[str, str], command: str
                  ) -> RunScorer:
    """A :class:`RunScorer` of the recorded ``result`` on ``env``'s rail (its guard's soft
    limit, its ``has_cart``), every row added: its ``summary`` is :func:`summarise`'s and its
    ``cart_pole_summary`` is :func:`cart_pole_summary`'s, for one pass over the rows."""
    guard = env.guard if isinstance(env, GuardedPlant) else None
    scorer = RunScorer(result.fields, tuple(state_keys), command,
                       soft_rail_limit_m=guard.soft_rail_limit_m if guard else math.inf,
                       has_cart=getattr(env, "has_cart", True))
    scorer.add(result.data)
    return scorer


def _progress_bar(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    # delay=1: the bar appears only for runs that take more than a second.
    return tqdm(total=total, unit="step", delay=1.0, mininterval=0.25, leave=False)
