"""Worst-case stopping distances of the device's own stops (docs/hardware-stops.md).

What it measures: for every stop cause, how far the cart runs after the stop begins when it is
at its highest reachable speed heading for a hard stop, and whether it stops before it.

Each trial powers up ``ftsmc rig-emulator`` (real time, a real pty) with the cart at rest 0.40 m
from the centre, arms it and drives the full force limit (20 N) toward the far hard stop. The
device's own position limit bounds the speed the cart can have anywhere (it trips once the
predicted stopping point, with the deceleration the host sends in ``brake_decel_counts_s2``,
passes the limit), so the highest reachable speed heading for the stop is on that envelope: the
trigger is the instant the predicted stop comes within ``--margin-m`` of the limit, the last
moment before the device's own limit would act. Then, by kind:

* ``watchdog``: the host goes silent (the last command, full force, stays applied);
* ``watchdog-10ms``: the same with a 10 ms watchdog, triggered 0.15 m earlier, so that the
  watchdog itself is what trips;
* ``disarm``: zero and DISARM, what the host sends to stop;
* ``command-range``: a command beyond the configured limit (a device fault, COMMAND_RANGE);
* ``host-close``: the host closes the port without a word (HOST_CLOSED);
* ``host-sigkill``: the host is a child process, SIGKILLed at the trigger (lost link);
* ``host-sigterm``: the host is a child process running the real adapter, SIGTERMed at the
  trigger (a signal: the adapter's SIGTERM guard sends zero and DISARM);
* ``emulator-sigterm``: SIGTERM to the emulator (it brakes to rest, then exits);
* ``position-limit``: the host keeps driving full force toward the stop;
* ``soft-rail``: the real adapter with its soft rail limit (0.45 m) driving full force to it;
* ``guard-refused``: the real adapter is given a NaN action (a host fault);
* ``end-of-run``: the real adapter's run ends (``duration_s``) at the trigger;
* ``cart-encoder-lost``: the cart encoder freezes at the trigger and the host keeps driving:
  the device has no velocity to brake on (it brakes blind against its last estimate, then the
  cart coasts), listed apart.

Per trial the emulator's record gives the stop (its cause, the cart's true speed when it began),
its end, and the true cart's extremes until it is still; the table gives the speed at the stop,
the stopping distance, the closest approach to the hard stop it was heading for, and whether it
stopped before it. The exit status is 0 when every braking trial stopped before the hard stop.

``python scripts/stopping_distance.py --trials 3 --out runs/stopping_distance.md``
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.envs.hardware.calibration import load_calibration
from ftsmc.envs.hardware.options import HardwareOptions
from ftsmc.envs.hardware.protocol import (
    Ack,
    Arm,
    Configure,
    DeviceInfo,
    Disarm,
    ForceCommand,
    Hello,
    StateReport,
)
from ftsmc.envs.hardware.session import device_limits
from ftsmc.envs.hardware.transport import SerialTransport

KINDS = ("watchdog", "watchdog-10ms", "disarm", "command-range", "host-close", "host-sigkill",
         "host-sigterm", "emulator-sigterm", "position-limit", "soft-rail", "guard-refused",
         "end-of-run", "cart-encoder-lost")
#: Kinds where the device cannot brake (documented): not part of the pass criterion.
COAST_KINDS = ("cart-encoder-lost",)
START_M = 0.40
FORCE_N = 20.0
HARD_STOP_M = 0.5
PERIOD_US = 1000
SOFT_RAIL_M = 0.45


def rig(direction: int, watchdog_s: float = 0.1, **emulator):
    """Emulator options (cart at ``-direction * START_M``), the host calibration and its CONFIGURE
    fields (the host's own ``device_limits``)."""
    options = EmulatorOptions(x0_m=-direction * START_M, **emulator)
    cal = options.calibration_dict()
    hw = HardwareOptions(port="-", calibration=load_calibration(cal), arm=True,
                         watchdog_timeout_s=watchdog_s)
    return options, cal, hw


class RawHost:
    """The host side done by hand (a real SerialTransport): full force and the trigger."""

    def __init__(self, port: str, hw: HardwareOptions):
        self.t = SerialTransport(port)
        self.hw = hw
        self.cal = hw.calibration
        self.nonce = 0x51A7_0001
        self.seq = 0
        self.limits = device_limits(hw)
        self.samples: list[tuple[int, int]] = []

    def send(self, cls, *fields) -> int:
        self.seq = (self.seq + 1) & 0xFFFF
        self.t.send(cls(self.seq, *fields, session=self.nonce))
        return self.seq

    def wait(self, pred, timeout_s=2.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for m in self.t.receive(0.01):
                if pred(m):
                    return m
        raise RuntimeError("no answer")

    def connect_and_arm(self) -> None:
        hw, cal = self.hw, self.cal
        self.send(Hello)
        self.wait(lambda m: isinstance(m, DeviceInfo))
        seq = self.send(Configure, hw.period_us, hw.watchdog_us, cal.command_limit(FORCE_N),
                        cal.pole_counts_per_rev, cal.cart_counts_per_rev, *self.limits)
        self.wait(lambda m: isinstance(m, Ack) and m.acked_seq == seq)
        seq = self.send(Arm)
        self.wait(lambda m: isinstance(m, Ack) and m.acked_seq == seq)

    def x_v(self, report: StateReport) -> tuple[float, float]:
        """Position [m] and a 4 ms finite-difference speed [m/s] from the reports' counts."""
        s = self.samples
        s.append((report.device_time_us, report.cart_counts))
        while len(s) > 2 and s[-1][0] - s[1][0] >= 4000:
            s.pop(0)
        cpm = self.cal.cart_counts_per_m
        x = self.cal.cart_reference_m + (report.cart_counts - self.cal.cart_reference_counts) / cpm
        dt = (s[-1][0] - s[0][0]) * 1e-6
        return x, ((s[-1][1] - s[0][1]) / cpm / dt if dt > 0 else 0.0)


def triggered(x: float, v: float, direction: int, limit_m: float, decel: float,
              margin_m: float) -> bool:
    """The predicted stopping point is within ``margin_m`` of the position limit."""
    return direction * (x + v * abs(v) / (2 * decel)) >= limit_m - margin_m


def drive_raw(host: RawHost, direction: int, margin_m: float, stop_at_trigger=True):
    """Full force toward the stop until the trigger; returns (x, v) at the trigger."""
    cal = host.cal
    command = cal.motor_command(direction * FORCE_N)
    decel = host.limits[3] / cal.cart_counts_per_m
    limit_m = cal.end_stop_m
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        for m in host.t.receive(0.005):
            if isinstance(m, StateReport):
                x, v = host.x_v(m)
                if m.fault_flags:
                    return x, v
                if triggered(x, v, direction, limit_m, decel, margin_m):
                    return x, v
                host.send(ForceCommand, command)
    raise RuntimeError("no trigger within 5 s")


def child_host(port: str, direction: int, margin_m: float) -> None:
    """``--child-host``: drive, print TRIGGER at the trigger, keep driving until killed."""
    _, _, hw = rig(direction)
    host = RawHost(port, hw)
    host.connect_and_arm()
    drive_raw(host, direction, margin_m)
    print("TRIGGER", flush=True)
    command = host.cal.motor_command(direction * FORCE_N)
    while True:
        for m in host.t.receive(0.005):
            if isinstance(m, StateReport):
                host.send(ForceCommand, command)


def child_adapter(port: str, direction: int, margin_m: float) -> None:
    """``--child-adapter``: the real adapter drives; TRIGGER at the trigger, then drives on
    until a signal ends the process (its SIGTERM guard closes the adapter: zero, DISARM)."""
    import ftsmc.envs

    _, cal, _ = rig(direction)
    with ftsmc.envs.make("hardware", port=port, arm=True, calibration=cal, initial="current",
                         force_limit_n=FORCE_N, link_timeout_s=2.0) as env:
        decel = device_limits(env.options)[3] / env.calibration.cart_counts_per_m
        ts = env.reset()
        action = np.array([direction * FORCE_N])
        said = False
        while not ts.last():
            x, v = ts.observation["x"], ts.observation["x_dot"]
            if not said and triggered(x, v, direction, env.calibration.end_stop_m, decel,
                                      margin_m):
                print("TRIGGER", flush=True)
                said = True
            ts = env.step(action)
        print("ENDED " + str(env.stop_reason), flush=True)


def run_raw(kind: str, emu: EmulatorProcess, hw: HardwareOptions, direction: int,
            margin_m: float) -> tuple[float, float]:
    if kind in ("host-sigkill", "host-sigterm"):
        flag, sig = (("--child-host", signal.SIGKILL) if kind == "host-sigkill"
                     else ("--child-adapter", signal.SIGTERM))
        child = subprocess.Popen([sys.executable, __file__, flag, emu.link, str(direction),
                                  str(margin_m)], stdout=subprocess.PIPE, text=True)
        line = child.stdout.readline()
        child.send_signal(sig)
        child.wait(30)
        child.stdout.close()
        if not line.startswith("TRIGGER"):
            raise RuntimeError(f"child host found no trigger: {line!r}")
        time.sleep(0.6)
        return float("nan"), float("nan")
    host = RawHost(emu.link, hw)
    host.connect_and_arm()
    x, v = drive_raw(host, direction, margin_m)
    if kind in ("watchdog", "watchdog-10ms"):
        time.sleep(0.6)  # silent: the last command stays applied
    elif kind == "disarm":
        host.send(ForceCommand, 0)
        host.send(Disarm)
    elif kind == "host-close":
        host.t.close()
        time.sleep(1.0)
        return x, v
    elif kind == "emulator-sigterm":
        emu.process.send_signal(signal.SIGTERM)
        emu.process.wait(10)
    elif kind == "command-range":
        host.send(ForceCommand, direction * (host.cal.command_limit(FORCE_N) + 1))
    elif kind in ("position-limit", "cart-encoder-lost"):
        command = host.cal.motor_command(direction * FORCE_N)
        end = time.monotonic() + 0.6
        while time.monotonic() < end:
            for m in host.t.receive(0.005):
                if isinstance(m, StateReport):
                    host.send(ForceCommand, command)
    time.sleep(0.6)
    host.t.close()
    return x, v


def run_adapter(kind: str, emu: EmulatorProcess, cal: dict, direction: int, margin_m: float,
                duration_s: float | None) -> tuple[float, float, float]:
    """The real host path: returns (x, v, run time [s]) at the trigger (or at the run's end)."""
    import ftsmc.envs

    extra = {} if kind != "soft-rail" else {"soft_rail_limit_m": SOFT_RAIL_M}
    env = ftsmc.envs.make("hardware", port=emu.link, arm=True, calibration=cal,
                          initial="current", force_limit_n=FORCE_N, duration_s=duration_s,
                          link_timeout_s=2.0, **extra)
    limits = device_limits(env.options)
    decel = limits[3] / env.calibration.cart_counts_per_m
    try:
        ts = env.reset()
        action = np.array([direction * FORCE_N])
        while True:
            x, v = ts.observation["x"], ts.observation["x_dot"]
            if kind == "guard-refused" and triggered(x, v, direction,
                                                     env.calibration.end_stop_m, decel,
                                                     margin_m):
                t = env.time
                try:
                    env.step(np.array([np.nan]))
                except Exception:  # the guard refuses: zero and DISARM were sent
                    pass
                return x, v, t
            ts = env.step(action)
            if ts.last():
                return ts.observation["x"], ts.observation["x_dot"], env.time
    finally:
        time.sleep(0.6)
        env.close()


def trial(kind: str, direction: int, margin_m: float, workdir: Path,
          duration_s: float | None = None, freeze_s: float | None = None) -> dict:
    watchdog = 0.01 if kind == "watchdog-10ms" else 0.1
    if kind == "watchdog-10ms":
        margin_m = 0.15
    emulator = {}
    if kind == "cart-encoder-lost":  # freeze at the instant the trigger came in other trials
        emulator = {"stuck_sensor": "cart", "stuck_after_s": freeze_s}
    options, cal, hw = rig(direction, watchdog, **emulator)
    link = workdir / f"rig-{kind}-{direction}"
    emu = EmulatorProcess(link, options).start()
    run_time = None
    try:
        if kind in ("guard-refused", "end-of-run", "soft-rail"):
            x, v, run_time = run_adapter(kind, emu, cal, direction, margin_m, duration_s)
        else:
            x, v = run_raw(kind, emu, hw, direction, margin_m)
    finally:
        emu.stop()
    records = emu.records()
    armed = next((r["t_us"] for r in records if r["ev"] == "state" and r["new"] == "ARMED"),
                 None)
    stops = [r for r in records if r["ev"] == "stop"]
    ends = [r for r in records if r["ev"] == "stop_end"]
    faults = [r for r in records if r["ev"] == "fault"]
    settled = [r for r in records if r["ev"] == "settled"]
    out = dict(kind=kind, direction=direction, trigger_x_m=x, trigger_v_m_s=v,
               run_time_s=run_time, faults=[f["fault"] for f in faults], coast=False)
    first = min(stops + faults, key=lambda r: r["t_us"], default=None)
    if first is not None and armed is not None:
        out["armed_to_stop_s"] = (first["t_us"] - armed) * 1e-6
    if stops and ends:
        s, e = stops[0], ends[0]
        toward = max(direction * e["min_x_m"], direction * e["max_x_m"])
        out.update(cause=s["cause"], stop_x_m=s["x_m"], stop_v_m_s=s["v_m_s"],
                   end_x_m=e["x_m"], how=e["how"], duration_ms=e["duration_us"] / 1000,
                   distance_m=abs(e["x_m"] - s["x_m"]), closest_m=toward,
                   clearance_mm=(HARD_STOP_M - toward) * 1000,
                   before_hard_stop=toward < HARD_STOP_M - 1e-3,
                   before_switch=toward < options.end_stop_m)
    elif settled and first is not None:  # motor off at once, no braking: the cart coasts
        f = settled[0]
        freeze = next((r for r in records if r["ev"] == "inject" and r["kind"] == "stuck"),
                      None)
        first = freeze if freeze is not None else first  # from where braking would begin
        toward = max(direction * f["min_x_m"], direction * f["max_x_m"])
        motor_off = faults[0] if faults else {}
        speed = motor_off.get("v_m_s")
        out.update(cause=" then ".join(out["faults"][:2]) or None, coast=True,
                   stop_x_m=first.get("x_m"), stop_v_m_s=first.get("v_m_s"),
                   motor_off_v_m_s=speed, end_x_m=f["x_m"],
                   how=("coast" if speed is None else f"coast from {abs(speed):.1f} m/s"),
                   duration_ms=f["duration_us"] / 1000, distance_m=None,
                   closest_m=toward, clearance_mm=(HARD_STOP_M - toward) * 1000,
                   before_hard_stop=not f["hard_stop"], before_switch=toward < options.end_stop_m)
    else:
        out.update(cause=None, before_hard_stop=False)
    return out


def _span(xs: list[float], f: str) -> str:
    return "-" if not xs else (f"{min(xs):{f}}" if f"{min(xs):{f}}" == f"{max(xs):{f}}"
                               else f"{min(xs):{f}} to {max(xs):{f}}")


def table(results: list[dict]) -> str:
    lines = ["| stop kind | trials | stop cause (device record) | how it ended | speed at the "
             "stop [m/s] | stopping distance [m] | closest approach to the hard stop [mm] | "
             "stopped before the hard stop |",
             "|---|---:|---|---|---|---|---:|---|"]
    for kind in KINDS:
        rs = [r for r in results if r["kind"] == kind]
        if not rs:
            continue
        ok = [r for r in rs if r.get("cause")]
        causes = ", ".join(sorted({str(r.get("cause")) for r in rs}))
        hows = ", ".join(sorted({str(r.get("how", "-")) for r in rs}))
        v = [abs(r["stop_v_m_s"]) for r in ok if r.get("stop_v_m_s") is not None]
        d = [r["distance_m"] for r in ok if r.get("distance_m") is not None]
        c = [r["clearance_mm"] for r in ok]
        label = f"{kind} (no velocity to brake on)" if kind in COAST_KINDS else kind
        lines.append(f"| {label} | {len(rs)} | {causes} | {hows} | {_span(v, '.2f')} | "
                     f"{_span(d, '.3f')} | {min(c):.0f} | "
                     f"{sum(bool(r['before_hard_stop']) for r in rs)} of {len(rs)} |"
                     if c else f"| {label} | {len(rs)} | {causes} | {hows} | - | - | - | "
                     f"0 of {len(rs)} |")
    return "\n".join(lines)


def summary(results: list[dict]) -> str:
    braking = [r for r in results if r["kind"] not in COAST_KINDS]
    ok = [r for r in braking if r.get("cause")]
    lines = [f"Braking stops: {sum(bool(r['before_hard_stop']) for r in braking)} of "
             f"{len(braking)} trials stopped before the hard stop, "
             f"{sum(bool(r.get('before_switch')) for r in braking)} of {len(braking)} before "
             "the end-stop switch."]
    if ok:
        worst = min(ok, key=lambda r: r["clearance_mm"])
        fastest = max(ok, key=lambda r: abs(r.get("stop_v_m_s") or 0.0))
        lines.append(f"Smallest margin to the hard stop: {worst['clearance_mm']:.0f} mm "
                     f"({worst['kind']}, {abs(worst['stop_v_m_s']):.2f} m/s at the stop); "
                     f"highest speed at a stop: {abs(fastest['stop_v_m_s']):.2f} m/s "
                     f"({fastest['kind']}).")
    coast = [r for r in results if r["kind"] in COAST_KINDS]
    if coast:
        hit = sum(not r["before_hard_stop"] for r in coast)
        lines.append(f"Cart encoder lost (blind brake, then coasting): {hit} of {len(coast)} "
                     "trials reached the "
                     "hard stop.")
    return "\n\n".join(lines)


def machine() -> str:
    u = os.uname()
    return (f"{u.sysname} {u.release} {u.machine}, {os.cpu_count()} CPUs, load average "
            f"{os.getloadavg()[0]:.2f}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[1], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--trials", type=int, default=3, help="trials per kind and direction")
    parser.add_argument("--margin-m", type=float, default=0.02,
                        help="trigger this far before the predicted stop reaches the limit [m]")
    parser.add_argument("--kinds", default=",".join(KINDS),
                        help="comma-separated subset of: " + ", ".join(KINDS))
    parser.add_argument("--out", default="runs/stopping_distance.md",
                        help="write the markdown table here ('-': stdout only; default "
                             "runs/stopping_distance.md)")
    parser.add_argument("--json", help="write every trial's figures here")
    parser.add_argument("--child-host", nargs=3, metavar=("PORT", "DIRECTION", "MARGIN"),
                        help=argparse.SUPPRESS)
    parser.add_argument("--child-adapter", nargs=3, metavar=("PORT", "DIRECTION", "MARGIN"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    for flag, fn in ((args.child_host, child_host), (args.child_adapter, child_adapter)):
        if flag:
            port, direction, margin = flag
            fn(port, int(direction), float(margin))
            return 0
    kinds = args.kinds.split(",")
    unknown = set(kinds) - set(KINDS)
    if unknown:
        parser.error(f"unknown kinds {sorted(unknown)}")
    results = []
    end_times: dict[int, list[float]] = {1: [], -1: []}
    stop_times: dict[int, list[float]] = {1: [], -1: []}
    started = time.strftime("%Y-%m-%d %H:%M %Z")
    load0 = machine()
    with tempfile.TemporaryDirectory(prefix="stopping-") as tmp:
        for kind in kinds:
            for _ in range(args.trials):
                for direction in (1, -1):
                    duration = None
                    if kind == "end-of-run":  # end the run where the guard trials triggered
                        times = end_times[direction]
                        duration = round(statistics.median(times), 3) if times else 0.16
                    freeze = None
                    if kind == "cart-encoder-lost":  # freeze where the raw trials triggered
                        times = stop_times[direction]
                        # 20 ms before the stop came in the DISARM trials: the freeze
                        # always precedes the device's own limit
                        freeze = round(statistics.median(times) - 0.02, 3) if times else 0.14
                    r = trial(kind, direction, args.margin_m, Path(tmp), duration, freeze)
                    if kind == "guard-refused" and r["run_time_s"] is not None:
                        end_times[direction].append(r["run_time_s"])
                    if kind == "disarm" and r.get("armed_to_stop_s") is not None:
                        stop_times[direction].append(r["armed_to_stop_s"])
                    results.append(r)
                    print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                                      for k, v in r.items()}), flush=True)
    command = "python scripts/stopping_distance.py " + " ".join(argv if argv is not None
                                                                  else sys.argv[1:])
    text = (f"Generated by `{command.strip()}` on {started}; machine: {load0} at the start, "
            f"{machine().split(', ')[-1]} at the end. Cart at rest 0.40 m from the centre, "
            f"{FORCE_N:g} N toward the far hard stop (at {HARD_STOP_M} m) until the trigger, "
            f"{args.trials} trial(s) per kind and direction.\n\n"
            + table(results) + "\n\n" + summary(results) + "\n")
    print(text)
    if args.out and args.out != "-":
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0 if all(r["before_hard_stop"] for r in results if r["kind"] not in COAST_KINDS) \
        else 1


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
