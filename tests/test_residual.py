"""Residual actions (wheelleg.learned.residual): training's wrapper and the policy loaders compose the same action."""

import gymnasium as gym
import numpy as np
import pytest

import wheelleg_env  # noqa: F401
from wheelleg.baselines.base import make_controller
from wheelleg.learned.history import FilterSpec
from wheelleg.learned.residual import ResidualAction, ResidualSpec
from wheelleg.train.zoo import ResidualOnController


@pytest.mark.parametrize("kwargs, match", [
    ({"base": "nsga2"}, r"residual base must be one of \[.pid., .exact., .mpc.\]"),
    ({"scale": 0.0}, r"residual scale must be a number in \(0, 2\]"),
    ({"scale": 3.0}, r"residual scale must be a number in \(0, 2\]"),
    ({"scale": "1"}, "residual scale must be a number"),
    ({"heave": 1}, "residual heave must be true or false"),
    ({"part": "roll"}, r"residual part must be one of \['all', 'antisymmetric'\]"),
    ({"base_params": {"gain": 1.0}},
     r"unknown parameter\(s\) \['gain'\] for controller 'pid'; allowed: \[.*centre_stroke_s"),
    ({"base_params": {"kp_pitch": "80"}}, "residual base_params must map parameter names to finite numbers"),
    ({"base_params": {"centre_stroke_s": -1.0}}, "centre_stroke_s must be a finite number >= 0"),
])
def test_bad_residual_specs_are_refused_with_what_is_allowed(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ResidualSpec(**kwargs)
    with pytest.raises(ValueError, match="unknown residual key"):
        ResidualSpec.from_dict({"gain": 1.0})


def test_the_spec_travels_in_the_filter_spec_and_zoo_config():
    from wheelleg.learned.zoo_run import RESIDUAL_WRAPPER, residual_from_wrappers

    spec = FilterSpec((), 0.02, None, ResidualSpec("pid", 0.5))
    assert FilterSpec.from_json(spec.to_json()) == spec
    assert FilterSpec.from_json(FilterSpec((0.2,), 0.02).to_json()).residual is None  # older files: none
    assert residual_from_wrappers([{RESIDUAL_WRAPPER: {"base": "pid", "scale": 0.5}}], "x") == ResidualSpec("pid", 0.5)
    with pytest.raises(ValueError, match="not supported by wheelleg train"):
        residual_from_wrappers(["rl_zoo3.wrappers.TimeFeatureWrapper"], "x")
    with pytest.raises(ValueError, match="residual scale"):
        residual_from_wrappers([{RESIDUAL_WRAPPER: {"scale": 5}}], "x")
    # the base's parameters travel too; a spec without them writes no key (older files read the same)
    tuned = ResidualSpec("pid", 0.5, base_params={"centre_stroke_s": 1.0, "release_rad": 0.0003})
    assert FilterSpec.from_json(FilterSpec((), 0.02, None, tuned).to_json()).residual == tuned
    assert residual_from_wrappers([{RESIDUAL_WRAPPER: tuned.to_dict()}], "x") == tuned
    assert "base_params" not in ResidualSpec("pid", 0.5).to_dict()
    from wheelleg.train.model_card import _residual_text  # and the model card names them

    assert "a residual on `pid` with `centre_stroke_s=1`, `release_rad=0.0003`" in _residual_text(tuned.to_dict())


@pytest.mark.parametrize("wrapped", [False, True])
def test_the_spec_is_read_from_subprocess_workers_with_or_without_a_residual(wrapped):
    """A SubprocVecEnv's worker dies on a ``get_attr`` of a missing attribute (the preview recipe's plain-action
    run crashed so): the spec is asked for with ``has_attr`` first, and the workers answer after it."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    def make():
        env = gym.make("WheelLeg-Course-v0", terrain="paper")
        return ResidualOnController(env, base="pid") if wrapped else env

    venv = SubprocVecEnv([make, make], start_method="fork")
    try:
        spec = FilterSpec.for_env(venv, (0.2,))
        assert spec.residual == (ResidualSpec() if wrapped else None)
        assert venv.get_attr("dt") == [0.02, 0.02]  # both workers still alive
    finally:
        venv.close()


def _pid_run(steps: int):
    """Observations and pid's actions along a course run."""
    env = gym.make("WheelLeg-Course-v0", terrain="paper", max_episode_s=10.0)
    pid = make_controller("pid", robot=env.unwrapped.robot)
    obs, _ = env.reset(seed=3)
    observations, actions = [], []
    for _ in range(steps):
        a = pid.predict(obs)[0]
        observations.append(obs)
        actions.append(a)
        obs, *_ = env.step(a)
    return np.array(observations), np.array(actions)


def test_a_zero_residual_is_its_base_and_heave_is_projected_out():
    observations, actions = _pid_run(120)
    env = ResidualOnController(gym.make("WheelLeg-Course-v0", terrain="paper", max_episode_s=10.0), base="pid")
    assert env.residual_spec == ResidualSpec()
    obs, _ = env.reset(seed=3)
    for k in range(120):
        np.testing.assert_allclose(obs, observations[k], atol=1e-6)
        # a pure heave residual moves nothing: the sent action is pid's
        obs, _, _, _, info = env.step(np.full(4, 0.7 if k % 2 else -0.4, np.float32))
        np.testing.assert_allclose(info["residual_base_action"], actions[k], atol=1e-6)
    composer = ResidualAction(ResidualSpec(scale=0.5, heave=True))
    sent = composer.compose(observations[0], np.array([1.0, 0.0, -1.0, 3.0]))
    np.testing.assert_allclose(sent, np.clip(actions[0] + 0.5 * np.array([1.0, 0.0, -1.0, 1.0]), -1, 1), atol=1e-6)


def test_a_residual_on_the_antisymmetric_part_keeps_only_the_bases_roll_and_twist():
    from wheelleg_env.sensors import mirror_action

    spec = ResidualSpec("exact", 2.0, heave=True, part="antisymmetric")
    assert ResidualSpec.from_dict(spec.to_dict()) == spec and "part" not in ResidualSpec().to_dict()
    u = np.array([0.9, -0.3, 0.5, 0.1])
    kept = spec.kept(u)
    np.testing.assert_allclose(kept, mirror_action(-kept))  # antisymmetric
    np.testing.assert_allclose(spec.kept(np.array([0.4, 0.4, -0.2, -0.2])), 0.0)  # a symmetric command: nothing
    # the label composes any command in reach with the kept part, whatever the base's symmetric part
    target = np.array([-0.6, 0.2, 0.9, -1.0])
    np.testing.assert_allclose(np.clip(kept + 2.0 * spec.residual_for(target, u), -1, 1), target)
    # in the loop: a zero residual runs exact's antisymmetric part only; the info still carries exact's whole command
    env = ResidualOnController(gym.make("WheelLeg-Course-v0", terrain="paper-diagonal", max_episode_s=4.0),
                               base="exact", scale=2.0, heave=True, part="antisymmetric")
    exact = make_controller("exact", robot=env.unwrapped.robot)
    obs, _ = env.reset(seed=1)
    for _ in range(100):
        whole = exact.predict(obs)[0]
        obs, _, _, _, info = env.step(np.zeros(4, np.float32))
        np.testing.assert_allclose(info["residual_base_action"], whole, atol=1e-6)
    assert np.abs(whole - spec.kept(whole)).max() > 0  # exact's pitch and heave were dropped


def test_the_base_runs_with_the_specs_parameters():
    """A zero residual on a tuned base is that tuned base, in training's wrapper and the loaders' composer."""
    params = {"centre_stroke_s": 0.5}
    env = gym.make("WheelLeg-Course-v0", terrain="paper", max_episode_s=10.0)
    pid = make_controller("pid", robot=env.unwrapped.robot, **params)
    wrapped = ResidualOnController(gym.make("WheelLeg-Course-v0", terrain="paper", max_episode_s=10.0),
                                   scale=0.5, base_params=params)
    composer = ResidualAction(ResidualSpec("pid", 0.5, base_params=params))
    obs, _ = env.reset(seed=3)
    obs_w, _ = wrapped.reset(seed=3)
    for _ in range(60):
        a = pid.predict(obs)[0]
        np.testing.assert_allclose(composer.compose(obs, np.zeros(4)), a, atol=1e-6)
        obs_w, _, _, _, info = wrapped.step(np.zeros(4, np.float32))
        np.testing.assert_allclose(info["residual_base_action"], a, atol=1e-6)
        obs, *_ = env.step(a)
        np.testing.assert_allclose(obs_w, obs, atol=1e-6)
    assert abs(float(np.mean(a))) > 0.1  # the centring heave is on (the legs start 25 mm below mid-stroke)


@pytest.fixture(scope="module")
def zero_residual(tmp_path_factory):
    """A residual policy on pid whose output is zero: its SB3 zip (filter spec beside it) and its ONNX export."""
    root = tmp_path_factory.mktemp("residual")
    spec = _save_zero_policy(root, lambda: ResidualOnController(gym.make("WheelLeg-Course-v0", terrain="paper"),
                                                                scale=0.5))
    assert spec == FilterSpec((), 0.02, None, ResidualSpec("pid", 0.5))
    return root / "model.zip", root / "model.onnx"


def _save_zero_policy(root, make_env) -> FilterSpec:
    """Save a PPO policy on ``make_env``'s env whose output is zero as ``root/model.zip`` (its filter spec beside
    it) and ``root/model.onnx``; return the spec."""
    import torch as th
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from wheelleg.train.export import export_onnx

    venv = DummyVecEnv([make_env])
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, seed=0, device="cpu")
    with th.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.zero_()
    model.save(root / "model.zip")
    spec = FilterSpec.for_env(venv)
    spec.write_to(root)
    export_onnx(root / "model.zip", root / "model.onnx")
    return spec


