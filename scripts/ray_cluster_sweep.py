"""A sweep's tasks on a simulated multi-node Ray cluster: how they split and how it scales.

    python scripts/ray_cluster_sweep.py examples/sweeps/quick.toml --nodes 1 2 --cpus-per-node 1

For each node count, starts a Ray cluster of that many nodes on this machine with Ray's own
``ray.cluster_utils.Cluster`` (a head node and worker nodes, each a separate raylet with its
own CPUs and object store), runs every task of the sweep through the project's
:class:`~ftsmc.experiment.executors.RayExecutor` joined to it, and prints one line per node
count: the wall time of the tasks (cluster start excluded), runs per second, and how many tasks
and runs each node ran. Every node shares this machine's CPUs, so this shows the scheduling
(tasks spread over the nodes, results identical to the serial executor's) and the cost of
Ray's layers, not a real cluster's speed-up: see docs/sweeps.md.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter


def run_task_on_node(task: dict) -> tuple[str, list[dict]]:
    """The sweep's own :func:`~ftsmc.experiment.sweep.execute.run_task`, and the Ray node that
    ran it."""
    import ray

    from ftsmc.experiment.sweep.execute import run_task

    return ray.get_runtime_context().get_node_id(), run_task(task)


def _tasks(spec_path: str) -> tuple[list[dict], int]:
    from ftsmc.envs.batch_mujoco import fastest_nthread
    from ftsmc.experiment.sweep import load_spec
    from ftsmc.experiment.sweep.execute import sweep_tasks

    spec = load_spec(spec_path)
    tasks = sweep_tasks(spec, nthread=fastest_nthread(spec.batch_size, cpus=1))
    return tasks, sum(len(t["runs"]) for t in tasks)


def _on_cluster(tasks: list[dict], nodes: int, cpus_per_node: int) -> dict:
    import ray
    from ray.cluster_utils import Cluster

    from ftsmc.experiment.executors import RayExecutor

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": cpus_per_node})
    for _ in range(nodes - 1):
        cluster.add_node(num_cpus=cpus_per_node)
    cluster.wait_for_nodes()
    try:
        with RayExecutor(address=cluster.address) as ex:
            t0 = time.perf_counter()
            done = dict(ex.imap_unordered(run_task_on_node, tasks))
            wall = time.perf_counter() - t0
            cpus = ex.workers
    finally:
        ray.shutdown()
        cluster.shutdown()
    names = {node: f"node{i}" for i, node in enumerate(sorted({n for n, _ in done.values()}))}
    tasks_per_node = Counter(names[n] for n, _ in done.values())
    runs_per_node = Counter()
    for node, rows in done.values():
        runs_per_node[names[node]] += len(rows)
    rows = [row for i in sorted(done) for row in done[i][1]]
    return {"nodes": nodes, "cpus": cpus, "wall_s": wall, "rows": rows,
            "tasks_per_node": dict(tasks_per_node), "runs_per_node": dict(runs_per_node)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec", help="sweep spec (TOML)")
    parser.add_argument("--nodes", type=int, nargs="+", default=[1, 2],
                        help="node counts to try (default: 1 2)")
    parser.add_argument("--cpus-per-node", type=int, default=1,
                        help="CPUs each simulated node offers (default 1)")
    parser.add_argument("--json", action="store_true", help="one JSON object per line")
    args = parser.parse_args(argv)
    tasks, n_runs = _tasks(args.spec)
    reference = None
    for nodes in args.nodes:
        out = _on_cluster(tasks, nodes, args.cpus_per_node)
        rows = out.pop("rows")
        same = reference is None or json.dumps(rows, sort_keys=True) == json.dumps(
            reference, sort_keys=True)  # as text: NaN equals itself there
        reference = reference or rows
        out.update(runs=n_runs, tasks=len(tasks), runs_per_s=n_runs / out["wall_s"],
                   same_rows_as_first=same)
        if args.json:
            print(json.dumps(out), flush=True)
        else:
            print(f"{nodes} node(s) x {args.cpus_per_node} CPU: {len(tasks)} tasks, {n_runs} "
                  f"runs in {out['wall_s']:.1f} s ({out['runs_per_s']:.2f} runs/s); tasks per "
                  f"node {out['tasks_per_node']}, runs per node {out['runs_per_node']}; rows "
                  f"equal to the first count's: {same}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
