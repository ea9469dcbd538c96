"""Nothing lost on the way in or out: outputs that are inputs, links, FIFOs and devices are
refused in one line (exit 2), ``--overwrite`` keeps the old run until the new one is whole,
and a refused command leaves no folder and no partial file behind."""

import os
import resource
import signal
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from ftsmc.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
VDP = ["run", "vdp", "--duration", "0.2", "--no-progress"]


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def _contents(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.fixture
def finished_run(tmp_path) -> Path:
    out = tmp_path / "old"
    assert main([*VDP, "--out", str(out)]) == 0
    return out


def test_view_save_onto_its_own_log_is_refused_and_the_log_kept(finished_run, capsys):
    log = finished_run / "run.mcap"
    before = log.read_bytes()
    capsys.readouterr()
    assert main(["view", str(log), "--save", str(log)]) == 2
    line = _one_error_line(capsys)
    assert "--save must satisfy a different file than FILE" in line
    assert log.read_bytes() == before


def test_a_failed_view_save_leaves_no_partial_rrd_and_no_folder(finished_run, tmp_path,
                                                                capsys):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((finished_run / "run.mcap").read_bytes()[:5000])
    target = tmp_path / "new" / "deeper" / "view.rrd"
    assert main(["view", str(cut), "--save", str(target)]) == 2
    assert "FILE must satisfy a complete MCAP log" in _one_error_line(capsys)
    assert not (tmp_path / "new").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap", "old"]


def test_rerun_save_onto_the_runs_own_log_is_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "fresh"
    assert main([*VDP, "--out", str(out), "--rerun-save", str(out / "run.mcap")]) == 2
    assert "--rerun-save must satisfy a different file than the run's run.mcap" in \
        _one_error_line(capsys)
    assert not out.exists()


@pytest.mark.parametrize("kind", ["fifo", "device", "symlink"])
def test_recover_refuses_an_output_that_is_not_a_regular_file(finished_run, tmp_path, capsys,
                                                              kind):
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    target = {"device": Path(os.devnull)}.get(kind, tmp_path / "target")
    if kind == "fifo":
        os.mkfifo(target)
    elif kind == "symlink":
        target.symlink_to(victim)
    mode = os.lstat(target).st_mode
    capsys.readouterr()
    assert main(["log", "recover", str(finished_run / "run.mcap"), str(target)]) == 2
    line = _one_error_line(capsys)
    assert line.startswith("ftsmc: error: OUT must satisfy a ") and str(target) in line
    assert {"fifo": "a FIFO", "device": "a character device",
            "symlink": "not a symbolic link"}[kind] in line
    assert os.lstat(target).st_mode == mode and victim.read_text() == "keep me"
    assert not list(target.parent.glob(f".{target.name}.*.partial"))


def test_overwrite_keeps_the_old_run_when_the_new_one_is_refused(finished_run, capsys):
    before = _contents(finished_run)
    capsys.readouterr()
    for argv in ([*VDP, "--set", "gains.kappa=-1"],
                 ["run", "swingup", "--backend", "hardware", "--port", "/dev/no-such-port"]):
        assert main([*argv, "--out", str(finished_run), "--overwrite"]) == 2
        _one_error_line(capsys)
        assert _contents(finished_run) == before


def test_overwrite_keeps_the_old_run_when_the_disk_fills_during_the_new_one(finished_run):
    """A file-size limit (RLIMIT_FSIZE, a full disk as the writer sees it: EFBIG) stops the
    new run's log; the old run.mcap and summary.json stay byte for byte, and nothing of the
    new run is left beside them."""
    before = _contents(finished_run)

    def small_files():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of a killed process
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))

    proc = subprocess.run([sys.executable, "-m", "ftsmc.cli.main", "run", "vdp", "--duration",
                           "2", "--no-progress", "--out", str(finished_run), "--overwrite"],
                          capture_output=True, text=True, preexec_fn=small_files, cwd=ROOT,
                          timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert "File too large" in proc.stderr
    assert _contents(finished_run) == before


def test_overwrite_replaces_the_old_run_once_the_new_one_is_complete(finished_run):
    old_summary = (finished_run / "summary.json").read_text()
    assert main([*VDP, "--out", str(finished_run), "--overwrite", "--seed", "7",
                 "--no-log"]) == 0
    # The new run wrote no log: the old one does not stay beside the new summary.
    assert sorted(p.name for p in finished_run.iterdir()) == ["scenario.json", "summary.json"]
    assert (finished_run / "summary.json").read_text() != old_summary
    assert '"seed": 7' in (finished_run / "summary.json").read_text()


def test_a_killed_overwrite_runs_leftover_is_discarded_by_the_next_one(finished_run):
    leftover = finished_run / ".ftsmc-new-killed"
    leftover.mkdir()
    (leftover / "run.mcap").write_bytes(b"half a log")
    assert main([*VDP, "--out", str(finished_run), "--overwrite"]) == 0
    assert sorted(p.name for p in finished_run.iterdir()) == ["run.mcap", "scenario.json",
                                                               "summary.json"]


def test_writers_never_follow_a_link_planted_in_the_output_folder(finished_run, tmp_path,
                                                                  capsys):
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    # The temporary name the summary was once written through, and the lock file.
    (finished_run / ".summary.json.tmp").symlink_to(victim)
    assert main([*VDP, "--out", str(finished_run), "--overwrite"]) == 0
    assert victim.read_text() == "keep me"
    (finished_run / ".summary.json.tmp").unlink()
    (finished_run / ".ftsmc-run.lock").symlink_to(victim)
    capsys.readouterr()
    assert main([*VDP, "--out", str(finished_run), "--overwrite"]) == 2
    assert "not a symbolic link" in _one_error_line(capsys)
    assert victim.read_text() == "keep me"


def test_refused_runs_create_no_output_folder(tmp_path, capsys):
    calibration = tmp_path / "calibration-folder"
    calibration.mkdir()
    cases = {
        "missing port": ["run", "swingup", "--backend", "hardware", "--port", "/dev/nope"],
        "calibration folder": ["run", "swingup", "--backend", "hardware", "--port", os.devnull,
                               "--calibration", str(calibration)],
        "bad gain": [*VDP, "--set", "gains.kappa=-1"],
    }
    expected = {"missing port": "--port must satisfy an existing serial port",
                "calibration folder": "--calibration must satisfy a calibration TOML file "
                                      "(this path is a folder)",
                "bad gain": "gains.kappa must satisfy 0 < kappa"}
    for case, argv in cases.items():
        out = tmp_path / f"out-{case.replace(' ', '-')}" / "deep"
        assert main([*argv, "--out", str(out)]) == 2, case
        assert expected[case] in _one_error_line(capsys), case
        assert not out.parent.exists(), case


def test_an_out_that_is_a_file_is_refused_with_exit_2(tmp_path, capsys):
    target = tmp_path / "a-file"
    target.write_text("x")
    assert main([*VDP, "--out", str(target)]) == 2
    assert "--out must satisfy a folder (this path is a file)" in _one_error_line(capsys)
    assert target.read_text() == "x"


def test_scenario_inputs_that_block_or_nest_too_deep_are_refused(tmp_path, capsys):
    fifo = tmp_path / "scenario.toml"
    os.mkfifo(fifo)  # a reader of it would block forever
    assert main(["run", str(fifo)]) == 2
    assert "scenario must satisfy a regular TOML file (this path is a FIFO)" in \
        _one_error_line(capsys)
    deep = tmp_path / "deep.toml"
    deep.write_text("v = " + "[" * 5000 + "]" * 5000 + "\n")
    assert main(["run", str(deep)]) == 2
    assert "nested too deeply" in _one_error_line(capsys)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)


