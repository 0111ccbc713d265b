"""``--ray``: the jobs of rl-benchmark, benchmark, speed-bound --sweep and tune as tasks of a real Ray cluster.

The cluster is real, if small: a head and a second node as separate ``ray start`` processes on the loopback
address (tests/ray_cluster.py: their own ports and temporary directories, every process they started killed by
pid at the end). The results of a Ray run equal the local run's value by value, the timing keys aside; a node
killed mid-run loses nothing but time; a driver killed and started again takes up what finished; a bad address,
a storage path the nodes cannot share and a version mismatch are refused, each in one line.
"""

from __future__ import annotations

import dataclasses
import json
import operator
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from wheelleg.eval.executor import Job, RayOptions, Store, attempts, run_jobs, stored_result

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ray_cluster import LOOPBACK, LocalCluster, free_port, gpu_job, node_env, slow_square  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ray = pytest.importorskip("ray", reason="the ray extra: pip install -e '.[ray]' (.ci/run installs it)") \
    if not os.environ.get("CI") else __import__("ray")

#: Keys whose values are times measured on the machine (they differ between any two runs).
TIMING = re.compile(r"(wall_time_s|wall_s|steps_per_s|step_time|_ms$|^created|solve_time_s)")
#: Off-policy settings every algorithm of the tiny rl-benchmark takes.
OFF_POLICY = {"learning_starts": 16, "batch_size": 16, "buffer_size": 2000}


def untimed(x, drop=("run_dir", "merged_from")):
    """``x`` without its timing keys (:data:`TIMING`) and the folders it ran in, for comparing two runs."""
    if isinstance(x, dict):
        return {k: untimed(v, drop) for k, v in x.items() if not TIMING.search(k) and k not in drop}
    if isinstance(x, list):
        return [untimed(v, drop) for v in x]
    return x


@pytest.fixture
def connected():
    """Disconnects this process from Ray after the test (the next test's cluster is another)."""
    yield
    if ray.is_initialized():
        ray.shutdown()
    import wheelleg.eval.executor as ex

    ex._CONNECTED = None


@pytest.fixture(scope="module")
def cluster():
    """A head and one more node, one CPU each, the second with a GPU (declared); every process stopped at the end."""
    c = LocalCluster(num_cpus=1)
    try:
        c.add_node(num_cpus=1, num_gpus=1)
        yield c
    finally:
        c.stop()


def _env_of_nodes(monkeypatch):
    for k, v in node_env().items():
        if k in ("RAY_USAGE_STATS_ENABLED", "PYTHONPATH", "RAY_DISABLE_IMPORT_WARNING"):
            monkeypatch.setenv(k, v)


# --------------------------------------------------------------------------------------------------
# without a cluster
# --------------------------------------------------------------------------------------------------
def test_local_jobs_are_todays_processes_in_order():
    jobs = [Job(f"j{i}", operator.mul, (i, 3)) for i in range(5)]
    seen = []
    assert run_jobs(jobs, on_done=lambda i, r: seen.append(i)) == [0, 3, 6, 9, 12] and seen == [0, 1, 2, 3, 4]
    assert run_jobs(jobs, workers=2) == [0, 3, 6, 9, 12]
    with pytest.raises(ValueError, match="job keys must be unique"):
        run_jobs([jobs[0], jobs[0]])


def test_store_keeps_a_result_only_for_the_same_job(tmp_path):
    store = Store(str(tmp_path / "s"))
    job = Job("a/b c", operator.add, (1, 2))
    assert stored_result(store, job) == (False, None)
    import pickle

    store.write("results/a+b+c.pkl", pickle.dumps({"fingerprint": job.fingerprint(), "result": 3}))
    assert stored_result(store, job) == (True, 3)
    other = dataclasses.replace(job, args=(1, 3))  # another computation under the same key: run again
    assert other.fingerprint() != job.fingerprint() and stored_result(store, other) == (False, None)
    store.write("results/a+b+c.pkl", b"half a file")
    assert stored_result(store, job) == (False, None)


