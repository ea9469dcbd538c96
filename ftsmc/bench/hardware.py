"""Benchmarks of the hardware path: the wire codec, the real-time loop through the adapter
against the emulator, and the device watchdog's trip latency. Benchmarks print figures; they
assert nothing about speed.

``python scripts/hardware_bench.py [--seconds 8] [--trials 200]`` prints, on this machine:

* the swing-up supervisor (the ``swingup`` scenario's controller) through
  :class:`~ftsmc.envs.hardware.HardwareCartPendulum` at 1, 2 and 5 ms, with the emulator as a child
  process and, at 1 ms, on a thread of the host's process: jitter, response, late and missed
  cycles, command success (:meth:`~ftsmc.envs.hardware.HardwareCartPendulum.run_statistics`);
* the watchdog's trip latency after the last command, on the device clock and on the host's.

``ftsmc bench`` runs :func:`benchmark_codec` (the per-cycle encode and decode).
"""

from __future__ import annotations

import math
import os
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from ftsmc.envs.emulator.options import EmulatorOptions
from ftsmc.envs.emulator.process import EmulatorProcess, EmulatorThread
from ftsmc.envs.hardware import HardwareCartPendulum
from ftsmc.envs.hardware.protocol import (
    DEVICE_TO_HOST,
    Ack,
    Arm,
    ClearFault,
    Configure,
    DeviceInfo,
    DeviceState,
    ForceCommand,
    FrameDecoder,
    Hello,
    SequenceCounter,
    StateReport,
    decode_frame,
    encode_frame,
)
from ftsmc.envs.hardware.transport import SerialTransport
from ftsmc.envs.plant_params import CONTROL_TIMESTEP_S

__all__ = ["benchmark_codec", "benchmark_realtime", "benchmark_watchdog"]

#: The session nonce of the benchmarks' own protocol clients (any non-zero u32).
_BENCH_SESSION = 0xBE7C_0001


def benchmark_codec(n_pairs: int = 20_000, period_s: float = CONTROL_TIMESTEP_S.default
                    ) -> dict[str, float]:
    """Time the per-cycle host work: build + encode one ForceCommand, decode one StateReport.

    Parameters
    ----------
    n_pairs : int
        Cycles to time (the best of three runs is reported, to suppress scheduler noise).
    period_s : float
        Control period the pair is compared with [s].

    Returns
    -------
    dict
        ``encode_command_us``, ``decode_state_us`` and ``pair_us`` [us per message or pair],
        ``pair_fraction_of_period`` [1] and ``n_pairs``.
    """
    report = StateReport(
        seq=4321,
        device_time_us=123_456_789_012,
        pole_counts=-2048,
        cart_counts=150_000,
        applied_command=-12_345,
        last_command_seq=4320,
        fault_flags=0,
        switches=0,
        device_state=DeviceState.ARMED,
        rx_errors=3,
        foreign_frames=0,
    )
    report_frame = encode_frame(report)
    decoder = FrameDecoder(expect=DEVICE_TO_HOST)
    if decoder.feed(report_frame) != [report] or decode_frame(
        encode_frame(ForceCommand(seq=7, motor_command=-7, session=1))
    ) != ForceCommand(seq=7, motor_command=-7, session=1):
        raise AssertionError("benchmark round trip failed")

    def run_encode() -> float:
        t0 = time.perf_counter()
        for i in range(n_pairs):
            encode_frame(ForceCommand(i & 0xFFFF, (i & 0x3FFF) - 8192, session=1))
        return time.perf_counter() - t0

    def run_decode() -> float:
        feed = decoder.feed
        t0 = time.perf_counter()
        for _ in range(n_pairs):
            feed(report_frame)
        return time.perf_counter() - t0

    def run_pair() -> float:
        feed = decoder.feed
        t0 = time.perf_counter()
        for i in range(n_pairs):
            encode_frame(ForceCommand(i & 0xFFFF, (i & 0x3FFF) - 8192, session=1))
            feed(report_frame)
        return time.perf_counter() - t0

    enc = min(run_encode() for _ in range(3)) / n_pairs
    dec = min(run_decode() for _ in range(3)) / n_pairs
    pair = min(run_pair() for _ in range(3)) / n_pairs
    return {
        "encode_command_us": enc * 1e6,
        "decode_state_us": dec * 1e6,
        "pair_us": pair * 1e6,
        "pair_fraction_of_period": pair / period_s,
        "n_pairs": float(n_pairs),
    }


