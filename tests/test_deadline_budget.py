"""The control loop's deadline budget (envs/hardware/deadline.py), in device time.

Unit tests of :class:`DeadlineBudget` (the two causes with their exact messages, the summary
figures, memory bounded by the window); the adapter against the real emulator: the budget starts
at the first step after ``reset()``, a host that genuinely stalls 40 ms in one armed step ends
the run with :class:`DeadlineMissedError`, dropped reports break the window budget of a CLI run
(exit 1, ``ftsmc: run stopped: deadline ...``, ``summary.json`` with the counts); the armed
cycle creates no reference cycles, so nothing accumulates while the collector is off.
"""

from __future__ import annotations

import gc
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import ftsmc.envs
from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.envs.hardware import REFERENCE_CALIBRATION, AdapterState
from ftsmc.envs.hardware.deadline import DeadlineBudget
from ftsmc.envs.hardware.options import DEADLINE_HOLD_S, HardwareOptions
from ftsmc.errors import EXIT_RUN_STOPPED, DeadlineMissedError, stop_error

ROOT = Path(__file__).resolve().parents[1]
T = 1000  # us: the default control period


def feed(budget: DeadlineBudget, pattern, start_us: int = 0):
    """Feed ``(ticks, confirmed)`` reports; returns the first cause and the tick it came at."""
    tick = start_us
    for ticks, confirmed in pattern:
        tick += ticks * budget.period_us
        cause = budget.update(tick, ticks, confirmed)
        if cause is not None:
            return cause, tick
    return None, tick


# -- DeadlineBudget ---------------------------------------------------------------------------


def test_default_budget_is_20_ms_of_cycles_at_any_period():
    options = {"port": "/dev/null", "calibration": REFERENCE_CALIBRATION}
    assert DEADLINE_HOLD_S == 0.020
    assert HardwareOptions(**options).missed_max == 20
    assert HardwareOptions(**options, control_timestep_s=0.005).missed_max == 4
    assert HardwareOptions(**options, control_timestep_s=0.0005).missed_max == 40
    assert HardwareOptions(**options, deadline_missed_max=3).missed_max == 3


def test_twenty_missed_in_a_row_hold_and_the_twenty_first_breaks_the_budget():
    b = DeadlineBudget(20, 0.10, 1_000_000, T)
    # 20 cycles missed in a row (one report 21 ticks after the one before) holds ...
    cause, _ = feed(b, [(1, True)] * 5 + [(21, True)] + [(1, True)] * 5)
    assert cause is None and b.streak_max == 20 and b.streak == 0
    # ... 21 does not, and the message says how many, the budget, and its time at the rate
    b = DeadlineBudget(20, 0.10, 1_000_000, T)
    cause, tick = feed(b, [(1, True)] * 5 + [(22, True)] + [(1, True)] * 5)
    assert cause == "deadline: 21 control cycles missed in a row (budget 20 = 20 ms at 1 kHz)"
    assert tick == 5 * T + 22 * T  # at the report that broke it
    assert b.cause == cause and b.update(tick + T, 1, True) == cause  # kept once broken


def test_a_streak_is_made_of_late_and_missed_cycles_and_reset_by_an_on_time_one():
    b = DeadlineBudget(4, 1.0, 1_000_000, 5000)
    # late (not echoed), missed 2, late, late: 1 + 2 + 1 + 1 = 5 in a row > 4
    cause, _ = feed(b, [(1, False), (3, True), (1, False), (1, False)])
    assert cause == "deadline: 5 control cycles missed in a row (budget 4 = 20 ms at 200 Hz)"
    assert b.late == 3
    b = DeadlineBudget(4, 1.0, 1_000_000, 5000)
    cause, _ = feed(b, [(1, False), (3, True), (1, True), (1, False), (1, False)])
    assert cause is None and b.streak_max == 3 and b.streak == 2  # the on-time one reset it


def test_more_than_a_tenth_of_a_one_second_window_late_or_missed_breaks_the_budget():
    b = DeadlineBudget(20, 0.10, 1_000_000, T)
    # one late cycle in every 10: exactly 10 % (100 of 1000 ticks) holds, forever
    cause, _ = feed(b, ([(1, True)] * 9 + [(1, False)]) * 500)
    assert cause is None and b.window_max == 100 and b.streak_max == 1 and b.late == 500
    # one missed cycle in every 9 ticks (a report 2 ticks after the one before, then 7 on
    # time) is 111 in 1000 ticks: broken once the window holds 101, never 21 in a row
    b = DeadlineBudget(20, 0.10, 1_000_000, T)
    cause, tick = feed(b, ([(2, True)] + [(1, True)] * 7) * 200)
    assert cause == ("deadline: 101 of the last 1000 control cycles late or missed (budget "
                     "10% = 100 in 1 s)")
    assert b.streak_max == 1 and 900_000 <= tick <= 1_000_000  # within the first window