def test_package_imports_without_ray_and_the_flag_names_the_extra(tmp_path):
    code = ("import sys; sys.modules['ray'] = None\n"
            "import wheelleg.eval.executor, wheelleg.eval.benchmark, wheelleg.train.rl_benchmark, wheelleg.train.tune\n"
            "from wheelleg.cli import main\n"
            "sys.exit(main(['benchmark', '--controllers', 'pid', '--scenarios', 'insitu-table3', '--no-policies', "
            "'--out', sys.argv[1], '--ray']))")
    res = subprocess.run([sys.executable, "-c", code, str(tmp_path / "b")], capture_output=True, text=True,
                         timeout=300, cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    assert "--ray needs Ray" in res.stderr and "pip install 'wheelleg[ray]'" in res.stderr
    assert not (tmp_path / "b" / "benchmark.json").exists()  # refused before anything ran


def test_bad_ray_options_are_refused_naming_them():
    for opts, says in ((RayOptions(storage=""), "--ray-storage: empty"),
                       (RayOptions(storage="x", max_retries=-1), "--ray-retries must be an integer >= 0"),
                       (RayOptions(storage="x", num_gpus=-0.5), "--ray-gpus must be a number >= 0"),
                       (RayOptions(storage="x", max_in_flight=0), "--ray-concurrency must be >= 1")):
        with pytest.raises(ValueError, match=re.escape(says)):
            opts.check()


def test_an_unreachable_address_is_a_clear_error_within_30_s(tmp_path, capsys, connected):
    from wheelleg.cli import main

    port = free_port()  # nothing listens there
    t0 = time.monotonic()
    rc = main(["benchmark", "--controllers", "pid", "--scenarios", "insitu-table3", "--no-policies", "--no-progress",
               "--out", str(tmp_path / "b"), "--ray", f"{LOOPBACK}:{port}"])
    took = time.monotonic() - t0
    err = capsys.readouterr().err
    assert rc == 2 and f"--ray {LOOPBACK}:{port}: no Ray cluster answers there" in err, err
    assert len(err.strip().splitlines()) == 1 and took < 30, (took, err)
    assert main(["benchmark", "--controllers", "pid", "--no-policies", "--out", str(tmp_path / "b"),
                 "--ray", "not an address"]) == 2
    assert "is not a Ray address; allowed: HOST:PORT" in capsys.readouterr().err


@pytest.mark.slow
def test_a_port_that_is_not_ray_is_refused_within_30_s(tmp_path):
    """A port that accepts connections but is no Ray GCS: the connection attempt is cut at 30 s, and the command
    exits with one line (Ray's own retry would go on for minutes)."""
    srv = socket.socket()
    srv.bind((LOOPBACK, 0))
    srv.listen(8)
    port = srv.getsockname()[1]
    try:
        t0 = time.monotonic()
        res = subprocess.run([sys.executable, "-m", "wheelleg", "speed-bound", "--sweep", "--ray", f"{LOOPBACK}:{port}",
                              "--max-episode-s", "1"], capture_output=True, text=True, timeout=120, cwd=tmp_path,
                             env=node_env())
        took = time.monotonic() - t0
    finally:
        srv.close()
    assert res.returncode == 2, res.stderr[-2000:]
    assert f"--ray {LOOPBACK}:{port}: no Ray cluster answered there within 30 s" in res.stderr
    assert took < 60, took  # 30 s of waiting, plus the interpreter and Ray's import


# --------------------------------------------------------------------------------------------------
# on the cluster
# --------------------------------------------------------------------------------------------------
def test_jobs_run_on_both_nodes_with_their_resources_and_a_rerun_skips_them(cluster, tmp_path, connected, capsys):
    opts = RayOptions(address=cluster.address, storage=str(tmp_path / "store"))
    jobs = [Job(f"sq-{i}", slow_square, (i,), label=f"square {i}") for i in range(4)]
    assert run_jobs(jobs, ray=opts) == [0, 1, 4, 9]
    store = Store(opts.storage)
    nodes = {a["node_id"] for j in jobs for a in attempts(store, j)}
    assert nodes == {cluster.node_id(0), cluster.node_id(1)}  # one CPU each: the four tasks filled both
    err = capsys.readouterr().err
    assert all(f"square {i}: done on node" in err for i in range(4)), err
    # the same jobs again (a restarted driver): every result from the storage path, no task started
    assert run_jobs(jobs, ray=opts) == [0, 1, 4, 9]
    assert all(len(attempts(store, j)) == 1 for j in jobs)
    assert capsys.readouterr().err.count("finished earlier (stored result)") == 4
    # the declared resources place the tasks: a job that asks for a GPU runs on the node that has one, with it
    gpu = [Job(f"gpu-{i}", gpu_job, (i,), num_gpus=1) for i in range(2)]
    assert run_jobs(gpu, ray=opts) == [(0, ["0"], "0"), (1, ["0"], "0")]
    assert {a["node_id"] for j in gpu for a in attempts(store, j)} == {cluster.node_id(1)}
    # --ray-gpus over the job's own declaration (and a fraction shares the GPU)
    shared = RayOptions(address=cluster.address, storage=opts.storage, num_gpus=0.5, num_cpus=0.5)
    assert [r[1] for r in run_jobs([Job(f"half-{i}", gpu_job, (i,)) for i in range(2)], ray=shared)] == [["0"]] * 2


def test_a_storage_path_the_nodes_do_not_share_or_cannot_write_is_refused_before_any_task(cluster, tmp_path,
                                                                                          connected):
    from wheelleg.eval.executor import prepare_ray

    ran = tmp_path / "ran"
    jobs = [Job("touch", Path.touch, (ran,))]
    # an in-memory file system is one per process: the nodes write, but never see what the driver wrote
    with pytest.raises(ValueError, match=r"--ray-storage mock:///s: node \w+ \(.*\) does not see what this machine "
                                         r"wrote there"):
        run_jobs(jobs, ray=RayOptions(address=cluster.address, storage="mock:///s"))
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="this machine cannot write there"):
        prepare_ray(RayOptions(address=cluster.address, storage=str(tmp_path / "file" / "store")))
    with pytest.raises(ValueError, match="--root .*cannot write there"):
        prepare_ray(RayOptions(address=cluster.address, storage=str(tmp_path / "ok")),
                    shared=[("--root", str(tmp_path / "file" / "runs"))])
    assert not ran.exists()