def benchmark_realtime(period_s: float = CONTROL_TIMESTEP_S.default, seconds: float = 8.0,
                       mode: str = "process", realtime_priority: int | None = None
                       ) -> dict:
    """Swing up and balance for ``seconds`` through the adapter at ``period_s``; the emulator
    runs as a child process (``mode="process"``) or on a thread (``"thread"``), both loops
    under SCHED_FIFO at ``realtime_priority`` if given. Returns
    :meth:`run_statistics` plus ``swingup_time_s`` (first time ``|theta| < 0.05`` rad held to the
    end, ``inf`` if never) and ``stop_reason``."""
    from ftsmc.factory import make_controller
    from ftsmc.gains import paper_gains
    from ftsmc.models import ReducedPendulumModel
    from ftsmc.swingup import wrap_angle

    options = EmulatorOptions(realtime_priority=realtime_priority or 0)
    with tempfile.TemporaryDirectory() as tmp:
        link = Path(tmp) / "rig"
        emulator = (EmulatorProcess(link, options, record="", stats="") if mode == "process"
                    else EmulatorThread(link, options))
        with emulator, HardwareCartPendulum(
                port=str(link), arm=True, calibration=options.calibration_dict(),
                control_timestep_s=period_s, duration_s=seconds, rest_hold_s=0.1,
                realtime_priority=realtime_priority) as env:
            controller = make_controller("supervisor", ReducedPendulumModel(), env,
                                         gains=paper_gains("rig"))
            controller.reset()
            ts = env.reset()
            upright_since = math.inf
            while not ts.last():
                o = ts.observation
                theta = float(o["theta"])
                u = controller.compute_cart_pole(env.time, theta, float(o["theta_dot"]),
                                                 float(o["x"]), float(o["x_dot"]), 0.0, 0.0, 0.0)
                ts = env.step(u)
                if abs(wrap_angle(float(ts.observation["theta"]))) < 0.05:
                    upright_since = min(upright_since, env.time)
                else:
                    upright_since = math.inf
            out: dict = env.run_statistics()
            out["stop_reason"] = env.stop_reason
    out["swingup_time_s"] = upright_since
    return out


def benchmark_watchdog(trials: int = 200, period_us: int = 1000,
                       watchdog_us: int = 10_000) -> dict[str, float]:
    """Arm, command for 15 periods, stop: how long until WATCHDOG latches, ``trials`` times.

    Returns p50/p99/max [us] of the latency after the last command on the device clock (from
    the emulator's record: command arrival to the tick that trips) and on the host clock (the
    command's write to the arrival of the report that shows the fault).
    """
    host_us: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        with EmulatorProcess(Path(tmp) / "rig") as emu, SerialTransport(emu.link) as t:
            seq = SequenceCounter()

            def answer(kind):
                deadline = time.monotonic() + 1.0
                while time.monotonic() < deadline:
                    for m in t.receive(0.01):
                        if isinstance(m, kind):
                            return m
                raise RuntimeError(f"no {kind.__name__}")

            def report():
                return answer(StateReport)

            t.send(Hello(seq.next(), session=_BENCH_SESSION))
            answer(DeviceInfo)
            t.send(Configure(seq.next(), period_us, watchdog_us, 1000, 0, 0, -30000, 30000, 1000,
                             100_000, 250_000, 1000, session=_BENCH_SESSION))
            answer(Ack)
            for _ in range(trials):
                t.send(Arm(seq.next(), session=_BENCH_SESSION))
                answer(Ack)
                for _ in range(15):
                    report()
                    t.send(ForceCommand(seq.next(), 0, session=_BENCH_SESSION))
                last = time.perf_counter()
                while not report().fault_flags:
                    pass
                host_us.append((time.perf_counter() - last) * 1e6)
                t.send(ClearFault(seq.next(), 0xFFFF, session=_BENCH_SESSION))
                answer(Ack)
        device_us = [e["latency_us"] for e in emu.records()
                     if e["ev"] == "fault" and e["fault"] == "WATCHDOG"]
    out: dict[str, float] = {"trials": float(trials), "timeout_us": float(watchdog_us),
                             "period_us": float(period_us)}
    for name, values in (("device", device_us), ("host", host_us)):
        a = np.asarray(values)
        out.update({f"{name}_p50_us": float(np.percentile(a, 50)),
                    f"{name}_p99_us": float(np.percentile(a, 99)),
                    f"{name}_max_us": float(a.max()), f"{name}_min_us": float(a.min())})
    return out


