"""The Gymnasium envs: API conformance, determinism, reward bookkeeping, virtual legs, bad input."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.mujoco.utils import check_mujoco_reset_state
from gymnasium.utils.env_checker import check_env

import wheelleg_env
from wheelleg_env.envs.insitu_v0 import TABLE3_START_DEG, stance_lengths
from wheelleg_env.sensors import OBS_LAYOUT

#: The paper's Table 3 starts, (pitch, roll) in deg, typed here so that a typo in the code cannot agree with itself.
PAPER_TABLE3_START_DEG = {
    "table3-1": (15.7, -2.2),
    "table3-2": (3.2, 9.6),
    "table3-3": (-10.9, 10.1),
    "table3-4": (-20.1, 3.2),
    "table3-5": (-7.9, -8.5),
}

ENV_CASES = [
    ("WheelLeg-Course-v0", {"terrain": "paper"}),
    ("WheelLeg-InSitu-v0", {"case": "random"}),
]


@pytest.mark.parametrize("env_id,kwargs", ENV_CASES)
def test_check_env_and_reset_state(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    check_env(env.unwrapped, skip_render_check=True)
    check_mujoco_reset_state(env.unwrapped)
    env.close()


def test_make_with_module_prefix():
    env = gym.make("wheelleg_env:WheelLeg-InSitu-v0", case="table3-2")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (OBS_LAYOUT.size,)
    assert env.unwrapped.observation_structure["cylinder_length"] == 4
    assert sum(env.unwrapped.observation_structure.values()) == OBS_LAYOUT.size


def _rollout(env_id, seed, n=60, **kwargs):
    env = gym.make(env_id, **kwargs)
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    for _ in range(n):
        obs, r, te, tr, _ = env.step(env.action_space.sample())
        out.append(np.r_[obs, r])
        if te or tr:
            break
    env.close()
    return out


@pytest.mark.parametrize("env_id,kwargs", [
    ("WheelLeg-Course-v0", {"terrain": "hills", "terrain_kwargs": {"seed": 3}}),
    ("WheelLeg-InSitu-v0", {"case": "random"}),
    ("WheelLeg-Course-v0", {"terrain": "mix", "random_start": True, "domain_randomization": True}),
])
def test_seeded_determinism(env_id, kwargs):
    a, b = _rollout(env_id, 7, **kwargs), _rollout(env_id, 7, **kwargs)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))


def test_different_seeds_differ():
    a = _rollout("WheelLeg-InSitu-v0", 1, n=5, case="random")
    b = _rollout("WheelLeg-InSitu-v0", 2, n=5, case="random")
    assert not np.allclose(a[0], b[0])
    h1 = wheelleg_env.terrain.make_terrain("hills", seed=1).heights_m
    h2 = wheelleg_env.terrain.make_terrain("hills", seed=2).heights_m
    assert not np.allclose(h1, h2)
    e1 = gym.make("WheelLeg-Course-v0", terrain="hills", terrain_kwargs={"seed": 1})
    e2 = gym.make("WheelLeg-Course-v0", terrain="hills", terrain_kwargs={"seed": 2})
    r1 = [e1.reset(seed=0)[0]] + [e1.step(np.zeros(4))[0] for _ in range(300)]
    r2 = [e2.reset(seed=0)[0]] + [e2.step(np.zeros(4))[0] for _ in range(300)]
    assert not np.allclose(r1[-1], r2[-1])


@pytest.mark.parametrize("env_id,kwargs", ENV_CASES + [("WheelLeg-Course-v0", {"terrain": "mix"})])
def test_reward_is_the_sum_of_its_terms(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(40):
        _, reward, *_, info = env.step(env.action_space.sample())
        terms = {k: v for k, v in info.items() if k.startswith("reward_")}
        assert set(terms) == {"reward_level", "reward_tilt", "reward_virtual_leg", "reward_com_height",
                              "reward_action_rate", "reward_termination"}
        assert reward == pytest.approx(sum(terms.values()), abs=1e-12)


@pytest.mark.parametrize("penalty", [0.0, 25.0])
def test_termination_penalty_is_charged_on_the_terminating_step_only(penalty):
    env = gym.make("WheelLeg-InSitu-v0", case="table3-1", termination_penalty=penalty)
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(np.zeros(4))
    assert not terminated and info["reward_termination"] == 0.0
    u = env.unwrapped
    u.place_robot(np.full(4, u.geometry.cylinder_nominal_m), pitch_rad=math.radians(60.0))  # past the 45 deg tip-over
    _, reward, terminated, _, info = env.step(np.zeros(4))
    assert terminated and info["termination"] == "tip_over"
    assert info["reward_termination"] == -penalty
    five = sum(v for k, v in info.items() if k.startswith("reward_") and k != "reward_termination")
    assert reward == pytest.approx(five - penalty, abs=1e-12)
    with pytest.raises(ValueError, match="termination_penalty"):
        gym.make("WheelLeg-InSitu-v0", termination_penalty=-1.0)


TERRAINS = [
    {"terrain": "paper"},
    {"terrain": "paper-diagonal"},
    {"terrain": "hills", "terrain_kwargs": {"seed": 0}},
    {"terrain": "flat"},
    {"terrain": "slope", "terrain_kwargs": {"pitch_deg": 8.0, "roll_deg": 4.0}},
    {"terrain": np.random.default_rng(0).normal(0, 0.02, (80, 400)), "terrain_kwargs": {"cell_size_m": 0.1}},
]


@pytest.mark.parametrize("kwargs", TERRAINS, ids=["paper", "diagonal", "hills", "flat", "slope", "user"])
def test_one_second_of_random_actions_is_healthy(kwargs):
    env = gym.make("WheelLeg-Course-v0", **kwargs)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(50):
        obs, *_ = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs))
    d = env.unwrapped.data
    assert all(w.number == 0 for w in d.warning)
    for case in list(PAPER_TABLE3_START_DEG) + ["random"]:
        e = gym.make("WheelLeg-InSitu-v0", case=case)
        e.reset(seed=0)
        for _ in range(50):
            obs, *_ = e.step(e.action_space.sample())
        assert np.all(np.isfinite(obs)) and all(w.number == 0 for w in e.unwrapped.data.warning)


def test_the_codes_table3_is_the_papers():
    assert TABLE3_START_DEG == PAPER_TABLE3_START_DEG


@pytest.mark.parametrize("case", list(PAPER_TABLE3_START_DEG))
def test_insitu_starts_at_the_table3_attitude(case):
    env = gym.make("WheelLeg-InSitu-v0", case=case)
    _, info = env.reset(seed=0)
    pitch_deg, roll_deg = PAPER_TABLE3_START_DEG[case]
    roll, pitch = np.degrees(info["true_attitude"][:2])
    # measured: within 0.027 deg of the table once the robot has settled onto its wheels
    assert pitch == pytest.approx(pitch_deg, abs=0.05) and roll == pytest.approx(roll_deg, abs=0.05)
    # the attitude model, fed with sensor values, agrees with the simulation (measured: within 1.5e-4 deg)
    np.testing.assert_allclose(info["attitude_model"][:2], info["true_attitude"][:2], atol=math.radians(1e-3))


def test_stance_lengths_rejects_impossible_tilt():
    with pytest.raises(ValueError, match="stroke"):
        stance_lengths(math.radians(10), math.radians(25))


def test_virtual_leg_flag_over_a_one_sided_ramp():
    """A ramp under the right track only twists the support: a wheel lifts (virtual leg), then lands."""
    cell = 0.1
    x = np.arange(-4, 40, cell)
    y = np.arange(-3, 3 + 1e-9, cell)
    X, Y = np.meshgrid(x, y)
    h = np.where(Y < -0.1, np.clip((X - 2.0) * math.tan(math.radians(12)), 0.0, 0.25), 0.0)
    h = np.where((Y < -0.1) & (X > 9.0), np.clip(0.25 - (X - 9.0) * math.tan(math.radians(12)), 0, 0.25), h)
    env = gym.make("WheelLeg-Course-v0", terrain=h, terrain_kwargs={"cell_size_m": cell, "origin_xy_m": (-4, -3)},
                   max_episode_s=30.0, airborne_time_limit_s=0.2)
    env.reset(seed=0)
    limit = env.unwrapped.robot.airborne_time_limit_s
    flagged, cleared = set(), set()
    for _ in range(1200):
        _, _, te, tr, info = env.step(np.zeros(4))
        for i in range(4):
            if info["virtual_leg"][i]:
                assert info["airborne_time"][i] > limit
                assert info["wheel_force"][i] < env.unwrapped.robot.force_threshold_n
                flagged.add(i)
            elif i in flagged and info["airborne_time"][i] == 0.0:
                cleared.add(i)
        if te or tr:
            break
    assert flagged, "no wheel lifted off over the one-sided ramp"
    assert cleared == flagged, "a virtual-leg flag did not clear back on the ground"


def test_paper_course_with_nominal_cylinders_completes():
    env = gym.make("WheelLeg-Course-v0", terrain="paper")
    env.reset(seed=0)
    while True:
        _, _, terminated, truncated, info = env.step(np.zeros(4))
        if terminated or truncated:
            break
    assert not terminated, info["termination"]
    assert info["x_position"] >= env.unwrapped.end_x_m


@pytest.mark.parametrize("bad,match", [
    (np.array([np.nan, 0, 0, 0]), "finite"),
    (np.array([np.inf, 0, 0, 0]), "finite"),
    (np.zeros(3), r"shape \(4,\)"),
    (np.zeros((2, 4)), r"shape \(4,\)"),
])
def test_bad_actions_are_rejected(bad, match):
    env = gym.make("WheelLeg-InSitu-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.unwrapped.step(bad)


def test_bad_terrain_and_case_are_rejected():
    with pytest.raises(ValueError, match="paper"):
        gym.make("WheelLeg-Course-v0", terrain="moon")
    with pytest.raises(ValueError, match="finite"):
        gym.make("WheelLeg-Course-v0", terrain=np.full((20, 20), np.nan), terrain_kwargs={"cell_size_m": 0.1})
    with pytest.raises(ValueError, match="table3-1"):
        gym.make("WheelLeg-InSitu-v0", case="table9")
    with pytest.raises(ValueError, match="speed"):
        gym.make("WheelLeg-InSitu-v0", cylinder_speed_limit_mm_s=-1)


def test_speed_limit_kwarg_scales_the_cylinders():
    env = gym.make("WheelLeg-InSitu-v0", case="table3-1", cylinder_speed_limit_mm_s=15.0)
    obs, _ = env.reset(seed=0)
    for _ in range(25):
        obs, *_ = env.step(np.ones(4))
    speeds = OBS_LAYOUT.get(obs, "cylinder_speed")
    assert np.all(speeds <= 0.0151)
    assert env.unwrapped.model.actuator_ctrlrange[env.unwrapped.index.act_cylinder][0, 1] == pytest.approx(0.015)


def test_terrain_preview_is_opt_in():
    env = gym.make("WheelLeg-Course-v0", terrain="paper", terrain_preview=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (OBS_LAYOUT.size + 12,)
    assert env.unwrapped.observation_structure["terrain_preview"] == 12


def test_rgb_array_render_headless():
    import ctypes.util
    import subprocess
    import sys

    # skipped only where the library is absent (scripts/venv.sh installs it where it may); where it is present, any
    # failure to render is a failure
    if ctypes.util.find_library("OSMesa") is None:
        pytest.skip("no libOSMesa on this machine (scripts/venv.sh installs libosmesa6 where it runs as root)")
    code = (
        "import os; os.environ.setdefault('MUJOCO_GL', 'osmesa')\n"
        "import gymnasium as gym, wheelleg_env\n"
        "env = gym.make('WheelLeg-InSitu-v0', render_mode='rgb_array', width=160, height=120)\n"
        "env.reset(seed=0); img = env.render(); assert img.shape == (120, 160, 3), img.shape\n"
        "assert img.std() > 1.0; print('ok')\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip().splitlines()[-1:] == ["ok"], res.stderr[-3000:]


def test_climbs_the_30_degree_slope_at_full_load():
    """Table 1: 30 deg climbable slope; the wheel torque limits (250 N m) must carry 356 kg up it."""
    env = gym.make("WheelLeg-Course-v0", terrain="slope", terrain_kwargs={"pitch_deg": 30.0, "roll_deg": 0.0},
                   max_episode_s=10.0)
    env.reset(seed=0)
    x0 = float(env.unwrapped.data.qpos[0])
    while True:
        obs, _, terminated, truncated, info = env.step(np.zeros(4))
        if terminated or truncated:
            break
    assert not terminated, info["termination"]
    assert math.degrees(info["true_attitude"][1]) == pytest.approx(-30.0, abs=1.0)  # nose up
    assert info["x_position"] - x0 > 2.5
    assert OBS_LAYOUT.get(obs, "forward_speed")[0] > 0.8 * 2.0 / 3.6  # holding close to 2 km/h up the slope


def test_bench_reports_the_issue_keys():
    import json

    from wheelleg.eval.timing import bench_env

    r = bench_env("WheelLeg-Course-v0", steps=20, blocks=2)
    for key in ("env_overhead_ratio", "env_steps_per_s", "raw_physics_steps_per_s", "python_only_us_per_step"):
        assert np.isfinite(r[key]) and r[key] > 0, key
    assert r["env_physics_steps_per_s"] == pytest.approx(r["env_steps_per_s"] * r["frame_skip"])
    assert r["env_overhead_ratio_min"] <= r["env_overhead_ratio"]
    # the env's Python alone is a small part of a whole step (measured 9-17 us of ~1 ms; wall clock on a shared
    # machine, so the bound is loose, but a 10x regression of the hot path fails it)
    assert r["python_only_us_per_step"] < min(150.0, 1e6 / r["env_steps_per_s"])
    # one block: the ratio, the rates and the overhead are the same two timings, so they agree exactly
    one = bench_env("WheelLeg-Course-v0", steps=20, blocks=1)
    env_t = 20 / one["env_steps_per_s"]
    raw_t = 20 * one["frame_skip"] / one["raw_physics_steps_per_s"]
    assert one["env_overhead_ratio"] == pytest.approx(env_t / raw_t, rel=1e-9) == one["env_overhead_ratio_min"]
    assert one["python_overhead_us_per_step"] == pytest.approx((env_t - raw_t) / 20 * 1e6, rel=1e-6, abs=1e-6)
    assert r["frame_skip"] == 10 and r["physics_timestep_s"] == 0.002
    with pytest.raises(RuntimeError, match="ended after"):
        bench_env("WheelLeg-InSitu-v0", steps=400, blocks=1, duration_s=1.0)
    out = json.loads(json.dumps(r))  # the --json output is plain JSON
    assert set(out) >= {"env_overhead_ratio", "env_steps_per_s", "raw_physics_steps_per_s"}
    from wheelleg.eval.timing import bench_reset

    rr = bench_reset("WheelLeg-InSitu-v0", n=3, case="random")
    assert rr["resets"] == 3 and 0 < rr["reset_ms_p50"] <= rr["reset_ms_max"]


def test_terrain_preview_distances_and_error_model():
    d = (-0.2, 0.0, 0.5, 1.0, 2.0)
    env = gym.make("WheelLeg-Course-v0", terrain="paper", terrain_preview=True, terrain_preview_distances_m=d)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (OBS_LAYOUT.size + 4 * len(d),)
    assert env.unwrapped.observation_structure["terrain_preview"] == 4 * len(d)
    block = obs[OBS_LAYOUT.size:].reshape(4, len(d))
    np.testing.assert_allclose(block[:, 1], 0.0, atol=1e-6)  # distance 0 is the ground under the wheel itself
    # a map shifted along the heading reads the ground that far ahead; noise differs step to step
    shifted = gym.make("WheelLeg-Course-v0", terrain="paper", terrain_preview=True, terrain_preview_distances_m=(0.0, 1.0),
                       preview_error={"offset_along_m": 1.0})
    s_obs, _ = shifted.reset(seed=0)
    base = gym.make("WheelLeg-Course-v0", terrain="paper", terrain_preview=True, terrain_preview_distances_m=(0.0, 1.0, 2.0))
    b_obs, _ = base.reset(seed=0)
    b = b_obs[OBS_LAYOUT.size:].reshape(4, 3)
    np.testing.assert_allclose(s_obs[OBS_LAYOUT.size:].reshape(4, 2)[:, 1], b[:, 2] - b[:, 1], atol=1e-5)
    noisy = gym.make("WheelLeg-Course-v0", terrain="paper", terrain_preview=True, preview_error={"height_sd_m": 0.01})
    n0, _ = noisy.reset(seed=0)
    n1, *_ = noisy.step(np.zeros(4))
    assert np.std(n0[OBS_LAYOUT.size:] - n1[OBS_LAYOUT.size:]) > 0.003
    for bad in ({"terrain_preview_distances_m": []}, {"terrain_preview_distances_m": [np.nan]},
                {"preview_error": {"height_sd_m": -1.0}}, {"preview_error": {"nonsense": 1.0}}):
        with pytest.raises((ValueError, TypeError)):
            gym.make("WheelLeg-Course-v0", terrain="paper", terrain_preview=True, **bad)
    for e in (env, shifted, base, noisy):
        e.close()
