"""Tests of wheelleg_env.terrain: the paper course's shape, procedural terrains, validation and the MuJoCo hfield."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from wheelleg_env import terrain as T

TAN15, TAN30 = np.tan(np.radians(15.0)), np.tan(np.radians(30.0))


@pytest.fixture(scope="module")
def course() -> T.Terrain:
    return T.paper(cell_size_m=0.05)


@pytest.fixture(scope="module")
def diagonal() -> T.Terrain:
    return T.paper_diagonal(cell_size_m=0.05)


# --- the paper course ------------------------------------------------------------------------------------


def test_paper_layout(course):
    names = [f.name for f in course.features]
    assert names == ["arc_bump", "trapezoid_15deg", "trapezoid_30deg", "arc_pit"]
    lengths = [f.x_end_m - f.x_start_m for f in course.features]
    assert lengths == pytest.approx([10.0, 10.0, 9.5, 7.2])
    assert course.features == T.paper_features()
    x_min, x_max, y_min, y_max = course.bounds_m
    assert x_min < course.start_x_m - 2.0 and course.start_x_m + 5.0 < course.features[0].x_start_m
    assert course.features[-1].x_end_m + 3.0 < course.end_x_m < x_max - 2.0
    assert (y_min, y_max) == pytest.approx((-3.0, 3.0))


def test_paper_heights(course):
    bump, trap15, trap30, pit = course.features
    mid = lambda f: (f.x_start_m + f.x_end_m) / 2  # noqa: E731
    assert course.height_at(mid(bump), 0.0) == pytest.approx(1.3, abs=1e-3)
    assert course.height_at(mid(trap15), 0.0) == pytest.approx(0.3, abs=1e-9)
    assert course.height_at(mid(trap30), 0.0) == pytest.approx(0.5, abs=1e-9)
    assert course.height_at(mid(pit), 0.0) == pytest.approx(-0.4, abs=1e-3)
    assert course.heights_m.max() == pytest.approx(1.3, abs=1e-3)
    assert course.heights_m.min() == pytest.approx(-0.4, abs=1e-3)
    # the flats (run-in, gaps, run-out) are at 0, and each feature begins and ends on its stated x
    flats = [course.start_x_m, 21.0, 37.0, 52.5, course.end_x_m]
    assert np.allclose(course.height_at(np.array(flats), 0.0), 0.0)
    for f, sign in zip(course.features, (1, 1, 1, -1)):
        assert course.height_at(f.x_start_m - 0.01, 0.0) == pytest.approx(0.0, abs=1e-9)
        assert course.height_at(f.x_end_m + 0.01, 0.0) == pytest.approx(0.0, abs=1e-9)
        assert sign * course.height_at(f.x_start_m + 0.1, 0.0) > 0.01
        assert sign * course.height_at(f.x_end_m - 0.1, 0.0) > 0.01


def test_paper_trapezoid_ramps(course):
    _, trap15, trap30, _ = course.features
    for f, h, tan in ((trap15, 0.3, TAN15), (trap30, 0.5, TAN30)):
        run = h / tan
        up = f.x_start_m + run * np.array([0.25, 0.5, 0.75])
        down = f.x_end_m - run * np.array([0.25, 0.5, 0.75])
        dzdx, dzdy = course.slope_at(up, 0.3)
        assert dzdx == pytest.approx(tan, rel=1e-6) and np.allclose(dzdy, 0.0)
        dzdx, _ = course.slope_at(down, -0.3)
        assert dzdx == pytest.approx(-tan, rel=1e-6)
        top = course.height_at(np.linspace(f.x_start_m + run + 0.05, f.x_end_m - run - 0.05, 50), 0.0)
        assert np.allclose(top, h)


def test_paper_arcs_are_circular():
    # 10 m chord, 1.3 m high: radius 10.265 m, entry angle asin(5 / R) = 29.1 deg
    bump = T.paper_features()[0]
    eps = 1e-7
    entry = (T.paper_profile(bump.x_start_m + eps) - T.paper_profile(bump.x_start_m)) / eps
    assert np.degrees(np.arctan(entry)) == pytest.approx(29.15, abs=0.05)
    radius = (5.0**2 + 1.3**2) / (2 * 1.3)
    s = np.linspace(bump.x_start_m, bump.x_end_m, 101)
    centre_z = 1.3 - radius
    assert np.allclose(np.hypot(s - (bump.x_start_m + 5.0), T.paper_profile(s) - centre_z), radius)


def test_paper_profile_constant_across_width(course):
    assert np.array_equal(course.heights_m, np.broadcast_to(course.heights_m[0], course.heights_m.shape))


def test_paper_diagonal(diagonal):
    a = np.radians(30.0)
    xs = diagonal.xs_m
    assert np.allclose(diagonal.height_at(xs, 0.0), T.paper_profile(xs * np.cos(a)), atol=1e-9)  # on the nodes
    x = np.random.default_rng(0).uniform(0.0, diagonal.end_x_m, 2000)
    assert np.allclose(diagonal.height_at(x, 0.0), T.paper_profile(x * np.cos(a)), atol=0.01)
    # varies with y: the left (+y) meets the bump first
    x0 = diagonal.features[0].x_start_m
    assert diagonal.height_at(x0, 1.0) > 0.2 and diagonal.height_at(x0, -1.0) == 0.0
    # every feature is crossed along y = 0 before the end; robot-wide strip stays on the field
    assert diagonal.features[-1].x_end_m + 3.0 < diagonal.end_x_m
    _, _, y_min, y_max = diagonal.bounds_m
    assert y_min <= -2.0 and y_max >= 2.0
    with pytest.raises(ValueError, match="60"):
        T.paper_diagonal(angle_deg=75.0)


# --- simple and procedural terrains ----------------------------------------------------------------------


@pytest.mark.parametrize("pitch_deg, roll_deg", [(10.0, 0.0), (-20.0, 5.0), (0.0, -15.0), (30.0, 30.0)])
def test_slope_matches_angles(pitch_deg, roll_deg):
    t = T.slope(pitch_deg, roll_deg)
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-2, 20, 200), rng.uniform(-3, 3, 200)
    dzdx, dzdy = t.slope_at(x, y)
    assert np.allclose(dzdx, np.tan(np.radians(pitch_deg))) and np.allclose(dzdy, np.tan(np.radians(roll_deg)))
    assert t.height_at(0.0, 0.0) == pytest.approx(0.0, abs=1e-12)
    # pitch > 0 rises toward +x, roll > 0 rises toward +y
    assert t.height_at(5.0, 0.0) == pytest.approx(5.0 * np.tan(np.radians(pitch_deg)), abs=1e-9)
    assert t.height_at(0.0, 3.0) == pytest.approx(3.0 * np.tan(np.radians(roll_deg)), abs=1e-9)


def test_slope_validates_angles():
    with pytest.raises(ValueError, match="45"):
        T.slope(50.0, 0.0)
    with pytest.raises(ValueError, match="roll_deg"):
        T.slope(0.0, -46.0)


def test_flat():
    t = T.flat()
    c = T.DEFAULT_CELL_SIZE_M
    assert t.heights_m.shape == (round(8.0 / c) + 1, round(60.0 / c) + 1) and not t.heights_m.any()
    assert t.bounds_m == pytest.approx((-4.0, 56.0, -4.0, 4.0), abs=c / 2)
    assert t.bounds_m[0] == -4.0 and t.bounds_m[2] == -t.bounds_m[3]  # starts at the back margin, centred on y
    assert t.start_x_m == 0.0 and t.end_x_m == pytest.approx(t.bounds_m[1] - T.END_MARGIN_M)
    assert T.flat(cell_size_m=0.1).heights_m.shape == (81, 601)


def test_hills_deterministic_and_seeded():
    a, b, c = T.hills(3), T.hills(3), T.hills(4)
    assert np.array_equal(a.heights_m, b.heights_m)
    assert not np.allclose(a.heights_m, c.heights_m)
    assert np.abs(a.heights_m).max() > 0.1


@pytest.mark.parametrize("seed, kwargs", [(0, {}), (1, {"amplitude_m": 2.0, "max_slope_deg": 15.0}),
                                          (2, {"wavelength_m": 2.0, "max_slope_deg": 30.0})])
def test_hills_slope_limit(seed, kwargs):
    limit = kwargs.get("max_slope_deg", 25.0)
    t = T.hills(seed, **kwargs)
    assert t.max_slope_deg() <= limit + 1e-6
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = t.bounds_m
    x, y = rng.uniform(x0, x1, 20000), rng.uniform(y0, y1, 20000)
    dzdx, dzdy = t.slope_at(x, y)
    assert np.degrees(np.arctan(np.hypot(dzdx, dzdy))).max() <= limit + 1e-6
    # flat start pad
    pad_end = x0 + t.cell_size_m * np.floor((T.HILLS_FLAT_PAD_M - x0) / t.cell_size_m)  # last sample column <= 3 m
    assert np.allclose(t.height_at(np.linspace(x0, pad_end, 50), np.linspace(y0, y1, 50)), 0.0)


def test_hills_validates_slope_limit():
    with pytest.raises(ValueError, match="30"):
        T.hills(0, max_slope_deg=35.0)


# --- Terrain methods -------------------------------------------------------------------------------------


def test_height_at_bilinear_and_clamped():
    # a 2 x 2 grid is too small for the robot (from_array refuses it), but a Terrain is a plain grid
    t = T.Terrain("g", [[0.0, 1.0], [2.0, 5.0]], cell_size_m=1.0, origin_xy_m=(10.0, 20.0), start_x_m=10.0,
                  end_x_m=11.0)
    assert t.height_at(10.5, 20.5) == pytest.approx(2.0)  # mean of the four corners
    assert t.height_at(11.0, 20.0) == pytest.approx(1.0)  # row 0 is the -y edge, column 1 the +x side
    assert t.height_at(10.0, 21.0) == pytest.approx(2.0)
    assert t.height_at(-100.0, 100.0) == pytest.approx(2.0)  # clamped to the corner [1, 0]
    out = t.height_at(np.zeros((3, 4)) + 10.25, 20.0)
    assert out.shape == (3, 4) and np.allclose(out, 0.25)


def test_normalised_heights(course):
    n = course.normalised_heights()
    assert n.dtype == np.float32 and n.shape == course.heights_m.shape
    assert n.min() == 0.0 and n.max() == pytest.approx(1.0) and n.max() <= 1.0
    spec = course.hfield_spec()
    assert np.allclose(spec.base_z_m + n * spec.elevation_m, course.heights_m, atol=1e-5)
    flat_n = T.flat().normalised_heights()
    assert flat_n.min() == 0.0 and flat_n.max() == 0.0 and T.flat().hfield_spec().elevation_m == 1e-3


def test_hfield_spec_matches_grid(course, diagonal):
    small = T.Terrain("s", np.ones((3, 7)), 0.5, origin_xy_m=(-1.0, 2.0), start_x_m=0.0, end_x_m=1.0)
    for t in (course, diagonal, T.hills(0), small):
        s = t.hfield_spec()
        x_min, x_max, y_min, y_max = t.bounds_m
        assert (s.nrow, s.ncol) == t.heights_m.shape
        assert s.half_x_m == pytest.approx((t.ncol - 1) * t.cell_size_m / 2)
        assert s.half_y_m == pytest.approx((t.nrow - 1) * t.cell_size_m / 2)
        assert s.centre_x_m - s.half_x_m == pytest.approx(t.origin_xy_m[0]) and s.centre_x_m + s.half_x_m == x_max
        assert s.centre_y_m - s.half_y_m == pytest.approx(t.origin_xy_m[1]) and s.centre_y_m + s.half_y_m == y_max
        assert s.base_z_m == t.heights_m.min() and s.depth_m > 0
        assert s.elevation_m == pytest.approx(max(np.ptp(t.heights_m), 1e-3))


def test_terrain_is_frozen_copy():
    src = np.zeros((40, 50))
    t = T.from_array(src, 0.1)
    src[0, 0] = 9.0
    assert t.heights_m[0, 0] == 0.0
    with pytest.raises(ValueError):
        t.heights_m[0, 0] = 1.0  # read-only
    with pytest.raises(AttributeError):
        t.cell_size_m = 0.2  # type: ignore[misc]


# --- validation ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "heights, cell, allowed",
    [
        ([[0.0, np.nan], [0.0, 0.0]], 0.1, "finite"),
        ([[0.0, np.inf], [0.0, 0.0]], 0.1, "finite"),
        (np.zeros(10), 0.1, "2-D"),
        (np.zeros((1, 10)), 0.1, "at least 2 x 2"),
        (np.zeros((2, 2)), 0.0, "(0.005, 10]"),
        (np.zeros((2, 2)), 0.001, "(0.005, 10]"),
        (np.zeros((2, 2)), float("nan"), "(0.005, 10]"),
        (np.zeros((2, 2)), 20.0, "(0.005, 10]"),
        (np.zeros((2, 10_001)), 0.1, "at most 10000 per side"),
        (np.zeros((2001, 2001)), 0.1, "4000000 in all"),
        ([[0.0, 150.0], [0.0, 0.0]], 1.0, "at most 100"),
        ([[0.0, 1.0], [2.0]], 0.1, "2-D array of numbers"),
    ],
)
def test_from_array_errors(heights, cell, allowed):
    with pytest.raises(ValueError) as info:
        T.from_array(heights, cell)
    assert allowed in str(info.value)


def test_from_array_defaults():
    t = T.from_array(np.zeros((11, 101)), 0.1, origin_xy_m=(5.0, -0.5), name="dem")
    assert t.name == "dem" and t.bounds_m == pytest.approx((5.0, 15.0, -0.5, 0.5))
    assert (t.start_x_m, t.end_x_m) == pytest.approx((7.0, 13.0))
    with pytest.raises(ValueError, match="start_x_m"):
        T.from_array(np.zeros((3, 3)), 0.1, start_x_m=5.0)


def test_make_terrain():
    assert set(T.TERRAIN_NAMES) == {"flat", "slope", "paper", "paper-diagonal", "hills", "field"}
    with pytest.raises(ValueError) as info:
        T.make_terrain("moon")
    assert all(name in str(info.value) for name in T.TERRAIN_NAMES)
    with pytest.raises(ValueError, match="colour"):
        T.make_terrain("flat", colour="green")
    with pytest.raises(ValueError, match="seed"):
        T.make_terrain("hills")
    t = T.flat()
    assert T.make_terrain(t) is t
    assert T.make_terrain("slope", pitch_deg=5.0, roll_deg=0.0).name == "slope"
    assert T.make_terrain("paper_diagonal", angle_deg=20.0).name == "paper-diagonal"
    assert np.array_equal(T.make_terrain("hills", seed=7).heights_m, T.hills(7).heights_m)
    arr = T.make_terrain(np.ones((15, 60)), cell_size_m=0.2)
    assert arr.heights_m.shape == (15, 60) and arr.cell_size_m == 0.2


# --- MuJoCo ----------------------------------------------------------------------------------------------


def _ground_z(model: mujoco.MjModel, data: mujoco.MjData, x: float, y: float) -> float:
    geomid = np.zeros(1, dtype=np.int32)
    dist = mujoco.mj_ray(model, data, np.array([x, y, 10.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
    assert dist >= 0, f"ray at ({x}, {y}) hit nothing"
    return 10.0 - dist


def _hfield_only(t: T.Terrain) -> mujoco.MjModel:
    s = t.hfield_spec()
    model = mujoco.MjModel.from_xml_string(
        f"""<mujoco><asset><hfield name="h" nrow="{s.nrow}" ncol="{s.ncol}"
                size="{s.half_x_m} {s.half_y_m} {s.elevation_m} {s.depth_m}"/></asset>
            <worldbody><geom type="hfield" hfield="h" pos="{s.centre_x_m} {s.centre_y_m} {s.base_z_m}"/></worldbody>
        </mujoco>"""
    )
    model.hfield_data[:] = t.normalised_heights().ravel()
    return model


@pytest.mark.parametrize("make", [T.paper_diagonal, lambda: T.hills(5, amplitude_m=1.0)])
def test_mujoco_hfield_matches_height_at(make):
    """Varies in x and y, so a transposed or flipped grid would fail."""
    t = make()
    model = _hfield_only(t)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    x0, x1, y0, y1 = t.bounds_m
    rng = np.random.default_rng(0)
    for x, y in zip(rng.uniform(x0 + 0.1, x1 - 0.1, 60), rng.uniform(y0 + 0.1, y1 - 0.1, 60)):
        assert _ground_z(model, data, x, y) == pytest.approx(t.height_at(x, y), abs=0.01)


def test_build_model_with_paper_course(course):
    from wheelleg_env.model import build_model

    model = build_model(terrain=course)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for x in np.linspace(10.0, 40.0, 31):
        for y in (-1.7, 0.0, 2.3):
            assert _ground_z(model, data, x, y) == pytest.approx(course.height_at(x, y), abs=0.01)


def _held_roll_rms_deg(cell_size_m: float) -> float:
    """RMS true roll (deg) over 5 s of the paper course's flat run-in with the cylinders held."""
    import gymnasium as gym

    import wheelleg_env  # noqa: F401 - registers the envs

    env = gym.make("WheelLeg-Course-v0", terrain="paper", terrain_kwargs={"cell_size_m": cell_size_m})
    env.reset(seed=0)
    roll = []
    for _ in range(300):
        _, _, terminated, truncated, info = env.step(np.zeros(4, np.float32))
        assert not (terminated or truncated)
        roll.append(info["true_attitude"][0])
    env.close()
    return float(np.degrees(np.sqrt(np.mean(np.square(roll[50:])))))


def test_default_cell_puts_no_grid_roll_into_a_course_level_across():
    """Both wheel tracks cross identical cells at the default cell (track / 7); at 0.1 m they pulse out of
    phase and the hfield's triangulation alone rolls the body on a course that is level across."""
    assert T.DEFAULT_CELL_SIZE_M == pytest.approx(0.73 / 7)
    assert T.paper().cell_size_m == T.hills(seed=0).cell_size_m == T.DEFAULT_CELL_SIZE_M
    commensurate, off_grid = _held_roll_rms_deg(T.DEFAULT_CELL_SIZE_M), _held_roll_rms_deg(0.1)
    assert commensurate < 0.002 and off_grid > 0.004
    assert commensurate < 0.2 * off_grid
