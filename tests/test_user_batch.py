"""A user controller with the optional array form ``step_batch`` runs in the batch engine: a
sweep of it steps its runs together on the MuJoCo rigs, and each row is the single run its
command line reproduces, bit for bit."""

import json

import pytest

from ftsmc.cli import main as cli
from ftsmc.experiment import scenarios
from ftsmc.experiment.batch_runner import batch_key, run_batch
from ftsmc.experiment.runner import run_closed_loop

#: A state feedback written by hand: ``step`` on floats, ``step_batch`` on arrays of the same
#: arithmetic (so the forces are the same floats), and a counter of its calls.
LINEAR = '''
class Linear:
    def __init__(self, force_limit_n, k_x=-10.0, k_v=-11.1, k_theta=66.3, k_rate=11.06):
        self.k = (k_x, k_v, k_theta, k_rate)
        self.batch_calls = 0

    def reset(self):
        self.batch_calls = 0

    def step(self, t, obs):
        k_x, k_v, k_theta, k_rate = self.k
        return -(k_x * obs.x + k_v * obs.x_dot + k_theta * obs.theta + k_rate * obs.theta_dot)

    def step_batch(self, t, obs):
        self.batch_calls += 1
        return self.step(t, obs)


class WrongShape(Linear):
    def step_batch(self, t, obs):
        return [0.0]


class Text(Linear):
    def step_batch(self, t, obs):
        return ["5", "5"]


class TextArray(Linear):
    def step_batch(self, t, obs):
        import numpy as np
        return np.array(["5", "5"])


class Booleans(Linear):
    def step_batch(self, t, obs):
        import numpy as np
        return np.array([True, False])
'''


def _built(path, law, *overrides, seed=0):
    config = scenarios.apply_overrides(scenarios.load_scenario("balance"),
                                       [f"controller.law='{path}:{law}'", *overrides])
    return scenarios.build(config, duration_s=1.0, seed=seed)


def test_a_batch_of_a_user_class_is_its_single_runs_bit_for_bit(tmp_path):
    path = tmp_path / "linear.py"
    path.write_text(LINEAR)
    thetas = ("0.05", "-0.1", "0.15")
    builts = [_built(path, "Linear", f"plant_options.theta0={v}") for v in thetas]
    assert len({batch_key(b) for b in builts}) == 1 and batch_key(builts[0]) is not None
    outcomes = run_batch(builts, nthread=1)
    # One object served the batch: it was called once per period, for all three runs.
    assert builts[0].controller.user.batch_calls == 1000
    for theta0, outcome in zip(thetas, outcomes, strict=True):
        single = _built(path, "Linear", f"plant_options.theta0={theta0}")
        result = run_closed_loop(single.env, single.controller, single.reference,
                                 state_keys=single.state_keys, duration_s=1.0,
                                 nominal_model=single.nominal_model)
        assert outcome.error is None
        expected = {k: v for k, v in result.summary.items() if k != "wall_s"}
        assert {k: outcome.summary[k] for k in expected} == expected
        assert expected["max_abs_u"] > 0.5  # it had to push
    # Other params: another batch; no step_batch: none.
    assert batch_key(_built(path, "Linear", "controller.params.k_x=-9.0")) != batch_key(builts[0])


def test_a_step_batch_of_the_wrong_shape_fails_its_runs_in_one_line(tmp_path):
    path = tmp_path / "linear.py"
    path.write_text(LINEAR)
    outcomes = run_batch([_built(path, "WrongShape"), _built(path, "WrongShape")], nthread=1)
    assert [o.error for o in outcomes] == [
        "UserControllerError: controller WrongShape: step_batch() must return 2 real numbers "
        "(the forces in N), got [0.0] at t = 0 s"] * 2


@pytest.mark.parametrize("law, shown", [("Text", "['5', '5']"),
                                        ("TextArray", "array(['5', '5'], dtype='<U1')"),
                                        ("Booleans", "array([ True, False])")])
def test_a_step_batch_of_text_or_booleans_is_refused_not_converted(tmp_path, law, shown):
    """Only real numbers become forces, as for one run's step(): "5" is not 5 N."""
    path = tmp_path / "linear.py"
    path.write_text(LINEAR)
    outcomes = run_batch([_built(path, law), _built(path, law)], nthread=1)
    assert [o.error for o in outcomes] == [
        f"UserControllerError: controller {law}: step_batch() must return 2 real numbers "
        f"(the forces in N), got {shown} at t = 0 s"] * 2


def test_a_sweep_of_a_user_class_with_step_batch_uses_the_batch_engine(tmp_path, capsys):
    path = tmp_path / "linear.py"
    path.write_text(LINEAR)
    spec = tmp_path / "mine.toml"
    spec.write_text(f'scenario = "balance"\nseed = 1\nsamples = 4\nduration_s = 1.0\n'
                    f'batch_size = 4\n[controllers]\nmine = {{ "controller.law" = '
                    f'"{path}:Linear" }}\n[parameters]\n"plant_options.theta0" = '
                    '{ uniform = [-0.2, 0.2] }\n')
    code = cli.main(["sweep", str(spec), "--out", str(tmp_path / "sweep"), "--executor",
                     "serial", "--no-plots", "--no-progress"])
    assert code == 0
    assert "no batch form" not in capsys.readouterr().out
    rows = [json.loads(line) for line in (tmp_path / "sweep" / "results.jsonl").open()]
    assert len(rows) == 4 and all(r["engine"] == "batch" and not r["error"] for r in rows)
    config = scenarios.apply_overrides(scenarios.load_scenario("balance"), rows[2]["overrides"])
    single = scenarios.build(config, duration_s=1.0, seed=rows[2]["seed"])
    result = run_closed_loop(single.env, single.controller, single.reference,
                             state_keys=single.state_keys, duration_s=1.0,
                             nominal_model=single.nominal_model)
    assert result.summary["iae_e1"] == rows[2]["iae_e1"]
