"""RL from scratch: zoo round trip, resume, rl-benchmark results schema, Optuna workers on shared storage."""

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wheelleg.learned.residual import ResidualSpec
from wheelleg.cli import main

ROOT = Path(__file__).resolve().parents[1]
TINY_PPO = ["n_steps=64", "batch_size=64", "n_epochs=1"]


#: The course YAML's action: a residual at half the speed limit on pid with its stroke centring (1 s) and a
#: 0.05 / 0.02 deg engage / release threshold.
COURSE_RESIDUAL = ResidualSpec("pid", 0.5, base_params={"centre_stroke_s": 1.0, "engage_rad": 0.000872665,
                                                         "release_rad": 0.000349066})


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}


# --------------------------------------------------------------------------------------------------
# zoo
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ["WheelLeg-InSitu-v0", "WheelLeg-Course-v0"])
def test_zoo_trains_on_the_shipped_yaml_and_wheelleg_eval_runs_its_model(tmp_path, env_id, capsys):
    """rl_zoo3.train on train/hyperparams/ppo.yml unchanged (a few hundred steps), then wheelleg eval on the zip:
    it finds zoo's VecNormalize statistics in <run>/<env>/ and the observation filters from zoo's config."""
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", env_id, "--gym-packages", "wheelleg_env",
           "-conf", str(ROOT / "train/hyperparams/ppo.yml"), "-n", "256", "--eval-freq", "-1", "-f", str(tmp_path),
           "--seed", "0", "-params", "n_steps:64", "batch_size:64", "n_epochs:1", "n_envs:2"]
    proc = subprocess.run(cmd, cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = tmp_path / "ppo" / f"{env_id}_1"
    model = run / f"{env_id}.zip"
    assert model.exists() and (run / env_id / "vecnormalize.pkl").exists()

    from wheelleg.learned.policy import SB3Policy

    policy = SB3Policy(model)
    assert policy.obs_rms is not None  # zoo's statistics found and applied
    assert type(policy.model.policy).__name__ == "MirrorActorCriticPolicy"
    if env_id == "WheelLeg-Course-v0":  # ppo.yml gives the course three observation filters
        assert policy.filter_spec is not None and policy.filter_spec.taus_s == (0.2, 0.5, 1.0)
        # and the terrain preview its env_kwargs turn on, which the evaluation builds its env with
        assert policy.filter_spec.preview_distances_m == (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)
        assert policy.model.policy.preview_size == 36
        # and the residual on pid its env_wrapper makes of the action, which the loader composes
        assert policy.residual == COURSE_RESIDUAL
    scenario = "insitu-table3" if "InSitu" in env_id else "course-paper"
    rc = main(["eval", "--controller", f"policy:{model}", "--allow-pickle", "--scenario", scenario, "--episodes", "1",
               "--max-episode-s", "1.0", "--no-progress"])
    assert rc == 0
    assert "1 episode(s)" in capsys.readouterr().out


def test_zoo_model_without_its_statistics_is_refused(tmp_path):
    from wheelleg.learned.zoo_run import zoo_policy_files

    params = tmp_path / "WheelLeg-InSitu-v0"
    params.mkdir()
    (params / "config.yml").write_text("!!python/object/apply:collections.OrderedDict\n- - - normalize\n"
                                       "    - '{''norm_obs'': True}'\n  - - policy\n    - MlpPolicy\n")
    with pytest.raises(FileNotFoundError, match="vecnormalize.pkl is missing"):
        zoo_policy_files(tmp_path / "WheelLeg-InSitu-v0.zip", 0.02)
    from wheelleg.learned.policy import PolicyLoadError, policy_env_requirements

    (tmp_path / "WheelLeg-InSitu-v0.zip").write_bytes(b"")
    with pytest.raises(PolicyLoadError, match="vecnormalize.pkl is missing"):  # the reason, not "not ONNX"
        policy_env_requirements(tmp_path / "WheelLeg-InSitu-v0.zip")


def test_zoo_run_preview_comes_from_its_env_kwargs(tmp_path):
    from wheelleg.learned.policy import policy_env_requirements
    from wheelleg.learned.zoo_run import zoo_policy_files
    from wheelleg_env.sensors import PREVIEW_AHEAD_M

    params = tmp_path / "WheelLeg-Course-v0"
    params.mkdir()
    (params / "config.yml").write_text("!!python/object/apply:collections.OrderedDict\n- - - env_kwargs\n"
                                       "    - terrain_preview: true\n  - - policy\n    - MlpPolicy\n")
    (tmp_path / "WheelLeg-Course-v0.zip").write_bytes(b"")
    _, spec = zoo_policy_files(tmp_path / "WheelLeg-Course-v0.zip", 0.02)
    assert spec.taus_s == () and spec.preview_distances_m == PREVIEW_AHEAD_M  # the env's default distances
    assert policy_env_requirements(tmp_path / "WheelLeg-Course-v0.zip") == {
        "terrain_preview": True, "terrain_preview_distances_m": PREVIEW_AHEAD_M}


def test_zoo_keys_are_read_by_wheelleg_train_and_other_wrappers_refused(tmp_path):
    from wheelleg.train.train import load_hyperparams, resolve_policy
    from wheelleg.train.symmetric import MirrorActorCriticPolicy
    from wheelleg.train.zoo import history_from_wrappers

    hp = load_hyperparams("ppo", "WheelLeg-Course-v0")
    assert history_from_wrappers(hp["vec_env_wrapper"], "x") == (0.2, 0.5, 1.0)
    from wheelleg.train.zoo import residual_from_wrappers

    assert residual_from_wrappers(hp["env_wrapper"], "x") == COURSE_RESIDUAL
    assert hp["mix_envs"][0]["id"] == "WheelLeg-InSitu-v0"  # from ppo.extras.yml
    assert resolve_policy(hp["policy"], "ppo") is MirrorActorCriticPolicy
    with pytest.raises(ValueError, match="allowed dotted paths"):
        resolve_policy("os.system", "ppo")
    with pytest.raises(ValueError, match="not supported by wheelleg train"):
        history_from_wrappers(["rl_zoo3.wrappers.TimeFeatureWrapper"], "x")
    (tmp_path / "ppo.yml").write_text("E-v0:\n  n_timesteps: 10\n")
    (tmp_path / "ppo.extras.yml").write_text("E-v0:\n  learning_rate: 0.1\n")
    with pytest.raises(ValueError, match="unknown key"):
        load_hyperparams("ppo", "E-v0", tmp_path)


@pytest.mark.parametrize("algo", ["sac", "td3", "tqc"])
def test_every_algorithm_learns_the_course_on_ppos_action_observation_and_workers(algo):
    """rl-benchmark compares algorithms on one course task: each off-policy YAML gives the course PPO's residual
    (base, its parameters, scale), observation filters, preview and worker mix, and keeps its own learner keys."""
    from wheelleg.train.train import load_hyperparams
    from wheelleg.train.zoo import history_from_wrappers, residual_from_wrappers

    ppo, hp = load_hyperparams("ppo", "WheelLeg-Course-v0"), load_hyperparams(algo, "WheelLeg-Course-v0")
    assert residual_from_wrappers(hp["env_wrapper"], algo) == residual_from_wrappers(ppo["env_wrapper"], "ppo")
    assert history_from_wrappers(hp["vec_env_wrapper"], algo) == history_from_wrappers(ppo["vec_env_wrapper"], "ppo")
    same = ("terrain", "random_start", "max_episode_s", "domain_randomization", "terrain_preview",
            "terrain_preview_distances_m")
    assert {k: hp["env_kwargs"][k] for k in same} == {k: ppo["env_kwargs"][k] for k in same}
    assert hp["env_kwargs"]["termination_penalty"] == ppo["mix_envs"][0]["env_kwargs"]["termination_penalty"]
    assert [(m["id"], m["n_envs"], m["env_kwargs"]) for m in hp["mix_envs"]] == \
        [(m["id"], m["n_envs"], m["env_kwargs"]) for m in ppo["mix_envs"]]
    assert hp["policy"] == "MlpPolicy" and "buffer_size" in hp  # its own learner


def test_zoo_schedule_strings_become_linear_decays_and_others_are_refused():
    from wheelleg.train.zoo import schedules

    out = schedules({"learning_rate": "lin_3e-4", "clip_range": 0.2, "n_steps": 64}, "x")
    assert out["clip_range"] == 0.2 and out["n_steps"] == 64
    assert [out["learning_rate"](p) for p in (1.0, 0.5, 0.0)] == pytest.approx([3e-4, 1.5e-4, 0.0])
    for bad in ("cos_3e-4", "lin_", "lin_-1", "3e-4x"):
        with pytest.raises(ValueError, match=r"allowed: a number, or lin_<v>"):
            schedules({"clip_range": bad}, "x")


# --------------------------------------------------------------------------------------------------
# resume
# --------------------------------------------------------------------------------------------------
def _tiny_train(run_root: Path, timesteps: int, resume: bool) -> int:
    return main(["train", "--algo", "ppo", "--env", "WheelLeg-InSitu-v0", "--n-envs", "1", "--timesteps",
                 str(timesteps), "--run-dir", str(run_root), "--run-name", "r", "--no-progress", "--eval-freq", "64",
                 "--eval-episodes", "1", "--checkpoint-freq", "128", "--env-kwargs", "duration_s=0.5",
                 "--torch-threads", "1", *(["--resume"] if resume else []), "--hyperparams", *TINY_PPO,
                 "learning_rate=lin_1e-3"])


def test_resume_continues_from_the_latest_checkpoint_to_the_same_step_count(tmp_path):
    assert _tiny_train(tmp_path, 256, resume=True) == 0  # nothing to resume: a fresh run
    run = tmp_path / "r"
    full = json.loads((run / "train_stats.json").read_text())
    assert full["timesteps"] == 256 and full["resumed_from_steps"] is None
    # interrupt it after its first checkpoint: the later checkpoint and the final files never got written
    for p in [run / "model.zip", run / "train_stats.json", *run.glob("checkpoints/*256_steps*")]:
        p.unlink()
    assert _tiny_train(tmp_path, 256, resume=True) == 0
    resumed = json.loads((run / "train_stats.json").read_text())
    assert resumed["timesteps"] == 256 and resumed["resumed_from_steps"] == 128
    evals = np.load(run / "eval" / "evaluations.npz")["timesteps"]
    assert evals.tolist() == [64, 128, 192, 256]  # the evaluations before the checkpoint are kept
    assert resumed["wall_time_s"] > 0
    # the decay runs over the whole run, across the resume: the resumed update at 192 steps (SB3 logs an update
    # with the next rollout, so the last one is not in the file) is at 1 - 192/256 of the start, not at 1 - 64/128
    import csv

    with open(run / "logs-from-128" / "progress.csv") as fh:
        rates = [float(r["train/learning_rate"]) for r in csv.DictReader(fh) if r.get("train/learning_rate")]
    assert rates == pytest.approx([1e-3 * (1 - 192 / 256)])
    assert _tiny_train(tmp_path, 256, resume=True) == 0  # finished: kept as it is
    assert json.loads((run / "train_stats.json").read_text()) == resumed


# --------------------------------------------------------------------------------------------------
# rl-benchmark
# --------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_benchmark(tmp_path_factory):
    from wheelleg.train.rl_benchmark import BenchmarkConfig, run_benchmark

    tmp = tmp_path_factory.mktemp("rlb")
    cfg = BenchmarkConfig(algos=("ppo",), env_ids=("WheelLeg-InSitu-v0",), seeds=(0, 1), timesteps=256,
                          root=str(tmp / "runs"), out=str(tmp / "out"), eval_freq=128, eval_episodes=1,
                          checkpoint_freq=128, final_episodes=1,
                          hyperparams={"n_steps": 64, "batch_size": 64, "n_epochs": 1}, env_kwargs={"duration_s": 0.5})
    return cfg, run_benchmark(cfg, log=lambda *_: None)


def test_rl_benchmark_writes_results_that_match_the_schema(tiny_benchmark):
    from wheelleg.train.rl_benchmark import validate

    cfg, results = tiny_benchmark
    on_disk = json.loads((Path(cfg.out) / "results.json").read_text())
    validate(on_disk)
    assert [(r["algo"], r["seed"], r["imitation"], r["env_steps"]) for r in on_disk["runs"]] == [
        ("ppo", 0, None, 256), ("ppo", 1, None, 256)]
    run = on_disk["runs"][0]
    assert set(run["final"]) == {"insitu-table3", "insitu-random"}
    assert run["final"]["insitu-table3"]["episodes_count"] == 5  # the fixed list is run whole
    assert [p["env_steps"] for p in run["curve"] if "insitu-table3/final_abs_pitch_max_deg" in p] == [128, 256]
    agg = on_disk["aggregates"]["ppo"]["WheelLeg-InSitu-v0"]["insitu-table3/final_abs_pitch_max_deg"]
    assert agg["n_seeds"] == 2 and agg["ci_low"] <= agg["iqm"] <= agg["ci_high"]
    assert (Path(cfg.out) / "README.md").read_text().count("| WheelLeg-InSitu-v0 |") >= 5
    assert (Path(cfg.out) / "curves-WheelLeg-InSitu-v0.png").stat().st_size > 0


def test_rl_benchmark_scores_a_common_budget_from_the_checkpoints(tiny_benchmark):
    import dataclasses

    from wheelleg.train.rl_benchmark import run_record

    cfg, _ = tiny_benchmark
    at = dataclasses.replace(cfg, at_steps=128, curves=False)
    rec = run_record(at, "ppo", "WheelLeg-InSitu-v0", 0)
    assert rec["env_steps"] == 128 and rec["final"]["insitu-table3"]["episodes_count"] == 5
    assert max(p["env_steps"] for p in rec["curve"]) == 128
    assert run_record(dataclasses.replace(at, at_steps=192), "ppo", "WheelLeg-InSitu-v0", 0) is None  # no such one


def test_rl_benchmark_merges_the_runs_of_another_results_file(tiny_benchmark, tmp_path):
    import dataclasses

    from wheelleg.train.rl_benchmark import run_benchmark

    cfg, results = tiny_benchmark
    src = Path(cfg.out) / "results.json"
    # the run folders are gone (another machine, an earlier session): the runs come from the file, marked
    gone = dataclasses.replace(cfg, root=str(tmp_path / "none"), out=str(tmp_path / "out"), train=False,
                               merge=(str(src),), seeds=(0, 1, 2))
    merged = run_benchmark(gone, log=lambda *_: None)
    assert [(r["seed"], r["merged_from"]) for r in merged["runs"]] == [(0, src.as_posix()), (1, src.as_posix())]
    assert [r["final"] for r in merged["runs"]] == [r["final"] for r in results["runs"]]
    assert merged["aggregates"] == results["aggregates"]
    # a run that finished under the root is scored there, not taken from the file
    here = run_benchmark(dataclasses.replace(cfg, train=False, out=str(tmp_path / "here"), merge=(str(src),)),
                         log=lambda *_: None)
    assert all("merged_from" not in r for r in here["runs"])
    # --at-steps: a merged run at another step count is left out
    short = run_benchmark(dataclasses.replace(gone, at_steps=128, out=str(tmp_path / "at")), log=lambda *_: None)
    assert short["runs"] == []
    (tmp_path / "bad.json").write_text(json.dumps({"runs": []}))
    for bad, says in ((tmp_path / "missing.json", "no results file"), (tmp_path / "bad.json", "not an rl-benchmark")):
        with pytest.raises(ValueError, match=says):
            run_benchmark(dataclasses.replace(gone, merge=(str(bad),)), log=lambda *_: None)


def test_results_schema_refuses_a_run_without_its_fields(tiny_benchmark):
    import jsonschema

    from wheelleg.train.rl_benchmark import validate

    _, results = tiny_benchmark
    for breaks in (lambda r: r["runs"][0].pop("env_steps"), lambda r: r["runs"][0].update(algo="dqn"),
                   lambda r: r["aggregates"]["ppo"]["WheelLeg-InSitu-v0"]["eval_return"].pop("ci_low")):
        bad = copy.deepcopy(results)
        breaks(bad)
        with pytest.raises(jsonschema.ValidationError):
            validate(bad)


def test_committed_results_match_the_schema():
    from wheelleg.train.rl_benchmark import validate

    path = ROOT / "docs" / "rl-benchmark" / "results.json"
    assert path.exists(), f"{path} is committed; it is missing"
    validate(json.loads(path.read_text()))


def test_iqm_interval_is_rliables():
    """iqm_ci is rliable's stratified bootstrap of the IQM, vectorised: the same point and interval."""
    import warnings

    from rliable import library as rly
    from rliable import metrics

    from wheelleg.train.rl_benchmark import iqm_ci

    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 4, 5, 7, 10):
        vals = np.sort(rng.normal(size=n) * 10.0 ** rng.uniform(-3, 2))
        np.random.seed(0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # arch's RandomState notice
            point, interval = rly.get_interval_estimates(
                {"x": vals[:, None]}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=300,
                random_state=np.random.RandomState(0))
        ours = iqm_ci(list(vals), reps=300)
        want = [point["x"][0], interval["x"][0][0], interval["x"][1][0]]
        assert [ours["iqm"], ours["ci_low"], ours["ci_high"]] == pytest.approx(want, rel=1e-12, abs=1e-15), n
        assert ours["n_seeds"] == n


def test_iqm_and_its_interval():
    from wheelleg.train.rl_benchmark import iqm_ci

    a = iqm_ci([1.0, 2.0, 3.0, 4.0, 100.0])
    assert a["iqm"] == pytest.approx(3.0) and a["n_seeds"] == 5  # the middle half: 2, 3, 4
    assert a["ci_low"] <= a["iqm"] <= a["ci_high"]
    assert iqm_ci([None, float("nan")]) == {"iqm": None, "ci_low": None, "ci_high": None, "n_seeds": 0}
    # the interval depends neither on the order the runs were found in nor on what the process drew before (before
    # the fix, the third of these calls gave another interval), and numpy's global
    # generator is left as it was
    import itertools

    state = np.random.get_state()
    orders = itertools.islice(itertools.permutations([1.864, 1.94, 1.892, 1.972, 1.84]), 6)
    found = {tuple(iqm_ci(list(p), reps=2000).values()) for p in orders}
    assert len(found) == 1
    after = np.random.get_state()
    assert state[0] == after[0] and np.array_equal(state[1], after[1]) and state[2:] == after[2:]


# --------------------------------------------------------------------------------------------------
# tune
# --------------------------------------------------------------------------------------------------
def test_two_tune_workers_join_one_study_on_a_journal_file(tmp_path):
    import optuna

    from wheelleg.train.tune import make_storage

    storage = tmp_path / "study.log"
    cmd = [sys.executable, "-m", "wheelleg", "tune", "--algo", "ppo", "--env", "WheelLeg-InSitu-v0",
           "--storage", str(storage), "--study-name", "s", "--trials", "1", "--timesteps", "128", "--n-envs", "1",
           "--eval-freq", "64", "--eval-episodes", "1", "--run-dir", str(tmp_path / "runs"), "--env-kwargs",
           "duration_s=0.5", "--hyperparams", *TINY_PPO]
    workers = [subprocess.Popen(cmd, cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True) for _ in range(2)]
    outs = [w.communicate(timeout=600)[0] for w in workers]
    assert all(w.returncode == 0 for w in workers), outs
    study = optuna.load_study(study_name="s", storage=make_storage(str(storage)))
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(done) == 2 and len({t.user_attrs["worker"] for t in done}) == 2  # one trial from each worker
    assert {t.number for t in done} == {0, 1}
    assert all(np.isfinite(t.value) for t in done)


def test_tune_refuses_a_storage_that_is_neither_a_journal_nor_a_url():
    from wheelleg.train.tune import make_storage

    with pytest.raises(ValueError, match="neither a journal file"):
        make_storage("study.db")


# --------------------------------------------------------------------------------------------------
# learning
# --------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_ppo_from_scratch_improves_its_eval_return_in_situ(tmp_path):
    """The shipped in-situ YAML from scratch, seed 0, for the committed benchmark's 102,400 steps
    (docs/rl-benchmark/ppo-insitu-102k, eval every 10,240 steps on 4 episodes; ~4 min here): the deterministic
    eval return rises. Not at 40k steps: the curve is not monotonic there (measured, eval every 8,192 steps:
    -274, -244, -242, -76, -259; the committed seed 0: -266 ... -87, -231 at 41k / 51k), so a 40k test compared
    noise. Measured over 102k: -267.5 first, 55 / 85 / 201 for the last three (committed seed 0: -266, 21 / 46 /
    178)."""
    rc = main(["train", "--algo", "ppo", "--env", "WheelLeg-InSitu-v0", "--timesteps", "102400", "--run-dir",
               str(tmp_path), "--run-name", "r", "--no-progress", "--eval-freq", "10240", "--eval-episodes", "4",
               "--checkpoint-freq", "1000000", "--torch-threads", "1", "--seed", "0"])
    assert rc == 0
    data = np.load(tmp_path / "r" / "eval" / "evaluations.npz")
    returns = data["results"].mean(axis=1)
    assert len(returns) == 10, returns
    assert returns[-1] > returns[0] + 300.0 and returns[-1] > 100.0, returns
    assert returns[-3:].mean() > returns[0] + 200.0, returns  # a rise that holds, not one lucky evaluation


def test_rl_speed_profiles_the_shipped_course_yaml(tmp_path):
    """``wheelleg rl-speed`` builds training's workers (the mix workers see the course's preview) and its schedules
    (the course YAML's ``lin_3e-4``): it once failed on both."""
    out = tmp_path / "speed.json"
    assert main(["rl-speed", "--algo", "ppo", "--env", "WheelLeg-Course-v0", "--steps", "256", "--variant",
                 "--n-envs", "1", "--hyperparams", "n_steps=128", "batch_size=128", "n_epochs=1", "--json",
                 str(out)]) == 0
    (variant,) = json.loads(out.read_text())["variants"]
    assert variant["env_steps"] >= 256 and variant["steps_per_s"] > 0 and variant["n_envs_total"] > 1
