"""The realism model (``wheelleg_env.realism``, ``wheelleg_env.envs.realistic``): presets and their files, each
parameter's own stream, the ideal preset bit-identical to no realism, and each non-ideality doing what it says."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import wheelleg_env  # noqa: F401 - registers the envs
from wheelleg_env.realism import PLAUSIBLE, Param, Realism, prototype, resolve, stream, unit_of


def _ideal_with(**values: float) -> Realism:
    return Realism(name="test").replace(**values)


def _run(env_id: str, steps: int, action=None, seed: int = 3, **kwargs):
    env = gym.make(env_id, **kwargs)
    obs, _ = env.reset(seed=seed)
    rows = [obs]
    for _ in range(steps):
        obs, reward, term, trunc, info = env.step(np.zeros(4) if action is None else action)
        rows.append(np.r_[obs, reward, info["true_attitude"]])
    return env, np.array(rows[1:])


@pytest.mark.parametrize("env_id, kwargs", [("WheelLeg-Course-v0", {"terrain": "paper"}),
                                            ("WheelLeg-InSitu-v0", {"case": "table3-2"})])
def test_the_ideal_preset_is_the_env_without_realism_bit_for_bit(env_id, kwargs):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (60, 4))
    out = []
    for extra in ({}, {"realism": "ideal"}, {"realism": Realism()}):
        env = gym.make(env_id, **kwargs, **extra)
        obs, _ = env.reset(seed=5)
        rows = [obs]
        for a in actions:
            obs, r, *_ = env.step(a)
            rows.append(np.r_[obs, r])
        out.append(np.concatenate(rows))
        assert env.unwrapped._real is None
    assert np.array_equal(out[0], out[1]) and np.array_equal(out[0], out[2])


def test_presets_resolve_and_unknown_ones_are_refused(tmp_path):
    assert resolve(None).is_ideal and resolve("ideal").is_ideal
    proto = resolve("prototype")
    assert proto.name == "prototype" and proto.randomize and not proto.is_ideal
    with pytest.raises(ValueError, match="unknown realism 'prototyp'; allowed: ideal, prototype, or a preset file"):
        resolve("prototyp")
    with pytest.raises(FileNotFoundError, match="not found"):
        resolve(tmp_path / "none.yml")
    with pytest.raises(ValueError, match=r"allowed a str or PathLike or Realism or None"):
        gym.make("WheelLeg-InSitu-v0", realism=3)
    with pytest.raises(ValueError, match="give one of domain_randomization and realism"):
        gym.make("WheelLeg-InSitu-v0", realism="prototype", domain_randomization=True)


def test_every_parameter_carries_a_unit_and_a_source():
    proto = prototype()
    for name, p in proto.params.items():
        assert unit_of(name)
        assert p.source and (p.low <= p.value <= p.high)
        lo, hi = PLAUSIBLE[name]
        assert lo <= p.low and p.high <= hi
    with pytest.raises(ValueError, match="carries no unit"):
        unit_of("cylinder_delay")


def test_a_preset_file_round_trips_and_bad_files_name_the_field(tmp_path):
    proto = prototype()
    path = proto.to_yaml(tmp_path / "p.yml")
    assert Realism.from_yaml(path) == proto
    assert gym.make("WheelLeg-InSitu-v0", realism=str(path)).unwrapped.realism == proto

    def bad(text: str, match: str) -> None:
        f = tmp_path / "bad.yml"
        f.write_text(text)
        with pytest.raises(ValueError, match=match):
            Realism.from_yaml(f)

    head = "realism: 1\nname: x\nparameters:\n"
    bad(head + "  cylinder_dealy_s: {value: 0.01, unit: s}\n", "unknown parameter 'cylinder_dealy_s'; allowed:")
    bad(head + "  cylinder_delay_s: {value: 0.01}\n", r"cylinder_delay_s: missing unit \(it is 's'\)")
    bad(head + "  cylinder_delay_s: {value: 10, unit: ms}\n", "unit 'ms', but the parameter is in 's'")
    bad(head + "  cylinder_delay_s: {value: 5.0, unit: s}\n", r"outside the plausible \[0, 0.2\] s")
    bad(head + "  cylinder_delay_s: {value: 0.05, low: 0.0, high: 0.01, unit: s}\n", "must lie in its range")
    bad(head + "  cylinder_delay_s: {value: abc, unit: s}\n", "value must be a finite number")
    bad("realism: 2\n", "'realism' must be the format version 1")
    bad("realism: 1\ncolour: red\n", r"unknown key\(s\) \['colour'\]")
    bad("[1, 2", "not readable YAML")
    assert not (tmp_path / "p.yml.tmp").exists()


def test_each_parameter_draws_from_its_own_stream():
    proto = prototype()
    a = proto.draw(7)
    wider = Realism(name="w", randomize=True, params={**proto.params, "cylinder_lag_s": Param(0.03, 0.0, 0.1, "x")})
    b = wider.draw(7)
    assert a["cylinder_lag_s"] != b["cylinder_lag_s"]
    assert {k: v for k, v in a.items() if k != "cylinder_lag_s"} == {k: v for k, v in b.items() if k != "cylinder_lag_s"}
    assert proto.draw(7) == a and proto.draw(8) != a  # deterministic per seed
    assert stream(7, "x").uniform() == stream(7, "x").uniform() != stream(7, "y").uniform()


def test_soft_soil_sinks_a_standing_wheel_by_what_was_asked():
    for sink in (0.01, 0.03):
        env, _ = _run("WheelLeg-InSitu-v0", 100, case="table3-1", realism=_ideal_with(soil_sinkage_m=sink),
                      settle_s=2.0)
        u = env.unwrapped
        joints = u._real.sink_joints
        assert joints.size == 4
        sunk = np.abs(u.data.qpos[u.model.jnt_qposadr[joints]])  # the wheels' slides into the soil
        assert abs(float(np.mean(sunk)) - sink) < 0.1 * sink, (sink, sunk)
    assert gym.make("WheelLeg-InSitu-v0").unwrapped.model.nq == 27  # no slides where nothing sinks


def _cylinder_response(realism: Realism, commands: np.ndarray) -> np.ndarray:
    """Cylinder lengths (m, 4) after each of ``commands`` (actions, one per period), standing level."""
    env = gym.make("WheelLeg-InSitu-v0", case="table3-1", realism=realism)
    env.reset(seed=0)
    u = env.unwrapped
    out = []
    for a in commands:
        u.step(a)
        out.append(u.data.sensordata[u.index.cyl_len_idx].copy())
    return np.array(out)


def test_a_delay_holds_the_command_back_whole_periods():
    steps = np.zeros((8, 4))
    steps[2:] = 0.5
    plain = _cylinder_response(_ideal_with(cylinder_quantum_m=1e-9), steps)
    delayed = _cylinder_response(_ideal_with(cylinder_delay_s=0.04, cylinder_quantum_m=1e-9), steps)
    moved = lambda L: int(np.argmax(np.abs(L - L[0]).max(axis=1) > 2e-4))  # noqa: E731
    assert moved(delayed) == moved(plain) + 2  # 40 ms = two 20 ms periods


def test_deadband_and_backlash_swallow_small_and_reversing_commands():
    slow = np.full((10, 4), 0.01)  # 0.3 mm/s, under a 0.5 mm/s start speed
    L = _cylinder_response(_ideal_with(cylinder_deadband_m_s=5e-4), slow)
    assert np.abs(L[-1] - L[0]).max() < 5e-5
    play = 0.001
    out_and_back = np.r_[np.full((10, 4), 0.5), np.full((10, 4), -0.5)]  # 15 mm/s for 0.2 s, then back
    with_play = _cylinder_response(_ideal_with(cylinder_backlash_m=play), out_and_back)
    without = _cylinder_response(_ideal_with(), out_and_back)
    # after the reversal the rod stands still until the screw has crossed the play
    assert np.abs(with_play[11] - with_play[9]).max() < 2e-4 < np.abs(without[11] - without[9]).max()
    # moving either way the rod trails the screw by half the play: out and back it ends half the play short
    assert np.allclose(with_play[-1] - without[-1], play / 2, atol=2e-4)


def test_an_attitude_bias_the_sensor_cannot_see_is_what_levelling_leaves():
    from wheelleg.baselines import make_controller

    bias = math.radians(1.0)
    env = gym.make("WheelLeg-InSitu-v0", case="table3-2", realism=_ideal_with(imu_bias_rad=bias))
    obs, _ = env.reset(seed=0)
    ctrl = make_controller("exact", env.unwrapped.robot)
    for _ in range(300):
        obs, _, term, _, info = env.step(ctrl.predict(obs)[0])
    roll, pitch = info["true_attitude"][:2]
    # the controller levels what it reads, so the body ends at minus the bias on each axis
    assert abs(roll + bias) < math.radians(0.1) and abs(pitch + bias) < math.radians(0.1)
    assert abs(obs[0]) < math.radians(0.05) and abs(obs[1]) < math.radians(0.05)


def test_the_prototype_draws_differ_by_seed_and_repeat_by_seed():
    a = _run("WheelLeg-InSitu-v0", 30, case="table3-3", realism="prototype", seed=11)[1]
    b = _run("WheelLeg-InSitu-v0", 30, case="table3-3", realism="prototype", seed=11)[1]
    c = _run("WheelLeg-InSitu-v0", 30, case="table3-3", realism="prototype", seed=12)[1]
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_prototype_fit_reads_table3_and_says_what_the_times_imply():
    from wheelleg.eval import prototype_fit as pf

    runs = pf.run_table3("exact", "prototype", seeds=[pf.FIT_SEED_BASE], episode_s=3.0)
    s = pf.summary(runs)
    assert set(s["per_case"]) == {"table3-1", "table3-2", "table3-3", "table3-4", "table3-5"}
    # the error left is the sensor's bias (prototype: each axis uniform in +-1.7 deg), never the start's tilt
    assert 0.0 < s["abs_pitch_deg"] < 1.8 and 0.0 < s["abs_roll_deg"] < 1.8
    assert s["min_time_s"] == pytest.approx(1.73, abs=0.01)  # the five starts' speed-limit minimum, mean
    assert "below the speed-limit minimum" in pf.time_verdict(s)
    table = pf.side_by_side(s)
    assert table.count("\n") == 7 and "| table3-4 | +1.1 / -0.7 |" in table


def test_episode_figures_read_the_final_attitude_and_the_time_it_was_reached():
    from types import SimpleNamespace

    from wheelleg.eval.prototype_fit import episode_figures

    t = np.arange(0, 4.0, 0.02)
    pitch = np.radians(np.where(t < 1.5, 10.0 * (1 - t / 1.5), 0.0) + 0.8)  # levels to 0.8 deg at 1.5 s
    trace = SimpleNamespace(time_s=t, pitch_rad=pitch, roll_rad=np.zeros_like(t))
    f = episode_figures(trace, 0.02)
    assert f["pitch_deg"] == pytest.approx(0.8) and f["roll_deg"] == pytest.approx(0.0)
    assert f["time_s"] == pytest.approx(1.5 - 1.5 * 0.5 / 10.0, abs=0.021)  # within 0.5 deg of the end


def test_deploy_and_sim_robot_take_a_realism_preset(tmp_path, capsys):
    from wheelleg.cli import main

    report = tmp_path / "run.json"
    assert main(["deploy", "--controller", "exact", "--sim", "--sim-case", "table3-2", "--duration", "4",
                 "--realism", "prototype", "--seed", "3", "--json", str(report)]) == 0
    import json

    r = json.loads(report.read_text())
    assert r["safe_stops"] == [] and abs(r["final_abs_roll_deg"]) < 0.5  # level as the robot's sensor reads it
    # the bus carries the sensor's errors: the body itself ends off by the attitude sensor's bias (<= 1.7 deg)
    true_roll, read_roll = r["sim"]["true_final_roll_deg"], r["final_roll_deg"]
    assert 0.05 < abs(true_roll - read_roll) < 1.8
    assert main(["deploy", "--controller", "exact", "--duration", "1", "--realism", "prototype"]) == 2
    assert "--realism is for --sim" in capsys.readouterr().err
    assert main(["sim-robot", "--duration", "1", "--realism", "nope"]) == 2
    assert "unknown realism 'nope'" in capsys.readouterr().err


def test_the_env_manual_lists_every_parameter_with_the_prototypes_value():
    import re

    from wheelleg_env.envs.course_v0 import WheelLegCourseEnv

    text = WheelLegCourseEnv.__doc__
    proto = prototype()
    for name in PLAUSIBLE:
        assert f"`{name}`" in text, name
    rows = {m.group(1): m.group(2) for m in re.finditer(r"\| `(\w+)` \| ([^|]+) \|", text)}
    for name, shown in rows.items():
        if name not in proto.params:
            continue
        v = proto[name].value
        unit = "deg" if name.endswith("_rad") else None
        first = float(shown.split()[0])
        assert first == pytest.approx(math.degrees(v) if unit else v, rel=1e-6), (name, shown, v)


@pytest.mark.slow
def test_the_prototype_reproduces_table3s_mean_errors_with_the_papers_controller():
    """The targets: mean final |pitch| 0.8 +- 0.2 deg, |roll| 1.0 +- 0.25 deg over 20 seeds of each trial (the
    paper's times are below the speed-limit minimum: the time is only checked to lie above it)."""
    from wheelleg.eval import prototype_fit as pf

    seeds = range(pf.FIT_SEED_BASE, pf.FIT_SEED_BASE + 20)
    s = pf.summary(pf.run_table3("paper", "prototype", seeds))
    assert 0.6 <= s["abs_pitch_deg"] <= 1.0 and 0.75 <= s["abs_roll_deg"] <= 1.25, s
    assert s["min_time_s"] <= s["time_s"] <= s["min_time_s"] + 0.5


def test_the_attitude_model_on_level_ground_reads_the_body_and_not_the_sensors_bias():
    from wheelleg.baselines import make_controller
    from wheelleg_env import kinematics
    from wheelleg_env.sensors import OBS_LAYOUT

    bias = math.radians(1.5)
    env = gym.make("WheelLeg-InSitu-v0", case="table3-3", realism=_ideal_with(imu_bias_rad=bias))
    obs, _ = env.reset(seed=0)
    obs, _, _, _, info = env.step(np.zeros(4))
    roll, pitch = kinematics.attitude_on_level_ground(OBS_LAYOUT.get(obs, "cylinder_length"),
                                                      OBS_LAYOUT.get(obs, "arm_angle"))
    true_roll, true_pitch = info["true_attitude"][:2]
    assert abs(roll - true_roll) < math.radians(0.02) and abs(pitch - true_pitch) < math.radians(0.02)
    assert abs(obs[0] - true_roll - bias) < math.radians(0.02)  # the sensor reads the bias on top
    ctrl = make_controller("exact", env.unwrapped.robot, attitude_source="legs")
    for _ in range(200):
        obs, _, _, _, info = env.step(ctrl.predict(obs)[0])
    assert np.all(np.abs(info["true_attitude"][:2]) < math.radians(0.05))  # level, whatever the sensor's bias
    with pytest.raises(ValueError, match="unknown attitude_source 'gps'"):
        make_controller("exact", None, attitude_source="gps")
