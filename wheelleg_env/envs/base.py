"""Shared base of the wheel-leg environments: model, sensors, reward terms, driver, domain randomisation.

Each versioned env (``course_v0``, ``insitu_v0``) only chooses the terrain, the start state and when an episode
ends. The reward is a sum of small named terms, each returned in ``info`` as ``reward_<term>``.
"""

from __future__ import annotations

import math
import os
from collections import deque
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco import MujocoEnv

from wheelleg_env import hotpath, kinematics
from wheelleg_env import model as robot_model
from wheelleg_env import names as N
from wheelleg_env.envs.checks import Choice, Flag, Instance, Real, check_arguments, check_seed
from wheelleg_env.envs.mujoco_log import install_warning_handler, warning_count
from wheelleg_env.envs.realistic import RealRobot
from wheelleg_env.geometry import GEOMETRY, LEG_NAMES, RobotGeometry
from wheelleg_env.realism import Realism
from wheelleg_env.realism import resolve as resolve_realism
from wheelleg_env.robot import RobotSpec
from wheelleg_env.sensors import (
    AIRBORNE_FORCE_FRACTION,
    AIRBORNE_TIME_LIMIT_S,
    COM_HEIGHT_DANGER_M,
    MAX_PREVIEW_DISTANCE_M,
    MAX_PREVIEW_POINTS,
    OBS_LAYOUT,
    PREVIEW_AHEAD_M,
    ObservationBuilder,
    static_wheel_load_n,
)

#: The render camera: it tracks the robot's body (body 1), from behind and to its left.
DEFAULT_CAMERA_CONFIG = {
    "type": mujoco.mjtCamera.mjCAMERA_TRACKING, "trackbodyid": 1, "distance": 6.0, "elevation": -18.0, "azimuth": 125.0,
}

#: Tip-over: the body past this roll or pitch (rad) ends the episode (terminated).
TIP_OVER_RAD = math.radians(45.0)
#: Distances ahead of each wheel (m) of the terrain preview unless ``terrain_preview_distances_m`` says otherwise.
DEFAULT_PREVIEW_DISTANCES_M: tuple[float, ...] = PREVIEW_AHEAD_M
#: Most preview samples per wheel.


