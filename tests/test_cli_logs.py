"""Every headless run writes an MCAP log that a reader reads back; log info/recover; view."""

import json
import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader

from ftsmc.cli.main import main

ROOT = Path(__file__).resolve().parents[1]


def test_run_writes_a_self_describing_mcap_log(tmp_path, capsys):
    assert main(["run", "swingup", "--duration", "1", "--seed", "3", "--set", "task=none",
                 "--out", str(tmp_path),
                 "--no-progress"]) == 0
    log = tmp_path / "run.mcap"
    assert f"log: {log}" in capsys.readouterr().out
    with log.open("rb") as f:
        reader = make_reader(f)
        counts: dict[str, int] = {}
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = [a.name for a in reader.iter_attachments()]
    assert counts["/joint_states"] == counts["/tf"] == counts["/controller"] == 1000
    assert counts["/robot_description"] == 1 and counts["/metrics"] == 1
    assert metadata["run"]["scenario"] == "swingup" and metadata["run"]["seed"] == "3"
    assert "--seed 3" in metadata["run"]["rerun_command"]
    assert json.loads(metadata["config"]["json"] if "json" in metadata["config"]
                      else json.dumps(metadata["config"])) is not None
    assert "model.xml" in attachments


def test_no_log_writes_no_file(tmp_path):
    assert main(["run", "vdp", "--duration", "0.5", "--out", str(tmp_path), "--no-log",
                 "--no-progress"]) == 0
    assert not (tmp_path / "run.mcap").exists() and (tmp_path / "summary.json").exists()


def test_log_info_and_recover_of_a_truncated_log(tmp_path):
    assert main(["run", "pendulum", "--duration", "2", "--out", str(tmp_path),
                 "--no-progress"]) == 0
    log = tmp_path / "run.mcap"
    info = subprocess.run([sys.executable, "-m", "ftsmc.cli.main", "log", "info", str(log)],
                          capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert info.returncode == 0 and "/controller" in info.stdout and "2000" in info.stdout
    # A run killed mid-way leaves 0.1 s chunks (a finished log is compacted into few).
    from ftsmc.io import RunInfo
    from ftsmc.io.mcap_log import McapSink

    whole = tmp_path / "whole.mcap"
    sink = McapSink(whole, compact=False)
    sink.start(("t", "x1", "x2"), RunInfo("killed", geometry=None))
    for k in range(2000):
        sink.log_row((k * 1e-3, 0.5 * k, -0.5 * k))
    sink.finish({})
    data = whole.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    fixed = tmp_path / "fixed.mcap"
    rec = subprocess.run([sys.executable, "-m", "ftsmc.cli.main", "log", "recover", str(cut),
                          str(fixed)], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert rec.returncode == 0, rec.stderr
    kept = int(rec.stdout.split()[1])
    with fixed.open("rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages())
    assert n == kept and 0 < kept < 3 * 2000


def test_view_save_converts_headless(tmp_path):
    assert main(["run", "vdp", "--duration", "0.5", "--out", str(tmp_path),
                 "--no-progress"]) == 0
    out = tmp_path / "view.rrd"
    assert main(["view", str(tmp_path / "run.mcap"), "--save", str(out)]) == 0
    assert out.stat().st_size > 1000
    assert out.read_bytes()[:4] in (b"RRF2", b"RRF0", b"RRF1")


def test_safety_events_and_mode_switches_reach_the_log(tmp_path):
    """A 12 N force limit under a controller that believes 20 N makes the swing-up clamp:
    clamping episodes (not every clamped step) and the catch appear on /events, decoded by the
    ROS 2 reader. (Without controller.u_limit the controller takes the plant's 12 N.)"""
    from mcap_ros2.decoder import DecoderFactory

    assert main(["run", "swingup", "--duration", "4", "--out", str(tmp_path), "--no-progress",
                 "--set", "plant_options.force_limit_n=12.0",
                 "--set", "controller.u_limit=20.0"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    with (tmp_path / "run.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        texts = [m.msg for _, _, _, m in reader.iter_decoded_messages(topics=["/events"])]
    clamp_events = [t for t in texts if t.startswith("clamped")]
    assert summary["guard"]["clamped"] > len(clamp_events) >= 2
    assert any("swing-up -> balance" in t for t in texts)
