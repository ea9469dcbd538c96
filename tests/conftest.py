"""Shared test settings."""

import importlib.util
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

# The hardware adapter's real-time default ("auto": SCHED_FIFO 50 and locked memory where the
# process may use them, as root here) is off for the suite: three workers holding SCHED_FIFO
# through their CPU-heavy parts starved the rest of a 2-core machine (an emulator did not start
# within 60 s). tests/test_realtime.py lifts it to test the default itself.
os.environ.setdefault("FTSMC_REALTIME_PRIORITY", "0")

settings.register_profile(
    "project", deadline=None, max_examples=60, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "project"))


#: Test files that drive the device emulator in real time or start a real viewer on Xvfb:
#: `make test` runs them (and every test marked ``realtime`` or ``serial``) one at a time, after
#: the rest has run on three workers. Two of them side by side compete for the same cores and
#: real-time priority (seen: an identified delay 1.6 ms off, the viewer failing to reach its X
#: server three times). Tests whose emulator runs in lockstep (its clock advances per command)
#: do not depend on scheduling and run on the workers, wherever their file is.
SERIAL_FILES = frozenset({"test_emulator.py", "test_identification.py", "test_realtime.py",
                          "test_rerun.py", "test_rerun_web.py", "test_rig_cli.py",
                          "test_transport.py", "test_viewer_headless.py"})
#: Started first, so that their minutes of mostly sleeping overlap the workers' logic tests.
FIRST_FILES = ("test_emulator_soak.py",)


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "realtime: depends on wall-clock scheduling (tolerances from the measured "
        "latency, docs/hardware.md); deselect with -m 'not realtime'")
    config.addinivalue_line(
        "markers", "serial: real-time emulator or viewer test, run alone (SERIAL_FILES, or "
        "marked); `make test` runs -m 'not serial' on the workers, then -m serial")
    config.addinivalue_line(
        "markers", "slow: tens of seconds of wall time (the firmware's QEMU image); included "
        "in `make test`")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.name in SERIAL_FILES or item.get_closest_marker("realtime"):
            item.add_marker(pytest.mark.serial)
    # A stable sort: FIRST_FILES' tests lead, everything else keeps its order (xdist's work
    # stealing gives each worker a contiguous share of the collection, in order, to start with).
    items.sort(key=lambda item: item.path.name not in FIRST_FILES)


@pytest.fixture(scope="session")
def built_wheel(tmp_path_factory) -> Path:
    """The project's wheel, built once per session from a copy of the source tree.

    A copy, because setuptools builds through ``build/`` inside the source folder and keeps
    whatever an older layout left there (a moved package would still ship from it)."""
    root = Path(__file__).resolve().parents[1]
    base = tmp_path_factory.mktemp("wheel")
    src = base / "src"
    shutil.copytree(root, src, symlinks=True, ignore=shutil.ignore_patterns(
        ".git", ".venv", ".tools", "build", "dist", "runs", "out", "*.egg-info", "__pycache__",
        ".pytest_cache", ".ruff_cache", ".hypothesis", "*.mcap", "*.rrd"))
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                           "--no-build-isolation", "-q", "-w", str(base), str(src)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"pip wheel failed:\n{proc.stderr[-3000:]}"
    (wheel,) = base.glob("ftsmc-*.whl")
    return wheel


def default_sigint() -> None:
    """``preexec_fn`` for a child that must see Ctrl-C as a user's foreground process does.

    A shell starts a background job (``make test &``, CI runners) with SIGINT ignored, every
    child inherits that, and Python then installs no KeyboardInterrupt handler: a SIGINT test's
    child would run on untouched. Restoring the default before exec gives it Python's handler."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def load_script(name: str):
    """The module of ``scripts/NAME.py`` (the scripts are no package), loaded by path."""
    path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module

