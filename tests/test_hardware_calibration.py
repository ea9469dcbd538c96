"""Rig calibration (envs/hardware/calibration.py): file format, validation, unit and force maps."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ftsmc.envs.hardware.calibration import REFERENCE_CALIBRATION, Calibration, load_calibration
from ftsmc.envs.hardware.protocol import MOTOR_COMMAND_MAX, ProtocolError, RejectReason
from ftsmc.errors import ConfigError
from ftsmc.models import CartPoleParameters

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "calibration.toml"


def tables(**changes):
    """The reference rig's tables with ``section__key=value`` changes (None deletes)."""
    data = {
        "pole_encoder": {"counts_per_rev": 4096, "reference_counts": 0, "reference_rad": "hanging"},
        "cart_encoder": {"counts_per_rev": 2048, "pulley_radius_m": 0.01},
        "motor": {"newtons_per_full_scale": 25.0, "max_force_n": 20.0},
        "limits": {"end_stop_m": 0.47, "soft_rail_limit_m": 0.45},
    }
    for dotted, value in changes.items():
        section, key = dotted.split("__")
        if value is None:
            data.setdefault(section, {}).pop(key, None)
        else:
            data.setdefault(section, {})[key] = value
    return data


def test_example_file_is_the_reference_rig():
    """The example is the reference rig, and names the emulator's device id: an armed run needs
    one (the reference calibration of a shadow run names none)."""
    named = dataclasses.replace(REFERENCE_CALIBRATION, device_id=0x5EED0001)
    assert REFERENCE_CALIBRATION.device_id is None
    assert Calibration.from_toml(EXAMPLE) == load_calibration(str(EXAMPLE)) == named
    assert load_calibration(None) == REFERENCE_CALIBRATION


def test_counts_to_units_follow_the_references():
    cal = REFERENCE_CALIBRATION
    assert cal.theta_from_counts(0) == math.pi  # hanging at power-up
    assert cal.theta_from_counts(-2048) == pytest.approx(0.0, abs=1e-15)  # half a turn: upright
    assert cal.theta_from_counts(4096) == pytest.approx(3 * math.pi)  # not wrapped
    # one pulley revolution moves the cart by its circumference
    assert cal.x_from_counts(2048) == pytest.approx(2 * math.pi * 0.01, rel=1e-12)
    shifted = Calibration.from_dict(tables(cart_encoder__reference_counts=100,
                                           cart_encoder__reference_m=0.2,
                                           pole_encoder__reference_rad=0.5))
    assert shifted.x_from_counts(100) == 0.2 and shifted.theta_from_counts(0) == 0.5


def test_linear_scale_instead_of_pulley():
    cal = Calibration.from_dict(tables(cart_encoder__counts_per_rev=None,
                                       cart_encoder__pulley_radius_m=None,
                                       cart_encoder__counts_per_m=50_000.0))
    assert cal.cart_counts_per_rev == 0  # nothing for the device to check
    assert cal.x_from_counts(50_000) == pytest.approx(1.0)


def test_force_map_end_points_and_limit():
    cal = REFERENCE_CALIBRATION
    assert cal.motor_command(25.0) == MOTOR_COMMAND_MAX
    assert cal.motor_command(-25.0) == -MOTOR_COMMAND_MAX
    assert cal.motor_command(0.0) == 0
    assert cal.command_limit(20.0) == 26214  # round(0.8 * 32767)
    assert cal.command_limit(10.0) == 13107


@given(st.floats(-20.0, 20.0))
def test_force_round_trip_within_half_a_step(force):
    cal = REFERENCE_CALIBRATION
    back = cal.force_from_command(cal.motor_command(force))
    assert abs(back - force) <= 0.5 * cal.newtons_per_full_scale / MOTOR_COMMAND_MAX + 1e-12


@given(st.floats(-20.0, 20.0).filter(lambda f: f != 0.0))
def test_deadband_is_compensated_and_inverted(force):
    cal = Calibration.from_dict(tables(motor__deadband_fraction=0.1))
    command = cal.motor_command(force)
    assert abs(command) >= round(0.1 * MOTOR_COMMAND_MAX)  # never inside the dead band
    assert math.copysign(1, command) == math.copysign(1, force)
    assert abs(cal.force_from_command(command) - force) <= 25.0 / MOTOR_COMMAND_MAX
    assert cal.force_from_command(round(0.05 * MOTOR_COMMAND_MAX)) == 0.0


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_force_has_no_motor_command(value):
    with pytest.raises(ProtocolError) as info:
        REFERENCE_CALIBRATION.motor_command(value)
    assert info.value.reason is RejectReason.NON_FINITE


