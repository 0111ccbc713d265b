"""The paper's attitude model: linkage, forward model F, attitude function G (eqs. 1-20)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wheelleg_env import kinematics as K
from wheelleg_env.geometry import GEOMETRY as G
from wheelleg_env.geometry import PZ_RANGE_MM, TABLE2_CLEARANCE_MM, TABLE2_EXTENSION_MM, fit_linkage

#: The paper's numbers, typed here so that a typo in the code cannot agree with itself: Table 2 (cylinder extension
#: -> ground clearance, mm) and section 1.2 (the range of P_z over the stroke, mm).
PAPER_TABLE2_EXTENSION_MM = (0.0, 30.0, 60.0, 90.0, 120.0, 150.0)
PAPER_TABLE2_CLEARANCE_MM = (24.6, 134.7, 244.3, 354.1, 464.3, 574.3)
PAPER_PZ_RANGE_MM = (-78.5, 471.1)

LMIN, LMAX = G.cylinder_min_m, G.cylinder_max_m
lengths = st.floats(LMIN, LMAX, allow_nan=False)
arms = st.floats(-math.pi / 4, math.pi / 4, allow_nan=False)
angles = st.floats(-1.2, 1.2, allow_nan=False)


def random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    L = rng.uniform(LMIN, LMAX, (n, 4))
    th = rng.uniform(-math.pi / 4, math.pi / 4, (n, 4))
    att = np.stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-1.2, 1.2, n), rng.uniform(-3.1, 3.1, n)], axis=1)
    pos = rng.normal(scale=20.0, size=(n, 3))
    return L, th, att, pos


def test_forward_then_attitude_recovers_random_poses_batched():
    L, th, att, pos = random_poses(5000)
    W = K.forward_model(L, th, att, pos)
    assert W.shape == (5000, 4, 3)
    np.testing.assert_allclose(K.attitude(L, th, W), att, atol=1e-9)


def test_single_pose_path_equals_batched():
    L, th, att, pos = random_poses(50, seed=1)
    W = K.forward_model(L, th, att, pos)
    batched = K.attitude(L, th, W)
    for i in range(50):
        np.testing.assert_allclose(K.attitude(L[i], th[i], W[i]), batched[i], atol=1e-12)


def test_pz_range_and_table2_golden_values():
    # the code's copies of the paper's tables (the linkage fit reads them) are the paper's
    assert tuple(TABLE2_EXTENSION_MM) == PAPER_TABLE2_EXTENSION_MM
    assert tuple(TABLE2_CLEARANCE_MM) == PAPER_TABLE2_CLEARANCE_MM
    assert tuple(PZ_RANGE_MM) == PAPER_PZ_RANGE_MM
    lo, hi = K.pz_range_m()
    assert lo * 1e3 == pytest.approx(PAPER_PZ_RANGE_MM[0], abs=0.01)
    assert hi * 1e3 == pytest.approx(PAPER_PZ_RANGE_MM[1], abs=0.01)
    ext = np.asarray(PAPER_TABLE2_EXTENSION_MM) / 1e3
    _, pz = K.leg_position(LMIN + ext)
    np.testing.assert_allclose((pz + G.clearance_offset_m) * 1e3, PAPER_TABLE2_CLEARANCE_MM, atol=0.1)


def test_px_first_grows_then_shrinks():
    L = np.linspace(LMIN, LMAX, 301)
    px, pz = K.leg_position(L)
    k = int(np.argmax(px))
    assert 0 < k < len(L) - 1
    assert np.all(np.diff(px[: k + 1]) > 0) and np.all(np.diff(px[k:]) < 0)
    assert np.all(np.diff(pz) > 0)  # P_z increases with L (section 1.2)


def test_right_front_wheel_centre_is_eq5():
    L, th = 0.5, 0.3
    px, pz = K.leg_position(L)
    x, y, z = G.leg_origins_m[0]
    w = K.wheel_centres_body(np.array([L, L, L, L]), np.array([th, 0, 0, 0]))[0]
    np.testing.assert_allclose(w, [x + px * math.cos(th), y - px * math.sin(th), z - pz], atol=1e-15)


def test_stored_linkage_is_the_fit():
    fit = fit_linkage()
    assert fit["max_residual_mm"] <= 0.1
    for name in ("link_ch_m", "link_he_m", "anchor_c_angle_rad", "fork_eg_m", "clearance_offset_m"):
        # 10 nm / 1e-8 rad: the least-squares fit converges to a few nanometres, and its last digits move with the
        # solver's build (1.4e-9 m between two machines' scipy); the stored values keep ten decimals
        assert getattr(G, name) == pytest.approx(fit[name], abs=1e-8), name


def test_length_from_pz_round_trip_and_derivative():
    L = np.linspace(LMIN, LMAX, 101)
    _, pz = K.leg_position(L)
    np.testing.assert_allclose(K.length_from_pz(pz), L, atol=1e-12)
    h = 1e-7
    numeric = (K.leg_position(L[1:-1] + h)[1] - K.leg_position(L[1:-1] - h)[1]) / (2 * h)
    np.testing.assert_allclose(K.dpz_dlength(L[1:-1]), numeric, rtol=1e-6)


def test_reflection_guard_keeps_a_rotation():
    L, th, att, pos = random_poses(20, seed=3)
    w = K.wheel_centres_body(L, th)
    mirrored = w * np.array([1.0, 1.0, -1.0])
    R, _ = K.kabsch(w, mirrored)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    R1, _ = K.kabsch(w[0], mirrored[0])
    np.testing.assert_allclose(np.linalg.det(R1), 1.0, atol=1e-12)


def test_leveling_inverse_levels_the_model():
    L, th, att, _ = random_poses(200, seed=4)
    att[:, :2] *= 0.05
    h = K.wheel_heights_level_frame(L, th, att[:, 0], att[:, 1])
    pz_new = K.level_pz(h, 0.0)
    # the level body over the same wheel heights: every wheel's height equals O1_z - P_z
    np.testing.assert_allclose(G.leg_origin_z_m - pz_new, h, atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(st.lists(lengths, min_size=4, max_size=4), st.lists(arms, min_size=4, max_size=4),
       angles, angles, st.floats(-3.1, 3.1))
def test_property_forward_inverse_identity(L, th, roll, pitch, yaw):
    W = K.forward_model(np.array(L), np.array(th), np.array([roll, pitch, yaw]), np.array([1.0, -2.0, 0.5]))
    np.testing.assert_allclose(K.attitude(np.array(L), np.array(th), W), [roll, pitch, yaw], atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(lengths)
def test_property_pz_round_trip(L):
    _, pz = K.leg_position(L)
    assert float(K.length_from_pz(pz)) == pytest.approx(L, abs=1e-12)


@pytest.mark.parametrize("bad", [0.4, 0.58, -1.0])
def test_length_outside_stroke_is_rejected_with_the_range(bad):
    with pytest.raises(ValueError, match=r"422.*572"):
        K.leg_position(bad)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_inputs_are_rejected(bad):
    with pytest.raises(ValueError, match="finite"):
        K.leg_position(bad)
    with pytest.raises(ValueError, match="finite"):
        K.attitude(np.full(4, 0.5), np.zeros(4), np.full((4, 3), bad))


def test_arm_angle_and_pz_out_of_range_are_rejected():
    with pytest.raises(ValueError, match="45 deg"):
        K.wheel_centres_body(np.full(4, 0.5), np.full(4, 1.0))
    with pytest.raises(ValueError, match=r"-78\.5 to 471\.1"):
        K.length_from_pz(0.6)
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 3\)"):
        K.attitude(np.full(4, 0.5), np.zeros(4), np.zeros((3, 3)))
