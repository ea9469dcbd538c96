"""A user's own controller class (ftsmc/user_controller.py) through run, scenario files,
sweep and the hardware backend, and each kind of bad class named in one line."""

from __future__ import annotations

import json
import math
import re
import tomllib
from pathlib import Path

import pytest

from ftsmc.cli import main as cli
from ftsmc.envs.emulator import EmulatorProcess
from ftsmc.errors import ConfigError
from ftsmc.experiment import run_closed_loop, scenarios
from ftsmc.experiment.tune import evaluate, load_tune_spec, tune

ROOT = Path(__file__).resolve().parents[1]
ENERGY_LQR = f"{ROOT}/examples/controllers/energy_lqr.py:EnergyLQR"
CONTROL_LQR = f"{ROOT}/examples/controllers/control_lqr.py:ControlLQR"
EXAMPLE_CALIBRATION = str(ROOT / "examples" / "calibration.toml")

# A file nobody in the project wrote: it records what the contract hands it.
RECORDER = '''
SEEN = []

class Recorder:
    def __init__(self, gain, dt, force_limit_n):
        self.gain, self.dt, self.force_limit_n = gain, dt, force_limit_n
        self.resets = 0

    def reset(self):
        self.resets += 1

    def step(self, t, obs):
        SEEN.append((t, obs._fields, tuple(obs)))
        return -self.gain * (obs[0] - obs.r)

class NoStep:
    def reset(self):
        pass

class ReturnsText:
    def reset(self):
        pass
    def step(self, t, obs):
        return "push"

class Raises:
    def reset(self):
        pass
    def step(self, t, obs):
        if t > 0.01:
            raise ZeroDivisionError("boom")
        return 0.0

class ReturnsNaN:
    def reset(self):
        pass
    def step(self, t, obs):
        return float("nan")
'''


@pytest.fixture
def user_file(tmp_path) -> Path:
    path = tmp_path / "my_law.py"
    path.write_text(RECORDER)
    return path


def build(name: str, *overrides: str, duration_s: float | None = None):
    config = scenarios.apply_overrides(scenarios.load_scenario(name), list(overrides))
    return scenarios.build(config, duration_s=duration_s)


def run(built):
    return run_closed_loop(built.env, built.controller, built.reference,
                           state_keys=built.state_keys, duration_s=built.duration_s,
                           nominal_model=built.nominal_model)


def test_energy_lqr_example_swings_up_the_mujoco_rig():
    result = run(build("swingup", f"controller.law={ENERGY_LQR!r}"))
    s = result.summary
    assert s["stop_reason"] == "duration reached" and s["upright_at_end"]
    assert s["swingup_time_s"] < 10.0
    assert s["max_abs_u"] <= 20.0 and s["max_abs_x_m"] < 0.45  # force limit, soft rail


def test_control_lqr_example_balances_from_the_cli(tmp_path):
    code = cli.main(["run", "balance", "--set", f"controller.law={CONTROL_LQR!r}",
                     "--out", str(tmp_path / "out"), "--no-progress"])
    assert code == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["controller"] == "ControlLQR" and summary["upright_at_end"]


def test_the_contract_hands_params_period_force_limit_and_named_obs(user_file):
    built = build("balance", f"controller.law='{user_file}:Recorder'",
                  "controller.params.gain=3.0", duration_s=0.01)
    user = built.controller.user
    assert (user.gain, user.dt, user.force_limit_n) == (3.0, 1e-3, 20.0)
    run(built)
    module_seen = type(user).__init__.__globals__["SEEN"]
    assert user.resets == 1 and len(module_seen) == 10
    t, fields, values = module_seen[0]
    assert fields == ("x", "x_dot", "theta", "theta_dot", "r", "r_dot", "r_ddot")
    assert t == 0.0 and values[2] == pytest.approx(0.1)  # the balance scenario's lean


