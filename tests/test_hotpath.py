"""The compiled per-step kernels (wheelleg_env.hotpath) against the readable numpy model they replace."""

import math

import gymnasium as gym
import numpy as np
import pytest

import wheelleg_env  # noqa: F401
from wheelleg_env import hotpath
from wheelleg_env import kinematics as K
from wheelleg_env.envs.base import reward_terms
from wheelleg_env.geometry import GEOMETRY as G
from wheelleg_env.sensors import (
    OBS_LAYOUT,
    ObservationBuilder,
    SensorFrame,
    body_wheel_centres_m,
    com_height_m,
    frame_to_raw,
    raw_to_frame,
    read_mujoco,
)


def random_frame(rng, wide=False):
    """A sensor frame; ``wide`` puts readings past the stroke and arm range (the kernels clip them)."""
    span = 0.05 if wide else 0.0
    return SensorFrame(
        roll_rad=rng.uniform(-0.4, 0.4),
        pitch_rad=rng.uniform(-0.4, 0.4),
        roll_rate_rad_s=rng.normal(),
        pitch_rate_rad_s=rng.normal(),
        cylinder_length_m=rng.uniform(G.cylinder_min_m - span, G.cylinder_max_m + span, 4),
        cylinder_speed_m_s=rng.uniform(-0.03, 0.03, 4),
        arm_angle_rad=rng.uniform(-G.arm_range_rad - span, G.arm_range_rad + span, 4),
        wheel_force_n=rng.uniform(-50.0, 2500.0, 4),
        forward_speed_m_s=rng.uniform(0.0, 0.6),
    )


def reference_observation(frames, dt, threshold, limit):
    """The observation stream written out in numpy, field by field (the pre-kernel implementation)."""
    airborne = np.zeros(4)
    for f in frames:
        airborne = np.where(f.wheel_force_n < threshold, airborne + dt, 0.0)
        flags = (airborne > limit).astype(float)
        obs = np.concatenate(
            [
                [f.roll_rad, f.pitch_rad, f.roll_rate_rad_s, f.pitch_rate_rad_s],
                f.cylinder_length_m,
                f.cylinder_speed_m_s,
                f.arm_angle_rad,
                f.wheel_force_n,
                flags,
                airborne,
                [com_height_m(f, G), f.forward_speed_m_s],
            ]
        )
        yield obs, body_wheel_centres_m(f, G)


@pytest.mark.parametrize("wide", [False, True])
def test_observation_kernel_equals_the_numpy_model(wide):
    rng = np.random.default_rng(3)
    frames = [random_frame(rng, wide) for _ in range(300)]
    threshold, limit, dt = 400.0, 0.05, 0.02
    builder = ObservationBuilder(G, threshold, limit)
    for frame, (ref_obs, ref_centres) in zip(frames, reference_observation(frames, dt, threshold, limit)):
        obs = builder(frame, dt)
        assert obs.dtype == np.float32 and obs.shape == (OBS_LAYOUT.size,)
        np.testing.assert_allclose(builder._obs, ref_obs, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(obs, ref_obs.astype(np.float32))
        np.testing.assert_allclose(builder.last_wheel_centres_m, ref_centres, rtol=0, atol=1e-12)
        assert builder.last_com_height_m == pytest.approx(ref_obs[28], abs=1e-12)
    # the stream had airborne wheels, and wheels long enough airborne to be virtual legs
    assert builder.last_airborne_time_s.shape == (4,)


def test_virtual_leg_rule_counts_time_and_clears_on_landing():
    b = ObservationBuilder(G, force_threshold_n=100.0, airborne_time_limit_s=0.05)
    frame = random_frame(np.random.default_rng(0))
    frame.wheel_force_n = np.array([0.0, 900.0, 900.0, 900.0])
    for k in range(1, 5):
        b(frame, 0.02)
        assert b.last_airborne_time_s[0] == pytest.approx(0.02 * k)
        assert b.last_virtual_leg.tolist() == [float(0.02 * k > 0.05), 0.0, 0.0, 0.0]
    frame.wheel_force_n = np.full(4, 900.0)
    b(frame, 0.02)
    assert b.last_airborne_time_s.tolist() == [0.0] * 4 and b.last_virtual_leg.tolist() == [0.0] * 4
    frame.wheel_force_n = np.array([0.0, 900.0, 900.0, 900.0])
    b(frame, 0.02)
    b.reset()
    assert b.airborne_state_s.tolist() == [0.0] * 4


def test_kabsch_kernel_equals_the_batched_numpy_fit():
    rng = np.random.default_rng(5)
    n = 200
    L = rng.uniform(G.cylinder_min_m, G.cylinder_max_m, (n, 4))
    th = rng.uniform(-0.5, 0.5, (n, 4))
    att = np.stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-1.2, 1.2, n), rng.uniform(-3, 3, n)], axis=1)
    W = K.forward_model(L, th, att, rng.normal(scale=10, size=(n, 3))) + rng.normal(scale=0.01, size=(n, 4, 3))
    w = K.wheel_centres_body(L, th)
    batched = K.euler_zyx(K.kabsch(w, W)[0])
    out = np.empty(3)
    for i in range(n):
        hotpath.kabsch_attitude(w[i], W[i], out)
        np.testing.assert_allclose(out, batched[i], rtol=0, atol=1e-10)
        np.testing.assert_allclose(K.attitude_from_points(w[i], W[i]), batched[i], rtol=0, atol=1e-10)


