"""Tests of the scripted controllers (``baselines``) and the geometric bounds.

Fast by default (< 60 s); the full Table 3 sweep and the timing budgets are marked ``slow``.
"""

from __future__ import annotations

import itertools
import math

import gymnasium as gym
import numpy as np
import pytest

import wheelleg_env  # noqa: F401 - registers the envs
from wheelleg.baselines import CONTROLLER_NAMES, make_controller
from wheelleg.bounds import stroke as bound
from wheelleg.baselines.base import DIAGONAL_SIGN, Controller, controller_class
from wheelleg.baselines.exact import RISE_MODES, allocate_speeds, level_lengths
from wheelleg.baselines.ablations import UniformTrackerExact
from wheelleg.baselines.attitude_prediction import attitude_jacobian, predicted_attitude
from wheelleg.baselines.leveling import LevelingProblem, select_compromise
from wheelleg.baselines.nsga2_algorithm import crowding_distance, nondominated_rank, nsga2_minimize, pymoo_minimize
from wheelleg_env import kinematics
from wheelleg_env.geometry import GEOMETRY
from wheelleg_env.robot import RobotSpec

ROBOT = RobotSpec()
LAYOUT = ROBOT.layout
TABLE3 = [f"table3-{i}" for i in range(1, 6)]
#: Final-attitude tolerance (deg) per controller in situ; PID is the comparison baseline.
TOLERANCE_DEG = {"pid": 1.0, "nsga2": 0.2, "paper": 0.2, "exact": 0.2, "mpc": 0.2}


# --------------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------------
def run_insitu(name: str, case: str, duration_s: float = 6.0, controller: Controller | None = None, **params):
    """Level in situ from a Table 3 start; returns times (s), true pitch and roll (deg), last info, controller."""
    env = gym.make("WheelLeg-InSitu-v0", case=case, duration_s=duration_s, **controller_class(name).env_requirements())
    ctrl = controller if controller is not None else make_controller(name, env.unwrapped.robot, **params)
    obs, info = env.reset(seed=0)
    t, pitch, roll = [], [], []
    start = True
    while True:
        action, _ = ctrl.predict(obs, episode_start=start)
        start = False
        obs, _, terminated, truncated, info = env.step(action)
        t.append(info["time"])
        roll.append(math.degrees(info["true_attitude"][0]))
        pitch.append(math.degrees(info["true_attitude"][1]))
        if terminated or truncated:
            break
    env.close()
    return np.array(t), np.array(pitch), np.array(roll), info, ctrl


def settle_time_s(t: np.ndarray, pitch_deg: np.ndarray, roll_deg: np.ndarray, tol_deg: float) -> float:
    """First time after which max(|pitch|, |roll|) stays within ``tol_deg`` (nan if it never does)."""
    bad = np.flatnonzero(np.maximum(np.abs(pitch_deg), np.abs(roll_deg)) > tol_deg)
    if bad.size == 0:
        return 0.0
    return float(t[bad[-1] + 1]) if bad[-1] + 1 < t.size else math.nan


def obs_for(name: str, obs: np.ndarray) -> np.ndarray:
    """``obs`` with the level ground's terrain preview appended where the controller needs one (``mpc``)."""
    req = controller_class(name).env_requirements()
    n = 4 * len(req["terrain_preview_distances_m"]) if req.get("terrain_preview") else 0
    return np.concatenate([obs, np.zeros(obs.shape[:-1] + (n,))], axis=-1)


def overshoot_deg(angle_deg: np.ndarray) -> float:
    """Largest excursion past zero, to the side opposite the start (0 if it never crosses)."""
    return float(max(0.0, -np.min(angle_deg * np.sign(angle_deg[0]))))


@pytest.fixture(scope="module")
def level_obs() -> np.ndarray:
    """A real observation of the robot standing level on flat ground (float64 copy)."""
    env = gym.make("WheelLeg-InSitu-v0", case="table3-1")
    obs, _ = env.reset(seed=0, options={"pitch_deg": 0.0, "roll_deg": 0.0})
    env.close()
    return obs.astype(np.float64)


@pytest.fixture(scope="module")
def tilted_obs() -> np.ndarray:
    """A real observation of the table3-2 start (pitch 3.2 deg, roll 9.6 deg)."""
    env = gym.make("WheelLeg-InSitu-v0", case="table3-2")
    obs, _ = env.reset(seed=0)
    env.close()
    return obs.astype(np.float64)


def with_fields(obs: np.ndarray, **fields) -> np.ndarray:
    out = obs.copy()
    for name, value in fields.items():
        out[LAYOUT.slices[name]] = value
    return out


# --------------------------------------------------------------------------------------------------
# registry and the predict protocol
# --------------------------------------------------------------------------------------------------
def test_registry_names_and_unknown_name():
    assert CONTROLLER_NAMES == ("pid", "nsga2", "paper", "exact", "mpc")
    for name in CONTROLLER_NAMES:
        assert make_controller(name, ROBOT).name == name
    with pytest.raises(ValueError, match=r"unknown controller 'lqr'.*pid.*nsga2.*paper.*exact"):
        make_controller("lqr", ROBOT)