def test_the_window_is_device_time_and_each_cycle_leaves_it_at_its_own_tick():
    # 50 missed cycles at ticks 1..50 ms, then 51 at 979..1029 ms: at 1030 ms the window
    # (30 ms, 1030 ms] still holds 20 of the first 50: 71 > 7 % of 1000
    b = DeadlineBudget(1000, 0.07, 1_000_000, T)
    cause, tick = feed(b, [(51, True)])
    assert cause is None and b.window_max == 50
    cause, tick = feed(b, [(1, True)] * 927 + [(52, True)], start_us=tick)
    assert tick == 1_030_000
    assert cause == ("deadline: 71 of the last 1000 control cycles late or missed (budget "
                     "7% = 70 in 1 s)")
    # one tick later, one more of the first 50 has left: 70 holds
    b = DeadlineBudget(1000, 0.07, 1_000_000, T)
    cause, tick = feed(b, [(51, True)] + [(1, True)] * 928 + [(52, True)])
    assert tick == 1_031_000 and cause is None and b.window_max == 70
    assert len(b._events) == 2  # memory: one entry per report with a bad cycle in the window
    cause, tick = feed(b, [(1, True)] * 20, start_us=tick)
    assert len(b._events) == 1 and b._in_window == 51  # the first report's have all left


def test_a_gap_longer_than_the_window_fills_it_and_no_more():
    b = DeadlineBudget(10**6, 1.0, 1_000_000, T)
    cause, _ = feed(b, [(1, True), (1501, True), (1, True)])
    # 1500 ticks without a command: the window (1000 ticks, the last the answered report's)
    # holds 999 of them, never more than its ticks
    assert cause is None and b.window_max == 999 and b.streak_max == 1500
    b = DeadlineBudget(10**6, 0.5, 1_000_000, T)
    cause, _ = feed(b, [(1, True), (1501, True)])
    assert cause == ("deadline: 999 of the last 1000 control cycles late or missed (budget "
                     "50% = 500 in 1 s)")


def test_summary_figures():
    b = DeadlineBudget(20, 0.25, 2_000_000, T)
    feed(b, [(1, True), (1, False), (4, True), (1, True)])
    assert b.summary() == {
        "hw_deadline_missed_max": 20.0, "hw_deadline_late_max_fraction": 0.25,
        "hw_deadline_window_s": 2.0, "hw_deadline_late_cycles": 1.0,
        "hw_deadline_in_row_max": 4.0, "hw_deadline_window_max": 4.0, "hw_deadline_held": 1.0}
    feed(b, [(30, True)], start_us=10 * T)
    assert b.summary()["hw_deadline_held"] == 0.0 and b.summary()["hw_deadline_in_row_max"] == 29


def test_a_deadline_reason_maps_to_its_error_class():
    err = stop_error("deadline: 21 control cycles missed in a row (budget 20 = 20 ms at 1 kHz)")
    assert type(err) is DeadlineMissedError and err.cause.startswith("deadline: 21")


# -- the adapter against the emulator ---------------------------------------------------------


@pytest.fixture
def emu(tmp_path, request):
    options = EmulatorOptions(**getattr(request, "param", {}))
    with EmulatorProcess(tmp_path / "rig", options) as process:
        yield process


def make(emu, **options):
    options.setdefault("calibration", emu.options.calibration_dict())
    options.setdefault("initial", "current")
    return ftsmc.envs.make("hardware", port=emu.link, **options)


@pytest.mark.realtime
def test_the_budget_starts_at_the_first_step_after_reset(emu):
    # A shadow run: the device streams reports on its own clock, 1 per ms. 300 ms pass between
    # reset() and the first step; they are not cycles of the run. The same pause later is.
    with make(emu, arm=False, calibration=None, deadline_missed_max=150) as env:
        with pytest.warns(UserWarning, match="shadow run"):
            env.reset()
        time.sleep(0.3)
        assert env.step(np.zeros(1)).mid()
        for _ in range(5):
            assert env.step(np.zeros(1)).mid()
        stats = env.run_statistics()
        assert stats["hw_deadline_held"] == 1.0 and stats["hw_deadline_in_row_max"] < 150
        time.sleep(0.3)
        ts = env.step(np.zeros(1))
    assert ts.last() and isinstance(env.stop_error, DeadlineMissedError)
    n = int(re.fullmatch(r"deadline: (\d+) control cycles missed in a row \(budget 150 = 150 "
                         r"ms at 1 kHz\)", env.stop_reason).group(1))
    # A pty holds about 8 KiB (~220 reports): the newest report waiting may be older than the
    # pause, its gap is what the first pause would have counted as well.
    assert n > 150 and env.run_statistics()["hw_deadline_in_row_max"] == n


