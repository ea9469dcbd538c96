"""The ``ftsmc`` command line and the runnable examples in ``scripts/``."""

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from ftsmc.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
SUMMARY_KEYS = {"iae_e1", "iae_e2", "itae_e1", "itae_e2", "isv", "max_abs_u", "reaching_time",
                "chattering_tv_per_s", "chattering_hf_share"}


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "ftsmc.cli.main", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=300)


def test_run_writes_the_summary_and_prints_the_metrics_table(tmp_path, capsys):
    assert main(["run", "pendulum", "--duration", "2", "--out", str(tmp_path),
                 "--no-progress"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["steps"] == 2000 and summary["scenario"] == "pendulum"
    out = capsys.readouterr().out
    assert "iae_e1" in out and f"{summary['iae_e1']:.6g}" in out


def test_overrides_change_the_run(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["run", "vdp", "--duration", "1", "--out", str(a), "--no-progress"]) == 0
    assert main(["run", "vdp", "--duration", "1", "--out", str(b), "--no-progress",
                 "--set", "gains.kappa=20", "--set", "controller.law=thm2"]) == 0
    sa = json.loads((a / "summary.json").read_text())
    sb = json.loads((b / "summary.json").read_text())
    assert sb["controller"] == "ftsmc-thm2" and sa["isv"] != sb["isv"]


def test_toml_scenario_file_extends_a_builtin(tmp_path):
    scenario = tmp_path / "mine.toml"
    scenario.write_text('base = "pendulum"\nduration_s = 1.0\n[gains]\nkappa = 10.0\n'
                        '[plant_options]\ndisturbance = "square"\n')
    assert main(["run", str(scenario), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    config = json.loads((tmp_path / "o" / "scenario.json").read_text())
    assert summary["steps"] == 1000 and config["gains"]["kappa"] == 10.0


@pytest.mark.parametrize(("args", "message"), [
    (["run", "pendulum", "--set", "gains.kappa=-1"],
     "gains.kappa must satisfy 0 < kappa, got -1"),
    (["run", "pendulum", "--set", "controller.law=foo"], "controller.law must satisfy one of"),
    (["run", "pendulum", "--set", "nonsense=1"], "--set must satisfy a key under one of"),
    (["run", "pendulum", "--set", "plant_options.theta_0=1"],
     "plant_options.theta_0 must satisfy a key of plant_options"),
    (["run", "nope"], "scenario must satisfy a built-in name"),
    (["run", "missing.toml"], "scenario must satisfy an existing TOML file"),
    (["run", "swingup", "--port", "/dev/ttyUSB0"],
     "--port/--arm/--calibration/--watchdog-timeout/--link-timeout/--realtime-priority must "
     "satisfy only with --backend hardware"),
    (["run", "swingup", "--backend", "hardware"],
     "--port must satisfy a serial port path with --backend hardware"),
])
def test_bad_input_gives_one_line_and_exit_code_2(args, message):
    proc = run_cli(*args, "--duration", "0.1", "--no-progress")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ftsmc: error: ") and message in lines[0]
    assert "Traceback" not in proc.stderr


def test_invalid_toml_is_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("duration_s = = 3\n")
    proc = run_cli("run", str(bad))
    assert proc.returncode == 2 and "valid TOML" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_progress_bar_appears_only_for_long_runs(tmp_path):
    short = run_cli("run", "vdp", "--duration", "0.2", "--out", str(tmp_path / "s"))
    assert short.returncode == 0 and "step/s" not in short.stderr
    long = run_cli("run", "vdp", "--duration", "120", "--out", str(tmp_path / "l"))
    assert long.returncode == 0 and ("step/s" in long.stderr or "steps/s" in long.stderr
                                     or "it/s" in long.stderr or "s/step" in long.stderr)


SCRIPTS = [("vdp.py", ["--disturbance", "triangle"]), ("pendulum.py", ["--disturbance", "square"]),
           ("duffing.py", []), ("swingup.py", ["--noise"]),
           ("swingup.py", ["--theta0", "0.1", "--track"]), ("paper_track.py", [])]


@pytest.mark.parametrize(("script", "extra"), SCRIPTS)
def test_each_example_script_runs_and_reports_a_finite_iae(script, extra):
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / script), "--duration", "2",
                           *extra], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    iae = [line for line in proc.stdout.splitlines() if line.startswith("iae_e1")]
    assert iae and float(iae[0].split()[1].rstrip(",")) > 0


def test_reproduce_writes_report_tables_and_figures(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce.py"), "--out",
                           str(tmp_path), "--duration", "2"], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    tables = json.loads((tmp_path / "tables.json").read_text())
    for key in ("vdp/paper/remark3", "pendulum/square/remark3", "pendulum/paper/lqr",
                "table1/printed/proposed"):
        assert {"iae_e1", "iae_e2", "itae_e1", "itae_e2", "isv"} <= set(tables[key])
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    for n in (2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13, 14):
        assert any(p.startswith(f"fig{n:02d}_") for p in pngs), n
    report = (tmp_path / "report.md").read_text()
    assert "Horizon: 2 s" in report and "ISV cannot match" in report
    assert "printed: proposed" in report


def test_bench_json_reports_the_targets():
    proc = run_cli("bench", "--json", "--quick")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["controller_step"]["remark3"]["median_us"] > 0
    assert data["analytic"]["closed_loop_steps_per_s"] > 0
    assert set(data["targets"]) >= {"remark3_step_median_us", "paper_run_20s_wall_s"}


def test_a_run_that_cannot_reach_its_rig_stops_with_one_line_and_exit_code_1(tmp_path):
    args = ("run", "swingup", "--backend", "hardware", "--arm", "--calibration",
            str(ROOT / "examples" / "calibration.toml"), "--out", str(tmp_path / "o"),
            "--no-progress")
    # A character device that is no terminal: the run started and could not connect.
    proc = run_cli(*args, "--port", os.devnull)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ftsmc: run stopped: cannot open ")
    assert os.devnull in lines[0]
    # No such port: nothing could run (bad input, exit 2), and no output folder is left.
    proc = run_cli(*args, "--port", str(tmp_path / "none"))
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"ftsmc: error: --port must satisfy an existing serial port (no such file), got "
        f"'{tmp_path / 'none'}'"]
    assert not (tmp_path / "o").exists()
    # A file that is no device at all: bad input too.
    (tmp_path / "a-file").write_text("")
    proc = run_cli(*args, "--port", str(tmp_path / "a-file"))
    assert proc.returncode == 2 and "a serial port (a character device" in proc.stderr


# -- exit codes, output folders, strict JSON ---------------------------------------------------


def _strict_json(path):
    def refuse(name):
        raise AssertionError(f"{path} holds {name}, which is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_a_run_that_stops_early_exits_1_with_one_line_and_run_end_says_why(tmp_path):
    from ftsmc.io import info

    proc = run_cli("run", "balance", "--duration", "2", "--no-progress", "--out",
                   str(tmp_path), "--set", "plant_options.soft_rail_limit_m=0.001")
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ftsmc: run stopped: safe stop: cart at x")
    summary = _strict_json(tmp_path / "summary.json")
    assert summary["stop_reason"] in lines[0] and summary["steps"] < 2000
    status = info(tmp_path / "run.mcap")["metadata"]["run_end"]["status"]
    assert status == "aborted: run stopped: " + summary["stop_reason"]


def test_summary_json_is_strict_json_with_null_for_what_never_happened(tmp_path):
    # Half a second cannot swing the pole up: the task fails (exit 1), the summary says so.
    assert main(["run", "swingup", "--duration", "0.5", "--no-progress", "--no-log",
                 "--out", str(tmp_path)]) == 1
    summary = _strict_json(tmp_path / "summary.json")
    assert summary["swingup_time_s"] is None and summary["first_catch_time_s"] is None
    assert summary["task"] == "upright" and summary["task_held"] is False
    assert summary["task_failure"].startswith("task failed: the pole never came upright")
    assert not any(v in ("inf", "-inf", "nan") for v in summary.values())


def test_a_non_empty_out_is_refused_unless_overwrite(tmp_path, capsys):
    args = ["run", "vdp", "--duration", "0.2", "--no-progress", "--out", str(tmp_path)]
    assert main(args) == 0
    first = (tmp_path / "summary.json").read_text()
    assert main(args) == 2
    assert "--out must satisfy an empty folder, or --overwrite" in capsys.readouterr().err
    assert (tmp_path / "summary.json").read_text() == first  # untouched
    assert main([*args, "--overwrite", "--seed", "3"]) == 0
    assert _strict_json(tmp_path / "summary.json")["seed"] == 3


def test_a_second_run_into_a_folder_in_use_fails_at_once_with_one_line(tmp_path, capsys):
    from ftsmc.experiment.session import OutputFolder

    with OutputFolder(tmp_path / "busy"):  # a run holding the folder
        code = main(["run", "vdp", "--duration", "0.2", "--no-progress",
                     "--out", str(tmp_path / "busy"), "--overwrite"])
        err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "no other run is writing to" in err[0]
    # The refused run wrote nothing, and the holder's lock went with it.
    assert sorted(p.name for p in (tmp_path / "busy").iterdir()) == []


@pytest.mark.parametrize(("umask", "mode"), [(0o022, 0o644), (0o027, 0o640)])
def test_outputs_follow_the_users_umask_and_leave_no_lock_behind(tmp_path, umask, mode):
    """A lab machine's other users can read a run (0644 under the usual umask 022), its
    recovered log too, and a finished output folder holds the run's files and nothing else."""
    from ftsmc.experiment.session import OUTPUT_FILES

    previous = os.umask(umask)
    try:
        out = tmp_path / "out"
        assert main(["run", "pendulum", "--duration", "0.3", "--no-progress",
                     "--out", str(out)]) == 0
        assert main(["log", "recover", str(out / "run.mcap"), str(tmp_path / "fixed.mcap")]) == 0
    finally:
        os.umask(previous)
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUT_FILES)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode)
             for p in [*out.iterdir(), tmp_path / "fixed.mcap"]}
    assert modes == dict.fromkeys([*OUTPUT_FILES, "fixed.mcap"], mode)