def test_unknown_parameter_lists_allowed():
    with pytest.raises(ValueError, match=r"unknown parameter.*'kp'.*allowed.*kp_pitch"):
        make_controller("pid", ROBOT, kp=3.0)
    with pytest.raises(ValueError, match="backend"):
        make_controller("nsga2", ROBOT, backend="cuda")


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_predict_shapes_and_batching(name, tilted_obs, level_obs):
    tilted_obs, level_obs = obs_for(name, tilted_obs), obs_for(name, level_obs)
    ctrl = make_controller(name, ROBOT)
    action, state = ctrl.predict(tilted_obs)
    assert action.shape == (4,) and action.dtype == np.float32 and state is None
    assert np.all(np.abs(action) <= 1.0) and np.any(action != 0.0)
    # float32 input as the env gives it, and extra trailing values (terrain preview) are accepted
    a32, _ = make_controller(name, ROBOT).predict(np.r_[tilted_obs, np.zeros(12)].astype(np.float32))
    assert a32.shape == (4,)
    # batched: one independent copy per row, each equal to a fresh controller on that row
    batch = np.stack([tilted_obs, level_obs, tilted_obs])
    batched = make_controller(name, ROBOT)
    actions, _ = batched.predict(batch, episode_start=np.ones(3, dtype=bool))
    assert actions.shape == (3, 4) and actions.dtype == np.float32
    for i in range(3):
        single, _ = make_controller(name, ROBOT).predict(batch[i])
        np.testing.assert_allclose(actions[i], single, atol=1e-6)
    assert len(batched.solve_times_s) == 3  # the copies share the solve-time record
    with pytest.raises(ValueError, match="observation must have shape"):
        ctrl.predict(np.zeros(7))


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_episode_start_resets_state(name, tilted_obs):
    tilted_obs = obs_for(name, tilted_obs)
    ctrl = make_controller(name, ROBOT)
    for _ in range(5):
        ctrl.predict(tilted_obs)
    again, _ = ctrl.predict(tilted_obs, episode_start=True)
    fresh, _ = make_controller(name, ROBOT).predict(tilted_obs)
    np.testing.assert_allclose(again, fresh, atol=1e-6)


def test_stroke_clamp_never_pushes_past_an_end():
    ctrl = make_controller("exact", ROBOT)
    g = GEOMETRY
    v = ROBOT.cylinder_speed_limit_m_s
    L = np.array([g.cylinder_max_m, g.cylinder_max_m - 1e-4, g.cylinder_min_m, g.cylinder_max_m + 1e-3])
    speed = ctrl.clamp_speeds(np.array([v, v, -v, -v]), L)
    assert speed[0] == 0.0  # at the end: no further
    assert speed[1] == pytest.approx(1e-4 / ROBOT.control_period_s)  # at most to the end in one period
    assert speed[2] == 0.0
    assert speed[3] == -v  # beyond the end: moving back in is allowed
    np.testing.assert_allclose(ctrl.clamp_speeds(np.array([1.0, -1.0, 0.0, 0.0]), np.full(4, 0.5)), [v, -v, 0, 0])


# --------------------------------------------------------------------------------------------------
# in-situ leveling (Table 3)
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_levels_in_situ_fast(name):
    t, pitch, roll, info, _ = run_insitu(name, "table3-2", duration_s=2.5)
    assert info["termination"] == ""
    assert max(abs(pitch[-1]), abs(roll[-1])) <= TOLERANCE_DEG[name], (pitch[-1], roll[-1])
    assert settle_time_s(t, pitch, roll, 1.0) < 1.5


@pytest.mark.slow
@pytest.mark.parametrize("name,case", list(itertools.product(CONTROLLER_NAMES, TABLE3)))
def test_levels_in_situ_all_table3_cases(name, case):
    t, pitch, roll, info, _ = run_insitu(name, case, duration_s=6.0)
    assert info["termination"] == ""
    assert max(abs(pitch[-1]), abs(roll[-1])) <= TOLERANCE_DEG[name]
    assert overshoot_deg(pitch) < 0.25 and overshoot_deg(roll) < 0.25


@pytest.mark.slow
def test_exact_levels_close_to_the_speed_bound():
    env = gym.make("WheelLeg-InSitu-v0", case="table3-1")
    obs, _ = env.reset(seed=0)
    env.close()
    t_min = float(bound.insitu_min_time_s(LAYOUT.get(obs, "cylinder_length"), ROBOT.cylinder_speed_limit_m_s))
    t, pitch, roll, _, _ = run_insitu("exact", "table3-1", duration_s=4.0)
    t_level = settle_time_s(t, pitch, roll, 0.2)
    assert t_min * 0.9 <= t_level <= t_min + 0.2


