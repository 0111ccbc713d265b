"""Tests of eval/: metrics on hand-made traces, the JSON schema, plots, rerun files, the CLI and the benchmark.

Fast: the env runs use a stand-in proportional leveler (not a copy of any baseline) and episodes cut to a
fraction of a second; the bound is a stand-in too where its value does not matter.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from wheelleg.eval import metrics as M
from wheelleg.eval.benchmark import run_benchmark
from wheelleg.learned.predictor import check_spec
from wheelleg.eval.plots import plot_attitude
from wheelleg.eval.rerun_log import entity_paths, log_result
from wheelleg.eval.report import PAPER_TABLE3, PAPER_TABLE3_MEAN
from wheelleg.eval.runner import Bounds, evaluate
from wheelleg.eval.scenarios import EVAL_SEED_BASE, SCENARIO_NAMES, get_scenario
from wheelleg.eval.trace import Trace
from wheelleg.cli import main as wheelleg_main
from wheelleg_env.geometry import LEG_SIGN_X, LEG_SIGN_Y

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class StandInLeveler:
    """Proportional leveling on the observed pitch and roll: enough to move the cylinders in a test."""

    name = "standin"

    def __init__(self, robot, gain: float = 10.0):
        self.robot, self.gain = robot, gain
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        lay = self.robot.layout
        roll, pitch = float(lay.get(observation, "roll")[0]), float(lay.get(observation, "pitch")[0])
        action = np.clip(self.gain * (pitch * LEG_SIGN_X - roll * LEG_SIGN_Y), -1.0, 1.0)
        return action.astype(np.float32), state


def constant_bound(ground_m, wheel_body_m, geometry):
    """A stand-in tilt bound: 0.5 deg pitch, 0.25 deg roll everywhere."""
    n = len(ground_m)
    assert ground_m.shape == (n, 4) and wheel_body_m.shape == (n, 4, 3)
    return np.full(n, math.radians(0.5)), np.full(n, math.radians(0.25))


BOUNDS = Bounds(tilt=constant_bound, insitu_min_time=lambda lengths_m, v: 1.25)


def make_trace(pitch_deg, roll_deg=None, dt_s: float = 0.1, **over) -> Trace:
    """A synthetic trace: given pitch/roll (deg), everything else quiet unless overridden."""
    pitch = np.radians(np.asarray(pitch_deg, dtype=float))
    n = len(pitch)
    roll = np.zeros(n) if roll_deg is None else np.radians(np.asarray(roll_deg, dtype=float))
    kw = dict(
        time_s=dt_s * np.arange(n),
        x_m=np.linspace(0, 1, n),
        distance_m=np.linspace(0, 1, n),
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=np.zeros(n),
        attitude_model_rad=np.zeros((n, 3)),
        wheel_force_n=np.full((n, 4), 800.0),
        virtual_leg=np.zeros((n, 4)),
        com_height_m=np.full(n, 0.5),
        cylinder_length_m=np.full((n, 4), 0.472),
        arm_angle_rad=np.zeros((n, 4)),
        action=np.zeros((n, 4)),
        step_time_s=np.full(n, np.nan),
        body_position_m=np.zeros((n, 3)),
        body_quat_wxyz=np.tile([1.0, 0, 0, 0], (n, 1)),
        wheel_centre_m=np.zeros((n, 4, 3)),
        ground_height_m=np.zeros((n, 4)),
        bound_pitch_rad=np.full(n, np.nan),
        bound_roll_rad=np.full(n, np.nan),
    )
    kw.update(over)
    return Trace(**kw)


# --- metrics on synthetic traces ------------------------------------------------------------------------


def test_settle_times_hand_computed():
    # |pitch| leaves 1 deg last at row 5 (1.1), 0.2 deg last at row 7 (0.3): settled at t[6], t[8]
    pitch = [5.0, 3.0, 2.0, 0.9, 0.5, 1.1, 0.8, 0.3, 0.1, 0.15, 0.1]
    roll = [0.0] * 11
    roll[2] = -1.5  # outside earlier than pitch: does not change the answer
    tr = make_trace(pitch, roll)
    m = M.episode_metrics(tr, "insitu", min_time_s=0.4)
    assert m["settle_time_1deg_s"] == pytest.approx(0.6)
    assert m["settle_time_0p2deg_s"] == pytest.approx(0.8)
    assert m["final_abs_pitch_deg"] == pytest.approx(0.1)
    assert m["start_pitch_deg"] == pytest.approx(5.0)
    assert m["min_time_s"] == 0.4
    # roll keeps the trial outside until its own last excursion
    roll[9] = 0.5
    assert M.settle_time_s(tr.time_s, tr.pitch_rad, np.radians(roll), 0.2) == pytest.approx(1.0)
    assert M.settle_time_s(tr.time_s, tr.pitch_rad, np.radians(roll), 1.0) == pytest.approx(0.6)
    assert M.settle_time_s(tr.time_s, tr.pitch_rad, np.radians(roll), 0.4) == pytest.approx(1.0)


def test_settle_time_never_and_always():
    t = np.arange(4) * 0.02
    assert M.settle_time_s(t, np.radians([0.0, 0.5, 0.9, 1.2]), np.zeros(4), 1.0) is None
    assert M.settle_time_s(t, np.radians([0.1, -0.5, 0.9, -0.2]), np.zeros(4), 1.0) == 0.0


def test_rms_max_travel_virtual_legs_step_times():
    lengths = np.full((5, 4), 0.472)
    lengths[:, 0] = [0.472, 0.482, 0.477, 0.477, 0.477]  # +10 mm then -5 mm
    lengths[:, 3] = [0.472, 0.472, 0.470, 0.470, 0.470]  # -2 mm
    flags = np.zeros((5, 4))
    flags[:, 1] = [0, 1, 1, 0, 1]  # two events, 3 rows flagged
    flags[:, 2] = [0, 0, 1, 0, 0]  # one event, its row already flagged by leg 1
    forces = np.full((5, 4), 800.0)
    forces[3, 2] = 12.5
    step = np.array([np.nan, 1e-3, 2e-3, 3e-3, 4e-3])
    bound = np.radians([0.0, 1.0, 2.0, 1.0, 0.0])
    tr = make_trace(
        [3.0, -4.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, -2.0, 0.0],
        dt_s=0.02,
        cylinder_length_m=lengths,
        virtual_leg=flags,
        wheel_force_n=forces,
        step_time_s=step,
        bound_pitch_rad=bound,
        bound_roll_rad=np.zeros(5),
        com_height_m=np.array([0.5, 0.6, 0.7, 0.55, 0.5]),
    )
    m = M.episode_metrics(tr, "course")
    assert m["rms_pitch_deg"] == pytest.approx(math.sqrt((9 + 16) / 5))
    assert m["rms_roll_deg"] == pytest.approx(math.sqrt((1 + 4) / 5))
    assert m["max_abs_pitch_deg"] == pytest.approx(4.0)
    assert m["max_abs_roll_deg"] == pytest.approx(2.0)
    assert m["bound_max_abs_pitch_deg"] == pytest.approx(2.0)
    assert m["bound_rms_pitch_deg"] == pytest.approx(math.sqrt(6 / 5))
    assert m["max_pitch_above_bound_deg"] == pytest.approx(3.0)  # row 1: 4 - 1 (row 0: 3 - 0 = 3 too)
    assert m["max_roll_above_bound_deg"] == pytest.approx(2.0)
    assert m["cylinder_travel_mm"] == pytest.approx(17.0)
    assert m["virtual_leg_count"] == 3
    assert m["virtual_leg_time_s"] == pytest.approx(3 * 0.02)
    assert m["min_wheel_force_n"] == pytest.approx(12.5)
    assert m["max_com_height_m"] == pytest.approx(0.7)
    assert m["step_time_p50_ms"] == pytest.approx(2.5)
    assert m["step_time_p95_ms"] == pytest.approx(3.85)  # linear interpolation: 3 + 0.85 * (4 - 3)
    assert m["distance_m"] == pytest.approx(1.0)
    assert m["steps"] == 4 and m["tip_over"] is False
    assert "settle_time_1deg_s" not in m


def test_summary_aggregation():
    a = make_trace([3.0, 0.5, 0.1], step_time_s=np.array([np.nan, 1e-3, 1e-3]))
    b = make_trace([-6.0, -2.0, -1.5], step_time_s=np.array([np.nan, 3e-3, 3e-3]), termination="tip_over")
    ea, eb = M.episode_metrics(a, "insitu", 1.0), M.episode_metrics(b, "insitu", 2.0)
    s = M.summarize([ea, eb], [a.step_time_s, b.step_time_s])
    assert s["episodes_count"] == 2
    assert s["max_abs_pitch_deg"] == pytest.approx(6.0)  # max of maxima
    assert s["rms_pitch_deg"] == pytest.approx((ea["rms_pitch_deg"] + eb["rms_pitch_deg"]) / 2)  # mean of RMS
    assert s["settle_time_1deg_s"] == pytest.approx(0.1)  # mean over the settled trial only
    assert s["unsettled_1deg_count"] == 1
    assert s["final_abs_pitch_deg"] == pytest.approx((0.1 + 1.5) / 2)
    assert s["final_abs_pitch_max_deg"] == pytest.approx(1.5)
    assert s["min_time_s"] == pytest.approx(1.5)
    assert s["step_time_p50_ms"] == pytest.approx(2.0)  # pooled over both episodes' steps
    assert s["tip_over"] is True and s["tip_over_count"] == 1
    assert s["steps"] == 4


# --- scenarios and controller specs ----------------------------------------------------------------------


def test_scenarios():
    with pytest.raises(ValueError, match="allowed: course-paper, course-diagonal, hills"):
        get_scenario("moon")
    hills = get_scenario("hills")
    seeds = [e.env_kwargs["terrain_kwargs"]["seed"] for e in hills.episodes]
    assert seeds == list(range(1000, 1020)) and EVAL_SEED_BASE == 1000
    assert [e.name for e in get_scenario("insitu-table3").episodes] == [f"table3-{i}" for i in range(1, 6)]
    assert len(get_scenario("insitu-random", episodes=3, seed=5).episodes) == 3
    assert get_scenario("insitu-random", episodes=3, seed=5).episodes[0].reset_seed == 1005
    assert len(get_scenario("course-paper", episodes=4).episodes) == 1
    assert get_scenario("course-diagonal").env_kwargs["terrain"] == "paper-diagonal"
    assert set(SCENARIO_NAMES) == {"course-paper", "course-diagonal", "hills", "insitu-table3", "insitu-random",
                                   "field-suite"}


#: The paper's Table 3 results, typed here so that a typo in the code cannot agree with itself: final pitch and
#: roll (deg) and leveling time (s) per start, and the means the paper states (1.2 s; 0.8 deg pitch, 1.0 deg roll).
PAPER_TABLE3_RESULTS = {
    "table3-1": (-0.7, 1.2, 1.3),
    "table3-2": (0.8, 1.5, 0.8),
    "table3-3": (-1.3, 0.9, 1.0),
    "table3-4": (1.1, -0.7, 1.4),
    "table3-5": (-0.2, 0.5, 1.6),
}
PAPER_TABLE3_STATED_MEAN = {"time_s": 1.2, "final_abs_pitch_deg": 0.8, "final_abs_roll_deg": 1.0}


def test_paper_table3_means_match_the_stated_means():
    assert PAPER_TABLE3 == PAPER_TABLE3_RESULTS and PAPER_TABLE3_MEAN == PAPER_TABLE3_STATED_MEAN
    rows = np.array(list(PAPER_TABLE3_RESULTS.values()))
    assert np.mean(np.abs(rows[:, 0])) == pytest.approx(PAPER_TABLE3_STATED_MEAN["final_abs_pitch_deg"], abs=0.05)
    assert np.mean(np.abs(rows[:, 1])) == pytest.approx(PAPER_TABLE3_STATED_MEAN["final_abs_roll_deg"], abs=0.05)
    assert np.mean(rows[:, 2]) == pytest.approx(PAPER_TABLE3_STATED_MEAN["time_s"], abs=0.05)


def test_unknown_controller_and_missing_policy(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"allowed: pid, nsga2, paper, exact, mpc; a committed policy \(policy:ppo-dagger-exact, "):
        check_spec("pdi")
    with pytest.raises(FileNotFoundError, match="not found"):
        evaluate(f"policy:{tmp_path / 'missing.onnx'}", "insitu-table3", progress=False)
    assert wheelleg_main(["eval", "--controller", "pdi", "--scenario", "insitu-table3"]) == 2
    err = capsys.readouterr().err
    assert "unknown controller 'pdi'" in err and "or policy:PATH" in err and "policy:ppo-dagger-exact" in err
    missing = tmp_path / "nope" / "model.onnx"
    assert wheelleg_main(["eval", "--controller", f"policy:{missing}", "--scenario", "insitu-table3"]) == 2
    assert str(missing) in capsys.readouterr().err
    assert wheelleg_main(["benchmark", "--controllers", "pid", "bogus", "--out", str(tmp_path)]) == 2
    assert "unknown controller 'bogus'" in capsys.readouterr().err


# --- the loop, JSON, plots, rerun --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def insitu_result():
    return evaluate(StandInLeveler, "insitu-table3", episodes=2, progress=False, bounds=BOUNDS, max_episode_s=0.6)


@pytest.fixture(scope="module")
def course_result():
    return evaluate(StandInLeveler, "course-paper", progress=False, bounds=BOUNDS, max_episode_s=0.6)


SUMMARY_KEYS = {
    "max_abs_pitch_deg", "max_abs_roll_deg", "rms_pitch_deg", "rms_roll_deg", "bound_max_abs_pitch_deg",
    "bound_max_abs_roll_deg", "virtual_leg_time_s", "virtual_leg_count", "min_wheel_force_n", "max_com_height_m",
    "step_time_p95_ms", "step_time_p50_ms", "cylinder_travel_mm", "distance_m", "tip_over",
}
INSITU_KEYS = {"settle_time_1deg_s", "settle_time_0p2deg_s", "final_abs_pitch_deg", "final_abs_roll_deg", "min_time_s"}


def test_versions_name_the_numerics_and_say_what_is_missing():
    from importlib import metadata

    from wheelleg.eval.runner import RESULT_PACKAGES, versions

    v = versions(("no-such-distribution-wheelleg",))
    assert v["osqp"] == metadata.version("osqp") and v["scipy"] == metadata.version("scipy")
    assert set(RESULT_PACKAGES) <= set(v) and v["no-such-distribution-wheelleg"] == "not installed"
    assert v["cpu"]  # the processor, which moves the optimiser-driven controllers' figures too
    if Path("/proc/cpuinfo").exists():
        assert v["cpu"] != "unknown"


def test_eval_json_schema(insitu_result, course_result):
    for res, extra in ((insitu_result, INSITU_KEYS), (course_result, set())):
        doc = json.loads(json.dumps(res.to_json(), allow_nan=False))
        top = {"schema", "controller", "scenario", "seed", "versions", "summary", "episodes", "aggregation"}
        assert top <= set(doc)
        assert doc["controller"] == "standin" and doc["seed"] == 0
        assert {"numpy", "scipy", "mujoco", "gymnasium", "osqp", "pymoo", "wheelleg", "python"} <= set(doc["versions"])
        assert SUMMARY_KEYS | extra <= set(doc["summary"])
        for ep in doc["episodes"]:
            assert SUMMARY_KEYS | extra | {"name", "reset_seed", "termination"} <= set(ep)
    assert insitu_result.to_json()["scenario"] == "insitu-table3"
    assert [e.spec.name for e in insitu_result.episodes] == ["table3-1", "table3-2"]
    s = insitu_result.summary
    assert s["min_time_s"] == 1.25 and s["bound_max_abs_pitch_deg"] == pytest.approx(0.5)
    assert s["max_abs_pitch_deg"] == pytest.approx(15.7, abs=0.5)  # Table 3 trial 1 starts at 15.7 deg
    assert s["cylinder_travel_mm"] > 0 and s["step_time_p95_ms"] > 0
    assert course_result.summary["distance_m"] == pytest.approx(0.6 * 2 / 3.6, rel=0.15)  # 2 km/h, from rest


def test_trace_rows(insitu_result):
    tr = insitu_result.episodes[0].trace
    assert tr.steps == 30 and len(tr.time_s) == 31
    assert tr.time_s[0] == 0.0 and tr.time_s[-1] == pytest.approx(0.6)
    assert np.isnan(tr.step_time_s[0]) and np.all(np.isfinite(tr.step_time_s[1:]))
    assert np.all(np.abs(tr.action[1:]) <= 1.0)
    assert tr.cylinder_length_m.shape == (31, 4) and tr.wheel_centre_m.shape == (31, 4, 3)


def test_default_bound_from_baselines():
    res = evaluate(StandInLeveler, "insitu-table3", episodes=1, progress=False, max_episode_s=0.1)
    assert res.summary["bound_max_abs_pitch_deg"] == pytest.approx(0.0, abs=1e-6)  # flat ground: level is reachable
    assert res.summary["min_time_s"] > 0.5  # table3-1 needs ~110 mm of differential travel at 30 mm/s


def test_plot_written(tmp_path, insitu_result, course_result):
    for res in (insitu_result, course_result):
        path = plot_attitude([res, res], tmp_path / f"{res.scenario.name}.png")
        data = path.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000


def test_rerun_file_reads_back(tmp_path, course_result):
    path = log_result(course_result, tmp_path / "episode.rrd")
    paths = entity_paths(path)
    expected = {
        "/world/terrain", "/world/robot/body", "/world/robot/body/legs", "/world/contact_forces",
        "/plots/attitude/pitch_deg", "/plots/attitude/roll_deg", "/plots/attitude/pitch_bound_deg",
    }
    expected |= {f"/world/robot/wheels/{leg}" for leg in ("rf", "lf", "lr", "rr")}
    expected |= {f"/plots/{g}/{leg}" for g in ("wheel_force", "virtual_leg") for leg in ("rf", "lf", "lr", "rr")}
    assert expected <= paths
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    assert len(reader.blueprints()) == 1  # the layout travels with the file
    pitch = [c for c in reader.stream().to_chunks() if str(c.entity_path) == "/plots/attitude/pitch_deg"]
    assert sum(c.num_rows for c in pitch) == len(course_result.episodes[0].trace.time_s)
    assert all("sim_time" in c.timeline_names for c in pitch)


# --- the benchmark ---------------------------------------------------------------------------------------


def test_benchmark_tiny(tmp_path):
    bench = run_benchmark(
        controllers=[StandInLeveler],
        scenarios=["course-paper", "insitu-table3"],
        episodes=1,
        out_dir=tmp_path,
        include_policies=False,
        max_episode_s=0.2,
        track="ideal",
        bounds=BOUNDS,
        progress=False,
    )
    assert [r.scenario.name for r in bench.results] == ["insitu-table3", "course-paper"]  # in situ runs first
    report = (tmp_path / "REPORT.md").read_text()
    assert "## insitu-table3" in report and "## course-paper" in report
    assert "| controller" in report and "| standin" in report
    published = next(line for line in report.splitlines() if "published: NSGA-II" in line)
    assert [c.strip() for c in published.split("|")][1:4] == ["published: NSGA-II (Fig. 15)", "1.08", "1.19"]
    assert "published: prototype (Table 3 mean)" in report
    assert "![insitu-table3: pitch and roll](insitu-table3.png)" in report
    assert (tmp_path / "insitu-table3.png").read_bytes().startswith(PNG_MAGIC)
    doc = json.loads((tmp_path / "benchmark.json").read_text())
    assert len(doc["results"]) == 2 and doc["skipped"] == []


def test_benchmark_workers_give_the_same_results_in_the_same_order(tmp_path):
    from wheelleg.eval.course_bounds import default_bounds

    kw = dict(controllers=["pid", "exact"], scenarios=["insitu-table3", "course-paper", "course-diagonal"], episodes=1,
              include_policies=False, max_episode_s=0.3, bounds=default_bounds(speed=False), progress=False,
              realistic_seeds=2)
    one = run_benchmark(out_dir=tmp_path / "one", **kw)
    two = run_benchmark(out_dir=tmp_path / "two", workers=2, **kw)
    order = [(r.scenario.name, r.controller) for r in one.results]
    assert [(r.scenario.name, r.controller) for r in two.results] == order and len(order) == 12  # both tracks
    assert two.config["workers"] == 2 and "in 2 processes" in (tmp_path / "two" / "REPORT.md").read_text()
    assert "processes" not in (tmp_path / "one" / "REPORT.md").read_text().split("\n")[2]
    for a, b in zip(one.results, two.results):  # each pair is its own deterministic run, wherever it runs
        for k in ("max_abs_pitch_deg", "max_abs_roll_deg", "rms_pitch_deg"):
            assert a.summary[k] == b.summary[k], (a.controller, a.scenario.name, k)
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        run_benchmark(out_dir=tmp_path / "x", workers=0, **kw)
    unpicklable = Bounds(tilt=lambda g, w, geo: (0.0, 0.0))
    with pytest.raises(ValueError, match="workers > 1 needs bounds that can be sent"):
        run_benchmark(out_dir=tmp_path / "x", **{**kw, "bounds": unpicklable, "workers": 2})


def test_committed_policies_join_the_controllers(tmp_path, monkeypatch):
    from wheelleg.eval.benchmark import default_controllers
    from wheelleg.learned import predictor

    assert default_controllers() == ["pid", "nsga2", "paper", "exact", "mpc", "policy:ppo-dagger-exact",
                                     "policy:ppo-dagger-exact-realistic", "policy:ppo-dagger-mpc-preview",
                                     "policy:ppo-residual-mpc-preview"]
    (tmp_path / "run-b").mkdir()
    (tmp_path / "run-b" / "model.onnx").write_bytes(b"")
    (tmp_path / "run-a").mkdir()
    (tmp_path / "run-a" / "notes.txt").write_text("no model here")
    monkeypatch.setattr(predictor, "committed_policies_dir", lambda: tmp_path)
    assert default_controllers() == ["pid", "nsga2", "paper", "exact", "mpc", "policy:run-b"]
    assert default_controllers(include_policies=False) == ["pid", "nsga2", "paper", "exact", "mpc"]


def test_benchmark_budget_skips_slow_courses(tmp_path):
    bench = run_benchmark(
        controllers=[StandInLeveler],
        scenarios=["insitu-table3", "course-paper"],
        episodes=1,
        out_dir=tmp_path,
        course_budget_s=0.0,
        max_episode_s=0.1,
        bounds=BOUNDS,
        progress=False,
    )
    assert [r.scenario.name for r in bench.results] == ["insitu-table3", "insitu-table3@prototype"]
    # the realistic course is its ideal counterpart's budget: skipped with it
    assert [(s.controller, s.scenario) for s in bench.skipped] == [("standin", "course-paper"),
                                                                   ("standin", "course-paper@prototype")]
    assert "## Skipped" in (tmp_path / "REPORT.md").read_text()


# --- the CLI end to end, with a tiny ONNX policy ----------------------------------------------------------


def _tiny_onnx_policy(path) -> None:
    """A 30 -> 4 linear + tanh ONNX graph: proportional leveling on pitch and roll (observation 0 and 1)."""
    import onnx  # a required dependency: missing is a failure, not a skip
    from onnx import TensorProto, helper, numpy_helper

    w = np.zeros((30, 4), dtype=np.float32)
    w[1] = 10.0 * LEG_SIGN_X  # pitch
    w[0] = -10.0 * LEG_SIGN_Y  # roll
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "w"], ["z"]), helper.make_node("Tanh", ["z"], ["action"])],
        "leveler",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [None, 30])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, [None, 4])],
        [numpy_helper.from_array(w, "w")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))


def test_cli_eval_with_policy_writes_json_plot_rerun(tmp_path, capsys):
    import onnxruntime  # noqa: F401  (a required dependency)
    import wheelleg.learned.policy  # noqa: F401  (the project's own module)
    policy = tmp_path / "run" / "model.onnx"
    policy.parent.mkdir()
    _tiny_onnx_policy(policy)
    out_json, out_png, out_rrd = tmp_path / "r.json", tmp_path / "r.png", tmp_path / "r.rrd"
    rc = wheelleg_main([
        "eval", "--controller", f"policy:{policy}", "--scenario", "insitu-table3", "--episodes", "1",
        "--max-episode-s", "0.4", "--json", str(out_json), "--plot", str(out_png), "--rerun", str(out_rrd),
        "--no-progress",
    ])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "| episode" in printed and "| table3-1" in printed
    doc = json.loads(out_json.read_text())
    assert doc["controller"] == f"policy:{policy}" and doc["summary"]["steps"] == 20
    assert doc["summary"]["cylinder_travel_mm"] > 1.0  # the policy moved the cylinders
    assert out_png.read_bytes().startswith(PNG_MAGIC)
    assert "/plots/attitude/pitch_deg" in entity_paths(out_rrd)


def test_attitude_errors_keep_three_significant_digits_below_a_tenth_of_a_degree():
    from wheelleg.eval.report import fmt_deg, with_bound

    assert fmt_deg(5.2715) == "5.27" and fmt_deg(0.9035) == "0.90" and fmt_deg(0.1) == "0.10"
    assert fmt_deg(0.0137) == "0.0137" and fmt_deg(0.00945) == "0.00945" and fmt_deg(0.000533) == "0.000533"
    assert fmt_deg(-0.0137) == "-0.0137" and fmt_deg(0.0) == "0.00" and fmt_deg(-0.0) == "0.00"
    assert fmt_deg(2.9e-9) == "0.000000" and fmt_deg(None) == "n/a" and fmt_deg(3) == "3"
    assert with_bound(0.0137, 0.0, angle=True) == "0.0137 (0.00)" and with_bound(0.0137, 0.0) == "0.01 (0.00)"


def test_cli_eval_drives_a_course_at_another_speed_and_cylinder_limit(tmp_path):
    """``--speed-kmh`` and ``--cylinder-speed-limit-mm-s`` become the scenario's env arguments (in the JSON's
    scenario), and the robot drives at that speed: half the speed, half the distance in the same time."""
    distances = {}
    for kmh in ("1", "2"):
        out = tmp_path / f"{kmh}.json"
        rc = wheelleg_main(["eval", "--controller", "exact", "--scenario", "course-paper", "--max-episode-s", "2",
                            "--speed-kmh", kmh, "--cylinder-speed-limit-mm-s", "45", "--no-speed-bound",
                            "--no-progress", "--json", str(out)])
        assert rc == 0
        doc = json.loads(out.read_text())
        info = doc["scenario_info"]
        assert info["env_kwargs"]["speed_kmh"] == float(kmh) and info["env_kwargs"]["cylinder_speed_limit_mm_s"] == 45.0
        assert f"here at {kmh} km/h, 45 mm/s cylinders" in info["description"]
        distances[kmh] = doc["summary"]["distance_m"]
    assert distances["1"] == pytest.approx(0.5 * distances["2"], rel=0.1)
