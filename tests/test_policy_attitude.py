"""The attitude estimate in front of a learned policy (``FilterSpec.attitude_source``, ``wheelleg train
--obs-attitude``): the policy reads what the scripted controllers' estimate reads, in training, in both loaders
and in the exported graph, and it calibrates again with every episode."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import wheelleg_env  # noqa: F401
from wheelleg.baselines.attitude import AttitudeEstimate
from wheelleg.cli import main
from wheelleg.learned.history import FILTER_FILE, FilterSpec, ObservationFilter
from wheelleg.learned.policy import OnnxPolicy, SB3Policy
from wheelleg.train.export import export_onnx
from wheelleg_env.robot import RobotSpec
from wheelleg_env.sensors import OBS_LAYOUT

ROLL, PITCH = OBS_LAYOUT.slices["roll"].start, OBS_LAYOUT.slices["pitch"].start


def _episode(realism: str = "prototype", steps: int = 250, seed: int = 3) -> np.ndarray:
    """The observations of an in-situ episode of the robot as built under exact's commands."""
    from wheelleg.baselines import make_controller

    env = gym.make("WheelLeg-InSitu-v0", case="table3-2", duration_s=steps * 0.02 + 0.1, realism=realism)
    ctrl = make_controller("exact", env.unwrapped.robot)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps - 1):
        obs, *_ = env.step(ctrl.predict(obs)[0])
        out.append(obs)
    return np.stack(out)


def test_spec_json_keeps_the_default_out_and_refuses_bad_sources():
    plain = FilterSpec((0.2, 0.5), 0.02)
    assert "attitude_source" not in plain.to_json()  # the committed policies' files read and write as before
    assert FilterSpec.from_json(plain.to_json()) == plain
    spec = FilterSpec((0.2,), 0.02, attitude_source="calibrated")
    assert json.loads(spec.to_json())["attitude_source"] == "calibrated"
    assert FilterSpec.from_json(spec.to_json()) == spec
    assert FilterSpec((), 0.02, attitude_source="legs").features(30) == 30  # an estimate alone is a spec
    with pytest.raises(ValueError, match=r"unknown attitude_source 'gps'.*allowed: \['imu', 'legs', 'calibrated'\]"):
        FilterSpec((0.2,), 0.02, attitude_source="gps")
    with pytest.raises(ValueError, match="attitude_source must be text"):
        FilterSpec.from_json('{"taus_s": [0.2], "dt_s": 0.02, "attitude_source": 1}')
    with pytest.raises(ValueError, match="time constants"):
        FilterSpec((), 0.02)  # nothing at all in front of the policy is no spec
    from wheelleg.learned.residual import ResidualSpec

    with pytest.raises(ValueError, match="residual policy.*its own attitude_source"):
        FilterSpec((0.2,), 0.02, residual=ResidualSpec(base="pid"), attitude_source="calibrated")


def test_filter_runs_the_estimate_per_stream_and_restarts_it():
    obs = _episode()
    spec = FilterSpec((0.5,), 0.02, attitude_source="calibrated")
    f = ObservationFilter(spec, 30, 2)
    ref = [AttitudeEstimate("calibrated", RobotSpec()) for _ in range(2)]
    feats = []
    for o in obs:
        batch = np.stack([o, o])
        feats.append(f(batch))
        expected = np.stack([r(o) for r in ref])
        np.testing.assert_allclose(feats[-1][:, :30], expected, rtol=1e-6, atol=1e-7)
    assert f._attitude[0].bias_rad is not None  # calibrated within the episode (the robot as built is biased)
    sensed = obs[-1][[ROLL, PITCH]]
    assert np.abs(feats[-1][0, [ROLL, PITCH]] - sensed).max() > 1e-3  # the bias is taken out
    # peek (a terminal observation) leaves the estimate where it was
    before = f._attitude[1].bias_rad.copy(), f._attitude[1]._est.copy()
    f.peek(obs[-1], 1)
    np.testing.assert_array_equal(f._attitude[1]._est, before[1])
    f.reset([1])  # stream 1 starts a new episode: calibrates again; stream 0 keeps its estimate
    assert f._attitude[1].bias_rad is None and f._attitude[0].bias_rad is not None


def test_filter_refuses_an_estimate_at_another_control_period():
    with pytest.raises(ValueError, match="control period"):
        ObservationFilter(FilterSpec((0.5,), 0.01, attitude_source="legs"), 30, 1)


def test_train_refuses_bad_obs_attitude_before_building_envs(tmp_path, capsys):
    base = ["train", "--algo", "ppo", "--env", "WheelLeg-InSitu-v0", "--no-mix", "--timesteps", "0",
            "--run-dir", str(tmp_path / "r"), "--no-progress"]
    assert main([*base, "--obs-attitude", "compass"]) == 2
    assert "--obs-attitude: unknown attitude_source 'compass'" in capsys.readouterr().err
    assert main([*base, "--obs-attitude", "calibrated", "--imitate", "exact",
                 "--imitation-expert-params", "attitude_source=legs"]) == 2
    assert "drop its attitude_source='legs'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_policy_with_an_estimate_trains_exports_and_reads_the_estimate(tmp_path):
    """Through the CLI on the robot as built: the spec travels beside the zip and in the ONNX, both loaders
    agree step by step, and the model's input holds the estimate (not the sensor) from the first step."""
    run_root = tmp_path / "att"
    rc = main(["train", "--algo", "ppo", "--env", "WheelLeg-InSitu-v0", "--n-envs", "1", "--no-mix",
               "--timesteps", "0", "--seed", "0", "--run-dir", str(run_root), "--no-progress",
               "--eval-freq", "100000", "--checkpoint-freq", "100000", "--obs-history", "0.5",
               "--obs-attitude", "calibrated", "--realism", "prototype", "--no-residual",
               "--env-kwargs", "duration_s=2.0", "--imitate", "exact", "--imitation-rounds", "1",
               "--imitation-steps", "200", "--imitation-fit-steps", "20", "--imitation-final-fit-steps", "20",
               "--hyperparams", "n_steps=64", "batch_size=64"])
    assert rc == 0
    (run_dir,) = run_root.iterdir()
    spec = FilterSpec.beside(run_dir / "model.zip")
    assert spec == FilterSpec((0.5,), 0.02, attitude_source="calibrated")
    assert json.loads((run_dir / "config.json").read_text())["obs_history"]["attitude_source"] == "calibrated"
    sb3 = SB3Policy(run_dir / "model.zip")
    onx = OnnxPolicy(export_onnx(run_dir / "model.zip", tmp_path / "a.onnx"))
    assert onx.filter_spec == spec
    ref = AttitudeEstimate("calibrated", RobotSpec())
    for o in _episode(steps=80):
        a, _ = onx.predict(o)
        b, _ = sb3.predict(o)
        np.testing.assert_allclose(a, b, atol=1e-5)
        np.testing.assert_allclose(onx.last_features[0, :30], ref(o), rtol=1e-5, atol=1e-6)
    assert (run_dir / FILTER_FILE).exists()
