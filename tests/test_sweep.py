"""ftsmc sweep: spec validation, seeds, resume, reproduction by `ftsmc run`, summary statistics,
process pool against Ray."""

import functools
import json
import math
import shlex

import numpy as np
import pytest

from ftsmc.cli.main import main
from ftsmc.errors import ConfigError
from ftsmc.experiment.sweep import (
    column,
    load_spec,
    plan_runs,
    read_log,
    read_table,
    run_seed,
    run_sweep,
)

#: Batchable runs (MuJoCo rig, plain Remark 3) with noise, delay and a disturbance family.
RIG = {
    "scenario": "paper-track", "name": "rig", "seed": 5, "samples": 4, "duration_s": 0.4,
    "batch_size": 2,
    "controllers": {"remark3": {}, "thm4": {"controller.law": "thm4"}},
    "parameters": {
        "plant_options.cart_mass_scale": {"uniform": [0.8, 1.2]},
        "plant_options.theta_noise_std_rad": {"uniform": [0.0, 0.002]},
        "plant_options.measurement_delay_steps": {"integers": [0, 2]},
        "plant_options.disturbance": {"family": ["none", "square", "noise"],
                                      "amplitude": {"uniform": [0.0, 0.5]}},
    },
    "success": {"all": ["stop_reason == 'duration reached'", "iae_e1 < 0.3"]},
}
#: Scalar runs (analytic pendulum: not batchable).
ANALYTIC = {
    "scenario": "pendulum", "name": "analytic", "seed": 9, "samples": 3, "duration_s": 0.5,
    "parameters": {"plant_options.theta0": {"normal": [0.5, 0.2], "clip": [0.0, 1.0]},
                   "gains.kappa": {"loguniform": [5.0, 30.0]}},
}


def test_seeds_and_draws_of_a_run_do_not_depend_on_the_other_runs():
    small = plan_runs(load_spec({**RIG, "samples": 2}))
    large = plan_runs(load_spec({**RIG, "samples": 5}))
    assert [(r.run_id, r.seed, r.overrides) for r in small] == \
        [(r.run_id, r.seed, r.overrides) for r in large[:len(small)]]
    seeds = {r.seed for r in large}
    assert len(seeds) == 5 and all(0 <= s < 2**32 for s in seeds)
    assert large[0].seed == run_seed(5, 0) == int(
        np.random.SeedSequence(5, spawn_key=(0,)).generate_state(1, np.uint32)[0])
    # Paired comparison: both controllers of a sample see the same draws and seed.
    assert large[0].seed == large[1].seed and large[0].params == large[1].params


def test_grid_runs_every_combination_repeats_times_with_distinct_seeds():
    spec = load_spec({"scenario": "balance", "mode": "grid", "repeats": 2, "parameters": {
        "plant_options.cart_mass_scale": {"values": [0.8, 1.0, 1.2]},
        "plant_options.measurement_delay_steps": {"integers": [0, 1]},
        "plant_options.force_limit_n": {"values": [15.0, 20.0]},
        "controller.u_limit": {"same_as": "plant_options.force_limit_n"}}})
    runs = plan_runs(spec)
    combos = [tuple(v for _, v in r.params) for r in runs]
    assert len(runs) == 3 * 2 * 2 * 2
    assert all(c[2] == c[3] for c in combos)  # same_as follows its parameter
    assert sorted(set(combos)) == sorted({(m, d, f, f) for m in (0.8, 1.0, 1.2) for d in (0, 1)
                                          for f in (15.0, 20.0)})
    assert all(combos.count(c) == 2 for c in set(combos))
    assert len({r.seed for r in runs}) == len(runs)


@pytest.mark.parametrize(("change", "message"), [
    ({"bogus": 1}, "bogus must satisfy a sweep key"),
    ({"mode": "random"}, "mode must satisfy one of"),
    ({"parameters": {"plant_options.x": {"uniform": [2.0, 1.0]}}}, "low <= high"),
    ({"parameters": {"nothing.x": {"uniform": [0.0, 1.0]}}}, "a key under one of"),
    ({"parameters": {"gains.kappa": {"same_as": "gains.c1"}}}, "a parameter listed before it"),
    ({"mode": "grid", "parameters": {"gains.kappa": {"uniform": [1.0, 2.0]}}},
     "a list of values"),
    ({"success": {"all": ["iae_e1 ~ 3"]}}, "success must satisfy 'metric op value'"),
    ({"scenario": "nope"}, "scenario must satisfy a built-in name"),
])
def test_bad_specs_fail_with_a_message_naming_the_key(change, message):
    with pytest.raises(ConfigError, match=message):
        load_spec({**RIG, **change})


def _table(path):
    return (path / "results.csv").read_text()


