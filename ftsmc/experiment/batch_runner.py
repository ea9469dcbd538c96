"""The closed loop of :mod:`ftsmc.experiment.runner`, for ``N`` MuJoCo runs at once.

:func:`run_batch` takes built scenarios (`scenarios.build`) whose plant is the
MuJoCo rig and whose controller is a plain FTSMC law (Theorems 2-4, Remark 3) or the swing-up
supervisor around one, steps them together (:class:`ftsmc.envs.batch_mujoco.BatchMujocoCartPendulum`
for the rigs, :class:`ftsmc.batch.BatchFTSMC` / :class:`ftsmc.batch.BatchSwingUp` for the
controllers) and scores each run with the runner's own summary, so a batch run's summary equals
the one :func:`ftsmc.experiment.runner.run_closed_loop` gives for the same scenario (to ~1e-12; the
tests pin 1e-9), except ``wall_s``, which is the batch's wall time shared out per run.

:func:`batch_key` says which scenarios can share a batch; :func:`run_many` groups any list of
built scenarios, runs the batchable groups together and the others one by one.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ftsmc.batch import BatchFTSMC, BatchSwingUp
from ftsmc.experiment import runner
from ftsmc.experiment.scenarios import BuiltScenario
from ftsmc.laws import FTSMCLaw, Remark3, Theorem2, Theorem3, Theorem4
from ftsmc.models import ReducedPendulumModel
from ftsmc.swingup import SwingUpSupervisor

__all__ = ["BatchOutcome", "batch_key", "run_batch", "run_many"]

_LAW_CLASSES = (Theorem2, Theorem3, Theorem4, Remark3)
_OBS = ("theta", "theta_dot", "x", "x_dot")


@dataclass
class BatchOutcome:
    """One run of a batch: its summary (as ``RunResult.summary``) or the error it ended with."""

    summary: dict[str, Any] = field(default_factory=dict)
    error: str | None = None
    result: runner.RunResult | None = None


def _law_of(controller) -> FTSMCLaw | None:
    law = controller.law if isinstance(controller, SwingUpSupervisor) else controller
    return law if type(law) in _LAW_CLASSES else None


def batch_key(built: BuiltScenario) -> tuple | None:
    """A key shared by the scenarios that can run in one batch, ``None`` if this one cannot
    (not the MuJoCo rig, not an FTSMC law or supervisor, other state keys)."""
    from ftsmc.envs.mujoco_rig import MujocoCartPendulum

    env, ctrl = built.env, built.controller
    if type(env) is not MujocoCartPendulum or tuple(built.state_keys) != ("theta", "theta_dot"):
        return None
    law = _law_of(ctrl)
    if law is None or not (isinstance(ctrl, SwingUpSupervisor) or ctrl is law):
        return None
    m = env.mj_model
    # The physics step is the model's own timestep (control period / substeps).
    return (type(ctrl).__name__, type(law).__name__, law.sdot_source, law.power_term, law.dt,
            env.control_timestep(), env.physics_substeps, m.nq, m.nv, m.na, m.nu)


def run_many(builts: Sequence[BuiltScenario], *, nthread: int = 0, keep_results: bool = False
             ) -> list[BatchOutcome]:
    """Run every scenario; those with equal :func:`batch_key` share a batch, the rest run
    through :func:`ftsmc.experiment.runner.run_closed_loop`. Outcomes are in the order given."""
    out: list[BatchOutcome | None] = [None] * len(builts)
    groups: dict[tuple, list[int]] = {}
    for i, b in enumerate(builts):
        key = batch_key(b)
        if key is None:
            out[i] = run_single(b, keep_result=keep_results)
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


def run_batch(builts: Sequence[BuiltScenario], *, nthread: int = 0,
              keep_results: bool = False, timing: dict | None = None, exact: bool = True
              ) -> list[BatchOutcome]:
    """Run scenarios that share one :func:`batch_key` as one batch.

    Parameters
    ----------
    builts : built scenarios, all with the same :func:`batch_key` (not ``None``).
    nthread : threads of the MuJoCo batch (0 = one per CPU).
    keep_results : also return each run's recorded :class:`~ftsmc.experiment.runner.RunResult`
        (the columns the summary needs: t, the observation, force_n, u_raw, the references,
        s, mode for the supervisor, and the acceleration columns).
    timing : a dict to fill with ``setup_s`` (batch construction and reset), ``loop_s`` (the
        stepping loop), ``score_s`` (summaries) [s] and ``env_steps`` (control periods run,
        summed over the runs).
    exact : bit-for-bit the scalar controllers (see :class:`ftsmc.batch.BatchFTSMC`);
        ``False`` uses numpy's faster elementary functions (equal within an ulp).
    """
    from ftsmc.envs.batch_mujoco import BatchMujocoCartPendulum

    builts = list(builts)
    if not builts:
        return []
    keys = {batch_key(b) for b in builts}
    if None in keys or len(keys) != 1:
        raise ValueError("run_batch needs scenarios with one batch key, got "
                         f"{sorted(map(str, keys))}")
    n = len(builts)
    wall0 = time.perf_counter()
    supervised = isinstance(builts[0].controller, SwingUpSupervisor)
    ctrl = BatchSwingUp([b.controller for b in builts], exact=exact) if supervised \
        else BatchFTSMC([b.controller for b in builts], exact=exact)
    benv = BatchMujocoCartPendulum([b.env for b in builts], nthread=nthread)
    dt = benv.dt
    n_steps = np.array([int(round(b.duration_s / dt)) for b in builts], dtype=np.int64)
    horizon = int(n_steps.max())

    # References: one table per distinct reference, sampled with its own scalar code.
    distinct: list = []
    ref_index = np.empty(n, dtype=np.int64)
    for i, b in enumerate(builts):
        for j, known in enumerate(distinct):
            if known is b.reference or known == b.reference:
                ref_index[i] = j
                break
        else:
            ref_index[i] = len(distinct)
            distinct.append(b.reference)
    tables = np.empty((len(distinct), 3, horizon))
    for j, reference in enumerate(distinct):
        tables[j] = np.array([reference.sample(k * dt) for k in range(horizon)]).T
    single_ref = len(distinct) == 1

    s_row = ctrl.internal_fields.index("s")
    cols = ("theta", "theta_dot", "x", "x_dot", "force_n", "u_raw", "s", "theta_ddot_engine") \
        + (("mode",) if supervised else ())
    col = {name: j for j, name in enumerate(cols)}
    mode_row = ctrl.internal_fields.index("mode") if supervised else -1
    rec = np.empty((len(cols), horizon, n))
    # Rows each run recorded; runs still going at the end of the loop recorded every step.
    lengths = np.full(n, -1, dtype=np.int64)
    limits = set(n_steps.tolist())
    obs = benv.reset()
    loop0 = time.perf_counter()
    k = -1
    for k in range(horizon):
        t = k * dt
        if single_ref:
            r, r_dot, r_ddot = tables[0, :, k]
        else:
            r, r_dot, r_ddot = tables[ref_index, :, k].T
        if supervised:
            u = ctrl.compute_cart_pole(t, obs["theta"], obs["theta_dot"], obs["x"], obs["x_dot"],
                                       r, r_dot, r_ddot)
        else:
            u = ctrl.compute(t, obs["theta"], obs["theta_dot"], r, r_dot, r_ddot)
        row = rec[:, k]
        for name in _OBS:
            row[col[name]] = obs[name]
        row[col["u_raw"]] = u
        internals = ctrl.internals()
        row[col["s"]] = internals[s_row]
        if supervised:
            row[col["mode"]] = internals[mode_row]
        before = benv.active
        obs = benv.step(u)
        row[col["force_n"]] = benv.applied_force_n
        row[col["theta_ddot_engine"]] = benv.theta_ddot
        if benv.changed:
            # A run that failed raised in the single env: its last row was never recorded.
            failed = before & ~benv.active & ~benv.last
            lengths[benv.last] = k + 1
            lengths[failed] = k
        if k + 1 in limits:
            done = benv.active & (n_steps == k + 1)
            lengths[done] = k + 1
            benv.deactivate(done)
        if not benv.active.any():
            break
    lengths[lengths < 0] = k + 1
    loop_end = time.perf_counter()
    wall = loop_end - wall0

    outcomes = []
    t_all = np.arange(horizon) * dt
    for i, b in enumerate(builts):
        if benv.error[i] is not None:
            outcomes.append(BatchOutcome(error=benv.error[i]))
            continue
        m = int(lengths[i])
        data = {c: rec[j, :m, i] for j, c in enumerate(cols)}
        t = t_all[:m]
        slot = 0 if single_ref else ref_index[i]
        f, b_gain = _nominal_f_b(b.nominal_model, data["theta"], data["theta_dot"], t)
        predicted = f + b_gain * data["force_n"]
        engine = data["theta_ddot_engine"]
        fields = ("t", *_OBS, "force_n", "u_raw", "ref", "ref_dot", "ref_ddot", "s",
                  *(("mode",) if supervised else ()), "theta_ddot_model", "theta_ddot_engine",
                  "lumped_disturbance")
        columns = [t, *(data[c] for c in _OBS), data["force_n"], data["u_raw"],
                   *tables[slot, :, :m], data["s"], *((data["mode"],) if supervised else ()),
                   predicted, engine, engine - predicted]
        result = runner.RunResult(fields, np.column_stack(columns), {}, benv.stop_reason[i])
        summary = runner.summarise(result, "force_n", wall / n, int(n_steps[i]),
                                   state_keys=tuple(b.state_keys))
        summary["guard"] = benv.guard_counters(i)
        summary.update(runner.cart_pole_summary(result, b.env))
        result.summary = summary
        outcomes.append(BatchOutcome(summary, None, result if keep_results else None))
    if timing is not None:
        timing.update(setup_s=loop0 - wall0, loop_s=loop_end - loop0,
                      score_s=time.perf_counter() - loop_end, env_steps=int(lengths.sum()))
    return outcomes



def _nominal_f_b(model, theta, theta_dot, t):
    """``f, b`` of the nominal model along a record, in the scalar ``f_b``'s arithmetic."""
    from ftsmc.batch import pendulum_f_b

    if type(model) is ReducedPendulumModel:
        return pendulum_f_b(model, theta, theta_dot)
    return model.f(theta, theta_dot, t), model.b(theta, theta_dot, t)
