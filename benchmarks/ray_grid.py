"""Wall time of one small comparison grid three ways, and what Ray adds per task, measured in the same run.

Usage (from the repository root, with ``pip install -e ".[cluster]"``)::

    python benchmarks/ray_grid.py [--algos sac td3] [--seeds 2] [--timesteps 1200] [--rounds 1] [--tasks 50]
                                  [--out RESULT.json]

The same grid (``python -m mobman.training.compare``: small SAC and TD3 runs on
the kinematic backend, a checkpoint every 200 steps, 10 evaluation episodes
per policy) is trained and scored

1. one run at a time (``compare`` as it is),
2. two runs at a time (``--parallel 2``),
3. on a two-node Ray cluster of this machine (``--ray``: the test suite's
   :class:`tests.cluster.LocalRayCluster`, a head and a worker node on
   127.0.0.1 with one CPU each, so both ways 2 and 3 have two CPUs),

each into a fresh folder, and the wall time of each command is printed (with
``--rounds R``, R rounds with each way first in turn, and the fastest of each
way: the machine's other load hits the ways alike).  The cluster runs
throughout (idle while the local ways run).  Then,
on the same cluster: how long a driver takes to connect, a task's first run
on each node (a Ray worker process starts) and the median round trip of
``--tasks`` tasks that do nothing once workers are up, which is what Ray adds
to every run of a grid besides the runs' own start-up.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # tests.cluster

from mobman.envs.arguments import positive_int  # noqa: E402


def grid(args: argparse.Namespace) -> list[str]:
    """The ``compare`` arguments of the benchmark's grid."""
    argv = ["--algos", *args.algos, "--seeds", str(args.seeds), "--timesteps", str(args.timesteps)]
    argv += ["--save-freq", "200", "--eval-freq", "0", "--hyperparams", "buffer_size=2000", "learning_starts=100"]
    argv += ["batch_size=32", "gradient_steps=1", "policy_kwargs=dict(net_arch=[16])"]
    argv += ["--env-kwargs", "backend=kinematic", "max_episode_steps=50", "--controllers", "hybrid", "pinv"]
    return argv + ["--episodes", "10", "--no-report", "--no-progress-bar"]


def timed_compare(argv: list[str]) -> float:
    """Wall time of one ``compare`` command [s] (it must succeed)."""
    from mobman.training import compare

    started = time.perf_counter()
    status = compare.main(argv)
    if status != 0:
        raise SystemExit(f"compare {' '.join(argv)} failed ({status})")
    return time.perf_counter() - started


def _noop() -> str:
    import ray

    return ray.get_runtime_context().get_node_id()


def task_overhead(ray, address: str, tasks: int) -> dict[str, float]:
    """Connect time, the first task on each node and the median warm round trip of ``tasks`` empty tasks [s]."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    started = time.perf_counter()
    ray.init(address=address, log_to_driver=False)
    connect = time.perf_counter() - started
    try:
        task = ray.remote(_noop)
        first = []
        for node in [n["NodeID"] for n in ray.nodes() if n["Alive"]]:
            pinned = task.options(num_cpus=1, scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False))
            started = time.perf_counter()
            ray.get(pinned.remote())
            first.append(time.perf_counter() - started)
        warm = []
        for _ in range(tasks):
            started = time.perf_counter()
            ray.get(task.options(num_cpus=1).remote())
            warm.append(time.perf_counter() - started)
    finally:
        ray.shutdown()
    return {"connect_s": connect, "first_task_s": max(first), "warm_task_median_s": statistics.median(warm)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algos", nargs="+", default=["sac", "td3"])
    parser.add_argument("--seeds", type=positive_int, default=2)
    parser.add_argument("--timesteps", type=positive_int, default=1200)
    parser.add_argument("--rounds", type=positive_int, default=1, help="rounds of the three ways, interleaved (1)")
    parser.add_argument("--tasks", type=positive_int, default=50, help="empty tasks timed for the round trip (50)")
    parser.add_argument("--out", help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    from tests.cluster import LocalRayCluster

    base = grid(args)
    cluster = LocalRayCluster(nodes=2, cpus_per_node=1)
    os.environ.update(cluster.driver_environment())
    os.environ.pop("RAY_ADDRESS", None)
    ways = {
        "sequential": [],
        "parallel_2": ["--parallel", "2"],
        "ray_2_nodes": ["--ray", cluster.address],
    }
    walls: dict[str, list[float]] = {way: [] for way in ways}
    figures: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="ray-grid-") as work:
        work = Path(work)
        try:
            started = time.perf_counter()
            cluster.start()
            import ray

            cluster.wait_until_ready(ray)
            figures["cluster_start_s"] = time.perf_counter() - started
            for round_ in range(args.rounds):
                order = list(ways)[round_ % 3 :] + list(ways)[: round_ % 3]  # each way first in turn
                for way in order:
                    walls[way].append(timed_compare([*base, *ways[way], "--out", str(work / f"{way}-{round_}")]))
            figures.update(task_overhead(ray, cluster.address, args.tasks))
        finally:
            cluster.stop()
    runs = len(args.algos) * args.seeds
    best = {way: min(values) for way, values in walls.items()}
    extra = (best["ray_2_nodes"] - best["parallel_2"]) / runs
    labels = {"sequential": "one run at a time", "parallel_2": "--parallel 2", "ray_2_nodes": "--ray, 2 nodes x 1 CPU"}
    rows = [("grid", f"{len(args.algos)} algorithms x {args.seeds} seeds x {args.timesteps} steps ({runs} runs)")]
    for way, values in walls.items():
        rows.append((labels[way], f"{best[way]:.1f} s (each round: {', '.join(f'{v:.1f}' for v in values)})"))
    rows += [
        ("--ray against --parallel 2, per run", f"{extra:+.2f} s"),
        ("cluster start (2 nodes)", f"{figures['cluster_start_s']:.1f} s"),
        ("driver connect", f"{figures['connect_s']:.2f} s"),
        ("first task on a node", f"{figures['first_task_s']:.2f} s"),
        ("warm empty task, median", f"{1000 * figures['warm_task_median_s']:.1f} ms"),
    ]
    for name, value in rows:
        print(f"{name:<36} {value}")
    if args.out:
        result = {"argv": sys.argv[1:], "walls_s": walls, **figures}
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
