"""README.md as a guide: its library block runs as printed, its exit-code table is the code's,
its picture is there, and it holds no commit hashes, dated runs or a second invocation style."""

import os
import re
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from ftsmc.errors import EXIT_CODES

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _section(title: str) -> str:
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", README, re.S | re.M)
    assert match, f"README has no section '## {title}'"
    return match.group(1)


def test_the_library_block_runs_as_printed_and_prints_its_two_numbers(tmp_path):
    section = _section("The library in ten lines")
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(blocks) == 1
    code = blocks[0]
    assert len(code.strip().splitlines()) <= 10
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    iae_e1, s_last = (float(v) for v in proc.stdout.split())
    # The paper's Example 2 from e1(0) = 0.5: IAE e1 is positive and bounded by a still
    # pendulum's 0.5 rad error over the 20 s, and the sliding variable ends near zero.
    assert 0 < iae_e1 < 0.5 * 20.0
    assert abs(s_last) < 1e-2


def test_the_exit_code_table_is_the_one_in_the_code():
    rows = re.findall(r"^\| (\d+) \| (.*) \|$", _section("Exit codes"), re.M)
    assert {int(code): text for code, text in rows} == EXIT_CODES
    assert [int(code) for code, _ in rows] == list(EXIT_CODES)


def test_the_log_info_codes_are_stated_under_the_table():
    """What tests/test_log_damage.py checks ``log info`` does, in README's words."""
    text = " ".join(_section("Exit codes").split())
    assert "`.venv/bin/ftsmc log info RUN.mcap` has codes of its own" in text
    assert "0 complete, 1 INCOMPLETE or DAMAGED" in text and "2 not a readable MCAP file" in text


def test_ftsmc_help_prints_the_same_codes():
    proc = subprocess.run([sys.executable, "-m", "ftsmc.cli", "--help"], capture_output=True,
                          text=True, timeout=60, check=True)
    listed = re.findall(r"^  (\d+) ", proc.stdout.split("exit codes:")[1], re.M)
    assert [int(c) for c in listed] == list(EXIT_CODES)


def test_the_readme_is_a_guide_not_a_journal():
    lines = README.splitlines()
    assert len(lines) <= 200
    assert not re.search(r"\b[0-9a-f]{7,40}\b", README), "a commit hash in README"
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b|\bUTC\b", README), "a dated run in README"
    quick = re.search(r"## Quick start.*?```sh\n(.*?)```", README, re.S).group(1)
    assert [line.split()[0:2] for line in quick.strip().splitlines()] == \
        [["make", "demo"], ["make", "test"]]
    # One way to call the command: every example line starts with .venv/bin/ftsmc.
    bare = [line for line in re.findall(r"`([^`]*ftsmc [a-z-]+[^`]*)`", README)
            if re.match(r"ftsmc [a-z]", line)]
    assert bare == [], f"examples that call a bare ftsmc: {bare}"


def test_the_picture_is_a_png_of_the_project():
    match = re.search(r"!\[[^\]]+\]\((docs/img/[\w.-]+\.png)\)", README)
    assert match, "README shows no picture"
    data = (ROOT / match.group(1)).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    assert width >= 640 and height >= 360


@pytest.mark.slow
def test_the_picture_script_renders_the_upright_pole(tmp_path):
    out = tmp_path / "rig.png"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "render_readme_picture.py"),
                           "--out", str(out), "--duration", "5", "--width", "320",
                           "--height", "180"], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "MUJOCO_GL": "egl"})
    assert proc.returncode == 0, proc.stderr
    theta = float(re.search(r"theta = (-?[0-9.]+) rad", proc.stdout).group(1))
    assert abs(theta) < 0.05
    assert struct.unpack(">II", out.read_bytes()[16:24]) == (320, 180)
