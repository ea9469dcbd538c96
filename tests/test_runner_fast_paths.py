"""The closed loop's fast paths read the same numbers as the plain interface, and the bench's
split of a step adds up to the step."""

import math

import pytest

from ftsmc.envs.mujoco_rig import MujocoCartPendulum


@pytest.mark.parametrize("substeps", [1, 2])
@pytest.mark.parametrize("names", [("force_n", "theta_ddot"), ("force_n",),
                                   ("x_ddot", "theta_true")])
def test_the_rigs_diagnostic_reader_gives_what_diagnostics_gives(names, substeps):
    env = MujocoCartPendulum(theta0=math.pi - 0.3, physics_substeps=substeps,
                             actuator_time_constant_s=0.004, rate_limit_n_per_s=2000.0)
    read = env.diagnostic_reader(names)
    env.reset()
    for k in range(300):
        env.step(15.0 * math.sin(0.05 * k))
        diag = env.diagnostics()
        assert read() == tuple(diag[name] for name in names)
    assert env.diagnostic_reader(("force_n", "no_such_name")) is None


def test_the_step_split_adds_up_to_the_closed_loops_step():
    from ftsmc.bench.step_split import PARTS, PYTHON_PARTS, step_split_bench

    out = step_split_bench(quick=True)
    block = out["step_split"]
    assert block["loop"] == "native"
    for parts, split, positive in ((PARTS, block, ("physics", "metrics")),
                                   (PYTHON_PARTS, block["python_loop"],
                                    ("physics", "supervisor", "sensor", "guard", "metrics"))):
        total = split["closed_loop_step_us"]
        assert sum(split[f"{name}_us"] for name in parts) == pytest.approx(total, rel=1e-9)
        assert sum(split[f"{name}_share"] for name in parts) == pytest.approx(1.0, rel=1e-9)
        for name in positive:
            assert 0 < split[f"{name}_us"] < total
        assert split["closed_loop_over_mj_step"] == split["physics_us"] / total
    assert block["native_over_python"] == \
        block["python_loop"]["closed_loop_step_us"] / block["closed_loop_step_us"]
    target = out["step_split_targets"]["closed_loop_over_mj_step"]
    assert target["target"] == 0.3
    assert target["met"] == (target["measured"] >= 0.3)


class _BlockRecorder:
    """A sink that takes blocks (``log_rows``) and keeps each one."""

    block_period_s = 0.1

    def __init__(self):
        self.blocks, self.events = [], []

    def start(self, fields, run_info):
        self.fields = fields

    def log_rows(self, rows):
        self.blocks.append(rows.copy())

    def log_row(self, row):  # pragma: no cover - a block sink is never given rows
        raise AssertionError("a block sink got a row")

    def log_event(self, t_s, kind, detail):
        self.events.append((t_s, kind, detail))

    def finish(self, metrics):
        self.metrics = metrics

    def __eq__(self, other):  # unhashable, as a dataclass sink would be
        return self is other

    __hash__ = None


@pytest.mark.parametrize("keep_rows", [True, False])
def test_a_block_sink_gets_every_row_in_blocks_and_the_summary_is_unchanged(keep_rows):
    """The runner gives a block sink every row, in blocks of ``block_period_s`` (0.1 s: 100
    rows at 1 kHz); the rows it records and the metrics it scores are bit for bit those of
    the same run without a sink (the scorer sees the same chunks of CHUNK_ROWS rows). The sink
    is unhashable: the runner must not need sinks to be."""
    import numpy as np

    from ftsmc.experiment import runner, scenarios

    duration = 9.0  # more than two chunks of CHUNK_ROWS rows
    built = scenarios.build(scenarios.load_scenario("swingup"), duration_s=duration)
    kw = dict(state_keys=built.state_keys, duration_s=duration,
              nominal_model=built.nominal_model)
    plain = runner.run_closed_loop(built.env, built.controller, built.reference, **kw)
    sink = _BlockRecorder()
    logged = runner.run_closed_loop(built.env, built.controller, built.reference, sinks=[sink],
                                    keep_rows=keep_rows, **kw)
    assert [len(b) for b in sink.blocks] == [100] * 90
    assert np.array_equal(np.concatenate(sink.blocks), plain.data, equal_nan=True)
    if keep_rows:
        assert np.array_equal(logged.data, plain.data, equal_nan=True)
    else:
        assert logged.data.shape == (0, len(plain.fields))
    def measured(summary):  # nan as a string: nan != nan
        return {k: repr(v) for k, v in summary.items() if k != "wall_s"}

    assert measured(logged.summary) == measured(plain.summary)
    assert [e[:2] for e in sink.events] == [e[:2] for e in logged.events if e[1] != "stop"]


