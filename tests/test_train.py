"""Training through the CLI, reload, normalisation at evaluation, determinism, ONNX parity."""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import wheelleg_env  # noqa: F401
from wheelleg.train.export import export_onnx, parity
from wheelleg.learned.policy import OnnxPolicy, SB3Policy, load_policy
from policy_checks import final_attitude_in_situ, random_course_observations
from wheelleg.cli import main

SMOKE = {
    "ppo": ["n_steps=256", "batch_size=128", "n_epochs=2"],
    "sac": ["learning_starts=200", "batch_size=64", "buffer_size=5000"],
    "td3": ["learning_starts=200", "batch_size=64", "buffer_size=5000"],
    "tqc": ["learning_starts=200", "batch_size=64", "buffer_size=5000"],
}


def _train(tmp_path: Path, algo: str, timesteps: int, seed: int = 0, sub: str = "") -> Path:
    run_root = tmp_path / (sub or algo)
    rc = main(["train", "--algo", algo, "--env", "WheelLeg-InSitu-v0", "--n-envs", "1", "--no-mix",
               "--timesteps", str(timesteps), "--seed", str(seed), "--run-dir", str(run_root), "--no-progress",
               "--eval-freq", "100000", "--checkpoint-freq", "100000", "--env-kwargs", "duration_s=2.0",
               "--hyperparams", *SMOKE[algo]])
    assert rc == 0
    (run_dir,) = run_root.iterdir()
    return run_dir


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    return _train(tmp_path_factory.mktemp("ppo"), "ppo", 1024)


def test_ppo_run_dir_contents(ppo_run):
    for name in ("model.zip", "vecnormalize.pkl", "config.json", "command.txt", "train_stats.json"):
        assert (ppo_run / name).exists(), name
    assert ppo_run.name.startswith("WheelLeg-InSitu-v0__ppo__0__")
    assert "wheelleg train --algo ppo" in (ppo_run / "command.txt").read_text()
    cfg = json.loads((ppo_run / "config.json").read_text())
    assert {"hyperparams", "envs", "versions", "timesteps"} <= set(cfg)
    stats = json.loads((ppo_run / "train_stats.json").read_text())
    assert stats["timesteps"] >= 1024 and stats["steps_per_s"] > 0
    progress = (ppo_run / "logs" / "progress.csv").read_text().splitlines()
    assert "time/total_timesteps" in progress[0] and len(progress) >= 2  # SB3's log, in the run dir


@pytest.mark.parametrize("algo", ["sac", "td3", "tqc"])
def test_off_policy_smoke_training_reloads_and_evaluates(tmp_path, algo):
    run = _train(tmp_path, algo, 400)
    policy = load_policy(run / "model.zip", allow_pickle=True)
    env = gym.make("WheelLeg-InSitu-v0", case="table3-2", duration_s=1.0)
    obs, _ = env.reset(seed=0)
    for _ in range(10):
        action, _ = policy.predict(obs)
        assert action.shape == (4,) and np.all(np.abs(action) <= 1)
        obs, *_ = env.step(action)


def test_save_load_gives_allclose_actions(ppo_run, tmp_path):
    from stable_baselines3 import PPO

    model = PPO.load(ppo_run / "model.zip", device="cpu")
    model.save(tmp_path / "again.zip")
    again = PPO.load(tmp_path / "again.zip", device="cpu")
    obs = np.random.default_rng(0).normal(size=(100, 30)).astype(np.float32)
    np.testing.assert_allclose(model.predict(obs, deterministic=True)[0], again.predict(obs, deterministic=True)[0])


def test_vecnormalize_statistics_are_applied_at_evaluation(ppo_run):
    policy = SB3Policy(ppo_run / "model.zip")
    assert policy.obs_rms is not None
    obs = np.random.default_rng(1).normal(size=(5, 30)).astype(np.float32) + 3.0
    normed = policy.normalize(obs)
    expected = np.clip((obs - policy.obs_rms.mean) / np.sqrt(policy.obs_rms.var + policy.epsilon), -10, 10)
    np.testing.assert_allclose(normed, expected, rtol=1e-6)
    raw = policy.model.predict(obs, deterministic=True)[0]
    with_norm = policy.predict(obs)[0]
    assert not np.allclose(raw, with_norm)  # the statistics change what the policy does


def test_fixed_seed_gives_the_same_first_rewards(tmp_path):
    a = _train(tmp_path, "ppo", 1024, seed=3, sub="a")
    b = _train(tmp_path, "ppo", 1024, seed=3, sub="b")
    ra, rb = np.load(a / "first_rewards.npy"), np.load(b / "first_rewards.npy")
    assert ra.shape == (1000,)
    np.testing.assert_array_equal(ra, rb)


def test_onnx_export_parity(ppo_run, tmp_path):
    onnx_path = export_onnx(ppo_run / "model.zip", tmp_path / "p.onnx")
    env = gym.make("WheelLeg-InSitu-v0", case="random")
    obs_list = []
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    while len(obs_list) < 1000:
        obs_list.append(obs)
        obs, _, te, tr, _ = env.step(rng.uniform(-1, 1, 4))
        if te or tr:
            obs, _ = env.reset()
    assert parity(ppo_run / "model.zip", onnx_path, np.asarray(obs_list, dtype=np.float32)) <= 1e-5
    assert OnnxPolicy(onnx_path).predict(obs_list[0])[0].shape == (4,)


def test_pickle_needs_an_explicit_flag(ppo_run):
    with pytest.raises(ValueError, match="pickle"):
        load_policy(ppo_run / "model.zip")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_policy(ppo_run / "missing.onnx")


def test_unknown_algorithm_is_a_clear_error(capsys):
    assert main(["train", "--algo", "a2c"]) == 2
    assert "allowed" in capsys.readouterr().err


COMMITTED = Path(__file__).resolve().parents[1] / "policies" / "ppo-dagger-exact"


@pytest.mark.parametrize("case", ["table3-1", "table3-4"])
def test_committed_policy_loads_and_levels_in_situ(case):
    terminated, pitch, roll = final_attitude_in_situ(load_policy(COMMITTED / "model.onnx"), case)
    assert not terminated and abs(pitch) <= 0.2 and abs(roll) <= 0.2


def test_committed_policy_onnx_matches_its_sb3_zip():
    observations = random_course_observations(1000, domain_randomization=True)
    assert parity(COMMITTED / "model.zip", COMMITTED / "model.onnx", observations) <= 1e-5
    # one stream, step by step: observation filters (if the policy has them) carry their state in both
    sb3, onx = SB3Policy(COMMITTED / "model.zip"), OnnxPolicy(COMMITTED / "model.onnx")
    assert sb3.filter_spec == onx.filter_spec
    worst = max(float(np.abs(sb3.predict(o)[0] - onx.predict(o)[0]).max()) for o in observations)
    assert worst <= 1e-5
    assert (COMMITTED / "MODEL_CARD.md").exists()
    assert (COMMITTED / "model.onnx").stat().st_size < 5 * 2**20


def test_mirror_observation_is_an_involution_that_swaps_legs():
    from wheelleg_env.sensors import OBS_LAYOUT, mirror_action, mirror_observation

    rng = np.random.default_rng(0)
    obs = rng.normal(size=(5, OBS_LAYOUT.size))
    m = mirror_observation(obs)
    np.testing.assert_array_equal(mirror_observation(m), obs)
    get = OBS_LAYOUT.get
    np.testing.assert_array_equal(get(m, "roll"), -get(obs, "roll"))
    np.testing.assert_array_equal(get(m, "pitch"), get(obs, "pitch"))
    np.testing.assert_array_equal(get(m, "cylinder_length"), get(obs, "cylinder_length")[:, [1, 0, 3, 2]])
    np.testing.assert_array_equal(mirror_action(np.array([1.0, 2.0, 3.0, 4.0])), [2.0, 1.0, 4.0, 3.0])
    preview = rng.normal(size=OBS_LAYOUT.size + 12)
    mp = mirror_observation(preview)
    np.testing.assert_array_equal(mp[OBS_LAYOUT.size :].reshape(4, 3), preview[OBS_LAYOUT.size :].reshape(4, 3)[[1, 0, 3, 2]])
    with pytest.raises(ValueError, match="known are 30 or 42"):
        mirror_observation(np.zeros(31))


