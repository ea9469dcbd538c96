"""``scripts/bench_compare.py``: two builds' ``ftsmc bench --json`` runs, figure by figure."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _bench(rate, step_us, ratio, reference):
    return {"batch": {"rigs": 256, "batch_closed_loop_steps_per_s": rate,
                      "batch_over_bare_physics": ratio,
                      "bare_batch_physics_steps_per_s": reference},
            "controller_step": {"remark3": {"median_us": step_us}},
            "batch_targets": {"batch_closed_loop_steps_per_s": {"target": 3e5, "met": False}}}


def test_each_side_takes_its_best_run_and_only_changes_beyond_the_spread_count(tmp_path):
    files = {}
    for name, tree in {"old1": _bench(200e3, 8.0, 0.40, 500e3),
                       "old2": _bench(210e3, 7.0, 0.48, 520e3),
                       "new1": _bench(250e3, 9.5, 0.45, 450e3),
                       "new2": _bench(240e3, 9.6, 0.44, 480e3)}.items():
        files[name] = tmp_path / f"{name}.json"
        files[name].write_text(json.dumps(tree))
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_compare.py"),
                           "--before", str(files["old1"]), str(files["old2"]),
                           "--after", str(files["new1"]), str(files["new2"])],
                          capture_output=True, text=True, check=True)
    rows = {line.split("|")[1].strip(" `"): [c.strip() for c in line.split("|")[2:-1]]
            for line in proc.stdout.splitlines() if line.startswith("| `")}
    # Rates: the highest run of each side; times: the lowest. The spread is the larger side's
    # largest over smallest run.
    assert rows["batch.batch_closed_loop_steps_per_s"] == [
        "higher", "2.1e+05", "2.5e+05", "1.190", "1.05", "better"]
    assert rows["controller_step.remark3.median_us"] == [
        "lower", "7", "9.5", "1.357", "1.14", "worse"]
    # 0.48 -> 0.45 is a drop, but the old runs alone spread 0.40-0.48.
    assert rows["batch.batch_over_bare_physics"][-2:] == ["1.20", "within noise"]
    assert rows["batch.bare_batch_physics_steps_per_s"][-1] == "reference"
    # Configuration and verdict leaves are not figures.
    assert "batch.rigs" not in rows and not any("target" in r for r in rows)
    assert proc.stdout.rstrip().endswith(
        "4 figures: 1 better, 1 worse, 1 within noise, 0 noise, 1 reference; "
        "worse: controller_step.remark3.median_us")


def test_bench_targets_prints_every_target_block_of_a_run(tmp_path):
    """``scripts/bench_targets.py``: the README's table comes from a run's target blocks."""
    run = {"targets": {"remark3_step_median_us": {"target": 10.0, "measured": 6.79,
                                                  "met": True}},
           "batch_targets": {"batch_closed_loop_steps_per_s": {"target": 3e5,
                                                               "measured": 175_312.4,
                                                               "met": False}},
           "batch": {"rigs": 256}}
    path = tmp_path / "bench.json"
    path.write_text(json.dumps(run))
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_targets.py"), str(path)],
                         capture_output=True, text=True, check=True).stdout.splitlines()
    assert out[2:] == ["| `controller.remark3_step_median_us` | 10 | 6.79 | yes |",
                       "| `batch.batch_closed_loop_steps_per_s` | 300,000 | 175,312 | no |"]
