"""An override's value: the decimal fast path converts exactly as tomllib does."""

import math
import random
import tomllib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ftsmc.experiment.scenarios import _parse_value


def _toml(raw: str):
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a):
        return math.isnan(b)
    return type(a) is type(b) and a == b and (not isinstance(a, float)
                                              or math.copysign(1, a) == math.copysign(1, b))


EDGES = ["0", "-0", "+0", "7", "-12", "+3", "007", "0.0", "-0.0", "1.5", ".5", "5.", "1e3",
         "1E-3", "-2.5e+10", "1e400", "-1e400", "1e-400", "0e0", "1_000", "1.0_0", "inf", "nan",
         "-inf", "true", "false", '"x"', "square", "[1, 2]", "{ a = 1 }", "0x1F", "1.e3",
         "01.5", "1e", "-", "", "9" * 40, "1.7976931348623157e308", "5e-324"]


@pytest.mark.parametrize("raw", EDGES)
def test_each_edge_parses_as_tomllib_parses_it(raw):
    assert _same(_parse_value(raw), _toml(raw)), raw


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_a_drawn_floats_repr_parses_to_the_same_float(value):
    raw = repr(value)
    assert _same(_parse_value(raw), _toml(raw))
    assert _parse_value(raw) == value


def test_random_decimal_strings_agree_with_tomllib():
    rng = random.Random(5)
    for _ in range(3000):
        raw = "".join(rng.choice("0123456789.eE+-") for _ in range(rng.randint(1, 8)))
        assert _same(_parse_value(raw), _toml(raw)), raw


@given(st.one_of(st.floats(), st.integers(), st.text(), st.booleans(), st.none()))
def test_a_results_cell_is_the_tables_old_rule(value):
    """results.csv's cells: the exact-type fast path writes what the general rule writes."""
    from ftsmc.experiment.sweep.spec import toml_value
    from ftsmc.experiment.sweep.tables import _cell

    if value is None:
        expected = ""
    elif isinstance(value, bool):
        expected = "true" if value else "false"
    elif isinstance(value, float):
        expected = toml_value(value)
    else:
        expected = str(value)
    assert _cell(value) == expected
