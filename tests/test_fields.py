"""Bring your own field (#18): height arrays and files checked and placed, the field suite, bare built-ins, JSON
records without arrays, per-episode terrains, intervals, headless rendering and video, Minari datasets."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tracemalloc
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import wheelleg_env  # noqa: F401
from wheelleg_env import terrain as T
from wheelleg_env.terrain import files as F

# --- arrays: checks before any copy --------------------------------------------------------------------


def test_huge_array_refused_without_a_copy():
    big = np.broadcast_to(np.zeros(1), (12_000, 12_000))  # 1.15 GB if anything copied it
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match="too large.*12000, 12000"):
            T.from_array(big, 0.1)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 10e6, f"{peak / 1e6:.0f} MB allocated: the array was copied before the size check"


def test_huge_npy_refused_from_its_header(tmp_path):
    path = tmp_path / "big.npy"
    np.lib.format.open_memmap(path, mode="w+", dtype=np.float32, shape=(6000, 6000)).flush()  # sparse on disk
    tracemalloc.start()
    try:
        with pytest.raises(F.TerrainFileError) as info:
            T.from_file(path, cell_size_m=0.1)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    msg = str(info.value)
    assert msg.startswith(str(path)) and "too large" in msg and "not read" in msg and "allowed" in msg
    assert peak < 10e6


@pytest.mark.parametrize("dtype", [bool, complex, "U3", object])
def test_non_real_dtypes_refused(dtype):
    with pytest.raises(ValueError, match="real numbers"):
        T.from_array(np.zeros((60, 60), dtype=dtype), 0.1)


def test_too_small_field_refused_with_numbers():
    with pytest.raises(ValueError) as info:
        T.from_array(np.zeros((2, 2)), 0.1)
    msg = str(info.value)
    assert "does not hold the robot's path" in msg and "0.425" in msg and "behind the field's -x edge" in msg


def test_field_off_the_driving_line_refused_and_default_centres_it():
    h = np.zeros((50, 100))
    with pytest.raises(ValueError, match=r"y in \[0, 4.9\] m.*leave origin_xy_m out"):
        T.from_array(h, 0.1, origin_xy_m=(0.0, 0.0))
    t = T.from_array(h, 0.1)
    x0, x1, y0, y1 = t.bounds_m
    assert y0 == pytest.approx(-y1) and y1 == pytest.approx(2.45) and x0 == 0.0


def test_steep_and_transposed_fields_warn_with_numbers():
    h = np.zeros((50, 200))
    h[:, 100:] = 0.5  # a 0.5 m step: 78.7 deg over one 0.1 m cell
    with pytest.warns(F.TerrainWarning, match=r"steepest slope under the path is 78.7 deg at x = 9.95 m"):
        T.from_array(h, 0.1)
    with pytest.warns(F.TerrainWarning, match="transposed"):
        T.from_array(np.zeros((450, 80)), 0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        T.from_array(np.zeros((50, 200)), 0.1)  # a plain field: no warning


def test_array_needs_its_cell_size_and_says_where():
    with pytest.raises(ValueError, match=r"terrain_kwargs=\{'cell_size_m': M\}"):
        gym.make("WheelLeg-Course-v0", terrain=np.zeros((60, 300)))
    env = gym.make("WheelLeg-Course-v0", terrain=np.zeros((60, 300)), terrain_kwargs={"cell_size_m": 0.1})
    env.reset(seed=0)
    for _ in range(20):
        _, _, terminated, _, info = env.step(np.zeros(4))
    assert not terminated and abs(np.degrees(info["true_attitude"][0])) < 1.0  # centred: no tip-over


# --- files --------------------------------------------------------------------------------------------


def _geotiff(path: Path, h: np.ndarray, crs: str | None = "EPSG:32633", cell: float = 0.2, nodata=None):
    import rasterio  # a required dependency: missing is a failure, not a skip
    from rasterio.transform import Affine

    kw = {"crs": crs} if crs else {}
    with rasterio.open(path, "w", driver="GTiff", height=h.shape[0], width=h.shape[1], count=1, dtype="float32",
                       transform=Affine(cell, 0.0, 500_000.0, 0.0, -cell, 4_000_000.0), nodata=nodata, **kw) as ds:
        ds.write(h.astype("float32"), 1)
    return path


def _ridges(nrow=60, ncol=200):
    return np.tile(0.1 * np.sin(np.arange(ncol) / 8.0), (nrow, 1))


def test_geotiff_is_placed_resampled_and_recorded(tmp_path):
    h = _ridges()
    path = _geotiff(tmp_path / "field.tif", h)
    t = T.Terrain.from_file(path)
    assert t.cell_size_m == pytest.approx(T.DEFAULT_CELL_SIZE_M)
    assert t.start_x_m == 0.0 and t.end_x_m == pytest.approx(F.RUN_IN_M + 199 * 0.2 - T.END_MARGIN_M)
    x0, _, y0, y1 = t.bounds_m
    assert x0 == pytest.approx(-T.BACK_MARGIN_M) and y0 == pytest.approx(-y1)
    # the run-in is flat at the file's edge heights; the file's ridges come back along the line
    assert t.height_at(0.0, 0.0) == pytest.approx(h[0, 0], abs=1e-6)
    for u in (3.0, 10.1, 25.3):
        assert t.height_at(F.RUN_IN_M + u, 0.0) == pytest.approx(0.1 * np.sin(u / 0.2 / 8.0), abs=4e-3)
    d = t.describe()
    assert d["source"]["crs"] == "EPSG:32633" and len(d["source"]["sha256"]) == 64 and d["shape"] == [t.nrow, t.ncol]
    assert "heights" not in json.dumps(d)
    kept = T.Terrain.from_file(path, resample=False)
    assert kept.cell_size_m == pytest.approx(0.2)


def test_heading_and_origin(tmp_path):
    h = np.tile(np.arange(100.0)[:, None] * 0.01, (1, 100))  # rises 0.01 per row: north on a north-up raster
    path = _geotiff(tmp_path / "f.tif", h[::-1])  # row 0 is north in the file
    t = T.from_file(path, heading_deg=90.0)  # drive north: up the rows
    assert t.height_at(10.0, 0.0) - t.height_at(8.0, 0.0) == pytest.approx(2.0 / 0.2 * 0.01, abs=1e-6)
    x_file, y_file = 500_000.0 + 10.0, 4_000_000.0 - 19.9 + 1.0
    t2 = T.from_file(path, origin_xy=(x_file, y_file), heading_deg=90.0)
    assert t2.source["start_xy_file_m"] == [x_file, y_file]
    with pytest.raises(F.TerrainFileError, match="path leaves the field"):
        T.from_file(path, origin_xy=(500_000.1, y_file), heading_deg=90.0)  # on the west edge: half off


@pytest.mark.parametrize(
    "crs, nodata_at, kwargs, match",
    [
        ("EPSG:4326", None, {}, "geographic CRS EPSG:4326.*project it first"),
        (None, None, {}, "no CRS; allowed: a projected CRS in metres"),
        ("EPSG:32633", (3, 4), {}, "1 nodata / NaN sample.*row 3, column 4.*fill_nodata"),
        ("EPSG:32633", None, {"cell_size_m": 0.5}, "cell size 0.5 given, 0.2 m in the transform"),
    ],
)
def test_geotiff_problems_are_one_line(tmp_path, crs, nodata_at, kwargs, match):
    h = _ridges()
    if nodata_at:
        h[nodata_at] = -9999.0
    path = _geotiff(tmp_path / "bad.tif", h, crs=crs, cell=1e-5 if crs == "EPSG:4326" else 0.2,
                    nodata=-9999.0 if nodata_at else None)
    with pytest.raises(F.TerrainFileError, match=match) as info:
        T.from_file(path, **kwargs)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value) and "allowed" in str(info.value)


def test_nodata_filled_by_the_nearest_rule(tmp_path):
    h = _ridges()
    h[30, 50] = -9999.0
    t = T.from_file(_geotiff(tmp_path / "holes.tif", h, nodata=-9999.0), fill_nodata=True)
    assert t.source["nodata_filled"] == 1 and t.heights_m.min() > -0.2


def test_npy_npz_csv(tmp_path):
    h = _ridges()
    np.save(tmp_path / "a.npy", h)
    np.savez(tmp_path / "a.npz", heights_m=h, cell_size_m=0.2)
    np.savetxt(tmp_path / "a.csv", h, delimiter=",")
    with pytest.raises(F.TerrainFileError, match="no cell size"):
        T.from_file(tmp_path / "a.npy")
    ts = [T.from_file(tmp_path / "a.npy", cell_size_m=0.2), T.from_file(tmp_path / "a.npz"),
          T.from_file(tmp_path / "a.csv", cell_size_m=0.2)]
    assert all(np.allclose(t.heights_m, ts[0].heights_m) for t in ts)
    assert T.make_terrain(str(tmp_path / "a.npz")).sha256() == ts[1].sha256()
    (tmp_path / "b.csv").write_text("1,2,x\n3,4,5\n")
    with pytest.raises(F.TerrainFileError, match="b.csv: unreadable as CSV"):
        T.from_file(tmp_path / "b.csv", cell_size_m=0.2)
    np.save(tmp_path / "c.npy", np.zeros((3, 4, 5)))
    with pytest.raises(F.TerrainFileError, match="3-D array"):
        T.from_file(tmp_path / "c.npy", cell_size_m=0.2)
    with pytest.raises(F.TerrainFileError, match="unknown file type '.png'"):
        T.from_file(tmp_path / "x.png")


def test_eval_cli_with_a_terrain_file(tmp_path):
    np.save(tmp_path / "f.npy", _ridges())
    out = tmp_path / "e.json"
    code = subprocess.run(
        [sys.executable, "-m", "wheelleg", "eval", "--controller", "pid", "--terrain", str(tmp_path / "f.npy"),
         "--cell-size", "0.2", "--max-episode-s", "0.5", "--json", str(out), "--no-progress"],
        capture_output=True, text=True, timeout=300, cwd=Path(__file__).resolve().parents[1],
    )
    assert code.returncode == 0, code.stderr
    data = json.loads(out.read_text())
    rec = data["scenario_info"]["env_kwargs"]["terrain"]
    assert data["scenario"] == "file:f" and len(rec["sha256"]) == 64 and rec["source"]["file_shape"] == [60, 200]
    assert out.stat().st_size < 20_000  # the record, never the array
    bad = subprocess.run(
        [sys.executable, "-m", "wheelleg", "eval", "--controller", "pid", "--terrain", str(tmp_path / "f.npy")],
        capture_output=True, text=True, timeout=300, cwd=Path(__file__).resolve().parents[1],
    )
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "f.npy: no cell size" in bad.stderr


# --- built-ins bare, the field suite -------------------------------------------------------------------


def test_bare_hills_take_the_reset_seed_and_slope_has_defaults():
    env = gym.make("WheelLeg-Course-v0", terrain="hills")
    env.reset(seed=7)
    assert np.array_equal(env.unwrapped.terrain.heights_m, T.hills(7).heights_m)
    env.reset(seed=8)
    assert np.array_equal(env.unwrapped.terrain.heights_m, T.hills(8).heights_m)
    env.reset()  # unseeded: a training seed below 1000
    assert "seed" in env.unwrapped.terrain.description
    s = gym.make("WheelLeg-Course-v0", terrain="slope").unwrapped.terrain
    assert "tan(10 deg)" in s.description and "tan(5 deg)" in s.description


@pytest.mark.parametrize("family", T.FIELD_FAMILIES)
def test_field_families_are_deterministic_and_distinct(family):
    a, b, c = T.field(family, 1000), T.field(family, 1000), T.field(family, 1001)
    assert np.array_equal(a.heights_m, b.heights_m) and not np.array_equal(a.heights_m, c.heights_m)
    assert np.ptp(a.heights_m) > 0.04 and a.end_x_m == pytest.approx(T.FIELD_COURSE_M, abs=0.1)
    assert T.robot_fit_problem(a) is None
    run_in = a.heights_m[:, a.xs_m < 0.5]
    assert np.allclose(run_in, run_in[:, :1]), "the run-in is flat along x"


def test_field_suite_env_draws_training_seeds_and_takes_reset_options():
    env = gym.make("WheelLeg-Course-v0", terrain="field-suite")
    env.reset(seed=3)
    name = env.unwrapped.terrain.name
    family, seed = name.rsplit("-", 1)
    assert family in T.FIELD_FAMILIES and int(seed) < T.TRAIN_SEEDS_BELOW
    env.reset(seed=0, options={"family": "potholes", "field_seed": 1004})
    assert env.unwrapped.terrain.name == "potholes-1004"
    with pytest.raises(ValueError, match="unknown reset option"):
        gym.make("WheelLeg-Course-v0", terrain="paper").reset(options={"family": "potholes", "field_seed": 1})
    mix = gym.make("WheelLeg-Course-v0", terrain="mix-fields")
    names = set()
    for seed in range(12):
        mix.reset(seed=seed)
        names.add(mix.unwrapped.terrain.name.split("-")[0])
    assert names <= {"paper", "hills", "terraces", "furrows", "ditch", "potholes", "cross"} and len(names) >= 3


def test_field_suite_scenario_and_intervals():
    from wheelleg.eval.runner import evaluate
    from wheelleg.eval.scenarios import get_scenario

    sc = get_scenario("field-suite", episodes=6, max_episode_s=0.3)
    assert [e.name for e in sc.episodes] == [f"{f}-1000" for f in T.FIELD_FAMILIES]
    res = evaluate("pid", sc, progress=False)
    assert [e.terrain.name for e in res.episodes] == [e.name for e in sc.episodes]
    data = res.to_json()
    iv = data["intervals"]["max_abs_pitch_deg"]
    vals = [e["max_abs_pitch_deg"] for e in data["episodes"]]
    assert iv["mean"] == pytest.approx(np.mean(vals)) and iv["low"] <= iv["mean"] <= iv["high"] and iv["n"] == 6


def test_the_field_suite_appends_the_later_family_and_keeps_the_first_five_fields():
    """The default suite is the ten fields it was (the first five families, two seeds each, in the same order with
    the same reset seeds and options) and then two cross-slope-potholes fields; any count keeps that order."""
    from wheelleg.eval.scenarios import get_scenario

    sc = get_scenario("field-suite")
    first = T.FIELD_FAMILIES[:5]
    was = [(f"{first[i % 5]}-{1000 + i // 5}", i, {"family": first[i % 5], "field_seed": 1000 + i // 5})
           for i in range(10)]
    now = [(e.name, e.reset_seed, dict(e.reset_options)) for e in sc.episodes]
    assert now[:10] == was
    assert now[10:] == [(f"cross-slope-potholes-{s}", 10 + j, {"family": "cross-slope-potholes", "field_seed": s})
                        for j, s in enumerate((1000, 1001))]
    assert "cross-slope-potholes" in sc.description and "12 fields" in sc.description
    assert [e.name for e in get_scenario("field-suite", episodes=5).episodes] == [f"{f}-1000" for f in first]
    shifted = get_scenario("field-suite", episodes=12, seed=3).episodes
    assert shifted[0].name == "terraces-1003" and shifted[-1].name == "cross-slope-potholes-1004"


def test_cross_slope_potholes_field_has_the_slope_and_the_potholes_under_the_uphill_track():
    """The family is both: the ground a plane tilted 5-10 deg across the path (either way) and, under the uphill
    wheels' track (y = +-0.365 m), 8-12 bowls 0.10-0.20 m deep; nothing else (the downhill half is the plane)."""
    from wheelleg_env.geometry import GEOMETRY

    seen_sides = set()
    for seed in (1000, 1003, 7):
        t = T.field("cross-slope-potholes", seed)
        assert np.array_equal(t.heights_m, T.field("cross-slope-potholes", seed).heights_m)
        text = t.description
        roll = float(text.split("cross slope ")[1].split(" deg")[0])
        n = int(text.split(" with ")[1].split(" potholes")[0])
        assert 5.0 <= abs(roll) <= 10.0 and 8 <= n <= 12 and "(uphill) track" in text
        X, Y = np.meshgrid(t.xs_m, t.ys_m)
        col = np.abs(t.xs_m - 19.0).argmin()  # the run-out: the cross slope alone
        slope = np.polyfit(t.ys_m, t.heights_m[:, col], 1)[0]
        assert np.degrees(np.arctan(slope)) == pytest.approx(roll, abs=0.06)
        plane = Y * slope
        past = X > 3.0  # past the slope's blend-in (x 1-3 m)
        holes = (t.heights_m - plane)[past]
        y = Y[past]
        side = np.sign(roll)  # the uphill track's side
        assert holes.max() < 1e-6 and holes.min() < -0.09  # bowls, nothing raised
        assert np.abs(holes[side * y < 0]).max() < 1e-6  # the downhill half is the bare cross slope
        track = np.abs(t.ys_m - side * GEOMETRY.leg_origin_y_m).argmin()
        line = (t.heights_m - plane)[track][t.xs_m > 3.0]
        dips = int(np.sum(np.diff((line < -0.02).astype(int)) == 1))  # bowls along the track (some may touch)
        assert 3 <= dips <= n
        seen_sides.add(side)
    assert seen_sides == {-1.0, 1.0}
    assert not np.array_equal(T.field("cross-slope-potholes", 1000).heights_m,
                              T.field("cross-slope-potholes", 1001).heights_m)
    with pytest.raises(ValueError, match="unknown field family 'cross-slope-pothole'.*cross-slope-potholes"):
        T.field("cross-slope-pothole", 1000)