def test_a_version_mismatch_gets_rays_message_and_what_to_do(cluster, tmp_path):
    code = ("import sys, ray; ray.__version__ = '2.0.0'\n"  # this driver's Ray, as Ray's own check reads it
            "from wheelleg.cli import main\n"
            "sys.exit(main(['speed-bound', '--sweep', '--max-episode-s', '1', '--ray', sys.argv[1]]))")
    res = subprocess.run([sys.executable, "-c", code, cluster.address], capture_output=True, text=True, timeout=180,
                         cwd=tmp_path, env=node_env())
    assert res.returncode == 2, res.stderr[-3000:]
    line = [ln for ln in res.stderr.splitlines() if "wheelleg speed-bound: error" in ln]
    assert line, res.stderr[-3000:]
    assert "Version mismatch: The cluster was started with: Ray: " in line[0]  # Ray's message
    assert "what to do: Ray 2.0.0 and Python" in line[0] and "need the same Ray and Python versions" in line[0]


def _bench_kwargs():
    from wheelleg.eval.course_bounds import default_bounds

    return dict(controllers=["pid", "exact"], scenarios=["insitu-table3", "course-paper", "hills"], episodes=2,
                include_policies=False, max_episode_s=0.4, bounds=default_bounds(speed=False), progress=False,
                track="ideal")