def test_mirror_augmentation_labels_are_the_experts_own():
    """The augmentation's premise: on the mirror image of every state it visits, the expert commands the mirror
    image of its action (so a mirrored sample carries the label the expert would give it)."""
    from wheelleg.baselines import make_controller
    from wheelleg_env.sensors import mirror_action, mirror_observation

    env = gym.make("WheelLeg-Course-v0", terrain="paper-diagonal", max_episode_s=20.0)
    obs, _ = env.reset(seed=0)
    expert, twin = (make_controller("exact", env.unwrapped.robot) for _ in range(2))
    done, worst, steps = False, 0.0, 0
    while not done:
        action, _ = expert.predict(obs, deterministic=True)
        mirrored, _ = twin.predict(mirror_observation(obs), deterministic=True)
        worst = max(worst, float(np.abs(mirrored - mirror_action(action)).max()))
        obs, _, terminated, truncated, _ = env.step(action)
        done, steps = terminated or truncated, steps + 1
    assert steps > 500 and worst < 1e-9


def test_dagger_imitation_smoke(tmp_path):
    run_root = tmp_path / "dagger"
    rc = main(["train", "--algo", "ppo", "--env", "WheelLeg-InSitu-v0", "--n-envs", "1", "--no-mix",
               "--timesteps", "0", "--seed", "0", "--run-dir", str(run_root), "--no-progress",
               "--env-kwargs", "duration_s=2.0", "--imitate", "exact", "--imitation-rounds", "1",
               "--imitation-steps", "300", "--imitation-fit-steps", "100", "--imitation-final-fit-steps", "300",
               "--imitation-expert-params", "tilt_feedforward_tau_s=None",
               "--hyperparams", *SMOKE["ppo"]])
    assert rc == 0
    (run_dir,) = run_root.iterdir()
    record = json.loads((run_dir / "imitation.json").read_text())
    rounds = record["rounds"]
    assert [r["samples"] for r in rounds] == [600, 1200]  # 300 env steps a round, each also mirrored
    assert record["env_steps"] == 600 and record["expert_params"] == {"tilt_feedforward_tau_s": None}
    assert json.loads((run_dir / "train_stats.json").read_text())["env_steps_total"] == 600
    assert rounds[-1]["mse"] < 0.05  # the refit follows the expert
    policy = load_policy(run_dir / "model.zip", allow_pickle=True)
    env = gym.make("WheelLeg-InSitu-v0", duration_s=2.0)
    obs, _ = env.reset(seed=0)
    action, _ = policy.predict(obs, deterministic=True)
    assert action.shape == (4,) and np.all(np.abs(action) <= 1.0)


def test_dagger_final_fits_are_candidates_and_the_model_keeps_the_first(tmp_path):
    def run(root, *extra):
        rc = main(["train", "--algo", "ppo", "--env", "WheelLeg-InSitu-v0", "--n-envs", "1", "--no-mix",
                   "--timesteps", "0", "--seed", "3", "--run-dir", str(root), "--no-progress",
                   "--env-kwargs", "duration_s=1.0", "--imitate", "exact", "--imitation-rounds", "1",
                   "--imitation-steps", "200", "--imitation-fit-steps", "50", "--imitation-final-fit-steps", "100",
                   "--obs-history", "0.2", *extra, "--hyperparams", *SMOKE["ppo"]])
        assert rc == 0
        (run_dir,) = root.iterdir()
        return run_dir

    single = run(tmp_path / "single")
    many = run(tmp_path / "many", "--imitation-final-fits", "2")
    assert not (single / "candidates").exists()
    fits = json.loads((many / "imitation.json").read_text())["rounds"][-1]["final_fits"]
    assert [f["fit"] for f in fits] == [0, 1] and all(f["mse"] < 0.1 for f in fits)
    env = gym.make("WheelLeg-InSitu-v0", duration_s=1.0)
    obs, _ = env.reset(seed=1)
    act = {name: load_policy(path, allow_pickle=True).predict(obs, deterministic=True)[0]
           for name, path in [("single", single / "model.zip"), ("model", many / "model.zip"),
                              *((f"fit-{j}", many / "candidates" / f"fit-{j}" / "model.zip") for j in range(2))]}
    # fit 0 is the fit a single final fit makes, and the run's model; the others differ by minibatch order
    np.testing.assert_allclose(act["model"], act["fit-0"], atol=1e-6)
    np.testing.assert_allclose(act["single"], act["fit-0"], atol=1e-5)
    assert np.abs(act["fit-1"] - act["fit-0"]).max() > 1e-6
    onnx = load_policy(many / "candidates" / "fit-1" / "model.onnx")
    np.testing.assert_allclose(onnx.predict(obs, deterministic=True)[0], act["fit-1"], atol=1e-5)


def test_imitation_refuses_bad_final_fits():
    from wheelleg.train.imitation import ImitationConfig, pretrain

    with pytest.raises(ValueError, match="final_fits must be an integer >= 1; got 0"):
        pretrain(None, None, ImitationConfig(final_fits=0))


def _mirror_policy(obs_dim: int = 30):
    from wheelleg.train.symmetric import MirrorActorCriticPolicy

    space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    return MirrorActorCriticPolicy(space, act, lambda _: 1e-3, net_arch=dict(pi=[32, 32], vf=[16]))


@pytest.mark.parametrize("obs_dim", [30, 42])
def test_mirror_policy_is_exactly_equivariant(obs_dim):
    import torch as th

    from wheelleg_env.sensors import mirror_action, mirror_observation

    policy = _mirror_policy(obs_dim)
    with th.no_grad():
        for p in policy.parameters():  # break any accidental symmetry of the initialisation
            p.add_(0.3 * th.randn_like(p))
    obs = np.random.default_rng(0).normal(size=(256, obs_dim)).astype(np.float32)
    m_obs = mirror_observation(obs)
    with th.no_grad():
        # SB3's distributions are updated in place: read each before the next call
        actions = th.as_tensor(np.random.default_rng(1).uniform(-1, 1, (256, 4)).astype(np.float32))
        d = policy.get_distribution(th.as_tensor(obs))
        mean, lp = d.distribution.mean.numpy().copy(), d.log_prob(actions).numpy()
        dm = policy.get_distribution(th.as_tensor(m_obs))
        m_mean, lpm = dm.distribution.mean.numpy().copy(), dm.log_prob(th.as_tensor(mirror_action(actions.numpy()))).numpy()
        values = policy.predict_values(th.as_tensor(obs)).numpy()
        m_values = policy.predict_values(th.as_tensor(m_obs)).numpy()
    np.testing.assert_array_equal(m_mean, mirror_action(mean))
    np.testing.assert_array_equal(m_values, values)
    np.testing.assert_allclose(lpm, lp, rtol=1e-6)
    assert np.abs(mean - mirror_action(mean)).max() > 1e-3  # equivariant, not constant-symmetric
    # a mirror-symmetric state (roll 0, left = right) gets a symmetric action
    sym = 0.5 * (obs + m_obs)
    with th.no_grad():
        a = policy.get_distribution(th.as_tensor(sym)).distribution.mean.numpy()
    np.testing.assert_array_equal(a, mirror_action(a))


