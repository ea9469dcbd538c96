"""Regenerate docs/robustness.md: the swing-up's uncertainty box, its corners, the one-factor
stress tests and the LQR comparison, all run with ``ftsmc sweep`` (the library call behind it).

    python scripts/robustness_report.py [--out runs/robustness] [--workers 2]

Each study is a spec in ``examples/sweeps/``; its runs go to ``OUT/<study>`` and a restarted
report resumes there (``run_sweep`` skips the runs already in ``results.jsonl``). The numbers,
the tables and the plots of the page come from those folders only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import robustness_wide as wide  # this folder's wide-box sections

from ftsmc.experiment.sweep import load_spec, plan_runs, run_sweep, wilson_interval

ROOT = Path(__file__).resolve().parents[1]
#: Studies the page shows only in part (``--max-runs``), for its header.
PARTIAL: list[str] = []
SPECS = ROOT / "examples" / "sweeps"
DOC = ROOT / "docs" / "robustness.md"
FIGURES = ROOT / "docs" / "robustness"
#: One-factor stress specs: file, the factor's column, its label, the value's unit and the
#: value the range of >= 90 % success is grown from.
STRESS = (
    ("pole_length", "plant_options.pole_length_scale", "pole length", "x nominal", 1.0),
    ("pole_mass", "plant_options.pole_mass_scale", "pole mass", "x nominal", 1.0),
    ("coulomb", "plant_options.cart_friction_n", "cart Coulomb friction", "N", 0.0),
    ("damping", "plant_options.damping_scale", "viscous damping", "x nominal", 1.0),
    ("delay", "plant_options.measurement_delay_steps", "measurement delay", "ms", 0),
    ("constant_disturbance", "plant_options.disturbance", "constant pole disturbance",
     "rad/s^2", 0.5),
)


def run_study(spec_path: Path, out: Path, workers: int, max_runs: int | None = None):
    """Run (or resume) one study into ``out/<spec name>``; ``max_runs = 0`` only reads what is
    there (the page then says how many of the planned runs it shows)."""
    return run_spec(load_spec(spec_path), out, workers, max_runs)


def run_spec(spec, out: Path, workers: int, max_runs: int | None = None):
    """:func:`run_study` of a loaded spec."""
    result = run_sweep(spec, out / spec.name, workers=workers, progress=False,
                       max_runs=max_runs)
    if not result.summary["complete"]:
        PARTIAL.append(f"{spec.name}: {len(result.rows)} of {len(plan_runs(spec))}"
                       " planned runs finished")
    return spec, result


def rate_cell(ok: int, n: int) -> str:
    if n == 0:
        return "not run"
    lo, hi = wilson_interval(ok, n)
    return f"{ok}/{n} ({100 * ok / n:.1f} %, 95 % CI {100 * lo:.1f}-{100 * hi:.1f} %)"


def quantiles(values) -> dict[str, float]:
    v = np.sort(np.asarray(values, dtype=float))
    if v.size == 0:
        v = np.array([math.nan])
    return {f"p{q}": float(np.percentile(v, q, method="higher")) for q in (50, 90, 95, 99)} \
        | {"max": float(v[-1])}


def failure_mode(row: dict) -> str:
    reason = row.get("stop_reason") or row.get("error") or ""
    if "rail" in reason:
        caught = math.isfinite(row.get("first_catch_time_s", math.inf))
        return "safety stop at the soft rail limit, " + ("in balance after a catch" if caught
                                                        else "during the swing-up")
    if row.get("error"):
        return "error: " + row["error"][:60]
    if not math.isfinite(row.get("first_catch_time_s", math.inf)):
        return "never caught (energy limit cycle outside the catch region)"
    if row.get("swingup_time_s", math.inf) >= 10.0:
        return "caught, but not settled within 0.05 rad before 10 s"
    if row.get("rail_margin_m", math.inf) <= 0.0:
        return (f"cart {-row['rail_margin_m'] * 1e3:.2f} mm beyond the soft rail limit (the "
                "measured position, quantised and noisy, stayed inside: no safety stop)")
    return "other: " + reason


def box_section(rows: list[dict]) -> tuple[str, dict]:
    ok = [r for r in rows if r["success"]]
    q = quantiles([r["swingup_time_s"] for r in ok])
    lines = ["| | value |", "|---|---|",
             f"| success | {rate_cell(len(ok), len(rows))} |"]
    lines += [f"| swing-up time {k} (successful runs) | {v:.2f} s |" for k, v in q.items()]
    x = quantiles([r["max_abs_x_m"] for r in rows])
    lines.append(f"| largest cart excursion p50 / p99 / max | {x['p50']:.3f} / {x['p99']:.3f} / "
                 f"{x['max']:.3f} m (soft rail limit 0.45 m) |")
    fails = [r for r in rows if not r["success"]]
    text = "\n".join(lines) + "\n\n"
    if fails:
        text += "Failing draws (each line reruns the draw bit for bit):\n\n"
        for r in fails:
            text += f"- `{r['run_id']}`: {failure_mode(r)}\n\n  ```\n  {r['command']}\n  ```\n"
    else:
        text += "No draw failed.\n"
    return text, {"success": len(ok), "runs": len(rows),
                  "ci95": wilson_interval(len(ok), len(rows)), "swingup_time_s": q}


def _value(v):
    return v.get("amplitude") if isinstance(v, dict) else v


def stress_section(studies: dict, stress=STRESS) -> tuple[str, dict]:
    lines = ["| factor | value | success | swing-up time p50 (catch time for the constant "
             "disturbance) |", "|---|---|---|---|"]
    limits = {}
    for name, key, label, unit, nominal, *_ in stress:
        if name not in studies:
            continue
        rows = studies[name]
        by = {}
        for r in rows:
            by.setdefault(_value(r[key]), []).append(r)
        good = []
        for v in sorted(by):
            mine = by[v]
            ok = sum(r["success"] for r in mine)
            # The constant disturbance's success is the catch (see the page), so its time.
            metric = "first_catch_time_s" if name == "constant_disturbance" else "swingup_time_s"
            t = [r[metric] for r in mine if r["success"]]
            med = f"{np.median(t):.2f} s" if t else "-"
            lines.append(f"| {label} [{unit}] | {v:g} | {ok}/{len(mine)} | {med} |")
            if ok >= 0.9 * len(mine):
                good.append(v)
        limits[name] = _contiguous(sorted(by), good, nominal)
    return "\n".join(lines) + "\n", limits


def _contiguous(values, good, nominal):
    """The range of grid values around ``nominal`` where every value reaches 90 %."""
    if nominal not in good:
        return None
    i = values.index(nominal)
    lo = hi = i
    while lo > 0 and values[lo - 1] in good:
        lo -= 1
    while hi < len(values) - 1 and values[hi + 1] in good:
        hi += 1
    return [values[lo], values[hi]]


def stress_plot(studies: dict, path: Path, stress=STRESS, title="one-factor stress tests"
                ) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [s for s in stress if s[0] in studies]
    fig, axes = plt.subplots(2, (len(names) + 1) // 2, figsize=(4 * ((len(names) + 1) // 2), 6),
                             squeeze=False)
    for ax, (name, key, label, unit, *_) in zip(axes.flat, names, strict=False):
        by = {}
        for r in studies[name]:
            by.setdefault(_value(r[key]), []).append(bool(r["success"]))
        xs = sorted(by)
        ax.plot(xs, [np.mean(by[v]) for v in xs], marker="o")
        ax.axhline(0.9, color="tab:red", lw=0.8, ls="--")
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(f"{label} [{unit}]", fontsize=8)
        ax.set_ylabel("success rate")
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.suptitle(f"{title} (dashed: 90 %)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def lqr_section(box_rows: list[dict], lqr_rows: list[dict]) -> tuple[str, dict]:
    n = len(lqr_rows)
    ftsmc = [r for r in box_rows if r["sample"] < n]
    lines = ["| inner law | success | swing-up time p50 / p95 | max \\|x\\| p95 | "
             "chattering TV p50 | ISV p50 |", "|---|---|---|---|---|---|"]
    out = {}
    for label, rows in (("FTSMC (Remark 3)", ftsmc), ("LQR", lqr_rows)):
        ok = [r for r in rows if r["success"]]
        t = [r["swingup_time_s"] for r in ok] or [math.nan]
        tv = [r.get("chattering_tv_per_s", math.nan) for r in ok] or [math.nan]
        isv = [r.get("isv", math.nan) for r in ok] or [math.nan]
        x = [r["max_abs_x_m"] for r in rows] or [math.nan]
        lines.append(f"| {label} | {rate_cell(len(ok), len(rows))} | "
                     f"{np.percentile(t, 50):.2f} / {np.percentile(t, 95, method='higher'):.2f}"
                     f" s | {np.percentile(x, 95, method='higher'):.3f} m | "
                     f"{np.nanmedian(tv):.4g} | {np.nanmedian(isv):.4g} |")
        out[label] = {"success": len(ok), "runs": len(rows)}
    return "\n".join(lines) + "\n", out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "runs" / "robustness"))
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--max-runs", type=int, help="run at most this many new runs per study "
                    "(0: only report the runs already in --out)")
    args = ap.parse_args()
    out = Path(args.out)
    load = [os.getloadavg()[0]]
    opts = (out, args.workers, args.max_runs)
    _, box = run_study(SPECS / "robustness.toml", *opts)
    _, corners = run_study(SPECS / "robustness_corners.toml", *opts)
    studies = {name: run_study(SPECS / "stress" / f"{name}.toml", *opts)[1].rows
               for name, *_ in STRESS}
    _, lqr = run_study(SPECS / "robustness_lqr.toml", *opts)
    wide_text, wide_numbers = wide_part(opts)
    load.append(os.getloadavg()[0])
    FIGURES.mkdir(parents=True, exist_ok=True)
    for png in ("success_map.png", "success.png", "distributions.png"):
        if (box.out / png).exists():
            shutil.copy(box.out / png, FIGURES / f"box_{png}")
    stress_plot(studies, FIGURES / "stress.png")
    box_text, box_numbers = box_section(box.rows)
    stress_text, limits = stress_section(studies)
    lqr_text, lqr_numbers = lqr_section(box.rows, lqr.rows)
    corner_ok = sum(r["success"] for r in corners.rows)
    numbers = {"box": box_numbers, "corners": [corner_ok, len(corners.rows)],
               "stress_limits_90": limits, "lqr": lqr_numbers, "wide": wide_numbers,
               "load_1min": load, "commit": _commit(), "partial": PARTIAL}
    (FIGURES / "numbers.json").write_text(json.dumps(numbers, indent=2) + "\n")
    DOC.write_text(render(box_text, corner_ok, len(corners.rows), stress_text, limits,
                          lqr_text, numbers, wide_text))
    print(f"wrote {DOC}")
    return 0


def wide_part(opts) -> tuple[str, dict]:
    """The estimator study, the wide box, its corners and its stress tests: the page's text
    and the numbers."""
    estimator = wide.estimator_runs()
    box_spec, box = run_study(SPECS / "robustness_wide.toml", *opts)
    _, corners = run_study(SPECS / "robustness_wide_corners.toml", *opts)
    studies = {name: run_study(SPECS / "stress_wide" / f"{name}.toml", *opts)[1].rows
               for name, *_ in wide.STRESS_WIDE}
    tuning = [(spec.seed, run_spec(spec, *opts)[1].rows)
              for spec in wide.tuning_specs(SPECS / "robustness_wide.toml")]
    FIGURES.mkdir(parents=True, exist_ok=True)
    for png in ("success_map.png", "success.png"):
        if (box.out / png).exists():
            shutil.copy(box.out / png, FIGURES / f"wide_{png}")
    stress_plot(studies, FIGURES / "stress_wide.png", wide.STRESS_WIDE,
                "one-factor stress tests, wide box settings")
    box_text, box_numbers = box_section(box.rows)
    stress_text, limits = stress_section(studies, wide.STRESS_WIDE)
    corner_ok = sum(r["success"] for r in corners.rows)
    text = wide.estimator_section(estimator) + wide.wide_section(
        box_text, box_numbers, wide.failure_counts(box.rows, failure_mode), corner_ok,
        len(corners.rows), stress_text, wide.wide_limit_lines(limits),
        wide.corner_table(corners.rows), wide.static_lean_lines(box.rows),
        wide.gains_table(box_spec.controllers),
        wide.tuning_line(tuning))
    return text, {"box": box_numbers, "corners": [corner_ok, len(corners.rows)],
                  "stress_limits_90": limits, "estimator": estimator}


def _partial(partial: list[str]) -> str:
    if not partial:
        return ""
    return ("\n\n**Partial results**: " + "; ".join(partial) + ". Rerun the script to finish "
            "them (it resumes).")


TARGETS = {"pole_length": (0.8, 1.2), "pole_mass": (0.5, 2.0), "coulomb": (0.0, 2.5),
           "delay": (0, 30), "constant_disturbance": (0.5, 1.5)}


def _limit_lines(limits: dict) -> str:
    out = ["| factor | range with >= 90 % success (measured grid) | issue's target | met |",
           "|---|---|---|---|"]
    for name, _key, label, unit, _nominal in STRESS:
        lim = limits.get(name)
        target = TARGETS.get(name)
        shown = "none" if lim is None else f"{lim[0]:g} to {lim[1]:g} {unit}"
        met = "-" if target is None else ("yes" if lim is not None and lim[0] <= target[0]
                                          and lim[1] >= target[1] else "no")
        tgt = "-" if target is None else f"{target[0]:g} to {target[1]:g} {unit}"
        out.append(f"| {label} | {shown} | {tgt} | {met} |")
    return "\n".join(out) + "\n"


def render(box_text, corner_ok, corner_n, stress_text, limits, lqr_text, numbers,
           wide_text) -> str:
    """The page: fixed prose around the generated tables, one function per section."""
    return "".join((
        _intro_section(numbers),
        _box_section(box_text, numbers),
        _corners_section(corner_ok, corner_n),
        _stress_section(stress_text, limits),
        _lqr_section(lqr_text),
        wide_text,
        _supervisor_section(),
    ))


def _intro_section(numbers) -> str:
    """Title, how to regenerate, and the run conditions."""
    return f"""# Swing-up robustness

