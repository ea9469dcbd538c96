"""Every stop leaves a record, and no exit code lies to a script (issue: safe next to a person).

`ftsmc run` writes ``summary.json`` and finishes its log however the run ends: the duration, a
safety stop, a lost link, Ctrl-C or SIGTERM, each with its one line; a shadow run (no
``--arm``) exits 3 and says that it never drove the motor; a run whose task failed exits 1.
All against the real emulator over a real pty, the CLI in a child process as a user runs it.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import default_sigint

from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.errors import EXIT_RUN_STOPPED, EXIT_SHADOW, EXIT_SIGINT, EXIT_SIGTERM
from ftsmc.io import info

ROOT = Path(__file__).resolve().parents[1]


def _start_cli(*args: str) -> subprocess.Popen:
    # Python's Ctrl-C handler in the child, also when the suite runs as a background job
    # (SIGINT ignored, inherited: the SIGINT case then ran on for its 600 s).
    return subprocess.Popen([sys.executable, "-m", "ftsmc.cli.main", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=default_sigint)


def _start_armed_run(tmp_path: Path, emu: EmulatorProcess, out: Path,
                     *extra: str) -> subprocess.Popen:
    """``ftsmc run swingup --backend hardware --arm`` for 600 s on ``emu`` (its calibration
    written into ``tmp_path``), logging into ``out``."""
    return _start_cli("run", "swingup", "--backend", "hardware", "--port", emu.link, "--arm",
                      "--calibration", emu.options.write_calibration(tmp_path / "rig.toml"),
                      "--duration", "600", "--no-progress", "--out", str(out), *extra)


def _wait_for_rows(log: Path, proc: subprocess.Popen, size: int = 20_000) -> None:
    deadline = time.monotonic() + 120
    while not (log.exists() and log.stat().st_size > size) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_a_shadow_run_exits_3_and_says_it_never_drove_the_motor(tmp_path):
    with EmulatorProcess(tmp_path / "rig") as emu:
        proc = subprocess.run(
            [sys.executable, "-m", "ftsmc.cli.main", "run", "swingup", "--backend", "hardware",
             "--port", emu.link, "--duration", "0.3", "--no-progress", "--out",
             str(tmp_path / "out")], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == EXIT_SHADOW, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        "ftsmc: shadow run: the motor was never driven (no --arm), so the task was not tested")
    summary = _summary(tmp_path / "out")
    assert summary["shadow_run"] is True and summary["motor_driven"] is False
    assert summary["hw_commands_sent"] == 0 and summary["task_held"] is None
    assert not [r for r in emu.records() if r.get("type") in ("ARM", "FORCE_COMMAND")]


@pytest.mark.parametrize("signum, code, line", [
    (signal.SIGTERM, EXIT_SIGTERM, "ftsmc: terminated (SIGTERM)"),
    (signal.SIGINT, EXIT_SIGINT, "ftsmc: interrupted (SIGINT)"),
])
def test_a_signal_stop_of_an_armed_run_writes_its_summary_and_finishes_the_log(
        tmp_path, signum, code, line):
    options = EmulatorOptions(lockstep=True)
    out = tmp_path / "out"
    with EmulatorProcess(tmp_path / "rig", options) as emu:
        proc = _start_armed_run(tmp_path, emu, out)
        _wait_for_rows(out / "run.mcap", proc)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=120)
        records = emu.records()
    assert proc.returncode == code, err
    assert err.strip().splitlines()[-1] == line
    summary = _summary(out)
    assert summary["stop_reason"] == line.removeprefix("ftsmc: ")
    assert summary["steps"] > 0 and summary["hw_commands_sent"] > 0
    assert info(out / "run.mcap")["metadata"]["run_end"]["status"] == \
        f"aborted: run stopped: {summary['stop_reason']}"
    frames = [r["type"] for r in records if r["ev"] == "rx"]
    assert "DISARM" in frames[frames.index("ARM"):]  # the motor was stopped on the way out


def test_a_lost_link_writes_its_summary_and_exits_1_with_one_line(tmp_path):
    options = EmulatorOptions(lockstep=True)
    out = tmp_path / "out"
    emu = EmulatorProcess(tmp_path / "rig", options).start()
    try:
        proc = _start_armed_run(tmp_path, emu, out)
        _wait_for_rows(out / "run.mcap", proc)
        emu.kill()  # the device is gone: no reports, no answers
        _, err = proc.communicate(timeout=120)
    finally:
        emu.kill()
    assert proc.returncode == EXIT_RUN_STOPPED, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("ftsmc: run stopped: link lost")
    summary = _summary(out)
    assert last == f"ftsmc: run stopped: {summary['stop_reason']}"
    assert summary["steps"] > 0
    status = info(out / "run.mcap")["metadata"]["run_end"]["status"]
    assert status.startswith("aborted: run stopped: link lost")


def test_a_swingup_whose_pole_is_down_at_the_end_exits_1_saying_when_it_was_lost(tmp_path):
    # Balance from a 0.04 rad lean (inside the upright band) with a force limit far too weak
    # to hold the pole (0.05 N): it is upright at t = 0, falls, and the run reaches its
    # duration.
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "ftsmc.cli.main", "run", "balance", "--duration", "3",
         "--no-progress", "--no-log", "--out", str(out), "--set", "plant_options.theta0=0.04",
         "--set", "plant_options.force_limit_n=0.05", "--set", "controller.u_limit=0.05"],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == EXIT_RUN_STOPPED, proc.stderr
    summary = _summary(out)
    assert summary["task"] == "upright" and summary["task_held"] is False
    assert summary["upright_at_end"] is False and summary["stop_reason"] == "duration reached"
    assert 0.0 <= summary["upright_first_s"] < summary["upright_lost_s"] < 3.0
    assert proc.stderr.strip().splitlines() == [f"ftsmc: {summary['task_failure']}"]
    assert summary["task_failure"].startswith("task failed: the pole is not upright at the end")
