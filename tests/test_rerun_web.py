"""The ``--rerun-serve`` web viewer in a real browser: headless Chromium shows the cart-pole and
the plots of a swing-up run.

The run is the ``swingup`` scenario for 4 s (caught at 2.8 s) through the same sink that
``ftsmc run swingup --rerun-serve`` builds, on free ports; Chromium (the Debian package, see
``scripts/install_system_deps.sh``) opens the URL the sink prints, and its DevTools protocol
takes the screenshot. The check is by colour, in the regions of the project blueprint: the
orange rod of the URDF standing upright on the blue cart between the red end stops in the 3D
view, and the orange and cyan series of the plots.
"""

import base64
import json
import shutil
import socket
import subprocess
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

chromium = shutil.which("chromium")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(chromium is None, reason="needs the Debian package chromium "
                       "(scripts/install_system_deps.sh)"),
]

#: The flags the browser runs with: headless, software rendering, no network of its own.
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu",
                  "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--no-first-run", "--window-size=1280,800")
#: Longest wait for the viewer to load (wasm), connect and draw [s]; a loaded 2-core machine
#: needs about 10 s.
LOAD_TIMEOUT_S = 120.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _served_swingup():
    """A 4 s swing-up streamed to a serve-mode sink; returns the sink (server still up)."""
    from ftsmc.experiment import runner, scenarios
    from ftsmc.experiment.run_record import run_info
    from ftsmc.io.rerun_live import RerunSink

    config = scenarios.load_scenario("swingup")
    built = scenarios.build(config, duration_s=4.0)
    sink = RerunSink("serve", grpc_port=_free_port(), web_port=_free_port())
    try:
        with built.env:
            runner.run_closed_loop(built.env, built.controller, built.reference,
                                   state_keys=built.state_keys, duration_s=built.duration_s,
                                   nominal_model=built.nominal_model, sinks=[sink],
                                   run_info=run_info(built, config))
    except BaseException:
        sink.stop_server()
        raise
    return sink


class _Browser:
    """Headless Chromium on ``url`` with a fresh profile, driven over its DevTools websocket."""

    def __init__(self, url: str, profile: Path):
        self.proc = subprocess.Popen(
            [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
             "--remote-debugging-port=0", url],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = profile / "DevToolsActivePort"  # Chromium writes its port here
        deadline = time.monotonic() + 60
        while not port_file.exists():
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError(f"chromium did not start (exit {self.proc.poll()})")
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=10) as resp:
            page = next(t for t in json.load(resp) if t["type"] == "page")
        #: The DevTools websocket of the page.
        self.devtools_url = page["webSocketDebuggerUrl"]
        self._id = 0

    def screenshot(self, ws) -> np.ndarray:
        """The page as RGB pixels (0-255), over the DevTools websocket ``ws``."""
        from io import BytesIO

        from PIL import Image

        self._id += 1
        ws.send(json.dumps({"id": self._id, "method": "Page.captureScreenshot",
                            "params": {"format": "png"}}))
        while True:
            reply = json.loads(ws.recv(timeout=60))
            if reply.get("id") == self._id:
                break
        png = base64.b64decode(reply["result"]["data"])
        return np.asarray(Image.open(BytesIO(png)).convert("RGB")).astype(np.int32)

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=20)


def _masks(img: np.ndarray, x: tuple[float, float], y: tuple[float, float]) -> dict:
    """Pixels of the URDF and series colours inside a region (fractions of the page)."""
    h, w = img.shape[:2]
    sub = img[int(y[0] * h): int(y[1] * h), int(x[0] * w): int(x[1] * w)]
    r, g, b = sub[..., 0], sub[..., 1], sub[..., 2]
    return {
        "orange": (r > 170) & (g > 90) & (g < 190) & (b < 90) & (r - b > 120),
        "blue": (b > 150) & (r < 120) & (b - r > 60),
        "red": (r > 150) & (g < 100) & (b < 100),
        "cyan": (g > 150) & (b > 150) & (r < 120),
    }


def _measure(img: np.ndarray) -> dict:
    scene = _masks(img, (0.0, 0.40), (0.06, 0.50))  # the 3D view: left column, top
    plots = _masks(img, (0.41, 1.0), (0.06, 0.95))  # the time series: right columns
    ys, xs = np.nonzero(scene["orange"])
    rod_w = int(np.ptp(xs)) + 1 if len(xs) else 0
    rod_h = int(np.ptp(ys)) + 1 if len(ys) else 0
    return {"rod": int(scene["orange"].sum()), "rod_w": rod_w, "rod_h": rod_h,
            "cart": int(scene["blue"].sum()), "stops": int(scene["red"].sum()),
            "plot_orange": int(plots["orange"].sum()), "plot_cyan": int(plots["cyan"].sum())}


def _shows_everything(m: dict) -> bool:
    # The rod upright (at least 8x taller than wide), on the cart between the end stops, and
    # hundreds of pixels of plotted series; an empty viewer has none of these colours.
    return (m["rod"] > 60 and m["rod_h"] > 8 * m["rod_w"] and m["cart"] > 80
            and m["stops"] > 30 and m["plot_orange"] > 500 and m["plot_cyan"] > 500)


def test_served_web_viewer_shows_the_cart_pole_and_the_plots(tmp_path):
    sink = _served_swingup()
    assert sink.server.poll() is None  # the server outlives the run
    url = f"http://127.0.0.1:{sink.web_port}/?url={sink.url}"
    (tmp_path / "profile").mkdir()
    browser = None
    try:
        browser = _Browser(url, tmp_path / "profile")
        from websockets.sync.client import connect

        deadline = time.monotonic() + LOAD_TIMEOUT_S
        with connect(browser.devtools_url, max_size=2**27) as ws:
            # Wait for the viewer to draw (it streams the recording in after its wasm loads).
            while True:
                img = browser.screenshot(ws)
                measured = _measure(img)
                if _shows_everything(measured) or time.monotonic() > deadline:
                    break
                time.sleep(2.0)
        from PIL import Image

        Image.fromarray(img.astype(np.uint8)).save(tmp_path / "web_viewer.png")
        assert img.std() > 10.0  # not a blank page
        assert _shows_everything(measured), (measured, tmp_path / "web_viewer.png")
    finally:
        if browser is not None:
            browser.close()
        sink.stop_server()
