"""The speed-and-stroke bound (wheelleg.bounds.speed_stroke, wheelleg.eval.course_bounds): flat ground, a closed-form ramp, the
stroke bound beneath it, an infeasible course, and (on a tiny course in MuJoCo) its replay and the controllers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import cvxpy  # noqa: F401  (a required dependency: missing is a failure, not a skip)

from wheelleg.bounds import stroke as bound
from wheelleg.bounds import speed_stroke as sb
from wheelleg_env import kinematics
from wheelleg_env.geometry import GEOMETRY
from wheelleg_env.terrain import DEFAULT_CELL_SIZE_M, from_array

CELL = DEFAULT_CELL_SIZE_M


def ramp_terrain(slope_deg: float, ramp_start_m: float, length_m: float = 30.0, ramp_end_m: float | None = None):
    """Flat, then a plane rising at ``slope_deg`` from ``ramp_start_m`` (and flat again after ``ramp_end_m``)."""
    xs = np.arange(-4.0, length_m, CELL)
    ys = np.arange(-3 * CELL * 7 / 2, 3 * CELL * 7 / 2 + 1e-9, CELL)
    run = np.clip(xs - ramp_start_m, 0.0, None if ramp_end_m is None else ramp_end_m - ramp_start_m)
    h = np.tile(np.tan(math.radians(slope_deg)) * run, (len(ys), 1))
    return from_array(h, CELL, (xs[0], ys[0]), name="ramp", start_x_m=0.0, end_x_m=length_m - 4.0)


def test_flat_ground_bound_is_zero():
    path = sb.DriverPath.straight(0.0, 0.5, 3.0)
    res = sb.speed_bound(None, path, knot_s=0.1)
    assert res.feasible, res.message
    assert res.max_abs_pitch_deg < 1e-4 and res.max_abs_roll_deg < 1e-4
    assert res.rms_pitch_deg < 1e-4 and res.rms_roll_deg < 1e-4


def held_pitch_demand(terrain, path, t):
    """The pitch (rad) the body takes over the terrain with the legs held at the nominal length."""
    L = np.full((len(t), 4), GEOMETRY.cylinder_nominal_m)
    _, pitch, _, _ = sb.pose_on_ground(terrain, path, t, L)
    return pitch


def test_ramp_matches_closed_form():
    """On a straight ramp only pitch is asked for; front and rear legs moving apart at the speed limit change the
    pitch at most at omega = 2 v k / B (k = dP_z/dL, B the wheelbase), so over a demand d(t) the best max error
    is half the largest rise of d that the legs cannot follow: max over t1 < t2 of (d(t2) - d(t1) - omega
    (t2 - t1)) / 2 (the tube argument: c(t) within +-e of d(t) with |c'| <= omega)."""
    v = 0.002  # a slow cylinder, so that the speed binds well inside the stroke
    terrain = ramp_terrain(3.0, ramp_start_m=3.0)
    path = sb.DriverPath.straight(0.0, 0.5, 16.0)
    res = sb.speed_bound(terrain, path, speed_limit_m_s=v, knot_s=0.05)
    assert res.feasible, res.message
    t = np.arange(0.0, 16.0 + 1e-9, 0.05)
    d = held_pitch_demand(terrain, path, t)
    wxy = bound.nominal_wheel_xy_m()
    B = float(wxy[0, 0] - wxy[3, 0])
    k = float(kinematics.dpz_dlength(GEOMETRY.cylinder_nominal_m))
    omega = 2.0 * v * k / B
    rise = np.abs(d[None, :] - d[:, None]) - omega * np.abs(t[None, :] - t[:, None])  # either sign of the demand
    expected_deg = math.degrees(0.5 * max(0.0, rise.max()))
    assert expected_deg > 0.3  # the case is speed-bound, not trivial
    assert res.max_abs_pitch_deg == pytest.approx(expected_deg, rel=0.03)
    assert res.max_abs_roll_deg < 1e-3


def test_speed_bound_is_at_least_the_stroke_bound():
    """A 26 deg ramp asks for more pitch than the stroke can take: the run's bound is never below the instant's.

    The stroke bound here is the nonlinear one: the smallest |pitch| over a grid of front and rear lengths with all
    four wheels on the slope. (The shorter P_x at the stroke ends shortens the wheelbase, which is why it is 3.9 deg
    and not the 6.8 deg of the small-angle ``wheelleg.bounds.stroke`` at nominal wheel positions; with the plan's own wheel
    positions that bound still reads up to 0.5 deg high here, as it leaves out the wheels' horizontal shift under
    a pitched body.)
    """
    terrain = ramp_terrain(26.0, ramp_start_m=2.0, ramp_end_m=5.0)
    path = sb.DriverPath.straight(0.0, 0.55, 10.0)
    res = sb.speed_bound(terrain, path, knot_s=0.05)
    assert res.feasible, res.message
    Ls = np.linspace(GEOMETRY.cylinder_min_m, GEOMETRY.cylinder_max_m, 61)
    f, r = (a.ravel() for a in np.meshgrid(Ls, Ls, indexing="ij"))
    L = np.stack([f, f, r, r], axis=1)
    on_slope = sb.DriverPath(np.arange(len(L), dtype=float), np.full(len(L), 3.5), np.zeros(len(L)), np.zeros(len(L)))
    _, pitch, _, _ = sb.pose_on_ground(terrain, on_slope, on_slope.time_s, L)
    static_deg = math.degrees(float(np.abs(pitch).min()))
    assert static_deg > 1.0
    assert res.max_abs_pitch_deg >= static_deg - res.model_error_deg - 0.05


def test_infeasible_course_is_a_statement():
    """A 0.8 m wall under the left track only: no stance within the 150 mm stroke keeps four wheels down."""
    xs = np.arange(-4.0, 14.0, CELL)
    ys = np.arange(-3 * CELL * 7 / 2, 3 * CELL * 7 / 2 + 1e-9, CELL)
    h = np.zeros((len(ys), len(xs)))
    h[np.ix_((ys > 0.1) & (ys < 0.8), (xs > 3.0) & (xs < 8.0))] = 0.8
    terrain = from_array(h, CELL, (xs[0], ys[0]), start_x_m=0.0, end_x_m=10.0)
    res = sb.speed_bound(terrain, sb.DriverPath.straight(0.0, 0.55, 12.0), knot_s=0.1)
    assert not res.feasible
    assert res.message.startswith("infeasible") and "stroke" in res.message
    assert res.max_abs_pitch_deg is None


def test_bad_arguments_are_refused():
    path = sb.DriverPath.straight(0.0, 0.5, 1.0)
    with pytest.raises(ValueError, match="speed_limit_m_s"):
        sb.speed_bound(None, path, speed_limit_m_s=0.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        sb.DriverPath(np.array([0.0, 0.0]), np.zeros(2), np.zeros(2), np.zeros(2))


def test_tiny_course_bound_is_achieved_and_no_controller_beats_it():
    """On a short 15 deg ramp with 15 mm/s cylinders (faster than the legs can follow at 2 km/h): the plan replayed
    open-loop in MuJoCo comes within 0.3 deg of the bound, and neither exact nor mpc gets below it by more than
    the model error and that tolerance."""
    from wheelleg.eval.runner import evaluate
    from wheelleg.eval.scenarios import EpisodeSpec, Scenario
    from wheelleg.eval.course_bounds import ACHIEVABILITY_TOL_DEG, default_bounds

    terrain = ramp_terrain(15.0, ramp_start_m=2.5, length_m=12.0, ramp_end_m=4.0)
    sc = Scenario("tiny-ramp", "course", "WheelLeg-Course-v0",
                  {"terrain": terrain, "max_episode_s": 9.0, "cylinder_speed_limit_mm_s": 15.0},
                  (EpisodeSpec("ramp", reset_seed=0),), "a 15 deg ramp, 0.4 m high, 15 mm/s cylinders")
    bounds = default_bounds(scenarios=None)
    for name in ("exact", "mpc"):
        res = evaluate(name, sc, progress=False, bounds=bounds)
        ep = res.episodes[0]
        s = ep.speed_bound.summary
        assert s["feasible"] and s["achieved"], {k: s[k] for k in ("plan_max_abs_pitch_deg", "replay_max_abs_pitch_deg", "replay_gap_deg", "replay_virtual_leg_time_s", "path_drift_m")}
        assert abs(s["replay_gap_deg"]) <= ACHIEVABILITY_TOL_DEG
        assert s["max_abs_pitch_deg"] > 0.2  # speed-bound, not trivial
        slack = s["model_error_deg"] + ACHIEVABILITY_TOL_DEG
        assert res.summary["max_abs_pitch_deg"] >= res.summary["bound_speed_max_abs_pitch_deg"] - slack, name


def test_the_nonlinear_pose_is_the_linearised_contacts_least_squares():
    """The nonlinear check and the linearised contact describe one pose: the path's yaw and x, y, and roll, pitch and
    Z that fit the four wheels best. So the check's residual is the linearisation's at that pose, and it is
    orthogonal to the pose's own directions (no roll, pitch or Z change would fit the wheels better). A pose that kept
    the Kabsch fit's own yaw and x, y broke both at a few degrees of roll on a slope, and SCP never converged on the
    diagonal course (module docstring, item 2)."""
    xs = np.arange(-4.0, 12.0, CELL)
    ys = np.arange(-3.0, 3.0 + 1e-9, CELL)
    X, Y = np.meshgrid(xs, ys)
    # a 12 deg ramp whose edge crosses the track at 30 deg, on a 3 deg cross slope: roll and pitch at once
    h = np.tan(math.radians(12.0)) * np.clip(X * math.cos(math.radians(30)) + Y * math.sin(math.radians(30)) - 2.0,
                                             0.0, 1.0) + np.tan(math.radians(3.0)) * Y
    terrain = from_array(h, CELL, (xs[0], ys[0]), name="skew", start_x_m=0.0, end_x_m=8.0)
    n = 40
    t = np.linspace(0.0, 6.0, n)
    path = sb.DriverPath(t, 0.5 * t, np.full(n, 0.1), np.full(n, 0.15))  # driving at 0.15 rad of yaw, 0.1 m off centre
    rng = np.random.default_rng(0)
    L = np.clip(GEOMETRY.cylinder_nominal_m + rng.uniform(-0.015, 0.015, (n, 4)), GEOMETRY.cylinder_min_m,
                GEOMETRY.cylinder_max_m)
    roll, pitch, z, res = sb.pose_on_ground(terrain, path, t, L)
    assert np.degrees(np.abs(roll)).max() > 3.0  # the case the bug needed
    x0, y0, yaw = path.at(t)
    e, _, jr, jp, jz = sb._contact_linearisation(terrain, x0, y0, yaw, L, roll, pitch, z, GEOMETRY)
    np.testing.assert_allclose(res, e, atol=1e-9)
    for j in (jr, jp, jz):
        # J^T e = 0 per knot, relative to the sizes of J and e
        proj = np.abs((j * e).sum(axis=1)) / (np.linalg.norm(j, axis=1) * np.maximum(np.linalg.norm(e, axis=1), 1e-6))
        assert proj.max() < 1e-3, proj.max()  # Kabsch's own pose: 0.03-0.09


def cross_slope_terrain():
    """A ramp at 6 deg whose height fades across the track (full on the left, none 0.5 m right of the centre):
    the legs must twist and pitch at once, with slow cylinders."""
    xs = np.arange(-4.0, 14.0, CELL)
    ys = np.arange(-3 * CELL * 7 / 2, 3 * CELL * 7 / 2 + 1e-9, CELL)
    run = np.clip(xs - 2.5, 0.0, 1.5)
    h = np.clip(ys[:, None] + 0.5, 0.0, 1.0) * math.tan(math.radians(6.0)) * run[None, :]
    return from_array(h, CELL, (xs[0], ys[0]), start_x_m=0.0, end_x_m=10.0)


def test_the_frontier_trades_pitch_for_roll_and_no_axis_reads_high(tmp_path, monkeypatch):
    """The joint program's roll offset moves its plan along the Pareto frontier: more room for the roll, less
    pitch. Neither per-axis minimum lies above what the joint plan reaches on that axis (SCP once stopped on a step
    its trust region had cut, and read this course's roll bound 2.30 deg against the joint plan's 0.02)."""
    from wheelleg.eval.course_bounds import frontier_gap_deg

    terrain, path = cross_slope_terrain(), sb.DriverPath.straight(0.0, 0.5, 9.0)
    rows = [(off, sb.speed_bound(terrain, path, speed_limit_m_s=0.006, knot_s=0.1, joint_roll_offset_deg=off))
            for off in (-1.0, 0.0, 1.0)]
    for _, r in rows:
        assert r.feasible and r.message.startswith("converged"), r.message
        tol = r.model_error_deg + 1e-3
        assert r.max_abs_pitch_deg <= r.plan_max_abs_pitch_deg + tol
        assert r.max_abs_roll_deg <= r.plan_max_abs_roll_deg + tol
        assert r.max_abs_pitch_deg > 0.02 and r.max_abs_roll_deg > 0.005  # both axes are asked for
    pitch = [r.plan_max_abs_pitch_deg for _, r in rows]
    roll = [r.plan_max_abs_roll_deg for _, r in rows]
    tol = max(r.model_error_deg for _, r in rows)
    assert pitch[0] >= pitch[1] - tol and pitch[1] >= pitch[2] - tol and pitch[0] > pitch[2]
    assert roll[0] <= roll[1] + tol and roll[1] <= roll[2] + tol and roll[2] > roll[0] + 0.5
    summaries = [{"joint_roll_offset_deg": off, **r.summary()} for off, r in rows]
    # a point of the frontier is on it; one 0.2 deg worse on both axes is 0.2 beyond it
    assert frontier_gap_deg(summaries, pitch[1], roll[1]) == pytest.approx(0.0, abs=1e-9)
    assert frontier_gap_deg(summaries, pitch[1] + 0.2, roll[1] + 0.2) == pytest.approx(0.2, abs=1e-6)
    assert frontier_gap_deg(summaries, pitch[0], roll[2] + 5.0) is None  # beyond the offsets computed
    # cached under the run's key, read back; another version's file is not
    from wheelleg.eval import course_bounds as esb

    monkeypatch.setenv("WHEELLEG_CACHE_DIR", str(tmp_path))
    assert esb.store_frontier("k1", summaries) is not None
    assert esb.load_frontier("k1") == json.loads(json.dumps(esb._json_safe(summaries)))
    (tmp_path / "frontier-k2.json").write_text(json.dumps({"version": "speed-bound/0", "key": "k2", "rows": []}))
    assert esb.load_frontier("k2") is None and esb.load_frontier("k3") is None
    with pytest.raises(ValueError, match="joint_roll_offset_deg"):
        sb.speed_bound(terrain, path, joint_roll_offset_deg=math.nan)


def test_the_report_reads_each_controller_against_a_cached_frontier(tmp_path, monkeypatch):
    """``wheelleg.eval.benchmark.frontier_lines``: the frontier cached for the run's key, and each controller's distance
    beyond it, in words; nothing without a frontier."""
    from types import SimpleNamespace

    from wheelleg.eval import course_bounds as esb
    from wheelleg.eval.benchmark import frontier_lines

    monkeypatch.setenv("WHEELLEG_CACHE_DIR", str(tmp_path))
    row = {"feasible": True, "max_abs_pitch_deg": 1.0, "max_abs_roll_deg": 0.5}
    rows = [{**row, "plan_max_abs_pitch_deg": 3.0, "plan_max_abs_roll_deg": 1.5},
            {**row, "plan_max_abs_pitch_deg": 2.0, "plan_max_abs_roll_deg": 2.5}]
    ep = lambda p, r: SimpleNamespace(spec=SimpleNamespace(name="run"), metrics={"max_abs_pitch_deg": p,  # noqa: E731
                                                                                  "max_abs_roll_deg": r})
    group = [SimpleNamespace(controller="on", episodes=[ep(2.5, 2.0)]),
             SimpleNamespace(controller="beyond", episodes=[ep(2.8, 2.3)]),
             SimpleNamespace(controller="far", episodes=[ep(9.0, 0.5)])]
    assert frontier_lines(group, "run", "key") == []
    esb.store_frontier("key", rows)
    (line,) = frontier_lines(group, "run", "key")
    assert "3.00 / 1.50, 2.00 / 2.50 deg" in line
    assert "on +0.00; beyond +0.30; far outside the points computed" in line


def test_every_episode_of_a_scenario_is_bounded_on_its_own_terrain(tmp_path, monkeypatch, capsys):
    """``wheelleg speed-bound --episodes N``: one row per episode, each on the terrain its reset drives (a
    field-suite env holds another field until its reset chose the episode's; the cache key once read the
    former), the summary their worst and mean; the committed courses' results are still found."""
    from wheelleg.eval.scenarios import get_scenario
    from wheelleg.eval.course_bounds import _load, episode_key
    from wheelleg.cli import main

    cache = tmp_path / "cache"
    monkeypatch.setenv("WHEELLEG_CACHE_DIR", str(cache))
    sc = get_scenario("field-suite", episodes=2)
    keys = []
    for ep in sc.episodes:
        env = sc.make_env(ep)
        keys.append(episode_key(env, ep))
        env.close()
    assert keys[0] != keys[1]
    for name in ("course-paper", "course-diagonal"):
        sc = get_scenario(name)
        env = sc.make_env(sc.episodes[0])
        assert _load(episode_key(env, sc.episodes[0])) is not None, name
        env.close()
    out = tmp_path / "fs.json"
    assert main(["speed-bound", "--scenario", "field-suite", "--episodes", "2", "--max-episode-s", "2", "--json",
                 str(out)]) == 0
    d = json.loads(out.read_text())
    assert [r["episode"] for r in d["rows"]] == ["terraces-1000", "furrows-1000"]
    s = d["summary"]
    assert (s["episodes"], s["feasible"], s["infeasible"]) == (2, 2, [])
    assert s["max_abs_pitch_deg"] == max(r["max_abs_pitch_deg"] for r in d["rows"])
    assert s["rms_roll_deg_mean"] == pytest.approx(np.mean([r["rms_roll_deg"] for r in d["rows"]]))
    assert d["how"] == "wheelleg speed-bound --scenario field-suite --episodes 2 --max-episode-s 2"
    assert len(list(cache.glob("*.json"))) == 2  # each episode cached under its own key
    assert "field-suite, 2 episodes (2 feasible" in capsys.readouterr().out
    for argv, match in ((["--episodes", "0"], "must be >= 1"), (["--episodes", "2", "--sweep"], "give one of them")):
        assert main(["speed-bound", "--scenario", "field-suite", *argv]) == 2
        assert match in capsys.readouterr().err


def test_the_scenario_summary_names_its_infeasible_episodes():
    from wheelleg.eval.course_bounds import aggregate_rows

    rows = [{"episode": "a", "feasible": True, "converged": True, "achieved": True, "max_abs_pitch_deg": 1.0,
             "max_abs_roll_deg": 0.5, "rms_pitch_deg": 0.2, "rms_roll_deg": 0.1, "solve_time_s": 3.0},
            {"episode": "b", "feasible": True, "converged": False, "achieved": False, "max_abs_pitch_deg": 2.0,
             "max_abs_roll_deg": 0.25, "rms_pitch_deg": 0.4, "rms_roll_deg": 0.3, "solve_time_s": 4.0},
            {"episode": "c", "feasible": False, "message": "no trajectory keeps four wheels down"}]
    s = aggregate_rows(rows)
    assert (s["episodes"], s["feasible"], s["converged"], s["achieved"], s["infeasible"]) == (3, 2, 1, 1, ["c"])
    assert (s["max_abs_pitch_deg"], s["max_abs_roll_deg"]) == (2.0, 0.5)
    assert s["rms_pitch_deg_mean"] == pytest.approx(0.3) and s["solve_time_s_total"] == 7.0
    assert aggregate_rows(rows[2:])["max_abs_pitch_deg"] is None


def test_a_cached_bound_is_used_only_with_the_settings_asked_for(tmp_path, monkeypatch):
    """The cache key is the run (terrain, speed, limits, exact's path) and every setting: a cached result is read
    back for the settings it was computed with, never for others (more SCP iterations must not return the old
    result); asked for without settings, the run's cached result, a converged one first."""
    import functools

    from wheelleg.eval.scenarios import EpisodeSpec, Scenario
    from wheelleg.eval.course_bounds import converged, episode_bound

    monkeypatch.setenv("WHEELLEG_CACHE_DIR", str(tmp_path / "cache"))
    calls = []
    inner = sb.speed_bound

    @functools.wraps(inner)
    def counted(*args, **kwargs):
        calls.append(kwargs.get("max_iterations", "default"))
        return inner(*args, **kwargs)

    monkeypatch.setattr(sb, "speed_bound", counted)
    terrain = ramp_terrain(10.0, ramp_start_m=2.5, length_m=9.0, ramp_end_m=3.5)
    sc = Scenario("cache-ramp", "course", "WheelLeg-Course-v0", {"terrain": terrain, "max_episode_s": 4.0},
                  (EpisodeSpec("ramp", reset_seed=0),), "a short ramp")
    ep = sc.episodes[0]
    strict = {"tol_deg": 1e-9, "max_rounds": 1}  # a tolerance no SCP meets: never converged
    first = episode_bound(sc, ep, max_iterations=1, **strict)
    assert calls == [1] and not converged(first.summary) and first.summary["settings"]["max_iterations"] == 1
    assert episode_bound(sc, ep).summary == first.summary  # no settings asked: the cached one
    assert episode_bound(sc, ep, max_iterations=1, **strict).summary == first.summary and calls == [1]
    again = episode_bound(sc, ep, max_iterations=2, **strict)  # other settings: computed, and kept beside it
    assert calls == [1, 2] and again.summary["settings"]["max_iterations"] == 2
    assert episode_bound(sc, ep, max_iterations=2, **strict).summary == again.summary and calls == [1, 2]
    # the defaults (tol_deg asked for): computed, converged
    done = episode_bound(sc, ep, tol_deg=sb.DEFAULT_TOL_DEG, max_rounds=1)
    assert calls == [1, 2, "default"] and converged(done.summary)
    # each result is read back for its own settings only; without settings, the converged one
    assert episode_bound(sc, ep, max_iterations=1, **strict).summary == first.summary and len(calls) == 3
    assert episode_bound(sc, ep).summary == done.summary and len(calls) == 3
    with pytest.raises(ValueError, match="unknown speed-bound setting 'iterations'; allowed: .*max_iterations"):
        episode_bound(sc, ep, iterations=3)
    # what the episode sets (the robot's speed limit, exact's run as the start) is not a setting
    for k in ("speed_limit_m_s", "start_lengths_m", "initial_lengths_m"):
        with pytest.raises(ValueError, match=f"'{k}' is set by the episode.*allowed: .*max_iterations"):
            episode_bound(sc, ep, **{k: 0.05})
    # the flag, not the message's wording, says whether it converged; a file from before the flag, its message
    assert done.summary["converged"] is True and first.summary["converged"] is False
    assert converged({"message": "converged (3 SCP iterations ...)"}) and not converged({"message": "not converged"})
    assert not converged({"converged": False, "message": "converged"})


@pytest.mark.slow
def test_a_program_whose_trust_region_shrank_past_feasibility_goes_on():
    """cross-slope-1000 of the field suite: after a roll step whose models disagreed by 0.74 deg, the trust region
    halved and no plan inside it closed the four-wheel contact; the roll program stopped there, reporting a roll
    minimum of 3.24 deg that one trajectory of the joint program beat (2.26 deg at 3 iterations). Solved again in a
    larger region, it goes on and converges (1.76 deg), and no axis' minimum lies above the one trajectory's."""
    from wheelleg.eval.scenarios import get_scenario
    from wheelleg.eval.course_bounds import converged, episode_bound

    sc = get_scenario("field-suite", episodes=5)
    ep = sc.episodes[4]
    assert ep.name == "cross-slope-1000"
    s = episode_bound(sc, ep, use_cache=False, max_rounds=1).summary
    assert converged(s), s["message"]
    assert s["max_abs_roll_deg"] < 2.0
    assert s["max_abs_pitch_deg"] <= s["plan_max_abs_pitch_deg"] + 1e-6
    assert s["max_abs_roll_deg"] <= s["plan_max_abs_roll_deg"] + 1e-6
