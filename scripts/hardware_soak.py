"""Armed 12 s swing-ups in a row through ``ftsmc run ... --backend hardware`` against
``ftsmc rig-emulator`` in real time, then the device watchdog's trip latency.

    python scripts/hardware_soak.py [--runs 20] [--duration 12] [--hogs 0] [--watchdog-trials 50]

Each run is the command a user types (a new process: import, connect, home, swing up, balance,
stop), with the host's default options (real-time settings where permitted, the deadline
budget). A run succeeds when it exits 0 with ``stop_reason == "duration reached"``, its task
held (``task_held``: upright at the end) and the pole upright for at least 5 s. For every
other run the script checks what the issue asks of a failure: exit code 1, one line on
stderr, and a zero command then DISARM as the last frames the device accepted; it then clears
the latched fault with ``ftsmc rig clear-faults`` so that the next run starts clean.
``--hogs N`` runs N busy-loop processes beside the batch; ``--realtime-priority P`` runs the
emulator (it stands for a microcontroller, which no other process deschedules) under
SCHED_FIFO at P; ``--host-priority P`` passes ``--realtime-priority P`` to the host (default:
the host's own default; 0 turns it off).

Prints the load average before and after, the counts, the jitter p50/p99/max over all runs
(the median of the runs' p50, the largest p99 and max) and the watchdog latency
(``docs/hardware.md``, "Measurements").
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ftsmc.bench.hardware import benchmark_watchdog
from ftsmc.envs.emulator import EmulatorProcess

ROOT = Path(__file__).resolve().parents[1]
CALIBRATION = ROOT / "examples" / "calibration.toml"
UPRIGHT_S = 5.0


def _hog() -> None:  # pragma: no cover - a busy loop in a child process
    while True:
        pass


def _frames_since(emu: EmulatorProcess, start: int) -> tuple[list, int]:
    records = emu.records()
    frames = [(r.get("type"), r.get("command")) for r in records[start:] if r["ev"] == "rx"]
    return frames, len(records)


def _ends_with_zero_then_disarm(frames: list) -> bool:
    commands = [i for i, f in enumerate(frames) if f[0] == "FORCE_COMMAND"]
    if not commands:
        return True  # nothing was ever driven
    last = commands[-1]
    return frames[last] == ("FORCE_COMMAND", 0) and ("DISARM", None) in frames[last + 1:]


def one_run(emu: EmulatorProcess, out: Path, duration_s: float, priority: int | None) -> dict:
    cmd = [sys.executable, "-m", "ftsmc.cli.main", "run", "swingup", "--backend", "hardware",
           "--port", emu.link, "--arm", "--calibration", str(CALIBRATION), "--duration",
           str(duration_s), "--out", str(out), "--no-progress", "--no-log"]
    if priority is not None:
        cmd += ["--realtime-priority", str(priority)]
    t0 = time.monotonic()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    result = {"code": p.returncode, "wall_s": time.monotonic() - t0,
              "stderr": [line for line in p.stderr.splitlines() if line.strip()]}
    summary_path = out / "summary.json"
    if summary_path.exists():
        s = json.loads(summary_path.read_text())
        s = {**s, **s.get("realtime", {})}
        result.update({k: s.get(k) for k in ("stop_reason", "upright_held_s", "swingup_time_s",
                                              "hw_jitter_p50_us", "hw_jitter_p99_us",
                                              "hw_jitter_max_us", "hw_late_cycles",
                                              "hw_missed_cycles", "hw_cycles", "task_held",
                                              "hw_deadline_in_row_max",
                                              "hw_deadline_window_max")})
    result["ok"] = (p.returncode == 0 and result.get("stop_reason") == "duration reached"
                    and result.get("task_held") is True
                    and (result.get("upright_held_s") or 0.0) >= UPRIGHT_S)
    return result


def batch(runs: int, duration_s: float, hogs: int, priority: int = 0,
          host_priority: int | None = None) -> dict:
    procs = [multiprocessing.Process(target=_hog, daemon=True) for _ in range(hogs)]
    for p in procs:
        p.start()
    load_before = os.getloadavg()
    results = []
    try:
        with tempfile.TemporaryDirectory() as tmp, \
                EmulatorProcess(Path(tmp) / "rig", workdir=tmp,
                                realtime_priority=priority) as emu:
            seen = 0
            for k in range(runs):
                r = one_run(emu, Path(tmp) / f"run{k}", duration_s, host_priority)
                frames, seen = _frames_since(emu, seen)
                r["zero_then_disarm"] = _ends_with_zero_then_disarm(frames)
                if not r["ok"]:
                    subprocess.run([sys.executable, "-m", "ftsmc.cli.main", "rig",
                                    "clear-faults", "--port", emu.link], capture_output=True)
                results.append(r)
                line = r["stderr"][-1] if r["stderr"] else ""
                print(f"run {k + 1:2d}: exit {r['code']}, {r.get('stop_reason')}, upright "
                      f"{r.get('upright_held_s') or 0:.1f} s, jitter p99 "
                      f"{r.get('hw_jitter_p99_us') or float('nan'):.0f} us, max "
                      f"{r.get('hw_jitter_max_us') or float('nan'):.0f} us"
                      + (f"  [{line}]" if not r["ok"] else ""), flush=True)
    finally:
        for p in procs:
            p.terminate()
            p.join()
    failures = [r for r in results if not r["ok"]]

    def values(key):
        return np.array([r[key] for r in results if r.get(key) is not None], dtype=float)

    p50, p99, jmax = values("hw_jitter_p50_us"), values("hw_jitter_p99_us"), \
        values("hw_jitter_max_us")
    return {
        "hogs": hogs, "emulator_priority": priority, "host_priority": host_priority,
        "runs": runs,
        "ok": runs - len(failures),
        "load_before": [round(x, 2) for x in load_before],
        "load_after": [round(x, 2) for x in os.getloadavg()],
        "failures_exit_1_one_line": sum(r["code"] == 1 and len(r["stderr"]) == 1
                                        for r in failures),
        "failures_zero_then_disarm": sum(r["zero_then_disarm"] for r in failures),
        "jitter_p50_us_median": float(np.median(p50)) if p50.size else None,
        "jitter_p99_us_max": float(p99.max()) if p99.size else None,
        "jitter_max_us_max": float(jmax.max()) if jmax.size else None,
        "deadline_in_row_max": float(values("hw_deadline_in_row_max").max())
        if values("hw_deadline_in_row_max").size else None,
        "missed_cycles_total": float(values("hw_missed_cycles").sum()),
        "failure_lines": [r["stderr"][-1] if r["stderr"] else f"exit {r['code']}"
                          for r in failures],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--duration", type=float, default=12.0)
    parser.add_argument("--hogs", type=int, default=0, help="busy-loop processes beside")
    parser.add_argument("--watchdog-trials", type=int, default=50)
    parser.add_argument("--realtime-priority", type=int, default=0,
                        help="SCHED_FIFO priority of the emulator (0: normal)")
    parser.add_argument("--host-priority", type=int, default=None,
                        help="the host's --realtime-priority (default: its own default)")
    args = parser.parse_args()
    print(f"start {time.strftime('%H:%M:%S')}, uptime: "
          f"{subprocess.run(['uptime'], capture_output=True, text=True).stdout.strip()}")
    result = batch(args.runs, args.duration, args.hogs, args.realtime_priority,
                   args.host_priority)
    print(json.dumps(result, indent=1))
    if args.watchdog_trials:
        w = benchmark_watchdog(args.watchdog_trials, watchdog_us=100_000)
        print("watchdog:", json.dumps({k: round(v, 1) for k, v in w.items()}))
    print(f"end {time.strftime('%H:%M:%S')}, uptime: "
          f"{subprocess.run(['uptime'], capture_output=True, text=True).stdout.strip()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
