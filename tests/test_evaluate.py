"""ftsmc evaluate: the score card's figures are its runs' (a nominal run reproduced by the
runner, success rates and Wilson intervals recounted from the sweeps' logs), and bad input is
refused before any run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ftsmc.cli import main as cli
from ftsmc.experiment import run_closed_loop, scenarios
from ftsmc.experiment.evaluate import FACTORS, SUCCESS
from ftsmc.experiment.sweep import evaluate_success, load_spec, read_log, wilson_interval
from ftsmc.reports.scorecard import markdown, scorecard

ROOT = Path(__file__).resolve().parents[1]
ENERGY_LQR = f"{ROOT}/examples/controllers/energy_lqr.py:EnergyLQR"


def test_a_quick_card_of_a_user_class_is_its_runs(tmp_path):
    # One card (about a minute of runs), checked three ways.
    card = tmp_path, scorecard([ENERGY_LQR], tmp_path, quick=True, baselines=("lqr",),
                               workers=2)
    check_the_card_files_agree_and_rank_every_controller(card)
    check_the_nominal_figures_are_a_plain_run_of_the_user_class(card)
    check_curves_thresholds_and_the_box_are_recounted_from_the_logs(card)


def check_the_card_files_agree_and_rank_every_controller(card):
    out, data = card
    assert json.loads((out / "scorecard.json").read_text())["ranking"] == data["ranking"]
    assert sorted(data["ranking"]) == ["EnergyLQR", "lqr"]
    assert (out / "scorecard.md").read_text() == markdown(data)
    page = (out / "scorecard.html").read_text()
    assert page.count("data:image/png;base64,") == len(FACTORS)
    # Ranked by box success rate, then nominal IAE e1.
    keys = [(-data["controllers"][c]["box"]["success_rate"],
             data["controllers"][c]["nominal"]["iae_e1"]) for c in data["ranking"]]
    assert keys == sorted(keys)


def check_the_nominal_figures_are_a_plain_run_of_the_user_class(card):
    _, data = card
    nominal = data["controllers"]["EnergyLQR"]["nominal"]
    config = scenarios.apply_overrides(scenarios.load_scenario("swingup"),
                                       [f"controller.law={ENERGY_LQR!r}"])
    built = scenarios.build(config, duration_s=15.0, seed=0)
    s = run_closed_loop(built.env, built.controller, built.reference,
                        state_keys=built.state_keys, duration_s=15.0,
                        nominal_model=built.nominal_model).summary
    for key in ("swingup_time_s", "iae_e1", "isv", "max_abs_u"):
        assert nominal[key] == s[key]
    assert nominal["success"] and 0.0 < nominal["work_j"] < 15.0 * 20.0 * 5.0


def check_curves_thresholds_and_the_box_are_recounted_from_the_logs(card):
    out, data = card
    spec = load_spec({"scenario": "swingup", "success": {"all": list(SUCCESS)}})
    for i, factor in enumerate(FACTORS):
        rows = read_log(out / "runs" / f"factor{i}" / "results.jsonl")
        for label, block in data["controllers"].items():
            curve = block["curves"][factor.name]
            assert [p["level"] for p in curve] == list(factor.quick_levels)
            for point in curve:
                mine = [r for r in rows if r["controller"] == label
                        and r[factor.key] == point["level"]]
                assert point["runs"] == len(mine) == 1
                assert point["success_rate"] == sum(evaluate_success(spec, r) for r in mine)
            below = [p["level"] for p in curve if p["success_rate"] < 0.9]
            assert block["first_level_below_90"][factor.name] == (below[0] if below else None)
        if factor.key == "plant_options.force_limit_n":
            check_the_force_limit_reaches_the_plant(factor, rows)
    box_rows = read_log(out / "runs" / "box" / "results.jsonl")
    check_the_box_is_recounted(data, spec, box_rows)


def check_the_force_limit_reaches_the_plant(factor, rows):
    """Every run's largest applied command is at most its level, and every level below the
    nominal peak binds: the run's max |u| is the level itself."""
    nominal_peak = max(r["max_abs_u"] for r in rows if r[factor.key] == factor.quick_levels[0])
    for r in rows:
        level = r[factor.key]
        assert r["max_abs_u"] <= level * (1 + 1e-12)
        if level < nominal_peak:
            assert r["max_abs_u"] == pytest.approx(level, rel=1e-9)


