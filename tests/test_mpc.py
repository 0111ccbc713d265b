"""The receding-horizon controller ``mpc``: its knots, its preview input, the limits of its plans, the fall-back on a
solver failure, and that it moves before the ground does (what no causal controller can)."""

from __future__ import annotations

import copy
import math
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import osqp  # noqa: F401  (a required dependency: missing is a failure, not a skip)
import scipy.sparse as sp

import wheelleg_env  # noqa: F401
from wheelleg.baselines import make_controller
from wheelleg.baselines.mpc import PREVIEW_DISTANCES_M, MPCController, knot_times_s
from wheelleg_env import kinematics
from wheelleg_env.terrain import DEFAULT_CELL_SIZE_M, from_array

REQ = MPCController.env_requirements()


def ramp(slope_deg: float = 25.0, start_m: float = 2.5, length_m: float = 1.0):
    cell = DEFAULT_CELL_SIZE_M
    xs = np.arange(-4.0, 14.0, cell)
    ys = np.arange(-3 * cell * 7 / 2, 3 * cell * 7 / 2 + 1e-9, cell)
    h = np.tile(np.tan(math.radians(slope_deg)) * np.clip(xs - start_m, 0.0, length_m), (len(ys), 1))
    return from_array(h, cell, (xs[0], ys[0]), start_x_m=0.0, end_x_m=9.0)


def test_knots_start_at_one_period_and_end_at_the_horizon():
    t = knot_times_s(2.0, 0.02)
    assert t[0] == pytest.approx(0.02) and t[-1] == pytest.approx(2.0)
    assert np.all(np.diff(t) > 0) and np.all(np.diff(t) <= 0.2 + 1e-9)
    with pytest.raises(ValueError, match="horizon_s"):
        make_controller("mpc", horizon_s=5.0)


def test_needs_the_preview_and_says_how():
    env = gym.make("WheelLeg-InSitu-v0", case="table3-1")
    obs, _ = env.reset(seed=0)
    env.close()
    with pytest.raises(ValueError, match="terrain_preview"):
        make_controller("mpc", env.unwrapped.robot).predict(obs)


def drive(name: str, terrain, seconds: float, params: dict | None = None, **env_kwargs):
    env = gym.make("WheelLeg-Course-v0", terrain=terrain, max_episode_s=seconds, **REQ, **env_kwargs)
    ctrl = make_controller(name, env.unwrapped.robot, **(params or {}))
    obs, info = env.reset(seed=0)
    rows = []
    while True:
        action, _ = ctrl.predict(obs)
        obs, _, term, trunc, info = env.step(action)
        rows.append((info["time"], info["x_position"], obs[4:8].copy(), action.copy()))
        if term or trunc:
            break
    env.close()
    return ctrl, rows


def test_moves_before_the_ground_does_and_keeps_its_limits():
    """A 25 deg ramp asks for more stroke and speed than the legs have once it is under the wheels: before the
    front tyres touch it (0.2 m short of its foot), mpc is already moving the cylinders; exact is not (beyond its
    drift)."""
    terrain = ramp()
    mpc, rows = drive("mpc", terrain, 4.0)
    _, rows_exact = drive("exact", terrain, 4.0)
    front_x = float(kinematics.wheel_centres_body(np.full(4, 0.472), np.zeros(4))[0, 0])

    def action_before(rows, short_m=0.2):
        for _, x, _, a in rows:
            if x + front_x >= 2.5 - short_m:
                return float(np.abs(a).max())
        raise AssertionError("never got there")

    assert action_before(rows) > 0.3  # 0.37 with the 3 s horizon (0.56 with 2 s, which starts later and harder)
    assert action_before(rows_exact) < 0.25  # exact's slow drift back to mid-stroke (6 mm/s = 0.2) at most
    actions = np.array([a for *_, a in rows])
    assert np.all(np.abs(actions) <= 1.0)
    assert mpc.solve_count == len(rows) and mpc.fallback_count == 0
    # the last plan keeps the speed limit between knots (P_z per knot interval <= k v dt)
    L = rows[-1][2].astype(float)
    k = kinematics.dpz_dlength(L)
    dz = np.diff(mpc._plan_pz, axis=0)
    dt = np.diff(np.r_[0.0, mpc._t])[:, None]
    # (k here is at the lengths one step after the solve's, and OSQP's feasibility is to its tolerance: 0.2%)
    assert np.all(np.abs(dz) <= k * mpc.speed_limit_m_s * dt * 1.002 + 1e-9)


