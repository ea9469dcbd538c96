"""Viewers on a machine without a display: the native viewer is refused at once with what works
there (``--save FILE.rrd``, ``--rerun-serve``), the served viewer takes its ports as flags,
refuses a busy one in one line and prints a URL that answers."""

import os
import re
import signal
import socket
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from ftsmc.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
HEADLESS = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
NO_DISPLAY_LINE = ("must satisfy a display for the native viewer (DISPLAY and WAYLAND_DISPLAY "
                   "are unset); on a headless machine use --save FILE.rrd, or --rerun-serve "
                   "for the web viewer, got 'no display'")


@pytest.fixture(scope="module")
def a_log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("log") / "run"
    assert main(["run", "pendulum", "--duration", "0.3", "--no-progress", "--out",
                 str(out)]) == 0
    return out / "run.mcap"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("argv", [["view", "LOG"], ["run", "vdp", "--rerun", "--out", "OUT"]])
def test_no_display_is_one_line_naming_save_and_serve_and_exit_2(a_log, tmp_path, argv):
    """Without DISPLAY the refusal comes before the viewer's packages are even imported (they
    took about 23 s of Rust errors to fail before)."""
    argv = [str(a_log) if a == "LOG" else str(tmp_path / "out") if a == "OUT" else a
            for a in argv]
    code = ("import sys, ftsmc.cli.main as m\n"
            f"rc = m.main({argv!r})\n"
            "print('imported:', ' '.join(x for x in ('rerun', 'mujoco') if x in sys.modules))\n"
            "sys.exit(rc)")
    proc = subprocess.run([sys.executable, "-c", code], env=HEADLESS, cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    flag = "view" if argv[0] == "view" else "--rerun"
    assert proc.stderr.strip().splitlines() == [f"ftsmc: error: {flag} {NO_DISPLAY_LINE}"]
    assert proc.stdout.strip() == "imported:"  # nothing of Rerun or MuJoCo was loaded
    assert not (tmp_path / "out").exists()


def test_served_view_answers_at_its_url_and_a_busy_port_is_refused(a_log, capsys):
    grpc, web = _free_port(), _free_port()
    ports = ["--rerun-grpc-port", str(grpc), "--rerun-web-port", str(web)]
    assert main(["view", str(a_log), "--rerun-serve", *ports]) == 0
    out, err = capsys.readouterr()
    url = out.strip().splitlines()[-1]
    assert url == f"http://127.0.0.1:{web}/?url=rerun+http://127.0.0.1:{grpc}/proxy"
    pid = int(re.search(r"server pid (\d+)", err).group(1))
    try:
        with urllib.request.urlopen(url, timeout=30) as page:
            assert page.status == 200 and b"<html" in page.read(4096).lower()
        # A second server on the same ports: refused before anything starts, in one line.
        for argv in (["view", str(a_log), "--rerun-serve", *ports],
                     ["run", "vdp", "--duration", "0.1", "--rerun-serve", *ports]):
            assert main(argv) == 2
            assert capsys.readouterr().err.strip().splitlines() == [
                f"ftsmc: error: --rerun-grpc-port must satisfy a free port on 127.0.0.1 "
                f"(another program listens on it), got {grpc}"]
    finally:
        os.killpg(pid, signal.SIGTERM)


@pytest.mark.parametrize(("argv", "message"), [
    (["--rerun-grpc-port", "9999"],
     "--rerun-grpc-port must satisfy only with --rerun-serve, got 9999"),
    (["--rerun-serve", "--rerun-grpc-port", "0"],
     "--rerun-grpc-port must satisfy a TCP port, 1 <= port <= 65535, got 0"),
    (["--rerun-serve", "--rerun-grpc-port", "5555", "--rerun-web-port", "5555"],
     "--rerun-web-port must satisfy a port other than --rerun-grpc-port, got 5555"),
])
def test_serve_port_flags_are_checked_in_one_line(a_log, tmp_path, capsys, argv, message):
    for command in (["view", str(a_log)], ["run", "vdp", "--out", str(tmp_path / "o")]):
        assert main([*command, *argv]) == 2
        assert capsys.readouterr().err.strip().splitlines() == [f"ftsmc: error: {message}"]
    assert not (tmp_path / "o").exists()
