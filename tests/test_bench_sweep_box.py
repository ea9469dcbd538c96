"""The bench's sweep figure runs the wide box's first task and reports a consistent ratio."""

from pathlib import Path

from ftsmc.bench.sweep_box import BOX_TARGET, sweep_box_bench
from ftsmc.experiment.batch_runner import batch_lanes
from ftsmc.experiment.sweep import load_spec

ROOT = Path(__file__).resolve().parents[1]


def test_the_box_figure_is_one_task_of_the_wide_box_against_its_own_physics():
    spec = load_spec(ROOT / "examples" / "sweeps" / "robustness_wide.toml")
    out = sweep_box_bench(quick=True)
    block = out["sweep_box"]
    assert block["rigs"] == spec.batch_size == 200
    assert block["box_over_bare_physics"] == (block["box_closed_loop_steps_per_s"]
                                              / block["box_bare_physics_steps_per_s"])
    target = out["sweep_box_targets"]["box_over_bare_physics"]
    assert target["target"] == BOX_TARGET == 0.6
    assert target["met"] == (target["measured"] >= BOX_TARGET)
    # the lanes of the batch rule, on one thread (a busy machine) or on both
    assert block["box_lanes"] in {batch_lanes(200, threads) for threads in (1, 2)} == {1, 2}
    # `make test` installs a C compiler: the supervisor the figure times is the compiled one
    assert block["supervisor_engine"] == "compiled"
    # a lane of one MuJoCo thread either way: its periods run in C (ftsmc.experiment.lane_loop)
    assert block["lane_loop"] == "C"
