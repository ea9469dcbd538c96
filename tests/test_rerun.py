"""Rerun: its own MCAP importer and .rrd tools on our logs, the live sink, and a real viewer.

Every check goes through Rerun's own code: ``rerun mcap convert`` / ``rerun mcap check`` on
MCAP logs, ``rerun rrd stats`` / ``rerun rrd print`` on recordings, and the native viewer
rendering a screenshot under Xvfb with Mesa's software Vulkan driver (Debian packages
``xvfb xauth mesa-vulkan-drivers``, see ``docs/logging.md``).
"""

from __future__ import annotations

import collections
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_mcap_log import FIELDS, run_info, synthetic_rows, write_run  # noqa: E402

from ftsmc.io.blueprint import figure_series  # noqa: E402
from ftsmc.io.mcap_log import McapSink  # noqa: E402
from ftsmc.io.rerun_live import RerunSink, rerun_binary, wait_for_port  # noqa: E402
from ftsmc.io.rerun_view import read_controller, view  # noqa: E402

RERUN = rerun_binary()
DURATION_S = 2.0
N = int(DURATION_S / 1e-3)
EVENTS = [(0.5, "safety_clamp", "force limited"), (1.0, "mode", "swing_up -> balance")]
URDF_VISUALS = {
    "/cart_pendulum/visual_geometries/world/rail",
    "/cart_pendulum/visual_geometries/world/stop_neg",
    "/cart_pendulum/visual_geometries/world/stop_pos",
    "/cart_pendulum/visual_geometries/cart/cart",
    "/cart_pendulum/visual_geometries/pole/pole",
}
CHUNK_LINE = re.compile(
    r"^Chunk\(\S+\) with ([\d\s,]+) rows \(.*?\) - (\S+) - data columns: \[(.*)\]"
)


