"""The batch's disturbances (:class:`ftsmc.envs.vector_disturbance.VectorDisturbance`): every
rig's value bit for bit its own scalar disturbance's, with the time-only classes evaluated as
arrays (one group of rigs per class) at one time and at each rig's own."""

from __future__ import annotations

import numpy as np
import pytest

from ftsmc import disturbances as dist
from ftsmc.envs.vector_disturbance import VectorDisturbance

N_RIGS = 210


def _drawn(rng) -> list:
    """A box's draws: each rig its own family and amplitude (as the robustness boxes draw),
    some shared objects, the zero one and a state-dependent one among them."""
    out = []
    shared = dist.Square(amplitude=0.4, period_s=1.5)
    for i in range(N_RIGS):
        a = float(rng.uniform(0.0, 1.0))
        kind = i % 8
        if kind == 0:
            out.append(dist.Square(amplitude=a, period_s=float(rng.uniform(0.3, 4.0))))
        elif kind == 1:
            out.append(dist.Triangle(amplitude=a, period_s=float(rng.uniform(0.3, 4.0))))
        elif kind == 2:
            out.append(dist.Step(amplitude=a, time_s=float(rng.uniform(0.0, 3.0))))
        elif kind == 3:
            out.append(dist.Impulse(amplitude=a, time_s=float(rng.uniform(0.0, 3.0)),
                                    width_s=float(rng.uniform(0.001, 0.2))))
        elif kind == 4:
            out.append(dist.WhiteNoise(std=a, hold_s=float(rng.choice([0.001, 0.0013])),
                                       seed=i))
        elif kind == 5:
            out.append(dist.NoDisturbance())
        elif kind == 6:
            out.append(dist.PaperPendulumDisturbance())
        else:
            out.append(shared)
    return out


def _scalar(ds, t, x1, x2, u) -> np.ndarray:
    return np.array([d(float(ti), float(a), float(b), float(c))
                     for d, ti, a, b, c in zip(ds, np.broadcast_to(t, x1.shape), x1, x2, u,
                                               strict=True)])


def _times() -> np.ndarray:
    """1 kHz over 9 s (past a white-noise block of 4,096 samples), and the edges of the steps,
    pulses and periods."""
    return np.concatenate([np.arange(9000) * 0.001, [0.0, 1.0, 1.5, 2.0, 3.0, 4.096, 4.0]])


def test_time_only_classes_are_one_array_each_and_equal_the_scalar_calls_bit_for_bit():
    rng = np.random.default_rng(31)
    ds = _drawn(rng)
    vector = VectorDisturbance(ds)
    # five time-only classes as arrays (the shared square among its class's); what is left:
    # the zero one and the pendulum's
    assert sorted(type(f).__name__ for f in vector._families) == [
        "_Impulse", "_Square", "_Step", "_Triangle", "_WhiteNoise"]
    assert sorted(type(g[0]).__name__ for g in vector._groups) == [
        "NoDisturbance", "PaperPendulumDisturbance"]
    x1, x2, u = (rng.normal(size=N_RIGS) for _ in range(3))
    differing = 0
    for t in _times().tolist():
        got = vector(t, x1, x2, u)
        want = _scalar(ds, t, x1, x2, u)
        differing += int(np.count_nonzero(got.view(np.int64) != want.view(np.int64)))
    assert differing == 0


@pytest.mark.parametrize("seed", [32, 33])
def test_each_rig_at_its_own_time_equals_the_scalar_calls_bit_for_bit(seed):
    """The vector env's path: every rig on its own clock (restarted at different steps)."""
    rng = np.random.default_rng(seed)
    ds = _drawn(rng)
    vector = VectorDisturbance(ds)
    x1, x2, u = (rng.normal(size=N_RIGS) for _ in range(3))
    offsets = rng.integers(0, 3000, N_RIGS) * 0.001
    differing = 0
    for t in _times()[::7].tolist():
        own = np.maximum(t - offsets, 0.0)
        got = vector(own, x1, x2, u)
        want = _scalar(ds, own, x1, x2, u)
        differing += int(np.count_nonzero(got.view(np.int64) != want.view(np.int64)))
    assert differing == 0


def test_values_computed_ahead_are_the_calls_values_bit_for_bit_and_a_miss_computes_them():
    """:meth:`VectorDisturbance.prefetch`: the square, triangle, step, impulse and white-noise
    classes at many times in one call each (past a white-noise block of 4,096 samples); a call
    at one of those times reads its row (the state-dependent ones are still evaluated per
    call), a call at another time computes."""
    rng = np.random.default_rng(7)
    ds = _drawn(rng)
    ahead, plain = VectorDisturbance(ds), VectorDisturbance(ds)
    assert ahead.prefetches
    dt, h = 0.001, 0.0005
    periods = np.arange(0, 5000)
    t0 = periods * dt
    ahead.prefetch(np.stack([t0 + i * h for i in range(2)], axis=1).ravel())
    assert not ahead._untabled  # white noise too
    x1, x2, u = rng.normal(size=(3, N_RIGS))
    for k in list(range(0, 5000, 7)) + list(range(4090, 4100)) + [6000]:  # 6000: not ahead
        for i in range(2):
            t = k * dt + i * h
            got = ahead(t, x1, x2, u)
            want = plain(t, x1, x2, u)
            assert np.array_equal(got.view(np.int64), want.view(np.int64)), (k, i)
            assert np.array_equal(got, _scalar(ds, t, x1, x2, u))
    # nothing of a time-only class is computed ahead where there is none
    assert not VectorDisturbance([dist.PaperPendulumDisturbance()] * 4).prefetches
