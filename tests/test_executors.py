"""Ray errors a user meets: they name the extra to install, or how to get a cluster."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from ftsmc.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_ray_missing_names_the_distributed_extra_and_exits_2(tmp_path):
    # ``sys.modules["ray"] = None`` makes ``import ray`` raise ImportError, as on an install
    # without the extra; the real CLI then runs the sweep.
    code = ("import sys; sys.modules['ray'] = None\n"
            "from ftsmc.cli.main import main\n"
            "sys.exit(main(sys.argv[1:]))")
    proc = subprocess.run([sys.executable, "-c", code, "sweep",
                           str(ROOT / "examples" / "sweeps" / "quick.toml"), "--executor", "ray",
                           "--no-progress", "--out", str(tmp_path / "sweep")],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == ["ftsmc: --executor ray needs the 'distributed' extra: "
                                        "pip install 'ftsmc[distributed]'"]


@pytest.mark.slow
@pytest.mark.skipif(bool(os.environ.get("RAY_ADDRESS")) or Path("/tmp/ray/ray_current_cluster")
                    .exists(), reason="a Ray cluster is running here")
def test_no_cluster_at_auto_says_how_to_start_one():
    pytest.importorskip("ray")
    from ftsmc.experiment.executors import make_executor

    with pytest.raises(ConnectionError) as info:
        make_executor("ray", address="auto")
    message = str(info.value)
    assert message.startswith("--executor ray could not join the Ray cluster at --address 'auto'")
    assert "ray start --head" in message and ".." not in message


@pytest.mark.slow
def test_local_ray_ignores_a_stale_cluster_file_and_ray_address(tmp_path):
    # An earlier Ray run that died leaves ``ray_current_cluster`` naming a dead GCS; ray.init()
    # without an address would try to join it and fail. ``--executor ray`` without --address
    # starts a private instance instead, and gives the same table as the serial executor.
    pytest.importorskip("ray")
    ray_tmp = tmp_path / "raytmp" / "ray"
    ray_tmp.mkdir(parents=True)
    (ray_tmp / "ray_current_cluster").write_text("127.0.0.1:1\n")
    env = {**os.environ, "RAY_TMPDIR": str(ray_tmp.parent), "RAY_ADDRESS": "127.0.0.1:1"}
    spec = str(ROOT / "examples" / "sweeps" / "quick.toml")
    outs = {}
    for executor in ("ray", "serial"):
        out = tmp_path / executor
        proc = subprocess.run([sys.executable, "-m", "ftsmc.cli.main", "sweep", spec,
                               "--executor", executor, "--out", str(out), "--no-progress",
                               "--no-plots"], env=env, capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0, proc.stderr
        outs[executor] = (out / "results.csv").read_text()
    assert (ray_tmp / "ray_current_cluster").read_text() == "127.0.0.1:1\n"  # not touched
    assert outs["ray"] == outs["serial"]


def test_the_pool_is_chosen_only_with_idle_cpus_tasks_and_work_enough():
    from ftsmc.experiment.executors import (
        POOL_MIN_IDLE_CPUS,
        POOL_MIN_SECONDS_PER_WORKER,
        choose_executor,
    )

    enough = 2 * POOL_MIN_SECONDS_PER_WORKER
    assert choose_executor(8, enough * 2, workers=2, idle=2.0)[0] == "process"
    # A loaded machine: fewer idle CPUs than the pool needs.
    name, why = choose_executor(8, enough * 2, workers=2, idle=POOL_MIN_IDLE_CPUS - 0.1)
    assert name == "serial" and why.endswith(f"(a pool needs {POOL_MIN_IDLE_CPUS:g})")
    # One task, or one worker: nothing runs beside it.
    assert choose_executor(1, 1e6, workers=2, idle=2.0) == ("serial", "1 task(s) for 1 worker(s)")
    assert choose_executor(8, 1e6, workers=1, idle=2.0)[0] == "serial"
    # Too little work for a worker's start.
    name, why = choose_executor(8, POOL_MIN_SECONDS_PER_WORKER, workers=2, idle=2.0)
    assert name == "serial" and "per worker" in why


def test_idle_cpus_are_the_idle_share_of_the_allowed_cpus_ticks():
    """Two readings of /proc/stat: idle and iowait ticks over all ticks of the CPUs this process
    may use (the aggregate line and the other CPUs are not counted)."""
    from ftsmc.experiment.executors import cpu_jiffies

    before = ("cpu  900 0 300 5000 100 0 0 0 0 0\n"
              "cpu0 100 0 50 1000 10 0 0 0 0 0\n"
              "cpu1 200 0 50 2000 20 0 0 0 0 0\n"
              "cpu2 600 0 200 2000 70 0 0 0 0 0\n"
              "intr 12345 0 0\n")
    # over the interval: cpu0 100 busy ticks and no idle one, cpu1 20 busy and 80 idle
    # (10 of them iowait), cpu2 (not ours) all idle
    after = ("cpu  1020 0 300 5170 110 0 0 0 0 0\n"
             "cpu0 180 0 70 1000 10 0 0 0 0 0\n"
             "cpu1 210 0 60 2070 30 0 0 0 0 0\n"
             "cpu2 600 0 200 2100 70 0 0 0 0 0\n")
    ours = {0, 1}
    (idle0, total0), (idle1, total1) = cpu_jiffies(before, ours), cpu_jiffies(after, ours)
    assert (idle1 - idle0, total1 - total0) == (80, 200)
    assert len(ours) * (idle1 - idle0) / (total1 - total0) == 0.8
    assert cpu_jiffies(before, {7}) is None  # a CPU the text does not list


def test_idle_cpus_reads_this_machine_within_its_cpus():
    import os

    from ftsmc.experiment.executors import idle_cpus

    idle = idle_cpus(sample_s=0.05)
    assert 0.0 <= idle <= len(os.sched_getaffinity(0))


def test_a_sweep_without_executor_records_its_choice_and_a_named_one_is_kept(tmp_path):
    from ftsmc.experiment.sweep import load_spec, run_sweep

    spec = load_spec(ROOT / "examples" / "sweeps" / "quick.toml")
    named = run_sweep(spec, tmp_path / "named", executor="serial", progress=False, plots=False,
                      max_runs=2)
    assert (named.executor, named.executor_reason) == ("serial", "given")
    # quick.toml is 8 runs of 2 s: far below a pool's worth of work, on any machine.
    chosen = run_sweep(spec, tmp_path / "chosen", progress=False, plots=False, max_runs=2)
    assert chosen.executor == "serial" and chosen.executor_reason != "given"
    assert [r["iae_e1"] for r in chosen.rows] == [r["iae_e1"] for r in named.rows]
    with pytest.raises(ConfigError, match="--address"):
        run_sweep(spec, tmp_path / "address", address="auto", progress=False, plots=False)


def _square(x: int) -> int:
    return x * x


def test_a_pool_let_go_ends_its_workers_and_close_joins_them():
    """``let_go`` after the last task: the pool takes no more, its workers end on their own
    (while a sweep writes its tables), and ``close`` leaves none alive."""
    import multiprocessing

    from ftsmc.experiment.executors import make_executor

    before = set(multiprocessing.active_children())
    with make_executor("process", workers=2) as ex:
        assert sorted(ex.map(_square, range(6))) == [0, 1, 4, 9, 16, 25]
        workers = set(multiprocessing.active_children()) - before
        assert len(workers) == 2
        ex.let_go()
        with pytest.raises(RuntimeError):
            ex.map(_square, [1])  # let go of: no pool to run it
    assert not any(w.is_alive() for w in workers)
    assert set(multiprocessing.active_children()) - before == set()
    # closed, it can be used again (scipy calls an executor's map more than once)
    ex = make_executor("process", workers=2)
    ex.let_go()
    ex.close()
    assert ex.map(_square, [3]) == [9]
    ex.close()
