"""Shared base of the wheel-leg environments: model, sensors, reward terms, driver, domain randomisation.

Each versioned env (``course_v0``, ``insitu_v0``) only chooses the terrain, the start state and when an episode
ends. The reward is a sum of small named terms, each returned in ``info`` as ``reward_<term>``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco import MujocoEnv

from wheelleg_env import kinematics
from wheelleg_env import model as robot_model
from wheelleg_env.geometry import GEOMETRY, LEG_NAMES, RobotGeometry
from wheelleg_env.robot import RobotSpec
from wheelleg_env.sensors import OBS_LAYOUT, ObservationBuilder, quat_to_euler_zyx, read_mujoco, static_wheel_load_n

DEFAULT_CAMERA_CONFIG = {"trackbodyid": 1, "distance": 6.0, "elevation": -18.0, "azimuth": 125.0}

#: Tip-over: the body past this roll or pitch (rad) ends the episode (terminated).
TIP_OVER_RAD = math.radians(45.0)


@dataclass(frozen=True)
class DomainRandomization:
    """Ranges of the domain randomisation, each with its distribution (drawn at every reset).

    Off by default; ``WheelLeg-*-v0`` take ``domain_randomization=True`` (these defaults) or an instance.
    """

    mass_scale: tuple[float, float] = (0.85, 1.15)  # uniform: body mass x this (load from empty to overload)
    com_offset_m: tuple[float, float] = (-0.08, 0.08)  # uniform, independently in body x and y
    friction: tuple[float, float] = (0.6, 1.1)  # uniform: tyre-ground sliding friction
    attitude_noise_rad: float = math.radians(0.1)  # gaussian sd, IMU roll/pitch, each step
    rate_noise_rad_s: float = math.radians(0.5)  # gaussian sd, IMU rates
    length_noise_m: float = 0.0005  # gaussian sd, cylinder length feedback
    force_noise_n: float = 20.0  # gaussian sd, wheel load cells
    delay_steps: tuple[int, int] = (0, 2)  # uniform integer: observation delay in control periods
    cylinder_lag_s: tuple[float, float] = (0.0, 0.06)  # uniform: first-order lag of the cylinder speed command


def _quat_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ]
    )


class WheelLegBaseEnv(MujocoEnv):
    """Base class; see :class:`wheelleg_env.envs.course_v0.WheelLegCourseEnv` for the manual."""

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 50}

    def __init__(
        self,
        terrain: Any = "flat",
        terrain_kwargs: dict[str, Any] | None = None,
        cylinder_speed_limit_mm_s: float = 30.0,
        airborne_force_fraction: float = 0.1,
        airborne_time_limit_s: float = 0.2,
        com_height_danger_m: float = 0.75,
        level_weight: float = 1.0,
        level_scale_deg: float = 1.0,
        tilt_weight: float = 0.1,
        virtual_leg_weight: float = 0.5,
        com_height_weight: float = 1.0,
        action_rate_weight: float = 0.05,
        terrain_preview: bool = False,
        domain_randomization: bool | DomainRandomization = False,
        max_episode_s: float | None = None,
        settle_s: float = 0.5,
        render_mode: str | None = None,
        width: int = 640,
        height: int = 480,
        geometry: RobotGeometry = GEOMETRY,
    ):
        if not (0.0 < cylinder_speed_limit_mm_s <= 200.0):
            raise ValueError(f"cylinder_speed_limit_mm_s must be in (0, 200]; got {cylinder_speed_limit_mm_s}")
        if not (0.0 < airborne_force_fraction < 1.0):
            raise ValueError(f"airborne_force_fraction must be in (0, 1); got {airborne_force_fraction}")
        if airborne_time_limit_s < 0:
            raise ValueError(f"airborne_time_limit_s must be >= 0; got {airborne_time_limit_s}")
        from wheelleg_env.terrain import make_terrain  # floor 1; imported here to keep module import light

        self.geometry = geometry.replace(cylinder_speed_limit_m_s=cylinder_speed_limit_mm_s / 1e3)
        # plain flat ground is a plane (cheapest contacts); anything else is a heightfield
        is_flat = isinstance(terrain, str) and terrain == "flat" and not terrain_kwargs
        self.terrain = None if is_flat else make_terrain(terrain, **(terrain_kwargs or {}))
        self.robot = RobotSpec(
            geometry=self.geometry,
            control_period_s=self.geometry.control_period_s,
            cylinder_speed_limit_m_s=self.geometry.cylinder_speed_limit_m_s,
            force_threshold_n=airborne_force_fraction * static_wheel_load_n(self.geometry),
            airborne_time_limit_s=airborne_time_limit_s,
            com_height_danger_m=com_height_danger_m,
        )
        self._weights = {
            "level": level_weight,
            "tilt": tilt_weight,
            "virtual_leg": virtual_leg_weight,
            "com_height": com_height_weight,
            "action_rate": action_rate_weight,
        }
        self._level_scale_rad2 = math.radians(level_scale_deg) ** 2
        self._terrain_preview = bool(terrain_preview)
        if domain_randomization is True:
            domain_randomization = DomainRandomization()
        self._dr: DomainRandomization | None = domain_randomization or None
        self._max_episode_s = max_episode_s
        self._settle_s = settle_s
        frame_skip = int(round(self.geometry.control_period_s / robot_model.PHYSICS_TIMESTEP_S))
        obs_size = OBS_LAYOUT.size + (12 if self._terrain_preview else 0)
        observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_size,), dtype=np.float32)
        MujocoEnv.__init__(
            self,
            str(robot_model.ASSET_DIR / "scene.xml"),
            frame_skip,
            observation_space=observation_space,
            render_mode=render_mode,
            width=width,
            height=height,
            camera_name=None,
            default_camera_config=DEFAULT_CAMERA_CONFIG,
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.index = robot_model.RobotIndex(self.model)
        self.builder = ObservationBuilder(
            self.geometry, self.robot.force_threshold_n, airborne_time_limit_s, OBS_LAYOUT
        )
        self.observation_structure = dict(OBS_LAYOUT.structure())
        if self._terrain_preview:
            self.observation_structure["terrain_preview"] = 12
        self._nominal = self._model_nominals()
        self._tyre_geoms = np.array(
            [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_tyre") for leg in LEG_NAMES]
        )
        self._prev_action = np.zeros(4)
        self._lag_state = np.zeros(4)
        self._lag_alpha = 1.0
        self._delay = 0
        self._obs_queue: deque[np.ndarray] = deque(maxlen=4)
        self._start_x = 0.0
        self._distance = 0.0

    # ------------------------------------------------------------------------------------------
    # simulation set-up
    # ------------------------------------------------------------------------------------------
    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        model = robot_model.build_model(self.geometry, self.terrain)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    def _model_nominals(self) -> dict[str, np.ndarray]:
        """The model values that domain randomisation changes, as compiled (restored at every reset)."""
        return {
            "body_mass": self.model.body_mass[self.index.base_body].copy(),
            "body_ipos": self.model.body_ipos[self.index.base_body].copy(),
            "geom_friction": self.model.geom_friction.copy(),
        }

    def set_terrain(self, terrain: Any) -> None:
        """Swap the terrain: the model is rebuilt (same robot, same names), the state reset to the keyframe."""
        if terrain is self.terrain:
            return
        self.terrain = terrain
        self.model, self.data = self._initialize_simulation()
        self.index = robot_model.RobotIndex(self.model)
        self._nominal = self._model_nominals()
        if self.mujoco_renderer is not None:
            from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

            self.mujoco_renderer.close()
            self.mujoco_renderer = MujocoRenderer(
                self.model, self.data, DEFAULT_CAMERA_CONFIG, self.width, self.height
            )
        mujoco.mj_resetDataKeyframe(self.model, self.data, 0)

    def ground_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Terrain height (m) under world points; 0 on the flat plane."""
        if self.terrain is None:
            return np.zeros(np.broadcast(np.asarray(x), np.asarray(y)).shape)
        return self.terrain.height_at(x, y)

    def place_robot(
        self,
        lengths_m: np.ndarray,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
        yaw_rad: float = 0.0,
        x_m: float = 0.0,
        y_m: float = 0.0,
    ) -> None:
        """Set a consistent state: cylinder lengths, body attitude, and the lowest wheel on the ground."""
        g, idx, d = self.geometry, self.index, self.data
        lengths_m = np.clip(np.asarray(lengths_m, float), g.cylinder_min_m, g.cylinder_max_m)
        knee = kinematics.link_angle(lengths_m, g) - kinematics.link_angle(g.cylinder_nominal_m, g)
        d.qpos[idx.qpos_knee] = knee
        d.qpos[idx.qpos_fork] = -knee
        d.qpos[idx.qpos_swing] = 0.0
        d.qpos[idx.qpos_steer] = 0.0
        R = kinematics.rotation_zyx(roll_rad, pitch_rad, yaw_rad)
        w = kinematics.wheel_centres_body(lengths_m, np.zeros(4), g)
        W = w @ R.T + np.array([x_m, y_m, 0.0])
        ground = self.ground_height(W[:, 0], W[:, 1])
        z = float(np.max(ground + g.wheel_radius_m - W[:, 2]))
        d.qpos[0:3] = [x_m, y_m, z]
        d.qpos[3:7] = _quat_zyx(roll_rad, pitch_rad, yaw_rad)
        d.qvel[:] = 0.0
        d.act[idx.act_cylinder_state] = lengths_m
        d.ctrl[:] = 0.0

    def settle(self, duration_s: float) -> None:
        """Let the placed robot come to rest with cylinders held and wheels braked; time restarts at 0."""
        n = int(round(duration_s / self.model.opt.timestep))
        if n > 0:
            self.data.ctrl[:] = 0.0
            mujoco.mj_step(self.model, self.data, nstep=n)
        self.data.time = 0.0
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------------------------------
    # gymnasium API
    # ------------------------------------------------------------------------------------------
    def reset_model(self) -> np.ndarray:
        self._place_for_episode()
        self._apply_randomization()
        self.settle(self._settle_s)
        self.builder.reset()
        self._prev_action = np.zeros(4)
        self._lag_state = np.zeros(4)
        self._start_x = float(self.data.qpos[0])
        self._distance = 0.0
        self._obs_queue.clear()
        return self._observe()

    def _place_for_episode(self) -> None:  # overridden by each env
        self.place_robot(np.full(4, self.geometry.cylinder_nominal_m))

    def _apply_randomization(self) -> None:
        m, idx = self.model, self.index
        m.body_mass[idx.base_body] = self._nominal["body_mass"]
        m.body_ipos[idx.base_body] = self._nominal["body_ipos"]
        m.geom_friction[:] = self._nominal["geom_friction"]
        self._delay, self._lag_alpha = 0, 1.0
        dr = self._dr
        if dr is None:
            return
        rng = self.np_random
        m.body_mass[idx.base_body] = self._nominal["body_mass"] * rng.uniform(*dr.mass_scale)
        m.body_ipos[idx.base_body, :2] = self._nominal["body_ipos"][:2] + rng.uniform(*dr.com_offset_m, size=2)
        m.geom_friction[self._tyre_geoms, 0] = rng.uniform(*dr.friction)
        self._delay = int(rng.integers(dr.delay_steps[0], dr.delay_steps[1] + 1))
        lag = rng.uniform(*dr.cylinder_lag_s)
        dt = self.dt
        self._lag_alpha = 1.0 if lag <= 0 else 1.0 - math.exp(-dt / lag)

    def _check_action(self, action: Any) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (4,):
            raise ValueError(
                f"action must have shape (4,): the four cylinder speed commands in [-1, 1] (rf, lf, lr, rr); "
                f"got shape {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite (cylinder speed commands in [-1, 1]); got {a}")
        return np.minimum(np.maximum(a, -1.0), 1.0)

    def _drive(self) -> None:
        """Wheels, steering and arms: held still (in situ); the course env overrides with its driver."""
        d, idx = self.data, self.index
        d.ctrl[idx.act_wheel] = 0.0
        d.ctrl[idx.act_steer] = 0.0
        d.ctrl[idx.act_swing] = 0.0

    def step(self, action: Any):
        a = self._check_action(action)
        d, idx = self.data, self.index
        if self._lag_alpha < 1.0:
            self._lag_state += self._lag_alpha * (a - self._lag_state)
            cmd = self._lag_state
        else:
            cmd = a
        d.ctrl[idx.act_cylinder] = cmd * self.geometry.cylinder_speed_limit_m_s
        self._drive()
        x_before = float(d.qpos[0])
        mujoco.mj_step(self.model, d, nstep=self.frame_skip)
        self._distance += float(d.qpos[0]) - x_before
        obs = self._observe()
        roll, pitch = self._true_rp
        terms = self._reward_terms(roll, pitch, a)
        reward = sum(terms.values())
        self._prev_action = a
        terminated, reason = self._terminated(roll, pitch)
        truncated = self._truncated()
        info = self._info(terms, reason)
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    # ------------------------------------------------------------------------------------------
    # observation, reward, info
    # ------------------------------------------------------------------------------------------
    def _observe(self) -> np.ndarray:
        d, idx = self.data, self.index
        qw, qx, qy, qz = d.sensordata[idx.imu_quat]
        roll, pitch, yaw = quat_to_euler_zyx(qw, qx, qy, qz)
        self._true_rp = (roll, pitch)
        self._yaw = yaw
        frame = read_mujoco(d, idx)
        self._frame = frame
        if self._dr is not None:
            rng, dr = self.np_random, self._dr
            frame.roll_rad += rng.normal(0, dr.attitude_noise_rad)
            frame.pitch_rad += rng.normal(0, dr.attitude_noise_rad)
            frame.roll_rate_rad_s += rng.normal(0, dr.rate_noise_rad_s)
            frame.pitch_rate_rad_s += rng.normal(0, dr.rate_noise_rad_s)
            frame.cylinder_length_m = frame.cylinder_length_m + rng.normal(0, dr.length_noise_m, 4)
            frame.wheel_force_n = frame.wheel_force_n + rng.normal(0, dr.force_noise_n, 4)
        obs = self.builder(frame, self.dt)
        if self._terrain_preview:
            obs = np.concatenate([obs, self._preview()]).astype(np.float32)
        if self._delay > 0:
            # a delay of k control periods: the observation from k steps ago (the oldest one at episode start)
            self._obs_queue.append(obs)
            while len(self._obs_queue) > self._delay + 1:
                self._obs_queue.popleft()
            return self._obs_queue[0].copy()
        return obs

    def _preview(self) -> np.ndarray:
        """Privileged terrain preview: ground height 0.25, 0.5 and 1.0 m ahead of each wheel, relative to the
        ground under it (m), in the body's heading."""
        W = self.data.site_xpos[self.index.wheel_sites]
        c, s = math.cos(self._yaw), math.sin(self._yaw)
        ahead = np.array([0.25, 0.5, 1.0])
        x = W[:, 0:1] + c * ahead
        y = W[:, 1:2] + s * ahead
        here = self.ground_height(W[:, 0], W[:, 1])[:, None]
        return (self.ground_height(x, y) - here).ravel()

    def _reward_terms(self, roll: float, pitch: float, action: np.ndarray) -> dict[str, float]:
        w = self._weights
        tilt2 = roll * roll + pitch * pitch
        n_virtual = float(self.builder.last_virtual_leg.sum())
        com_excess = max(0.0, self.builder.last_com_height_m - self.robot.com_height_danger_m)
        da = action - self._prev_action
        return {
            "level": w["level"] * math.exp(-tilt2 / self._level_scale_rad2),
            "tilt": -w["tilt"] * math.degrees(math.sqrt(tilt2)),
            "virtual_leg": -w["virtual_leg"] * n_virtual,
            "com_height": -w["com_height"] * com_excess / 0.1,
            "action_rate": -w["action_rate"] * float(da @ da),
        }

    def _terminated(self, roll: float, pitch: float) -> tuple[bool, str]:
        if abs(roll) > TIP_OVER_RAD or abs(pitch) > TIP_OVER_RAD:
            return True, "tip_over"
        if self.data.sensordata[self.index.base_contact.start] > 0:
            return True, "body_strike"
        return False, ""

    @property
    def max_episode_s(self) -> float | None:
        """The episode's time limit (s), or None for none."""
        return self._max_episode_s

    def _truncated(self) -> bool:
        return self._max_episode_s is not None and self.data.time >= self._max_episode_s - 1e-9

    def _info(self, terms: dict[str, float], reason: str = "") -> dict[str, Any]:
        d, idx, f = self.data, self.index, self._frame
        # G fed with the sensed lengths and arm angles and the wheel centres in the world (eq. 20)
        att_model = kinematics.attitude_from_points(
            self.builder.last_wheel_centres_m, d.sensordata[idx.wheel_pos_idx]
        )
        info: dict[str, Any] = {
            "attitude_model": att_model,
            "true_attitude": np.array([self._true_rp[0], self._true_rp[1], self._yaw]),
            "wheel_force": f.wheel_force_n,
            "virtual_leg": self.builder.last_virtual_leg,
            "airborne_time": self.builder.last_airborne_time_s,
            "com_height": self.builder.last_com_height_m,
            "distance": self._distance,
            "x_position": float(d.qpos[0]),
            "time": float(d.time),
            "termination": reason,
        }
        for k, v in terms.items():
            info[f"reward_{k}"] = v
        return info

    def _get_reset_info(self) -> dict[str, Any]:
        return self._info({k: 0.0 for k in self._weights})


__all__ = ["WheelLegBaseEnv", "DomainRandomization"]