@pytest.mark.parametrize("obs_dim", [90, 126])
def test_mirror_policy_ignores_the_fields_it_is_told_to(tmp_path, obs_dim):
    """``ignore_fields`` hides whole fields, filtered copies included, from the networks; the rest still counts,
    the symmetry stays exact, the setting survives save/load, and unknown fields are refused."""
    import torch as th
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from wheelleg.train.symmetric import MirrorActorCriticPolicy
    from wheelleg_env.sensors import OBS_LAYOUT, mirror_action, mirror_observation

    space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    fields = ("cylinder_speed", "roll_rate")
    policy = MirrorActorCriticPolicy(space, act, lambda _: 1e-3, net_arch=dict(pi=[32, 32], vf=[16]),
                                     ignore_fields=fields)
    base = obs_dim // 3
    obs = np.random.default_rng(0).normal(size=(64, obs_dim)).astype(np.float32)

    def mean(x):
        with th.no_grad():
            return policy.get_distribution(th.as_tensor(x)).distribution.mean.numpy().copy()

    poked = obs.copy()
    for start in range(0, obs_dim, base):
        for name in fields:
            sl = OBS_LAYOUT.slices[name]
            poked[:, start + sl.start: start + sl.stop] += 5.0
    np.testing.assert_array_equal(mean(poked), mean(obs))
    other = obs.copy()
    other[:, base + OBS_LAYOUT.slices["wheel_force"].start] += 5.0  # a field it reads, in a filtered copy
    assert np.abs(mean(other) - mean(obs)).max() > 1e-4
    np.testing.assert_array_equal(mean(mirror_observation(obs)), mirror_action(mean(obs)))
    with pytest.raises(ValueError, match="ignore_fields must be a tuple of observation fields"):
        MirrorActorCriticPolicy(space, act, lambda _: 1e-3, ignore_fields=("cylinder_sped",))
    with pytest.raises(ValueError, match="ignore_fields must be a tuple"):
        MirrorActorCriticPolicy(space, act, lambda _: 1e-3, ignore_fields="roll_rate")
    if obs_dim == 90:  # through an SB3 save and load
        env = make_vec_env(lambda: gym.make("WheelLeg-InSitu-v0", duration_s=1.0), n_envs=1)
        model = PPO(MirrorActorCriticPolicy, env, n_steps=64, batch_size=64,
                    policy_kwargs=dict(net_arch=dict(pi=[16], vf=[16]), ignore_fields=fields))
        model.save(tmp_path / "m.zip")
        assert PPO.load(tmp_path / "m.zip", device="cpu").policy.ignore_fields == fields