def test_benchmark_on_ray_equals_the_local_run(cluster, tmp_path, connected):
    from wheelleg.eval.benchmark import run_benchmark

    local = run_benchmark(out_dir=tmp_path / "local", **_bench_kwargs())
    opts = RayOptions(address=cluster.address, storage=str(tmp_path / "store"))
    on_ray = run_benchmark(out_dir=tmp_path / "ray", ray=opts, **_bench_kwargs())
    a, b = (json.loads((tmp_path / d / "benchmark.json").read_text()) for d in ("local", "ray"))
    assert len(a["results"]) == 6 and untimed(a["results"]) == untimed(b["results"])
    assert untimed(a["win_counts"]) == untimed(b["win_counts"]) and a["config"] == b["config"]
    # hills' two seeds were a task each, course-paper's one episode one task; in situ ran on the driver
    names = sorted(p.name for p in (tmp_path / "store" / "results").iterdir())
    assert len(names) == 2 * (1 + 2), names
    assert [r.scenario.name for r in on_ray.results] == [r.scenario.name for r in local.results]


@pytest.mark.slow
def test_sweep_on_ray_equals_the_local_sweep(cluster, tmp_path, connected, monkeypatch):
    from wheelleg.eval.course_bounds import sweep
    from wheelleg.eval.scenarios import get_scenario

    monkeypatch.setenv("WHEELLEG_CACHE_DIR", str(tmp_path / "cache"))  # nothing cached: every bound computed
    sc = get_scenario("course-paper", episodes=1, max_episode_s=1.0)
    kw = dict(limits_mm_s=(30.0, 60.0), speeds_kmh=(2.0,), knot_s=0.2, max_iterations=1)
    here = sweep(sc, **kw)
    monkeypatch.setenv("WHEELLEG_CACHE_DIR", str(tmp_path / "cache-ray"))  # the tasks' own (forwarded to them)
    there = sweep(sc, ray=RayOptions(address=cluster.address, storage=str(tmp_path / "store")), **kw)
    assert len(here) == 2 and untimed(here) == untimed(there)
    assert list((tmp_path / "cache-ray").glob("*.json"))  # computed on the nodes, in the cache they were given


# --------------------------------------------------------------------------------------------------
# tune
# --------------------------------------------------------------------------------------------------
def _tune_argv(tmp_path: Path, storage: Path, trials: int = 2) -> list[str]:
    return ["tune", "--algo", "ppo", "--env", "WheelLeg-InSitu-v0", "--storage", str(storage), "--study-name", "s",
            "--trials", str(trials), "--timesteps", "128", "--n-envs", "1", "--eval-freq", "64", "--eval-episodes",
            "1", "--run-dir", str(tmp_path / "runs"), "--sampler-seed", "3", "--startup-trials", "1",
            "--env-kwargs", "duration_s=0.5", "--hyperparams", "n_epochs=1"]


def _trials(storage: Path) -> list[tuple]:
    import optuna

    from wheelleg.train.tune import make_storage

    study = optuna.load_study(study_name="s", storage=make_storage(str(storage)))
    return [(t.number, t.state.name, t.params, t.value) for t in study.trials]


@pytest.mark.slow
def test_tune_on_ray_asks_the_trials_a_local_run_asks(cluster, tmp_path, connected, monkeypatch):
    """Trials as Ray tasks, asked and told by the driver: one at a time, the very trials (parameters, values and
    states: the second, TPE's, follows the first's value, and the median pruner reads the first's evaluations
    through the storage) of the local run with the same seeds."""
    from wheelleg.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(_tune_argv(tmp_path / "l", tmp_path / "local.log")) == 0
    assert main([*_tune_argv(tmp_path / "r", tmp_path / "ray.log"), "--ray", cluster.address,
                 "--ray-concurrency", "1"]) == 0
    local, on_ray = _trials(tmp_path / "local.log"), _trials(tmp_path / "ray.log")
    assert len(local) == 2 and "COMPLETE" in [t[1] for t in local] and on_ray == local  # pruned alike, if pruned
    # the same command again: this command's trials are done, none is asked
    assert main([*_tune_argv(tmp_path / "r", tmp_path / "ray.log"), "--ray", cluster.address]) == 0
    assert _trials(tmp_path / "ray.log") == local