def test_an_interrupted_sweep_resumes_without_redoing_finished_runs(tmp_path):
    spec = load_spec(RIG)
    total = len(plan_runs(spec))
    first = run_sweep(spec, tmp_path / "a", executor="serial", progress=False, plots=False,
                      max_runs=3)
    assert first.executed == 3 and first.summary["complete"] is False
    # An interruption in the middle of a write leaves half a line: it is dropped on resume.
    log = tmp_path / "a" / "results.jsonl"
    with log.open("a") as fh:
        fh.write('{"run_id": "00003-thm4", "sam')
    assert len(read_log(log)) == 3
    second = run_sweep(spec, tmp_path / "a", executor="serial", progress=False, plots=False)
    assert second.executed == total - 3 and second.skipped == 3
    assert second.summary["complete"] is True
    third = run_sweep(spec, tmp_path / "a", executor="serial", progress=False, plots=False)
    assert third.executed == 0 and third.skipped == total
    fresh = run_sweep(spec, tmp_path / "b", executor="serial", progress=False, plots=False)
    assert fresh.executed == total
    assert _table(tmp_path / "a") == _table(tmp_path / "b")
    # Another sweep in the same folder is refused.
    with pytest.raises(ConfigError, match="a folder of this sweep"):
        run_sweep(load_spec({**RIG, "seed": 6}), tmp_path / "a", executor="serial",
                  progress=False, plots=False)


@pytest.mark.parametrize(("spec", "engine"), [(RIG, "batch"), (ANALYTIC, "scalar")])
def test_the_recorded_command_reproduces_a_row_with_ftsmc_run(tmp_path, spec, engine):
    result = run_sweep(load_spec(spec), tmp_path / "s", executor="serial", progress=False,
                       plots=False)
    rows = read_table(tmp_path / "s" / "results.csv")
    assert {r["engine"] for r in rows} == {engine}
    for row in rows[-2:]:
        args = shlex.split(row["command"])
        assert args[:2] == ["ftsmc", "run"]
        out = tmp_path / row["run_id"]
        assert main([*args[1:], "--out", str(out), "--no-progress"]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["seed"] == int(row["seed"])
        compared = 0
        for key, value in summary.items():
            if key in ("wall_s", "scenario", "plant", "controller", "seed", "guard", "task"):
                continue
            if value is None:  # strict JSON's null: an instant never reached (inf in the
                # row) or one that does not apply (upright_lost_s of a pole never lost: NaN)
                assert not math.isfinite(float(row[key])), key
                compared += 1
                continue
            if isinstance(value, bool):  # a verdict (task_held, upright_at_end): CSV's word
                assert row[key] == str(value).lower(), key
            elif isinstance(value, (int, float)):
                assert float(row[key]) == float(value), key
                compared += 1
            else:
                assert row[key] == value
        assert compared >= 10
    assert result.executed == len(rows)


def test_summary_statistics_equal_numpy_on_the_written_table(tmp_path):
    spec = load_spec(RIG)
    result = run_sweep(spec, tmp_path, executor="serial", progress=False)
    rows = read_table(tmp_path / "results.csv")
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary == json.loads(json.dumps(summary))  # plain JSON
    checked = 0
    for label, block in summary["controllers"].items():
        mine = [r for r in rows if r["controller"] == label]
        assert block["runs"] == len(mine) == 4
        assert block["success_rate"] == np.mean([r["success"] == "true" for r in mine])
        for metric, stats in block["metrics"].items():
            values = column(mine, metric)
            median = float(np.nanmedian(values))
            p95 = float(np.nanpercentile(values, 95, method="higher"))
            for got, want in ((stats["median"], median), (stats["p95"], p95)):
                # strict JSON: a non-finite statistic is null
                assert got == want or (got is None and not math.isfinite(want)), metric
            checked += 1
    assert checked > 20
    # Every parameter is a column; the disturbance family is split into family and amplitude.
    header = (tmp_path / "results.csv").read_text().splitlines()[0].split(",")
    for key in RIG["parameters"]:
        assert key in header
    assert "plant_options.disturbance.family" in header
    assert {p.name for p in result.plots} == {"distributions.png", "success.png",
                                              "success_map.png"}
    assert all(p.stat().st_size > 10_000 for p in result.plots)


def test_ftsmc_sweep_command_writes_the_study(tmp_path, capsys):
    spec = tmp_path / "study.toml"
    spec.write_text('scenario = "balance"\nseed = 3\nsamples = 2\nduration_s = 0.3\n'
                    '[parameters]\n"plant_options.theta0" = { uniform = [-0.2, 0.2] }\n'
                    '[success]\nall = ["max_abs_x_m < 0.3"]\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--executor", "serial",
                 "--no-progress", "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "success 2/2" in out and "ran 2 runs" in out
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--executor", "serial",
                 "--no-progress", "--no-plots"]) == 0
    assert "ran 0 runs, skipped 2" in capsys.readouterr().out