FAILED = SimpleNamespace(x=None, info=SimpleNamespace(status="maximum iterations reached", status_val=7))


def test_a_solver_failure_falls_back_to_the_last_plan_and_is_counted():
    env = gym.make("WheelLeg-Course-v0", terrain=ramp(), max_episode_s=3.0, **REQ)
    ctrl = make_controller("mpc", env.unwrapped.robot)
    obs, _ = env.reset(seed=0)
    real_solve, real_backup = ctrl._solver.solve, ctrl._solve_clarabel
    ctrl._solver.solve = lambda **kw: FAILED  # OSQP and the backup fail from the first step: exact's command, counted
    ctrl._solve_clarabel = lambda: None
    a0, _ = ctrl.predict(obs)
    assert ctrl.fallback_count == 1 and np.all(np.isfinite(a0))
    ctrl._solver.solve, ctrl._solve_clarabel = real_solve, real_backup
    for _ in range(60):
        obs, *_ = env.step(ctrl.predict(obs)[0])
    plan_pz = ctrl._plan_pz.copy()
    ctrl._solver.solve = lambda **kw: FAILED
    ctrl._solve_clarabel = lambda: None
    a, _ = ctrl.predict(obs)
    assert ctrl.fallback_count == 2 and ctrl.run_stats()["mpc_fallback_count"] == 2
    assert ctrl.run_stats()["mpc_backup_count"] == 0
    assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
    np.testing.assert_allclose(ctrl._plan_pz, plan_pz)  # the failed step left the last feasible plan in place
    env.close()


def test_an_unsolved_osqp_step_goes_to_clarabel_which_solves_the_same_qp():
    """OSQP capped: the same QP goes to Clarabel (counted as a backup, not a fall-back); its plan is OSQP's own
    solution of that QP to OSQP's tolerance, and OSQP is warm-started from it. ``backup_solver="none"`` falls back."""
    env = gym.make("WheelLeg-Course-v0", terrain=ramp(), max_episode_s=3.0, **REQ)
    ctrl = make_controller("mpc", env.unwrapped.robot)
    obs, _ = env.reset(seed=0)
    for _ in range(70):  # onto the ramp: the plan is busy
        obs, *_ = env.step(ctrl.predict(obs)[0])
    twin, none = copy.deepcopy(ctrl), copy.deepcopy(ctrl)  # the same state, each with its own OSQP workspace
    twin._solver.solve = lambda **kw: FAILED
    a_osqp, _ = ctrl.predict(obs)
    a_backup, _ = twin.predict(obs)
    assert twin.backup_count == 1 and twin.fallback_count == 0 and twin.run_stats()["mpc_backup_count"] == 1
    assert ctrl.backup_count == 0
    # the first move (the one applied) agrees to OSQP's tolerance; the rest of the plan, where the cost is flatter, to 1 mm
    np.testing.assert_allclose(twin._plan_pz[:2], ctrl._plan_pz[:2], atol=1e-5)
    np.testing.assert_allclose(twin._plan_pz, ctrl._plan_pz, atol=1e-3)
    np.testing.assert_allclose(a_backup, a_osqp, atol=0.01)
    # Clarabel's point is feasible and no worse than OSQP's on the same QP
    x_c, y_c = twin._last_xy
    x_o = ctrl._last_xy[0]
    A = ctrl._A.copy()
    A.data = ctrl._A_data.copy()
    assert np.all(A @ x_c >= ctrl._l - 1e-7) and np.all(A @ x_c <= ctrl._u + 1e-7)
    P = ctrl._P + ctrl._P.T - sp.diags(ctrl._P.diagonal())
    cost = lambda x: 0.5 * x @ (P @ x) + ctrl._q @ x  # noqa: E731
    assert cost(x_c) <= cost(x_o) + 1e-9
    assert y_c.shape == (twin._m,)
    # the step after a backup gives OSQP retry_iter iterations, then max_iter again after a step OSQP solves
    assert twin._after_backup and not ctrl._after_backup
    del twin._solver.solve  # OSQP again
    caps = []
    real_update = twin._solver.update_settings
    twin._solver.update_settings = lambda **kw: (caps.append(kw["max_iter"]), real_update(**kw))
    obs2, *_ = env.step(a_osqp)
    twin.predict(obs2)
    assert caps[:1] == [twin.retry_iter]
    none.backup_solver = "none"
    none._solver.solve = lambda **kw: FAILED
    none.predict(obs)
    assert none.fallback_count == ctrl.fallback_count + 1 and none.backup_count == 0
    with pytest.raises(ValueError, match="backup_solver must be one of"):
        MPCController(backup_solver="cvxpy")
    with pytest.raises(ValueError, match="max_iter must be an integer >= 1"):
        MPCController(max_iter=0)
    with pytest.raises(ValueError, match=r"retry_iter must be an integer in \[1, max_iter = 500\]"):
        MPCController(retry_iter=600)
    env.close()


