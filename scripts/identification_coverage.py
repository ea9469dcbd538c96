"""Coverage of the identification's 95 % intervals over hidden truths (docs/identification.md).

Draws ``--truths`` rigs with a fixed seed from the wide robustness box's ranges
(examples/sweeps/robustness_wide.toml): cart mass x0.6-1.6, pole mass x0.6-1.8, pole length
x0.85-1.15, Coulomb friction 0-2 N, viscous damping (cart and pivot) x0.5-5 log-uniform, delay
0-15 control steps, encoders of 1024-4096 counts/rev (pole) and 16000-65000 counts/m (cart) with
velocities from the counts (observer), position noise up to 2 mrad / 1 mm. Not drawn, because the
fitted model has no such term: the actuator lag and a force limit under the excitation's 15 N.
For each, records the built-in ``excite`` scenario (20 s), fits it with the truth hidden and
prints, per parameter, how often the stated 95 % interval contains the truth and the median and
largest error.

    python scripts/identification_coverage.py --truths 20 --out runs/identification_coverage

Writes ``OUT/coverage.json`` (every truth, value and interval) and ``OUT/coverage.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from pathlib import Path

import numpy as np

from ftsmc.experiment.fileio import jsonable
from ftsmc.experiment.identification.fit import FitOptions, fit
from ftsmc.experiment.identification.identify import _fit_spec
from ftsmc.experiment.identification.logdata import read_log
from ftsmc.experiment.runner import run_closed_loop
from ftsmc.experiment.scenarios import apply_overrides, build, load_scenario
from ftsmc.io import RunInfo, make_sink, run_guard

#: The rig's nominal values (models/cart_pendulum.xml) the drawn scales multiply.
NOMINAL = {"cart_mass_kg": 1.0, "pole_mass_kg": 0.1, "pole_length_m": 0.5,
           "cart_damping_ns_m": 0.1, "pivot_damping_nms_rad": 1e-4}
#: Parameters whose coverage is reported (the motor offset and dead band are zero on the rig).
REPORTED = ("cart_mass_kg", "pole_mass_kg", "pole_length_m", "cart_damping_ns_m",
            "cart_friction_n", "pivot_damping_nms_rad", "force_offset_n", "delay_s")


def draw(rng: np.random.Generator) -> tuple[dict, dict]:
    """One hidden rig: ``(plant_options, truth)``."""
    plant = {
        "cart_mass_scale": float(rng.uniform(0.6, 1.6)),
        "pole_mass_scale": float(rng.uniform(0.6, 1.8)),
        "pole_length_scale": float(rng.uniform(0.85, 1.15)),
        "cart_friction_n": float(rng.uniform(0.0, 2.0)),
        "damping_scale": float(np.exp(rng.uniform(np.log(0.5), np.log(5.0)))),
        "measurement_delay_steps": int(rng.integers(0, 16)),
        "pole_counts_per_rev": int(rng.integers(1024, 4097)),
        "cart_counts_per_m": float(rng.uniform(16000.0, 65000.0)),
        "velocity_from_counts": True, "velocity_estimator": "observer",
        "theta_noise_std_rad": float(rng.uniform(0.0, 0.002)),
        "x_noise_std_m": float(rng.uniform(0.0, 0.001)),
    }
    truth = {
        "cart_mass_kg": NOMINAL["cart_mass_kg"] * plant["cart_mass_scale"],
        "pole_mass_kg": NOMINAL["pole_mass_kg"] * plant["pole_mass_scale"],
        "pole_length_m": NOMINAL["pole_length_m"] * plant["pole_length_scale"],
        "cart_damping_ns_m": NOMINAL["cart_damping_ns_m"] * plant["damping_scale"],
        "cart_friction_n": plant["cart_friction_n"],
        "pivot_damping_nms_rad": NOMINAL["pivot_damping_nms_rad"] * plant["damping_scale"],
        "force_offset_n": 0.0,
        "delay_s": 1e-3 * plant["measurement_delay_steps"],
    }
    return plant, truth


def _override(key: str, value) -> str:
    text = ("true" if value else "false") if isinstance(value, bool) else repr(value)
    return f"plant_options.{key}={text}"


def record(path: Path, plant: dict, seed: int) -> None:
    """The excitation on the hidden rig, logged without the scenario (truth hidden)."""
    config = apply_overrides(load_scenario("excite"),
                             [_override(k, v) for k, v in plant.items()])
    built = build(config, seed=seed)
    sink = make_sink(path)
    with run_guard(sink):
        run_closed_loop(built.env, built.controller, built.reference,
                        state_keys=built.state_keys, duration_s=built.duration_s, sinks=[sink],
                        progress=False,
                        run_info=RunInfo("excite", control_period_s=built.env.control_timestep()))


#: The swing-up on each hidden rig, with the nominal and with the identified model: the wide
#: box's supervisor gains (its spec's ``[controllers] wide``), these start angles [rad] (9
#: evenly over the wide box's starts below horizontal, 1.6-4.7 rad: with 3 starts, one swing
#: more or less in a single run decided the median), the wide box's success (up before 10 s,
#: held to 15 s, no safety stop, rail kept).
TWIN_STARTS = tuple(round(1.6 + 3.1 * k / 8, 4) for k in range(9))
TWIN_DEADLINE_S = 10.0
WIDE_SPEC = Path(__file__).resolve().parents[1] / "examples" / "sweeps" / "robustness_wide.toml"


def swingup_on_truth(plant: dict, values: dict | None, seed: int) -> list[dict]:
    """The swing-up on the hidden rig ``plant`` from each of :data:`TWIN_STARTS`, with the
    nominal model (``values`` None) or with the identified masses, length and Coulomb friction
    (what ``nominal.toml`` of ``ftsmc identify`` sets)."""
    from ftsmc.experiment.sweep import load_spec

    (_label, gains), = load_spec(WIDE_SPEC).controllers
    out = []
    for theta0 in TWIN_STARTS:
        config = apply_overrides(load_scenario("swingup"), list(gains) + [
            _override(k, v) for k, v in {**plant, "theta0": theta0}.items()])
        if values is not None:
            config["nominal"] = {k: values[k] for k in ("cart_mass_kg", "pole_mass_kg",
                                                         "pole_length_m")} | {"gravity_m_s2": 9.8}
            config["controller"]["supervisor"]["cart_friction_n"] = values["cart_friction_n"]
        built = build(config, duration_s=15.0, seed=seed)
        s = run_closed_loop(built.env, built.controller, built.reference,
                            state_keys=built.state_keys, duration_s=15.0,
                            nominal_model=built.nominal_model, progress=False).summary
        up = (s.get("swingup_time_s", math.inf) < TWIN_DEADLINE_S
              and s.get("stop_reason") == "duration reached" and s.get("rail_margin_m", 0) > 0)
        out.append({"theta0": theta0, "success": bool(up),
                    "swingup_time_s": s.get("swingup_time_s")})
    return out


def twin_score(runs: list[dict]) -> tuple[int, float]:
    """(successes, median swing-up time of the successes [s]) of :func:`swingup_on_truth`."""
    times = [r["swingup_time_s"] for r in runs if r["success"]]
    return len(times), (statistics.median(times) if times else math.inf)


def one_truth(out: Path, index: int, plant: dict, truth: dict) -> dict:
    log = out / f"excite_{index:02d}.mcap"
    record(log, plant, seed=index)
    run = read_log(log)
    result = fit([run], _fit_spec(run.dt_s), FitOptions(progress=False))
    rows = {}
    for name in REPORTED:
        value = result.values[name]
        width = result.intervals.get(name)
        rows[name] = {"truth": truth[name], "value": value, "interval_95": width,
                      "error": value - truth[name],
                      "covered": None if width is None else abs(value - truth[name]) <= width}
    print(f"truth {index}: " + ", ".join(
        f"{k} {r['error']:+.3g}{'' if r['covered'] else ' (outside)'}" for k, r in rows.items())
        + f"; dead band {result.deadband_test}", flush=True)
    twin = {"nominal": swingup_on_truth(plant, None, index),
            "identified": swingup_on_truth(plant, result.values, index)}
    print(f"truth {index}: swing-up successes / median time, nominal {twin_score(twin['nominal'])}"
          f", identified {twin_score(twin['identified'])}", flush=True)
    return {"index": index, "plant_options": plant, "parameters": rows, "twin": twin,
            "deadband_test": result.deadband_test, "iterations": result.iterations,
            "stopped": result.stopped, "fit_s": result.elapsed_s}


def markdown(report: dict) -> str:
    rows = report["truths"]
    lines = [f"Over {len(rows)} hidden truths (seed {report['seed']}):", "",
             "| parameter | 95 % interval contains the truth | median abs. error | largest abs. "
             "error | median relative error |", "|---|---|---|---|---|"]
    for name in REPORTED:
        cells = [r["parameters"][name] for r in rows]
        fitted = [c for c in cells if c["covered"] is not None]
        covered = sum(c["covered"] for c in fitted)
        errors = [abs(c["error"]) for c in cells]
        relative = [abs(c["error"]) / c["truth"] for c in cells if c["truth"] > 0]
        rel = f"{100 * statistics.median(relative):.1f} %" if relative else "-"
        lines.append(f"| `{name}` | {covered} / {len(fitted)} | {statistics.median(errors):.3g} "
                     f"| {max(errors):.3g} | {rel} |")
    lines += ["", target_lines(rows), twin_lines(rows)]
    dropped = sum(r["deadband_test"].startswith("dropped") for r in rows)
    lines += ["", f"Dead band (true value 0): dropped by the Wald test on {dropped} of "
              f"{len(rows)} truths, kept on {len(rows) - dropped}."]
    return "\n".join(lines) + "\n"


#: The issue's targets: damping within this relative error, the delay within this [s].
DAMPING_TOLERANCE, DELAY_TOLERANCE_S = 0.25, 0.0005


def target_lines(rows: list[dict]) -> str:
    """How many truths meet the damping and delay targets, and the worst errors."""
    out = []
    for name in ("cart_damping_ns_m", "pivot_damping_nms_rad"):
        rel = [abs(r["parameters"][name]["error"]) / r["parameters"][name]["truth"]
               for r in rows]
        out.append(f"`{name}` within {100 * DAMPING_TOLERANCE:.0f} % on "
                   f"{sum(e <= DAMPING_TOLERANCE for e in rel)} of {len(rows)} (worst "
                   f"{100 * max(rel):.0f} %)")
    delay = [abs(r["parameters"]["delay_s"]["error"]) for r in rows]
    out.append(f"`delay_s` within {1000 * DELAY_TOLERANCE_S:g} ms on "
               f"{sum(e <= DELAY_TOLERANCE_S for e in delay)} of {len(rows)} (worst "
               f"{1000 * max(delay):.2f} ms)")
    return "Targets: " + "; ".join(out) + ".\n"


def twin_lines(rows: list[dict]) -> str:
    """The swing-up with the nominal against the identified model on each truth: at least as
    good means at least as many successes (the success already asks for up before the
    deadline); the median swing-up times are compared as well."""
    lines = [f"The swing-up on each hidden rig from {len(TWIN_STARTS)} starts ("
             + ", ".join(f"{t:g}" for t in TWIN_STARTS) + " rad; the wide box's supervisor "
             "gains and success), with the nominal model and with the identified one:", "",
             "| truth | nominal: successes, median swing-up time | identified: successes, median "
             "swing-up time | at least as many successes | median no later |",
             "|---|---|---|---|---|"]
    as_many = no_later = 0
    for r in rows:
        (n_ok, n_t), (i_ok, i_t) = twin_score(r["twin"]["nominal"]), twin_score(
            r["twin"]["identified"])
        as_many += i_ok >= n_ok
        no_later += i_t <= n_t
        lines.append(f"| {r['index']} | {n_ok}/{len(TWIN_STARTS)}, {n_t:.2f} s | "
                     f"{i_ok}/{len(TWIN_STARTS)}, {i_t:.2f} s | "
                     f"{'yes' if i_ok >= n_ok else 'no'} | {'yes' if i_t <= n_t else 'no'} |")
    totals = [sum(twin_score(r["twin"][k])[0] for r in rows) for k in ("nominal", "identified")]
    runs = len(rows) * len(TWIN_STARTS)
    lines += ["", f"The identified model succeeds at least as often as the nominal one on "
              f"{as_many} of {len(rows)} truths ({totals[1]} of {runs} swing-ups against "
              f"{totals[0]} of {runs}); its median swing-up time is no later on {no_later} of "
              f"{len(rows)}."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/identification_coverage", help="output folder")
    parser.add_argument("--truths", type=int, default=20, help="hidden truths drawn")
    parser.add_argument("--seed", type=int, default=2727, help="seed of the draws")
    parser.add_argument("--render", action="store_true",
                        help="only rewrite OUT/coverage.md from OUT/coverage.json")
    args = parser.parse_args(argv)
    out = Path(args.out)
    if args.render:
        text = markdown(json.loads((out / "coverage.json").read_text()))
        (out / "coverage.md").write_text(text)
        print(text)
        return 0
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    truths = [draw(rng) for _ in range(args.truths)]
    report = {"seed": args.seed,
              "truths": [one_truth(out, i, plant, truth)
                         for i, (plant, truth) in enumerate(truths)]}
    (out / "coverage.json").write_text(json.dumps(jsonable(report), indent=2) + "\n")
    text = markdown(report)
    (out / "coverage.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
