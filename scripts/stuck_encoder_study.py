"""Stuck-encoder detection through the real host path, under load (docs/hardware-stops.md).

What it measures: whether a frozen (stuck or disconnected) cart or pole encoder is caught,
by whom and with which fault code, how long after the freeze (device time), and how close the
true cart came to the end-stop switch and the hard stop, during the swing-up and the balance,
beside busy loops.

Each case starts ``ftsmc rig-emulator`` (real time) with ``--stuck-sensor {cart,pole}
--stuck-after-s T`` (the encoder freezes T s after the first ARM) and runs the command a user
types, ``ftsmc run swingup --backend hardware --port LINK --arm --calibration CAL --duration
12``, beside ``--hogs`` busy loops (``python3 -c 'while True: pass'``, started here and killed
afterwards). The default eight cases freeze each encoder twice during the swing-up (T = 1.0 and
2.5 s: the run starts about 1.6 s after ARM, once the pendulum rests) and twice during the
balance (T = 8 and 10 s). Per case, from the emulator's record (the true cart state) and the
run's output: who caught it and with which fault code, the time from the freeze to the
detection [device time], the cart's position and speed at detection, the closest approach to
the end-stop switch and whether the hard stop was hit. A case counts as caught when a fault or
stop followed the freeze and the cart never reached the end-stop switch.

``python scripts/stuck_encoder_study.py --hogs 2 --out runs/stuck_encoder_study.md``
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess

CASES = [("cart", 1.0), ("cart", 2.5), ("pole", 1.0), ("pole", 2.5),
         ("cart", 8.0), ("cart", 10.0), ("pole", 8.0), ("pole", 10.0)]
END_STOP_M = 0.47
HARD_STOP_M = 0.5
#: Cases frozen earlier than this [s after ARM] are in the swing-up (it takes about 5 s).
SWINGUP_END_S = 5.0


def calibration(path: Path, options: EmulatorOptions) -> Path:
    """examples/calibration.toml with ``[device] id`` set to the emulator's (an armed run
    needs it)."""
    text = (Path(__file__).resolve().parents[1] / "examples" / "calibration.toml").read_text()
    text, n = re.subn(r"(?m)^#?\s*id = 0x[0-9A-Fa-f]+", f"id = {options.device_id:#010x}", text,
                      count=1)
    if n != 1:
        raise SystemExit("examples/calibration.toml has no [device] id line to set")
    path.write_text(text)
    return path


def case(sensor: str, after_s: float, workdir: Path, duration_s: float) -> dict:
    options = EmulatorOptions(stuck_sensor=sensor, stuck_after_s=after_s)
    cal = calibration(workdir / "calibration.toml", options)
    link = workdir / f"rig-{sensor}-{after_s:g}"
    out = workdir / f"run-{sensor}-{after_s:g}"
    emu = EmulatorProcess(link, options).start()
    try:
        cmd = [sys.executable, "-m", "ftsmc.cli.main", "run", "swingup", "--backend", "hardware",
               "--port", emu.link, "--arm", "--calibration", str(cal), "--duration",
               str(duration_s), "--out", str(out), "--overwrite", "--no-progress"]
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        time.sleep(0.5)
    finally:
        emu.stop()
    records = emu.records()
    freeze = next((r for r in records if r["ev"] == "inject" and r.get("kind") == "stuck"), None)
    faults = [r for r in records if r["ev"] == "fault"]
    stops = [r for r in records if r["ev"] == "stop"]
    settled = [r for r in records if r["ev"] == "settled"]
    lines = (run.stderr.strip().splitlines() or [""])
    r = dict(sensor=sensor, stuck_after_s=after_s, exit=run.returncode, host_line=lines[-1],
             frozen=freeze is not None)
    if freeze is None:
        return r
    t0 = freeze["tick_us"]
    first = next((f for f in faults if f["t_us"] >= t0), None)
    stop = next((s for s in stops if s["t_us"] >= t0), None)
    if first is None and run.returncode == 0:
        stop = None  # the run's own end (its DISARM at the duration): nothing caught the freeze
    caught = first if first is not None else stop  # a device fault, else the host's DISARM
    if caught is not None:
        who = "device" if first is not None and (stop is None or first["t_us"] <= stop["t_us"]) \
            else "host"
        r.update(caught_by=who, code=first["fault"] if who == "device" else stop["cause"],
                 detection_ms=(caught["t_us"] - t0) / 1000)
        if who == "device" and "x_m" in first:
            r.update(x_m=first["x_m"], v_m_s=first.get("v_m_s"))
        elif stop is not None:
            r.update(x_m=stop["x_m"], v_m_s=stop["v_m_s"])
    after = [s for s in settled if s["t_us"] >= t0]
    if after:
        r.update(max_abs_x_m=after[0]["max_abs_x_m"], hard_stop=after[0]["hard_stop"],
                 end_stop_margin_mm=(END_STOP_M - after[0]["max_abs_x_m"]) * 1000)
    return r


def _fmt(r: dict, key: str, fmt: str) -> str:
    v = r.get(key)
    return "-" if v is None else format(v, fmt)


def phase(r: dict) -> str:
    return "swing-up" if r["stuck_after_s"] < SWINGUP_END_S else "balance"


def table(results: list[dict]) -> str:
    lines = ["| encoder | phase | frozen at [s after ARM] | caught by | fault code | freeze to "
             "detection [ms] | cart at detection [m] | speed [m/s] | closest approach to the "
             "end-stop switch [mm] | hard stop hit | the run's last line |",
             "|---|---|---:|---|---|---:|---:|---:|---:|---|---|"]
    for r in results:
        last = r["host_line"][:80].replace("|", "/")
        lines.append(f"| {r['sensor']} | {phase(r)} | {r['stuck_after_s']:g} | "
                     f"{r.get('caught_by', '-')} | {r.get('code', '-')} | "
                     f"{_fmt(r, 'detection_ms', '.0f')} | {_fmt(r, 'x_m', '+.3f')} | "
                     f"{_fmt(r, 'v_m_s', '+.2f')} | {_fmt(r, 'end_stop_margin_mm', '.0f')} | "
                     f"{'yes' if r.get('hard_stop') else 'no'} | `{last}` |")
    return "\n".join(lines)


def caught(r: dict) -> bool:
    return bool(r.get("caught_by")) and not r.get("hard_stop") \
        and r.get("end_stop_margin_mm", -1) > 0


def machine_load() -> str:
    return f"load average {os.getloadavg()[0]:.2f}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[1], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--hogs", type=int, default=2, help="busy loops beside (default 2)")
    parser.add_argument("--duration", type=float, default=12.0, help="run length [s]")
    parser.add_argument("--cases", help="e.g. cart:1,pole:8 (default: the eight cases)")
    parser.add_argument("--out", default="runs/stuck_encoder_study.md",
                        help="write the markdown table here ('-': stdout only; default "
                             "runs/stuck_encoder_study.md)")
    parser.add_argument("--json", help="write every case's figures here")
    args = parser.parse_args(argv)
    cases = CASES if not args.cases else [
        (c.split(":")[0], float(c.split(":")[1])) for c in args.cases.split(",")]
    started = time.strftime("%Y-%m-%d %H:%M %Z")
    idle = machine_load()
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
            for _ in range(args.hogs)]
    results = []
    try:
        time.sleep(1.0)
        with tempfile.TemporaryDirectory(prefix="stuck-") as tmp:
            for sensor, after in cases:
                r = case(sensor, after, Path(tmp), args.duration)
                results.append(r)
                print(json.dumps(r), flush=True)
        loaded = machine_load()
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    n = sum(caught(r) for r in results)
    command = "python scripts/stuck_encoder_study.py " + " ".join(
        argv if argv is not None else sys.argv[1:])
    u = os.uname()
    text = (f"Generated by `{command.strip()}` on {started}; machine: {u.sysname} {u.release} "
            f"{u.machine}, {os.cpu_count()} CPUs, {idle} before the busy loops, {loaded} at "
            f"the end with {len(hogs)} busy loop(s) beside.\n\n" + table(results)
            + f"\n\nCaught before the end-stop switch: {n} of {len(results)}.\n")
    print(text)
    if args.out and args.out != "-":
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0 if n == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