# --------------------------------------------------------------------------------------------------
# PID
# --------------------------------------------------------------------------------------------------
def _blocked_then_free(anti_windup: bool) -> tuple[np.ndarray, np.ndarray, float, float]:
    """3 s with the cylinders blocked (the PID sees the tilt, its commands are dropped), then 4 s free."""
    env = gym.make("WheelLeg-InSitu-v0", case="table3-2", duration_s=7.0)
    ctrl = make_controller("pid", env.unwrapped.robot, anti_windup=anti_windup)
    obs, _ = env.reset(seed=0)
    pitch, roll = [], []
    for k in range(350):
        action, _ = ctrl.predict(obs)
        obs, _, _, _, info = env.step(np.zeros(4) if k < 150 else action)
        if k >= 150:
            roll.append(math.degrees(info["true_attitude"][0]))
            pitch.append(math.degrees(info["true_attitude"][1]))
    env.close()
    integral = max(abs(ctrl.pitch_loop.integral), abs(ctrl.roll_loop.integral))
    return np.array(pitch), np.array(roll), integral, ctrl


def test_pid_anti_windup_recovers_without_overshoot():
    pitch, roll, _, ctrl = _blocked_then_free(anti_windup=True)
    assert overshoot_deg(pitch) < 0.3 and overshoot_deg(roll) < 0.3
    assert max(abs(pitch[-1]), abs(roll[-1])) < TOLERANCE_DEG["pid"]
    # the same run without anti-windup over-levels into the opposite tilt (the test can fail)
    pitch_w, roll_w, _, _ = _blocked_then_free(anti_windup=False)
    assert max(overshoot_deg(pitch_w), overshoot_deg(roll_w)) > 2.0


def test_pid_mixing_signs(tilted_obs):
    """Nose down (pitch > 0): extend the front, retract the rear; left up (roll > 0): extend the right."""
    ctrl = make_controller("pid", ROBOT)
    a, _ = ctrl.predict(with_fields(tilted_obs, roll=0.0, pitch=math.radians(2.0), roll_rate=0, pitch_rate=0))
    assert a[0] > 0 and a[1] > 0 and a[2] < 0 and a[3] < 0
    ctrl.reset()
    a, _ = ctrl.predict(with_fields(tilted_obs, roll=math.radians(2.0), pitch=0.0, roll_rate=0, pitch_rate=0))
    assert a[0] > 0 and a[3] > 0 and a[1] < 0 and a[2] < 0


def test_pid_stroke_centring_heaves_to_mid_stroke_without_touching_the_levelling():
    """``centre_stroke_s``: the legs' mean goes to mid-stroke; the levelling part of every command (its leg pattern
    without the mean) is the plain pid's for the same observation, and no leg exceeds the speed limit."""
    env = gym.make("WheelLeg-Course-v0", terrain="paper", max_episode_s=6.0)  # its run-in: the legs at 472 mm
    centred = make_controller("pid", env.unwrapped.robot, centre_stroke_s=0.5)
    plain = make_controller("pid", env.unwrapped.robot)
    lo, hi = env.unwrapped.robot.stroke_m
    obs, _ = env.reset(seed=0)
    length = env.unwrapped.robot.layout.get(obs, "cylinder_length")
    assert abs(float(np.mean(length)) - 0.5 * (lo + hi)) > 0.02  # the run starts off-centre
    for _ in range(250):
        a, _ = centred.predict(obs)
        b, _ = plain.predict(obs)
        length = env.unwrapped.robot.layout.get(obs, "cylinder_length")
        if np.all((length > lo + 1e-3) & (length < hi - 1e-3)):  # no stroke clamp
            np.testing.assert_allclose(a - a.mean(), b - b.mean(), atol=1e-5)
        assert np.all(np.abs(a) <= 1.0 + 1e-9)
        obs, *_ = env.step(a)
    length = env.unwrapped.robot.layout.get(obs, "cylinder_length")
    assert abs(float(np.mean(length)) - 0.5 * (lo + hi)) < 2e-3
    with pytest.raises(ValueError, match="centre_stroke_s = inf: out of range"):
        make_controller("pid", ROBOT, centre_stroke_s=math.inf)
    with pytest.raises(ValueError, match="centre_stroke_s must be a finite number >= 0"):
        make_controller("pid", ROBOT, centre_stroke_s=-1.0)


# --------------------------------------------------------------------------------------------------
# NSGA-II
# --------------------------------------------------------------------------------------------------
def _random_problem(rng: np.random.Generator, tilt_deg: float = 3.0) -> LevelingProblem:
    L = rng.uniform(0.43, 0.56, 4)
    theta = rng.uniform(-0.3, 0.3, 4)
    roll, pitch = np.radians(rng.uniform(-tilt_deg, tilt_deg, 2))
    return LevelingProblem.from_state(
        L, theta, roll, pitch, rng.uniform(500, 1200, 4), ROBOT,
        previous_m=rng.uniform(-6e-4, 6e-4, 4), accel_limit_m_s2=0.75,
    )


def _naive_rank(F: np.ndarray) -> np.ndarray:
    n = len(F)
    dom = [[bool(np.all(F[i] <= F[j]) and np.any(F[i] < F[j])) for j in range(n)] for i in range(n)]
    rank, left, r = np.full(n, -1), set(range(n)), 0
    while left:
        front = {j for j in left if not any(dom[i][j] for i in left)}
        for j in front:
            rank[j] = r
        left -= front
        r += 1
    return rank


