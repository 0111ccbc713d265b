"""Env arguments and reset options checked at the door; MuJoCo warnings routed to Python; wheel loads physical.

The property test draws keyword arguments, valid and invalid, and asks for one of two outcomes: a clear
:class:`EnvArgumentError` that names one of the arguments it was given (and says what is allowed), or an env
that resets and steps with finite observations and rewards. Anything else (another exception, a NaN reward,
a warning from MuJoCo) fails it.
"""

from __future__ import annotations

import math
import os
import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import wheelleg_env  # noqa: F401  (registers the envs)
from wheelleg_env import terrain as T
from wheelleg_env.envs.base import DomainRandomization
from wheelleg_env.envs import insitu_v0
from wheelleg_env.envs.checks import EnvArgumentError, Real
from wheelleg_env.envs.mujoco_log import MujocoWarning

BAD_VALUES = [math.nan, math.inf, -math.inf, -1.0, 0, 1e9, "2", None, True, [1.0], {"a": 1}, object()]


def _valid(rule):
    """A strategy of values the rule allows."""
    if isinstance(rule, Real):
        lo = rule.lo if not rule.lo_open else rule.lo + max(1e-6, 1e-6 * abs(rule.hi - rule.lo))
        hi = rule.hi if not rule.hi_open else rule.hi - max(1e-6, 1e-6 * abs(rule.hi - rule.lo))
        if rule.integer:
            return st.integers(int(math.ceil(lo)), min(int(hi), 64))
        return st.floats(lo, min(hi, 1e3), allow_nan=False, allow_infinity=False)
    if type(rule).__name__ == "Flag":
        return st.sampled_from([False, True] + ([DomainRandomization()] if rule.also else []))
    if type(rule).__name__ == "Choice":
        return st.sampled_from(list(rule.choices))
    return st.nothing()


#: Arguments the property test varies: cheap to build (no rendering, the geometry and terrain left out).
VARIED = ("cylinder_speed_limit_mm_s", "airborne_force_fraction", "airborne_time_limit_s", "com_height_danger_m",
          "level_weight", "level_scale_deg", "tilt_weight", "virtual_leg_weight", "com_height_weight",
          "com_height_scale_m", "action_rate_weight", "terrain_preview", "domain_randomization", "settle_s", "case", "duration_s")
RULES = insitu_v0.ARGUMENTS


@st.composite
def kwargs_strategy(draw):
    names = draw(st.lists(st.sampled_from(VARIED), min_size=1, max_size=4, unique=True))
    out = {}
    for name in names:
        rule = RULES[name]
        if name == "case":
            out[name] = draw(st.sampled_from(["table3-1", "random", "table9", 3]))
        elif name == "settle_s":
            out[name] = draw(st.one_of(st.floats(0.0, 0.3), st.sampled_from(BAD_VALUES)))
        else:
            out[name] = draw(st.one_of(_valid(rule), st.sampled_from(BAD_VALUES)))
    return out


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kwargs=kwargs_strategy())
def test_env_kwargs_property_clear_error_or_working_env(kwargs):
    try:
        env = gym.make("WheelLeg-InSitu-v0", **kwargs)
    except EnvArgumentError as exc:
        msg = str(exc)
        assert any(f"{name}=" in msg for name in kwargs), msg
        assert "allowed" in msg
        bad = [n for n, v in kwargs.items() if not RULES[n].ok(v)]
        assert bad, f"refused valid kwargs {kwargs}: {msg}"
        return
    bad = [n for n, v in kwargs.items() if not RULES[n].ok(v)]
    assert not bad, f"accepted invalid {bad} in {kwargs}"
    with warnings.catch_warnings():
        warnings.simplefilter("error", MujocoWarning)
        obs, info = env.reset(seed=0)
        assert np.all(np.isfinite(obs))
        for _ in range(3):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert np.all(np.isfinite(obs)) and math.isfinite(reward)
    env.close()


@pytest.mark.parametrize("kwargs, name", [
    ({"level_scale_deg": 0}, "level_scale_deg"),  # was ZeroDivisionError at reset()
    ({"level_weight": math.nan}, "level_weight"),  # was a NaN reward every step
    ({"speed_kmh": "2"}, "speed_kmh"),  # was "'<' not supported between 'float' and 'str'"
    ({"domain_randomization": "yes"}, "domain_randomization"),  # was AttributeError
    ({"max_episode_s": -1}, "max_episode_s"),  # accepted
    ({"max_episode_s": 0}, "max_episode_s"),
    ({"max_episode_s": math.nan}, "max_episode_s"),
    ({"settle_s": -1}, "settle_s"),
    ({"settle_s": 1e6}, "settle_s"),  # no upper bound before
    ({"com_height_danger_m": -1}, "com_height_danger_m"),
    ({"render_mode": "bogus"}, "render_mode"),
    ({"width": 0}, "width"),
    ({"width": 64.5}, "width"),
    ({"terrain_preview": "no"}, "terrain_preview"),
    ({"random_start": 1}, "random_start"),
    ({"cylinder_speed_limit_mm_s": -1}, "cylinder_speed_limit_mm_s"),
])
def test_the_issues_bad_arguments_are_refused_by_name(kwargs, name):
    with pytest.raises(EnvArgumentError, match=f"{name}=.*allowed"):
        gym.make("WheelLeg-Course-v0", terrain="flat", **kwargs)


