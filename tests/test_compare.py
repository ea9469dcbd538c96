"""``ftsmc compare``: matched gains, the shared tuning cost, the command line."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from ftsmc.experiment import sweep
from ftsmc.experiment import tune as tuning
from ftsmc.reports import compare

ROOT = Path(__file__).resolve().parents[1]


def test_matched_gains_put_every_switching_gain_at_kappa(tmp_path):
    compare.compare(tmp_path, cases=("pendulum-step",), duration_s=3.0, tune=False,
                    progress=False)
    data = json.loads((tmp_path / "compare.json").read_text())
    rows = {r["law"]: r for r in data["rows"]}
    assert set(rows) == set(compare.LAWS)
    for law in ("remark3", "thm4", "thm3", "thm2", "smc", "ntsm", "ntsm-sat"):
        assert rows[law]["switching_gain"] == 15.0  # the pendulum's printed kappa
        assert rows[law]["iae_e1"] > 0 and not rows[law]["diverged"]
    assert rows["lqr"]["switching_gain"] is None and rows["lqr"]["reaching_band"] is None
    report = (tmp_path / "report.md").read_text()
    assert "| smc | matched | 15 |" in report and (tmp_path / "compare_matched.png").exists()


def test_baseline_options_are_scored_by_tunes_objective_on_the_same_draws(tmp_path):
    """A baseline's options enter as fixed parameters: the random draws stay those of every
    other law, and with its default K = 1 the score is exactly the plain tune objective."""
    spec = compare.tune_spec("smc", tmp_path, 2.0, train=2, held_out=2, maxiter=1, popsize=1)
    plain = sweep.plan_runs(tuning._sweep_spec(spec, spec.seed, 2))
    fixed_spec = compare.with_options(spec, "smc", {"K": 1.0})
    fixed = sweep.plan_runs(tuning._sweep_spec(fixed_spec, spec.seed, 2))
    for a, b in zip(plain, fixed, strict=True):
        assert a.seed == b.seed and a.params == b.params[:len(a.params)]
        assert "controller.K=1.0" in b.overrides
    base = tuning.evaluate(spec, {})["objective"]
    assert tuning.evaluate(fixed_spec, {})["objective"] == base
    assert tuning.evaluate(compare.with_options(spec, "smc", {"K": 15.0}), {})[
        "objective"] != base


def test_cli_rejects_an_unknown_case_with_exit_code_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "ftsmc.cli", "compare", "--out", str(tmp_path),
                           "--cases", "moon", "--no-tune", "--no-progress"],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2
    assert "compare.cases" in proc.stderr and "moon" in proc.stderr


@pytest.mark.parametrize("law", ["lqr"])
def test_lqr_options_become_its_weights(law):
    sets = compare.tuned_overrides(law, {"values": {"q1": 50.0, "q2": 2.0, "r_weight": 0.1}})
    assert sets == ("controller.q=[50.0, 2.0]", "controller.r_weight=0.1")