def test_per_episode_arrays_in_a_scenario():
    from wheelleg.eval.runner import evaluate
    from wheelleg.eval.scenarios import EpisodeSpec, Scenario

    fields = [np.zeros((60, 300)), np.tile(0.05 * np.sin(np.arange(300) / 5.0), (60, 1))]
    eps = tuple(EpisodeSpec(f"a{i}", 0, {"terrain": h, "terrain_kwargs": {"cell_size_m": 0.1}})
                for i, h in enumerate(fields))
    sc = Scenario("arrays", "course", "WheelLeg-Course-v0", {"max_episode_s": 0.3}, eps, "two arrays")
    res = evaluate("pid", sc, progress=False)
    assert not np.array_equal(res.episodes[0].terrain.heights_m, res.episodes[1].terrain.heights_m)
    text = json.dumps(res.to_json())
    assert len(text) < 60_000 and '"array_shape": [60, 300]' in text


def test_bootstrap_interval_and_win_counts():
    from wheelleg.eval.intervals import bootstrap_interval, win_counts

    iv = bootstrap_interval([1.0, 2.0, 3.0, 4.0, None])
    assert iv["mean"] == 2.5 and 1.0 <= iv["low"] < 2.5 < iv["high"] <= 4.0 and iv["n"] == 4
    assert bootstrap_interval([2.0, 2.0]) == {"mean": 2.0, "low": 2.0, "high": 2.0, "n": 2}

    class E:
        def __init__(self, name, v):
            self.spec, self.metrics = type("S", (), {"name": name}), {"max_abs_pitch_deg": v}

    class R:
        def __init__(self, c, vals):
            self.controller, self.episodes = c, [E(f"s{i}", v) for i, v in enumerate(vals)]

    rows = win_counts([R("a", [1.0, 2.0, 3.0]), R("b", [2.0, 2.0, 1.0])], ["max_abs_pitch_deg"])
    assert rows == [{"a": "a", "b": "b", "metric": "max_abs_pitch_deg", "a_wins": 1, "b_wins": 1, "ties": 1,
                     "seeds": 3}]