def test_nondominated_sort_and_crowding_match_naive():
    rng = np.random.default_rng(3)
    for _ in range(5):
        F = np.round(rng.random((40, 3)), 1)  # ties on purpose
        rank = nondominated_rank(F)
        np.testing.assert_array_equal(rank, _naive_rank(F))
        cd = crowding_distance(F, rank)
        for r in np.unique(rank):  # naive crowding per front
            idx = np.flatnonzero(rank == r)
            ref = np.zeros(idx.size)
            for k in range(3):
                order = np.argsort(F[idx, k], kind="stable")
                f = F[idx[order], k]
                span = f[-1] - f[0]
                contrib = np.zeros(idx.size)
                contrib[1:-1] = (f[2:] - f[:-2]) / span if span > 0 else 0.0
                contrib[[0, -1]] = np.inf
                ref[order] += contrib
            finite = np.isfinite(ref)
            np.testing.assert_array_equal(np.isfinite(cd[idx]), finite)
            np.testing.assert_allclose(cd[idx][finite], ref[finite], atol=1e-12)


def test_jacobian_predictor_matches_attitude_function():
    """The linearised G over one period's adjustments agrees with G itself (Kabsch) to 1e-3 deg."""
    rng = np.random.default_rng(5)
    for _ in range(10):
        L = rng.uniform(0.43, 0.56, 4)
        theta = rng.uniform(-0.5, 0.5, 4)
        roll, pitch = np.radians(rng.uniform(-10, 10)), np.radians(rng.uniform(-20, 20))
        att0, J = attitude_jacobian(L, theta, roll, pitch)
        np.testing.assert_allclose(att0, [pitch, roll], atol=1e-12)
        dL = rng.uniform(-6e-4, 6e-4, (20, 4))
        exact = predicted_attitude(L, theta, roll, pitch, dL)
        np.testing.assert_allclose(att0 + dL @ J.T, exact, atol=math.radians(1e-3))


def test_jacobian_agrees_with_the_exact_inverse():
    """Near level, the exact leveling adjustment is predicted to level the body (one attitude model)."""
    rng = np.random.default_rng(6)
    for _ in range(10):
        L = rng.uniform(0.45, 0.55, 4)
        theta = rng.uniform(-0.3, 0.3, 4)
        roll, pitch = np.radians(rng.uniform(-0.05, 0.05, 2))
        target, _, feasible = level_lengths(L, theta, roll, pitch, rise_mode="fastest")
        assert feasible
        att0, J = attitude_jacobian(L, theta, roll, pitch)
        assert np.all(np.abs(att0 + J @ (target - L)) < math.radians(2e-3))


def test_problem_bounds_respect_speed_stroke_and_acceleration():
    g = GEOMETRY
    L = np.array([g.cylinder_max_m, g.cylinder_min_m, 0.5, 0.5])
    pb = LevelingProblem.from_state(L, np.zeros(4), 0.0, 0.05, np.full(4, 870.0), ROBOT)
    step = ROBOT.cylinder_speed_limit_m_s * ROBOT.control_period_s
    np.testing.assert_allclose(pb.lower_m, [-step, 0.0, -step, -step])
    np.testing.assert_allclose(pb.upper_m, [0.0, step, step, step])
    pb = LevelingProblem.from_state(
        L, np.zeros(4), 0.0, 0.05, np.full(4, 870.0), ROBOT, previous_m=np.full(4, step), accel_limit_m_s2=0.75
    )
    reach = 0.75 * ROBOT.control_period_s**2
    np.testing.assert_allclose(pb.lower_m[2:], step - reach)


def test_ground_force_objective_wants_the_twist_that_balances_the_diagonals():
    pb = LevelingProblem.from_state(np.full(4, 0.5), np.zeros(4), 0.0, 0.0, np.array([1200, 600, 1200, 600.0]), ROBOT)
    assert pb.twist_target_m < 0  # rf-lr diagonal overloaded: retract it, extend the other
    X, F, rank = nsga2_minimize(pb, np.zeros((1, 4)), pop_size=32, n_gen=30, rng=np.random.default_rng(0))
    best = X[select_compromise(pb, X, F, rank)]
    assert best @ (DIAGONAL_SIGN * pb.dpz_dlength) == pytest.approx(pb.twist_target_m, abs=2e-5)


def test_hand_nsga2_matches_the_pymoo_oracle():
    """Same problem, same initial population, same budget: the hand version is as good as pymoo's NSGA2."""
    rng = np.random.default_rng(1)
    for trial in range(4):
        pb = _random_problem(rng, tilt_deg=0.05 if trial == 0 else 3.0)
        X0 = np.zeros((1, 4))
        hand, oracle = [], []
        for seed in range(2):
            X, F, r = nsga2_minimize(pb, X0, pop_size=32, n_gen=20, rng=np.random.default_rng(seed))
            hand.append(pb.compromise_score(F)[select_compromise(pb, X, F, r)])
            X, F, r = pymoo_minimize(pb, X0, pop_size=32, n_gen=20, seed=seed)
            oracle.append(pb.compromise_score(F)[select_compromise(pb, X, F, r)])
        # scores are in deg-equivalents: 5 % or 0.02 deg
        assert np.mean(hand) <= 1.05 * np.mean(oracle) + 0.02, (trial, hand, oracle)