@dataclass(frozen=True)
class PreviewError:
    """The error model of the terrain preview (a map and its localisation, not the simulator's ground).

    ``height_sd_m``: gaussian noise on every preview sample, drawn anew each step (m). ``offset_along_m``,
    ``offset_across_m``: the map sits this far ahead of / to the left of the truth along the heading (m), for the
    whole episode (a localisation error). Off (all zero) by default.
    """

    height_sd_m: float = 0.0
    offset_along_m: float = 0.0
    offset_across_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("height_sd_m", "offset_along_m", "offset_across_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)) or (name == "height_sd_m" and v < 0):
                raise ValueError(f"PreviewError.{name} must be a finite number (height_sd_m >= 0); got {v!r}")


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


def _ctrl_block(ctrl: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """The view of ``ctrl`` over the actuator ids ``ids``, which the MJCF generator lays out consecutively."""
    first = int(ids[0])
    if not np.array_equal(ids, np.arange(first, first + len(ids))):
        raise ValueError(f"actuators {ids.tolist()} are not consecutive in the model; the generator writes each "
                         "kind's four actuators together (wheelleg_env.model)")
    return ctrl[first : first + len(ids)]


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


def reward_terms(
    roll_rad: float,
    pitch_rad: float,
    virtual_leg: np.ndarray,
    com_height_m: float,
    action: np.ndarray,
    prev_action: np.ndarray,
    reward_params: np.ndarray,
) -> dict[str, float]:
    """The reward terms of one step, readably (the env's manual, "Rewards"): what ``hotpath.reward`` computes.

    ``virtual_leg`` the observation's 0/1 flags, ``action``/``prev_action`` this and the last clipped action,
    ``reward_params`` the env's (:func:`wheelleg_env.hotpath.reward_params`). The env's step runs the compiled
    kernel; ``tests/test_hotpath.py`` holds the two equal. The reward is the sum of the terms.
    """
    p = np.asarray(reward_params, dtype=float)
    tilt = math.hypot(roll_rad, pitch_rad)
    excess = max(0.0, com_height_m - p[hotpath.RP_COM_DANGER])
    return {
        "level": p[hotpath.RP_LEVEL] * math.exp(-(tilt**2) / p[hotpath.RP_LEVEL_SCALE2]),
        "tilt": -p[hotpath.RP_TILT] * math.degrees(tilt),
        "virtual_leg": -p[hotpath.RP_VIRTUAL_LEG] * float(np.sum(virtual_leg)),
        "com_height": -p[hotpath.RP_COM_HEIGHT] * excess / p[hotpath.RP_COM_SCALE],
        "action_rate": -p[hotpath.RP_ACTION_RATE] * float(np.sum((np.asarray(action) - prev_action) ** 2)),
    }


#: Gymnasium render modes of the envs.
RENDER_MODES: tuple[str, ...] = ("human", "rgb_array", "depth_array")
_WEIGHT = Real(0.0, 1e3)
#: What each argument of the base env may be (checked at construction; the terrain by make_terrain).
ARGUMENTS: dict[str, Any] = {
    "terrain_kwargs": Instance(dict, optional=True),
    "cylinder_speed_limit_mm_s": Real(0.0, 200.0, lo_open=True, unit="mm/s"),
    "airborne_force_fraction": Real(0.0, 1.0, lo_open=True, hi_open=True),
    "airborne_time_limit_s": Real(0.0, 10.0, unit="s"),
    "com_height_danger_m": Real(0.0, 3.0, lo_open=True, unit="m"),
    "level_weight": _WEIGHT,
    "level_scale_deg": Real(0.0, 90.0, lo_open=True, unit="deg"),
    "tilt_weight": _WEIGHT,
    "virtual_leg_weight": _WEIGHT,
    "com_height_weight": _WEIGHT,
    "com_height_scale_m": Real(0.0, 10.0, lo_open=True, unit="m"),
    "action_rate_weight": _WEIGHT,
    "termination_penalty": Real(0.0, 1e6),
    "terrain_preview": Flag(),
    "domain_randomization": Flag(also=DomainRandomization),
    "realism": Instance((str, os.PathLike, Realism), optional=True),
    "max_episode_s": Real(0.0, 86400.0, lo_open=True, unit="s", optional=True),
    "settle_s": Real(0.0, 10.0, unit="s"),
    "render_mode": Choice((None, *RENDER_MODES)),
    "width": Real(1, 8192, unit="px", integer=True),
    "height": Real(1, 8192, unit="px", integer=True),
    "geometry": Instance(RobotGeometry),
}


class WheelLegBaseEnv(MujocoEnv):
    """Base class; see :class:`wheelleg_env.envs.course_v0.WheelLegCourseEnv` for the manual."""

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": round(1.0 / GEOMETRY.control_period_s)}

    def __init__(
        self,
        terrain: Any = "flat",
        terrain_kwargs: dict[str, Any] | None = None,
        cylinder_speed_limit_mm_s: float = GEOMETRY.cylinder_speed_limit_m_s * 1e3,
        airborne_force_fraction: float = AIRBORNE_FORCE_FRACTION,
        airborne_time_limit_s: float = AIRBORNE_TIME_LIMIT_S,
        com_height_danger_m: float = COM_HEIGHT_DANGER_M,
        level_weight: float = 1.0,
        level_scale_deg: float = 1.0,
        tilt_weight: float = 0.1,
        virtual_leg_weight: float = 0.5,
        com_height_weight: float = 1.0,
        com_height_scale_m: float = 0.1,
        action_rate_weight: float = 0.05,
        termination_penalty: float = 0.0,
        terrain_preview: bool = False,
        terrain_preview_distances_m: Any = None,
        preview_error: PreviewError | dict[str, float] | None = None,
        domain_randomization: bool | DomainRandomization = False,
        realism: "str | os.PathLike | Realism | None" = None,
        max_episode_s: float | None = None,
        settle_s: float = 0.5,
        render_mode: str | None = None,
        width: int = 640,
        height: int = 480,
        geometry: RobotGeometry = GEOMETRY,
    ):
        check_arguments(ARGUMENTS, {k: v for k, v in locals().items() if k not in ("self", "terrain")})
        self._init_robot(
            terrain, terrain_kwargs, geometry, cylinder_speed_limit_mm_s, airborne_force_fraction,
            airborne_time_limit_s, com_height_danger_m,
        )  # fmt: skip
        self._init_reward(
            level_weight, level_scale_deg, tilt_weight, virtual_leg_weight, com_height_weight, com_height_scale_m,
            action_rate_weight, com_height_danger_m, termination_penalty,
        )  # fmt: skip
        n_preview = self._init_preview(terrain_preview, terrain_preview_distances_m, preview_error)
        if domain_randomization is True:
            domain_randomization = DomainRandomization()
        self._dr: DomainRandomization | None = domain_randomization or None
        self.realism: Realism = resolve_realism(realism)
        if self._dr is not None and not self.realism.is_ideal:
            raise ValueError(f"give one of domain_randomization and realism={self.realism.name!r}: a realism preset "
                             f"with randomize=True draws its own ranges (wheelleg_env.realism)")
        self._max_episode_s = max_episode_s
        self._settle_s = settle_s
        #: the soil's slides under the wheels, built into the model only where the realism can sink them
        self._wheel_compliance = self.realism["soil_sinkage_m"].high > 0 or self.realism["soil_sinkage_m"].value > 0
        self._init_mujoco_env(OBS_LAYOUT.size + n_preview, render_mode, width, height)
        self._init_step_state(airborne_time_limit_s, n_preview)

    def _init_robot(
        self,
        terrain: Any,
        terrain_kwargs: dict[str, Any] | None,
        geometry: RobotGeometry,
        cylinder_speed_limit_mm_s: float,
        airborne_force_fraction: float,
        airborne_time_limit_s: float,
        com_height_danger_m: float,
    ) -> None:
        """The robot's geometry (with the cylinder speed limit), the terrain (None: the flat plane) and the spec."""
        from wheelleg_env.terrain import make_terrain  # floor 1; imported here to keep module import light

        self.geometry = geometry.replace(cylinder_speed_limit_m_s=cylinder_speed_limit_mm_s / 1e3)
        # plain flat ground is a plane (cheapest contacts); anything else is a heightfield
        is_flat = isinstance(terrain, str) and terrain == "flat" and not terrain_kwargs
        self.terrain = None if is_flat else make_terrain(terrain, **(terrain_kwargs or {}))
        self.robot = RobotSpec(
            geometry=self.geometry,
            force_threshold_n=airborne_force_fraction * static_wheel_load_n(self.geometry),
            airborne_time_limit_s=airborne_time_limit_s,
            com_height_danger_m=com_height_danger_m,
        )

    def _init_reward(
        self,
        level_weight: float,
        level_scale_deg: float,
        tilt_weight: float,
        virtual_leg_weight: float,
        com_height_weight: float,
        com_height_scale_m: float,
        action_rate_weight: float,
        com_height_danger_m: float,
        termination_penalty: float,
    ) -> None:
        """The reward terms' weights, the reward kernel's parameters and the termination penalty."""
        self._weights = {
            "level": level_weight,
            "tilt": tilt_weight,
            "virtual_leg": virtual_leg_weight,
            "com_height": com_height_weight,
            "action_rate": action_rate_weight,
        }
        if not com_height_scale_m > 0.0:
            raise ValueError(f"com_height_scale_m must be > 0; got {com_height_scale_m}")
        # the reward kernel's parameters (hotpath.reward, read by reward_terms too)
        self._reward_params = hotpath.reward_params(
            *self._weights.values(), math.radians(level_scale_deg), com_height_danger_m, com_height_scale_m,
            TIP_OVER_RAD,
        )  # fmt: skip
        self._termination_penalty = float(termination_penalty)

    def _init_preview(
        self,
        terrain_preview: bool,
        terrain_preview_distances_m: Any,
        preview_error: PreviewError | dict[str, float] | None,
    ) -> int:
        """The terrain preview's switch, distances and error model, checked; the number of preview samples in
        the observation (0 with the preview off)."""
        self._terrain_preview = bool(terrain_preview)
        dist = DEFAULT_PREVIEW_DISTANCES_M if terrain_preview_distances_m is None else terrain_preview_distances_m
        try:
            d_arr = np.asarray(dist, dtype=float).ravel()
        except (TypeError, ValueError):
            d_arr = np.array([np.nan])
        if (not (1 <= d_arr.size <= MAX_PREVIEW_POINTS) or not np.all(np.isfinite(d_arr))
                or np.any(np.abs(d_arr) > MAX_PREVIEW_DISTANCE_M)):
            raise ValueError(
                f"terrain_preview_distances_m must be 1 to {MAX_PREVIEW_POINTS} finite distances within "
                f"+-{MAX_PREVIEW_DISTANCE_M:g} m; "
                f"got {terrain_preview_distances_m!r}"
            )
        self.preview_distances_m: np.ndarray = d_arr
        if isinstance(preview_error, dict):
            unknown = sorted(set(preview_error) - {"height_sd_m", "offset_along_m", "offset_across_m"})
            if unknown:
                raise ValueError(f"preview_error has unknown field(s) {unknown}; allowed: height_sd_m, offset_along_m, "
                                 "offset_across_m")
            preview_error = PreviewError(**preview_error)
        if preview_error is not None and not isinstance(preview_error, PreviewError):
            raise ValueError(f"preview_error must be a PreviewError, a dict of its fields or None; got {preview_error!r}")
        self._preview_error: PreviewError | None = preview_error
        return 4 * d_arr.size if self._terrain_preview else 0

    def _init_mujoco_env(self, obs_size: int, render_mode: str | None, width: int, height: int) -> None:
        """Gymnasium's MujocoEnv on the scene (built by :meth:`_initialize_simulation`), with the tracking camera."""
        install_warning_handler()  # MuJoCo's warnings to Python's, never a MUJOCO_LOG.TXT in the cwd
        frame_skip = int(round(self.geometry.control_period_s / robot_model.PHYSICS_TIMESTEP_S))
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
        # Gymnasium's renderer resets its free camera (id -1) to mjCAMERA_FREE at every frame, which drops the
        # tracking of DEFAULT_CAMERA_CONFIG: with no camera id the configured tracking camera stays
        self.mujoco_renderer.camera_id = None

    def _init_step_state(self, airborne_time_limit_s: float, n_preview: int) -> None:
        """The action space, the model's named addresses, the observation builder and the per-step state."""
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.index = robot_model.RobotIndex(self.model)
        self.builder = ObservationBuilder(
            self.geometry, self.robot.force_threshold_n, airborne_time_limit_s, OBS_LAYOUT
        )
        self.observation_structure = dict(OBS_LAYOUT.structure())
        if self._terrain_preview:
            self.observation_structure["terrain_preview"] = n_preview
        self._nominal = self._model_nominals()
        self._tyre_geoms = np.array(
            [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, N.wheel_geom(leg)) for leg in LEG_NAMES]
        )
        self._prev_action = np.zeros(4)
        self._lag_state = np.zeros(4)
        self._lag_alpha = 1.0
        self._speed_limit_m_s = float(self.geometry.cylinder_speed_limit_m_s)
        self._noise = np.zeros(hotpath.RAW_SIZE)  # sensor noise added to each raw frame (domain randomisation)
        self._out = np.zeros(hotpath.OUT_SIZE)  # the last step's kernel outputs (hotpath.OUT_* layout)
        self._bind_data()
        self._delay = 0
        self._obs_queue: deque[np.ndarray] = deque(maxlen=16)
        self._real: RealRobot | None = None  # the realism model at work, unless ideal (wheelleg_env.envs.realistic)
        self._start_x = 0.0
        self._distance = 0.0

    # ------------------------------------------------------------------------------------------
    # simulation set-up
    # ------------------------------------------------------------------------------------------
    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        model = robot_model.build_model(self.geometry, self.terrain, getattr(self, "_wheel_compliance", False))
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    def _bind_data(self) -> None:
        """Views into MjData for the hot path (valid until the model is rebuilt, see :meth:`set_terrain`)."""
        d = self.data
        self._sd = d.sensordata
        self._xmat_base = d.xmat[self.index.base_body]
        self._qpos = d.qpos
        idx = self.index
        # each kind's four actuators as one view of ctrl (cheap to assign)
        self._ctrl_cylinder, self._ctrl_wheel, self._ctrl_steer, self._ctrl_swing = (
            _ctrl_block(d.ctrl, ids) for ids in (idx.act_cylinder, idx.act_wheel, idx.act_steer, idx.act_swing)
        )
        self._sidx = self.index.hot_sensor_index
        self._raw = np.zeros(hotpath.RAW_SIZE)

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
        self._bind_data()
        if self.mujoco_renderer is not None:
            from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

            self.mujoco_renderer.close()
            self.mujoco_renderer = MujocoRenderer(
                self.model, self.data, DEFAULT_CAMERA_CONFIG, self.width, self.height
            )
            self.mujoco_renderer.camera_id = None  # keep the tracking camera (see __init__)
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
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Gymnasium's reset; this env takes no options (WheelLeg-InSitu-v0 takes its own), so any is refused."""
        check_seed(seed)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; {type(self).__name__} takes none")
        return super().reset(seed=seed)

    def reset_model(self) -> np.ndarray:
        self._place_for_episode()
        self._apply_randomization()
        self._apply_realism()
        self.settle(self._settle_s)
        if self._real is not None:
            self._real.start(self)
        self.builder.reset()
        self._prev_action = np.zeros(4)
        self._lag_state = np.zeros(4)
        self._start_x = float(self.data.qpos[0])
        self._distance = 0.0
        self._obs_queue.clear()
        return self._observe(self._prev_action)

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

    def set_realism(self, realism: Any) -> None:
        """The robot as built from the next reset on (never mid-episode): a preset name, a preset file or a
        :class:`~wheelleg_env.realism.Realism`, as the ``realism`` argument takes. Reachable through wrappers
        (``env.unwrapped.set_realism``) and vector envs (``envs.call("set_realism", ...)``). ValueError where this
        env cannot run it: domain randomisation on, or soil that sinks a wheel in an env built without the soil's
        slides (or the ideal robot in one built with them: make a new env with ``realism=`` then)."""
        new = resolve_realism(realism)
        if self._dr is not None and not new.is_ideal:
            raise ValueError(f"give one of domain_randomization and realism={new.name!r}: this env randomises "
                             "its domain; make one with realism= instead")
        sinks = new["soil_sinkage_m"].high > 0 or new["soil_sinkage_m"].value > 0
        if sinks and not self._wheel_compliance:
            raise ValueError(f"realism {new.name!r} sinks the wheels into soil, and this env was built without the "
                             "soil's slides (its realism could not sink a wheel): make the env with realism="
                             f"{new.name!r}, or with any realism whose soil_sinkage_m range reaches above 0")
        if new.is_ideal and self._wheel_compliance:
            raise ValueError("this env was built with the soil's slides under the wheels; the ideal robot runs "
                             "bit for bit only in an env made with realism='ideal' (or none): make a new one")
        self.realism = new
        self._real = None  # the next reset draws from the new preset

    def _apply_realism(self) -> None:
        """Draw this episode's non-idealities (a realism other than ideal) and write them into the model."""
        if self.realism.is_ideal:
            return
        if self._real is None or self._real.model is not self.model:  # first use, or a new terrain's model
            self._real = RealRobot(self.realism, self)
        self._real.draw(int(self.np_random.integers(0, 2**63 - 1)))
        self._real.apply_model(self)
        self._delay = self._real.latency_steps

    def _apply_action(self, action: Any) -> np.ndarray:
        """Check the action, write the cylinder commands (lagged under domain randomisation); the clipped action."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (4,):
            raise ValueError(
                f"action must have shape (4,): the four cylinder speed commands in [-1, 1] (rf, lf, lr, rr); "
                f"got shape {a.shape}"
            )
        clipped = np.empty(4)
        if self._real is not None:
            if not hotpath.clip_action(a, clipped):
                raise ValueError(f"action must be finite (cylinder speed commands in [-1, 1]); got {a}")
            self._ctrl_cylinder[:] = self._real.command(self, clipped)
            return clipped
        ok = hotpath.apply_action(
            a, self._lag_alpha, self._lag_state, self._speed_limit_m_s, self._ctrl_cylinder, clipped
        )
        if not ok:
            raise ValueError(f"action must be finite (cylinder speed commands in [-1, 1]); got {a}")
        return clipped

    def _drive(self) -> None:
        """Wheels, steering and arms: held still (in situ); the course env overrides with its driver."""
        self._ctrl_wheel[:] = 0.0
        self._ctrl_steer[:] = 0.0
        self._ctrl_swing[:] = 0.0

    def step(self, action: Any):
        a = self._apply_action(action)
        self._drive()
        x_before = self._qpos[0]
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        self._distance += float(self._qpos[0] - x_before)
        obs = self._observe(a)
        self._prev_action = a
        out = self._out
        reason = hotpath.TERMINATION_REASONS[int(out[hotpath.OUT_TERMINATION])]
        info = self._info(out, reason)
        # a training-only shaping (0 by default: the scored reward is the five terms); it is charged outside the
        # compiled kernel, on the step that terminates
        penalty = self._termination_penalty if reason else 0.0
        info["reward_termination"] = -penalty
        reward = float(out[hotpath.OUT_REWARD]) - penalty
        if self.render_mode == "human":
            self.render()
        return obs, reward, reason != "", self._truncated(), info

    # ------------------------------------------------------------------------------------------
    # observation, reward, info
    # ------------------------------------------------------------------------------------------
    def _observe(self, action: np.ndarray) -> np.ndarray:
        """Sense, build the observation, and score the step in one compiled call (:mod:`wheelleg_env.hotpath`).

        Sets ``self._out`` (a fresh array each step: ``info`` holds views of it); the reward terms use
        ``action`` against the previous one.
        """
        if self._dr is not None:
            self._draw_sensor_noise()
        elif self._real is not None:
            self._real.sensor_noise(self, self._noise)
        out = np.empty(hotpath.OUT_SIZE)
        obs = np.empty(OBS_LAYOUT.size, dtype=np.float32)
        self.builder.step_mujoco(
            self._sd, self._xmat_base, self._sidx, self._noise, self.dt, action, self._prev_action,
            self._reward_params, self._raw, obs, out,
        )  # fmt: skip
        self._out = out
        if self._terrain_preview:
            obs = np.concatenate([obs, self._preview()]).astype(np.float32)
        if self._delay > 0:
            # a delay of k control periods: the observation from k steps ago (the oldest one at episode start)
            self._obs_queue.append(obs)
            while len(self._obs_queue) > self._delay + 1:
                self._obs_queue.popleft()
            return self._obs_queue[0].copy()
        return obs

    def _draw_sensor_noise(self) -> None:
        """Gaussian sensor noise of domain randomisation on the raw frame (IMU, cylinder feedback, load cells)."""
        rng, dr, n = self.np_random, self._dr, self._noise
        n[0:2] = rng.normal(0.0, dr.attitude_noise_rad, 2)
        n[2:4] = rng.normal(0.0, dr.rate_noise_rad_s, 2)
        n[hotpath.RAW_LENGTH : hotpath.RAW_LENGTH + 4] = rng.normal(0.0, dr.length_noise_m, 4)
        n[hotpath.RAW_FORCE : hotpath.RAW_FORCE + 4] = rng.normal(0.0, dr.force_noise_n, 4)

    @property
    def _yaw(self) -> float:
        """The IMU's yaw (rad) at the last step."""
        return float(self._out[2])

    def _preview(self) -> np.ndarray:
        """Terrain preview: the ground height at ``preview_distances_m`` ahead of each wheel along the body's
        heading, relative to the ground under it (m), wheel-major (rf's distances first). It reads the terrain as a
        map would: through :class:`PreviewError` when one is set (a shifted map, noisy heights)."""
        W = self.data.site_xpos[self.index.wheel_sites]
        c, s = math.cos(self._yaw), math.sin(self._yaw)
        ahead = self.preview_distances_m
        err = self._preview_error
        along = err.offset_along_m if err is not None else 0.0
        across = err.offset_across_m if err is not None else 0.0
        bx = W[:, 0:1] + c * along - s * across
        by = W[:, 1:2] + s * along + c * across
        here = self.ground_height(bx[:, 0], by[:, 0])[:, None]
        out = (self.ground_height(bx + c * ahead, by + s * ahead) - here).ravel()
        if err is not None and err.height_sd_m > 0:
            out = out + self.np_random.normal(0.0, err.height_sd_m, out.shape)
        return out

    @property
    def max_episode_s(self) -> float | None:
        """The episode's time limit (s), or None for none."""
        return self._max_episode_s

    def _truncated(self) -> bool:
        return self._max_episode_s is not None and self.data.time >= self._max_episode_s - 1e-9

    def _info(self, out: np.ndarray, reason: str = "", with_reward: bool = True) -> dict[str, Any]:
        """The step's info from the kernel outputs ``out``: the arrays are views of this step's own array."""
        info: dict[str, Any] = {
            # G fed with the sensed lengths and arm angles and the wheel centres in the world (eq. 20)
            "attitude_model": out[hotpath.OUT_ATTITUDE_MODEL],
            "true_attitude": out[hotpath.OUT_TRUE_ATTITUDE],
            "wheel_force": out[hotpath.OUT_WHEEL_FORCE],
            "virtual_leg": out[hotpath.OUT_VIRTUAL_LEG],
            "airborne_time": out[hotpath.OUT_AIRBORNE],
            "com_height": float(out[hotpath.OUT_COM_HEIGHT]),
            "distance": self._distance,
            "x_position": float(self._qpos[0]),
            "time": float(self.data.time),
            "termination": reason,
            # MuJoCo warnings raised in this process so far (each also a Python MujocoWarning and a log record)
            "mujoco_warnings": warning_count(),
        }
        terms = out[hotpath.OUT_REWARD_TERMS].tolist() if with_reward else [0.0] * len(_REWARD_KEYS)
        info.update(zip(_REWARD_KEYS, terms))
        info["reward_termination"] = 0.0
        return info

    def _get_reset_info(self) -> dict[str, Any]:
        return self._info(self._out, with_reward=False)


_REWARD_KEYS = tuple(f"reward_{k}" for k in hotpath.REWARD_TERMS)

__all__ = ["WheelLegBaseEnv", "DomainRandomization", "PreviewError", "DEFAULT_PREVIEW_DISTANCES_M"]