@pytest.mark.realtime
def test_a_host_that_stalls_40_ms_in_an_armed_step_ends_the_run(emu):
    # The emulator runs in real time: 40 ms without a command are 40 ticks answered by none
    # (the device watchdog, 100 ms, is not reached). Default budget: 20 in a row.
    with make(emu, arm=True) as env:
        env.reset()
        for _ in range(10):
            ts = env.step(np.array([0.5]))
            assert ts.mid(), env.stop_reason  # a loaded machine: 20 ms stalls are rare
        time.sleep(0.040)
        ts = env.step(np.array([0.5]))
        assert ts.last() and ts.discount == 0.0
        stats = env.run_statistics()
        assert env.state is AdapterState.CONFIGURED  # motor stopped: zero, DISARM
    assert isinstance(env.stop_error, DeadlineMissedError)
    assert env.stop_error.cause == env.stop_reason
    n = int(re.fullmatch(r"deadline: (\d+) control cycles missed in a row \(budget 20 = 20 ms "
                         r"at 1 kHz\)", env.stop_reason).group(1))
    assert 38 <= n and stats["hw_deadline_in_row_max"] == n
    assert stats["hw_deadline_held"] == 0.0 and stats["hw_missed_cycles"] >= n
    assert stats["hw_disarm_confirmed"] == 1.0
    emu.stop()
    records = emu.records()
    assert not [r for r in records if r["ev"] == "fault"]  # ended by the host, not the watchdog
    frames = [(r["type"], r.get("command")) for r in records if r["ev"] == "rx"]
    assert frames[-2:] == [("FORCE_COMMAND", 0), ("DISARM", None)]




def test_a_cli_run_that_misses_its_cycles_exits_1_with_the_deadline_line(tmp_path):
    # Lockstep (independent of this machine's scheduling): the device drops 20 % of its armed
    # reports, each a tick that no command answers; the 1 s window allows 10 %.
    options = EmulatorOptions(lockstep=True, drop_rate=0.2, seed=3)
    out = tmp_path / "out"
    with EmulatorProcess(tmp_path / "rig", options) as emu:
        proc = subprocess.run(
            [sys.executable, "-m", "ftsmc.cli.main", "run", "swingup", "--backend", "hardware",
             "--port", emu.link, "--arm", "--calibration",
             options.write_calibration(tmp_path / "rig.toml"),
             "--duration", "5", "--no-progress", "--out", str(out)],
            cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == EXIT_RUN_STOPPED, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    match = re.fullmatch(r"ftsmc: run stopped: deadline: (\d+) of the last 1000 control cycles "
                         r"late or missed \(budget 10% = 100 in 1 s\)", last)
    assert match, last
    n = int(match.group(1))  # 101, or 102 when the report that broke it followed two drops
    summary = json.loads((out / "summary.json").read_text())
    assert last == f"ftsmc: run stopped: {summary['stop_reason']}"
    assert summary["hw_deadline_held"] == 0 and summary["hw_deadline_window_max"] == n > 100
    assert summary["hw_deadline_missed_max"] == 20 and summary["hw_deadline_window_s"] == 1
    # every missed cycle is a dropped report (lockstep: the host is never late), all counted
    assert summary["hw_missed_cycles"] == summary["hw_reports_lost"] >= n
    assert summary["hw_deadline_late_cycles"] == 0  # counted, and none: the device waits
    assert summary["steps"] > 0 and summary["hw_disarm_confirmed"] == 1


def test_one_read_takes_every_report_that_has_arrived(tmp_path):
    """A host that fell behind answers the newest report: one read takes all that is waiting,
    not the first 4 KiB (a USB serial port buffers 64 KiB, 1800 reports)."""
    from ftsmc.envs.hardware.protocol import StateReport, encode_frame
    from ftsmc.envs.hardware.transport import SerialTransport, open_pty_pair

    reports = [encode_frame(StateReport(k, 1000 * k, 0, 0, 0, 0, 0, 0, 1, 0, 0))
               for k in range(1, 201)]
    data = b"".join(reports)
    assert 4096 < len(data) < 8192  # more than one read chunk, less than a pty holds
    with open_pty_pair(tmp_path / "line") as pty, SerialTransport(pty.link) as t:
        pty.write_device(data)
        time.sleep(0.05)
        messages = t.receive(0.0)
    assert [m.device_time_us for m in messages] == [1000 * k for k in range(1, 201)]


# -- no garbage collection while armed: nothing to collect ------------------------------------


@pytest.mark.serial  # SCHED_FIFO and the whole process's memory locked: not beside a worker
def test_the_armed_cycle_creates_no_reference_cycles(tmp_path):
    """With the real-time settings the collector is off while armed (``gc.disable()``): the
    adapter's cycle must leave nothing that only a collection would free. 3000 armed steps
    (lockstep emulator) leave no more unreachable objects than 300 do."""
    with EmulatorProcess(tmp_path / "rig", lockstep=True) as emu:
        # The suite turns the real-time default off (tests/conftest.py): asked for here.
        with make(emu, arm=True, realtime_priority=50) as env:
            env.reset()
            assert not gc.isenabled()  # no collection while armed
            found = []
            ts = None
            for steps in (300, 3000):
                gc.collect()
                for _ in range(steps):  # +-0.5 N keeps the cart near the centre
                    push = 0.5 if ts is None or ts.observation["x"] < 0.01 else -0.5
                    ts = env.step(np.array([push]))
                    assert ts.mid(), env.stop_reason
                found.append(gc.collect())
            assert not gc.isenabled()
    assert found == [0, 0]