def process_cpu_s(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far [s] (Linux ``/proc``)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def soak_emulator(duration_s: float = 3600.0, every_s: float = 10.0, session_s: float = 1.0,
                  progress=None) -> dict[str, float]:
    """Run ``ftsmc rig-emulator`` for ``duration_s``; every ``every_s`` a host connects
    (HELLO, CONFIGURE), reads ``session_s`` of reports in a shadow run and closes the port.

    Returns the sessions tried and failed, the slowest connection (HELLO to CONFIGURE's ACK
    and the first report) [ms], the emulator's CPU share while no host was attached and over
    the whole soak [% of one core], and its tick overruns and largest tick lateness [us].
    """
    from ftsmc.envs.hardware import HardwareError

    out = {"sessions": 0.0, "failed_sessions": 0.0, "connect_max_ms": 0.0,
           "reports_read": 0.0}
    idle_cpu = idle_wall = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        with EmulatorProcess(Path(tmp) / "rig", record="") as emu:
            t_start = time.monotonic()
            cpu_start = process_cpu_s(emu.pid)
            next_session = t_start + every_s
            while time.monotonic() - t_start < duration_s:
                c0, w0 = process_cpu_s(emu.pid), time.monotonic()
                time.sleep(max(0.0, min(next_session, t_start + duration_s) - w0))
                idle_cpu += process_cpu_s(emu.pid) - c0
                idle_wall += time.monotonic() - w0
                if time.monotonic() - t_start >= duration_s:
                    break
                next_session += every_s
                out["sessions"] += 1
                t0 = time.perf_counter()
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        with HardwareCartPendulum(port=emu.link, handshake_retries=5,
                                                  duration_s=session_s, initial="current",
                                                  link_timeout_s=2.0) as env:
                            out["connect_max_ms"] = max(out["connect_max_ms"],
                                                        (time.perf_counter() - t0) * 1e3)
                            ts = env.reset()
                            while not ts.last():
                                ts = env.step(np.zeros(1))
                            out["reports_read"] += env.run_statistics()["hw_cycles"]
                except HardwareError as exc:
                    out["failed_sessions"] += 1
                    if progress is not None:
                        progress(f"session {int(out['sessions'])} failed: {exc}")
                if progress is not None:
                    progress(f"{time.monotonic() - t_start:7.0f} s: {int(out['sessions'])} "
                             f"sessions, {int(out['failed_sessions'])} failed")
            wall = time.monotonic() - t_start
            total_cpu = process_cpu_s(emu.pid) - cpu_start
            # The stats are written as the emulator exits: on a machine loaded by other jobs its
            # exit can take longer than stop()'s default wait, after which it is killed unwritten.
            emu.stop(timeout_s=60.0)
        stats = emu.stats()
    out.update(duration_s=wall, idle_cpu_percent=100 * idle_cpu / max(idle_wall, 1e-9),
               total_cpu_percent=100 * total_cpu / wall,
               tick_overruns=float(stats.get("tick_overruns", 0)),
               max_tick_lateness_us=float(stats.get("max_tick_lateness_us", 0)),
               host_hangups=float(stats.get("host_hangups", 0)))
    return out
