"""The terrain preview in deployment: a map file, dead reckoning on the bus's odometry, and ``deploy --map``."""

from __future__ import annotations

import json
import os

import gymnasium as gym
import numpy as np
import pytest
import osqp  # noqa: F401  (a required dependency: missing is a failure, not a skip)

import wheelleg_env  # noqa: F401
from wheelleg.baselines.mpc import MPCController
from wheelleg.deploy.map_preview import MapPreview, load_map, save_map
from wheelleg.cli import main
from wheelleg_env.terrain import make_terrain


class Recorder:
    """An inner predictor that keeps what it was asked with."""

    def __init__(self):
        self.seen = []

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.seen.append(np.array(obs))
        return np.zeros(4, np.float32), state


def test_map_file_round_trip_and_errors(tmp_path):
    t = make_terrain("paper")
    path = save_map(t, tmp_path / "paper.npz")
    back = load_map(path)
    np.testing.assert_array_equal(back.heights_m, t.heights_m)
    assert back.cell_size_m == t.cell_size_m and back.start_x_m == t.start_x_m
    with pytest.raises(FileNotFoundError, match="not found"):
        load_map(tmp_path / "none.npz")
    np.savez(tmp_path / "bad.npz", heights_m=t.heights_m)
    with pytest.raises(ValueError, match="lacks"):
        load_map(tmp_path / "bad.npz")


def test_dead_reckoned_preview_matches_the_envs_on_the_paper_course():
    """Driving the paper course (cylinders held), the map's preview from the 30 bus values matches the env's own
    preview block: dead reckoning on the forward speed keeps the position within centimetres over 25 m."""
    d = MPCController.env_requirements()["terrain_preview_distances_m"]
    env = gym.make("WheelLeg-Course-v0", terrain="paper", max_episode_s=45.0, terrain_preview=True,
                   terrain_preview_distances_m=d)
    inner = Recorder()
    wrapped = MapPreview(inner, make_terrain("paper"), d, env.unwrapped.robot)
    obs, _ = env.reset(seed=0)
    env_blocks = []
    start = True
    while True:
        wrapped.predict(obs[:30], episode_start=start)
        start = False
        env_blocks.append(obs[30:].copy())
        obs, _, term, trunc, _ = env.step(np.zeros(4))
        if term or trunc:
            break
    env.close()
    mine = np.array([s[30:] for s in inner.seen])
    err = np.abs(mine - np.array(env_blocks))
    assert np.median(err) < 0.002
    assert np.percentile(err, 99) < 0.05


def test_deploy_mpc_needs_a_map_and_levels_with_one(tmp_path, capsys):
    ch = f"test-deploy-map-{os.getpid()}"
    assert main(["deploy", "--controller", "mpc", "--sim", "--duration", "0.1", "--channel", ch + "-a"]) == 2
    assert "--map" in capsys.readouterr().err
    flat = save_map(make_terrain("paper"), tmp_path / "paper.npz")  # the run-in at the start is flat
    assert main(["deploy", "--controller", "exact", "--map", str(flat), "--sim", "--duration", "0.1",
                 "--channel", ch + "-b"]) == 2
    assert "takes no preview" in capsys.readouterr().err
    report = tmp_path / "run.json"
    rc = main(["deploy", "--controller", "mpc", "--map", str(flat), "--sim", "--sim-case", "table3-2",
               "--duration", "2", "--channel", ch + "-c", "--json", str(report)])
    assert rc == 0
    r = json.loads(report.read_text())
    assert r["safe_stops"] == [] and r["final_abs_pitch_deg"] < 0.5 and r["final_abs_roll_deg"] < 0.5
    # the controller's own counts travel with the run's report, as in `wheelleg eval`'s JSON
    cs = r["controller_stats"]
    assert set(cs) == {"mpc_fallback_count", "mpc_solve_count", "mpc_backup_count"}
    assert cs["mpc_solve_count"] > 0 and cs["mpc_fallback_count"] == 0
