"""The reduced pendulum's unrolled RK4 (``ReducedPendulumPlant._integrate``) against the base
class's generic loop: the same states, diagnostics and stop, bit for bit.

The reference is a subclass with its own ``_rhs`` (the very same equations, through
``ReducedPendulumModel.f_b``), which the unrolled path hands to the generic loop.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ftsmc.envs.analytic import ReducedPendulumPlant


class _GenericLoop(ReducedPendulumPlant):
    """The same plant integrated by the base class's list-based RK4 loop."""

    def _rhs(self, t, y, u):
        return super()._rhs(t, y, u)


def _trajectory(env, forces) -> tuple[list[tuple[float, ...]], list[dict], str | None]:
    ts = env.reset()
    states, diags = [tuple(float(v) for v in ts.observation.values())], []
    for u in forces:
        ts = env.step(float(u))
        states.append(tuple(float(v) for v in ts.observation.values()))
        diags.append(env.diagnostics())
        if ts.last():
            break
    return states, diags, env.stop_reason


def _same_bits(a, b) -> bool:
    return np.array_equal(np.asarray(a, dtype=np.float64).view(np.int64),
                          np.asarray(b, dtype=np.float64).view(np.int64))


DISTURBANCES = ["paper-pendulum", "none", {"kind": "noise", "std": 0.5, "seed": 3},
                [{"kind": "triangle", "amplitude": 1.0}, "paper-pendulum"]]


@given(theta0=st.floats(-3.0, 3.0), theta_dot0=st.floats(-5.0, 5.0),
       x_dot0=st.floats(-1.0, 1.0), substeps=st.integers(1, 4),
       disturbance=st.sampled_from(range(len(DISTURBANCES))),
       seed=st.integers(0, 2**16))
def test_unrolled_rk4_is_the_generic_loop_bit_for_bit(theta0, theta_dot0, x_dot0, substeps,
                                                      disturbance, seed):
    options = dict(theta0=theta0, theta_dot0=theta_dot0, x_dot0=x_dot0,
                   physics_substeps=substeps, disturbance=DISTURBANCES[disturbance],
                   duration_s=0.2, pole_mass_kg=0.13)
    forces = np.random.default_rng(seed).uniform(-30.0, 30.0, 200)
    fast = _trajectory(ReducedPendulumPlant(**options), forces)
    slow = _trajectory(_GenericLoop(**options), forces)
    assert _same_bits(fast[0], slow[0])
    assert [sorted(d) for d in fast[1]] == [sorted(d) for d in slow[1]]
    assert _same_bits([[d[k] for k in sorted(d)] for d in fast[1]],
                      [[d[k] for k in sorted(d)] for d in slow[1]])
    assert fast[2] == slow[2] == "duration reached"


def test_the_paper_run_is_unchanged_by_the_unrolled_loop():
    """The paper's 20 s run (``make("pendulum")``, Remark 3's law) through the runner: every
    logged row equal bit for bit."""
    from ftsmc.experiment.runner import run_closed_loop
    from ftsmc.factory import make_controller
    from ftsmc.gains import paper_gains
    from ftsmc.references import Sinusoid

    rows = []
    for plant in (ReducedPendulumPlant, _GenericLoop):
        env = plant(duration_s=20.0)
        law = make_controller("remark3", env.model, env, gains=paper_gains("pendulum"))
        result = run_closed_loop(env, law, Sinusoid(0.5, 1.0), state_keys=("theta", "theta_dot"),
                                 duration_s=20.0, progress=False)
        assert result.stop_reason == "duration reached"
        rows.append(np.asarray(result.data))
    assert rows[0].shape == (20000, rows[0].shape[1])
    assert _same_bits(rows[0], rows[1])


def test_a_diverging_stage_still_ends_the_run_as_non_finite():
    """An RK stage whose angle overflowed makes ``math.sin`` raise: the period is redone by the
    generic loop with the stage read as nan, and the run stops as a non-finite state, as
    before the loop was unrolled (the same states, bit for bit, nan included)."""
    options = dict(duration_s=1.0, theta_dot0=1e12, disturbance="none")
    fast = _trajectory(ReducedPendulumPlant(**options), np.zeros(1000))
    slow = _trajectory(_GenericLoop(**options), np.zeros(1000))
    assert fast[2] == slow[2] == "non-finite plant state"
    assert 2 < len(fast[0]) < 1000 and not all(map(math.isfinite, fast[0][-1]))
    assert _same_bits(fast[0], slow[0])
    env = ReducedPendulumPlant(**options)
    _trajectory(env, np.zeros(1000))
    with pytest.raises(Exception, match="non-finite plant state"):
        env.step(0.0)


def test_the_plant_takes_the_unrolled_loop_and_a_subclass_the_generic_one():
    """The unrolled loop never calls ``model.f_b`` (it inlines it); the generic loop calls it
    at each of RK4's four stages of every substep."""
    calls = []
    for plant in (ReducedPendulumPlant, _GenericLoop):
        env = plant(duration_s=1.0, physics_substeps=2)
        f_b = env.model.f_b
        count = [0]

        def counted(x1, x2, t, f_b=f_b, count=count):
            count[0] += 1
            return f_b(x1, x2, t)

        env.model.f_b = counted
        _trajectory(env, np.zeros(10))
        calls.append(count[0])
    assert calls == [0, 10 * 2 * 4]
