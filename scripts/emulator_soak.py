"""Soak the rig emulator: an hour (by default) of idle time with a host session every 10 s.

    python scripts/emulator_soak.py [--minutes 60] [--every 10]

Prints the sessions and failures, the slowest connection, the emulator's CPU share while no host
is attached and overall, and its tick overruns (``docs/hardware.md``, "Emulator soak").
"""

from __future__ import annotations

import argparse
import json
import os
import time

from ftsmc.bench.hardware import soak_emulator


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--every", type=float, default=10.0, help="seconds between sessions")
    args = parser.parse_args()
    print(f"start {time.strftime('%H:%M:%S')}, load average {os.getloadavg()}", flush=True)
    result = soak_emulator(args.minutes * 60.0, args.every,
                           progress=lambda line: print(line, flush=True))
    print(f"end {time.strftime('%H:%M:%S')}, load average {os.getloadavg()}")
    print(json.dumps({k: round(v, 3) for k, v in result.items()}, indent=1))
    return 0 if result["failed_sessions"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