@pytest.mark.parametrize("mode", ["preview", "symmetric-state"])
def test_mirror_policy_antisymmetric_part_reads_only_the_preview(tmp_path, mode):
    """``antisymmetric_input``: the policy stays exactly equivariant, and on a mirror-symmetric preview (a course
    level across) its roll and twist command is exactly zero however asymmetric the robot's own values are; an
    asymmetric preview still moves it, and the symmetric part still reads the robot. Without a preview it is
    refused, as is an unknown mode."""
    import torch as th
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from wheelleg.train.symmetric import MirrorActorCriticPolicy
    from wheelleg_env.sensors import OBS_LAYOUT, mirror_action, mirror_observation

    preview = 4 * 5
    size = 2 * OBS_LAYOUT.size + preview
    space = gym.spaces.Box(-np.inf, np.inf, (size,), np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    policy = MirrorActorCriticPolicy(space, act, lambda _: 1e-3, net_arch=dict(pi=[32, 32], vf=[16]),
                                     preview_size=preview, antisymmetric_input=mode)
    with th.no_grad():
        for p in policy.parameters():
            p.add_(0.3 * th.randn_like(p))

    def mean(x):
        with th.no_grad():
            return policy.get_distribution(th.as_tensor(x, dtype=th.float32)).distribution.mean.numpy().copy()

    def anti(a):
        return 0.5 * (a - mirror_action(a))

    rng = np.random.default_rng(0)
    obs = rng.normal(size=(64, size)).astype(np.float32)
    m_obs = mirror_observation(obs, preview_size=preview)
    np.testing.assert_array_equal(mean(m_obs), mirror_action(mean(obs)))
    assert np.abs(anti(mean(obs))).max() > 1e-3  # an asymmetric preview moves roll and twist
    level = obs.copy()  # the preview mirror-symmetric, the robot's values not
    level[:, -preview:] = 0.5 * (obs + m_obs)[:, -preview:]
    np.testing.assert_array_equal(anti(mean(level)), 0.0)
    poked = level.copy()
    poked[:, OBS_LAYOUT.slices["roll"]] += 3.0  # the robot's roll: no roll command from it...
    np.testing.assert_array_equal(anti(mean(poked)), 0.0)
    bent = level.copy()
    bent[:, OBS_LAYOUT.slices["pitch"]] += 3.0  # ...while the symmetric part reads the robot
    assert np.abs(mean(bent) - mean(level)).max() > 1e-4
    with pytest.raises(ValueError, match="antisymmetric_input must be one of"):
        MirrorActorCriticPolicy(space, act, lambda _: 1e-3, preview_size=preview, antisymmetric_input="roll")
    flat = gym.spaces.Box(-np.inf, np.inf, (OBS_LAYOUT.size,), np.float32)
    with pytest.raises(ValueError, match="preview_size 0"):
        MirrorActorCriticPolicy(flat, act, lambda _: 1e-3, antisymmetric_input=mode)
    if mode == "preview":  # through an SB3 save and load
        env = make_vec_env(lambda: gym.make("WheelLeg-InSitu-v0", duration_s=1.0, terrain_preview=True), n_envs=1)
        n_preview = env.observation_space.shape[0] - OBS_LAYOUT.size
        model = PPO(MirrorActorCriticPolicy, env, n_steps=64, batch_size=64,
                    policy_kwargs=dict(net_arch=dict(pi=[16], vf=[16]), preview_size=n_preview,
                                       antisymmetric_input=mode))
        model.save(tmp_path / "m.zip")
        assert PPO.load(tmp_path / "m.zip", device="cpu").policy.antisymmetric_input == mode


def test_symmetrised_statistics_commute_with_the_mirror():
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    from wheelleg.train.symmetric import symmetrise_rms
    from wheelleg_env.sensors import mirror_observation

    rng = np.random.default_rng(2)
    data = rng.normal(rng.normal(size=30), rng.uniform(0.1, 3, 30), size=(5000, 30))
    rms = RunningMeanStd(shape=(30,))
    rms.update(data)
    symmetrise_rms(rms)
    both = np.concatenate([data, mirror_observation(data)])
    np.testing.assert_allclose(rms.mean, both.mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(rms.var, both.var(axis=0), rtol=1e-6)  # RunningMeanStd starts at count 1e-4

    def norm(o):
        return (o - rms.mean) / np.sqrt(rms.var + 1e-8)

    o = rng.normal(size=(100, 30))
    np.testing.assert_array_equal(norm(mirror_observation(o)), mirror_observation(norm(o)))


def _exported_mirror_policy(run_dir, tmp_path, policy_class: str):
    """The run's zip reloads as ``policy_class``; its ONNX export is equivariant on raw observations (and not
    trivially symmetric) and matches SB3's predict. Returns the SB3 policy and the observations it was read on."""
    from wheelleg_env.sensors import mirror_action, mirror_observation

    sb3 = SB3Policy(run_dir / "model.zip")
    assert type(sb3.model.policy).__name__ == policy_class
    onnx_path = export_onnx(run_dir / "model.zip", tmp_path / "m.onnx")
    obs = np.random.default_rng(3).normal(size=(500, 30)).astype(np.float32) * 0.1
    obs[:, 4:8] += 0.5  # cylinder lengths about mid-stroke
    onx = OnnxPolicy(onnx_path)
    a, _ = onx.predict(obs)
    am, _ = onx.predict(mirror_observation(obs))
    np.testing.assert_allclose(am, mirror_action(a), atol=1e-6)
    assert np.abs(a - mirror_action(a)).max() > 1e-4
    assert parity(run_dir / "model.zip", onnx_path, obs) < 1e-5
    return sb3, obs


def test_mirror_policy_dagger_saves_loads_and_exports_symmetric(tmp_path):
    """Through the CLI: DAgger into MirrorMlpPolicy; the zip reloads with its class, the saved statistics are
    symmetric, and the ONNX export is equivariant on raw observations and matches SB3's predict."""
    from wheelleg_env.sensors import mirror_action, mirror_observation

    run_root = tmp_path / "mirror"
    rc = main(["train", "--algo", "ppo", "--env", "WheelLeg-InSitu-v0", "--n-envs", "1", "--no-mix",
               "--timesteps", "256", "--seed", "0", "--run-dir", str(run_root), "--no-progress",
               "--eval-freq", "100000", "--checkpoint-freq", "100000",
               "--env-kwargs", "duration_s=2.0", "--imitate", "exact", "--imitation-rounds", "1",
               "--imitation-steps", "200", "--imitation-fit-steps", "50", "--imitation-final-fit-steps", "100",
               "--hyperparams", *SMOKE["ppo"], "policy=MirrorMlpPolicy"])
    assert rc == 0
    (run_dir,) = run_root.iterdir()
    assert json.loads((run_dir / "config.json").read_text())["policy"] == "MirrorMlpPolicy"
    sb3, obs = _exported_mirror_policy(run_dir, tmp_path, "MirrorActorCriticPolicy")
    b, _ = sb3.predict(obs)
    bm, _ = sb3.predict(mirror_observation(obs))
    np.testing.assert_allclose(bm, mirror_action(b), atol=1e-6)


def test_mirror_policy_resolves_per_algorithm_and_refuses_the_wrong_ones():
    from wheelleg.train.symmetric import MIRROR_POLICIES
    from wheelleg.train.train import resolve_policy

    for algo, cls in MIRROR_POLICIES.items():
        assert resolve_policy("MirrorMlpPolicy", algo) is cls
        assert resolve_policy(f"wheelleg.train.symmetric.{cls.__name__}", algo) is cls
    with pytest.raises(ValueError, match="is ppo's, not sac's: use wheelleg.train.symmetric.MirrorSACPolicy"):
        resolve_policy("wheelleg.train.symmetric.MirrorActorCriticPolicy", "sac")
    with pytest.raises(ValueError, match="no a2c version"):
        resolve_policy("MirrorMlpPolicy", "a2c")
    with pytest.raises(ValueError, match="allowed"):
        resolve_policy("MirrorCnnPolicy", "ppo")
    assert resolve_policy("MlpPolicy", "sac") == "MlpPolicy"


@pytest.mark.parametrize("algo", ["sac", "td3", "tqc"])
def test_off_policy_mirror_actor_is_exactly_equivariant(algo):
    """SAC's, TD3's and TQC's actors symmetrised as PPO's: the deterministic action, and (SAC, TQC) the sampled
    distribution's mean and log-std, of a mirrored state are the mirrored ones, bit for bit; the preview is permuted
    by wheel; use_sde is refused."""
    import torch as th

    from wheelleg.train.symmetric import MIRROR_POLICIES
    from wheelleg_env.sensors import mirror_action, mirror_observation

    n_obs = 30 + 36
    space = gym.spaces.Box(-np.inf, np.inf, (n_obs,), np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    policy = MIRROR_POLICIES[algo](space, act, lambda _: 1e-3, net_arch=[32, 32], preview_size=36)
    with th.no_grad():
        for p in policy.parameters():
            p.add_(0.3 * th.randn_like(p))
    obs = np.random.default_rng(0).normal(size=(128, n_obs)).astype(np.float32)
    m_obs = mirror_observation(obs, preview_size=36)
    kw = {} if algo == "td3" else {"deterministic": True}
    with th.no_grad():
        a = policy.actor(th.as_tensor(obs), **kw).numpy()
        am = policy.actor(th.as_tensor(m_obs), **kw).numpy()
    np.testing.assert_array_equal(am, mirror_action(a))
    assert np.abs(a - mirror_action(a)).max() > 1e-3  # equivariant, not constant-symmetric
    if algo != "td3":
        with th.no_grad():
            mean, log_std, _ = policy.actor.get_action_dist_params(th.as_tensor(obs))
            m_mean, m_log_std, _ = policy.actor.get_action_dist_params(th.as_tensor(m_obs))
        np.testing.assert_array_equal(m_mean.numpy(), mirror_action(mean.numpy()))
        np.testing.assert_array_equal(m_log_std.numpy(), mirror_action(log_std.numpy()))
        with pytest.raises(ValueError, match="use_sde=False"):
            MIRROR_POLICIES[algo](space, act, lambda _: 1e-3, net_arch=[8], use_sde=True)
    assert policy.actor.preview_size == policy.preview_size == 36


def test_off_policy_mirror_policy_trains_saves_and_exports_symmetric(tmp_path):
    """Through the CLI: SAC with MirrorMlpPolicy; the zip reloads with its class, and the ONNX export is
    equivariant on raw observations and matches SB3's predict (in situ: the plain action, no filters)."""
    run_root = tmp_path / "mirror-sac"
    rc = main(["train", "--algo", "sac", "--env", "WheelLeg-InSitu-v0", "--n-envs", "1", "--timesteps", "300",
               "--seed", "0", "--run-dir", str(run_root), "--no-progress", "--eval-freq", "100000",
               "--checkpoint-freq", "100000", "--env-kwargs", "duration_s=2.0",
               "--hyperparams", *SMOKE["sac"], "policy=MirrorMlpPolicy"])
    assert rc == 0
    (run_dir,) = run_root.iterdir()
    _exported_mirror_policy(run_dir, tmp_path, "MirrorSACPolicy")


def test_observation_filter_is_an_exponential_average_restarted_per_episode():
    from wheelleg.learned.history import FilterSpec, ObservationFilter

    spec = FilterSpec((0.2, 0.5), 0.02)
    f = ObservationFilter(spec, 30, 2)
    o = np.random.default_rng(4).normal(size=(50, 2, 30))
    feats = [f(o[k]) for k in range(50)]
    np.testing.assert_allclose(feats[0][:, 30:60], o[0], rtol=1e-6)  # starts at the first observation
    z = o[0].copy()
    for k in range(1, 50):
        z += (0.02 / 0.22) * (o[k] - z)
    np.testing.assert_allclose(feats[-1][:, 30:60], z, rtol=1e-5, atol=1e-6)
    assert feats[-1].shape == (2, 90) and f.size == 90
    f.reset([1])
    out = f(o[0])
    np.testing.assert_allclose(out[1, 60:], o[0, 1], rtol=1e-6)  # stream 1 restarted
    assert not np.allclose(out[0, 60:], o[0, 0])
    # peek: the features one more observation would give on one stream (a terminal observation), state kept
    nxt = np.random.default_rng(6).normal(size=(2, 30))
    peeked = f.peek(nxt[1], 1)
    np.testing.assert_array_equal(f(nxt)[1], peeked)
    with pytest.raises(ValueError, match="> 0"):
        FilterSpec((0.0,), 0.02)


def test_history_policy_trains_exports_and_runs_with_its_filters(tmp_path):
    """--obs-history through the CLI: the model sees 90 values, the filter spec travels beside the zip and
    inside the ONNX, both loaders run the filters on 30-value observations, parity holds, and the symmetric
    policy stays equivariant on whole mirrored episodes (the filters commute with the mirror)."""
    from wheelleg.learned.history import FILTER_FILE, FilterSpec
    from wheelleg_env.sensors import mirror_action, mirror_observation

    run_root = tmp_path / "hist"
    rc = main(["train", "--algo", "ppo", "--env", "WheelLeg-InSitu-v0", "--n-envs", "1", "--no-mix",
               "--timesteps", "256", "--seed", "0", "--run-dir", str(run_root), "--no-progress",
               "--eval-freq", "100000", "--checkpoint-freq", "100000", "--obs-history", "0.2", "0.5",
               "--env-kwargs", "duration_s=2.0", "--imitate", "exact", "--imitation-rounds", "1",
               "--imitation-steps", "200", "--imitation-fit-steps", "50", "--imitation-final-fit-steps", "100",
               "--hyperparams", *SMOKE["ppo"]])
    assert rc == 0
    (run_dir,) = run_root.iterdir()
    assert FilterSpec.beside(run_dir / "model.zip") == FilterSpec((0.2, 0.5), 0.02)
    assert (run_dir / "best" / FILTER_FILE).exists()
    sb3 = SB3Policy(run_dir / "model.zip")
    assert sb3.model.observation_space.shape == (90,)
    onnx_path = export_onnx(run_dir / "model.zip", tmp_path / "h.onnx")
    onx = OnnxPolicy(onnx_path)
    assert onx.filter_spec == sb3.filter_spec
    env = gym.make("WheelLeg-InSitu-v0", case="table3-2", duration_s=1.0)
    obs, _ = env.reset(seed=0)
    episode = [obs]
    for _ in range(30):
        a, _ = onx.predict(obs)
        b, _ = sb3.predict(obs)
        np.testing.assert_allclose(a, b, atol=1e-5)
        obs, *_ = env.step(a)
        episode.append(obs)
    onx.reset()
    sb3.reset()
    first, _ = onx.predict(episode[0])
    onx.reset()
    np.testing.assert_array_equal(onx.predict(episode[0])[0], first)  # reset restarts the filters
    seq = np.stack(episode)[:, None, :]
    onx.reset()
    plain = [onx.predict(o)[0] for o in seq]
    onx.reset()
    mirrored = [onx.predict(mirror_observation(o))[0] for o in seq]
    np.testing.assert_allclose(np.concatenate(mirrored), mirror_action(np.concatenate(plain)), atol=1e-6)
    assert parity(run_dir / "model.zip", onnx_path, np.stack(episode)) < 1e-5
    from wheelleg.train.model_card import package_policy

    out = package_policy(run_dir, "hist", root=tmp_path / "policies")
    assert (out / FILTER_FILE).exists() and OnnxPolicy(out / "model.onnx").filter_spec == sb3.filter_spec
    assert '"taus_s": [0.2, 0.5]' in (out / "MODEL_CARD.md").read_text()


def test_imitation_error_terms():
    import torch as th

    from wheelleg.train.imitation import imitation_error, imitation_squared_error

    label = th.tensor([[1.0, -1.0, 0.5, 0.0]])
    mean = th.tensor([[1.3, -0.8, 0.7, -0.1]])
    # overshooting a limit the label sits at costs nothing; undershooting it and every other error count
    np.testing.assert_allclose(imitation_error(mean, label).numpy(), [[0.0, 0.2, 0.2, -0.1]], atol=1e-6)
    np.testing.assert_allclose(imitation_error(mean, label, bound_loss=False).numpy(), [[0.3, 0.2, 0.2, -0.1]],
                               atol=1e-6)
    e = th.tensor(np.random.default_rng(5).normal(size=(64, 4)), dtype=th.float32)
    zero = th.zeros_like(e)
    plain = imitation_squared_error(e, zero, False, 1.0)
    np.testing.assert_allclose(plain.numpy(), (e**2).numpy())
    w = imitation_squared_error(e, zero, False, 10.0)
    sym, anti = 0.5 * (e + e[:, [1, 0, 3, 2]]), 0.5 * (e - e[:, [1, 0, 3, 2]])
    np.testing.assert_allclose(w.sum().item(), ((sym**2).sum() + 10 * (anti**2).sum()).item(), rtol=1e-5)
    np.testing.assert_allclose(plain.sum().item(), ((sym**2).sum() + (anti**2).sum()).item(), rtol=1e-5)
    # the roll mode (right legs against left) weighted apart from the twist mode (the diagonals)
    modes = {name: th.tensor(v, dtype=th.float32) / 2 for name, v in
             {"heave": [1, 1, 1, 1], "pitch": [1, 1, -1, -1], "roll": [1, -1, -1, 1], "twist": [1, -1, 1, -1]}.items()}
    rw = imitation_squared_error(e, zero, False, 10.0, roll_weight=50.0)
    want = (e @ modes["heave"]) ** 2 + (e @ modes["pitch"]) ** 2 + 10 * (e @ modes["twist"]) ** 2 \
        + 50 * (e @ modes["roll"]) ** 2
    np.testing.assert_allclose(rw.sum(dim=1).numpy(), want.numpy(), rtol=1e-5)
    # None (the default) and a roll weight equal to the antisymmetric weight are the same loss
    np.testing.assert_allclose(imitation_squared_error(e, zero, False, 10.0, roll_weight=10.0).numpy(), w.numpy())


def test_history_policy_refuses_another_control_period(tmp_path):
    import dataclasses

    from wheelleg.learned.history import FILTER_FILE, FilterSpec
    from wheelleg.learned.policy import PolicyLoadError, _check_period
    from wheelleg_env.geometry import GEOMETRY
    from wheelleg_env.robot import RobotSpec

    class _P:
        path = tmp_path / "m.onnx"
        filter_spec = FilterSpec((0.2,), 0.02)

    assert _check_period(_P(), RobotSpec()) is not None
    with pytest.raises(PolicyLoadError, match="20 ms control period; this robot runs at 10 ms"):
        _check_period(_P(), RobotSpec(geometry=GEOMETRY.replace(control_period_s=0.01)))
    (tmp_path / FILTER_FILE).write_text("{not json")
    with pytest.raises(ValueError, match="taus_s"):
        FilterSpec.beside(tmp_path / "model.zip")


@pytest.mark.parametrize("field, value", [("saturated_weight", 0.0), ("antisymmetric_weight", -1.0),
                                          ("roll_weight", float("nan")), ("roll_weight", 0.0),
                                          ("pair_weight", float("inf"))])
def test_imitation_refuses_bad_loss_weights(field, value):
    from wheelleg.train.imitation import ImitationConfig, pretrain

    with pytest.raises(ValueError, match=f"{field} must be a finite number > 0"):
        pretrain(None, None, ImitationConfig(**{field: value}))


def test_counterfactual_label_leaves_the_expert_state_alone():
    """``Controller.counterfactual`` answers from the controller's current state (twist integral, filters)
    without advancing it: the rollout that follows is the same as without it."""
    from wheelleg.baselines import make_controller

    env = gym.make("WheelLeg-Course-v0", terrain="paper-diagonal", max_episode_s=4.0)
    obs, _ = env.reset(seed=0)
    probed, plain = (make_controller("exact", env.unwrapped.robot) for _ in range(2))
    rng = np.random.default_rng(0)
    for _ in range(150):
        poked = probed.counterfactual(obs + rng.normal(0.0, 0.01, obs.shape))
        again = probed.counterfactual(obs)
        action = probed.predict(obs)[0]
        np.testing.assert_array_equal(action, plain.predict(obs)[0])
        np.testing.assert_array_equal(again, action)
        assert poked.shape == (4,)
        obs = env.step(action)[0]
    assert len(probed.solve_times_s) == 150  # counterfactual answers are not timed
    with pytest.raises(ValueError, match=r"observation must have shape \(30,\)"):
        probed.counterfactual(obs[:10])


def test_counterfactual_samples_are_antisymmetric_and_labelled_by_the_expert():
    """Each counterfactual sample is the visited observation (and its filtered copies, by their filter's share)
    plus a perturbation the mirror negates, labelled as the expert would answer it; with prob 1 every step has
    one; bad settings are refused."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from wheelleg.baselines import make_controller
    from wheelleg.learned.history import FilterSpec, VecObservationFilter
    from wheelleg.train.imitation import ImitationConfig, _collect, counterfactual_sd_vector, pretrain
    from wheelleg_env.sensors import mirror_observation

    venv = VecObservationFilter(DummyVecEnv([lambda: gym.make("WheelLeg-Course-v0", max_episode_s=2.0)]),
                                FilterSpec((0.2, 0.5), 0.02))
    robot = venv.get_attr("robot")[0]
    expert, twin = make_controller("exact", robot), make_controller("exact", robot)
    sd = counterfactual_sd_vector()
    X, Y, pairs, *_ = _collect(venv, None, [expert], 40, 0.0, np.random.default_rng(1), 1.0, sd)
    assert len(pairs[0]) == 0  # none asked for
    assert X.shape == (80, 90) and Y.shape == (80, 4)
    cf, real = X[0::2], X[1::2]  # each step: its counterfactual sample, then the visited one
    delta = cf[:, :30] - real[:, :30]
    assert np.abs(delta).max() > 0
    tol = 1e-7 + 3e-7 * np.abs(real).max(axis=0)  # float32 rounding of each value
    assert np.all(np.abs(mirror_observation(delta) + delta) <= 2 * tol[:30])
    alphas = FilterSpec((0.2, 0.5), 0.02).alphas
    for k, a in enumerate(alphas, start=1):
        block = slice(30 * k, 30 * (k + 1))
        assert np.all(np.abs(cf[:, block] - real[:, block] - a * delta) <= 2 * (tol[block] + tol[:30]))
    for x_cf, y_cf, x, y in zip(cf, Y[0::2], real, Y[1::2]):  # a twin expert replays the rollout
        np.testing.assert_allclose(y_cf, twin.counterfactual(x_cf[:30]), atol=1e-6)
        np.testing.assert_allclose(y, twin.predict(x[:30])[0], atol=1e-6)
    with pytest.raises(ValueError, match="counterfactual_prob must be in"):
        pretrain(None, None, ImitationConfig(counterfactual_prob=1.5))
    with pytest.raises(ValueError, match="unknown observation fields"):
        counterfactual_sd_vector({"rol": 0.1})
    # the recipe's overrides by field (the others keep their defaults), checked before anything runs
    from wheelleg.train.imitation import COUNTERFACTUAL_SD, effective_counterfactual_sd

    wide = effective_counterfactual_sd({"roll": 0.005})
    assert wide["roll"] == 0.005 and all(wide[k] == v for k, v in COUNTERFACTUAL_SD.items() if k != "roll")
    assert effective_counterfactual_sd(None) == COUNTERFACTUAL_SD
    with pytest.raises(ValueError, match="unknown observation fields"):
        pretrain(None, None, ImitationConfig(counterfactual_prob=0.3, counterfactual_sd={"rol": 0.005}))
    with pytest.raises(ValueError, match="counterfactual sd of 'roll' must be a finite number >= 0"):
        pretrain(None, None, ImitationConfig(counterfactual_prob=0.3, counterfactual_sd={"roll": -1}))
    with pytest.raises(ValueError, match="counterfactual sd of 'roll' must be a finite number >= 0; got 'wide'"):
        effective_counterfactual_sd({"roll": "wide"})


def test_counterfactual_pairs_hold_the_expert_change_and_skip_the_speed_limits():
    """Each pair is a visited observation and a copy with an antisymmetric perturbation of a scale inside
    ``[pair_scale_min, 1]``, and holds the change of the expert's answer between them (a twin expert replays
    it); pairs where the expert commands near a limit (levelling in situ, at first) are left out; bad settings
    are refused."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from wheelleg.baselines import make_controller
    from wheelleg.learned.history import FilterSpec, VecObservationFilter
    from wheelleg.train.imitation import ImitationConfig, _collect, counterfactual_sd_vector, pretrain
    from wheelleg_env.sensors import mirror_observation

    venv = VecObservationFilter(DummyVecEnv([lambda: gym.make("WheelLeg-InSitu-v0", duration_s=3.0)]),
                                FilterSpec((0.2, 0.5), 0.02))
    venv.seed(0)  # one random start, the same every run (unseeded, the start was drawn anew: a rare failure here)
    robot = venv.get_attr("robot")[0]
    expert, twin = make_controller("exact", robot), make_controller("exact", robot)
    sd = counterfactual_sd_vector()
    X, Y, (x0, x1, dy, scale), *_ = _collect(venv, None, [expert], 120, 0.0, np.random.default_rng(2), 0.0, sd,
                                         counterfactual_held=0.5, pair_prob=1.0, pair_scale_min=0.1)
    assert X.shape == (120, 90) and 0 < len(x0) <= 120 and x1.shape == x0.shape and dy.shape == (len(x0), 4)
    assert np.all((scale >= 0.1) & (scale <= 1.0)) and scale.min() < 0.5 < scale.max()
    delta = x1[:, :30] - x0[:, :30]
    assert np.all(np.abs(delta).max(axis=1) > 0)
    tol = 1e-7 + 3e-7 * np.abs(x0[:, :30]).max(axis=0)  # float32 rounding of each value
    assert np.all(np.abs(mirror_observation(delta) + delta) <= 4 * tol)
    # the perturbation is at most a few sd of its scale: sd 300 N of wheel load, 0.05 deg of roll
    assert np.all(np.abs(delta[:, 0]) <= 5 * scale * sd[0]) and np.all(np.abs(delta[:, 16:20]).max(axis=1)
                                                                        <= 5 * scale * 300.0)
    k = 0
    saturated = 0
    for x, y in zip(X, Y):  # the twin replays the rollout; each pair's change is the expert's, from that state
        if k < len(x0) and np.array_equal(x0[k], x):
            np.testing.assert_allclose(dy[k], twin.counterfactual(x1[k][:30]) - twin.counterfactual(x[:30]),
                                       atol=1e-6)
            assert max(np.abs(y).max(), np.abs(dy[k] + y).max()) <= 0.95
            k += 1
        else:
            saturated += np.abs(y).max() > 0.95
        np.testing.assert_allclose(y, twin.predict(x[:30])[0], atol=1e-6)
    assert k == len(x0)
    assert len(x0) < 120 and saturated > 0  # levelling in situ saturates the cylinders at first: left out
    for cfg, match in ((ImitationConfig(pair_prob=-0.1), "pair_prob must be in"),
                       (ImitationConfig(pair_scale_min=0.0), "pair_scale_min must be in")):
        with pytest.raises(ValueError, match=match):
            pretrain(None, None, cfg)


def test_pair_squared_error_is_the_derivative_error():
    import torch as th

    from wheelleg.train.imitation import pair_squared_error

    m0 = th.tensor([[0.1, 0.2, 0.3, 0.4], [0.0, 0.0, 0.0, 0.0]])
    m1 = m0 + th.tensor([[0.01, -0.01, 0.0, 0.0], [0.5, -0.5, 0.5, -0.5]])
    change = th.tensor([[0.01, -0.01, 0.0, 0.0], [0.4, -0.4, 0.4, -0.4]])
    got = pair_squared_error(m0, m1, change, th.tensor([0.1, 0.5]))
    np.testing.assert_allclose(got.numpy(), [[0, 0, 0, 0], [0.04, 0.04, 0.04, 0.04]], atol=1e-7)


def test_imitation_on_the_yamls_residual_is_refused_with_the_flags_that_allow_it(capsys, tmp_path):
    rc = main(["train", "--algo", "ppo", "--env", "WheelLeg-Course-v0", "--timesteps", "0", "--imitate", "pid",
               "--run-dir", str(tmp_path), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "residual on pid" in err and "--no-residual" in err and "--residual base=" in err
    rc = main(["train", "--algo", "ppo", "--env", "WheelLeg-Course-v0", "--timesteps", "0", "--no-residual",
               "--residual", "base=exact", "--run-dir", str(tmp_path), "--no-progress"])
    assert rc == 2 and "contradict" in capsys.readouterr().err


def test_imitation_of_a_residual_labels_what_composes_the_experts_action():
    """On a residual action, each label is the residual that composes the expert's action with the base's (a twin
    expert and a twin base replay the rollout; a counterfactual's with the base's counterfactual), the expert's
    limits are kept for the bound loss, the env's base answered as the local copy did, and a rollout the expert
    runs is its own: the same episode as the expert on the plain env."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from wheelleg.baselines import make_controller
    from wheelleg.learned.residual import ResidualSpec
    from wheelleg.train.imitation import _collect, counterfactual_sd_vector
    from wheelleg.train.zoo import ResidualOnController

    spec = ResidualSpec(base="pid", scale=2.0, heave=True)
    venv = DummyVecEnv([lambda: ResidualOnController(gym.make("WheelLeg-InSitu-v0", duration_s=1.0),
                                                     **spec.to_dict())])
    venv.seed(5)
    robot = venv.get_attr("robot")[0]
    got = _collect(venv, None, [make_controller("exact", robot)], 40, 0.0, np.random.default_rng(3), 1.0,
                   counterfactual_sd_vector(), residual=spec)
    assert got.base_mismatch_steps == 0 and got.obs.shape == (80, 30)
    twin, base = make_controller("exact", robot), make_controller("pid", robot)
    for k, (x, y, lim) in enumerate(zip(got.obs, got.labels, got.limits)):
        if k % 2 == 0:  # each step: its counterfactual sample, then the visited observation
            a, b = twin.counterfactual(x), base.counterfactual(x)
        else:
            a, b = twin.predict(x)[0], base.predict(x)[0]
        np.testing.assert_allclose(np.clip(b + 2.0 * y, -1, 1), a, atol=1e-6)
        np.testing.assert_array_equal(lim, np.where(np.abs(a) >= 1.0, np.sign(a), 0.0))
    assert np.abs(got.limits).sum() > 0  # levelling in situ starts at the speed limit
    plain, expert = gym.make("WheelLeg-InSitu-v0", duration_s=1.0), make_controller("exact", robot)
    obs, _ = plain.reset(seed=5)
    for x in got.obs[1::2]:
        np.testing.assert_allclose(x, obs, rtol=1e-5, atol=1e-6)
        obs = plain.step(expert.predict(obs)[0])[0]


def test_anticipation_labels_keep_the_experts_answer_to_the_ground_ahead_and_the_bases_roll_feedback():
    """``anticipation_labels``: each label composes the expert's action less its roll and twist on level ground ahead
    (a twin mpc answers the observation with its preview made mirror-symmetric, before it moves on) plus the base's
    roll and twist (a twin mpc and a twin exact replay the rollout); on hills the difference is not
    zero; without a residual or a preview the option is refused."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from wheelleg.baselines import make_controller
    from wheelleg.baselines.mpc import MPCController
    from wheelleg.learned.residual import ResidualSpec
    from wheelleg.train.imitation import ImitationConfig, _collect, pretrain
    from wheelleg.train.zoo import ResidualOnController
    from wheelleg_env.sensors import mirror_action, mirror_observation

    spec = ResidualSpec(base="exact", scale=2.0, heave=True, part="antisymmetric")
    req = MPCController.env_requirements()
    venv = DummyVecEnv([lambda: ResidualOnController(
        gym.make("WheelLeg-Course-v0", terrain="hills", max_episode_s=8.0, **req), **spec.to_dict())])
    venv.seed(0)
    robot = venv.get_attr("robot")[0]
    preview = venv.observation_space.shape[0] - 30
    got = _collect(venv, None, [make_controller("mpc", robot)], 300, 0.0, np.random.default_rng(0),
                   residual=spec, anticipation=True, preview_size=preview)
    assert got.base_mismatch_steps == 0 and got.obs.shape == (300, 30 + preview)
    twin, base = make_controller("mpc", robot), make_controller("exact", robot)

    def anti(u):
        return 0.5 * (u - mirror_action(u))

    moved = 0.0
    for x, y, lim in zip(got.obs, got.labels, got.limits):
        level_x = x.copy()
        level_x[-preview:] = 0.5 * (x + mirror_observation(x, preview_size=preview))[-preview:]
        level = twin.counterfactual(level_x)
        a, b = twin.predict(x)[0], base.predict(x)[0]
        want = np.clip(a - anti(level) + anti(b), -1, 1)
        np.testing.assert_allclose(np.clip(anti(b) + 2.0 * y, -1, 1), want, atol=1e-5)
        np.testing.assert_array_equal(lim, np.where(np.abs(want) >= 1.0, np.sign(want), 0.0))
        moved = max(moved, float(np.abs(anti(a) - anti(level)).max()))
    assert moved > 1e-3  # hills ramp in from flat ground: within 6 s the ground ahead is rough across and asks for roll
    with pytest.raises(ValueError, match="anticipation labels need a residual action"):
        _collect(venv, None, [twin], 4, 0.0, np.random.default_rng(0), anticipation=True, preview_size=preview)
    with pytest.raises(ValueError, match="and a terrain preview; got residual .*, preview_size 0"):
        _collect(venv, None, [twin], 4, 0.0, np.random.default_rng(0), residual=spec, anticipation=True)
    with pytest.raises(ValueError, match="anticipation_labels need a residual action"):
        pretrain(None, None, ImitationConfig(anticipation_labels=True))  # refused before anything is built


def test_imitation_options_without_imitate_are_refused(capsys):
    """An --imitation-* option without --imitate is an error that names it, not silently dropped."""
    rc = main(["train", "--algo", "ppo", "--timesteps", "0", "--imitation-pair-prob", "0.5"])
    assert rc == 2 and "--imitation-pair-prob needs --imitate" in capsys.readouterr().err


def _resolved(argv):
    from wheelleg.train.cli import train_config
    from wheelleg.cli import build_parser

    return train_config(build_parser().parse_args(["train", *argv]))


#: What a recipe pins that its committed run did not record: the teacher's parameters that a later version of it
#: changed the defaults of (mpc's contact shift and speed filter, then its first-knot and roll weights, came after
#: the preview policy was learnt, docs/benchmark/mpc_model.md), so that the recipe still reproduces that teacher.
PINNED_SINCE = {"ppo-dagger-mpc-preview": {"expert_params": {"contact_shift": False, "speed_filter_s": 0.0,
                                                             "track_weight": 0.01, "roll_weight": 1.0,
                                                             "horizon_s": 2.0}}}
#: Fields added since a committed run that its recipe sets to what that run did: its action was the policy's own
#: (the course YAML's residual on pid came later; imitation refuses it unless a residual is chosen).
ADDED_SINCE = {"no_residual": True}


@pytest.mark.parametrize("recipe, seed", [("ppo-dagger-exact", 11), ("ppo-dagger-mpc-preview", 1),
                                          ("ppo-dagger-exact-realistic", 11)])
def test_recipe_reproduces_the_committed_policys_config(recipe, seed):
    """``wheelleg train --recipe R --seed S`` resolves to the train_config the committed policy recorded (less where
    that run's output went and its progress bar; fields added since keep their defaults; teacher parameters pinned
    since are the old defaults)."""
    import dataclasses

    from wheelleg.train.imitation import ImitationConfig
    from wheelleg.train.train import TrainConfig

    committed = COMMITTED.parent / recipe
    got = json.loads(json.dumps(dataclasses.asdict(_resolved(["--recipe", recipe, "--seed", str(seed)]))))
    want = json.loads((committed / "config.json").read_text())["train_config"]
    assert (committed / "command.txt").read_text().split()[:2] == ["wheelleg", "train"]
    for key in ("run_dir", "progress_bar", "run_name"):
        got.pop(key, None), want.pop(key, None)
    defaults = json.loads(json.dumps(  # as JSON has them (a tuple is a list)
        {"": dataclasses.asdict(TrainConfig()), "imitation": dataclasses.asdict(ImitationConfig())}))
    for section, g, w in (("", got, want), ("imitation", got["imitation"], want["imitation"])):
        for key in set(g) - set(w):
            assert g.pop(key) == (ADDED_SINCE[key] if not section and key in ADDED_SINCE else defaults[section][key]), key
    pinned = PINNED_SINCE.get(recipe, {})
    for key, value in pinned.items():
        assert got["imitation"].pop(key) == value and want["imitation"].pop(key) in ({}, None), key
    if recipe == "ppo-dagger-mpc-preview":  # the pinned values are the teacher's defaults of that run
        from wheelleg.baselines.mpc import MPCController

        old, now = MPCController(**pinned["expert_params"]), MPCController()
        for name in pinned["expert_params"]:
            assert getattr(old, name) != getattr(now, name), name
    assert got == want


def test_the_fine_tuning_recipe_starts_from_the_committed_preview_policy_without_imitation():
    cfg = _resolved(["--recipe", "ppo-finetune-mpc-preview", "--seed", "1"])
    preview = _resolved(["--recipe", "ppo-dagger-mpc-preview", "--seed", "1"])
    assert cfg.imitation is None and cfg.timesteps > cfg.critic_warmup_steps > 0
    committed = COMMITTED.parent / "ppo-dagger-mpc-preview" / "model.zip"
    assert Path(__file__).resolve().parents[1] / cfg.init_from == committed  # the path is the root's
    assert (cfg.env_kwargs, cfg.obs_history_s, cfg.no_residual) == (preview.env_kwargs, preview.obs_history_s, True)


def test_flags_override_the_recipe_and_come_from_the_dataclasses(capsys):
    cfg = _resolved(["--recipe", "ppo-dagger-exact", "--imitation-rounds", "2", "--hyperparams", "n_steps=64",
                     "--obs-history", "--env", "WheelLeg-InSitu-v0", "--no-progress"])
    assert cfg.imitation.rounds == 2 and cfg.imitation.steps_per_round == 40_000  # the recipe's, one overridden
    assert cfg.hyperparams == {"policy_kwargs": "dict(net_arch=dict(pi=[256, 256], vf=[128, 128]), log_std_init=-1.0)",
                               "n_steps": 64}
    assert cfg.obs_history_s == () and cfg.env_id == "WheelLeg-InSitu-v0" and cfg.progress_bar is False
    assert _resolved([]).imitation is None and _resolved(["--imitate", "pid"]).imitation.expert == "pid"
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    # each help is the field's docstring, each default the field's
    assert "Env steps collected per DAgger round (over all workers). (default: 20000)" in text
    assert "--imitation-pair-prob" in text and "--log-std-after-imitation" in text


def test_a_bad_recipe_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.yml"
    bad.write_text("imitation: {expert: exact, round: 3}\n")
    assert main(["train", "--recipe", str(bad)]) == 2
    assert "unknown key(s) ['round'] in config.imitation; allowed:" in capsys.readouterr().err
    bad.write_text("timesteps: lots\n")
    assert main(["train", "--recipe", str(bad)]) == 2
    assert "config.timesteps must be int" in capsys.readouterr().err
    assert main(["train", "--recipe", "no-such-recipe"]) == 2
    assert "ppo-dagger-exact" in capsys.readouterr().err


def test_the_command_lines_reward_reaches_every_worker():
    """``--env-kwargs`` sets the main env; of it, the reward's keys go to the mix workers too (one VecEnv, one
    reward), over the YAML mix entries' own values; the preview goes everywhere; other keys stay on the main env."""
    from wheelleg.train.train import load_hyperparams, worker_specs

    cfg = _resolved(["--env", "WheelLeg-Course-v0", "--env-kwargs", "termination_penalty=7.0", "tilt_weight=0.2",
                     "max_episode_s=12.0", "terrain_preview=True"])
    hp = load_hyperparams("ppo", "WheelLeg-Course-v0")
    specs = worker_specs(cfg, hp, 2)
    assert len(specs) == 1 + len(hp["mix_envs"]) and specs[0][2] == 2
    main_kw = specs[0][1]
    assert main_kw["termination_penalty"] == 7.0 and main_kw["max_episode_s"] == 12.0
    for (env_id, kw, _), mix in zip(specs[1:], hp["mix_envs"]):
        assert kw["termination_penalty"] == 7.0 and kw["tilt_weight"] == 0.2 and kw["terrain_preview"] is True, env_id
        assert kw.get("max_episode_s") == dict(mix.get("env_kwargs", {})).get("max_episode_s"), env_id
    # without the command line's reward the YAML's own values stand (ppo.yml gives each mix worker 100)
    plain = worker_specs(_resolved(["--env", "WheelLeg-Course-v0"]), hp, 2)
    assert [kw.get("termination_penalty") for _, kw, _ in plain[1:]] == \
        [dict(m.get("env_kwargs", {})).get("termination_penalty") for m in hp["mix_envs"]]
    assert worker_specs(_resolved(["--env", "WheelLeg-Course-v0", "--no-mix"]), hp, 2)[1:] == []


def test_model_card_evaluation_is_refreshed_from_results(tmp_path):
    from wheelleg.train.model_card import EVALUATION_HEADING, refresh_evaluation

    def result(ctrl, pitch):
        return {"scenario": "course-paper", "controller": ctrl,
                "summary": {"max_abs_pitch_deg": pitch, "rms_pitch_deg": pitch / 5}}

    card = tmp_path / "MODEL_CARD.md"
    card.write_text(f"# p\n\nnotes kept\n\n{EVALUATION_HEADING}\n\n### course-paper\n\n| mpc | 4.279 |\n\n"
                    "## Limitations\n\nkept too\n")
    bench = tmp_path / "bench.json"
    bench.write_text(json.dumps({"results": [result("mpc", 3.24), result("exact", 5.11)]}))
    one = tmp_path / "hills.json"
    one.write_text(json.dumps({"scenario": "hills", "controller": "mpc", "summary": {"max_abs_pitch_deg": 2.27}}))
    refresh_evaluation(card, [bench, one], provenance="From today's benchmark.")
    text = card.read_text()
    assert text.startswith("# p\n\nnotes kept\n\n") and text.count(EVALUATION_HEADING) == 1
    assert "4.279" not in text and "| mpc | 3.240 | 0.648 |" in text and "| exact | 5.110 | 1.022 |" in text
    assert "### hills" in text and "| mpc | 2.270 |" in text and "From today's benchmark." in text
    assert text.endswith("\n\n## Limitations\n\nkept too\n") and text.index("### hills") < text.index("Limitations")
    with pytest.raises(ValueError, match="no results"):
        refresh_evaluation(card, [])
    (tmp_path / "bare.md").write_text("# no section\n")
    with pytest.raises(ValueError, match="no '## Evaluation"):
        refresh_evaluation(tmp_path / "bare.md", [bench])
    bound = tmp_path / "hills_speed_bound.json"  # a JSON of another kind is named, not a KeyError
    bound.write_text(json.dumps({"what": "bound", "summary": {}, "rows": []}))
    with pytest.raises(ValueError, match="hills_speed_bound.json: not an evaluation result"):
        refresh_evaluation(card, [bench, bound])
    assert "| mpc | 3.240 | 0.648 |" in card.read_text()  # a refused refresh leaves the card as it was
