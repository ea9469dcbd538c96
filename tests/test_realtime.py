"""Real-time settings of the host's control loop by default (envs/hardware/realtime.py).

As root (these tests' user): the connected adapter's thread runs under SCHED_FIFO 50 with its
memory locked, the collector is off (and everything that existed frozen) while armed, and all
of it is as before once the run stops and the adapter closes; a child started meanwhile runs
under normal scheduling. ``realtime_priority=0`` changes nothing. A process that may not use them
(uid 65534 in a child process) says so in exactly one line on stderr and runs on.
"""

from __future__ import annotations

import gc
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import textwrap

import numpy as np
import pytest

import ftsmc.envs
from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.envs.hardware.calibration import REFERENCE_CALIBRATION
from ftsmc.envs.hardware.options import (
    DEFAULT_REALTIME_PRIORITY,
    REALTIME_ENV,
    HardwareOptions,
    auto_realtime_priority,
)
from ftsmc.errors import ConfigError

RESET_ON_FORK = getattr(os, "SCHED_RESET_ON_FORK", 0)

pytestmark = pytest.mark.skipif(os.geteuid() != 0, reason="needs root (CAP_SYS_NICE, "
                                                          "CAP_IPC_LOCK, setuid)")


@pytest.fixture(autouse=True)
def _real_time_default(monkeypatch):
    """The suite turns "auto" off (tests/conftest.py); these tests are about the default."""
    monkeypatch.delenv(REALTIME_ENV, raising=False)


def test_the_environment_sets_what_auto_means(monkeypatch):
    assert auto_realtime_priority() == DEFAULT_REALTIME_PRIORITY == 50
    monkeypatch.setenv(REALTIME_ENV, "0")
    options = HardwareOptions(port="p", calibration=REFERENCE_CALIBRATION)
    assert auto_realtime_priority() == 0 and options.realtime == 0
    monkeypatch.setenv(REALTIME_ENV, "20")
    assert options.realtime == 20
    given = HardwareOptions(port="p", calibration=REFERENCE_CALIBRATION, realtime_priority=7)
    assert given.realtime == 7  # given: used as given
    for bad in ("high", "100", "-1"):
        monkeypatch.setenv(REALTIME_ENV, bad)
        with pytest.raises(ConfigError, match=rf"^FTSMC_REALTIME_PRIORITY must satisfy an integer "
                                              rf"SCHED_FIFO priority 0-99 \(0: off\), got "
                                              rf"'{bad}'$"):
            auto_realtime_priority()


def scheduler() -> tuple[int, int]:
    """``(policy, priority)`` of the calling thread (the reset-on-fork flag kept)."""
    tid = 0  # the calling thread
    return os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority


def locked_kb() -> int:
    with open("/proc/self/status") as f:
        line = next(line for line in f if line.startswith("VmLck:"))
    return int(line.split()[1])


def child_policy() -> int:
    """The policy a child started now runs under."""
    out = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                         capture_output=True, text=True, check=True, timeout=120).stdout
    return int(out)


@pytest.fixture
def emu(tmp_path):
    with EmulatorProcess(tmp_path / "rig", lockstep=True) as process:
        yield process


def make(emu, **options):
    return ftsmc.envs.make("hardware", port=emu.link, arm=True, initial="current",
                           calibration=emu.options.calibration_dict(), link_timeout_s=5.0,
                           duration_s=0.05, **options)


def run_to_the_end(env) -> None:
    ts = env.step(np.array([1.0]))
    while not ts.last():
        ts = env.step(np.array([1.0]))
    assert env.stop_reason == "duration reached"


def test_by_default_the_loop_is_sched_fifo_50_with_locked_memory_and_no_gc_while_armed(
        emu, capfd):
    before = scheduler()
    gc_before = gc.isenabled()
    assert before[0] == os.SCHED_OTHER and locked_kb() == 0 and gc.get_freeze_count() == 0
    env = make(emu)
    try:
        assert DEFAULT_REALTIME_PRIORITY == 50
        assert scheduler() == (os.SCHED_FIFO | RESET_ON_FORK, 50)
        assert env.session.realtime.scheduler_set and env.session.realtime.memory_locked
        assert locked_kb() > 10_000  # the whole process (tens of MB), not a page or two
        assert child_policy() == os.SCHED_OTHER  # SCHED_RESET_ON_FORK: children run normally
        assert gc.isenabled() == gc_before  # configured, not armed: the collector as it was
        env.reset()
        assert not gc.isenabled() and gc.get_freeze_count() > 0  # armed: no collection
        run_to_the_end(env)  # the motor stopped (DISARM confirmed): the collector is back
        assert gc.isenabled() == gc_before and gc.get_freeze_count() == 0
        env.reset()
        assert not gc.isenabled()
    finally:
        env.close()  # while armed: close stops the motor and restores everything
    assert scheduler() == before and locked_kb() == 0
    assert gc.isenabled() == gc_before and gc.get_freeze_count() == 0
    assert "real-time" not in capfd.readouterr().err  # granted: nothing said


