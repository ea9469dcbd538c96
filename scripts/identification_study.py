"""Closed-loop benefit of identification on a perturbed MuJoCo rig (docs/identification.md).

The rig differs from the nominal (paper) one: pole mass x1.3, pole length x0.92, cart Coulomb
friction 0.8 N (nominal 0.1 N) and a 3 ms measurement delay (3 control steps at 1 ms). The study

1. records the built-in ``excite`` scenario on it (20 s) and a held-out excitation (other seed);
2. identifies the rig from the first log (``ftsmc identify``'s library entry point) and replays
   the held-out one;
3. runs ``swingup`` and ``track`` on the perturbed rig over a small Monte Carlo (start angle and
   sensor noise drawn per run) with the nominal model the controller had ("before") and with
   the identified one ("after": the tables of ``nominal.toml``, i.e. the identified nominal
   model and the swing-up's friction compensation), and reports the swing-up success rate and
   time and the tracking IAE of e1.

    python scripts/identification_study.py --out runs/identification [--runs 8]
    python scripts/identification_study.py --hardware --out runs/identification-hw

``--hardware`` closes the sim-to-real loop instead: ``ftsmc rig-emulator`` started with the
perturbed rig (pole 0.13 kg, 0.46 m, 0.8 N friction, encoders 3 ticks late), the excitation
recorded through the hardware adapter at 1 ms over the serial protocol, identified. On a shared,
loaded machine the host can stall past the device's 10 ms watchdog; the recording therefore uses
a 100 ms watchdog and link timeout and SCHED_FIFO where permitted (a rig's own host would not
need them).

Writes ``OUT/study.json`` and ``OUT/study.md`` (the tables docs/identification.md quotes) and the
identification outputs in ``OUT/identified/``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
import tomllib
from pathlib import Path

import numpy as np

from ftsmc.experiment.fileio import jsonable
from ftsmc.experiment.identification.fit import FitOptions
from ftsmc.experiment.identification.identify import identify
from ftsmc.experiment.runner import run_closed_loop
from ftsmc.experiment.scenarios import apply_overrides, build, load_scenario
from ftsmc.io import RunInfo, make_sink, run_guard

#: The perturbed rig (true plant) of the study.
PERTURBED = {"pole_mass_scale": 1.3, "pole_length_scale": 0.92, "cart_friction_n": 0.8,
             "measurement_delay_steps": 3}
TRUTH = {"pole_mass_kg": 0.13, "pole_length_m": 0.46, "cart_friction_n": 0.8,
         "delay_s": 0.003, "cart_mass_kg": 1.0}
#: Swing-up success: up and held until the end, no safety stop (as examples/sweeps/swingup_mc).
SWINGUP_DEADLINE_S = 15.0


def _overrides(options: dict) -> list[str]:
    return [f"plant_options.{k}={v!r}" for k, v in options.items()]


def record(path: Path, seed: int, controller_seed: int) -> None:
    """The excitation on the perturbed rig, logged without the scenario (truth hidden)."""
    config = apply_overrides(load_scenario("excite"),
                             _overrides(PERTURBED) + [f"controller.seed={controller_seed}"])
    built = build(config, seed=seed)
    sink = make_sink(path)
    with run_guard(sink):
        run_closed_loop(built.env, built.controller, built.reference,
                        state_keys=built.state_keys, duration_s=built.duration_s, sinks=[sink],
                        progress=False,
                        run_info=RunInfo("excite", control_period_s=built.env.control_timestep()))


def closed_loop(scenario: str, seed: int, fragment: dict | None) -> dict:
    """One run of ``scenario`` on the perturbed rig; start angle and noise drawn from ``seed``."""
    rng = np.random.default_rng(1000 + seed)
    plant = dict(PERTURBED, theta_noise_std_rad=0.001, x_noise_std_m=2e-4)
    if scenario == "swingup":
        plant["theta0"] = float(rng.uniform(2.8, 3.48))
    else:
        plant["theta0"] = float(rng.uniform(0.05, 0.15))
    config = apply_overrides(load_scenario(scenario), _overrides(plant))
    if fragment is not None:
        config["nominal"] = dict(fragment["nominal"])
        config["controller"]["supervisor"] = dict(fragment["controller"]["supervisor"])
    built = build(config, seed=seed)
    result = run_closed_loop(built.env, built.controller, built.reference,
                             state_keys=built.state_keys, duration_s=built.duration_s,
                             nominal_model=built.nominal_model, progress=False)
    s = result.summary
    up = (math.isfinite(s.get("swingup_time_s", math.inf))
          and s["swingup_time_s"] < SWINGUP_DEADLINE_S
          and s.get("stop_reason") == "duration reached")
    return {"seed": seed, "success": bool(up), "swingup_time_s": s.get("swingup_time_s"),
            "iae_e1": s["iae_e1"], "stop_reason": s.get("stop_reason"),
            "max_abs_x_m": s.get("max_abs_x_m")}


def hardware_path(out: Path, delay_ticks: int = 3) -> dict:
    """Record the excitation through the hardware adapter on the perturbed emulated rig and
    identify it; returns the recovered values against the truth."""
    from ftsmc.envs.emulator.options import EmulatorOptions
    from ftsmc.envs.emulator.process import EmulatorProcess
    from ftsmc.experiment.hardware_backend import hardware_scenario

    calibration = str(Path(__file__).resolve().parents[1] / "examples" / "calibration.toml")
    options = EmulatorOptions(pole_mass_kg=0.13, pole_length_m=0.46, cart_friction_n=0.8,
                              sensor_delay_ticks=delay_ticks, realtime_priority=10)
    log = out / "excite_hw.mcap"
    with EmulatorProcess(out / "rig", options) as emu:
        config = hardware_scenario(load_scenario("excite"), emu.link, True, calibration)
        config["plant_options"].update(watchdog_timeout_s=0.1, link_timeout_s=0.1,
                                       realtime_priority=10)
        built = build(config)
        sink = make_sink(log)
        with built.env, run_guard(sink):
            result = run_closed_loop(
                built.env, built.controller, built.reference, state_keys=built.state_keys,
                duration_s=built.duration_s, sinks=[sink], progress=False,
                run_info=RunInfo("excite", config={"plant_options": {
                    "calibration": calibration}},
                    control_period_s=built.env.control_timestep()))
    done = identify([log], out / "identified_hw", options=FitOptions(progress=False),
                    command=f"ftsmc identify {log} --out {out / 'identified_hw'}")
    v = done.result.values
    truth = dict(TRUTH, delay_s=delay_ticks * 1e-3)
    return {"steps": result.summary["steps"], "stop_reason": result.summary.get("stop_reason"),
            "missed_cycles": result.summary.get("hw_missed_cycles"),
            "late_cycles": result.summary.get("hw_late_cycles"),
            "identified": {k: {"value": v[k], "interval_95": done.result.intervals.get(k),
                               "truth": truth.get(k),
                               "error_pct": 100 * (v[k] / truth[k] - 1) if k in truth else None}
                           for k in done.result.free},
            "fit": {"iterations": done.result.iterations, "stopped": done.result.stopped,
                    "replay_rms_start": done.result.rms_start, "replay_rms": done.result.rms}}


def monte_carlo(runs: int, fragment: dict | None) -> dict:
    out = {}
    for scenario in ("swingup", "track"):
        rows = [closed_loop(scenario, seed, fragment) for seed in range(runs)]
        times = [r["swingup_time_s"] for r in rows if r["success"]]
        iae = [r["iae_e1"] for r in rows if r["stop_reason"] == "duration reached"]
        out[scenario] = {
            "runs": rows,
            "success_rate": sum(r["success"] for r in rows) / runs,
            "median_swingup_time_s": statistics.median(times) if times else math.inf,
            "completed": len(iae),
            "median_iae_e1": statistics.median(iae) if iae else math.inf,
            "mean_iae_e1": statistics.fmean(iae) if iae else math.inf,
        }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/identification", help="output folder")
    parser.add_argument("--runs", type=int, default=8, help="Monte Carlo runs per case")
    parser.add_argument("--hardware", action="store_true",
                        help="the hardware path against the emulated perturbed rig instead")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.hardware:
        report = hardware_path(out)
        (out / "hardware.json").write_text(json.dumps(jsonable(report), indent=2) + "\n")
        print(json.dumps(jsonable(report), indent=2))
        return 0

    record(out / "excite.mcap", seed=0, controller_seed=0)
    record(out / "held_out.mcap", seed=1, controller_seed=7)
    wall, cpu = time.perf_counter(), time.process_time()
    done = identify([out / "excite.mcap"], out / "identified", validate=[out / "held_out.mcap"],
                    options=FitOptions(progress=False),
                    command=f"ftsmc identify {out / 'excite.mcap'} --out {out / 'identified'} "
                            f"--validate {out / 'held_out.mcap'}")
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    v = done.result.values
    fragment = tomllib.loads(done.paths["nominal"].read_text())
    study = {
        "perturbed_rig": PERTURBED, "truth": TRUTH,
        "identified": {k: {"value": v[k], "interval_95": done.result.intervals.get(k),
                           "error_pct": 100 * (v[k] / TRUTH[k] - 1) if k in TRUTH else None}
                       for k in done.result.free},
        "fit": {"iterations": done.result.iterations, "stopped": done.result.stopped,
                "fit_s": done.result.elapsed_s, "identify_wall_s": wall,
                "identify_cpu_s": cpu, "replay_rms_start": done.result.rms_start,
                "replay_rms": done.result.rms},
        "validation": done.validation,
        "before": monte_carlo(args.runs, None),
        "after": monte_carlo(args.runs, fragment),
    }
    (out / "study.json").write_text(json.dumps(jsonable(study), indent=2) + "\n")
    (out / "study.md").write_text(markdown(study, args.runs))
    print(markdown(study, args.runs))
    return 0


def markdown(study: dict, runs: int) -> str:
    lines = ["| parameter | truth | identified | 95 % interval | error |", "|---|---|---|---|---|"]
    for k, row in study["identified"].items():
        truth = study["truth"].get(k)
        err = "" if row["error_pct"] is None else f"{row['error_pct']:+.2f} %"
        lines.append(f"| `{k}` | {'' if truth is None else f'{truth:g}'} | {row['value']:.5g} | "
                     f"+-{row['interval_95']:.2g} | {err} |")
    f = study["fit"]
    lines += ["", f"Fit: {f['iterations']} iterations ({f['stopped']}), identify "
              f"{f['identify_wall_s']:.0f} s wall / {f['identify_cpu_s']:.0f} s CPU. Replay RMS "
              f"on the training log: x {1e3 * f['replay_rms_start']['x_rms_m']:.3g} -> "
              f"{1e3 * f['replay_rms']['x_rms_m']:.3g} mm, "
              f"theta {1e3 * f['replay_rms_start']['theta_rms_rad']:.3g} -> "
              f"{1e3 * f['replay_rms']['theta_rms_rad']:.3g} mrad.", ""]
    v = study["validation"]
    lines += [f"Held-out log: x {1e3 * v['replay_rms_start']['x_rms_m']:.3g} -> "
              f"{1e3 * v['replay_rms']['x_rms_m']:.3g} mm, theta "
              f"{1e3 * v['replay_rms_start']['theta_rms_rad']:.3g} -> "
              f"{1e3 * v['replay_rms']['theta_rms_rad']:.3g} mrad.", "",
              f"| closed loop ({runs} runs each) | nominal model (before) | identified (after) |",
              "|---|---|---|"]
    b, a = study["before"], study["after"]
    lines.append(f"| swing-up success (up by {SWINGUP_DEADLINE_S:g} s and held) | "
                 f"{b['swingup']['success_rate']:.0%} | {a['swingup']['success_rate']:.0%} |")
    lines.append(f"| swing-up time, median of the successes [s] | "
                 f"{b['swingup']['median_swingup_time_s']:.2f} | "
                 f"{a['swingup']['median_swingup_time_s']:.2f} |")
    lines.append(f"| tracking IAE of e1, median [rad s] ({b['track']['completed']} / "
                 f"{a['track']['completed']} runs completed) | {b['track']['median_iae_e1']:.4g} | "
                 f"{a['track']['median_iae_e1']:.4g} |")
    lines.append(f"| tracking IAE of e1, mean [rad s] | {b['track']['mean_iae_e1']:.4g} | "
                 f"{a['track']['mean_iae_e1']:.4g} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