# --------------------------------------------------------------------------------------------------
# the fault test: a node lost mid-run, a driver stopped and started again
# --------------------------------------------------------------------------------------------------
def _rl_config(root: Path, out: Path):
    from wheelleg.train.rl_benchmark import BenchmarkConfig

    return BenchmarkConfig(algos=("sac", "td3"), env_ids=("WheelLeg-InSitu-v0",), seeds=(0, 1), timesteps=1024,
                           root=str(root), out=str(out), eval_freq=512, eval_episodes=1, checkpoint_freq=256,
                           final_episodes=1, curves=True, hyperparams=dict(OFF_POLICY),
                           env_kwargs={"duration_s": 0.5})


def _truncate_at(run: Path, steps: int) -> None:
    """A run folder as an interruption after its checkpoint of ``steps`` leaves it (the later checkpoints, the
    final model and the evaluations made of them gone)."""
    for p in run.glob("checkpoints/rl_model_*"):
        m = re.search(r"_(\d+)_steps", p.name)
        if m and int(m.group(1)) > steps:
            p.unlink()
    for name in ("model.zip", "vecnormalize.pkl", "train_stats.json", "final_eval.json", "curve.json"):
        (run / name).unlink(missing_ok=True)


def _reference(local_root: Path, tmp: Path, on_ray: dict, tag: str) -> dict:
    """The local runs as the Ray run's interruptions left them: a run the Ray run resumed from its checkpoint of N
    steps (``resumed_from_steps``; a resumed run is a fresh random stream from there, train.resume_model) is
    resumed from the same checkpoint of the local run, here; the others are the local runs as they are."""
    from wheelleg.train.rl_benchmark import run_benchmark

    resumed = {(r["algo"], r["seed"]): r["resumed_from_steps"] for r in on_ray["runs"] if r["resumed_from_steps"]}
    root = tmp / f"ref-{tag}"
    shutil.copytree(local_root, root)
    for (algo, seed), steps in resumed.items():
        _truncate_at(root / algo / "WheelLeg-InSitu-v0" / f"seed-{seed}", steps)
    cfg = _rl_config(root, tmp / f"ref-{tag}-out")
    return run_benchmark(cfg, log=lambda *_: None), resumed


def _kill_when_busy(cluster: LocalCluster, index: int, store_dir: Path, node_id: str, runs_root: Path | None,
                    out: dict) -> threading.Thread:
    """A watcher that kills node ``index`` while one of its tasks is running (for a training run: once the run has
    a checkpoint, so that its retry resumes from it); what it killed goes in ``out``."""

    def busy() -> str | None:
        for f in (store_dir / "attempts").glob("*/*.json") if (store_dir / "attempts").is_dir() else []:
            a = json.loads(f.read_text())
            key = f.parent.name
            if a["node_id"] != node_id or (store_dir / "results" / f"{key}.pkl").exists():
                continue
            if runs_root is not None:
                algo, env, seed = key.split("+")[1:4]
                run = runs_root / algo / env / seed
                if not list(run.glob("checkpoints/rl_model_*_steps.json")) and not (run / "train_stats.json").exists():
                    continue
            return key
        return None

    def watch() -> None:
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and "killed" not in out:
            key = busy()
            if key is not None:
                out["job"] = key
                out["killed"] = cluster.kill_node(index)
                return
            time.sleep(0.05)

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    return th