def test_the_loaders_compose_what_training_did(zero_residual):
    """A residual policy whose output is zero is pid, as an SB3 zip and as its ONNX export."""
    from wheelleg.learned.policy import load_policy, policy_env_requirements

    zip_path, onnx_path = zero_residual
    assert policy_env_requirements(onnx_path) == {}  # a residual asks nothing of the env
    observations, actions = _pid_run(80)
    for policy in (load_policy(zip_path, allow_pickle=True), load_policy(onnx_path)):
        assert policy.residual == ResidualSpec("pid", 0.5)
        got = np.array([policy.predict(o, episode_start=np.array([k == 0]))[0] for k, o in enumerate(observations)])
        np.testing.assert_allclose(got, actions, atol=1e-5)
        policy.reset()  # a new episode starts pid afresh
        np.testing.assert_allclose(policy.predict(observations[0])[0], actions[0], atol=1e-5)


def test_a_residual_policy_deploys_over_can_and_levels_like_its_base(zero_residual, tmp_path):
    import json

    from wheelleg.cli import main

    report = tmp_path / "run.json"
    runs = {}
    for name, controller in (("residual", f"policy:{zero_residual[1]}"), ("pid", "pid")):
        rc = main(["deploy", "--controller", controller, "--sim", "--sim-case", "table3-2", "--duration", "2",
                   "--channel", f"test-residual-{name}", "--json", str(report)])
        assert rc == 0
        runs[name] = json.loads(report.read_text())
    assert runs["residual"]["safe_stops"] == [] and runs["residual"]["final_abs_pitch_deg"] < 0.5
    for key in ("final_abs_pitch_deg", "final_abs_roll_deg"):
        assert abs(runs["residual"][key] - runs["pid"][key]) < 1e-3, key