@pytest.mark.parametrize("options, match", [
    ({"pitch_deg": math.nan}, "pitch_deg=nan"),  # was a MuJoCo QPOS warning and the episode went on
    ({"roll_deg": math.inf}, "roll_deg=inf"),
    ({"pitch_deg": "3"}, "pitch_deg='3'"),
    ({"pitch_deg": 80.0}, r"\[-45, 45\]"),
    ({"case": "table9"}, "case='table9'"),
    ({"case": 1}, "case=1"),
    ({"speed": 3}, "unknown reset option"),
])
def test_insitu_reset_options_are_checked(options, match):
    env = gym.make("WheelLeg-InSitu-v0")
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options=options)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1)
    env.reset(seed=0, options={"pitch_deg": 5.0, "roll_deg": None})  # a valid request still works


def test_course_reset_takes_no_options():
    env = gym.make("WheelLeg-Course-v0", terrain="flat")
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=0, options={"pitch_deg": 3})


def test_mujoco_warnings_become_python_warnings_and_no_log_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    env = gym.make("WheelLeg-InSitu-v0", case="table3-1")
    env.reset(seed=0)
    _, _, _, _, before = env.step(np.zeros(4))
    env.unwrapped.data.qpos[2] = math.nan  # MuJoCo resets the state and warns
    with pytest.warns(MujocoWarning, match="QPOS"):
        _, _, _, _, info = env.step(np.zeros(4))
    assert info["mujoco_warnings"] == before["mujoco_warnings"] + 1
    assert not os.path.exists(tmp_path / "MUJOCO_LOG.TXT") and os.listdir(tmp_path) == []


def _pothole_course() -> T.Terrain:
    """Flat ground with 0.3 m deep, steep-sided potholes under the wheels' tracks."""
    base = T.flat(length_m=30.0, width_m=6.0)
    h = np.array(base.heights_m)
    xs = base.origin_xy_m[0] + np.arange(h.shape[1]) * base.cell_size_m
    ys = base.origin_xy_m[1] + np.arange(h.shape[0]) * base.cell_size_m
    X, Y = np.meshgrid(xs, ys)
    for cx, cy in ((4.0, 0.6), (8.0, -0.6), (12.0, 0.6), (16.0, -0.6)):
        h[(np.abs(X - cx) < 0.2) & (np.abs(Y - cy) < 0.45)] = -0.3
    return T.Terrain(name="potholes", heights_m=h, cell_size_m=base.cell_size_m, origin_xy_m=base.origin_xy_m,
                     start_x_m=0.0, end_x_m=base.end_x_m, description="potholes")


def test_wheel_loads_are_compression_only_on_potholes():
    env = gym.make("WheelLeg-Course-v0", terrain=_pothole_course())
    env.reset(seed=0)
    loads, airborne_seen = [], False
    for _ in range(1200):  # 24 s at 2 km/h: through all four potholes
        obs, _, terminated, truncated, info = env.step(np.zeros(4))
        loads.append(np.array(info["wheel_force"]))
        assert np.array_equal(env.unwrapped.robot.layout.get(obs, "wheel_force"), np.float32(loads[-1]))
        airborne_seen |= bool(np.any(loads[-1] == 0.0))
        if terminated or truncated:
            break
    loads = np.array(loads)
    assert loads.min() >= 0.0  # a load cell along the fork reads compression only
    assert airborne_seen and loads.max() > 0  # the potholes were met: wheels unloaded, then loaded again


def test_the_load_cell_reading_clips_a_pull_to_zero():
    """The kernel itself: a contact force pulling along the fork reads 0, a push reads its axial part."""
    from wheelleg_env import hotpath

    env = gym.make("WheelLeg-InSitu-v0", case="table3-1").unwrapped
    env.reset(seed=0)
    sd = env.data.sensordata.copy()
    xmat = np.eye(3).ravel()  # body level: the fork's axis is world z
    sidx = env.index.hot_sensor_index
    raw = np.zeros(hotpath.RAW_SIZE)
    for i, fz in enumerate((-500.0, 500.0, -20.0, 0.0)):  # the force on the tyre (world): -z pushes it up
        f = sidx[15 + i]
        sd[f : f + 3] = (300.0, 0.0, fz)
    hotpath.sense_mujoco(sd, xmat, sidx, raw)
    assert list(raw[hotpath.RAW_FORCE : hotpath.RAW_FORCE + 4]) == [500.0, 0.0, 20.0, 0.0]
