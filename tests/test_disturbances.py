"""The disturbance library against its closed forms."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ftsmc.disturbances import (
    Impulse,
    PaperPendulumDisturbance,
    PaperVdpDisturbance,
    Square,
    Step,
    Triangle,
    WhiteNoise,
    make_disturbance,
)
from ftsmc.errors import ConfigError


@given(st.floats(0, 3.999))
def test_triangle_is_the_papers_on_its_base_interval(t):
    expected = -0.5 * (t - 1) if t < 2 else 0.5 * (t - 3)
    assert Triangle()(t, 0, 0, 0) == pytest.approx(expected, abs=1e-12)


@given(st.floats(0, 1.999))
def test_square_is_the_papers_on_its_base_interval(t):
    assert Square()(t, 0, 0, 0) == (0.5 if t < 1 else -0.5)


@given(st.floats(0, 100), st.integers(1, 20))
def test_triangle_and_square_are_extended_periodically(t, k):
    assert Triangle()(t + 4 * k, 0, 0, 0) == pytest.approx(Triangle()(t, 0, 0, 0), abs=1e-9)
    tau = t % 2
    if min(abs(tau - 1), abs(tau - 2), tau) > 1e-6:  # away from the jumps
        assert Square()(t + 2 * k, 0, 0, 0) == Square()(t, 0, 0, 0)


def test_triangle_mean_is_zero_and_range_is_amplitude():
    t = np.linspace(0, 4, 40001)[:-1]
    d = np.array([Triangle()(v, 0, 0, 0) for v in t])
    assert abs(d.mean()) < 1e-4 and d.max() == pytest.approx(0.5) and d.min() == pytest.approx(
        -0.5, abs=1e-4)


def test_paper_disturbances_match_their_formulas():
    t, x1, u = 1.7, 0.4, 3.0
    assert PaperVdpDisturbance()(t, x1, 0, u) == pytest.approx(
        0.3 * math.sin(0.2 * math.pi * math.sqrt(t + 1)) + 0.2 * math.sin(0.1 * math.pi * t))
    assert PaperPendulumDisturbance()(t, x1, 0, u) == pytest.approx(
        0.3 * math.cos(x1) + 0.2 * math.cos(math.pi * t) + 0.1 * math.sin(1.5 * t) * u)


def test_step_and_impulse_integrals():
    assert Step(2.0, 1.0)(0.999, 0, 0, 0) == 0 and Step(2.0, 1.0)(1.0, 0, 0, 0) == 2.0
    dt = 1e-5
    t = np.arange(0, 2, dt)
    area = sum(Impulse(10.0, 1.0, 0.01)(v, 0, 0, 0) for v in t) * dt
    assert area == pytest.approx(0.1, rel=2e-3)


def test_white_noise_is_seeded_held_and_has_its_std():
    a, b, c = WhiteNoise(0.2, 0.001, 1), WhiteNoise(0.2, 0.001, 1), WhiteNoise(0.2, 0.001, 2)
    t = np.arange(0, 20, 0.001) + 0.0004
    va = np.array([a(v, 0, 0, 0) for v in t])
    assert np.array_equal(va, [b(v, 0, 0, 0) for v in t])
    assert not np.array_equal(va, [c(v, 0, 0, 0) for v in t])
    assert np.std(va) == pytest.approx(0.2, rel=0.03)  # 20,000 samples: 1 % standard error
    assert a(0.0101, 0, 0, 0) == a(0.0109, 0, 0, 0)  # held over its interval


def test_make_disturbance_sums_and_rejects_unknown():
    d = make_disturbance(["square", {"kind": "step", "amplitude": 1.0, "time_s": 0.0}])
    assert d(0.5, 0, 0, 0) == 1.5
    with pytest.raises(ConfigError, match="disturbance.kind must satisfy one of none"):
        make_disturbance("sawtooth")
    with pytest.raises(ConfigError, match="disturbance.period_s must satisfy"):
        Triangle(period_s=0)