The rig's main job is the swing-up (`ftsmc run swingup`): energy pumping from hanging, a catch,
FTSMC balance with cart centring (`ftsmc/swingup.py`). This page measures how it survives a
rig that differs from the nominal model. Every number below comes from `ftsmc sweep` runs on
the MuJoCo rig, regenerated by

```
python scripts/robustness_report.py        # writes this page and docs/robustness/
```

(commit {numbers["commit"]}; 1-minute load average {numbers["load_1min"][0]:.1f} at the start
and {numbers["load_1min"][1]:.1f} at the end, on a shared 2-core machine: the results do not
depend on it, the wall time does).{_partial(numbers["partial"])}

"""


def _box_section(box_text, numbers) -> str:
    """The uncertainty box study: its spec, success rate and plots."""
    b = numbers["box"]
    lo, hi = b["ci95"]
    return f"""## The uncertainty box

`examples/sweeps/robustness.toml`: cart and pole mass x0.8-1.2, pole length x0.9-1.1, cart
Coulomb friction 0-1.5 N, viscous damping (cart and pivot) x0.5-5 (log-uniform), the plant's
force limit 16-24 N while the controller keeps 20 N, angle noise up to 2 mrad and position noise
up to 1 mm, measurement delay 0-10 ms, start angle pi +- 0.35 rad, and a disturbance of the pole
channel (none, square, triangle, noise, step, impulse) of amplitude up to 1 rad/s^2.