@pytest.mark.parametrize(("dt", "period", "rows", "every"), [
    (1e-3, 0.1, 100, 10), (3e-3, 0.1, 33, 3), (7e-4, 0.1, 142, 2), (1e-3, 1.0, 1000, 10),
    (1e-3, None, 4096, 4096), (0.05, 0.1, 2, 1)])
def test_blocks_are_looked_at_on_a_divisor_of_their_length(dt, period, rows, every):
    """The loop looks at the block every ``check_every`` rows, a divisor of the block's length
    (at most 10 ms; once a chunk without block sinks), so that a block is exactly its length
    and the scorer's chunks need no joining."""
    from ftsmc.experiment.runner import _RowBuffer

    sinks = [] if period is None else [type("S", (), {"block_period_s": period,
                                                       "log_rows": lambda self, rows: None})()]
    buffer = _RowBuffer(3, scorer=None, keep_rows=False, sinks=sinks, control_timestep_s=dt)
    assert (buffer.block_rows, buffer.check_every) == (rows, every)
    assert buffer.block_rows % buffer.check_every == 0


def test_a_block_is_due_by_rows_or_by_wall_time(monkeypatch):
    """A block is due once it holds ``block_rows`` rows or once its period has passed on the
    wall clock (a plant slower than real time); after a push the wall period starts again.
    The clock is the test's, not the machine's."""
    from ftsmc.experiment import runner

    now = [100.0]
    monkeypatch.setattr(runner.time, "monotonic", lambda: now[0])

    class Sink:
        block_period_s = 0.1

        def __init__(self):
            self.blocks = []

        def log_rows(self, rows):
            self.blocks.append(rows)

    class Scorer:
        def add(self, chunk):
            pass

    sink = Sink()
    buffer = runner._RowBuffer(2, Scorer(), keep_rows=False, sinks=[sink],
                               control_timestep_s=1e-3)
    buffer.rows.extend([(0.0, 1.0)] * 99)
    assert not buffer.due()
    buffer.rows.append((0.099, 1.0))
    assert buffer.due()
    buffer.push()
    assert [b.shape for b in sink.blocks] == [(100, 2)] and buffer.rows == []
    buffer.rows.extend([(0.1, 1.0)] * 5)
    now[0] += 0.099
    assert not buffer.due()
    now[0] += 0.002  # 0.101 s of wall time since the push, 5 rows
    assert buffer.due()
    buffer.push()
    assert [len(b) for b in sink.blocks] == [100, 5]
    assert not buffer.due()


def test_the_bench_table_prints_a_block_within_a_block_line_by_line():
    from ftsmc.bench.suite import format_bench

    results = {
        "controller_step": {"remark3": {"median_us": 2.0, "p99_us": 3.0}},
        "analytic": {"paper_run_20s_wall_s": 0.25, "closed_loop_steps_per_s": 80000.0,
                     "plant_only_steps_per_s": 200000.0, "closed_loop_over_plant_only": 0.4},
        "step_split": {"loop": "native", "closed_loop_step_us": 3.5,
                       "python_loop": {"closed_loop_step_us": 17.0, "runner_us": 5.5}},
        "targets": {},
    }
    lines = format_bench(results).splitlines()
    at = lines.index("  python_loop")
    assert lines[at + 1].split() == ["closed_loop_step_us", "17"]
    assert lines[at + 2].split() == ["runner_us", "5.5"]
    assert "  loop" in lines[at - 2] and lines[at - 2].split() == ["loop", "native"]