def _preview_env(terrain: str = "hills", **kwargs):
    from wheelleg.baselines.mpc import MPCController

    return gym.make("WheelLeg-Course-v0", terrain=terrain, terrain_kwargs={"seed": 5}, max_episode_s=6.0,
                    **MPCController.env_requirements(), **kwargs)


def test_a_residual_on_mpc_needs_mpcs_preview_and_a_zero_residual_is_mpc():
    """mpc reads the preview by position: a residual on it is refused, naming the preview it needs, in training's
    wrapper and in the policy's filter spec unless the observation has exactly that preview; with it, a zero
    residual sends mpc's command."""
    needs = r"a residual on 'mpc' needs its terrain preview in the observation: .* build it with"
    with pytest.raises(ValueError, match=needs):
        ResidualOnController(gym.make("WheelLeg-Course-v0", terrain="paper"), base="mpc")
    with pytest.raises(ValueError, match=needs):
        ResidualOnController(gym.make("WheelLeg-Course-v0", terrain="paper", terrain_preview=True,
                                      terrain_preview_distances_m=np.linspace(-0.2, 2.0, 45) + 0.01), base="mpc")
    with pytest.raises(ValueError, match=needs):
        FilterSpec((), 0.02, (0.25, 0.5, 1.0), ResidualSpec("mpc"))
    with pytest.raises(ValueError, match=needs):
        FilterSpec.from_json('{"taus_s": [0.2], "dt_s": 0.02, "residual": {"base": "mpc", "scale": 0.5, '
                             '"heave": false}}')
    env = ResidualOnController(_preview_env(), base="mpc", scale=0.25)
    mpc = make_controller("mpc", robot=env.unwrapped.robot)
    obs, _ = env.reset(seed=2)
    moved = 0.0
    for _ in range(60):
        a = mpc.predict(obs)[0]
        obs, _, _, _, info = env.step(np.zeros(4, np.float32))
        np.testing.assert_allclose(info["residual_base_action"], a, atol=1e-6)
        moved = max(moved, float(np.abs(a).max()))
    assert moved > 0.1  # mpc is at work on these hills


