"""Preview policies: a learned policy that sees the terrain preview (a DAgger student of ``mpc``).

The preview passes the observation filters unfiltered at the end of the input; the filter spec records its
distances, so the loaders know the observation (30 + 4 n values), the evaluation builds the env with the preview
and ``wheelleg deploy --map`` feeds it from a map.
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest

import wheelleg_env  # noqa: F401
from wheelleg.learned.history import FilterSpec, ObservationFilter
from wheelleg.baselines.mpc import PREVIEW_DISTANCES_M, MPCController
from wheelleg.learned.policy import OnnxPolicy, SB3Policy, policy_env_requirements
from wheelleg.train.export import export_onnx, parity
from wheelleg.cli import main
from wheelleg_env.sensors import OBS_LAYOUT, mirror_action, mirror_map, mirror_observation

N_PREVIEW = 4 * len(PREVIEW_DISTANCES_M)


def test_mirror_map_with_a_trailing_preview_swaps_its_wheels_and_is_an_involution():
    n = len(PREVIEW_DISTANCES_M)
    size = 2 * OBS_LAYOUT.size + N_PREVIEW
    index, sign = mirror_map(size, preview_size=N_PREVIEW)
    np.testing.assert_array_equal(index[index], np.arange(size))
    body_index, body_sign = mirror_map(2 * OBS_LAYOUT.size)
    np.testing.assert_array_equal(index[: 2 * OBS_LAYOUT.size], body_index)
    np.testing.assert_array_equal(sign[: 2 * OBS_LAYOUT.size], body_sign)
    x = np.zeros(size)
    start = 2 * OBS_LAYOUT.size
    x[start : start + n] = np.arange(n) + 1.0  # rf's preview
    m = mirror_observation(x, preview_size=N_PREVIEW)
    np.testing.assert_array_equal(m[start + n : start + 2 * n], np.arange(n) + 1.0)  # became lf's
    assert np.all(sign[start:] == 1.0)  # heights do not change sign
    with pytest.raises(ValueError, match="cannot end in a terrain preview"):
        mirror_map(OBS_LAYOUT.size + 7, preview_size=7)
    with pytest.raises(ValueError, match="cannot end in a terrain preview"):
        mirror_map(45 + N_PREVIEW, preview_size=N_PREVIEW)


def test_filter_spec_with_a_preview_round_trips_and_passes_the_preview_unfiltered():
    spec = FilterSpec((0.2, 0.5), 0.02, PREVIEW_DISTANCES_M)
    assert FilterSpec.from_json(spec.to_json()) == spec
    assert FilterSpec.from_json(FilterSpec((0.2,), 0.02).to_json()).preview_distances_m is None
    assert spec.preview_size == N_PREVIEW
    assert spec.features(OBS_LAYOUT.size + N_PREVIEW) == 3 * OBS_LAYOUT.size + N_PREVIEW
    assert spec.env_requirements() == MPCController.env_requirements()
    assert FilterSpec((), 0.02, (0.5, 1.0)).features(38) == 38  # a preview without filters
    with pytest.raises(ValueError, match="time constants"):
        FilterSpec((), 0.02)
    with pytest.raises(ValueError, match="preview distances"):
        FilterSpec((0.2,), 0.02, (1.0, 0.5))
    rng = np.random.default_rng(0)
    filt = ObservationFilter(spec, OBS_LAYOUT.size + N_PREVIEW, n=3)
    o1, o2 = rng.normal(size=(2, 3, OBS_LAYOUT.size + N_PREVIEW))
    filt(o1)
    out = filt(o2)
    assert out.shape == (3, spec.features(OBS_LAYOUT.size + N_PREVIEW))
    np.testing.assert_allclose(out[:, -N_PREVIEW:], o2[:, -N_PREVIEW:], rtol=1e-6)  # the preview as it is
    alpha = spec.alphas[0]
    z = o1[:, :30] + alpha * (o2[:, :30] - o1[:, :30])
    np.testing.assert_allclose(out[:, 30:60], z, rtol=1e-5, atol=1e-6)  # the first filter of the robot's values
    np.testing.assert_allclose(filt.observation(out), o2, rtol=1e-6, atol=1e-6)


@pytest.fixture(scope="module")
def preview_run(tmp_path_factory):
    """A tiny DAgger of mpc into a symmetric policy with one filter and mpc's preview, on the paper course."""
    root = tmp_path_factory.mktemp("preview")
    recipe = root / "tiny.yml"
    recipe.write_text(json.dumps({
        "algo": "ppo", "env_id": "WheelLeg-Course-v0", "timesteps": 0, "obs_history_s": [0.2], "no_mix": True,
        "no_residual": True,
        "n_envs": 1, "vec_env": "dummy",
        "env_kwargs": {"terrain": "paper", "max_episode_s": 3.0, "terrain_preview": True,
                       "terrain_preview_distances_m": list(PREVIEW_DISTANCES_M)},
        "hyperparams": {"policy": "MirrorMlpPolicy", "n_steps": 256, "batch_size": 128},
        "imitation": {"expert": "mpc", "rounds": 1, "steps_per_round": 150, "fit_steps": 30, "final_fit_steps": 60},
    }))
    rc = main(["train", "--recipe", str(recipe), "--run-dir", str(root / "runs"), "--run-name", "p",
               "--no-progress", "--eval-freq", "100000", "--checkpoint-freq", "100000"])
    assert rc == 0
    run = root / "runs" / "p"
    onnx_path = export_onnx(run / "model.zip", root / "p.onnx")
    return run, onnx_path


