"""The realistic track (``wheelleg.eval.track``), the benchmark's second track, and what the scripted controllers
field on the robot as built: the attitude estimates (``wheelleg.baselines.attitude``) and their variants by name
(``exact[attitude_source=legs]``)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import wheelleg_env  # noqa: F401 - registers the envs
from wheelleg.baselines import make_controller
from wheelleg.eval.scenarios import TABLE3_CASES, get_scenario
from wheelleg.eval.track import (REALISTIC_SEED_BASE, base_name, check_track, realistic_scenario, track_comparison,
                                 track_lines, track_of)
from wheelleg.learned.predictor import ControllerSpec
from wheelleg_env.realism import Realism


def test_a_realistic_scenario_draws_a_robot_per_episode_at_seeds_of_its_own():
    table3 = realistic_scenario(get_scenario("insitu-table3"), "prototype", 20)
    assert table3.name == "insitu-table3@prototype" and track_of(table3) == "realistic"
    assert len(table3.episodes) == 5 * 20 and base_name(table3.name) == "insitu-table3"
    assert {e.reset_options["case"] for e in table3.episodes} == set(TABLE3_CASES)
    seeds = [e.reset_seed for e in table3.episodes]
    assert len(set(seeds)) == len(seeds) and min(seeds) >= 8 * REALISTIC_SEED_BASE
    course = realistic_scenario(get_scenario("course-paper"), "prototype", 20)
    assert [e.reset_seed for e in course.episodes] == list(range(REALISTIC_SEED_BASE, REALISTIC_SEED_BASE + 20))
    assert course.env_kwargs["realism"] == "prototype" and course.env_kwargs["terrain"] == "paper"
    suite = realistic_scenario(get_scenario("field-suite"), "prototype", 20)
    fields = [e.reset_options["field_seed"] for e in suite.episodes]
    pairs = list(zip(fields, [e.reset_options["family"] for e in suite.episodes]))
    assert len(suite.episodes) == 24 and len(set(pairs)) == 12  # the twelve fields twice each
    assert all(pairs.count(p) == 2 for p in pairs)
    # the seeds of training (below 1000) and of the ideal evaluation's starts never appear
    assert min(e.reset_seed for e in suite.episodes) >= REALISTIC_SEED_BASE
    assert track_of(get_scenario("course-paper")) == "ideal"


def test_bad_track_settings_are_refused_naming_what_is_allowed():
    with pytest.raises(ValueError, match="track must be one of both, ideal, realistic; got 'real'"):
        check_track("real", 20)
    with pytest.raises(ValueError, match="realistic seeds must be an integer >= 1"):
        check_track("both", 0)
    with pytest.raises(ValueError, match="unknown realism 'protoype'"):
        realistic_scenario(get_scenario("course-paper"), "protoype")


def test_the_benchmark_sets_both_tracks_side_by_side(tmp_path):
    from wheelleg.eval.benchmark import run_benchmark

    bench = run_benchmark(controllers=["pid", "exact[attitude_source=legs]"], scenarios=["insitu-table3"],
                          episodes=2, max_episode_s=2.5, out_dir=tmp_path, progress=False, realistic_seeds=3,
                          include_policies=False, workers=1)
    names = [(r.scenario.name, r.controller) for r in bench.results]
    assert names == [("insitu-table3", "pid"), ("insitu-table3", "exact[attitude_source=legs]"),
                     ("insitu-table3@prototype", "pid"), ("insitu-table3@prototype", "exact[attitude_source=legs]")]
    data = json.loads((tmp_path / "benchmark.json").read_text())
    comp = data["tracks"]["insitu-table3"]
    assert comp["realistic_scenario"] == "insitu-table3@prototype"
    row = comp["controllers"]["pid"]
    assert row["realistic"]["final_window_abs_pitch_deg"]["n"] == 2 * 3 and row["ideal_counts"]["episodes"] == 2
    assert row["degradation"]["final_window_abs_pitch_deg"] == pytest.approx(
        row["realistic"]["final_window_abs_pitch_deg"]["mean"] - row["ideal"]["final_window_abs_pitch_deg"]["mean"])
    # the realistic in-situ result carries intervals of its own metrics; the ideal one none (not seeded)
    realistic = [r for r in data["results"] if r["scenario"] == "insitu-table3@prototype"][0]
    assert "leveled_by_3s" in realistic["intervals"] and "intervals" not in data["results"][0]
    assert data["config"]["track"] == "both" and data["config"]["realistic_seeds"] == 3
    report = (tmp_path / "REPORT.md").read_text()
    assert "## The robot as built: ideal and realistic tracks side by side" in report
    assert "### insitu-table3 -> insitu-table3@prototype" in report
    # the ideal track alone is the benchmark as it was: no realistic scenario, no comparison
    ideal = run_benchmark(controllers=["pid"], scenarios=["insitu-table3"], episodes=1, max_episode_s=1.0,
                          out_dir=tmp_path / "ideal", progress=False, include_policies=False, track="ideal")
    assert [r.scenario.name for r in ideal.results] == ["insitu-table3"]
    assert json.loads((tmp_path / "ideal" / "benchmark.json").read_text())["tracks"] == {}


def test_the_comparison_says_which_pairs_change_order_and_whether_their_intervals_part():
    from wheelleg.eval.runner import evaluate

    ideal = get_scenario("insitu-table3", episodes=1, max_episode_s=3.0)
    real = realistic_scenario(ideal, Realism(name="biased").replace(imu_bias_rad=math.radians(1.5)), 1)
    results = [evaluate(ControllerSpec.parse(c), sc, progress=False)
               for sc in (ideal, real) for c in ("exact", "exact[attitude_source=legs]")]
    comp = track_comparison(results)["insitu-table3"]
    real_pitch = {c: comp["controllers"][c]["realistic"]["final_window_abs_pitch_deg"]["mean"]
                  for c in ("exact", "exact[attitude_source=legs]")}
    # a bias the sensor cannot see: the sensor-led controller ends ~ the bias off, the legs-led one level
    assert real_pitch["exact"] > 0.5 and real_pitch["exact[attitude_source=legs]"] < 0.1
    lines = "\n".join(track_lines({"insitu-table3": comp}))
    assert "exact[attitude_source=legs]" in lines and "ideal / realistic" in lines


def test_attitude_sources_are_one_parameter_of_every_scripted_controller():
    for name in ("pid", "nsga2", "paper", "exact", "mpc"):
        assert make_controller(name, None).attitude is None  # the plain controller reads the sensor
        assert make_controller(name, None, attitude_source="calibrated").attitude.source == "calibrated"
    with pytest.raises(ValueError, match=r"controller 'pid' parameter unknown attitude_source 'gps'; allowed: "
                                         r"\['imu', 'legs', 'calibrated'\]"):
        make_controller("pid", None, attitude_source="gps")


def test_the_calibration_measures_the_sensors_bias_on_level_ground_then_filters():
    realism = Realism(name="biased").replace(imu_bias_rad=math.radians(1.5))
    env = gym.make("WheelLeg-InSitu-v0", case="table3-2", realism=realism)
    obs, _ = env.reset(seed=4)
    true_bias = np.array(env.unwrapped._real._bias)
    assert np.all(np.abs(true_bias) > 0)  # the draw's per-axis bias (signed, within the preset's 1.5 deg)
    ctrl = make_controller("exact", env.unwrapped.robot, attitude_source="calibrated")
    est = ctrl.attitude
    for _ in range(300):
        obs, _, _, _, info = env.step(ctrl.predict(obs)[0])
    assert est.bias_rad is not None
    assert np.all(np.abs(est.bias_rad - true_bias) < math.radians(0.05))
    assert np.all(np.abs(info["true_attitude"][:2]) < math.radians(0.1))
    ctrl.reset()
    assert est.bias_rad is None  # a new episode calibrates again


def test_a_variant_by_name_takes_its_parameters_in_brackets():
    spec = ControllerSpec.parse("exact[attitude_source=legs,tau_s=0.2]")
    assert (spec.label, spec.name, dict(spec.params)) == ("exact[attitude_source=legs,tau_s=0.2]", "exact",
                                                          {"attitude_source": "legs", "tau_s": 0.2})
    again = ControllerSpec.parse(spec, {"twist_share": 0.5})
    assert again.params["twist_share"] == 0.5 and again.label.startswith("exact[attitude_source=legs,tau_s=0.2,")
    for bad, msg in [("exact[", "a variant is NAME"), ("exact[]", "name no parameter"),
                     ("exact[tau_s=-1]", "tau_s"), ("nope[a=1]", "unknown controller 'nope")]:
        with pytest.raises(ValueError, match=msg):
            ControllerSpec.parse(bad)
    with pytest.raises(ValueError, match="given both in brackets and as --param"):
        ControllerSpec.parse("exact[tau_s=0.2]", {"tau_s": 0.3})


def test_benchmark_track_flags_are_checked_at_the_door(tmp_path):
    out = subprocess.run([sys.executable, "-m", "wheelleg", "benchmark", "--track", "sideways", "--out",
                          str(tmp_path)], capture_output=True, text=True)
    assert out.returncode == 2 and "--track: invalid choice: 'sideways'" in out.stderr
    out = subprocess.run([sys.executable, "-m", "wheelleg", "benchmark", "--controllers", "pid", "--no-policies",
                          "--realism", "nowhere", "--scenarios", "insitu-table3", "--out", str(tmp_path)],
                         capture_output=True, text=True)
    assert out.returncode != 0 and "unknown realism 'nowhere'" in out.stderr


def test_runs_of_other_seeds_join_and_an_episode_given_twice_is_refused(tmp_path, capsys):
    from wheelleg.eval.benchmark import run_benchmark
    from wheelleg.eval.track import load_results

    kw = dict(controllers=["pid"], scenarios=["insitu-table3"], episodes=1, max_episode_s=1.0, progress=False,
              include_policies=False, realistic_seeds=1)
    run_benchmark(out_dir=tmp_path / "a", **kw)
    run_benchmark(out_dir=tmp_path / "b", track="realistic", seed=1, **kw)
    a, b = tmp_path / "a" / "benchmark.json", tmp_path / "b" / "benchmark.json"
    views, raw = load_results([a, b])
    joined = [v for v in views if v.scenario.name == "insitu-table3@prototype"][0]
    assert [e.spec.name for e in joined.episodes] == ["table3-1/s3000", "table3-1/s3001"]
    assert [r for r in raw if r["scenario"] == "insitu-table3@prototype"][0]["summary"]["episodes_count"] == 2
    with pytest.raises(ValueError, match=r"pid on insitu-table3: episode\(s\) table3-1 also in"):
        load_results([a, a])
    from wheelleg.cli import main

    assert main(["tracks", str(a), str(b), "--out", str(tmp_path / "t.json")]) == 0
    assert "insitu-table3 -> insitu-table3@prototype" in capsys.readouterr().out
    assert json.loads((tmp_path / "t.json").read_text())["tracks"]["insitu-table3"]["controllers"]["pid"][
        "realistic_counts"]["episodes"] == 2


def test_an_envs_realism_changes_at_the_next_reset_and_impossible_changes_are_refused():
    env = gym.make("WheelLeg-InSitu-v0", case="table3-2", realism="prototype")
    env.reset(seed=3)
    biased = Realism(name="biased").replace(imu_bias_rad=math.radians(1.5), soil_sinkage_m=0.004)
    env.unwrapped.set_realism(biased)
    assert env.unwrapped.realism is biased and env.unwrapped._real is None
    env.reset(seed=3)
    assert env.unwrapped._real.realism is biased
    with pytest.raises(ValueError, match="the ideal robot runs bit for bit only in an env made with"):
        env.unwrapped.set_realism("ideal")
    rigid = gym.make("WheelLeg-InSitu-v0", case="table3-2")
    with pytest.raises(ValueError, match="this env was built without the soil's slides"):
        rigid.unwrapped.set_realism("prototype")
    with pytest.raises(ValueError, match="unknown realism 'nope'"):
        rigid.unwrapped.set_realism("nope")
    rigid.unwrapped.set_realism(Realism(name="biased-rigid").replace(imu_bias_rad=math.radians(1.0)))
    rigid.reset(seed=0)
    assert rigid.unwrapped._real is not None
