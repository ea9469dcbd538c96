"""``ftsmc tune`` progress: one tick per evaluation of the objective, not one per generation."""

import re

from ftsmc.experiment.executors import SerialExecutor
from ftsmc.experiment.tune import TuneProgress, load_tune_spec, tune

SPEC = {
    "scenario": "paper-track", "seed": 3, "duration_s": 0.5, "train_samples": 2,
    "held_out_samples": 2,
    "parameters": {"plant_options.cart_mass_scale": {"uniform": [0.8, 1.2]}},
    "success": {"all": ["stop_reason == 'duration reached'"]},
    "objective": {"itae_e1": 1.0, "failure": 50.0},
    "search": {"c1": [0.2, 3.0], "kappa": [2.0, 30.0], "gamma2": [0.3, 0.9]},
    "optimizer": {"maxiter": 1, "popsize": 2},
}


def test_the_mapper_ticks_once_per_result_and_keeps_the_order():
    spec = load_tune_spec(SPEC)
    with TuneProgress(spec, 3, {"popsize": 2, "maxiter": 1}) as bar:
        assert bar.total == 2 * 3 * 2 + 2  # initial population + 1 generation + held-out
        values = bar.mapper(SerialExecutor())(abs, [-3, 1, -2])
        assert values == [3, 1, 2] and bar.bar.n == 3


def test_tune_shows_every_evaluation_and_the_generation_in_its_bar(tmp_path, capsys):
    result = tune(load_tune_spec(SPEC), tmp_path, executor="serial", progress=True)
    err = capsys.readouterr().err
    final = err.replace("\r", "\n").strip().splitlines()[-1]
    # 12 evaluations of the search (popsize 2 x 3 gains, initial population + 1 generation)
    # and the 2 held-out ones, each its own tick; the postfix names the last phase.
    assert result.evaluations == 12
    assert re.search(r"14/14 .*eval.*held-out comparison", final), final
    assert "generation 1/1, best objective" in err