def test_a_scenario_file_named_with_non_ascii_letters_runs(tmp_path):
    scenario = tmp_path / "café-übung.toml"
    scenario.write_text('base = "vdp"\n')
    out = tmp_path / "out"
    assert main(["run", str(scenario), "--duration", "0.2", "--no-progress",
                 "--out", str(out)]) == 0
    assert '"name": "caf_-_bung"' in (out / "scenario.json").read_text()


def test_scenario_json_and_the_log_record_the_duration_and_seed_that_ran(tmp_path):
    import json

    from mcap.reader import make_reader

    out = tmp_path / "out"
    assert main(["run", "pendulum", "--duration", "0.123456789", "--seed", "7", "--no-progress",
                 "--out", str(out)]) == 0
    scenario = json.loads((out / "scenario.json").read_text())
    assert (scenario["duration_s"], scenario["seed"]) == (0.123456789, 7)
    with (out / "run.mcap").open("rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    config = meta["config"]
    config = json.loads(config["json"]) if "json" in config else config
    assert (float(config["duration_s"]), int(config["seed"])) == (0.123456789, 7)
    assert meta["run"]["rerun_command"].endswith("--duration 0.123456789 --seed 7")


@pytest.fixture
def swingup_log(tmp_path) -> Path:
    out = tmp_path / "swing"
    assert main(["run", "swingup", "--duration", "0.5", "--set", "task=none", "--no-progress",
                 "--out", str(out)]) == 0
    return out / "run.mcap"


def test_identify_refuses_broken_and_foreign_logs_in_one_line(swingup_log, finished_run,
                                                              tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(swingup_log.read_bytes()[:20000])
    text = tmp_path / "notes.mcap"
    text.write_text("not a log\n")
    fifo = tmp_path / "fifo.mcap"
    os.mkfifo(fifo)
    cases = {cut: "LOG must satisfy a complete MCAP log (ftsmc log recover",
             text: "must satisfy an MCAP file",
             fifo: "LOG must satisfy a regular MCAP file (this path is a FIFO)",
             finished_run / "run.mcap": "/joint_states must satisfy"}
    capsys.readouterr()
    for log, message in cases.items():
        assert main(["identify", str(log), "--out", str(tmp_path / "fit"),
                     "--no-progress"]) == 2, log
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], (log, err)
    assert not (tmp_path / "fit").exists()


def test_identify_warns_of_a_log_that_is_not_an_excitation(swingup_log):
    from ftsmc.experiment.identification.logdata import read_log

    with pytest.warns(UserWarning, match="recorded with controller law 'supervisor', not the "
                      "excitation"):
        read_log(swingup_log)


def test_identify_refuses_a_link_among_its_outputs_before_the_fit(swingup_log, tmp_path,
                                                                  capsys):
    victim = tmp_path / "victim.html"
    victim.write_text("keep me")
    out = tmp_path / "fit"
    out.mkdir()
    (out / "report.html").symlink_to(victim)
    assert main(["identify", str(swingup_log), "--out", str(out), "--no-progress"]) == 2
    assert "--out: report.html must satisfy a path that is not a symbolic link" in \
        _one_error_line(capsys)
    assert victim.read_text() == "keep me"


def test_examples_force_never_writes_through_a_link(tmp_path, capsys):
    from ftsmc.cli.examples import example_files

    victim = tmp_path / "victim.toml"
    victim.write_text("keep me")
    dest = tmp_path / "ex"
    first = example_files()[0]
    (dest / first).parent.mkdir(parents=True)
    (dest / first).symlink_to(victim)
    assert main(["examples", str(dest), "--force"]) == 2
    assert "DIR must satisfy a path that is not a symbolic link" in _one_error_line(capsys)
    assert victim.read_text() == "keep me"
