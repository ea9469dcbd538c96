"""Sweep and tune specs a careless user writes, and sweep folders a crash or a second sweep
leaves: each is a one-line error with exit 2 (or, when every run failed, exit 1), never a
traceback, a hang, a path outside sweeps/ or a resume that adopts or drops the wrong rows."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ftsmc.cli.main import main
from ftsmc.errors import ConfigError
from ftsmc.experiment.sweep import load_spec, run_sweep
from ftsmc.experiment.sweep.folder import LOCK_FILE, SweepFolder
from ftsmc.experiment.tune import load_tune_spec

ROOT = Path(__file__).resolve().parents[1]
#: Three scalar runs of 0.2 s (seconds in all).
TINY = {"scenario": "vdp", "name": "tiny", "seed": 2, "samples": 3, "duration_s": 0.2,
        "parameters": {"gains.kappa": {"uniform": [4.0, 6.0]}}}
TUNE = {"scenario": "vdp", "name": "t", "duration_s": 0.2, "train_samples": 1,
        "held_out_samples": 1, "search": {"kappa": [2.0, 8.0]}}


def _sweep(spec, out, **kw):
    return run_sweep(load_spec(spec), out, executor="serial", progress=False, plots=False, **kw)


def _write_toml(path: Path, spec: dict) -> Path:
    from ftsmc.experiment.sweep import toml_value

    lines = [f"{k} = {toml_value(v)}" for k, v in spec.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("name", ["../../x", "", "a/b", ".hidden"])
@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_a_name_that_would_leave_the_output_root_is_refused(tmp_path, capsys, monkeypatch,
                                                            name, command):
    monkeypatch.chdir(tmp_path)
    spec = _write_toml(tmp_path / "spec.toml", {**(TINY if command == "sweep" else TUNE),
                                                "name": name})
    assert main([command, str(spec), "--executor", "serial", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ftsmc: error: name must satisfy a ")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec.toml"]


@pytest.mark.parametrize(("change", "message"), [
    ({"parameters": 3}, "parameters must satisfy a table, got 3"),
    ({"plots": 3}, r"plots must satisfy a list of metric names \(strings\), got 3"),
    ({"plots": ["iae_e1", 2]}, "plots must satisfy a list of metric names"),
    ({"success": {"all": 3}}, "success.all must satisfy a list of conditions"),
    ({"success": {"all": ["iae_e1 < 1", 3]}}, "success.all must satisfy a list of conditions"),
    ({"description": 3}, "description must satisfy a string, got 3"),
    ({"name": 3}, "name must satisfy a non-empty string, got 3"),
    ({"samples": 10**11}, "samples must satisfy an integer, 1 <= samples <= 100,000"),
    ({"batch_size": 0}, "batch_size must satisfy an integer, 1 <= batch_size <= 10,000"),
    ({"parameters": {"gains.kappa": {"normal": [5.0, 1.0], "clip": [1.2, 0.8]}}},
     "parameters.gains.kappa.clip must satisfy low <= high"),
    ({"mode": "grid", "repeats": 2, "parameters": {
        "gains.kappa": {"values": [4.0, 5.0]},
        "plant_options.measurement_delay_steps": {"integers": [0, 2_000_000_000]}}},
     "parameters must satisfy a sweep of at most 100,000 runs .*got 'at least 8,000,000,004 runs'"),
    # Every value a sweep can give is checked by the scenario schema, in its own words.
    ({"parameters": {"gains.kappa": {"values": [5.0, -1.0]}}},
     "gains.kappa must satisfy 0 < kappa, got -1.0"),
    ({"controllers": {"bad": {"gains.c1": -2.0}}}, "gains.c1 must satisfy 0 < c1, got -2.0"),
    ({"parameters": {"gains.chi0": {"uniform": [1.0, 1e5]}}},
     r"gains.chi0 must satisfy chi_min <= chi0 <= chi_max \(\[0.05, 50.0\]\), got 100000.0"),
])
def test_bad_sweep_specs_are_one_config_error(change, message):
    with pytest.raises(ConfigError, match=message):
        load_spec({**TINY, **change})


def test_a_bad_sweep_value_reads_as_the_run_commands_line(tmp_path, capsys):
    spec = _write_toml(tmp_path / "s.toml", {**TINY, "parameters": {
        "gains.kappa": {"values": [-1]}}})
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--executor", "serial"]) == 2
    sweep_line = capsys.readouterr().err.strip()
    assert main(["run", "vdp", "--set", "gains.kappa=-1", "--out", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.strip() == sweep_line


@pytest.mark.parametrize(("change", "message"), [
    ({"optimizer": {"maxiter": 0}}, "optimizer.maxiter must satisfy 1 <= maxiter <= 1000"),
    ({"optimizer": {"maxiter": -3}}, "optimizer.maxiter must satisfy 1 <= maxiter"),
    ({"optimizer": {"popsize": 0}}, "optimizer.popsize must satisfy 1 <= popsize <= 100"),
    ({"optimizer": {"tol": "small"}}, "optimizer.tol must satisfy"),
    ({"optimizer": {"mutation": [1.5, 0.5]}}, "optimizer.mutation must satisfy"),
    ({"optimizer": {"init": "lhs"}}, "optimizer.init must satisfy one of"),
    ({"optimizer": 3}, "optimizer must satisfy a table, got 3"),
    ({"objective": [1]}, "objective must satisfy a table"),
    ({"train_samples": 10**9}, "train_samples must satisfy 1 <= train_samples <= 10000"),
    ({"parameters": {"gains.kappa": {"values": [-1.0]}}}, "gains.kappa must satisfy 0 < kappa"),
])
def test_bad_tune_specs_are_one_config_error(change, message):
    with pytest.raises(ConfigError, match=message):
        load_tune_spec({**TUNE, **change})


def test_a_misspelt_tune_objective_is_refused_before_the_search(tmp_path, capsys):
    spec = _write_toml(tmp_path / "t.toml", {**TUNE, "objective": {"itea_e1": 1.0}})
    assert main(["tune", str(spec), "--out", str(tmp_path / "o"), "--executor", "serial",
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "objective.itea_e1 must satisfy a metric the runs report (" in err[0]
    assert "itae_e1" in err[0]
    assert not (tmp_path / "o" / "tuned.toml").exists()


def test_a_misspelt_success_metric_is_a_warning(tmp_path, capsys):
    spec = _write_toml(tmp_path / "s.toml", {**TINY, "success": {"all": ["iea_e1 < 1"]},
                                             "plots": ["isvv"]})
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--executor", "serial",
                 "--no-progress", "--no-plots"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["ftsmc: success condition 'iea_e1 < 1' names 'iea_e1', which no run "
                   "reported; every run fails it",
                   "ftsmc: plot 'isvv' names a metric no run reported; it is not drawn"]


def test_a_sweep_whose_every_run_fails_exits_1_naming_the_first_error(tmp_path, capsys):
    # A horizon the spec accepts (> 0) and every run's build refuses (under one period).
    spec = _write_toml(tmp_path / "s.toml", {**TINY, "duration_s": 1e-5})
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--executor", "serial",
                 "--no-progress", "--no-plots"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        "ftsmc: every run of the sweep failed (3 runs); the first: ConfigError: duration_s "
        "must satisfy at least one control period")


def test_a_second_sweep_into_a_busy_folder_is_refused(tmp_path):
    spec = load_spec(TINY)
    with SweepFolder(tmp_path / "o", spec.fingerprint(), spec.source), \
            pytest.raises(ConfigError, match="another ftsmc sweep holds it"):
        _sweep(TINY, tmp_path / "o")
    _sweep(TINY, tmp_path / "o")
    assert LOCK_FILE not in os.listdir(tmp_path / "o")


def test_one_bad_byte_in_results_costs_one_row_on_resume(tmp_path):
    first = _sweep(TINY, tmp_path / "a")
    log = tmp_path / "a" / "results.jsonl"
    lines = log.read_bytes().splitlines(keepends=True)
    assert len(lines) == 3
    middle = bytearray(lines[1])
    middle[len(middle) // 2] ^= 0x40 if middle[len(middle) // 2] != ord('"') else 0x01
    middle[0] = ord("x")  # whatever the flip did, the line is no longer JSON
    log.write_bytes(lines[0] + bytes(middle) + lines[2])
    again = _sweep(TINY, tmp_path / "a")
    assert again.executed == 1 and again.skipped == 2
    assert again.rows == first.rows
    assert (tmp_path / "a" / "results.csv").read_text() == \
        _sweep(TINY, tmp_path / "fresh").out.joinpath("results.csv").read_text()


@pytest.mark.parametrize("damage", ["missing", "empty", "not json", "no fingerprint"])
def test_a_folder_without_a_readable_sweep_json_is_refused(tmp_path, capsys, damage):
    _sweep(TINY, tmp_path / "o")
    meta = tmp_path / "o" / "sweep.json"
    if damage == "missing":
        meta.unlink()
    else:
        meta.write_text({"empty": "", "not json": "{", "no fingerprint": "{}"}[damage])
    rows = (tmp_path / "o" / "results.jsonl").read_bytes()
    spec = _write_toml(tmp_path / "s.toml", {**TINY, "seed": 3})  # another sweep's rows
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--executor", "serial",
                 "--no-progress", "--no-plots"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a folder whose sweep.json says which sweep its results.jsonl " \
        "belongs to; use --fresh or another --out" in err[0]
    assert (tmp_path / "o" / "results.jsonl").read_bytes() == rows
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--executor", "serial",
                 "--no-progress", "--no-plots", "--fresh"]) == 0
    assert json.loads(meta.read_text())["fingerprint"] == load_spec(
        {**TINY, "seed": 3}).fingerprint()


def test_an_out_that_is_a_file_is_refused_for_sweep_and_tune(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("x")
    for command, spec in (("sweep", TINY), ("tune", TUNE)):
        path = _write_toml(tmp_path / f"{command}.toml", spec)
        assert main([command, str(path), "--out", str(target), "--executor", "serial",
                     "--no-progress"]) == 2
        assert "--out must satisfy a folder (this path is a file)" in capsys.readouterr().err
    assert target.read_text() == "x"


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")


def test_a_killed_sweep_leaves_no_worker_running(tmp_path):
    spec = _write_toml(tmp_path / "s.toml", {**TINY, "samples": 40, "duration_s": 5.0,
                                             "batch_size": 1})
    proc = subprocess.Popen([sys.executable, "-m", "ftsmc.cli.main", "sweep", str(spec),
                             "--out", str(tmp_path / "o"), "--executor", "process",
                             "--workers", "2", "--no-progress", "--no-plots"], cwd=ROOT,
                            stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        workers: list[int] = []
        deadline = time.monotonic() + 120
        while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
            # The pool's workers (its resource tracker is a child too, and not a worker).
            workers = [c for c in _children(proc.pid)
                       if "_worker" in Path(f"/proc/{c}/cmdline").read_text()
                       or "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
            time.sleep(0.1)
        assert len(workers) >= 2, "the sweep's workers never started"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 60
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [w for w in workers if _alive(w)]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_nominal_keys_on_a_plant_without_a_cart_are_refused_in_run_and_sweep(tmp_path, capsys):
    assert main(["run", "vdp", "--set", "nominal.cart_mass_kg=1", "--out",
                 str(tmp_path / "r")]) == 2
    run_line = capsys.readouterr().err.strip()
    assert run_line.startswith("ftsmc: error: nominal must satisfy no nominal table for plant "
                               "'vdp'")
    spec = _write_toml(tmp_path / "s.toml", {**TINY, "parameters": {
        "nominal.cart_mass_kg": 1.0}})
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--executor", "serial"]) == 2
    assert capsys.readouterr().err.strip() == run_line
    assert not (tmp_path / "r").exists() and not (tmp_path / "o").exists()


@pytest.mark.parametrize(("setting", "message"), [
    ("base='pendulum'", "--set must satisfy a key other than base"),
    ("state_keys=['x1','x1']", "state_keys must satisfy two different observations"),
])
def test_settings_that_would_be_ignored_or_degenerate_are_refused(tmp_path, capsys, setting,
                                                                  message):
    assert main(["run", "vdp", "--set", setting, "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("output", ["results.parquet", "distributions.png"])
def test_a_sweep_never_writes_its_plots_or_parquet_through_a_planted_link(tmp_path, output):
    pytest.importorskip("pyarrow")
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    out = tmp_path / "s"
    out.mkdir()
    (out / output).symlink_to(victim)
    with pytest.raises(ConfigError, match="not a symbolic link"):
        run_sweep(load_spec(TINY), out, executor="serial", progress=False, plots=True)
    assert victim.read_text() == "keep me"
    assert (out / output).is_symlink()  # left as it was: refused, not replaced