def test_nsga2_pymoo_backend_runs_in_the_controller(tilted_obs):
    ctrl = make_controller("nsga2", ROBOT, backend="pymoo", pop_size=16, n_gen=5)
    hand = make_controller("nsga2", ROBOT, pop_size=16, n_gen=5)
    a, _ = ctrl.predict(tilted_obs)
    b, _ = hand.predict(tilted_obs)
    assert a.shape == (4,) and np.all(np.abs(a) <= 1) and np.any(a != 0)
    tilt0 = math.hypot(LAYOUT.get(tilted_obs, "pitch")[0], LAYOUT.get(tilted_obs, "roll")[0])
    for c in (ctrl, hand):  # both choose an adjustment predicted to reduce the tilt
        assert math.hypot(*c.last_objectives[:2]) < tilt0 - math.radians(0.01)


# --------------------------------------------------------------------------------------------------
# the exact inverse
# --------------------------------------------------------------------------------------------------
def test_exact_targets_level_the_analytic_model():
    """Random lengths, arm angles and attitude: the target lengths put a level body over the same wheel
    heights, so G gives zero attitude for them (to 1e-6 deg)."""
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(200):
        L = rng.uniform(GEOMETRY.cylinder_min_m, GEOMETRY.cylinder_max_m, 4)
        theta = rng.uniform(-0.6, 0.6, 4)
        roll, pitch = np.radians(rng.uniform(-10, 10)), np.radians(rng.uniform(-20, 20))
        h = kinematics.wheel_heights_level_frame(L, theta, roll, pitch)
        target, rise, feasible = level_lengths(L, theta, roll, pitch, rise_mode="centred", stroke_margin_m=0.0)
        if not feasible:
            continue
        checked += 1
        assert np.all(target >= GEOMETRY.cylinder_min_m - 1e-12) and np.all(target <= GEOMETRY.cylinder_max_m + 1e-12)
        # the level body over the new legs: wheel heights are the old ones, shifted by the rise
        np.testing.assert_allclose(kinematics.wheel_heights_level_frame(target, theta, 0.0, 0.0), h - rise, atol=1e-9)
        # and G of the new legs over the held wheel heights (horizontal positions as the new legs put them)
        w_new = kinematics.wheel_centres_body(target, theta)
        W = np.c_[w_new[:, :2], h]
        att = kinematics.attitude(target, theta, W)
        assert np.all(np.abs(np.degrees(att[:2])) < 1e-6)
    assert checked > 50


def test_exact_rise_modes_and_margin():
    rng = np.random.default_rng(8)
    pz_lo, pz_hi = kinematics.pz_range_m()
    for _ in range(30):
        L = rng.uniform(0.44, 0.55, 4)
        roll, pitch = np.radians(rng.uniform(-3, 3, 2))
        rises = {}
        for mode in RISE_MODES:
            target, rises[mode], feasible = level_lengths(
                L, np.zeros(4), roll, pitch, rise_mode=mode, stroke_margin_m=0.01
            )
            assert feasible
            _, pz = kinematics.leg_position(target)
            assert pz.min() >= pz_lo + 0.01 - 1e-9 and pz.max() <= pz_hi - 0.01 + 1e-9
        assert rises["lowest"] <= rises["fastest"] + 1e-12 and rises["lowest"] <= rises["centred"] + 1e-12
    with pytest.raises(ValueError, match="rise_mode"):
        make_controller("exact", ROBOT, rise_mode="highest")


def test_exact_twist_balances_the_diagonal_load(level_obs):
    ctrl = make_controller("exact", ROBOT)
    obs = with_fields(level_obs, wheel_force=[1200.0, 600.0, 1200.0, 600.0])
    a, _ = ctrl.predict(obs)
    assert a @ DIAGONAL_SIGN < 0  # retract the overloaded rf-lr diagonal
    assert abs(a @ np.array([1, 1, -1, -1.0])) < 1e-6 and abs(a @ np.array([1, -1, -1, 1.0])) < 1e-6


#: Leg patterns of the symmetric stance (rf, lf, lr, rr): heave, pitch, roll; DIAGONAL_SIGN is the twist.
HEAVE, PITCH, ROLL = np.ones(4), np.array([1.0, 1.0, -1.0, -1.0]), np.array([-1.0, 1.0, 1.0, -1.0])


def test_allocate_speeds_is_the_straight_line_when_unsaturated():
    k = np.array([3.66, 3.65, 3.67, 3.64])
    dz = np.array([0.4, -0.2, 0.3, -0.1]) * 1e-3
    twist = DIAGONAL_SIGN * 2e-3
    v = ROBOT.cylinder_speed_limit_m_s
    out = allocate_speeds(dz, k, 0.1, np.full(4, -v), np.full(4, v), twist)
    np.testing.assert_allclose(out, (dz / 0.1 + twist) / k, rtol=1e-12)


