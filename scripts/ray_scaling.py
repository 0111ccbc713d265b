"""Measure ``--ray`` on a real, small cluster on this machine (the figures of docs/cluster.md).

1. The tiny rl-benchmark of tests/test_ray.py (SAC and TD3 x seeds 0 and 1, 1,024 env steps each, scored on
   in situ) locally (one run after another, as without ``--ray``), then on a Ray cluster of one node and of two
   (one CPU each, separate ``ray start`` processes on the loopback address): the wall times and the 1-node /
   2-node ratio.
2. Ray's overhead per task: trivial jobs (``operator.mul``) one at a time through the executor on the cluster
   (a task, its attempt record and its result file on the storage path), through a bare ``ray.remote`` call,
   and through a local worker process (``ProcessPoolExecutor``, spawned, warm) and a fresh process per job.

    .venv/bin/python scripts/ray_scaling.py [--json FILE]

Each run gets fresh folders; the clusters are stopped (every process they started, by pid) at the end.
"""

from __future__ import annotations

import argparse
import json
import operator
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from ray_cluster import LocalCluster, node_env  # noqa: E402

OFF_POLICY = {"learning_starts": 16, "batch_size": 16, "buffer_size": 2000}


def rl_config(where: Path):
    from wheelleg.train.rl_benchmark import BenchmarkConfig

    return BenchmarkConfig(algos=("sac", "td3"), env_ids=("WheelLeg-InSitu-v0",), seeds=(0, 1), timesteps=1024,
                           root=str(where / "runs"), out=str(where / "out"), eval_freq=512, eval_episodes=1,
                           checkpoint_freq=256, final_episodes=1, hyperparams=dict(OFF_POLICY),
                           env_kwargs={"duration_s": 0.5})


def disconnect() -> None:
    import ray

    import wheelleg.eval.executor as ex

    if ray.is_initialized():
        ray.shutdown()
    ex._CONNECTED = None


def rl_on(nodes: int, tmp: Path) -> float:
    from wheelleg.eval.executor import RayOptions
    from wheelleg.train.rl_benchmark import run_benchmark

    with LocalCluster(num_cpus=1) as c:
        for _ in range(nodes - 1):
            c.add_node(num_cpus=1)
        cfg = rl_config(tmp / f"ray-{nodes}")
        opts = RayOptions(address=c.address, storage=str(Path(cfg.root) / ".ray-jobs"))
        from wheelleg.eval.executor import prepare_ray

        prepare_ray(opts)  # connected, workers' first import not in the timing of the runs below
        t0 = time.perf_counter()
        run_benchmark(cfg, log=lambda *_: None, ray=opts)
        took = time.perf_counter() - t0
        disconnect()
    return took


def overhead(tmp: Path, n: int = 30) -> dict:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    import ray

    from wheelleg.eval.executor import Job, RayOptions, RayRun

    out = {}
    with LocalCluster(num_cpus=1) as c:
        run = RayRun(RayOptions(address=c.address, storage=str(tmp / "overhead-store")), progress=False)
        run.submit(0, Job("warm", operator.mul, (1, 1)))  # a worker up (the storage was checked above)
        run.next_done()
        times = []
        for i in range(n):  # one at a time: each its task, its attempt record and its result file
            t0 = time.perf_counter()
            run.submit(i, Job(f"t{i}", operator.mul, (i, 2)))
            run.next_done()
            times.append(time.perf_counter() - t0)
        out["executor_task_ms"] = 1e3 * statistics.median(times)
        remote = ray.remote(num_cpus=1)(lambda a, b: a * b)  # a builtin cannot be a remote function
        ray.get(remote.remote(1, 1))
        times = []
        for i in range(n):
            t0 = time.perf_counter()
            ray.get(remote.remote(i, 2))
            times.append(time.perf_counter() - t0)
        out["bare_ray_task_ms"] = 1e3 * statistics.median(times)
        disconnect()
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        pool.submit(operator.mul, 1, 1).result()
        times = []
        for i in range(n):
            t0 = time.perf_counter()
            pool.submit(operator.mul, i, 2).result()
            times.append(time.perf_counter() - t0)
        out["local_pool_job_ms"] = 1e3 * statistics.median(times)
    times = []
    for i in range(min(n, 10)):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", f"import operator; operator.mul({i}, 2)"], check=True)
        times.append(time.perf_counter() - t0)
    out["fresh_process_job_ms"] = 1e3 * statistics.median(times)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", help="write the figures here too")
    args = p.parse_args()
    os.environ.update({k: v for k, v in node_env().items() if k.startswith(("RAY_", "PYTHONPATH"))})
    from wheelleg.train.rl_benchmark import run_benchmark

    tmp = Path(tempfile.mkdtemp(prefix="wl-scaling-"))
    figures: dict = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
                                f"load {os.getloadavg()[0]:.1f} at the start"}
    t0 = time.perf_counter()
    run_benchmark(rl_config(tmp / "local"), log=lambda *_: None)
    figures["rl_local_s"] = time.perf_counter() - t0
    print(figures, flush=True)
    figures["rl_ray_1_node_s"] = rl_on(1, tmp)
    print(figures, flush=True)
    figures["rl_ray_2_nodes_s"] = rl_on(2, tmp)
    figures["rl_ratio_1_over_2"] = figures["rl_ray_1_node_s"] / figures["rl_ray_2_nodes_s"]
    print(figures, flush=True)
    figures.update(overhead(tmp))
    figures["load_at_the_end"] = os.getloadavg()[0]
    print(json.dumps(figures, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