def check_the_box_is_recounted(data, spec, box_rows):
    for label, block in data["controllers"].items():
        mine = [r for r in box_rows if r["controller"] == label]
        ok = sum(evaluate_success(spec, r) for r in mine)
        assert (block["box"]["runs"], block["box"]["successes"]) == (len(mine), ok) == (8, ok)
        assert block["box"]["success_ci95"] == list(wilson_interval(ok, len(mine)))


@pytest.mark.parametrize("controller, message", [
    ("nosuch", "controller must satisfy one of 'remark3', 'thm4', 'lqr', 'smc', 'ntsm', "
               "'pd', got 'nosuch'"),
    ("nowhere.py:X", "controller.law must satisfy an existing Python file"),
])
def test_a_bad_controller_is_refused_with_exit_2_before_any_run(tmp_path, capsys, controller,
                                                               message):
    code = cli.main(["evaluate", controller, "--quick", "--out", str(tmp_path / "card")])
    assert code == cli.EXIT_USAGE
    assert message in capsys.readouterr().err
    assert not (tmp_path / "card" / "runs").exists()


@pytest.mark.parametrize("backend", ["scenario", "gym"])
def test_a_bad_out_is_refused_with_exit_2_before_any_run(tmp_path, capsys, backend):
    """A file for --out, or a card file that is a link or the scenario file itself, is refused
    before the runs, which would otherwise be lost at the end (or the input overwritten)."""
    a_file = tmp_path / "notes.txt"
    a_file.write_text("mine\n")
    code = cli.main(["evaluate", "remark3", "--quick", "--backend", backend, "--out",
                     str(a_file)])
    assert code == cli.EXIT_USAGE and a_file.read_text() == "mine\n"
    assert "--out must satisfy a folder (the card's files go into it)" in capsys.readouterr().err
    card = tmp_path / "card"
    card.mkdir()
    name = "scorecard.json" if backend == "scenario" else "gym_card.json"
    (card / name).symlink_to(a_file)
    code = cli.main(["evaluate", "remark3", "--quick", "--backend", backend, "--out", str(card)])
    assert code == cli.EXIT_USAGE and a_file.read_text() == "mine\n"
    assert f"--out: {name} must satisfy a path that is not a symbolic link" in \
        capsys.readouterr().err
    assert not (card / "runs").exists()
    if backend == "scenario":  # the scenario file where the card's markdown would go
        other = tmp_path / "other"
        other.mkdir()
        scenario = other / "scorecard.md"
        scenario.write_text('base = "swingup"\n')
        code = cli.main(["evaluate", "remark3", "--quick", "--scenario", str(scenario),
                         "--out", str(other)])
        assert code == cli.EXIT_USAGE and scenario.read_text() == 'base = "swingup"\n'
        assert ("--out: scorecard.md must satisfy a different file than --scenario"
                in capsys.readouterr().err)


def test_the_full_card_in_the_docs_is_the_markdown_of_its_json():
    """docs/evaluate.md's card is generated: the block is the card's own Markdown (headings two
    levels down) of the committed JSON, a full card of the user example and every built-in."""
    from ftsmc.experiment.evaluate import BUILTINS
    from ftsmc.reports import doc_blocks

    card = json.loads((ROOT / "docs" / "evaluate" / "scorecard.json").read_text())
    held = doc_blocks.held((ROOT / "docs" / "evaluate.md").read_text(), "evaluate:card")
    assert held == doc_blocks.demoted(markdown(card), 2).rstrip("\n")
    assert not card["settings"]["quick"]
    assert set(card["controllers"]) == {"EnergyLQR", *BUILTINS}
    assert all(len(b["curves"][f.name]) == len(f.levels)
               for b in card["controllers"].values() for f in FACTORS)