def test_preview_policy_records_its_preview_and_loads_with_it(preview_run):
    run, onnx_path = preview_run
    spec = FilterSpec.beside(run / "model.zip")
    assert spec == FilterSpec((0.2,), 0.02, PREVIEW_DISTANCES_M)
    sb3, onx = SB3Policy(run / "model.zip"), OnnxPolicy(onnx_path)
    assert sb3.model.observation_space.shape == (2 * 30 + N_PREVIEW,)
    assert onx.filter_spec == spec
    for p in (sb3, onx):
        assert p.env_requirements() == MPCController.env_requirements()
        assert p.obs_size == 30 + N_PREVIEW
        with pytest.raises(ValueError, match="terrain preview of 45 points per wheel"):
            p.predict(np.zeros(30, np.float32))
    assert policy_env_requirements(onnx_path) == MPCController.env_requirements()
    assert policy_env_requirements(run / "model.zip") == MPCController.env_requirements()  # nothing unpickled
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(200, 30 + N_PREVIEW)).astype(np.float32) * 0.05
    obs[:, 4:8] += 0.5
    assert parity(run / "model.zip", onnx_path, obs) < 1e-5
    a, _ = onx.predict(obs)
    onx.reset()
    am, _ = onx.predict(mirror_observation(obs, preview_size=N_PREVIEW))
    np.testing.assert_allclose(am, mirror_action(a), atol=1e-6)  # symmetric, the preview's wheels swapped


def test_preview_policy_evaluates_with_the_preview_env(preview_run):
    from wheelleg.eval.runner import evaluate

    _, onnx_path = preview_run
    res = evaluate(f"policy:{onnx_path}", "course-paper", max_episode_s=1.0)
    assert len(res.episodes) == 1 and np.isfinite(res.summary["max_abs_pitch_deg"])


def test_preview_policy_deploys_through_a_map(preview_run, tmp_path, capsys):
    from wheelleg.deploy.map_preview import save_map
    from wheelleg_env.terrain import make_terrain

    _, onnx_path = preview_run
    ch = f"test-preview-policy-{os.getpid()}"
    assert main(["deploy", "--controller", f"policy:{onnx_path}", "--sim", "--duration", "0.1",
                 "--channel", ch + "-a"]) == 2
    assert "--map" in capsys.readouterr().err
    flat = save_map(make_terrain("paper"), tmp_path / "paper.npz")
    report = tmp_path / "run.json"
    rc = main(["deploy", "--controller", f"policy:{onnx_path}", "--map", str(flat), "--sim", "--sim-case",
               "table3-2", "--duration", "0.5", "--channel", ch + "-b", "--json", str(report)])
    assert rc == 0
    r = json.loads(report.read_text())
    assert r["end_reason"] == "duration" and r["safe_stops"] == []


POLICIES = Path(__file__).resolve().parents[1] / "policies"
COMMITTED = POLICIES / "ppo-dagger-mpc-preview"
#: The committed policies that read the terrain preview: the DAgger student of mpc (its network is the whole
#: controller) and the residual on mpc (mpc's command plus its network's).
PREVIEW_POLICIES = ("ppo-dagger-mpc-preview", "ppo-residual-mpc-preview")


@pytest.mark.parametrize("name", PREVIEW_POLICIES)
@pytest.mark.parametrize("case", ["table3-1", "table3-4"])
def test_committed_preview_policy_levels_in_situ_with_its_preview(case, name):
    from wheelleg.learned.policy import load_policy
    from policy_checks import final_attitude_in_situ

    policy = load_policy(POLICIES / name / "model.onnx")
    assert policy.env_requirements() == MPCController.env_requirements()
    terminated, pitch, roll = final_attitude_in_situ(policy, case, **policy.env_requirements())
    assert not terminated and abs(pitch) <= 0.2 and abs(roll) <= 0.2


@pytest.mark.parametrize("name", PREVIEW_POLICIES)
def test_committed_preview_policy_onnx_matches_its_sb3_zip_on_the_course(name):
    from policy_checks import random_course_observations

    observations = random_course_observations(400 if name == "ppo-dagger-mpc-preview" else 60,
                                              **MPCController.env_requirements())
    assert parity(POLICIES / name / "model.zip", POLICIES / name / "model.onnx", observations) <= 1e-5
    assert (POLICIES / name / "MODEL_CARD.md").exists() and (POLICIES / name / "model.onnx").stat().st_size < 5 * 2**20


def test_the_committed_residual_on_mpc_is_what_its_recipe_trains():
    """The committed residual policy's spec is its recipe's: mpc's defaults, the recipe's scale, no heave."""
    import yaml

    from wheelleg.learned.policy import load_policy
    from wheelleg.learned.residual import ResidualSpec

    recipe = yaml.safe_load((POLICIES.parent / "train" / "recipes" / "ppo-residual-mpc-preview.yml").read_text())
    assert load_policy(POLICIES / "ppo-residual-mpc-preview" / "model.onnx").residual == ResidualSpec(
        **recipe["residual"])