def rerun(*args: str, timeout: float = 120) -> str:
    out = subprocess.run([RERUN, *args], capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def entity_rows(rrd: Path) -> dict[str, collections.Counter]:
    """``entity -> {component: rows}`` from ``rerun rrd print`` (data chunks only)."""
    rows: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for line in rerun("rrd", "print", str(rrd)).splitlines():
        m = CHUNK_LINE.match(line)
        if m:
            n = int(re.sub(r"\D", "", m.group(1)))
            for component in m.group(3).split():
                rows[m.group(2)][component] += n
    return rows


def stats_entities(rrd: Path) -> set[str]:
    """Entity paths listed by ``rerun rrd stats``."""
    text = rerun("rrd", "stats", str(rrd))
    block = text.split("Num chunks per entity", 1)[1].split("\n\n", 1)[0]
    return {line.split(":")[0] for line in block.splitlines() if line.startswith("/")}


@pytest.fixture(scope="module")
def mcap_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    write_run(path, synthetic_rows(DURATION_S), EVENTS)
    return path


def test_rerun_imports_the_mcap_log(mcap_log, tmp_path):
    check = rerun("mcap", "check", str(mcap_log))
    for topic in ("/joint_states", "/tf", "/controller", "/robot_description", "/events"):
        assert re.search(rf"^ok\s+\d+\s+\d+\s+{re.escape(topic)}\s", check, re.M), check
    rrd = tmp_path / "converted.rrd"
    rerun("mcap", "convert", str(mcap_log), "-o", str(rrd))
    entities = stats_entities(rrd)
    assert URDF_VISUALS <= entities
    assert {"/joint_states/position", "/joint_states/velocity", "/joint_states/effort",
            "/controller/position", "/tf", "/events", "/metrics", "/robot_description",
            "/__mcap_metadata", "/__mcap_attachments"} <= entities
    rows = entity_rows(rrd)
    for entity in ("/joint_states/position", "/joint_states/velocity", "/joint_states/effort",
                   "/controller/position"):
        assert rows[entity]["Scalars:scalars"] == N, entity
        assert rows[entity]["SeriesLines:names"] == N, entity
    assert rows["/tf"]["Transform3D:quaternion"] == 2 * N  # world->cart, cart->pole
    assert rows["/events"]["TextLog:text"] == len(EVENTS)
    assert rows["/metrics"]["TextDocument:text"] == 1
    assert rows["/robot_description"]["TextDocument:text"] == 1
    assert rows["/cart_pendulum/visual_geometries/pole/pole"]["Cylinders3D:lengths"] == 1
    assert rows["/cart_pendulum/visual_geometries/cart/cart"]["Boxes3D:half_sizes"] == 1
    assert rows["/__mcap_metadata"]["run"] == 1
    # Only the two JointState topics make scalar entities: at most Rerun's 8 auto-spawned
    # time-series views, so plain `rerun RUN.mcap` shows all of them, joint plots included.
    scalar_entities = [e for e, c in rows.items() if c["Scalars:scalars"]]
    assert len(scalar_entities) == 6 <= 8


def test_recovered_log_imports_too(mcap_log, tmp_path):
    from ftsmc.io.mcap_log import info, recover

    whole = tmp_path / "whole.mcap"  # the 0.1 s chunks a killed run leaves
    write_run(whole, synthetic_rows(DURATION_S), EVENTS, compact=False)
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(whole.read_bytes()[: whole.stat().st_size * 2 // 3])
    fixed = tmp_path / "fixed.mcap"
    kept = recover(torn, fixed).kept
    rrd = tmp_path / "fixed.rrd"
    rerun("mcap", "convert", str(fixed), "-o", str(rrd))
    rows = entity_rows(rrd)
    d = info(fixed)
    n = rows["/controller/position"]["Scalars:scalars"]
    assert 0 < n < N
    assert n == d["channels"]["/controller"]["messages"]
    assert kept == d["message_count"]
    assert rows["/tf"]["Transform3D:quaternion"] == 2 * n


def test_rerun_sink_save_mode_matches_the_mcap_entities(mcap_log, tmp_path):
    path = tmp_path / "live.rrd"
    sink = RerunSink("save", path=path, display_rate_hz=50.0)
    sink.start(FIELDS, run_info())
    pending = list(EVENTS)
    for r in synthetic_rows(DURATION_S):
        sink.log_row(r)
        while pending and pending[0][0] <= r[0]:
            sink.log_event(*pending.pop(0))
    sink.finish({"ise": 1.0})
    sink.finish({"ise": 2.0})  # idempotent
    rows = entity_rows(path)
    frames = int(DURATION_S * 50)
    assert rows["/controller/position"]["Scalars:scalars"] == N
    for arr in ("position", "velocity", "effort"):
        assert rows[f"/joint_states/{arr}"]["Scalars:scalars"] == N
    assert rows["/tf"]["Transform3D:quaternion"] == 2 * frames  # decimated to 50 Hz
    assert rows["/force"]["Arrows3D:vectors"] == frames
    assert rows["/phase/e1_e2"]["Points2D:positions"] == frames
    assert rows["/phase/s_sdot"]["Points2D:positions"] == frames
    assert rows["/events"]["TextLog:text"] == len(EVENTS)
    assert rows["/metrics"]["TextDocument:text"] == 1
    entities = stats_entities(path)
    assert URDF_VISUALS <= entities
    assert "/time_panel" in entities  # the blueprint travels with the recording
    # Same entity paths as Rerun's import of the MCAP log: one blueprint serves both.
    converted = tmp_path / "converted.rrd"
    rerun("mcap", "convert", str(mcap_log), "-o", str(converted))
    shared = {"/controller/position", "/joint_states/position", "/tf", "/events", "/metrics",
              "/robot_description", *URDF_VISUALS}
    assert shared <= stats_entities(converted)


def test_view_save_converts_a_log_headless_with_the_blueprint(mcap_log, tmp_path):
    fields, data = read_controller(mcap_log)
    assert fields == list(FIELDS)
    np.testing.assert_array_equal(data[:, 1:], np.array(synthetic_rows(DURATION_S))[:, 1:])
    out = view(mcap_log, save=tmp_path / "view.rrd")
    assert out == tmp_path / "view.rrd"
    rows = entity_rows(out)
    assert rows["/controller/position"]["Scalars:scalars"] == N  # the whole log imported
    assert rows["/tf"]["Transform3D:quaternion"] == 2 * N
    assert rows["/phase/e1_e2"]["Points2D:positions"] == int(DURATION_S * 50)
    assert rows["/force"]["Arrows3D:vectors"] == int(DURATION_S * 50)
    entities = stats_entities(out)
    assert "/time_panel" in entities and URDF_VISUALS <= entities


def test_figures_cover_every_field():
    shown = [f for _, fields in figure_series(FIELDS) for f in fields]
    assert sorted(shown) == sorted(FIELDS[1:])
    keys = [fig.key for fig, _ in figure_series(FIELDS)]
    assert keys[:5] == ["theta", "theta_dot", "u", "s", "adaptation"]
    vdp = figure_series(("t", "x1", "x2", "u", "ref", "s"))
    assert [(fig.key, f) for fig, f in vdp] == [
        ("theta", ["x1", "ref"]), ("theta_dot", ["x2"]), ("u", ["u"]), ("s", ["s"])]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_rerun_sink_connect_mode_streams_to_a_server(tmp_path):
    port = _free_port()
    received = tmp_path / "received.rrd"
    server = subprocess.Popen(
        [RERUN, "--bind", "127.0.0.1", "--port", str(port), "--save", str(received)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        wait_for_port("127.0.0.1", port)
        sink = RerunSink("connect", url=f"rerun+http://127.0.0.1:{port}/proxy")
        sink.start(FIELDS, run_info())
        rows = synthetic_rows(0.5)
        for r in rows:
            sink.log_row(r)
        sink.finish({})
        deadline = time.monotonic() + 20
        n = 0
        while time.monotonic() < deadline:
            time.sleep(0.3)
            if received.exists() and received.stat().st_size:
                n = entity_rows(received)["/controller/position"]["Scalars:scalars"]
                if n == len(rows):
                    break
        assert n == len(rows)
    finally:
        server.terminate()
        server.wait(timeout=10)


def _non_loopback_ip() -> str | None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("10.255.255.255", 1))
            ip = s.getsockname()[0]
        except OSError:
            return None
    return None if ip.startswith("127.") else ip


def test_rerun_sink_serve_mode_hosts_grpc_and_web_viewer_on_localhost():
    grpc, web = _free_port(), _free_port()
    sink = RerunSink("serve", grpc_port=grpc, web_port=web)
    sink.start(FIELDS, run_info())
    try:
        for r in synthetic_rows(0.2):
            sink.log_row(r)
        sink.finish({})
        wait_for_port("127.0.0.1", web)
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as resp:
            assert resp.status == 200
            assert b"<html" in resp.read(4096).lower()
        assert sink.server.poll() is None  # still serving after the run
        ip = _non_loopback_ip()
        if ip is not None:  # bound to 127.0.0.1 only
            for port in (grpc, web):
                with pytest.raises(OSError):
                    socket.create_connection((ip, port), timeout=1).close()
    finally:
        sink.stop_server()


def _software_vulkan_available() -> bool:
    icd_dirs = [Path("/usr/share/vulkan/icd.d"), Path("/etc/vulkan/icd.d")]
    has_icd = any(d.is_dir() and any(d.glob("*lvp*")) for d in icd_dirs)
    return has_icd and shutil.which("xvfb-run") is not None


needs_display = pytest.mark.skipif(
    not _software_vulkan_available(),
    reason="needs the Debian packages xvfb xauth mesa-vulkan-drivers (software Vulkan)",
)


def _screenshot(target: Path, png: Path) -> np.ndarray:
    """Start the real viewer on ``target`` under Xvfb and return its screenshot (RGB 0-255)."""
    proc = subprocess.run(
        ["xvfb-run", "-a", "-s", "-screen 0 1400x900x24", RERUN, "--port", "auto",
         "--window-size", "1280x800", "--screenshot-to", str(png), str(target)],
        capture_output=True, text=True, timeout=180,
        env={**os.environ, "WGPU_BACKEND": "vulkan"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    import matplotlib.image as mpimg

    return (mpimg.imread(png)[..., :3] * 255).astype(np.int32)


def _colour_counts(img: np.ndarray, x: tuple[float, float], y: tuple[float, float]) -> dict:
    """Pixels of each URDF colour inside a window region given as fractions of its size."""
    h, w = img.shape[:2]
    sub = img[int(y[0] * h) : int(y[1] * h), int(x[0] * w) : int(x[1] * w)]
    r, g, b = sub[..., 0], sub[..., 1], sub[..., 2]
    return {
        "pole": int(((r > 170) & (g > 90) & (g < 190) & (b < 90) & (r - b > 120)).sum()),
        "cart": int(((b > 150) & (r < 120) & (b - r > 60)).sum()),
        "stop": int(((r > 150) & (g < 100) & (b < 100)).sum()),
    }


@pytest.mark.slow
@needs_display
def test_real_viewer_shows_the_cart_pole_of_a_plain_mcap(mcap_log, tmp_path):
    """``rerun RUN.mcap`` alone: no project code, Rerun's heuristic layout.

    The heuristic layout puts the views in no fixed order, so the check is by colour over the
    whole viewport (side panels and notifications excluded), against a control log of the
    same rows without URDF and ``/tf``: the orange rod is there only with the model.
    """
    viewport = ((0.16, 0.73), (0.05, 0.69))
    img = _screenshot(mcap_log, tmp_path / "plain.png")
    assert img.std() > 10.0  # not blank
    with_model = _colour_counts(img, *viewport)
    control = tmp_path / "no_model.mcap"
    sink = McapSink(control)
    sink.start(FIELDS, run_info(geometry=None))
    for r in synthetic_rows(DURATION_S):
        sink.log_row(r)
    sink.finish({})
    without = _colour_counts(_screenshot(control, tmp_path / "no_model.png"), *viewport)
    # Plot lines are the same in both; only the model adds the rod's pixels.
    assert with_model["pole"] > without["pole"] + 40, (with_model, without)


@pytest.mark.slow
@needs_display
def test_real_viewer_shows_the_project_blueprint(mcap_log, tmp_path):
    rrd = view(mcap_log, save=tmp_path / "view.rrd")
    img = _screenshot(rrd, tmp_path / "blueprint.png")
    assert img.std() > 10.0
    scene = _colour_counts(img, (0.0, 0.39), (0.05, 0.48))  # the 3D view, left column top
    assert scene["pole"] > 150 and scene["cart"] > 300 and scene["stop"] > 30, scene
    phase = _colour_counts(img, (0.0, 0.39), (0.52, 0.80))  # e1-e2 (blue), s-sdot (orange)
    assert phase["cart"] > 100 and phase["pole"] > 100, phase


def _pids_with_cmdline(*parts: str) -> list[int]:
    pids = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                argv = (proc / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if all(p.encode() in argv for p in parts):
                pids.append(int(proc.name))
    return pids


SPAWN_CHILD = """
import sys
sys.path.insert(0, {tests!r})
from test_mcap_log import FIELDS, run_info, synthetic_rows
from ftsmc.io.rerun_live import RerunSink, wait_for_port
sink = RerunSink("spawn", grpc_port={port})
sink.start(FIELDS, run_info())
for r in synthetic_rows(0.5):
    sink.log_row(r)
sink.finish({{}})
wait_for_port("127.0.0.1", {port})
print("viewer listening", flush=True)
"""


@pytest.mark.slow
@needs_display
def test_rerun_sink_spawn_mode_starts_a_native_viewer():
    port = _free_port()
    code = SPAWN_CHILD.format(tests=str(Path(__file__).resolve().parent), port=port)
    try:
        proc = subprocess.run(["xvfb-run", "-a", sys.executable, "-c", code],
                              capture_output=True, text=True, timeout=120)
        assert "viewer listening" in proc.stdout, proc.stderr[-3000:]
    finally:
        # The viewer dies with its X server; make sure of it.
        deadline = time.monotonic() + 10
        while (pids := _pids_with_cmdline("--port", str(port))) and time.monotonic() < deadline:
            time.sleep(0.2)
        for pid in pids:
            os.kill(pid, 15)


def test_make_sink_feeds_mcap_and_rerun_from_one_loop(tmp_path):
    from ftsmc.io import make_sink, run_guard
    from ftsmc.io.mcap_log import info

    mcap, rrd = tmp_path / "run.mcap", tmp_path / "run.rrd"
    with run_guard(make_sink(mcap, rerun_save=rrd)) as sink:
        sink.start(FIELDS, run_info())
        for r in synthetic_rows(0.5):
            sink.log_row(r)
        sink.finish({"ise": 1.0})
    assert info(mcap)["channels"]["/controller"]["messages"] == 500
    assert entity_rows(rrd)["/controller/position"]["Scalars:scalars"] == 500