@pytest.fixture(scope="module")
def local_rl(tmp_path_factory):
    """The tiny rl-benchmark (2 algorithms x 2 seeds) run locally: the reference."""
    from wheelleg.train.rl_benchmark import run_benchmark

    tmp = tmp_path_factory.mktemp("rl-local")
    t0 = time.perf_counter()
    results = run_benchmark(_rl_config(tmp / "runs", tmp / "out"), log=lambda *_: None)
    return tmp / "runs", results, time.perf_counter() - t0


@pytest.mark.slow
def test_a_node_killed_mid_run_loses_nothing_but_time(local_rl, tmp_path, connected):
    """The tiny rl-benchmark and a tiny benchmark across a head and a second node; the second node is killed
    while it runs a task (a training run: after its first checkpoint). Its task re-runs on the head (a training
    run from its last checkpoint), nothing is counted twice, and each report is complete and equal to the local
    run's (the timing keys aside; a run resumed from a checkpoint equal to the local run resumed from the same
    checkpoint)."""
    from wheelleg.eval.benchmark import run_benchmark as bench
    from wheelleg.train.rl_benchmark import run_benchmark

    local_root, local, local_s = local_rl
    with LocalCluster(num_cpus=1) as c:
        c.add_node(num_cpus=1)
        ray.init(address=c.address, logging_level="ERROR")  # to read the node ids; the run reuses the connection
        second = c.node_id(1)
        ray.shutdown()
        root = tmp_path / "runs"
        cfg = _rl_config(root, tmp_path / "out")
        store = root / ".ray-jobs"
        kill: dict = {}
        watcher = _kill_when_busy(c, 1, store, second, root, kill)
        t0 = time.perf_counter()
        on_ray = run_benchmark(cfg, log=lambda *_: None,
                               ray=RayOptions(address=c.address, storage=str(store), max_retries=3))
        ray_s = time.perf_counter() - t0
        watcher.join(timeout=5)
        assert kill.get("killed"), "the second node was never seen busy"
        killed_job = kill["job"]
        print(f"\nrl-benchmark: killed node {second[:8]} ({', '.join(kill['killed'])}) while it ran {killed_job}; "
              f"{ray_s:.0f} s on Ray against {local_s:.0f} s locally", file=sys.stderr)
        # every run there, once; the killed one ran twice (the second time on the head), the others once
        tries = {f.name: [json.loads(a.read_text())["node_id"] for a in sorted(f.iterdir())]
                 for f in (store / "attempts").iterdir()}
        assert len(tries) == 4 and tries[killed_job][0] == second and len(tries[killed_job]) >= 2
        assert all(n == c.node_id(0) for n in tries[killed_job][1:])
        assert [(r["algo"], r["seed"]) for r in on_ray["runs"]] == [(r["algo"], r["seed"]) for r in local["runs"]]
        reference, resumed = _reference(local_root, tmp_path, on_ray, "kill")
        print(f"rl-benchmark: resumed from their checkpoints on the head: {resumed or 'none'}", file=sys.stderr)
        assert untimed(on_ray["runs"]) == untimed(reference["runs"])
        assert untimed(on_ray["aggregates"]) == untimed(reference["aggregates"])
        assert {k: v for k, v in on_ray["config"].items() if k not in ("root", "out")} == \
            {k: v for k, v in local["config"].items() if k not in ("root", "out")}
        for r in on_ray["runs"]:  # the evaluations before a resume are the interrupted run's, kept once
            steps = [p["env_steps"] for p in r["curve"]]
            assert steps == sorted(set(steps)), steps
        ray.shutdown()

        # the tiny benchmark across a fresh second node, killed in the same way
        c.add_node(num_cpus=1)
        ray.init(address=c.address, logging_level="ERROR")
        second = c.node_id(2)
        ray.shutdown()
        import wheelleg.eval.executor as ex

        ex._CONNECTED = None
        local_b = bench(out_dir=tmp_path / "b-local", **{**_bench_kwargs(), "max_episode_s": 2.0})
        bstore = tmp_path / "b-store"
        kill = {}
        watcher = _kill_when_busy(c, 2, bstore, second, None, kill)
        on_ray_b = bench(out_dir=tmp_path / "b-ray", ray=RayOptions(address=c.address, storage=str(bstore)),
                         **{**_bench_kwargs(), "max_episode_s": 2.0})
        watcher.join(timeout=5)
        assert kill.get("killed"), "the second node was never seen busy in the benchmark"
        tries = {f.name: len(list(f.iterdir())) for f in (bstore / "attempts").iterdir()}
        print(f"benchmark: killed node {second[:8]} while it ran {kill['job']}; attempts per task {tries}",
              file=sys.stderr)
        assert tries[kill["job"]] >= 2 and len(tries) == 6
        a = json.loads((tmp_path / "b-local" / "benchmark.json").read_text())
        b = json.loads((tmp_path / "b-ray" / "benchmark.json").read_text())
        assert len(b["results"]) == len(local_b.results) == 6 and untimed(a["results"]) == untimed(b["results"])
        assert len(on_ray_b.results) == 6
        ray.shutdown()