def test_allocate_speeds_saturated_keeps_the_twist_and_the_tilt_direction():
    """Seed 1010 of the hills (module docstring of wheelleg.baselines.exact): the terrain asks for more than the limit.
    The priority allocation keeps the stance's twist exactly (all four wheels stay down) and shrinks only the
    tilt, as one vector; scaling the whole line (the uniform tracker) loses twist."""
    v = ROBOT.cylinder_speed_limit_m_s
    k = np.full(4, 3.66)
    tau = 0.1
    dz = np.array([-38.0, -16.0, 31.0, 38.0]) * 1e-3 * k * tau  # P_z error whose straight line is that speed
    out = allocate_speeds(dz, k, tau, np.full(4, -v), np.full(4, v))
    assert np.all(np.abs(out) <= v + 1e-12)
    assert out.max() == pytest.approx(v) and out.min() == pytest.approx(-v)  # uses the whole box
    want = dz / tau / k
    assert DIAGONAL_SIGN @ out == pytest.approx(DIAGONAL_SIGN @ want, abs=1e-12)  # twist kept
    tilt_want = np.array([want @ PITCH, want @ ROLL])
    tilt_got = np.array([out @ PITCH, out @ ROLL])
    scale = tilt_got @ tilt_want / (tilt_want @ tilt_want)
    np.testing.assert_allclose(tilt_got, scale * tilt_want, atol=1e-12)  # same direction, shrunk
    assert 0.7 < scale < 1.0
    uniform = want / (np.abs(want).max() / v)
    assert abs(DIAGONAL_SIGN @ (want - uniform)) > 5e-3  # the uniform tracker falls > 5 mm/s behind the twist
    # at a tilt rate within 10 % of the uniform tracker's: the twist is paid for by the heave and the free legs
    assert tilt_got @ tilt_want > 0.9 * (np.array([uniform @ PITCH, uniform @ ROLL]) @ tilt_want)


def test_allocate_speeds_respects_a_stroke_end():
    """A leg that may not extend (at its stroke end: hi = 0) gets no extension; the heave moves instead."""
    v = ROBOT.cylinder_speed_limit_m_s
    k = np.full(4, 3.66)
    dz = np.array([-2.0, -2.0, 2.0, 2.0]) * 1e-3  # pitch only: the rear legs extend
    hi = np.array([v, v, v, 0.0])
    out = allocate_speeds(dz, k, 0.1, np.full(4, -v), hi)
    assert out[3] <= 1e-12 and np.all(out >= -v - 1e-12) and np.all(out <= hi + 1e-12)
    assert out @ PITCH < -0.01  # still levels (front down relative to the rear), at a reduced rate
    assert abs(out @ DIAGONAL_SIGN) < 1e-12 and abs(out @ ROLL) < 1e-12


def test_exact_twist_integral_ramps_under_a_steady_load_difference(level_obs):
    """A diagonal load difference that does not go away: the integral keeps adding twist speed; without it the
    twist speed stays at the proportional value."""
    obs = with_fields(level_obs, wheel_force=[1200.0, 600.0, 1200.0, 600.0])
    twist = {}
    for ti in (0.5, None):
        ctrl = make_controller("exact", ROBOT, twist_integral_s=ti)
        a = [ctrl.predict(obs)[0] @ DIAGONAL_SIGN for _ in range(20)]
        assert a[0] < 0  # retract the overloaded rf-lr diagonal
        twist[ti] = (a[0], a[-1])
    assert twist[None][-1] == pytest.approx(twist[None][0], rel=1e-6)
    assert twist[0.5][-1] < 1.5 * twist[0.5][0]  # grows (more negative) by half at least


def test_exact_leaky_twist_integral_forgets_inside_the_deadband(level_obs):
    """With ``twist_integral_leak_s`` the integral decays by exp(-dt / leak) a period while the diagonal load
    stays inside the deadband; a pure integral holds its value there."""
    balanced = with_fields(level_obs, wheel_force=[900.0, 900.0, 900.0, 900.0])
    held = {}
    for leak in (None, 1.0):
        ctrl = make_controller("exact", ROBOT, twist_integral_leak_s=leak)
        ctrl.twist_integral_m_s = 0.004
        for _ in range(25):
            ctrl.predict(balanced)
        held[leak] = ctrl.twist_integral_m_s
    assert held[None] == 0.004
    assert held[1.0] == pytest.approx(0.004 * math.exp(-25 * ROBOT.control_period_s / 1.0), rel=1e-9)
    with pytest.raises(ValueError, match="twist_integral_leak_s"):
        make_controller("exact", ROBOT, twist_integral_leak_s=-1.0)