def test_analytic_plants_name_their_own_states(user_file):
    built = build("vdp", f"controller.law='{user_file}:Recorder'", "controller.params.gain=2.0",
                  duration_s=0.005)
    user = built.controller.user
    assert user.force_limit_n == math.inf
    result = run(built)
    fields = type(user).__init__.__globals__["SEEN"][-1][1]
    assert fields == ("x1", "x2", "r", "r_dot", "r_ddot")
    # The command the loop logged is the user's -gain (x1 - r).
    row = result.data[0]
    cols = result.fields
    assert row[cols.index("u_raw")] == pytest.approx(-2.0 * (row[cols.index("x1")]
                                                             - row[cols.index("ref")]))


def test_a_scenario_file_takes_the_class_and_its_params(tmp_path, user_file):
    path = tmp_path / "mine.toml"
    path.write_text(f'base = "balance"\nduration_s = 0.01\n[controller]\nlaw = "{user_file}:'
                    'Recorder"\n[controller.params]\ngain = 7.5\n')
    built = scenarios.build(scenarios.load_scenario(str(path)))
    assert built.controller.user.gain == 7.5 and built.controller.name == "Recorder"


@pytest.mark.parametrize("law, message", [
    ("NoStep", "controller class NoStep must satisfy a step() method"),
    ("Missing", "a class named 'Missing'"),
])
def test_a_class_without_the_contract_is_refused_at_build(user_file, law, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        build("balance", f"controller.law='{user_file}:{law}'")


def test_unknown_params_and_a_bad_spec_are_config_errors(user_file, capsys):
    with pytest.raises(ConfigError, match="controller class Recorder must satisfy a "
                       "constructor taking the keywords"):
        build("balance", f"controller.law='{user_file}:Recorder'", "controller.params.gian=1")
    assert cli.main(["run", "balance", "--set", "controller.law='nowhere.py:X'",
                     "--no-progress"]) == cli.EXIT_USAGE
    assert "controller.law must satisfy an existing Python file" in capsys.readouterr().err


@pytest.mark.parametrize("law, message", [
    ("ReturnsText", "controller ReturnsText: step() must return a real number (the force in "
                    "N), got str 'push' at t = 0 s"),
    ("Raises", "controller Raises: step() raised ZeroDivisionError: boom at t = 0.011 s"),
    ("ReturnsNaN", "controller ReturnsNaN: step() must return a finite number, got nan"),
])
def test_a_class_that_breaks_the_contract_stops_the_run_with_exit_1(tmp_path, user_file,
                                                                     capsys, law, message):
    code = cli.main(["run", "balance", "--set", f"controller.law='{user_file}:{law}'",
                     "--duration", "0.05", "--out", str(tmp_path / "out"), "--no-progress"])
    assert code == 1
    err = capsys.readouterr().err
    assert message in err


def test_a_sweep_runs_a_user_class_on_the_process_pool_and_says_so(tmp_path, capsys):
    spec = tmp_path / "mine.toml"
    spec.write_text(f'scenario = "balance"\nseed = 1\nsamples = 4\nduration_s = 1.0\n'
                    f'batch_size = 2\n[controllers]\nmine = {{ "controller.law" = '
                    f'"{CONTROL_LQR}" }}\n[parameters]\n"plant_options.theta0" = '
                    '{ uniform = [-0.2, 0.2] }\n')
    code = cli.main(["sweep", str(spec), "--out", str(tmp_path / "sweep"), "--executor",
                     "process", "--workers", "2", "--no-plots", "--no-progress"])
    assert code == 0
    out = capsys.readouterr().out
    assert ("note: controller mine (ControlLQR) runs one by one on the executor's workers: it "
            "has no batch form (step_batch)") in out
    rows = [json.loads(line) for line in (tmp_path / "sweep" / "results.jsonl").open()]
    assert len(rows) == 4 and all(r["engine"] == "scalar" and not r["error"] for r in rows)
    # Each row is the single run its command line reproduces.
    single = run(build("balance", *rows[0]["overrides"], duration_s=1.0))
    assert single.summary["iae_e1"] == rows[0]["iae_e1"]


def hardware_run(tmp_path, law: str, duration_s: str = "0.5") -> tuple[int, list]:
    """``ftsmc run swingup --backend hardware`` with ``law`` against the lockstep emulator:
    the exit code and the frames the emulated device received."""
    with EmulatorProcess(tmp_path / "rig", lockstep=True) as emu:
        code = cli.main(["run", "swingup", "--backend", "hardware", "--port", emu.link,
                         "--arm", "--calibration", EXAMPLE_CALIBRATION, "--duration",
                         duration_s, "--set", f"controller.law={law!r}", "--set", "task=none",
                         "--watchdog-timeout", "0.2", "--link-timeout", "5",
                         "--out", str(tmp_path / "out"), "--no-progress"])
        frames = [(r["type"], r.get("command")) for r in emu.records() if r["ev"] == "rx"]
    return code, frames


def ends_disarmed(frames: list) -> bool:
    """The last force command is zero and a DISARM follows it."""
    last = max(i for i, f in enumerate(frames) if f[0] == "FORCE_COMMAND")
    return frames[last] == ("FORCE_COMMAND", 0) and ("DISARM", None) in frames[last:]


def test_the_hardware_backend_runs_a_user_class(tmp_path):
    code, frames = hardware_run(tmp_path, ENERGY_LQR)
    assert code == 0 and ends_disarmed(frames)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["controller"] == "EnergyLQR" and summary["stop_reason"] == "duration reached"
    # The swing-up pumps: nonzero force commands reached the device.
    assert sum(1 for f in frames if f[0] == "FORCE_COMMAND" and f[1]) > 100


def test_an_exception_in_step_on_hardware_stops_the_run_safely_with_exit_1(tmp_path,
                                                                          user_file, capsys):
    code, frames = hardware_run(tmp_path, f"{user_file}:Raises")
    assert code == 1
    assert "controller Raises: step() raised ZeroDivisionError: boom" in capsys.readouterr().err
    assert ends_disarmed(frames)


def test_tune_searches_the_user_class_params_and_writes_them_back(tmp_path):
    scenario = tmp_path / "mine.toml"
    scenario.write_text(f'base = "balance"\n[controller]\nlaw = "{CONTROL_LQR}"\n'
                        '[controller.params]\nq_x = 10.0\n')
    spec = load_tune_spec({
        "scenario": str(scenario), "seed": 3, "duration_s": 0.5, "train_samples": 2,
        "held_out_samples": 2,
        "parameters": {"plant_options.theta0": {"uniform": [-0.2, 0.2]}},
        "objective": {"iae_e1": 1.0, "failure": 50.0},
        "search": {"q_theta": [10.0, 1000.0], "r_force": [0.01, 1.0]},
        "optimizer": {"maxiter": 1, "popsize": 2}})
    assert spec.user_params == {"cart_mass_kg": 1.0, "pole_mass_kg": 0.1, "pole_length_m": 0.5,
                                "gravity_m_s2": 9.8, "q_x": 10.0, "q_theta": 100.0,
                                "r_force": 0.1}
    result = tune(spec, tmp_path / "tune", executor="serial", progress=False)
    assert result.base == {"q_theta": 100.0, "r_force": 0.1}
    for name, value in result.gains.items():
        lo, hi = spec.search[name]
        assert lo <= value <= hi
    assert evaluate(spec, result.gains, held_out=True) == result.held_out["tuned"]
    # The written scenario holds the tuned params; `ftsmc run` reproduces the nominal run.
    written = tomllib.loads(result.scenario_file.read_text())
    assert written["controller"]["params"] == {"q_x": 10.0, **result.gains}
    assert cli.main(["run", str(result.scenario_file), "--out", str(tmp_path / "run"),
                     "--no-progress"]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["iae_e1"] == result.nominal["iae_e1"]


def test_tune_refuses_a_search_key_the_class_does_not_take(tmp_path):
    scenario = tmp_path / "mine.toml"
    scenario.write_text(f'base = "balance"\n[controller]\nlaw = "{CONTROL_LQR}"\n')
    with pytest.raises(ConfigError, match=re.escape(f"search.kappa must satisfy a parameter of "
                                                    f"{CONTROL_LQR} (cart_mass_kg,")):
        load_tune_spec({"scenario": str(scenario), "search": {"kappa": [1.0, 2.0]}})