def test_the_lock_of_a_killed_run_is_taken_over_and_removed(tmp_path):
    from ftsmc.experiment.session import LOCK_FILE, OutputFolder

    (tmp_path / LOCK_FILE).write_text("")  # what a SIGKILLed run leaves
    assert main(["run", "vdp", "--duration", "0.2", "--no-progress", "--out", str(tmp_path)]) == 0
    assert LOCK_FILE not in {p.name for p in tmp_path.iterdir()}
    # The folder's lock is the file its path names, whoever removed an earlier one.
    with OutputFolder(tmp_path / "again") as folder:
        assert os.path.samestat(os.fstat(folder.lock_fd), os.stat(tmp_path / "again" / LOCK_FILE))
    assert not (tmp_path / "again" / LOCK_FILE).exists()


def test_a_warning_during_a_run_is_one_plain_line(tmp_path, capsys, monkeypatch):
    """A plant's notice (as the hardware adapter's shadow-run warning, raised in reset) reaches
    the user as ``ftsmc: MESSAGE``, one line, without Python's file, line and category."""
    import warnings

    from ftsmc.envs.analytic import ReducedPendulumPlant

    reset = ReducedPendulumPlant.reset

    def noisy_reset(self):
        warnings.warn("HardwareCartPendulum: arm=False, a shadow run: the motor is never\n"
                      "armed and no command is sent", stacklevel=2)
        warnings.warn("overflow in a library", RuntimeWarning, stacklevel=2)
        return reset(self)

    monkeypatch.setattr(ReducedPendulumPlant, "reset", noisy_reset)
    assert main(["run", "pendulum", "--duration", "0.2", "--no-progress", "--no-log",
                 "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == ["ftsmc: HardwareCartPendulum: arm=False, a shadow run: the motor is never "
                   "armed and no command is sent",
                   "ftsmc: RuntimeWarning: overflow in a library"]
    assert warnings.showwarning is not None and "cli" not in warnings.showwarning.__module__


@pytest.mark.parametrize(("scenario", "sets", "cart_metrics"), [
    ("pendulum", [], set()),  # Eq. (42): no cart, unlimited rail
    ("pendulum", ["plant_options.soft_rail_limit_m=1000"], {"max_abs_x_m", "rail_margin_m"}),
    ("paper-track", [], {"max_abs_x_m"}),  # a MuJoCo cart on an unlimited rail
    ("balance", [], {"max_abs_x_m", "rail_margin_m"}),
])
def test_metrics_that_do_not_apply_to_the_plant_are_omitted(tmp_path, capsys, scenario, sets,
                                                            cart_metrics):
    args = ["run", scenario, "--duration", "0.3", "--no-progress", "--no-log",
            "--set", "task=none", "--out", str(tmp_path)]
    assert main([*args, *(a for s in sets for a in ("--set", s))]) == 0
    printed = {line.split()[0] for line in capsys.readouterr().out.splitlines() if line}
    summary = _strict_json(tmp_path / "summary.json")
    for metrics in (printed, set(summary)):
        assert metrics & {"max_abs_x_m", "rail_margin_m"} == cart_metrics
    assert all(summary[m] is not None and summary[m] < 1e3 for m in cart_metrics), summary


@pytest.mark.parametrize(("args", "message"), [
    (["run", "vdp", "--backend", "hardware", "--port", "/dev/null"],
     "scenario.plant must satisfy a cart-pendulum rig scenario"),
    (["run", "pendulum", "--duration", "1e-9"], "duration_s must satisfy at least one control"),
    (["run", "pendulum", "--set", "plant_options.control_timestep_s=100"],
     "plant_options.control_timestep_s must satisfy 5e-05 <= control_timestep_s <= 1"),
    (["run", "pendulum", "--set", "plant_options.control_timestep_s=0.5", "--duration", "0.1"],
     "duration_s must satisfy at least one control period (0.5 s)"),
    (["run", "vdp", "--set", "controller.u_limit=[1]"], "controller.u_limit must satisfy"),
    (["run", "vdp", "--set", "controller=5"], "controller must satisfy a table, got 5"),
    (["run", "vdp", "--set", "plant_options.x0=5"], "plant_options.x0 must satisfy a list of 2"),
    (["run", "vdp", "--set", 'plant_options.disturbance={kind="square",amplitude="abc"}'],
     "plant_options.disturbance.amplitude must satisfy"),
    (["run", "pendulum", "--set", "reference.value=nan"], "reference.value must satisfy"),
    (["run", "vdp", "--set", "name=../../x"], "name must satisfy a file name"),
    (["run", "balance", "--set", "plant_options.pole_length_scale=1e300"],
     "plant_options.pole_length_scale must satisfy 0.1 <= pole_length_scale <= 10"),
    (["run", "balance", "--set", "plant_options.measurement_delay_steps=1e13"],
     "plant_options.measurement_delay_steps must satisfy"),
    (["run", "balance", "--set", 'plant_options.scene="no"'], "plant_options.scene must satisfy"),
    (["run", "balance", "--set", "plant_options.pole_counts_per_rev=1.5"],
     "plant_options.pole_counts_per_rev must satisfy"),
    (["run", "pendulum", "--out", "tests/test_cli.py"], "--out must satisfy a folder"),
    (["run", "tests"], "scenario must satisfy"),
])
def test_more_bad_input_is_one_line_and_exit_2(args, message):
    proc = run_cli(*args, "--no-progress")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and message in lines[0], proc.stderr


def test_version():
    proc = run_cli("--version")
    assert proc.returncode == 0 and proc.stdout.startswith("ftsmc ")


def test_sigterm_exits_143_with_one_line_and_a_finished_log(tmp_path):
    import signal
    import time

    from ftsmc.io import info

    proc = subprocess.Popen([sys.executable, "-m", "ftsmc.cli.main", "run", "swingup",
                             "--duration", "600", "--no-progress", "--out", str(tmp_path)],
                            cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    log = tmp_path / "run.mcap"
    deadline = time.monotonic() + 120
    while not (log.exists() and log.stat().st_size > 50_000) and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert err.strip().splitlines() == ["ftsmc: terminated (SIGTERM)"]
    assert info(log)["metadata"]["run_end"]["status"] == \
        "aborted: run stopped: terminated (SIGTERM)"
    # The stop has its record like any other: the summary of what ran before the signal.
    summary = _strict_json(tmp_path / "summary.json")
    assert summary["stop_reason"] == "terminated (SIGTERM)" and 0 < summary["steps"] < 600_000


def test_a_diverging_analytic_plant_exits_1_naming_the_cause(tmp_path, capsys):
    code = main(["run", "vdp", "--duration", "1", "--no-progress", "--no-log", "--out",
                 str(tmp_path), "--set", "plant_options.x0=[1000, 1000]",
                 "--set", "plant_options.mu=1000", "--set", "controller.law=pd",
                 "--set", "controller.kp=0", "--set", "controller.kd=0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and err == ["ftsmc: run stopped: non-finite plant state"]
    summary = _strict_json(tmp_path / "summary.json")
    assert summary["stop_reason"] == "non-finite plant state" and summary["steps"] < 1000
