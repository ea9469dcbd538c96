"""Rerun: its own MCAP importer and .rrd tools on our logs, the live sink, and a real viewer.

Every check goes through Rerun's own code: ``rerun mcap convert`` / ``rerun mcap check`` on
MCAP logs, ``rerun rrd stats`` / ``rerun rrd print`` on recordings, and the native viewer
under Xvfb with Mesa's software Vulkan driver (Debian packages ``xvfb xauth
mesa-vulkan-drivers``, see ``docs/logging.md``): plain ``rerun RUN.mcap`` probed through
Rerun's viewer-control API (``rerun.Viewer``: state, screenshots of the 3D view), and the
project blueprint through the viewer's own ``--screenshot-to``.
"""

from __future__ import annotations

import collections
import contextlib
import io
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
from ftsmc.io.mcap_info import info  # noqa: E402
from ftsmc.io.mcap_log import CHUNK_BYTES  # noqa: E402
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


def _chunk_sizes(path: Path) -> list[int]:
    """Uncompressed size of every chunk of a finished log, in file order [bytes]."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return [c.uncompressed_size for c in
            sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)]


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
    for arr in ("position", "velocity", "effort"):
        assert rows[f"/joint_states/{arr}"]["Scalars:scalars"] == N
    # The scene is posed at the display rate, as a live run poses it.
    assert rows["/tf"]["Transform3D:quaternion"] == 2 * int(DURATION_S * 50)
    assert rows["/phase/e1_e2"]["Points2D:positions"] == int(DURATION_S * 50)
    assert rows["/force"]["Arrows3D:vectors"] == int(DURATION_S * 50)
    assert rows["/events"]["TextLog:text"] == len(EVENTS)
    assert rows["/metrics"]["TextDocument:text"] == 1
    entities = stats_entities(out)
    assert "/time_panel" in entities and URDF_VISUALS <= entities
    assert "/robot_description" in entities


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


def _start_stock_viewer(target: Path, log: Path, displayfd: list[int]):
    """One try: Xvfb on a display of its own, then ``rerun --port P TARGET`` on it; returns
    ``(xvfb, viewer, client)``, or ``(xvfb, viewer, None)`` if the viewer exited first.

    The read end of Xvfb's ``-displayfd`` pipe is appended to ``displayfd`` and must stay open
    until Xvfb has ended: Xvfb writes its display number again at every server reset (when its
    last client disconnects, as the viewer's first probe connection does), and a write to a
    closed pipe is fatal to it ("Cannot write display number to fd", seen in 3 of 8 starts when
    the pipe was closed after the first read; the viewer then fails with "Failed to open
    connection to X server")."""
    import rerun as rr

    read_end, write_end = os.pipe()
    displayfd.append(read_end)
    xvfb = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write_end), "-screen", "0", "1400x900x24", "-nolisten", "tcp"],
        pass_fds=(write_end,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write_end)
    display = os.read(read_end, 16).decode().strip()  # written once the server is up
    assert display, "Xvfb did not start"
    port = _free_port()
    with open(log, "a") as err:
        viewer = subprocess.Popen(
            [RERUN, "--port", str(port), "--window-size", "1280x800", str(target)],
            stdout=subprocess.DEVNULL, stderr=err,
            env={**os.environ, "DISPLAY": f":{display}", "WGPU_BACKEND": "vulkan"})
    # The port accepts before the viewer serves its control API (a "transport error" on a
    # loaded machine): retry the connection for up to a minute while the viewer lives.
    deadline = time.monotonic() + 60.0
    while viewer.poll() is None:
        try:
            wait_for_port("127.0.0.1", port, timeout_s=5)
            return xvfb, viewer, rr.Viewer.connect(f"rerun+http://127.0.0.1:{port}/proxy")
        except (ConnectionError, TimeoutError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)
    return xvfb, viewer, None


@contextlib.contextmanager
def _stock_viewer(target: Path, log: Path):
    """``rerun --port P TARGET``, Rerun's own viewer with nothing of ours loaded, in an Xvfb
    display of its own; yields a ``rerun.Viewer`` client of Rerun's viewer-control API (which
    asks for state and screenshots and changes nothing in how the viewer loads).

    Up to three tries, each logged: a viewer that exits at start is started again."""
    procs: list[subprocess.Popen] = []
    displayfd: list[int] = []
    try:
        for _ in range(3):
            xvfb, viewer, client = _start_stock_viewer(target, log, displayfd)
            procs += [viewer, xvfb]
            if client is not None:
                break
            for proc in (viewer, xvfb):
                proc.terminate()
                proc.wait(timeout=30)
        assert client is not None, f"the viewer exited three times; see {log}"
        yield client
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=30)
        for fd in displayfd:  # only now: Xvfb has ended (see _start_stock_viewer)
            os.close(fd)