def test_a_collector_the_caller_switched_off_stays_off(emu):
    gc.disable()
    try:
        with make(emu) as env:
            env.reset()
            run_to_the_end(env)
            assert not gc.isenabled()
        assert not gc.isenabled() and gc.get_freeze_count() == 0
    finally:
        gc.enable()


@pytest.mark.parametrize("priority", [0, None])
def test_priority_0_or_none_changes_nothing(emu, capfd, priority):
    before = scheduler()
    with make(emu, realtime_priority=priority) as env:
        assert scheduler() == before and locked_kb() == 0
        env.reset()
        assert gc.isenabled() and gc.get_freeze_count() == 0  # collected as usual
        run_to_the_end(env)
        assert not env.session.realtime.scheduler_set and env.session.realtime.refused == []
    assert scheduler() == before and "real-time" not in capfd.readouterr().err


def test_another_priority_is_used_as_given(emu):
    with make(emu, realtime_priority=7):
        assert scheduler() == (os.SCHED_FIFO | RESET_ON_FORK, 7)
    assert scheduler()[0] == os.SCHED_OTHER


UNPRIVILEGED = textwrap.dedent("""
    import gc, json, os, sys
    import numpy as np
    import ftsmc.envs
    import ftsmc.envs.hardware
    # The interpreter and its standard library live where only root may read: everything is
    # imported first, then the process drops to nobody for good (uid and gid 65534).
    os.setgid(65534)
    os.setuid(65534)
    env = ftsmc.envs.make("hardware", port=sys.argv[1], arm=True, initial="current",
                          calibration=json.loads(sys.argv[2]), link_timeout_s=5.0,
                          duration_s=0.05)
    gc_armed = []
    for run in range(2):  # two runs and a reconnect's request, one adapter: still one line
        env.reset()
        gc_armed.append(gc.isenabled())
        ts = env.step(np.array([1.0]))
        while not ts.last():
            ts = env.step(np.array([1.0]))
    rt = env.session.realtime
    rt.acquire()  # what a reconnect (clear_faults() after a lost link) asks again: no new line
    out = {"uid": os.getuid(), "policy": os.sched_getscheduler(0), "stop": env.stop_reason,
           "scheduler_set": rt.scheduler_set, "memory_locked": rt.memory_locked,
           "gc_armed": gc_armed}
    env.close()
    print(json.dumps(out))
""")


def test_where_refused_one_line_says_so_and_the_loop_runs_on(emu):
    # nobody may open the emulator's pty through a link made after the pty was opened up
    target = os.path.realpath(emu.link)
    os.chmod(target, 0o666)  # a new ctime: the emulator's own link is now older than it
    folder = tempfile.mkdtemp(prefix="host-rt-")
    try:
        os.chmod(folder, 0o755)
        link = os.path.join(folder, "rig")
        os.symlink(target, link)
        calibration = json.dumps(emu.options.calibration_dict())
        proc = subprocess.run([sys.executable, "-c", UNPRIVILEGED, link, calibration],
                              capture_output=True, text=True, timeout=300, cwd=folder,
                              env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["uid"] == 65534 and out["stop"] == "duration reached"
    assert out["policy"] == os.SCHED_OTHER and not out["scheduler_set"]
    assert not out["memory_locked"]
    assert out["gc_armed"] == [False, False]  # no permission needed: still off while armed
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert re.fullmatch(r"ftsmc: real-time scheduling not permitted \(mlockall: [^;]+; "
                        r"SCHED_FIFO 50: Operation not permitted\): the control loop runs under "
                        r"normal scheduling", lines[0]), lines[0]


@pytest.mark.parametrize(("flag", "policy"), [((), os.SCHED_FIFO | RESET_ON_FORK),
                                              (("--realtime-priority", "0"), os.SCHED_OTHER)],
                         ids=["default", "0-off"])
def test_the_cli_run_is_real_time_by_default_and_not_with_priority_0(tmp_path, flag, policy):
    from test_stop_records import _start_armed_run, _wait_for_rows

    options = EmulatorOptions(lockstep=True)
    out = tmp_path / "out"
    with EmulatorProcess(tmp_path / "rig", options) as emu:
        proc = _start_armed_run(tmp_path, emu, out, *flag)
        try:
            _wait_for_rows(out / "run.mcap", proc)  # armed and logging
            seen = os.sched_getscheduler(proc.pid)  # its main thread runs the loop
            priority = os.sched_getparam(proc.pid).sched_priority
        finally:
            proc.terminate()
            _, err = proc.communicate(timeout=120)
    assert (seen, priority) == (policy, 50 if policy != os.SCHED_OTHER else 0)
    assert proc.returncode == 143 and "real-time" not in err
