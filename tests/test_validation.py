"""``ftsmc.validation.real``: the constraint it names in each refusal (built only when it
refuses), and the value it returns."""

from __future__ import annotations

import math
from fractions import Fraction

import pytest

from ftsmc.errors import ConfigError
from ftsmc.validation import positive, real


@pytest.mark.parametrize(("value", "kwargs", "message"), [
    ("5", {}, "x must satisfy x finite, a real number, got '5'"),
    (True, {"low": 0.0}, "x must satisfy 0 <= x, a real number, got True"),
    (10**400, {"high": 1.0}, "x must satisfy x <= 1, a real number, got 1000"),
    (math.nan, {"low": 0.0, "high": 2.0}, "x must satisfy 0 <= x <= 2, finite, got nan"),
    (math.inf, {}, "x must satisfy x finite, finite, got inf"),
    (-math.inf, {"low": 0.0, "allow_inf": True}, "x must satisfy 0 <= x (inf allowed), got -inf"),
    (0.0, {"low": 0.0, "low_open": True}, "x must satisfy 0 < x, got 0.0"),
    (3.0, {"high": 2.5, "high_open": True, "allow_inf": True},
     "x must satisfy x < 2.5 (inf allowed), got 3.0"),
])
def test_each_refusal_names_its_constraint(value, kwargs, message):
    """The whole message (the huge int's: its start, the value's repr is long)."""
    with pytest.raises(ConfigError) as info:
        real("plant.x", value, **kwargs)
    expected = message.replace("x must", "plant.x must", 1)
    if isinstance(value, int) and value > 10**300:
        assert str(info.value).startswith(expected)
    else:
        assert str(info.value) == expected


def test_a_value_within_its_bounds_comes_back_as_a_float():
    assert real("x", 2, low=0.0, high=2.0) == 2.0 and type(real("x", 2)) is float
    assert real("x", Fraction(1, 4), low=0.0) == 0.25
    assert real("x", math.inf, high=1.0, allow_inf=True) == math.inf
    assert positive("dt", 1e-3) == 1e-3
    with pytest.raises(ConfigError, match=r"dt must satisfy 0 < dt, got 0"):
        positive("dt", 0)