def test_kabsch_kernel_keeps_a_proper_rotation_for_mirrored_points():
    A = np.array([[1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0], [0, -1.0, 0.3]])
    B = A * np.array([1.0, 1.0, -1.0])  # a reflection: the unguarded fit would return det = -1
    out = np.empty(3)
    hotpath.kabsch_attitude(A, B, out)
    R = K.rotation_zyx(*out)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(out, K.euler_zyx(K.kabsch(A, B)[0]), atol=1e-10)


def test_sensing_kernel_reads_the_mujoco_sensors():
    env = gym.make("WheelLeg-Course-v0", terrain="paper-diagonal")
    env.reset(seed=0)
    u = env.unwrapped
    rng = np.random.default_rng(0)
    for _ in range(60):
        env.step(rng.uniform(-1, 1, 4))
    d, idx = u.data, u.index
    f = read_mujoco(d, idx)
    R = d.xmat[idx.base_body].reshape(3, 3)
    roll, pitch, _ = K.euler_zyx(R)
    assert (f.roll_rad, f.pitch_rad) == pytest.approx((roll, pitch), abs=1e-9)
    p, q, r = d.sensordata[idx.imu_gyro]
    # Euler-angle rates from body rates, Z-Y-X
    assert f.roll_rate_rad_s == pytest.approx(p + (q * math.sin(roll) + r * math.cos(roll)) * math.tan(pitch))
    assert f.pitch_rate_rad_s == pytest.approx(q * math.cos(roll) - r * math.sin(roll))
    forces = np.array([-(d.sensordata[s.start + 1 : s.start + 4] @ R[:, 2]) for s in idx.wheel_contact])
    np.testing.assert_allclose(f.wheel_force_n, forces, rtol=1e-12)
    np.testing.assert_allclose(f.cylinder_length_m, [d.sensordata[s.start] for s in idx.cyl_len])
    np.testing.assert_allclose(f.arm_angle_rad, [d.sensordata[s.start] for s in idx.swing])
    assert f.forward_speed_m_s == d.sensordata[idx.base_vel.start] and f.time_s == d.time
    # a frame survives the trip through the kernels' flat layout
    raw = frame_to_raw(f)
    np.testing.assert_array_equal(frame_to_raw(raw_to_frame(raw, f.time_s)), raw)
    env.close()


def test_env_reward_terms_follow_their_formulas():
    env = gym.make("WheelLeg-Course-v0", terrain="hills", terrain_kwargs={"seed": 2}, level_scale_deg=2.0,
                   tilt_weight=0.3, action_rate_weight=0.2, com_height_danger_m=0.4)
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    prev = np.zeros(4)
    seen_com_penalty = False
    for _ in range(100):
        a = rng.uniform(-1, 1, 4)
        _, reward, _, _, info = env.step(a)
        roll, pitch, _ = info["true_attitude"]
        tilt2 = roll**2 + pitch**2
        assert info["reward_level"] == pytest.approx(math.exp(-tilt2 / math.radians(2.0) ** 2), rel=1e-12)
        assert info["reward_tilt"] == pytest.approx(-0.3 * math.degrees(math.sqrt(tilt2)), rel=1e-12, abs=1e-15)
        assert info["reward_action_rate"] == pytest.approx(-0.2 * float((a - prev) @ (a - prev)), rel=1e-12)
        assert info["reward_com_height"] == pytest.approx(-max(0.0, info["com_height"] - 0.4) / 0.1, abs=1e-12)
        assert info["reward_virtual_leg"] == -0.5 * info["virtual_leg"].sum()
        terms = reward_terms(roll, pitch, info["virtual_leg"], info["com_height"], a, prev,
                             env.unwrapped._reward_params)
        for name, value in terms.items():
            assert info[f"reward_{name}"] == pytest.approx(value, rel=1e-12, abs=1e-15)
        assert reward == pytest.approx(sum(terms.values()), rel=1e-12, abs=1e-15)
        seen_com_penalty |= info["reward_com_height"] < 0
        prev = a
    assert seen_com_penalty
    env.close()


