"""Host memory over a long armed run: ``ftsmc run swingup --backend hardware`` against the
emulator, with the host process's resident set size sampled as it runs.

    python scripts/hardware_memory.py [--duration 3600] [--every 5] [--realtime]

By default the emulator runs in lockstep (its clock advances one tick per host command), so an
hour of device time takes what the host and the emulator need to compute it, not an hour of
the wall clock; ``--realtime`` runs it on the wall clock instead. The log is written as a user
would have it (full rate). Prints the RSS [MiB] at the first sample after the run's first
minute of device time and at the end of the control loop (the last sample that saw the log
grow; finishing the log comes after, its peak is printed apart), their difference, the slope
over the run's second half [MiB per hour of device time] and the run's exit code and stop
reason.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess

ROOT = Path(__file__).resolve().parents[1]


def rss_mib(pid: int) -> float | None:
    """Resident set size of ``pid`` [MiB] (None once it has exited)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None




def measure(duration_s: float, every_s: float, lockstep: bool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        options = EmulatorOptions(lockstep=lockstep)
        out = folder / "out"
        with EmulatorProcess(folder / "rig", options) as emu:
            cmd = [sys.executable, "-m", "ftsmc.cli.main", "run", "swingup", "--backend",
                   "hardware", "--port", emu.link, "--arm", "--calibration",
                   options.write_calibration(folder / "rig.toml"), "--duration", str(duration_s),
                   "--no-progress", "--out", str(out)]
            if lockstep:  # the device waits for the host: the link time-out only has to
                cmd += ["--link-timeout", "5"]  # outlast a stall of either process
            proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
            samples = []  # (wall s, log bytes, rss MiB)
            start = time.monotonic()
            log = out / "run.mcap"
            while proc.poll() is None:
                rss = rss_mib(proc.pid)
                if rss is not None and log.exists():
                    samples.append((time.monotonic() - start, log.stat().st_size, rss))
                time.sleep(every_s)
            _, err = proc.communicate()
        summary = json.loads((out / "summary.json").read_text())
    # The control loop ends at the last sample of the log's steady growth (0.1 s chunks, the
    # same bytes per second of device time): finishing the log (its summary, the compaction
    # into a temporary file renamed over it) shows as one jump, and the memory it takes is not
    # the loop's (printed apart). Device time of each sample from the log's growth.
    steps = [samples[i][1] - samples[i - 1][1] for i in range(1, len(samples))]
    typical = sorted(steps)[len(steps) // 2]
    loop_end = max(i for i in range(1, len(samples)) if 0 < steps[i - 1] <= 3 * typical)
    final_bytes = samples[loop_end][1]
    device = [duration_s * b / final_bytes for _, b, _ in samples[:loop_end + 1]]
    first = next(i for i, d in enumerate(device) if d >= 60.0)
    half = next(i for i, d in enumerate(device) if d >= duration_s / 2)
    slope = (samples[loop_end][2] - samples[half][2]) / max(device[-1] - device[half],
                                                            1e-9) * 3600
    return {"duration_s": duration_s, "lockstep": lockstep, "exit_code": proc.returncode,
            "stderr_last": err.strip().splitlines()[-1] if err.strip() else "",
            "stop_reason": summary.get("stop_reason"), "task_held": summary.get("task_held"),
            "wall_s": samples[-1][0], "rss_after_1_min_mib": samples[first][2],
            "rss_loop_end_mib": samples[loop_end][2],
            "rss_growth_mib": samples[loop_end][2] - samples[first][2],
            "rss_slope_second_half_mib_per_h": slope, "samples": len(samples),
            "rss_max_in_loop_mib": max(s[2] for s in samples[:loop_end + 1]),
            "rss_max_finishing_mib": max(s[2] for s in samples[loop_end:])}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=3600.0, help="device time [s]")
    parser.add_argument("--every", type=float, default=5.0, help="RSS sample period [s]")
    parser.add_argument("--realtime", action="store_true", help="emulator on the wall clock")
    args = parser.parse_args()
    result = measure(args.duration, args.every, lockstep=not args.realtime)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
