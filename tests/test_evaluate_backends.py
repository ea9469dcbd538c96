"""``ftsmc evaluate --backend gym`` and ``--backend hardware``: a user class drives the
Gymnasium task at its own rate and its episode is the run of the same plant, and a hardware
card is recounted from armed runs against the lockstep emulator on a pseudo-terminal, a class
that raises stopping its run safely (exit 1, the card still written)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ftsmc.cli import main as cli
from ftsmc.envs.emulator import EmulatorProcess
from ftsmc.experiment import run_closed_loop, scenarios
from ftsmc.experiment.evaluate_gym import action_scale, gym_controller, gym_episode, make_env
from ftsmc.experiment.evaluate_hardware import hardware_success
from ftsmc.experiment.sweep import evaluate_success, load_spec, wilson_interval
from ftsmc.reports.scorecard_backends import gym_markdown, hardware_markdown

ROOT = Path(__file__).resolve().parents[1]
ENERGY_LQR = f"{ROOT}/examples/controllers/energy_lqr.py:EnergyLQR"
EXAMPLE_CALIBRATION = str(ROOT / "examples" / "calibration.toml")

# A class nobody in the project wrote: it writes down what the contract handed it.
RECORDER = '''
import json

class Recorder:
    def __init__(self, dt, force_limit_n):
        self.dt, self.force_limit_n, self.steps = dt, force_limit_n, 0
        self.fields = None

    def reset(self):
        self.steps = 0

    def step(self, t, obs):
        self.steps += 1
        self.fields = obs._fields
        with open(PATH, "w") as f:
            json.dump({"dt": self.dt, "force_limit_n": self.force_limit_n,
                       "fields": self.fields, "steps": self.steps}, f)
        return -20.0 * obs.x_dot

class Raises:
    def reset(self):
        pass

    def step(self, t, obs):
        if t > 0.01:
            raise ZeroDivisionError("boom")
        return 0.0
'''


@pytest.fixture
def user_file(tmp_path) -> Path:
    path = tmp_path / "mine.py"
    path.write_text(f"PATH = {str(tmp_path / 'seen.json')!r}\n" + RECORDER)
    return path


def test_a_user_class_drives_the_gymnasium_task_at_its_rate(tmp_path, user_file):
    code = cli.main(["evaluate", f"{user_file}:Recorder", "--backend", "gym", "--episodes",
                     "1", "--baselines", "", "--out", str(tmp_path / "card")])
    assert code == 0
    seen = json.loads((tmp_path / "seen.json").read_text())
    # v1: one action per 20 ms for 10 s, the 20 N limit, the named raw state.
    assert (seen["dt"], seen["force_limit_n"], seen["steps"]) == (0.02, 20.0, 500)
    assert seen["fields"] == ["x", "x_dot", "theta", "theta_dot", "r", "r_dot", "r_ddot"]
    card = json.loads((tmp_path / "card" / "gym_card.json").read_text())
    block = card["controllers"]["Recorder"]
    assert block["episodes"][0]["steps"] == 500
    assert (tmp_path / "card" / "gym_card.md").read_text() == gym_markdown(card)


def test_a_gym_episode_is_the_run_of_the_same_controller_on_the_same_plant():
    env = make_env("ftsmc/CartPoleSwingup-v1")
    controller, reference = gym_controller({"controller.law": ENERGY_LQR}, env)
    episode = gym_episode(env, controller, reference, 0, action_scale(env), record=True)
    env.close()
    config = scenarios.apply_overrides(scenarios.load_scenario("swingup"), [
        f"controller.law={ENERGY_LQR!r}", "plant_options.control_timestep_s=0.02",
        "plant_options.physics_substeps=20"])
    built = scenarios.build(config, duration_s=10.0, seed=0)
    res = run_closed_loop(built.env, built.controller, built.reference,
                          state_keys=built.state_keys, duration_s=10.0,
                          nominal_model=built.nominal_model)
    theta, force = res.data[:, res.fields.index("theta")], res.data[:, res.fields.index(
        "force_n")]
    # The runner logs the state before each step, the episode the state after it. The
    # normalised action (u / 20 N, times 20 N in the env) rounds in the last bit.
    np.testing.assert_allclose(np.array(episode["theta"][:-1]), theta[1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array(episode["force_n"]), force, rtol=0, atol=1e-12)
    assert episode["success"] and episode["swingup_time_s"] == res.summary["swingup_time_s"]


def test_the_gym_card_is_recounted_from_its_episodes(tmp_path):
    code = cli.main(["evaluate", ENERGY_LQR, "--backend", "gym", "--episodes", "3", "--box",
                     "--baselines", "remark3", "--out", str(tmp_path)])
    assert code == 0
    card = json.loads((tmp_path / "gym_card.json").read_text())
    assert card["box"] and set(card["controllers"]) == {"EnergyLQR", "remark3"}
    for block in card["controllers"].values():
        returns = [e["return"] for e in block["episodes"]]
        ok = sum(e["success"] for e in block["episodes"])
        assert block["return_mean"] == pytest.approx(np.mean(returns), rel=1e-15)
        assert (block["successes"], block["success_ci95"]) == (ok, list(wilson_interval(ok, 3)))
        # Drawn episodes differ: the seeds reach the box.
        assert len(set(returns)) == 3
    means = [card["controllers"][c]["return_mean"] for c in card["ranking"]]
    assert means == sorted(means, reverse=True)


def _hardware_card(tmp_path, law: str, runs: str = "2"):
    with EmulatorProcess(tmp_path / "rig", lockstep=True) as emu:
        code = cli.main(["evaluate", law, "--backend", "hardware", "--port", emu.link, "--arm",
                         "--calibration", EXAMPLE_CALIBRATION, "--runs", runs, "--duration",
                         "6", "--baselines", "", "--watchdog-timeout", "0.2",
                         "--link-timeout", "5", "--out", str(tmp_path / "card")])
        frames = [(r["type"], r.get("command")) for r in emu.records() if r["ev"] == "rx"]
    return code, json.loads((tmp_path / "card" / "hardware_card.json").read_text()), frames


def test_a_hardware_card_is_recounted_from_armed_runs_on_the_emulator(tmp_path):
    code, card, frames = _hardware_card(tmp_path, ENERGY_LQR)
    assert code == 0
    block = card["controllers"]["EnergyLQR"]
    spec = load_spec({"scenario": "swingup", "success": {"all": hardware_success(6.0)}})
    assert card["success"] == hardware_success(6.0)
    for row in block["runs"]:
        summary = json.loads((Path(row["folder"]) / "summary.json").read_text())
        assert summary["motor_driven"] and summary["iae_e1"] == row["iae_e1"]
        assert row["success"] == evaluate_success(spec, summary)
    ok = sum(r["success"] for r in block["runs"])
    assert (block["successes"], block["success_ci95"]) == (ok, list(wilson_interval(ok, 2)))
    assert block["median"]["iae_e1"] == pytest.approx(np.median([r["iae_e1"]
                                                                 for r in block["runs"]]))
    # Two armed runs, each ended with zero force and a DISARM.
    assert sum(1 for f in frames if f[0] == "ARM") == 2
    disarms = [i for i, f in enumerate(frames) if f[0] == "DISARM"]
    assert len(disarms) >= 2 and frames[-1][0] in ("DISARM", "FORCE_COMMAND")
    assert (tmp_path / "card" / "hardware_card.md").read_text() == hardware_markdown(card)


def test_a_class_that_raises_on_hardware_stops_its_run_and_the_card_exits_1(tmp_path,
                                                                           user_file, capsys):
    code, card, frames = _hardware_card(tmp_path, f"{user_file}:Raises", runs="1")
    assert code == 1
    run = card["controllers"]["Raises"]["runs"][0]
    assert not run["success"] and "controller Raises: step() raised ZeroDivisionError" in \
        run["stopped"]
    assert "ftsmc: run stopped: Raises" in capsys.readouterr().err
    last = max(i for i, f in enumerate(frames) if f[0] == "FORCE_COMMAND")
    assert frames[last] == ("FORCE_COMMAND", 0) and ("DISARM", None) in frames[last:]


@pytest.mark.parametrize("argv, message", [
    (["--port", "/dev/null"], "--arm must satisfy given: a hardware card scores armed runs"),
    (["--arm"], "--port must satisfy a serial port path with --backend hardware"),
])
def test_a_hardware_card_without_arm_or_port_is_refused_with_exit_2(tmp_path, capsys, argv,
                                                                     message):
    code = cli.main(["evaluate", "remark3", "--backend", "hardware", *argv, "--out",
                     str(tmp_path)])
    assert code == 2 and message in capsys.readouterr().err


def test_the_gym_card_in_the_docs_is_the_markdown_of_its_json():
    from ftsmc.reports import doc_blocks

    card = json.loads((ROOT / "docs" / "evaluate" / "gym_card.json").read_text())
    held = doc_blocks.held((ROOT / "docs" / "evaluate.md").read_text(), "evaluate:gym")
    assert held == doc_blocks.demoted(gym_markdown(card), 2).rstrip("\n")
    assert card["box"] and "EnergyLQR" in card["controllers"]


def test_the_hardware_card_in_the_docs_is_the_markdown_of_its_json():
    from ftsmc.reports import doc_blocks

    card = json.loads((ROOT / "docs" / "evaluate" / "hardware_card.json").read_text())
    held = doc_blocks.held((ROOT / "docs" / "evaluate.md").read_text(), "evaluate:hardware")
    assert held == doc_blocks.demoted(hardware_markdown(card), 2).rstrip("\n")
    assert all(r["motor_driven"] for b in card["controllers"].values() for r in b["runs"])
