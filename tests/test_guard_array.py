"""The guard on arrays (ftsmc.envs.safety.GuardArray) against N scalar guards
(SafetyGuard.filter)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ftsmc.envs.safety import GuardArray, SafetyGuard, UnsafeCommandError

GUARDS = [
    dict(force_limit_n=20.0),
    dict(force_limit_n=5.0, rate_limit_n_per_s=2000.0, soft_rail_limit_m=0.3),
    dict(force_limit_n=math.inf, nonfinite="stop", soft_rail_limit_m=0.2),
    dict(force_limit_n=10.0, rate_limit_n_per_s=500.0, nonfinite="stop"),
]

#: No finite limit at all: the array guard's quick test is then "every value finite" by a sum,
#: which huge finite values overflow (and must still pass) and nan, inf and -inf fail.
UNLIMITED = [
    dict(force_limit_n=math.inf),
    dict(force_limit_n=math.inf, nonfinite="stop"),
    dict(force_limit_n=math.inf, nonfinite="stop"),
    dict(force_limit_n=math.inf),
]

commands = st.one_of(st.floats(-60.0, 60.0), st.sampled_from([math.nan, math.inf, -math.inf]))
edges = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0, -0.0])
unlimited_commands = st.one_of(st.floats(-60.0, 60.0), edges)
positions = st.one_of(st.floats(-0.4, 0.4), edges)


def _steps(command_values, position_values):
    return st.lists(st.tuples(st.lists(command_values, min_size=4, max_size=4),
                              st.lists(position_values, min_size=4, max_size=4)),
                    min_size=1, max_size=30)


@settings(max_examples=60, deadline=None)
@given(_steps(commands, st.floats(-0.4, 0.4)))
def test_guard_array_does_what_each_scalar_guard_does(steps):
    _check_against_scalar_guards(GUARDS, steps)


@settings(max_examples=60, deadline=None)
@given(_steps(unlimited_commands, positions))
def test_unlimited_guards_pass_huge_values_and_catch_non_finite_ones_as_the_scalar_guard(steps):
    _check_against_scalar_guards(UNLIMITED, steps)


def _check_against_scalar_guards(configs, steps):
    scalars = [SafetyGuard(control_timestep_s=1e-3, **g) for g in configs]
    array = GuardArray(scalars)
    n = len(configs)
    active = np.ones(n, dtype=bool)
    for u, x in steps:
        force, stopped, reasons = array.filter(np.array(u), np.array(x), active)
        for i, guard in enumerate(scalars):
            if not active[i]:
                continue
            try:
                expected, stop = guard.filter(u[i], x[i])
            except UnsafeCommandError as exc:
                assert i in reasons and reasons[i] == str(exc)
                assert stopped is None or not stopped[i]
                active[i] = False  # the run ends with the error
                continue
            assert force[i] == expected, (i, u[i], x[i])
            if stop is not None:
                assert stopped[i] and reasons[i] == stop
                active[i] = False  # the run ends with the stop
            else:
                assert stopped is None or not stopped[i]
                assert i not in reasons
        for key in ("nonfinite", "clamped", "rate_limited", "soft_limit_stops"):
            np.testing.assert_array_equal(array.counters[key],
                                          [g.counters[key] for g in scalars], err_msg=key)
        assert np.isfinite(force).all()
