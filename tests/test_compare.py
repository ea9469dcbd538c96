"""``ftsmc compare``: the matched settings are what they say, every law is tuned with one
budget over the same kinds of gains, optima on a bound are flagged, the report and the
documents hold the JSON's figures, and bad options exit with code 2."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from ftsmc.experiment import sweep
from ftsmc.experiment import tune as tuning_engine
from ftsmc.reports import compare, compare_adaptation, compare_docs, compare_report
from ftsmc.reports import compare_tuning as tuning
from ftsmc.reports.checks_report import fmt

ROOT = Path(__file__).resolve().parents[1]


def test_matched_settings_hit_their_targets_on_the_rows_they_report(tmp_path):
    laws = ("remark3", "thm4", "smc", "ntsm-sat", "lqr")
    compare.compare(tmp_path, cases=("pendulum-paper",), duration_s=4.0, tune=False,
                    laws=laws, adaptation=False, progress=False)
    data = json.loads((tmp_path / "compare.json").read_text())
    rows = {(r["law"], r["setting"]): r for r in data["rows"]}
    assert {s for _, s in rows} == {"equal K", "equal peak force", "equal bandwidth"}
    for law in ("remark3", "thm4", "smc", "ntsm-sat"):
        assert rows[(law, "equal K")]["switching_gain"] == 15.0  # the printed kappa
    assert rows[("lqr", "equal K")]["switching_gain"] is None
    block = data["matching"]["pendulum"]
    ref = rows[("remark3", "equal K")]
    assert (block["peak_n"], block["rate_per_s"]) == (ref["max_abs_u"], ref["rate_per_s"])
    for law, m in block["laws"].items():
        for setting, metric in (("equal peak force", "max_abs_u"),
                                ("equal bandwidth", "rate_per_s")):
            got = m[setting]
            # The row is the run the matching measured, and a match is within its tolerance.
            assert rows[(law, setting)][metric] == got["measured"]
            if got["matched"]:
                assert abs(got["measured"] - got["target"]) <= 0.02 * got["target"]
            assert f"{got['knob']}={got['value']!r}" in " ".join(got["overrides"]) or \
                (got["knob"] == "q1" and f"[{got['value']!r}," in got["overrides"][0])
    report = (tmp_path / "report.md").read_text()
    assert "| smc | equal K | 15 |" in report and (tmp_path / "compare_equal_K.png").exists()


def test_baseline_options_are_scored_by_tunes_objective_on_the_same_draws(tmp_path):
    """A baseline's options enter as fixed parameters: the random draws stay those of every
    other law, and with its default K = 1 the score is exactly the plain tune objective."""
    spec = tuning.tune_spec("smc", tmp_path, 2.0, train=2, held_out=2)
    plain = sweep.plan_runs(tuning_engine._sweep_spec(spec, spec.seed, 2))
    fixed_spec = tuning.with_options(spec, "smc", {"K": 1.0})
    fixed = sweep.plan_runs(tuning_engine._sweep_spec(fixed_spec, spec.seed, 2))
    for a, b in zip(plain, fixed, strict=True):
        assert a.seed == b.seed and a.params == b.params[:len(a.params)]
        assert "controller.K=1.0" in b.overrides
    base = tuning_engine.evaluate(spec, {})["objective"]
    assert tuning.objective(spec, "smc", {"K": 1.0}) == base
    assert tuning.objective(spec, "smc", {"K": 15.0}) != base


def test_a_value_near_an_end_of_its_box_is_flagged_and_the_box_widened_to_its_limit():
    box = {"K": (0.1, 160.0), "lam": (0.2, 40.0), "Phi": (0.005, 1.0)}
    width = math.log10(160.0 / 0.1)
    values = {"K": 160.0 / 10 ** (0.01 * width), "lam": 3.0, "Phi": 0.005 * 10 ** 0.001}
    flags = tuning.on_bounds(values, box)
    assert flags == {"K": "high", "Phi": "low"}
    wider = tuning.widen(box, flags)
    assert wider == {"K": (0.1, 640.0), "lam": (0.2, 40.0), "Phi": (0.00125, 1.0)}
    at_limit = {"K": (0.1, tuning.HARD_LIMITS["K"][1] / 2)}
    assert tuning.widen(at_limit, {"K": "high"})["K"][1] == tuning.HARD_LIMITS["K"][1]


def test_a_quick_compare_tunes_every_law_with_one_budget_and_reports_its_json(tmp_path):
    laws = ("remark3", "smc", "lqr")
    compare.compare(tmp_path, cases=("pendulum-paper",), laws=laws, duration_s=3.0,
                    train_samples=1, held_out_samples=2, tune_duration_s=2.0, maxiter=1,
                    population=5, rounds=2, adaptation=False, progress=False)
    data = json.loads((tmp_path / "compare.json").read_text())
    tuned = data["tuned"]
    assert data["budget"]["evaluations_per_search"] == 10
    for law in laws:
        t = tuned[law]
        assert [r["evaluations"] for r in t["rounds"]] == [10] * len(t["rounds"])
        assert sorted(g for gs in t["kinds"].values() for g in gs) == sorted(t["values"])
        last = {g: tuple(b) for g, b in t["rounds"][-1]["box"].items()}
        assert t["on_bound"] == tuning.on_bounds(t["values"], last)
        for before, after in zip(t["rounds"], t["rounds"][1:], strict=False):
            box = {g: tuple(b) for g, b in before["box"].items()}
            assert tuning.widen(box, before["on_bound"]) == \
                {g: tuple(b) for g, b in after["box"].items()}
        spec = tuning.tune_spec(law, tmp_path / "check", 2.0, 1, 2)
        assert tuning.objective(spec, law, t["values"], held_out=True) == t["held_out"]
        for cond in compare.HELD_OUT_CONDITIONS:
            assert t["held_out_conditions"][cond]["runs"] == 2
    for law in ("remark3", "smc"):
        assert {"surface", "linear reaching", "switching"} <= set(tuned[law]["kinds"])
    # The force-limited tuning: the same budget, and every one of its rows within the limit.
    limit = data["force_limit"]
    assert limit == next(r["max_abs_u"] for r in data["rows"] if r["law"] == "remark3"
                         and r["setting"] == "equal K")
    for law in laws:
        assert [r["evaluations"] for r in data["tuned_limited"][law]["rounds"]] == \
            [10] * len(data["tuned_limited"][law]["rounds"])
    limited = [r for r in data["rows"] if r["setting"] == compare.LIMITED]
    assert {r["law"] for r in limited} == set(laws)
    assert all(r["max_abs_u"] <= limit * (1 + 1e-12) for r in limited)
    row = next(r for r in data["rows"] if r["law"] == "smc" and r["setting"] == "tuned")
    assert f"controller.K={tuned['smc']['values']['K']!r}" in row["rerun"]
    report = (tmp_path / "report.md").read_text()
    figures = [(f"compare_{s.replace(' ', '_')}.png", f"Every law on every case, {s}")
               for s in compare.SETTINGS]
    assert report == compare_report.render(data, figures)
    for claim in compare_report.claims(data):
        assert f"- {claim}" in report


def test_the_adaptation_verdict_is_its_rows():
    study = compare_adaptation.adaptation_study(duration_s=6.0, rates=(0.01, 1.0),
                                                fixed_chi=(1.0, 16.0), psi=(0.7, 70.0))
    v = study["verdict"]
    frozen = next(r for r in study["frozen"] if r["chi0"] == 1.0)
    best = min(study["grid"], key=lambda r: r["iae_e1"])
    assert v["frozen_iae"] == frozen["iae_e1"]
    assert (v["best"]["alpha"], v["best"]["beta"], v["best"]["iae_e1"]) == \
        (best["alpha"], best["beta"], best["iae_e1"])
    assert v["best_cut"] == pytest.approx(1 - best["iae_e1"] / frozen["iae_e1"])
    assert v["helps"] == [[r["alpha"], r["beta"]] for r in study["grid"]
                          if r["iae_e1"] < 0.95 * frozen["iae_e1"]]
    text = " ".join(compare_report.adaptation_claims(study))
    assert fmt(best["iae_e1"], 3) in text and fmt(v["best_thm3"]["iae_e1"], 3) in text


def test_the_documents_hold_the_figures_of_the_committed_compare_json():
    data = json.loads((ROOT / compare_docs.DATA).read_text())
    for name, text in compare_docs.blocks(data).items():
        held = compare_docs.held((ROOT / compare_docs.DOCUMENTS[name]).read_text(), name)
        assert held == text, f"{compare_docs.DOCUMENTS[name]}: block compare:{name} is stale"


@pytest.mark.parametrize("flag, value, name", [("--cases", "moon", "compare.cases"),
                                               ("--laws", "remark3,pid", "compare.laws")])
def test_cli_rejects_an_unknown_name_with_exit_code_2(tmp_path, flag, value, name):
    proc = subprocess.run([sys.executable, "-m", "ftsmc.cli", "compare", "--out", str(tmp_path),
                           flag, value, "--no-tune", "--no-progress"],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2
    assert name in proc.stderr and value.split(",")[-1] in proc.stderr


def test_lqr_options_become_its_weights():
    sets = tuning.tuned_overrides("lqr", {"q1": 50.0, "q2": 2.0, "r_weight": 0.1})
    assert sets == ("controller.q=[50.0, 2.0]", "controller.r_weight=0.1")


def test_a_file_for_out_is_refused_with_exit_2_and_kept(tmp_path, capsys):
    from ftsmc.cli import main as cli

    mine = tmp_path / "notes.txt"
    mine.write_text("mine\n")
    assert cli.main(["compare", "--out", str(mine)]) == cli.EXIT_USAGE
    assert "--out must satisfy a folder (the report's files go into it)" in \
        capsys.readouterr().err
    assert mine.read_text() == "mine\n"
