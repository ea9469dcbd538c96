"""The scenario schema: one declaration checks every key and writes docs/scenarios.md; fuzzed
scenario trees and override strings either run or raise ConfigError naming a key, nothing else."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import ftsmc.envs
from ftsmc.disturbances import DISTURBANCES
from ftsmc.errors import ConfigError, RunStoppedError
from ftsmc.experiment import runner, scenarios, schema

ROOT = Path(__file__).resolve().parents[1]


def test_docs_scenarios_md_is_generated_from_the_schema():
    assert (ROOT / "docs" / "scenarios.md").read_text() == schema.markdown()


def test_every_option_of_every_simulated_plant_is_declared():
    for plant, fields in schema.PLANT_OPTIONS.items():
        assert set(fields) == set(ftsmc.envs.plant_options(plant)), plant
    assert set(schema.DISTURBANCE_OPTIONS) == set(DISTURBANCES)


def test_every_builtin_scenario_passes_the_schema():
    for name in scenarios.BUILTIN_SCENARIOS:
        schema.check_scenario(scenarios.load_scenario(name))


@pytest.mark.parametrize(("dotted", "value", "message"), [
    ("plant_options.pole_length_scale", 1e300, "0.1 <= pole_length_scale <= 10"),
    ("plant_options.theta_noise_std_rad", 1e300, "0 <= theta_noise_std_rad <= 1"),
    ("plant_options.actuator_time_constant_s", 1e300, "actuator_time_constant_s <= 1"),
    ("plant_options.cart_mass_scale", 1e-300, "0.1 <= cart_mass_scale"),
    ("plant_options.measurement_delay_steps", 1e13, "an integer"),
    ("plant_options.pole_counts_per_rev", 1.5, "an integer"),
    ("plant_options.scene", "no", "true or false"),
    ("plant_options.rail", ["finite"], "one of 'finite', 'unlimited'"),
    ("controller.law", ["remark3"], "one of"),
    ("reference.value", math.nan, "finite"),
    ("duration_s", [1], "a real number"),
    ("seed", 1.5, "an integer"),
    ("name", "../../x", "a file name"),
    ("state_keys", ["theta"], "a list of 2 names"),
    ("state_keys", ["x1", "x2"], "one of 'theta'"),
])
def test_bad_values_name_their_dotted_key(dotted, value, message):
    config = scenarios.apply_overrides(scenarios.load_scenario("balance"), [])
    node = config
    *parents, last = dotted.split(".")
    for p in parents:
        node = node.setdefault(p, {})
    node[last] = value
    with pytest.raises(ConfigError, match=None) as info:
        schema.check_scenario(config)
    assert str(info.value).startswith(dotted.split("[")[0]) and message in str(info.value)


def test_a_file_base_that_is_not_a_name_is_one_config_error(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('base = ["pendulum"]\n')
    with pytest.raises(ConfigError, match="base must satisfy one of"):
        scenarios.load_scenario(str(f))


# -- fuzzing ------------------------------------------------------------------------------------
#: Cases each fuzz test tries per run (docs/scenarios.md quotes it).
FUZZ_CASES = 200
_SHORT = 0.02  # [s] horizon of a fuzzed run: the property is "runs or refuses", not the result

_scalars = st.one_of(
    st.floats(-3.0, 3.0), st.integers(0, 5),  # in range for most keys: those cases run
    st.none(), st.booleans(), st.integers(-10**20, 10**20),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
    st.sampled_from(["inf", "nan", "none", "square", "noise", "remark3", "theta", "x1"]),
)
_values = st.recursive(_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=6)


def _key_paths():
    paths = [k for k in schema.SCENARIO]
    paths += [f"controller.{k}" for k in schema.CONTROLLER]
    paths += [f"gains.{k}" for k in list(schema.GAINS)[:8]]
    paths += [f"reference.{k}" for k in schema.REFERENCE]
    paths += [f"nominal.{k}" for k in schema.NOMINAL]
    for plant in ("vdp", "pendulum", "mujoco"):
        paths += [f"plant_options.{k}" for k in schema.PLANT_OPTIONS[plant]]
    return sorted(set(paths))


_KEY_PATHS = _key_paths()


def _run_or_refuse(config: dict) -> None:
    try:
        built = scenarios.build(config, duration_s=None)
    except ConfigError:
        return
    try:
        result = runner.run_closed_loop(
            built.env, built.controller, built.reference, state_keys=built.state_keys,
            duration_s=min(built.duration_s, _SHORT), nominal_model=built.nominal_model,
            keep_rows=False)
    except (ConfigError, RunStoppedError):
        return  # refused, or ran and was stopped by the guard (a NaN command never sent)
    assert result.summary["steps"] >= 1


@settings(max_examples=FUZZ_CASES, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(base=st.sampled_from(["vdp", "pendulum", "duffing", "pendulum-square", "balance"]),
       changes=st.lists(st.tuples(st.sampled_from(_KEY_PATHS), _values), max_size=3))
def test_fuzzed_scenario_trees_run_or_raise_config_error(base, changes):
    config = scenarios.load_scenario(base)
    config["duration_s"] = _SHORT
    for dotted, value in changes:
        node = config
        *parents, last = dotted.split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                break
        else:
            node[last] = value
    _run_or_refuse(config)


_raw = st.one_of(
    st.sampled_from(["0.3", "2.0", "0.01", "3", '"square"', '"remark3"', '"thm2"']),
    st.sampled_from(["1", "-1", "0", "1e300", "-1e300", "1e-300", "nan", "inf", "-inf", "[1]",
                     "[1, 2]", "[]", "{}", "true", "false", '"no"', '"abc"', "1.5", "5",
                     '{kind = "square", amplitude = "abc"}', '["square", "noise"]', "=", "",
                     '"../../x"', "10000000000000", "[[1]]"]),
    st.text(alphabet="0123456789.e-+[]{}\"=, abcinf", max_size=12),
)


@settings(max_examples=FUZZ_CASES, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(base=st.sampled_from(["vdp", "pendulum", "duffing", "balance"]),
       items=st.lists(st.tuples(st.sampled_from(_KEY_PATHS + ["nonsense", "gains", ""]), _raw),
                      min_size=1, max_size=3))
# a gain that makes the analytic pendulum overflow within one period's RK stages, where math.sin
# of an infinite angle raised instead of ending the run as a non-finite state
@example(base="pendulum", items=[("gains.c1", "1e300")])
def test_fuzzed_override_strings_run_or_raise_config_error(base, items):
    overrides = [f"{key}={raw}" for key, raw in items] + [f"duration_s={_SHORT}"]
    try:
        config = scenarios.apply_overrides(scenarios.load_scenario(base), overrides)
    except ConfigError:
        return
    _run_or_refuse(config)