def test_exact_landing_twist_ramps_with_the_airborne_time(level_obs):
    ctrl = make_controller("exact", ROBOT, twist_integral_s=None)
    k = kinematics.dpz_dlength(LAYOUT.get(level_obs, "cylinder_length"))
    force = np.array([1500.0, 0.0, 1500.0, 900.0])  # lf off the ground
    cap = ctrl.params.twist_share * ROBOT.cylinder_speed_limit_m_s
    early = ctrl.twist_speed_m_s(force, k, airborne_time_s=0.02)
    late = ctrl.twist_speed_m_s(force, k, airborne_time_s=0.15)
    np.testing.assert_allclose(late, -DIAGONAL_SIGN * cap)  # extend lf (and rr), retract rf and lr, at the share
    np.testing.assert_allclose(early, late * 0.02 / ctrl.params.landing_ramp_s)
    np.testing.assert_allclose(ctrl.twist_speed_m_s(force, k), late)  # no airborne time given: no ramp


def test_exact_rejects_bad_new_parameters():
    with pytest.raises(ValueError, match="unknown parameter.*allocation"):
        make_controller("exact", ROBOT, allocation="greedy")
    with pytest.raises(ValueError, match="twist_integral_s"):
        make_controller("exact", ROBOT, twist_integral_s=0.0)


def _course_peaks(terrain: str, controller=None, **params) -> tuple[float, float, float]:
    """Max |pitch|, max |roll| (deg) and virtual-leg time (s) of exact (or ``controller(robot, **params)``) over
    one course episode."""
    env = gym.make("WheelLeg-Course-v0", terrain=terrain, terrain_kwargs={"seed": 1010} if terrain == "hills" else {})
    robot = env.unwrapped.robot
    ctrl = make_controller("exact", robot, **params) if controller is None else controller(robot, **params)
    obs, info = env.reset(seed=0)
    pitch = roll = vl = 0.0
    start = True
    while True:
        action, _ = ctrl.predict(obs, episode_start=start)
        start = False
        obs, _, terminated, truncated, info = env.step(action)
        roll = max(roll, abs(math.degrees(info["true_attitude"][0])))
        pitch = max(pitch, abs(math.degrees(info["true_attitude"][1])))
        vl += env.unwrapped.dt * float(np.any(np.asarray(info["virtual_leg"]) > 0))
        if terminated or truncated:
            break
    env.close()
    assert not terminated
    return pitch, roll, vl


@pytest.mark.slow
def test_exact_on_hills_seed_1010_beats_the_uniform_tracker_and_nsga2():
    """The saturated stretch of hills seed 1010 (module docstring of wheelleg.baselines.exact): the priority allocation
    with the twist integral and the tilt feedforward stays under NSGA-II's pitch and roll peaks there, run here on
    the same episode (~70-90 s of the run), without a virtual leg; the earlier uniform tracker reached 5.56 / 2.16
    deg. Measured: exact 3.79 / 1.44 deg, no virtual leg; nsga2 4.39 / 1.64 deg, 7.8 s of virtual leg (the committed
    docs/benchmark/hills_nsga2.json, from another build's numerics: 4.26 / 1.82 deg)."""
    pitch, roll, vl = _course_peaks("hills")
    nsga2 = _course_peaks("hills", lambda robot: make_controller("nsga2", robot))
    old = _course_peaks(
        "hills", UniformTrackerExact, twist_integral_s=None, tilt_feedforward_tau_s=None, landing_ramp_s=None
    )
    # beats nsga2 on both peaks by 5 % at least (measured: 14 % and 12 %), with no virtual leg where nsga2 has some
    assert pitch < 0.95 * nsga2[0] and roll < 0.95 * nsga2[1], ((pitch, roll), nsga2)
    assert vl == 0.0 and nsga2[2] > 0.0, (vl, nsga2)
    # regression bounds near the measured peaks
    assert pitch < 4.0 and roll < 1.55, (pitch, roll)
    assert old[0] > 5.0 and old[1] > 2.0 and old[0] > pitch + 1.0, old


# --------------------------------------------------------------------------------------------------
# the paper's pose-control system
# --------------------------------------------------------------------------------------------------
def test_paper_virtual_leg_compensation_coupling(level_obs, monkeypatch):
    ctrl = make_controller("paper", ROBOT)
    v = ROBOT.cylinder_speed_limit_m_s
    monkeypatch.setattr(ctrl.leveler, "compute_speeds", lambda obs: np.array([-0.5, 0.5, -0.5, 0.0]) * v)
    obs = with_fields(level_obs, virtual_leg=[1.0, 1.0, 0.0, 0.0])
    a, _ = ctrl.predict(obs)
    # leg 0: leveling retracts, compensation extends -> compensation wins, amplified (2 x 0.3)
    # leg 1: both extend -> leveling + base compensation; legs 2, 3: leveling alone
    np.testing.assert_allclose(a, [0.6, 0.8, -0.5, 0.0], atol=1e-6)
    assert ctrl.last_modes == ("level", "compensate")


