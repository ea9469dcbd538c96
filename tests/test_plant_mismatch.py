"""A controller, plant or calibration value that contradicts the plant it meets is never silent.

Against the real plants (MuJoCo rig, analytic Duffing plant) and the real emulator over a real
pty: a controller ``u_limit`` above the plant's force limit warns in one line naming both; a
supervisor or excitation rail brake beyond the rail, a Duffing ``input_gain`` of 0 and a
calibration of another device are refused with exit code 2, before anything runs.
"""

from __future__ import annotations

import warnings

import pytest

import ftsmc.envs
from ftsmc.cli import main as cli
from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.envs.hardware import CalibrationMismatchError, HandshakeError
from ftsmc.errors import ConfigError
from ftsmc.factory import ForceLimitAboveWarning, make_controller, plant_rail_m
from ftsmc.gains import paper_gains
from ftsmc.models import DuffingModel, ReducedPendulumModel


@pytest.fixture(scope="module")
def rig():
    plant = ftsmc.envs.make("mujoco")
    yield plant
    plant.close()


def _model():
    return ReducedPendulumModel()


def test_a_controller_limit_above_the_plants_warns_in_one_line_naming_both(rig):
    assert rig.guard.force_limit_n == 20.0
    with pytest.warns(ForceLimitAboveWarning) as caught:
        law = make_controller("remark3", _model(), rig, paper_gains("rig"), u_limit=1e6)
    assert law.u_limit == 1e6
    assert [str(w.message) for w in caught] == [
        "controller.u_limit = 1e+06 N is above the plant's force limit "
        "plant_options.force_limit_n = 20 N: the guard clamps every command above 20 N"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the plant's own limit, or a lower one: no warning
        gains = paper_gains("rig")
        assert make_controller("remark3", _model(), rig, gains).u_limit == 20.0
        assert make_controller("remark3", _model(), rig, gains, u_limit=15.0).u_limit == 15.0


def test_the_cli_prints_the_limit_warning_as_one_line(tmp_path, capsys):
    code = cli.main(["run", "swingup", "--set", "controller.u_limit=1e6", "--duration", "0.05",
                     "--set", "task=none", "--no-progress", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.splitlines()
    assert code == 0
    assert [e for e in err if "u_limit" in e] == [
        "ftsmc: ForceLimitAboveWarning: controller.u_limit = 1e+06 N is above the plant's force "
        "limit plant_options.force_limit_n = 20 N: the guard clamps every command above 20 N"]


@pytest.mark.parametrize(("law", "options", "name"), [
    ("supervisor", {"supervisor": {"rail_limit_m": 5.0}}, "controller.supervisor.rail_limit_m"),
    ("excite", {"rail_limit_m": 50.0}, "controller.rail_limit_m"),
])
def test_a_rail_brake_beyond_the_rail_is_refused(rig, law, options, name):
    assert plant_rail_m(rig) == 0.5
    with pytest.raises(ConfigError) as refused:
        make_controller(law, _model(), rig, paper_gains("rig"), **options)
    value = options.get("rail_limit_m", options.get("supervisor", {}).get("rail_limit_m"))
    assert str(refused.value) == (f"{name} must satisfy rail_limit_m <= the plant's rail half "
                                  f"travel 0.5 m, got {value!r}")
    # inside the rail it is built, and on a plant without a rail any brake position passes
    inside = {k: ({"rail_limit_m": 0.45} if k == "supervisor" else 0.45) for k in options}
    make_controller(law, _model(), rig, paper_gains("rig"), **inside)
    pendulum = ftsmc.envs.make("pendulum")  # an unlimited rail and no force limit
    assert plant_rail_m(pendulum) == float("inf")
    make_controller(law, _model(), pendulum, paper_gains("rig"), u_limit=20.0, **options)


@pytest.mark.parametrize(("key", "value"), [
    ("controller.supervisor.rail_limit_m", "5"), ("controller.rail_limit_m", "50")])
def test_the_cli_refuses_a_rail_brake_beyond_the_rail_with_exit_2(tmp_path, capsys, key, value):
    scenario = "swingup" if "supervisor" in key else "excite"
    code = cli.main(["run", scenario, "--set", f"{key}={value}", "--duration", "0.05",
                     "--no-progress", "--out", str(tmp_path / "o")])
    assert code == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"ftsmc: error: {key} must satisfy rail_limit_m <= the plant's rail half travel 0.5 m, "
        f"got {float(value)!r}"]
    assert not (tmp_path / "o").exists()


def test_a_duffing_input_gain_of_zero_is_refused(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"^duffing.input_gain must satisfy input_gain != 0 "):
        DuffingModel(input_gain=0.0)
    assert DuffingModel(input_gain=-0.5).f_b(0.0, 0.0, 0.0)[1] == -0.5
    code = cli.main(["run", "duffing", "--set", "plant_options.input_gain=0", "--no-progress",
                     "--out", str(tmp_path / "o")])
    assert code == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "ftsmc: error: plant_options.input_gain must satisfy input_gain != 0 (with 0 the input "
        "never reaches the plant), got 0.0"]
    assert not (tmp_path / "o").exists()


def _toml(tables: dict) -> str:
    lines = []
    for table, values in tables.items():
        lines.append(f"[{table}]")
        lines += [f"{k} = {v!r}" for k, v in values.items()]
    return "\n".join(lines) + "\n"


def test_a_calibration_of_another_device_at_connect_exits_2(tmp_path, capsys):
    emu = EmulatorProcess(tmp_path / "rig", EmulatorOptions(lockstep=True))
    emu.start()
    assert emu.options.pole_counts_per_rev == 4096
    try:
        for override, line in (
                ({"device__id": 0x1234}, "ftsmc: error: calibration.device.id: device_id "
                 "0x5eed0001 is not the calibrated rig 0x00001234"),
                ({"pole_encoder__counts_per_rev": 2048}, "ftsmc: error: "
                 "calibration.pole_encoder.counts_per_rev: pole encoder: device has 4096 "
                 "counts/rev, the calibration 2048")):
            cal = tmp_path / "cal.toml"
            cal.write_text(_toml(emu.options.calibration_dict(**override)))
            code = cli.main(["run", "swingup", "--backend", "hardware", "--arm", "--port",
                             emu.link, "--calibration", str(cal), "--duration", "0.05",
                             "--no-progress", "--out", str(tmp_path / "o")])
            err = capsys.readouterr().err.strip().splitlines()
            assert (code, err) == (2, [line])
            assert not (tmp_path / "o").exists()
    finally:
        emu.stop()
    assert issubclass(CalibrationMismatchError, HandshakeError)
    assert issubclass(CalibrationMismatchError, ConfigError)


def test_a_sweep_keeping_its_limit_against_drawn_plant_limits_does_not_warn_per_run(tmp_path,
                                                                                   capsys):
    """robustness.toml's controller keeps 20 N while the plant's limit is drawn from 16-24 N:
    a deliberate mismatch, recorded per run in results.csv, not a line per run."""
    spec = tmp_path / "limits.toml"
    spec.write_text('scenario = "swingup"\nseed = 12\nmode = "monte-carlo"\nsamples = 4\n'
                    'duration_s = 0.05\n[controllers]\nftsmc = { "controller.u_limit" = 20.0 }\n'
                    '[parameters]\n"plant_options.force_limit_n" = { uniform = [16.0, 17.0] }\n')
    assert cli.main(["sweep", str(spec), "--out", str(tmp_path / "sweep")]) == 0
    assert "u_limit" not in capsys.readouterr().err
    rows = (tmp_path / "sweep" / "results.csv").read_text().splitlines()
    assert len(rows) == 5 and "plant_options.force_limit_n" in rows[0]