# --- rendering, video, datasets ------------------------------------------------------------------------


def test_choose_gl_backend_rules():
    from wheelleg_env.headless import BACKENDS, choose_gl_backend

    assert choose_gl_backend({"MUJOCO_GL": "glfw"}) is None
    assert choose_gl_backend({"DISPLAY": ":0"}) is None
    env: dict[str, str] = {}
    chosen = choose_gl_backend(env)
    if chosen is not None:
        assert chosen in [b for b, _ in BACKENDS] and env["MUJOCO_GL"] == chosen == env["PYOPENGL_PLATFORM"]


def test_rgb_array_with_mujoco_gl_unset():
    import ctypes.util

    if not (ctypes.util.find_library("EGL") or ctypes.util.find_library("OSMesa")):
        pytest.skip("neither EGL nor OSMesa on this machine")
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY",
                                                          "WAYLAND_DISPLAY")}
    code = (
        "import gymnasium as gym, wheelleg_env, os\n"
        "env = gym.make('WheelLeg-Course-v0', terrain='paper', render_mode='rgb_array', width=160, height=120)\n"
        "env.reset(seed=0); img = env.render(); assert img.shape == (120, 160, 3) and img.std() > 1.0\n"
        "env.close(); print(os.environ['MUJOCO_GL'])\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180, env=env,
                         cwd=Path(__file__).resolve().parents[1])
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip().splitlines()[-1] in ("egl", "osmesa")