@pytest.fixture(scope="module")
def zero_residual_on_mpc(tmp_path_factory):
    """A residual policy on mpc whose output is zero, exported to ONNX (the preview is its observation's end)."""
    root = tmp_path_factory.mktemp("residual-mpc")
    spec = _save_zero_policy(root, lambda: ResidualOnController(_preview_env(), base="mpc", scale=0.25))
    assert spec.residual == ResidualSpec("mpc", 0.25) and spec.preview_distances_m is not None
    return root / "model.onnx"


def test_a_residual_policy_on_mpc_evaluates_and_deploys_through_a_map_as_mpc(zero_residual_on_mpc, tmp_path):
    import json

    from wheelleg.baselines.mpc import MPCController
    from wheelleg.learned.policy import load_policy, policy_env_requirements
    from wheelleg.deploy.map_preview import save_map
    from wheelleg.cli import main
    from wheelleg_env.terrain import make_terrain

    assert policy_env_requirements(zero_residual_on_mpc) == MPCController.env_requirements()
    policy = load_policy(zero_residual_on_mpc)
    env = _preview_env()
    mpc = make_controller("mpc", robot=env.unwrapped.robot)
    obs, _ = env.reset(seed=2)
    for k in range(40):
        a = mpc.predict(obs)[0]
        np.testing.assert_allclose(policy.predict(obs, episode_start=np.array([k == 0]))[0], a, atol=1e-5)
        obs, *_ = env.step(a)
    flat = save_map(make_terrain("paper"), tmp_path / "paper.npz")
    report, runs = tmp_path / "run.json", {}
    for name, controller in (("residual", f"policy:{zero_residual_on_mpc}"), ("mpc", "mpc")):
        assert main(["deploy", "--controller", controller, "--map", str(flat), "--sim", "--sim-case", "table3-2",
                     "--duration", "2", "--channel", f"test-residual-mpc-{name}", "--json", str(report)]) == 0
        runs[name] = json.loads(report.read_text())
    assert runs["residual"]["safe_stops"] == [] and runs["residual"]["final_abs_pitch_deg"] < 0.5
    for key in ("final_abs_pitch_deg", "final_abs_roll_deg"):
        assert abs(runs["residual"][key] - runs["mpc"][key]) < 1e-3, key