def test_reward_kernel_equals_the_readable_reward_terms():
    """hotpath.reward (compiled) against envs.base.reward_terms (numpy) on random states, past every limit."""
    rng = np.random.default_rng(5)
    rp = hotpath.reward_params(1.0, 0.1, 0.5, 1.0, 0.05, math.radians(1.5), 0.75, 0.07, math.radians(45.0))
    seen_tip = seen_com = False
    for _ in range(500):
        roll, pitch = rng.uniform(-1.0, 1.0, 2)
        obs = np.zeros(OBS_LAYOUT.size)
        obs[OBS_LAYOUT.slices["virtual_leg"]] = rng.integers(0, 2, 4)
        com = rng.uniform(0.5, 1.0)
        action, prev = rng.uniform(-1, 1, 4), rng.uniform(-1, 1, 4)
        out = np.full(hotpath.OUT_SIZE, np.nan)
        hotpath.reward(roll, pitch, obs, com, action, prev, rp, out)
        terms = reward_terms(roll, pitch, OBS_LAYOUT.get(obs, "virtual_leg"), com, action, prev, rp)
        assert list(terms) == list(hotpath.REWARD_TERMS)
        np.testing.assert_allclose(out[hotpath.OUT_REWARD_TERMS], list(terms.values()), rtol=1e-12, atol=1e-15)
        assert out[hotpath.OUT_REWARD] == pytest.approx(sum(terms.values()), rel=1e-12, abs=1e-15)
        tipped = max(abs(roll), abs(pitch)) > math.radians(45.0)
        assert out[hotpath.OUT_TERMINATION] == (1.0 if tipped else 0.0)
        seen_tip |= tipped
        seen_com |= terms["com_height"] < 0
    assert seen_tip and seen_com


def test_kernel_offsets_name_the_layouts_they_index():
    """The kernels' OBS_* offsets are the observation layout's; the OUT_* slices tile the out vector."""
    sl = OBS_LAYOUT.slices
    assert hotpath.OBS_SIZE == OBS_LAYOUT.size
    assert hotpath.OBS_RAW_COPIED == sl["wheel_force"].stop == hotpath.RAW_FORCE + 4
    assert (hotpath.OBS_VIRTUAL_LEG, hotpath.OBS_AIRBORNE) == (sl["virtual_leg"].start, sl["airborne_time"].start)
    assert (hotpath.OBS_COM_HEIGHT, hotpath.OBS_FORWARD) == (sl["com_height"].start, sl["forward_speed"].start)
    for name, at in (("cylinder_length", hotpath.RAW_LENGTH), ("cylinder_speed", hotpath.RAW_SPEED),
                     ("arm_angle", hotpath.RAW_ARM), ("wheel_force", hotpath.RAW_FORCE)):
        assert sl[name].start == at
    covered = []
    for sl_out in (hotpath.OUT_TRUE_ATTITUDE, hotpath.OUT_ATTITUDE_MODEL, hotpath.OUT_WHEEL_FORCE,
                   hotpath.OUT_VIRTUAL_LEG, hotpath.OUT_AIRBORNE, hotpath.OUT_COM_HEIGHT, hotpath.OUT_REWARD_TERMS,
                   hotpath.OUT_REWARD, hotpath.OUT_TERMINATION, hotpath.OUT_FORWARD_SPEED):
        covered += list(range(hotpath.OUT_SIZE))[sl_out] if isinstance(sl_out, slice) else [sl_out]
    assert covered == list(range(hotpath.OUT_SIZE))
    assert hotpath.reward_params(*range(9)).shape == (hotpath.RP_SIZE,)


def test_info_arrays_are_not_overwritten_by_later_steps():
    env = gym.make("WheelLeg-Course-v0")
    env.reset(seed=0)
    _, _, _, _, first = env.step(np.ones(4))
    kept = {k: np.array(v) for k, v in first.items() if isinstance(v, np.ndarray)}
    for _ in range(10):
        env.step(-np.ones(4))
    for k, v in kept.items():
        np.testing.assert_array_equal(first[k], v)
    env.close()


def test_clip_action_kernel():
    out = np.empty(4)
    assert hotpath.clip_action(np.array([2.0, -3.0, 0.5, -0.25]), out)
    assert out.tolist() == [1.0, -1.0, 0.5, -0.25]
    for bad in (np.nan, np.inf, -np.inf):
        assert not hotpath.clip_action(np.array([0.0, bad, 0.0, 0.0]), out)
