"""The terrain preview in deployment: a height map the runner loads, localised by the odometry it already receives.

A preview controller (``mpc``) reads the ground ahead of each wheel from the observation's ``terrain_preview``
block. In simulation the env fills it from the course; on the robot nothing on the bus carries it, so
``wheelleg deploy --map FILE`` wraps the controller in :class:`MapPreview`, which appends that block to the 30 robot
observations the bus gives, from a map:

* **The map**: a ``.npz`` file with ``heights_m`` (2-D, rows along y, columns along x, MuJoCo's hfield convention,
  as :class:`wheelleg_env.terrain.Terrain`), ``cell_size_m``, ``origin_xy_m`` and ``start_x_m`` (where the robot
  starts, at y = 0, heading +x); :func:`save_map` writes one from any ``Terrain`` (e.g. a surveyed DEM loaded with
  :func:`wheelleg_env.terrain.from_array`), :func:`load_map` reads it with the same checks.
* **Localisation**: the bus carries the forward speed (``VCU_Odometry``) and no position or heading, so the body
  is at ``start_x_m + integral of the forward speed x cos(pitch)`` along the map's +x at y = 0, heading +x (dead
  reckoning on a straight path, the built-in driver's). The wheels sit at their body-frame positions from the
  cylinder lengths and arm angles (the attitude model's ``w_i``), turned by the measured roll and pitch.
* **The block**: for each wheel the map height at each preview distance ahead of it less the height under it,
  wheel-major, exactly the env's layout (``WheelLegBaseEnv._preview``).

An error of this localisation is the ``offset_along_m`` of the env's :class:`~wheelleg_env.envs.base.PreviewError`;
a map's height error its ``height_sd_m``: the evaluation measures what each costs (docs/benchmark/).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from wheelleg_env import kinematics
from wheelleg_env.robot import RobotSpec
from wheelleg_env.terrain import Terrain, from_array

#: Keys of a map file (``end_x_m``, the course's end, is optional).
MAP_KEYS: tuple[str, ...] = ("heights_m", "cell_size_m", "origin_xy_m", "start_x_m")


def save_map(terrain: Terrain, path: Path | str) -> Path:
    """Write ``terrain`` as a map file (``.npz``, :data:`MAP_KEYS`) for ``wheelleg deploy --map``."""
    out = Path(path)
    np.savez_compressed(
        out, heights_m=terrain.heights_m, cell_size_m=terrain.cell_size_m,
        origin_xy_m=np.asarray(terrain.origin_xy_m), start_x_m=terrain.start_x_m, end_x_m=terrain.end_x_m,
    )
    return out if out.suffix == ".npz" else out.with_name(out.name + ".npz")


def load_map(path: Path | str) -> Terrain:
    """A map file as a :class:`Terrain` (FileNotFoundError, or ValueError naming the missing or bad key)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"map file {str(p)!r} not found (a .npz with {', '.join(MAP_KEYS)})")
    try:
        data = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ValueError(f"map file {str(p)!r} is not a .npz archive ({exc})") from exc
    missing = [k for k in MAP_KEYS if k not in data.files]
    if missing:
        raise ValueError(f"map file {str(p)!r} lacks {missing}; a map has {', '.join(MAP_KEYS)}")
    start = float(data["start_x_m"])
    h = data["heights_m"]
    cell = float(data["cell_size_m"])
    origin = tuple(np.asarray(data["origin_xy_m"], dtype=float).ravel())
    # the course's end as saved; a map without one (optional key) takes from_array's default, 2 m inside the edge
    end = float(data["end_x_m"]) if "end_x_m" in data.files else None
    return from_array(h, cell, origin, name=p.stem, start_x_m=start, end_x_m=end)


class MapPreview:
    """A predictor that appends the map's terrain preview to the bus's observation and asks ``controller``.

    ``preview_distances_m``: where to sample ahead of each wheel (the controller's, e.g.
    ``MPCController.env_requirements()["terrain_preview_distances_m"]``).
    """

    def __init__(self, controller: Any, terrain: Terrain, preview_distances_m: Any, robot: RobotSpec | None = None):
        self.controller = controller
        self.terrain = terrain
        self.distances_m = np.asarray(preview_distances_m, dtype=float).ravel()
        self.robot = robot or RobotSpec()
        s = self.robot.layout.slices
        self._s_len, self._s_arm, self._s_speed = s["cylinder_length"], s["arm_angle"], s["forward_speed"].start
        self._s_roll, self._s_pitch = s["roll"].start, s["pitch"].start
        self._n = self.robot.layout.size
        self.name = f"{getattr(controller, 'name', type(controller).__name__)}+map"
        self.reset()

    def reset(self) -> None:
        """Back to the map's start (distance 0) and the inner controller's reset."""
        self.distance_m = 0.0
        reset = getattr(self.controller, "reset", None)
        if callable(reset):
            reset()

    def preview(self, obs: np.ndarray) -> np.ndarray:
        """The preview block for one observation at the current dead-reckoned distance."""
        L = np.asarray(obs[self._s_len], dtype=float)
        th = np.asarray(obs[self._s_arm], dtype=float)
        w = kinematics.wheel_centres_body(L, th, self.robot.geometry, check=False)
        R = kinematics.rotation_zyx(float(obs[self._s_roll]), float(obs[self._s_pitch]), 0.0)
        W = w @ R.T  # the wheels in the level frame at the measured attitude, heading +x
        x = self.terrain.start_x_m + self.distance_m + W[:, 0]
        y = W[:, 1]
        here = np.asarray(self.terrain.height_at(x, y))[:, None]
        ahead = np.asarray(self.terrain.height_at(x[:, None] + self.distances_m, y[:, None] + 0.0 * self.distances_m))
        return (ahead - here).ravel()

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        obs = np.asarray(observation, dtype=np.float64)
        if obs.shape[-1] != self._n or obs.ndim != 1:
            raise ValueError(f"MapPreview takes one bus observation of {self._n} values; got shape {obs.shape}")
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        full = np.concatenate([obs, self.preview(obs)])
        out = self.controller.predict(full, state=state, episode_start=episode_start, deterministic=deterministic)
        # dead reckoning: the forward speed over one control period, after this step's preview
        # (the speed is measured along the body's x axis: its horizontal part is cos(pitch) of it)
        speed = max(float(obs[self._s_speed]), 0.0) * np.cos(float(obs[self._s_pitch]))
        self.distance_m += speed * self.robot.control_period_s
        return out

    def run_stats(self) -> dict[str, Any]:
        fn = getattr(self.controller, "run_stats", None)
        return dict(fn()) if callable(fn) else {}


__all__ = ["MAP_KEYS", "MapPreview", "load_map", "save_map"]