def test_paper_com_height_lowering(level_obs):
    ctrl = make_controller("paper", ROBOT)
    high = with_fields(level_obs, com_height=ROBOT.com_height_danger_m + 0.05)
    actions = [ctrl.predict(high)[0] for _ in range(40)]
    quiet_steps = round(0.5 / ROBOT.control_period_s)
    assert all(np.all(a == 0) for a in actions[: quiet_steps - 1])  # waits for the quiet time
    np.testing.assert_allclose(actions[-1], [-0.5] * 4)  # then retracts all four
    low = with_fields(level_obs, com_height=ROBOT.com_height_danger_m - 0.03)
    assert np.all(ctrl.predict(low)[0] == 0)  # below the hysteresis band: stops
    # a leveling demand vetoes the lowering and restarts the quiet time
    ctrl.reset()
    tilted = with_fields(high, pitch=math.radians(2.0))
    a, _ = ctrl.predict(tilted)
    assert ctrl.last_modes == ("level",) and a[0] > 0 and a[2] < 0


# --------------------------------------------------------------------------------------------------
# bounds
# --------------------------------------------------------------------------------------------------
def _grid_min_tilt(ground: np.ndarray, xy: np.ndarray, span_rad: float = 0.5, n: int = 801):
    """Brute force over a (pitch, roll) grid, straight from the model statement: some body height puts every
    P_z_i = Z + O1_z - x_i p + y_i r - g_i - r_w inside the reachable range."""
    pz_lo, pz_hi = kinematics.pz_range_m()
    p, r = np.meshgrid(np.linspace(-span_rad, span_rad, n), np.linspace(-span_rad, span_rad, n), indexing="ij")
    a = -ground[None, None, :] - p[..., None] * xy[:, 0] + r[..., None] * xy[:, 1]  # P_z_i - Z - const
    feasible = (pz_lo - a).max(axis=-1) <= (pz_hi - a).min(axis=-1)
    if not feasible.any():
        return None
    norm = np.where(feasible, np.hypot(p, r), np.inf)
    return float(norm.min()), float(2 * span_rad / (n - 1))


def test_bound_zero_on_flat_and_planar_ground():
    pitch, roll, feasible = bound.min_tilt_rad(np.zeros(4))
    assert pitch == 0.0 and roll == 0.0 and feasible
    xy = bound.nominal_wheel_xy_m()
    plane = -0.2 * xy[:, 0] + 0.1 * xy[:, 1]  # a 11 deg slope, 6 deg cross-slope: within the stroke
    pitch, roll, feasible = bound.min_tilt_rad(plane, xy)
    assert abs(pitch) < 1e-12 and abs(roll) < 1e-12 and feasible


def test_bound_matches_grid_search_on_random_terrain():
    rng = np.random.default_rng(11)
    xy = bound.nominal_wheel_xy_m()
    ground = rng.uniform(-0.45, 0.45, (12, 4))
    pitch, roll, feasible = bound.min_tilt_rad(ground, xy)
    assert pitch.shape == (12,) and feasible.shape == (12,)
    A, b = bound.tilt_constraints(ground, xy)
    n_checked = 0
    for t in range(12):
        ref = _grid_min_tilt(ground[t], xy)
        if ref is None:
            assert not feasible[t]
            continue
        n_checked += 1
        assert feasible[t]
        best, step = ref
        exact = math.hypot(pitch[t], roll[t])
        assert exact <= best + 1e-9  # never worse than any feasible grid point
        assert exact >= best - step * 1.5  # and the grid gets within its resolution
        assert np.all(A[t] @ [pitch[t], roll[t]] <= b[t] + 1e-9)  # the bound is itself reachable
        # scalar call agrees with the vectorised one
        p1, r1, _ = bound.min_tilt_rad(ground[t], xy)
        assert p1 == pytest.approx(pitch[t], abs=1e-12) and r1 == pytest.approx(roll[t], abs=1e-12)
    assert n_checked >= 6


def test_bound_infeasible_twist_is_flagged():
    xy = bound.nominal_wheel_xy_m()
    stroke_pz = np.diff(kinematics.pz_range_m())[0]
    twisted = DIAGONAL_SIGN * stroke_pz  # one diagonal a whole P_z range above the other
    pitch, roll, feasible = bound.min_tilt_rad(twisted, xy)
    assert not feasible and np.isfinite(pitch) and np.isfinite(roll)


def test_insitu_min_time():
    assert float(bound.insitu_min_time_s(np.array([0.45, 0.50, 0.55, 0.47]), 0.03)) == pytest.approx(0.1 / 0.06)
    np.testing.assert_allclose(bound.insitu_min_time_s(np.full((3, 4), 0.5)), 0.0)
    with pytest.raises(ValueError):
        bound.insitu_min_time_s(np.zeros(4), 0.0)


# --------------------------------------------------------------------------------------------------
# timing budgets (slow: wall-clock numbers on a shared machine)
# --------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_solve_time_budgets():
    _, _, _, _, exact = run_insitu("exact", "table3-1", duration_s=3.0)
    _, _, _, _, nsga2 = run_insitu("nsga2", "table3-1", duration_s=3.0)
    assert exact.solve_time_stats()["p50_s"] <= 0.2e-3
    assert nsga2.solve_time_stats()["p95_s"] <= 20e-3
