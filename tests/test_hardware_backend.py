"""Scenario plant options -> hardware options (ftsmc/experiment/hardware_backend.py), and
``ftsmc run --backend hardware`` end to end against the device emulator."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from ftsmc.cli import main as cli
from ftsmc.envs.emulator import EmulatorProcess
from ftsmc.envs.hardware.options import HardwareOptions
from ftsmc.envs.mujoco_rig import MujocoCartPendulum
from ftsmc.errors import ConfigError
from ftsmc.experiment import scenarios
from ftsmc.experiment.hardware_backend import (
    hardware_plant_options,
    hardware_scenario,
    session_options,
)

EXAMPLE_CALIBRATION = str(Path(__file__).resolve().parents[1] / "examples" / "calibration.toml")


def options(name: str) -> dict:
    return scenarios.load_scenario(name)["plant_options"]


def test_swingup_maps_to_a_hanging_start():
    out = hardware_plant_options(options("swingup"), "/dev/ttyACM0", True, "rig.toml")
    # No force limit: the scenario leaves the rig's (20 N), which the adapter shares.
    assert out == {"port": "/dev/ttyACM0", "arm": True, "calibration": "rig.toml",
                   "initial": "hanging"}
    assert HardwareOptions.__dataclass_fields__["force_limit_n"].default == 20.0 \
        == MujocoCartPendulum().force_limit_n


@pytest.mark.parametrize("name", ["balance", "track"])
def test_lean_starts_map_to_an_upright_start(name):
    out = hardware_plant_options(options(name), "/dev/ttyACM0", False, None)
    assert out == {"port": "/dev/ttyACM0", "arm": False, "initial": "upright"}


def test_rig_restating_options_are_accepted_and_dropped():
    out = hardware_plant_options({"theta0": math.pi, "rail": "finite", "disturbance": "none",
                                  "cart_mass_scale": 1.0, "velocity_from_counts": True,
                                  "control_timestep_s": 2e-3, "soft_rail_limit_m": 0.4},
                                 "p", True, None)
    assert out == {"port": "p", "arm": True, "initial": "hanging", "control_timestep_s": 2e-3,
                   "soft_rail_limit_m": 0.4}


@pytest.mark.parametrize(("plant_options", "message"), [
    ({"theta0": 1.0}, r"plant_options.theta0 must satisfy pi \(hanging at rest, \+-0.05 rad\) "
                      r"or \|theta0\| <= 0.15 rad \(held upright\) on hardware"),
    ({"theta0": math.pi, "x0": 0.1}, r"plant_options.x0 must satisfy \|x0\| <= 0.005 m"),
    ({"rail": "unlimited"}, r"plant_options.rail must satisfy 'finite' on hardware .*, got "
                            r"'unlimited'"),
    ({"disturbance": "paper-pendulum"}, r"plant_options.disturbance must satisfy 'none'"),
    ({"theta_noise_std_rad": 0.002}, r"plant_options.theta_noise_std_rad must satisfy 0.0"),
    ({"cart_friction_n": 0.2}, r"plant_options.cart_friction_n must satisfy absent on "
                               r"hardware: friction is the rig's own, got 0.2"),
    ({"pole_counts_per_rev": 4096}, r"encoder resolutions come from the calibration"),
    ({"force_limit_n": math.inf}, r"plant_options.force_limit_n must satisfy a finite force "
                                  r"limit \[N\] on hardware, got inf"),
    ({"warp_drive": 1}, r"plant_options.warp_drive must satisfy an option the hardware "
                        r"backend knows, got 1"),
])
def test_what_a_rig_cannot_do_is_refused_by_name(plant_options, message):
    with pytest.raises(ConfigError, match=message):
        hardware_plant_options(plant_options, "/dev/ttyACM0", True, None)


def test_paper_track_cannot_run_on_a_rig():
    with pytest.raises(ConfigError, match=r"plant_options.theta0"):
        hardware_scenario(scenarios.load_scenario("paper-track"), "p", True, None)
    with pytest.raises(ConfigError, match=r"scenario.plant must satisfy a cart-pendulum rig "
                                          r"scenario"):
        hardware_scenario(scenarios.load_scenario("vdp"), "p", True, None)


def test_session_arguments_are_checked():
    with pytest.raises(ConfigError, match=r"--port must satisfy the rig's serial port"):
        hardware_plant_options({}, "", True, None)
    with pytest.raises(ConfigError, match=r"--arm must satisfy True or False, got 'yes'"):
        hardware_plant_options({}, "p", "yes", None)


def test_link_options_are_checked_and_passed_to_the_rig():
    session = session_options(0.2, 1.5, 10)
    assert session == {"watchdog_timeout_s": 0.2, "link_timeout_s": 1.5, "realtime_priority": 10}
    out = hardware_plant_options(options("swingup"), "p", True, None, session=session)
    assert {k: out[k] for k in session} == session
    scenario = {**options("swingup"), "watchdog_timeout_s": 0.3}
    assert hardware_plant_options(scenario, "p", True, None)["watchdog_timeout_s"] == 0.3
    with pytest.raises(ConfigError, match=r"--watchdog-timeout must satisfy 0 < --"
                                          r"watchdog-timeout <= 1, got 0"):
        session_options(watchdog_timeout_s=0)
    with pytest.raises(ConfigError, match=r"--realtime-priority must satisfy 0 <= --"
                                          r"realtime-priority <= 99, an integer, got 100"):
        session_options(realtime_priority=100)


def test_cli_rejects_a_bad_link_option_with_exit_2(capsys):
    code = cli.main(["run", "swingup", "--backend", "hardware", "--port", "/nonexistent",
                     "--link-timeout", "-1", "--no-progress"])
    assert code == cli.EXIT_USAGE
    assert "--link-timeout must satisfy 0 < --link-timeout <= 10, got -1.0" in \
        capsys.readouterr().err


def test_cli_refuses_hardware_flags_without_the_backend(capsys):
    assert cli.main(["run", "swingup", "--arm", "--no-progress"]) == cli.EXIT_USAGE
    assert "only with --backend hardware" in capsys.readouterr().err
    assert cli.main(["run", "swingup", "--backend", "hardware"]) == cli.EXIT_USAGE
    assert "--port must satisfy a serial port path" in capsys.readouterr().err


def test_ftsmc_run_on_the_emulated_rig(tmp_path, capsys):
    with EmulatorProcess(tmp_path / "rig", lockstep=True) as emu:
        code = cli.main(["run", "swingup", "--backend", "hardware", "--port", emu.link,
                         "--arm", "--calibration", EXAMPLE_CALIBRATION, "--duration", "0.5",
                         "--set", "task=none",  # half a second: no swing-up to judge
                         "--watchdog-timeout", "0.2", "--link-timeout", "5",
                         "--out", str(tmp_path / "out"), "--no-progress"])
        assert code == 0
    configure = [r for r in emu.records() if r.get("type") == "CONFIGURE"]
    assert configure and all(r["watchdog_us"] == 200_000 for r in configure)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["plant"] == "hardware" and summary["stop_reason"] == "duration reached"
    realtime = summary.get("realtime", summary)
    assert realtime["hw_cycles"] + realtime["hw_missed_cycles"] >= 500
    assert realtime["hw_faults"] == 0
    frames = [(r["type"], r.get("command")) for r in emu.records() if r["ev"] == "rx"]
    last = max(i for i, f in enumerate(frames) if f[0] == "FORCE_COMMAND")
    assert frames[last] == ("FORCE_COMMAND", 0) and ("DISARM", None) in frames[last:]