def test_process_pool_and_ray_give_identical_result_tables(tmp_path):
    pytest.importorskip("ray")
    spec = load_spec({**RIG, "samples": 2})
    process = run_sweep(spec, tmp_path / "process", executor="process", workers=2,
                        progress=False, plots=False)
    ray = run_sweep(spec, tmp_path / "ray", executor="ray", workers=2, progress=False,
                    plots=False)
    assert process.executed == ray.executed == 4
    assert _table(tmp_path / "process") == _table(tmp_path / "ray")
    serial = run_sweep(spec, tmp_path / "serial", executor="serial", progress=False,
                       plots=False)
    assert serial.executed == 4 and _table(tmp_path / "serial") == _table(tmp_path / "ray")
    assert not math.isnan(float(read_table(tmp_path / "ray" / "results.csv")[0]["isv"]))


def test_batch_engine_and_scalar_runner_give_the_same_table(tmp_path):
    tables = {}
    for engine in ("auto", "scalar"):
        run_sweep(load_spec({**RIG, "engine": engine}), tmp_path / engine, executor="serial",
                  progress=False, plots=False)
        rows = read_table(tmp_path / engine / "results.csv")
        assert {r["engine"] for r in rows} == {"batch" if engine == "auto" else "scalar"}
        tables[engine] = [{k: v for k, v in r.items() if k != "engine"} for r in rows]
    assert tables["auto"] == tables["scalar"]


def test_wilson_interval_equals_scipys_and_stays_inside_0_1():
    from scipy.stats import binomtest

    from ftsmc.experiment.sweep import wilson_interval

    for ok, n in ((400, 400), (396, 400), (31, 32), (0, 10), (5, 9)):
        ref = binomtest(ok, n).proportion_ci(confidence_level=0.95, method="wilson")
        lo, hi = wilson_interval(ok, n)
        assert lo == pytest.approx(ref.low, abs=1e-12) and hi == pytest.approx(ref.high, abs=1e-12)
        assert 0.0 <= lo <= ok / n <= hi <= 1.0
    assert wilson_interval(400, 400)[0] > 0.99  # 400 of 400 supports "at least 99 %"


def test_success_map_axes_are_the_parameters_that_separate_failures():
    """A parameter whose threshold splits failures from successes scores 1 and comes first; one
    unrelated to success scores near 0; with no failure the spec's order is kept."""
    from ftsmc.experiment.sweep import separating_parameters

    rng = np.random.default_rng(0)
    rows = [{"a": float(a), "b": float(b), "c": float(c), "success": bool(b < 0.7)}
            for a, b, c in rng.uniform(size=(200, 3))]
    ranked = separating_parameters(rows, ["a", "b", "c"])
    assert ranked[0] == ("b", 1.0)
    assert all(score < 0.2 for _, score in ranked[1:])
    for r in rows:
        r["success"] = True
    assert [k for k, _ in separating_parameters(rows, ["a", "b", "c"])] == ["a", "b", "c"]


def test_task_size_splits_for_a_pool_only_where_batches_run_in_c():
    from ftsmc.experiment.sweep.execute import TASK_MIN_RUNS, TASKS_PER_WORKER, task_size

    spec = load_spec({**RIG, "samples": 400, "batch_size": 200,
                      "controllers": {"remark3": {}}})
    runs = plan_runs(spec)
    assert TASKS_PER_WORKER == 4 and TASK_MIN_RUNS == 50
    assert task_size(spec, runs, 2, compiled=True) == 50  # 400 / (2 workers x 4)
    assert task_size(spec, runs, 2, compiled=False) == 200  # numpy: the spec's batches
    assert task_size(spec, runs, 1, compiled=True) == 200  # serial: nothing to balance
    assert task_size(spec, runs[:120], 2, compiled=True) == 50  # never below 50 runs
    assert task_size(spec, runs[:30], 2, compiled=True) == 50
    small = load_spec({**RIG, "samples": 400, "batch_size": 20,
                       "controllers": {"remark3": {}}})
    assert task_size(small, runs, 2, compiled=True) == 20  # never above batch_size
    # two controllers of 400 runs each: sized by the larger group
    both = load_spec({**RIG, "samples": 400, "batch_size": 400})
    assert task_size(both, plan_runs(both), 2, compiled=True) == 50


def test_a_sweep_split_into_small_tasks_writes_the_table_of_one_batch(tmp_path, monkeypatch,
                                                                      capsys):
    from ftsmc.experiment.sweep import execute

    spec = load_spec({**RIG, "batch_size": 8})
    serial = run_sweep(spec, tmp_path / "serial", executor="serial", progress=False,
                       plots=False)
    assert (serial.tasks, serial.task_runs) == (2, 4)  # a task per controller
    monkeypatch.setattr(execute, "TASK_MIN_RUNS", 1)
    monkeypatch.setattr(execute, "task_size",
                        functools.partial(execute.task_size, compiled=True))
    split = run_sweep(spec, tmp_path / "split", executor="process", workers=2, progress=False,
                      plots=False)
    assert (split.tasks, split.task_runs) == (8, 1)  # 4 runs a controller / (2 x 4 tasks)
    assert split.executed == 8 and _table(tmp_path / "split") == _table(tmp_path / "serial")
