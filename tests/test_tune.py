"""ftsmc tune: the search box inside the gains' validation, tuned gains that validate, a written
scenario file that `ftsmc run` accepts and that reproduces the reported metric, executors."""

import json

import pytest

from ftsmc.cli.main import main
from ftsmc.errors import ConfigError
from ftsmc.experiment.tune import evaluate, load_tune_spec, tune
from ftsmc.gains import FTSMCGains, paper_gains

SPEC = {
    "scenario": "paper-track", "seed": 3, "duration_s": 0.5, "train_samples": 2,
    "held_out_samples": 2,
    "parameters": {"plant_options.cart_mass_scale": {"uniform": [0.8, 1.2]},
                   "plant_options.theta_noise_std_rad": {"uniform": [0.0, 0.001]}},
    "success": {"all": ["stop_reason == 'duration reached'", "iae_e1 < 0.5"]},
    "objective": {"itae_e1": 1.0, "isv": 0.01, "chattering_tv_per_s": 1e-4, "failure": 50.0},
    "search": {"c1": [0.2, 3.0], "kappa": [2.0, 30.0], "gamma2": [0.3, 0.9]},
    "optimizer": {"maxiter": 1, "popsize": 2},
}


@pytest.mark.parametrize(("search", "message"), [
    ({"eta": [0.0, 0.5]}, r"search.eta must satisfy bounds inside the validated region .*0 < eta"),
    ({"gamma2": [0.5, 1.0]}, "search.gamma2 must satisfy bounds inside the validated region"),
    ({"gamma1": [0.2, 0.4]}, "gamma1 = gamma2 / \\(2 - gamma2\\) is derived"),
    ({"kappa": [5.0, 2.0]}, "low < high"),
    ({"kapa": [1.0, 2.0]}, "search.kapa must satisfy a gain"),
])
def test_a_search_box_outside_the_validated_region_is_rejected(search, message):
    with pytest.raises(ConfigError, match=message):
        load_tune_spec({**SPEC, "search": search})


def test_tuned_gains_validate_and_the_written_scenario_reproduces_the_reported_metric(tmp_path):
    spec = load_tune_spec(SPEC)
    result = tune(spec, tmp_path, executor="serial", progress=False)
    gains = paper_gains("pendulum").replace(**result.gains)
    assert isinstance(gains, FTSMCGains)
    assert gains.gamma1 == pytest.approx(gains.gamma2 / (2 - gains.gamma2), abs=1e-12)
    for name, value in result.gains.items():
        lo, hi = spec.search[name]
        assert lo <= value <= hi
    assert result.evaluations == 12  # popsize 2 x 3 gains, initial population + 1 generation
    # The reported held-out figures are what an independent evaluation gives.
    assert evaluate(spec, result.gains, held_out=True) == result.held_out["tuned"]
    assert evaluate(spec, {}, held_out=True) == result.held_out["scenario"]
    # `ftsmc run` accepts the file and reproduces the nominal run bit for bit.
    assert main(["run", str(result.scenario_file), "--out", str(tmp_path / "run"),
                 "--no-progress"]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    for metric in ("itae_e1", "isv", "chattering_tv_per_s"):
        assert summary[metric] == result.nominal[metric]
    config = json.loads((tmp_path / "run" / "scenario.json").read_text())
    assert {k: config["gains"][k] for k in result.gains} == result.gains
    report = result.report.read_text()
    assert "| tuned |" in report and "| scenario |" in report
    assert f"itae_e1 = {result.nominal['itae_e1']!r}" in report


def test_the_process_pool_finds_the_same_gains_as_the_serial_search(tmp_path):
    spec = load_tune_spec({**SPEC, "search": {"kappa": [2.0, 30.0], "eta": [0.1, 0.9]}})
    serial = tune(spec, tmp_path / "serial", executor="serial", progress=False)
    pool = tune(spec, tmp_path / "pool", executor="process", workers=2, progress=False)
    assert pool.gains == serial.gains and pool.train["objective"] == serial.train["objective"]
    assert (tmp_path / "pool" / "tuned.toml").read_text() == \
        (tmp_path / "serial" / "tuned.toml").read_text()


def test_candidates_failing_validation_score_the_invalid_penalty():
    spec = load_tune_spec({**SPEC, "search": {"chi0": [0.1, 40.0]}})
    out = evaluate(spec, {"chi0": 60.0})  # outside chi_max = 50 of the preset
    assert out["objective"] == 10 * spec.failure and "chi0" in out["invalid"]