def test_force_beyond_full_scale_has_no_motor_command():
    with pytest.raises(ProtocolError) as info:
        REFERENCE_CALIBRATION.motor_command(25.01)
    assert info.value.reason is RejectReason.OUT_OF_RANGE


def test_command_limit_refuses_a_force_above_the_rating():
    with pytest.raises(ConfigError, match=r"force_limit_n must satisfy 0 < force_limit_n <= "
                                          r"calibration.motor.max_force_n = 20 N, got 21.0"):
        REFERENCE_CALIBRATION.command_limit(21.0)


@pytest.mark.parametrize(("changes", "message"), [
    ({"pole_encoder__counts_per_rev": 0},
     r"calibration.pole_encoder.counts_per_rev must satisfy 4 <= counts_per_rev <= "
     r"2147483647, an integer, got 0"),
    ({"pole_encoder__counts_per_rev": None},
     r"calibration.pole_encoder.counts_per_rev must satisfy present \(required\), got None"),
    ({"pole_encoder__reference_rad": "sideways"},
     r"calibration.pole_encoder.reference_rad must satisfy a number \[rad\] or one of "
     r"'hanging', 'upright', got 'sideways'"),
    ({"cart_encoder__counts_per_m": 1000.0},
     r"calibration.cart_encoder.pulley_radius_m must satisfy absent when counts_per_m is given"),
    ({"cart_encoder__pulley_radius_m": -0.01},
     r"calibration.cart_encoder.pulley_radius_m must satisfy 0 < pulley_radius_m, got -0.01"),
    ({"motor__max_force_n": 30.0},
     r"calibration.motor.max_force_n must satisfy max_force_n <= newtons_per_full_scale = 25 "
     r"N, got 30.0"),
    ({"motor__deadband_fraction": 0.5},
     r"calibration.motor.deadband_fraction must satisfy 0 <= deadband_fraction < 0.5, got 0.5"),
    ({"limits__soft_rail_limit_m": 0.47},
     r"calibration.limits.soft_rail_limit_m must satisfy soft_rail_limit_m < end_stop_m = "
     r"0.47 m, got 0.47"),
    ({"motor__newtons_per_full_scale": math.nan},
     r"calibration.motor.newtons_per_full_scale must satisfy 0 < newtons_per_full_scale, "
     r"finite, got nan"),
    ({"motor__torque": 1.0},
     r"calibration.motor.torque must satisfy a key in \['newtons_per_full_scale', "
     r"'deadband_fraction', 'max_force_n'\], got 1.0"),
    ({"device__id": -1},
     r"calibration.device.id must satisfy 0 <= id <= 4294967295, an integer, got -1"),
])
def test_invalid_calibration_names_parameter_constraint_and_value(changes, message):
    with pytest.raises(ConfigError, match=message):
        Calibration.from_dict(tables(**changes))


def test_unknown_section_is_refused():
    with pytest.raises(ConfigError, match=r"calibration.wiring must satisfy a section in"):
        Calibration.from_dict({**tables(), "wiring": {}})


def test_bad_file_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match=r"calibration must satisfy an existing TOML file"):
        Calibration.from_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[motor\n")
    with pytest.raises(ConfigError, match=r"calibration file .*bad.toml must satisfy valid TOML"):
        Calibration.from_toml(bad)
    typo = tmp_path / "typo.toml"
    typo.write_text(EXAMPLE.read_text().replace("max_force_n", "max_forse_n"))
    with pytest.raises(ConfigError, match=r"calibration \(typo.toml\).motor.max_forse_n"):
        Calibration.from_toml(typo)


def test_model_table_gives_the_nominal_parameters():
    cal = Calibration.from_dict(tables(model__cart_mass_kg=1.2, model__pole_length_m=0.6))
    assert cal.model == CartPoleParameters(cart_mass_kg=1.2, pole_length_m=0.6)
    with pytest.raises(ConfigError, match=r"calibration.model must satisfy valid "
                                          r"CartPoleParameters fields"):
        Calibration.from_dict(tables(model__cart_mass_kg=-1.0))