def test_eval_video(tmp_path):
    from wheelleg.eval.runner import evaluate
    from wheelleg.eval.video import VideoRequest

    video = VideoRequest(tmp_path / "run.mp4", width=160, height=120)
    video.check()
    evaluate("pid", "course-paper", progress=False, max_episode_s=0.4, video=video)
    assert video.frames == 11 and (tmp_path / "run.mp4").stat().st_size > 1000  # 0.4 s at 25 fps, and the reset
    with pytest.raises(ValueError, match="unknown video type"):
        VideoRequest(tmp_path / "run.gifx").check()


def test_minari_dataset_round_trip(tmp_path, monkeypatch):
    import minari  # a required dependency: missing is a failure, not a skip
    from wheelleg.eval.dataset import write_dataset

    ds = write_dataset("pid", "field-suite", episodes=2, root=tmp_path, max_episode_s=0.3)
    assert ds.total_episodes == 2
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    loaded = minari.load_dataset("wheelleg/field-suite/pid-v0")
    ep = next(loaded.iterate_episodes())
    assert ep.observations.shape == (len(ep.actions) + 1, 30) and ep.actions.shape[1] == 4
    assert ep.infos["true_attitude"].shape == (len(ep.actions) + 1, 3) and "reward_level" in ep.infos
    env = loaded.recover_environment()
    assert env.spec.kwargs["terrain"] == "field-suite"
    env.reset(seed=0, options={"family": "terraces", "field_seed": 1000})
    assert env.unwrapped.terrain.name == "terraces-1000"
    with pytest.raises(ValueError, match="exists"):
        write_dataset("pid", "field-suite", episodes=2, root=tmp_path, max_episode_s=0.3)


def test_benchmark_report_shows_intervals_and_wins(tmp_path):
    from wheelleg.eval.benchmark import PRESET_SCENARIOS, run_benchmark

    assert "field-suite" in PRESET_SCENARIOS["quick"] and "field-suite" in PRESET_SCENARIOS["full"]
    bench = run_benchmark(controllers=["pid", "exact"], scenarios=["field-suite"], episodes=2, out_dir=tmp_path,
                          include_policies=False, max_episode_s=0.2, progress=False, track="ideal")
    report = (tmp_path / "REPORT.md").read_text()
    assert "mean over seeds [95% bootstrap CI]" in report and "| pid vs exact |" in report
    doc = json.loads((tmp_path / "benchmark.json").read_text())
    wins = doc["win_counts"]["field-suite"]
    assert {w["metric"] for w in wins} >= {"max_abs_pitch_deg", "rms_roll_deg"}
    assert all(w["a_wins"] + w["b_wins"] + w["ties"] == w["seeds"] == 2 for w in wins)
    assert len(bench.results) == 2
