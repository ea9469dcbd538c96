"""A sweep's progress: one step per finished run, a batch's bar moving before the batch ends,
the same rows whatever reports, and a clean stderr for scripts."""

import fcntl
import os
import pty
import re
import struct
import subprocess
import sys
import termios
from pathlib import Path

import pytest

from ftsmc.experiment.progress import RunBar
from ftsmc.experiment.sweep import load_spec, run_sweep

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "examples" / "sweeps" / "quick.toml"

#: Analytic pendulum runs: the scalar engine, each run its own end.
SCALAR = {
    "scenario": "pendulum", "name": "scalar", "seed": 9, "samples": 5, "duration_s": 0.3,
    "batch_size": 2,
    "parameters": {"plant_options.theta0": {"uniform": [0.2, 0.6]}},
}
#: MuJoCo rig runs of a plain FTSMC law: the batch engine, 3 runs a batch.
BATCH = {
    "scenario": "paper-track", "name": "batch", "seed": 5, "samples": 6, "duration_s": 0.4,
    "batch_size": 3,
    "parameters": {"plant_options.cart_mass_scale": {"uniform": [0.8, 1.2]}},
}


def _sweep(spec: dict, out: Path, executor: str = "serial"):
    steps: list[float] = []
    result = run_sweep(load_spec(spec), out, executor=executor, workers=2, progress=False,
                       plots=False, on_progress=steps.append)
    return result, steps


def test_a_scalar_sweep_steps_once_per_finished_run(tmp_path):
    result, steps = _sweep(SCALAR, tmp_path)
    assert result.executed == 5
    assert steps == [1.0] * 5  # one step per run, each as it ends, not per task of two


def test_a_batch_moves_the_count_before_it_ends_and_lands_on_its_runs(tmp_path):
    result, steps = _sweep(BATCH, tmp_path)
    assert result.executed == 6 and {r["engine"] for r in result.rows} == {"batch"}
    # Two batches of three runs of 400 periods, each reporting 50 times on its way (every 8
    # periods, 3 * 8 / 400 runs each, but none at the last period, where the loop ends) and then
    # topping up to its three runs when its rows arrive.
    assert len(steps) == 2 * (49 + 1)
    assert all(s > 0 for s in steps)
    assert sum(steps) == pytest.approx(6.0, abs=1e-9)
    first_batch = steps[:50]
    assert first_batch[:49] == [pytest.approx(3 * 8 / 400)] * 49
    assert sum(first_batch) == pytest.approx(3.0, abs=1e-9)


def test_reports_from_worker_processes_reach_the_bar_and_change_no_result(tmp_path):
    serial, _ = _sweep(BATCH, tmp_path / "serial")
    pooled, steps = _sweep(BATCH, tmp_path / "pool", executor="process")
    assert sum(steps) == pytest.approx(6.0, abs=1e-9)
    assert len(steps) > 2  # more than one step per task: partial reports crossed processes
    assert [r["iae_e1"] for r in pooled.rows] == [r["iae_e1"] for r in serial.rows]
    assert [r["command"] for r in pooled.rows] == [r["command"] for r in serial.rows]


def test_the_bar_ignores_a_late_report_and_counts_a_task_exactly():
    steps: list[float] = []
    bar = RunBar(10, 4, "t", show=False, on_update=steps.append)
    bar.partial(0, 0.5)
    bar.partial(0, 0.25)
    bar.finished(0, 3)
    bar.partial(0, 0.5)  # arrived after the task's rows: not counted twice
    assert bar.n == 7.0 and steps == [0.5, 0.25, 2.25]


def _cli_sweep(out: Path, *flags: str, tty: bool) -> str:
    """``ftsmc sweep quick.toml`` with stderr a pipe or a pseudo-terminal; its stderr."""
    cmd = [sys.executable, "-m", "ftsmc.cli", "sweep", str(QUICK), "--out", str(out),
           "--no-plots", "--executor", "serial", *flags]
    if not tty:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
        assert proc.returncode == 0, proc.stderr
        return proc.stderr
    master, slave = pty.openpty()
    # A terminal 120 columns wide (a new pty has 0, where tqdm draws nothing).
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=slave, cwd=ROOT)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    assert proc.wait(timeout=300) == 0
    os.close(master)
    return b"".join(chunks).decode(errors="replace")


def test_scripts_get_a_clean_stderr_and_a_terminal_gets_the_bar(tmp_path):
    assert _cli_sweep(tmp_path / "pipe", tty=False) == ""
    assert _cli_sweep(tmp_path / "quiet", "--no-progress", tty=True) == ""
    shown = _cli_sweep(tmp_path / "tty", tty=True)
    final = shown.replace("\r", "\n").strip().splitlines()[-1]
    # The count, and the rate (tqdm writes s/run below one run a second) with the time left.
    assert re.search(r"8\.0/8 \[[0-9:]+<00:00, +[0-9.]+(run/s|s/run)\]", final), final
