"""Gymnasium throughput: the native vector env on the batch engine against ``SyncVectorEnv``.

Both step the same task (``ftsmc/CartPoleSwingup-v1``, optionally at another ``control_hz``)
with the same random unit actions, in this process, alternately, so the ratio holds on a busy
machine. Env steps are counted as Gymnasium's ``benchmark_vector_step`` counts them under
``NEXT_STEP`` autoreset: a sub-env's reset step is not an env step.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Sequence

import gymnasium
import numpy as np

import ftsmc.envs.gym_env as gym_env

__all__ = ["gym_vector_throughput"]


def _steps_per_s(env, actions: np.ndarray, min_s: float) -> tuple[float, float]:
    """Env steps per second of ``env`` over at least ``min_s`` seconds of ``actions``, and the
    share of that wall time spent in MuJoCo's batched step (``nan`` for an env without the
    batch engine)."""
    env.reset(seed=0)
    previous = np.zeros(env.num_envs, dtype=bool)
    steps, k = 0, 0
    start = time.perf_counter()
    while True:
        _, _, terminated, truncated, _ = env.step(actions[k % len(actions)])
        steps += env.num_envs - int(previous.sum())
        previous = terminated | truncated
        k += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_s:
            batch = getattr(env, "batch", None)
            share = batch.physics_time_s / elapsed if batch is not None else math.nan
            return steps / elapsed, share


def gym_vector_throughput(n_envs: Sequence[int] = (64, 256),
                          control_hz: Sequence[float] = (50.0,), rounds: int = 3,
                          min_s: float = 1.0, nthread: int | None = None) -> list[dict]:
    """One row per ``(N, control_hz)``: the median env-steps/s of the native vector env and of
    ``SyncVectorEnv`` over ``rounds`` alternating runs of ``min_s`` seconds each, their ratio,
    the median share of the native env's wall time inside MuJoCo's batched step, and the ratio
    the native env would reach with that share at 100 % (its Python overhead cut to nothing)."""
    rows = []
    for hz in control_hz:
        for n in n_envs:
            kwargs = {"control_hz": float(hz)}
            native = gymnasium.make_vec(gym_env.SWINGUP_ID, num_envs=n,
                                        vectorization_mode="vector_entry_point",
                                        nthread=nthread, **kwargs)
            sync = gymnasium.make_vec(gym_env.SWINGUP_ID, num_envs=n,
                                      vectorization_mode="sync", **kwargs)
            rng = np.random.default_rng(0)
            # Small pushes: episodes last (most carts stay on the rail), as a learner's do.
            actions = rng.uniform(-0.3, 0.3, size=(64, n, 1))
            ours, shares, theirs = [], [], []
            for _ in range(rounds):
                rate, share = _steps_per_s(native, actions, min_s)
                ours.append(rate)
                shares.append(share)
                theirs.append(_steps_per_s(sync, actions, min_s)[0])
            native.close()
            sync.close()
            a, b = statistics.median(ours), statistics.median(theirs)
            physics = statistics.median(shares)
            # With no Python around MuJoCo at all the native env would run at a / physics:
            # the most any cut of its per-step overhead can reach.
            rows.append({"n_envs": n, "control_hz": float(hz), "native_steps_per_s": a,
                         "sync_steps_per_s": b, "ratio": a / b, "physics_share": physics,
                         "physics_bound_ratio": a / physics / b})
    return rows