def test_preview_distances_match_the_env():
    env = gym.make("WheelLeg-Course-v0", terrain="paper", **REQ)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (30 + 4 * len(PREVIEW_DISTANCES_M),)
    assert env.unwrapped.observation_structure["terrain_preview"] == 4 * len(PREVIEW_DISTANCES_M)
    env.close()


def test_counterfactual_answers_from_the_same_state():
    """A copy carries the controller's state (exact's integrals, the plan, the clock), so its answer to the
    observation the controller is about to see is the controller's own (to OSQP's tolerance), and asking it
    changes nothing: DAgger's counterfactual labels of mpc (``wheelleg.train.imitation``)."""
    import gymnasium as gym

    env = gym.make("WheelLeg-Course-v0", terrain="paper", **MPCController.env_requirements())
    ctrl = MPCController(env.unwrapped.robot)
    obs, _ = env.reset(seed=0)
    for _ in range(150):  # onto the course's first feature
        obs, *_ = env.step(ctrl.predict(obs)[0])
    before = (ctrl.solve_count, ctrl._clock_s, ctrl._plan_pz.copy())
    twin_answer = ctrl.counterfactual(obs)
    assert (ctrl.solve_count, ctrl._clock_s) == before[:2]
    np.testing.assert_array_equal(ctrl._plan_pz, before[2])
    own = ctrl.predict(obs)[0]
    # the left-right antisymmetric part (roll and twist modes) is the controller's to 1e-4; the heave mode,
    # weakly held by the small centring weight, moves with OSQP's iterate history by ~0.01 of the speed limit
    diff = twin_answer - own
    np.testing.assert_allclose(diff - diff.mean(), 0.0, atol=1e-4)
    assert abs(diff.mean()) < 0.03
    env.close()


def flat_obs_under_a_slope(slope_deg: float):
    """The robot and a course observation on flat ground whose preview shows a plane rising at ``slope_deg``
    ahead of every wheel (from the wheel on)."""
    env = gym.make("WheelLeg-Course-v0", terrain="flat", **REQ)
    obs, _ = env.reset(seed=0)
    robot = env.unwrapped.robot
    env.close()
    obs = obs.astype(float).copy()
    rise = math.tan(math.radians(slope_deg)) * np.clip(np.asarray(PREVIEW_DISTANCES_M), 0.0, None)
    obs[obs.shape[0] - rise.size * 4 :] = np.tile(rise, 4)
    return robot, obs


