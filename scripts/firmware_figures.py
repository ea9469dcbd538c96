"""The firmware figures of docs/hardware.md ("The firmware"), measured on this machine.

    python scripts/firmware_figures.py [--devices python firmware-host firmware-qemu]
                                       [--repeat N] [--swingup-only] [--period-ms 1 2]

Prints, as Markdown table rows: the Cortex-M4 images' flash and RAM (arm-none-eabi-size;
``make firmware`` first), the lockstep cycle time of each device (a FORCE_COMMAND to the next
STATE_REPORT, 1000 cycles, through the real transport), and a real-time armed 12 s
``ftsmc run swingup --backend hardware`` against ``ftsmc rig-emulator --device D`` at 1 ms,
with the load average when it ran.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.envs.hardware.protocol import (
    Arm,
    Configure,
    DeviceInfo,
    DeviceState,
    ForceCommand,
    Hello,
    SequenceCounter,
    StateReport,
)
from ftsmc.envs.hardware.transport import SerialTransport

ROOT = Path(__file__).resolve().parents[1]
SESSION = 0x0F1A7000
COUNTS_PER_M = 2048 / (2 * np.pi * 0.01)


def sizes() -> None:
    print("| image | target | flash [B] | RAM [B] |")
    print("|---|---|---:|---:|")
    for image, target in (("firmware-qemu.elf", "QEMU mps2-an386"),
                          ("nucleo_f446re.elf", "NUCLEO-F446RE")):
        out = subprocess.run(["arm-none-eabi-size", str(ROOT / "firmware" / "build" / image)],
                             capture_output=True, text=True, check=True).stdout
        text, data, bss = (int(x) for x in out.splitlines()[1].split()[:3])
        print(f"| `{image}` | {target} | {text + data} | {data + bss} |")


def _wait(t: SerialTransport, want, timeout_s: float = 2.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for m in t.receive(0.01):
            if want(m):
                return m
    raise RuntimeError("no answer")


def lockstep_cycle_us(device: str, cycles: int = 1000) -> np.ndarray:
    """A FORCE_COMMAND to the next STATE_REPORT [us], armed in lockstep."""
    with tempfile.TemporaryDirectory() as tmp, \
            EmulatorProcess(Path(tmp) / "rig", EmulatorOptions(device=device,
                                                               lockstep=True)) as emu:
        t = SerialTransport(emu.link)
        seq = SequenceCounter()
        t.send(Hello(seq.next(), session=SESSION))
        _wait(t, lambda m: isinstance(m, DeviceInfo))
        limit = round(0.47 * COUNTS_PER_M)
        t.send(Configure(seq.next(), 1000, 100_000, 26214, 4096, 2048, -limit, limit, 26214,
                         round(0.5 * 20 / 1.5 * COUNTS_PER_M), 250_000, 5243, session=SESSION))
        _wait(t, lambda m: isinstance(m, StateReport))
        t.send(Arm(seq.next(), session=SESSION))
        _wait(t, lambda m: isinstance(m, StateReport) and m.device_state == DeviceState.ARMED)
        out = []
        for _ in range(cycles):
            t0 = time.perf_counter()
            t.send(ForceCommand(seq.next(), 0, session=SESSION))
            _wait(t, lambda m: isinstance(m, StateReport))
            out.append((time.perf_counter() - t0) * 1e6)
        t.close()
    return np.array(out)


def realtime_swingup(device: str, period_ms: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp, \
            EmulatorProcess(Path(tmp) / "rig", EmulatorOptions(device=device)) as emu:
        out = Path(tmp) / "run"
        load = os.getloadavg()[0]
        subprocess.run([sys.executable, "-m", "ftsmc.cli.main", "run", "swingup", "--backend",
                        "hardware", "--port", emu.link, "--arm", "--calibration",
                        emu.options.write_calibration(Path(tmp) / "rig.toml"), "--duration",
                        "12", "--set", f"plant_options.control_timestep_s={period_ms / 1000:g}",
                        "--no-progress", "--out", str(out)], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
        s = json.loads((out / "summary.json").read_text())
    s["load"] = load
    return s


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devices", nargs="+",
                        default=["python", "firmware-host", "firmware-qemu"])
    parser.add_argument("--repeat", type=int, default=1, help="real-time runs per device")
    parser.add_argument("--period-ms", type=float, nargs="+", default=[1.0],
                        help="control periods of the real-time swing-ups [ms]")
    parser.add_argument("--swingup-only", action="store_true",
                        help="only the real-time swing-ups")
    args = parser.parse_args(argv)
    if not args.swingup_only:
        sizes()
        print("\n| device | lockstep cycle p50 [us] | p99 [us] |")
        print("|---|---:|---:|")
        for d in args.devices:
            c = lockstep_cycle_us(d)
            print(f"| {d} | {np.percentile(c, 50):.0f} | {np.percentile(c, 99):.0f} |",
                  flush=True)
    print("\n| device | period [ms] | load average | stop | swing-up [s] | upright held [s] | "
          "cycles | missed | late | response p99 [us] |")
    print("|---|---:|---:|---|---:|---:|---:|---:|---:|---:|")
    runs = [(d, p) for _ in range(args.repeat) for p in args.period_ms for d in args.devices]
    for d, period_ms in runs:
        s = realtime_swingup(d, period_ms)
        up = s.get("swingup_time_s")
        print(f"| {d} | {period_ms:g} | {s['load']:.1f} | {s['stop_reason']} | "
              f"{'-' if up is None else f'{up:.2f}'} | {s['upright_held_s']:.2f} | "
              f"{int(s['hw_cycles'])} | {int(s['hw_missed_cycles'])} | "
              f"{int(s['hw_deadline_late_cycles'])} | {s['hw_response_p99_us']:.0f} |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