def _pole_below_cart_px(png: bytes) -> float | None:
    """How far the orange rod's centroid lies below the blue cart's in a screenshot [px]
    (negative: above); None if either is missing (fewer than 40 pixels)."""
    import matplotlib.image as mpimg

    img = (mpimg.imread(io.BytesIO(png), format="png")[..., :3] * 255).astype(np.int32)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    pole = (r > 170) & (g > 90) & (g < 190) & (b < 90) & (r - b > 120)
    cart = (b > 150) & (r < 120) & (b - r > 60)
    if pole.sum() < 40 or cart.sum() < 40:
        return None
    return float(np.nonzero(pole)[0].mean() - np.nonzero(cart)[0].mean())


def _wait_for_the_model(viewer, deadline_s: float) -> float:
    """Seconds until the viewer has loaded everything and its 3D view draws the cart-pole."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < deadline_s:
        time.sleep(1.0)
        try:
            state = viewer.get_state()
            views = [v for v in state.views if v.view_class == "3D"]
            if views and not state.loading and \
                    _pole_below_cart_px(viewer.take_screenshot(views[0].view_id)) is not None:
                return time.monotonic() - t0
        except ConnectionError:  # still starting, or a view the layout just replaced
            continue
    raise AssertionError(f"no cart-pole in the 3D view within {deadline_s} s")


def _pose_at(viewer, t_s: float) -> float | None:
    viewer.set_time("message_log_time", timestamp=t_s, play_state="paused")
    view = next(v for v in viewer.get_state().views if v.view_class == "3D")
    return _pole_below_cart_px(viewer.take_screenshot(view.view_id))


@pytest.fixture(scope="module")
def swingup_log(tmp_path_factory) -> Path:
    """``ftsmc run swingup`` as a user runs it: the default 20 s at 1 kHz."""
    out = tmp_path_factory.mktemp("swingup")
    run = subprocess.run([sys.executable, "-m", "ftsmc.cli", "run", "swingup", "--no-progress",
                          "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    return out / "run.mcap"


@pytest.mark.slow
@needs_display
def test_real_viewer_shows_the_cart_pole_of_a_plain_mcap(swingup_log, tmp_path):
    """Plain ``rerun RUN.mcap`` on the default 20 s swing-up log: once loaded, Rerun's
    heuristic 3D view draws the model, posed by ``/tf``: hanging below the cart at t = 0,
    balanced above it at t = 19 s. The deadline only bounds the test (measured: well under a
    minute on a loaded 2-core machine, ``docs/logging.md``)."""
    # Compacted as `ftsmc run` writes it: bounded chunks, the URDF's first chunk on its own.
    sizes = _chunk_sizes(swingup_log)
    assert len(sizes) > 10 and max(sizes) <= CHUNK_BYTES and sizes[0] < 16 << 10, sizes
    with _stock_viewer(swingup_log, tmp_path / "viewer.log") as viewer:
        waited = _wait_for_the_model(viewer, deadline_s=240.0)
        print(f"cart-pole drawn {waited:.1f} s after the viewer started")
        hanging, upright = _pose_at(viewer, 0.0), _pose_at(viewer, 19.0)
    assert hanging is not None and hanging > 10.0, hanging
    assert upright is not None and upright < -10.0, upright


def test_rerun_imports_the_model_last_after_one_data_chunk_per_entity_and_mcap_chunk(tmp_path):
    """What compaction trades: Rerun's MCAP importer sends the URDF geometry after every other
    chunk it makes (its decoders each go through the whole file, then the URDF is extracted),
    one Rerun chunk per entity and MCAP chunk, wherever the URDF sits in the file; the viewer
    ingests at least one such chunk a frame. A default-length log (20 s at 1 kHz) is a first
    chunk of its own (definitions and URDF) and chunks of at most CHUNK_BYTES, so what comes
    ahead of the model is bounded by the number of those chunks times the entities."""
    log = tmp_path / "long.mcap"
    write_run(log, synthetic_rows(20.0), EVENTS, compact=True)
    sizes = _chunk_sizes(log)
    assert max(sizes) <= CHUNK_BYTES and sizes[0] < 16 << 10
    assert len(sizes) == info(log)["chunk_count"] <= 2 + sum(sizes) // (CHUNK_BYTES * 9 // 10)
    rrd = tmp_path / "long.rrd"
    rerun("mcap", "convert", str(log), "-o", str(rrd))
    order = [(m.group(2), int(re.sub(r"\D", "", m.group(1))))
             for m in map(CHUNK_LINE.match, rerun("rrd", "print", str(rrd)).splitlines()) if m]
    model = [i for i, (entity, _) in enumerate(order) if entity.startswith("/cart_pendulum")]
    data = [i for i, (_, rows) in enumerate(order) if rows > 1]
    assert len(model) >= len(URDF_VISUALS) and min(model) > max(data)
    per_entity = collections.Counter(order[i][0] for i in data)
    assert len(per_entity) <= 12 and max(per_entity.values()) <= len(sizes), per_entity
    assert min(model) <= 12 * len(sizes), order[: min(model)]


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