def test_the_contact_moves_along_a_slope_with_the_plan():
    """On ground sloping ahead of every wheel, the contact rows' coefficients of P_z and pitch carry the slope
    times the wheel's fore-aft move (the leg's swing, the body's pitch), checked against finite differences of
    the kinematics; with ``contact_shift=False`` they are the level-ground ones."""
    robot, obs = flat_obs_under_a_slope(15.0)
    slope = math.tan(math.radians(15.0))
    ctrl = MPCController(robot)
    plain = MPCController(robot, contact_shift=False)
    for c in (ctrl, plain):
        c.compute_speeds(obs)
    L, theta = obs[ctrl._s_len], obs[ctrl._s_arm]
    roll, pitch = float(obs[ctrl._s_roll]), float(obs[ctrl._s_pitch])

    def x_world(L_, pitch_):
        w = kinematics.wheel_centres_body(L_, theta, check=False)
        return (w @ kinematics.rotation_zyx(roll, pitch_, 0.0).T)[:, 0]

    dL = 1e-6
    dpz = kinematics.leg_position(L + dL, check=False)[1] - kinematics.leg_position(L, check=False)[1]
    dx_dpz = (x_world(L + dL, pitch) - x_world(L, pitch)) / dpz
    dx_dp = (x_world(L, pitch + 1e-7) - x_world(L, pitch)) / 1e-7
    j = len(ctrl._t) // 2  # a knot well up the slope (the tyre's envelope is a plain slope there)
    cz_plain, a_plain = plain._A_data[plain._pos_cz[j]], plain._A_data[plain._pos_a[j]]
    np.testing.assert_allclose(ctrl._A_data[ctrl._pos_cz[j]], cz_plain - slope * dx_dpz, rtol=1e-3, atol=1e-6)
    np.testing.assert_allclose(ctrl._A_data[ctrl._pos_a[j]], a_plain - slope * dx_dp, rtol=1e-3, atol=1e-6)
    assert np.all(np.abs(slope * dx_dpz) > 0.02)  # the term is not negligible: a few % of the P_z coefficient


def test_the_speed_estimate_is_low_passed_and_checked():
    ctrl = MPCController(speed_filter_s=2.0)
    _, obs = flat_obs_under_a_slope(0.0)
    obs[ctrl._s_speed] = 0.5
    ctrl.compute_speeds(obs)
    assert ctrl._speed_est == pytest.approx(0.5)  # the first measurement starts it
    obs[ctrl._s_speed] = 0.7
    ctrl.compute_speeds(obs)
    assert ctrl._speed_est == pytest.approx(0.5 + 0.2 * 0.02 / 2.0)
    raw = MPCController(speed_filter_s=0.0)
    raw.compute_speeds(obs)
    assert raw._speed_est == pytest.approx(0.7)
    for bad in (-1.0, math.nan):
        with pytest.raises(ValueError, match="speed_filter_s"):
            MPCController(speed_filter_s=bad)
    with pytest.raises(ValueError, match="contact_shift"):
        MPCController(contact_shift="yes")


def test_the_contact_shift_clips_the_slope_at_its_limit():
    """At a curb's edge the envelope's slope is far past any the linearisation holds for: the shift uses the clip."""
    robot, obs = flat_obs_under_a_slope(60.0)
    _, obs25 = flat_obs_under_a_slope(25.0)
    ctrl, at25 = (MPCController(robot, shift_slope_max_deg=25.0) for _ in range(2))
    ctrl.compute_speeds(obs)
    at25.compute_speeds(obs25)
    j = len(ctrl._t) // 2
    np.testing.assert_allclose(ctrl._A_data[ctrl._pos_cz[j]], at25._A_data[at25._pos_cz[j]], rtol=1e-9)
    with pytest.raises(ValueError, match="shift_slope_max_deg"):
        MPCController(shift_slope_max_deg=90.0)