@pytest.mark.slow
def test_a_driver_killed_and_started_again_takes_up_what_finished(local_rl, tmp_path):
    """The rl-benchmark's driver (a process of its own) killed once a run has finished; the same command again
    skips what finished (its task is not started again) and completes the report, equal to the local run's."""
    local_root, local, _ = local_rl
    with LocalCluster(num_cpus=1) as c:
        c.add_node(num_cpus=1)
        root = tmp_path / "runs"
        cmd = [sys.executable, "-m", "wheelleg", "rl-benchmark", "--algos", "sac", "td3", "--envs",
               "WheelLeg-InSitu-v0", "--seeds", "0", "1", "--timesteps", "1024", "--root", str(root), "--out",
               str(tmp_path / "out"), "--eval-freq", "512", "--eval-episodes", "1", "--checkpoint-freq", "256",
               "--final-episodes", "1", "--hyperparams", *(f"{k}={v}" for k, v in OFF_POLICY.items()),
               "--env-kwargs", "duration_s=0.5", "--ray", c.address]
        results = root / ".ray-jobs" / "results"
        first = subprocess.Popen(cmd, cwd=tmp_path, env=node_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 text=True, start_new_session=True)
        deadline = time.monotonic() + 600
        def any_result() -> bool:
            return results.is_dir() and any(results.iterdir())

        while time.monotonic() < deadline and first.poll() is None and not any_result():
            time.sleep(0.1)
        assert first.poll() is None, first.communicate()[0][-3000:]
        os.killpg(first.pid, signal.SIGKILL)  # the driver, at once
        first.wait(timeout=30)
        done_before = sorted(p.stem for p in results.iterdir())
        assert 1 <= len(done_before) < 4 and not (tmp_path / "out" / "results.json").exists()
        tries_before = {k: len(list((root / ".ray-jobs" / "attempts" / k).iterdir())) for k in done_before}
        again = subprocess.run(cmd, cwd=tmp_path, env=node_env(), capture_output=True, text=True, timeout=900)
        assert again.returncode == 0, again.stderr[-3000:]
        assert again.stderr.count("finished earlier (stored result)") == len(done_before), again.stderr[-3000:]
        tries_after = {k: len(list((root / ".ray-jobs" / "attempts" / k).iterdir())) for k in done_before}
        assert tries_after == tries_before  # what finished was not started again
        print(f"\ndriver killed after {done_before} finished; started again, it re-ran none of them", file=sys.stderr)
        on_ray = json.loads((tmp_path / "out" / "results.json").read_text())
        reference, resumed = _reference(local_root, tmp_path, on_ray, "driver")
        print(f"resumed from their checkpoints: {resumed or 'none'}", file=sys.stderr)
        assert len(on_ray["runs"]) == 4 and untimed(on_ray["runs"]) == untimed(reference["runs"])
        assert untimed(on_ray["aggregates"]) == untimed(reference["aggregates"])
