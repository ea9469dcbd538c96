"""Compare ``ftsmc bench --json`` runs of two builds, figure by figure, as a Markdown table.

    python scripts/bench_compare.py --before OLD1.json [OLD2.json ...] --after NEW1.json [...]

Run the two builds' benchmarks alternately on the same machine (old, new, old, new), so that
both sides see the same load; each side's figure is its best run (the highest rate, the lowest
time: on a shared machine the best run is the least disturbed). The table gives, for every
figure, both values, ``after / before``, the run-to-run spread (largest over smallest run of
either side: what the machine's noise alone does to a figure) and a verdict: ``better`` or
``worse`` (by the figure's good way, ``higher`` for rates and ratios, ``lower`` for times and
costs) only when the change exceeds that spread, else ``within noise``. Figures that measure a
reference (dm_control's cartpole, bare MuJoCo, bare batched physics) are marked as such: they
move with the machine, not with our code.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

#: Leaves that are configuration or verdicts, not measurements.
_SKIP = ("target", "met", "rigs", "rows", "n_pairs", "trials", "batch_lanes", "box_lanes")
#: Figures of someone else's code, measured as references in the same process.
_REFERENCES = ("dm_control_cartpole_step_per_s", "mj_step_per_s", "bare_batch_physics_steps_per_s",
               "bare_mj_step_per_s", "plant_only_steps_per_s", "env_step_per_s",
               "us_per_row_generic_ros2")


def flatten(tree: dict, prefix: str = "") -> dict[str, float]:
    """``{"block.key": value}`` of every numeric leaf of a bench JSON."""
    out: dict[str, float] = {}
    for key, value in tree.items():
        name = f"{prefix}.{key}" if prefix else key
        if isinstance(value, dict):
            out.update(flatten(value, name))
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out[name] = float(value)
    return out


def better_when_higher(name: str) -> bool:
    """Rates and ratios are better high; times, costs, slowdowns and sizes are better low."""
    leaf = name.rsplit(".", 1)[-1]
    return leaf.endswith(("_per_s", "_over_plant_only", "_over_mj_step", "_over_dm_control",
                          "_over_single_env", "_over_bare_physics", "_physics_share"))


def best(runs: list[dict[str, float]], name: str) -> float:
    values = [r[name] for r in runs if name in r and math.isfinite(r[name])]
    if not values:
        return math.nan
    return max(values) if better_when_higher(name) else min(values)


def spread(runs: list[dict[str, float]], name: str) -> float:
    """Largest over smallest of one side's runs of a figure (1.0 for one run; nan when a run is
    not positive: a cost measured as a difference of two timings can come out negative)."""
    values = [r[name] for r in runs if name in r and math.isfinite(r[name])]
    if not values or min(values) <= 0.0:
        return math.nan
    return max(values) / min(values)


def compare(before: list[dict], after: list[dict]) -> list[dict]:
    """One row per figure present on both sides. A change counts only beyond the run-to-run
    spread of either side (``noise``): a figure whose code did not change moves that much."""
    flat_before = [flatten(b) for b in before]
    flat_after = [flatten(a) for a in after]
    names = [n for n in flat_before[0] if all(n in f for f in flat_after)]
    rows = []
    for name in names:
        leaf = name.rsplit(".", 1)[-1]
        if leaf in _SKIP or "_targets." in name or name.startswith("targets."):
            continue
        old, new = best(flat_before, name), best(flat_after, name)
        higher = better_when_higher(name)
        ratio = new / old if old else math.nan
        noise = max(spread(flat_before, name), spread(flat_after, name))
        if leaf in _REFERENCES:
            verdict = "reference"
        elif not (ratio > 0.0 and math.isfinite(noise)):
            verdict = "noise"  # a value at or below zero: a difference of timings
        elif max(ratio, 1.0 / ratio) <= noise:
            verdict = "within noise"
        else:
            verdict = "better" if (ratio > 1.0) == higher else "worse"
        rows.append({"figure": name, "before": old, "after": new, "ratio": ratio,
                     "noise": noise, "better": "higher" if higher else "lower",
                     "verdict": verdict})
    return rows


def markdown(rows: list[dict]) -> str:
    lines = ["| figure | better | before | after | after / before | run-to-run spread | verdict |",
             "|---|---|---:|---:|---:|---:|---|"]
    for r in rows:
        lines.append(f"| `{r['figure']}` | {r['better']} | {r['before']:.4g} | {r['after']:.4g} | "
                     f"{r['ratio']:.3f} | {r['noise']:.2f} | {r['verdict']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", nargs="+", type=Path, required=True)
    parser.add_argument("--after", nargs="+", type=Path, required=True)
    args = parser.parse_args(argv)
    before = [json.loads(p.read_text()) for p in args.before]
    after = [json.loads(p.read_text()) for p in args.after]
    rows = compare(before, after)
    print(markdown(rows))
    counts = {v: [r["figure"] for r in rows if r["verdict"] == v]
              for v in ("better", "worse", "within noise", "noise", "reference")}
    print(f"\n{len(rows)} figures: " + ", ".join(f"{len(f)} {v}" for v, f in counts.items())
          + (f"; worse: {', '.join(counts['worse'])}" if counts["worse"] else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
