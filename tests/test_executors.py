"""Ray errors a user meets: they name the extra to install, or how to get a cluster."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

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