def test_the_tilt_now_and_the_roll_weigh_on_the_first_move():
    """``track_weight`` is the weight of the tilt one period ahead (feedback on the tilt now) and ``roll_weight``
    the roll's against the pitch: the first move against a small tilt is larger with the first, and where pitch and
    roll compete for the legs' speed, the second gives the roll the larger share."""
    env = gym.make("WheelLeg-Course-v0", terrain="flat", **REQ)
    obs, _ = env.reset(seed=0)
    robot = env.unwrapped.robot
    env.close()

    def first_move(roll_deg: float, pitch_deg: float, **params) -> tuple[float, float]:
        o = obs.copy()
        o[0], o[1] = math.radians(roll_deg), math.radians(pitch_deg)
        a = make_controller("mpc", robot, **params).predict(o)[0].astype(float)
        # rf, lf, lr, rr: roll moves the left pair against the right, pitch the front pair against the rear
        return abs(a[1] + a[2] - a[0] - a[3]), abs(a[0] + a[1] - a[2] - a[3])

    # 0.02 deg of pitch saturates no leg
    assert first_move(0.0, 0.02, track_weight=0.3)[1] > 2.0 * first_move(0.0, 0.02, track_weight=0.01)[1]
    # 0.3 deg of each saturates the legs: the roll's share of the speed grows with its weight
    r1, p1 = first_move(0.3, 0.3, roll_weight=1.0)
    r3, p3 = first_move(0.3, 0.3, roll_weight=3.0)
    assert r3 > 1.2 * r1 and p3 < p1
    for bad in ({"track_weight": -1.0}, {"roll_weight": float("nan")}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            make_controller("mpc", robot, **bad)


def test_the_anticipation_switch_weighs_the_tilt_now_less_where_the_ground_outruns_the_legs():
    """``anticipate_demand``: on a step whose preview asks the legs for more than ``anticipate_demand`` times their
    speed limit (per axis: the pitch's and the roll's parts of it), that axis's first-knot weight is
    ``anticipate_weight`` (in OSQP's P), elsewhere ``track_weight``; off (the default) or never reached, the plans
    are the default's, step for step."""
    ctrl = MPCController()
    t, v = ctrl._t, ctrl.speed_limit_m_s
    k = np.ones(4)
    assert ctrl.demand(np.zeros((4, len(t))), k) == {"legs": 0.0, "pitch": 0.0, "roll": 0.0}
    heave = ctrl.demand(np.tile(0.1 * t / t[-1], (4, 1)), k)  # all four rise together: the body's heave
    assert max(heave.values()) == pytest.approx(0.0, abs=1e-12)
    one = np.zeros((4, len(t)))
    one[0, -1] = 0.04  # the right front wheel 40 mm up at the horizon's end: 30 mm more than the four's mean,
    d = ctrl.demand(one, k)  # of which 10 mm each are the pitch's and the roll's patterns (and 10 mm the twist's)
    assert d["legs"] == pytest.approx(0.03 / (t[-1] * v))
    assert d["pitch"] == pytest.approx(0.01 / (t[-1] * v)) and d["roll"] == pytest.approx(0.01 / (t[-1] * v))
    assert ctrl.demand(one, 2.0 * k)["legs"] == pytest.approx(0.015 / (t[-1] * v))  # twice the P_z per length
    front = np.zeros((4, len(t)))
    front[:2, -1] = 0.02  # both front wheels up: all pitch, no roll
    d = ctrl.demand(front, k)
    assert d["pitch"] == pytest.approx(0.01 / (t[-1] * v)) and d["roll"] == pytest.approx(0.0, abs=1e-12)

    terrain = ramp()
    base, rows = drive("mpc", terrain, 3.0)
    never, rows_never = drive("mpc", terrain, 3.0, {"anticipate_demand": 1e6})
    assert never.anticipate_count == 0 and "mpc_anticipate_count" not in base.run_stats()
    np.testing.assert_array_equal(np.array([r[3] for r in rows]), np.array([r[3] for r in rows_never]))
    on, rows_on = drive("mpc", terrain, 3.0, {"anticipate_demand": 0.3, "anticipate_weight": 0.05})
    assert 0 < on.anticipate_count < len(rows_on) and on.run_stats()["mpc_anticipate_count"] == on.anticipate_count
    assert not np.allclose(np.array([r[3] for r in rows]), np.array([r[3] for r in rows_on]))
    for bad in ({"anticipate_demand": 0.0}, {"anticipate_demand": float("nan")}, {"anticipate_weight": -1.0},
                {"anticipate_per_axis": 1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            MPCController(**bad)


def test_a_switched_weight_is_the_one_osqp_solves_with():
    """A step switched to ``anticipate_weight`` W solves the QP of a controller built with ``track_weight`` W (so
    the weight reached OSQP's P, at the right place), the next step unswitched that of the default again; per axis
    each weight follows its own demand; a first-knot weight of 0 keeps its place in P."""
    env = gym.make("WheelLeg-Course-v0", terrain="flat", **REQ)
    obs, _ = env.reset(seed=0)
    robot = env.unwrapped.robot
    env.close()
    o = obs.copy()
    o[0], o[1] = math.radians(0.2), math.radians(0.3)  # a tilt, so that the first knot's weights matter
    default, built = (make_controller("mpc", robot, **kw) for kw in ({}, {"track_weight": 0.05}))
    switched = make_controller("mpc", robot, anticipate_demand=0.5, anticipate_weight=0.05, anticipate_per_axis=False)
    demands = iter([{"legs": 1.0, "pitch": 0.0, "roll": 0.0}, {"legs": 0.0, "pitch": 0.0, "roll": 0.0}])
    switched.demand = lambda rise, k: next(demands)
    first = [c.predict(o)[0] for c in (default, built, switched)]
    np.testing.assert_allclose(first[2], first[1], atol=2e-3)  # to OSQP's tolerance
    assert np.abs(first[0] - first[1]).max() > 1e-2, first  # the weight changes the move
    second = [c.predict(o)[0] for c in (default, switched)]
    np.testing.assert_allclose(second[1], second[0], atol=2e-3)
    assert switched.anticipate_count == 1
    per_axis = make_controller("mpc", robot, anticipate_demand=0.5, anticipate_weight=0.05)
    per_axis.demand = lambda rise, k: {"legs": 1.0, "pitch": 1.0, "roll": 0.0}
    per_axis.predict(o)
    assert per_axis._track_set == (0.05, per_axis.track_weight)
    for zero in ({"track_weight": 0.0}, {"roll_weight": 0.0}):  # both stored at 0: the switch can set them
        ctrl = MPCController(**zero, anticipate_demand=0.5)
        assert ctrl._P.indices[ctrl._pos_track].tolist() == [ctrl._idx(0, 4), ctrl._idx(0, 5)]
        ctrl.demand = lambda rise, k: {"legs": 1.0, "pitch": 1.0, "roll": 1.0}
        assert np.all(np.isfinite(ctrl.predict(o)[0]))


def test_bench_times_mpc_on_the_curb_field_with_its_backup_and_fall_back_counts():
    from wheelleg.eval.timing import MPC_HARD_FIELD, bench_mpc_hard_field

    assert MPC_HARD_FIELD["family"] == "ditch-curb"
    r = bench_mpc_hard_field(max_steps=25)
    assert r["mpc_curb_bench_steps"] == 25
    assert 0 < r["mpc_curb_step_time_p50_ms"] <= r["mpc_curb_step_time_p95_ms"] <= r["mpc_curb_step_time_max_ms"]
    # the first 0.5 s is the run-up on level ground, short of the ditch (the first backup comes after 400 steps):
    # warm-started OSQP solves every plan, so neither count moves
    assert type(r["mpc_curb_backup_count"]) is int and type(r["mpc_curb_fallback_count"]) is int
    assert r["mpc_curb_backup_count"] == 0 and r["mpc_curb_fallback_count"] == 0


@pytest.mark.slow
def test_bench_mpc_over_the_whole_curb_field_hands_plans_to_the_backup_and_never_falls_back():
    """The whole field (1830 control steps, ~30 s here): OSQP runs to its cap over the ditch and the curb and hands
    the QP to Clarabel (measured 826 backups), which solves every one (no fall-back)."""
    from wheelleg.eval.timing import bench_mpc_hard_field

    r = bench_mpc_hard_field()
    steps = r["mpc_curb_bench_steps"]
    assert 1500 < steps < 2000  # the episode ends at the field's end, before the 2000-step cap
    assert 0.2 * steps < r["mpc_curb_backup_count"] < 0.7 * steps, r
    assert r["mpc_curb_fallback_count"] == 0, r


# --- ground clearance (clearance_m) ----------------------------------------------------------------------------


def test_clearance_rows_only_near_the_ground_and_the_plan_keeps_the_margin():
    """Onto a 12 deg ramp the body's clearance stays above 0.16 m: with the default margin (2 mm) or one of 0.1 m
    (10 mm trigger) the plan is the QP without the clearance rows, its actions bit for bit those of clearance off,
    and no clearance QP is built. With a margin the body is already within (0.2 m, 10 mm trigger) every step gets
    the rows, and the plan's clearance slack stays under 1 mm: the plan holds the body up at the margin."""
    runs = {}
    for label, params in (("off", {"clearance_m": None}), ("default", {}), ("far", {"clearance_m": 0.1,
                                                                                  "clearance_trigger_m": 0.01}),
                          ("near", {"clearance_m": 0.2, "clearance_trigger_m": 0.01})):
        ctrl, rows = drive("mpc", ramp(slope_deg=12.0), 3.0, params)
        runs[label] = (ctrl, np.array([a for *_, a in rows]))
    off, default, far, near = (runs[k] for k in ("off", "default", "far", "near"))
    assert off[0].clearance_count == 0 and off[0]._cl is None and off[0].clearance_predicted_m is None
    for ctrl, actions in (default, far):
        assert ctrl.clearance_count == 0 and ctrl._cl is None
        assert 0.11 < ctrl.clearance_predicted_m < 0.25
        assert np.array_equal(actions, off[1])
    ctrl = near[0]
    assert ctrl.clearance_count == ctrl.solve_count == len(near[1]) and ctrl._cl is not None
    assert not np.array_equal(near[1], off[1])
    # the applied plan's clearance, re-read from the last step's preview: at the margin less a slack of < 1 mm
    assert ctrl._cl._last_xy is not None
    x = ctrl._cl._last_xy[0]
    assert ctrl._n_cl == int(np.sum(ctrl._t <= 1.0 + 1e-9)) == 18  # the knots up to clearance_horizon_s (1 s)
    assert x.size == ctrl._n + ctrl._n_cl and np.all(x[ctrl._n :] >= -1e-6) and x[ctrl._n :].max() < 1e-3


def test_clearance_points_and_the_ground_under_them_from_the_preview():
    """On flat ground the preview's ground under every body point is the wheels' ground: the clearance now is the
    model's (P_z + the Table 2 offset at the nominal stroke: 0.207 m at the corners); a preview rising ahead of every
    wheel lowers the clearance ahead by the rise under each point."""
    from wheelleg.baselines.mpc import clearance_points_body

    robot, obs = flat_obs_under_a_slope(0.0)
    ctrl = MPCController(robot)
    pts = clearance_points_body(robot.geometry)
    assert pts.shape == (10, 3) and np.allclose(np.abs(pts[:, 1]), robot.geometry.body_width_m / 2)
    assert {tuple(c) for c in robot.geometry.body_corners_underside_m} <= {tuple(p) for p in pts}
    m = ctrl._measure(obs)
    prev = obs[ctrl._preview_slice].reshape(4, -1)
    c = ctrl.clearance(m, prev, 0.5, np.zeros(ctrl._n))
    g = robot.geometry
    pz = kinematics.leg_position(np.full(4, 0.472), g, check=False)[1][0]
    np.testing.assert_allclose(c["planned"], pz + g.clearance_offset_m, atol=2e-3)
    robot, obs = flat_obs_under_a_slope(10.0)
    prev = obs[ctrl._preview_slice].reshape(4, -1)
    c2 = ctrl.clearance(ctrl._measure(obs), prev, 0.5, np.zeros(ctrl._n))
    assert c["planned"].shape == (10, ctrl._n_cl + 1)
    drop = c["planned"] - c2["planned"]  # (P, N_c + 1): how much the rise ahead takes off each point's clearance
    # the rear points read the rear wheels' preview over the whole horizon: the rise at their distance ahead of the
    # rear wheels, V t_j on (the tyre's envelope on the slope moves the ground under the wheel by < 5 mm)
    rear = pts[:, 0] < -0.7
    w = kinematics.wheel_centres_body(np.full(4, 0.472), np.zeros(4), g, check=False)
    ahead = pts[rear, 0][:, None] - w[2, 0] + 0.5 * np.r_[0.0, ctrl._t[: ctrl._n_cl]][None, :]
    np.testing.assert_allclose(drop[rear], math.tan(math.radians(10.0)) * np.clip(ahead, 0.0, None), atol=5e-3)
    assert drop[rear, -1].min() > 0.08
    far = MPCController(robot, clearance_horizon_s=3.0)
    c3 = far.clearance(far._measure(obs), prev, 0.5, np.zeros(far._n))
    assert far._n_cl == far._N and c3["planned"].shape == (10, far._N + 1)


def test_bad_clearance_parameters_are_refused_with_what_they_take():
    from wheelleg.baselines.base import check_params

    for key, value, says in (("clearance_m", 0.5, r"clearance_m = 0\.5: out of range; takes a number in \[0, 0\.2\]"),
                             ("clearance_m", -0.01, r"clearance_m = -0\.01: out of range"),
                             ("clearance_m", "low", r"clearance_m = 'low': takes a number"),
                             ("clearance_trigger_m", 0.0, r"clearance_trigger_m must be in \(0, 0\.2\] m"),
                             ("clearance_weight", 0.0, r"clearance_weight must be a finite number > 0")):
        with pytest.raises(ValueError, match=says):
            check_params("mpc", {key: value})
    with pytest.raises(ValueError, match=r"clearance_horizon_s must be in \(0, horizon_s = 2\] s"):
        MPCController(horizon_s=2.0, clearance_horizon_s=2.5)
    with pytest.raises(ValueError, match=r"clearance_m must be None or 0 \(off\) or a margin in \(0, 0\.2\] m"):
        MPCController(clearance_m=float("nan"))
    assert MPCController(clearance_m=0).clearance_m is None and MPCController(clearance_m=None).clearance_m is None
    assert check_params("mpc", {"clearance_m": 0.05}) == {"clearance_m": 0.05}


@pytest.mark.slow
def test_clearance_keeps_the_body_off_a_cross_slope_pitted_under_its_uphill_track():
    """Field cross-slope-potholes-1008 (8.9 deg cross slope, potholes under the uphill track): without the clearance
    rows mpc lets the legs settle pothole by pothole until the body strikes (15.3 m of 20 m here); with them it drives
    the field (~40 s here)."""
    from wheelleg.eval.runner import evaluate
    from wheelleg.eval.scenarios import EpisodeSpec, Scenario

    ep = EpisodeSpec("cross-slope-potholes-1008", 0, reset_options={"family": "cross-slope-potholes",
                                                                     "field_seed": 1008})
    sc = Scenario("one", "course", "WheelLeg-Course-v0", {"terrain": "field-suite"}, (ep,), "one field")
    off = evaluate("mpc", sc, progress=False, controller_params={"clearance_m": None}).episodes[0].metrics
    on = evaluate("mpc", sc, progress=False).episodes[0].metrics
    assert off["body_strike"] and off["distance_m"] < 18.0, off
    assert not on["body_strike"] and not on["tip_over"] and on["distance_m"] > 19.9, on