A run succeeds when it swung up before 10 s (`swingup_time_s`: from then on |theta| < 0.05 rad
until the end), held upright to the end of the 15 s run, had no safety stop and kept the cart
off the end stops (`rail_margin_m > 0`: never beyond the soft rail limit, 5 cm inside them).

{box_text}
Success rate {100 * b["success"] / b["runs"]:.1f} % with the 95 % Wilson interval
{100 * lo:.1f}-{100 * hi:.1f} % ({b["runs"]} draws; the issue asks for at least 99 %).

![success over each parameter](robustness/box_success.png)

The success map plots the two parameters that best separate the failures from the successes
(`ftsmc sweep` ranks every numeric parameter by the Mann-Whitney separation |2 AUC - 1| and
plots the best two; with no failure it keeps the spec's first two):

![success map](robustness/box_success_map.png)

![metric distributions](robustness/box_distributions.png)

"""


def _corners_section(corner_ok, corner_n) -> str:
    """The 32 corner draws of the box."""
    return f"""## The corners

`examples/sweeps/robustness_corners.toml`: 32 draws, every factor at one of its two extremes,
disturbances at full amplitude. {corner_ok} of {corner_n} succeed (the issue asks for at least
31). `make test` runs the same 32 draws
(`tests/test_swingup.py::test_swingup_survives_the_corners_of_the_uncertainty_box`).

"""


def _stress_section(stress_text, limits) -> str:
    """The one-factor stress tests and their limits."""
    return f"""## One-factor stress limits

`examples/sweeps/stress/*.toml`: one factor on a grid, everything else nominal, five start
angles across pi +- 0.35 rad at each value, 1 mrad angle and 0.5 mm position noise. The constant
pole disturbance is a step at t = 0; it needs a constant lean d / a1 (0.048 rad at
1.5 rad/s^2), as large as the 0.05 rad band of `swingup_time_s`, so there success is: caught
before 10 s and never released, no safety stop, cart off the end stops.

{stress_text}
{_limit_lines(limits)}
![stress tests](robustness/stress.png)

Where a stress run fails without ever being caught (`first_catch_time_s = inf` in the study's
`results.csv`), the pump never brought the pole into the catch region: the supervisor computes
the pole's energy and the unstable mode with the nominal length and masses, and its adapted
energy target (raised after a swing that turned back short of the top, lowered after one that
went over it) moves in steps of `energy_margin_step`. On a pole 0.7 x nominal (measured on one
run from hanging at rest) the target then alternates between 0.37 and 0.45 m g L: one swing
stalls short of the top, the next passes it at about 3 rad/s, too fast for the catch region.
Identified parameters in the nominal model (`CartPoleParameters`) would remove that mismatch
(not measured here).

"""


def _lqr_section(lqr_text) -> str:
    """FTSMC against an LQR inner law on the same draws."""
    return f"""## FTSMC against an LQR inner loop

`examples/sweeps/robustness_lqr.toml`: the first 40 draws of the box (same seed, so the same
plants and disturbances) with the LQR baseline (`ftsmc.baselines.LinearStateFeedback.lqr`) as
the inner law of the same supervisor (`controller.inner = "lqr"`), against the FTSMC runs of
the box study on those draws.

{lqr_text}
"""


def _supervisor_section() -> str:
    """What the supervisor does (fixed prose: it describes code, not a run)."""
    return """## The supervisor

What makes the swing-up independent of the nominal parameters (`ftsmc/swingup.py`; the gains
are `SupervisorGains`, listed in `docs/scenarios.md`):

- **Energy target adapted per swing.** The pump aims at `E0 = energy_margin m g L` (5 % at
  the start), with the gain normalised by `m g L`. Once per swing the target moves by
  `energy_margin_step` (0.08 m g L): down after the pole went over the top without a catch
  (friction that holds the cart, or a disturbance feeding a spinning pole), up after it turned
  back in the upper half outside the catch region (losses, a pole longer or shorter than
  nominal), within +-`energy_margin_max` (0.5 m g L). The pole must pass the lower half
  between two adaptations, so sensor noise around a turning point adapts once. A missed catch
  leaves the pump running, which re-pumps toward the adapted target.
- **Catch region from the balance's basin.** The catch needs the unstable mode of upright,
  `theta + theta'/lambda` with `lambda = sqrt(a1)` from the nominal model, within 0.15 rad
  (with |theta| < 0.6 rad and |theta'| < 4 rad/s), and room for the cart: its stopping point
  `x + v lean_lag_s + v|v| / (2 g tan(center_max_rad))` within 0.25 m of the centre, where `v`
  is the cart velocity after the catch, the measured one plus what the catch itself adds,
  `-4L/3 theta' - g int theta dt` along the reference's glide to upright, and `lean_lag_s`
  (0.25 s) the time the outer loop's lean needs before it acts on the cart (the pole must lean
  first: non-minimum phase).
- **Bumpless transfer.** At the catch the smoothed reference starts at the caught state, so the
  inner law starts with no error and no reaching kick on the cart.
- **Cart centring in balance**: the lean `0.15 x + 0.25 x' + 0.05 int x dt` [rad] up to 0.3 rad,
  the integral frozen while the lean saturates (a constant disturbance no longer parks the
  cart at `x = theta*/k_x`), and a rail-aware term: when the stopping point comes within
  `center_rail_m` (5 cm) of the rail limit while the cart heads there, the lean brakes with its
  bound.
- **Delay compensation.** The inner law gets the pole state predicted `delay_compensation_s`
  (10 ms) ahead on the upright linearisation driven by the forces of that stretch, so a
  measurement delay does not eat the fast inner loop's phase margin.
- **Friction compensation** of the nominal cart friction in the swing-up force.
- **Parameters from the model.** Masses, length and gravity come from the nominal
  `CartPoleParameters` and the friction to compensate from `SupervisorGains`, so identified
  values flow in there.

The safety properties are unchanged: every force is clamped to the 20 N limit, the inner law is
never used beyond `release_angle_rad` (0.9 rad, |cos theta| >= 0.62, so `b` is never inverted
where it is small), the swing-up brakes before the rail limit and the guard's soft rail limit
stops the run.
"""


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, check=True,
                              capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


if __name__ == "__main__":
    raise SystemExit(main())
