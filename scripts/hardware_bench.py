"""Hardware-path benchmarks: the real-time loop against the emulator, the watchdog latency.

The swing-up supervisor through the hardware adapter against the rig emulator at 1, 2 and 5 ms,
then the device watchdog's trip latency after the last command.

    python scripts/hardware_bench.py [--seconds 8] [--trials 200]

Prints one line per period and emulator mode (jitter, response, late and missed cycles,
command success, swing-up time) and the watchdog latency on the device clock and on the host's
(:mod:`ftsmc.bench.hardware`, ``docs/hardware.md``, "Measurements").
"""

from __future__ import annotations

import argparse

from ftsmc.bench.hardware import benchmark_realtime, benchmark_watchdog


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--trials", type=int, default=200)
    args = parser.parse_args(argv)
    keys = ("hw_jitter_p50_us", "hw_jitter_p99_us", "hw_jitter_max_us", "hw_response_p50_us",
            "hw_response_p99_us", "hw_response_max_us", "hw_late_cycles", "hw_missed_cycles",
            "hw_cycles", "hw_command_success_rate", "swingup_time_s")
    print("period  emulator  " + "  ".join(k.removeprefix("hw_") for k in keys))
    for period, mode, rt in ((1e-3, "process", None), (1e-3, "thread", None),
                             (2e-3, "process", None), (5e-3, "process", None),
                             (1e-3, "process", 50), (5e-3, "process", 50)):
        r = benchmark_realtime(period, args.seconds, mode, rt)
        label = f"{mode}{' FIFO' if rt else ''}"
        print(f"{period * 1e3:g} ms  {label:12s}  " + "  ".join(f"{r[k]:.6g}" for k in keys)
              + f"  ({r['stop_reason']})", flush=True)
    w = benchmark_watchdog(args.trials)
    print("watchdog:", {k: round(v, 1) for k, v in w.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
