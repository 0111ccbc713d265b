"""``WheelLeg-Course-v0``: drive a course at the paper's 2 km/h while the agent levels the body."""

from __future__ import annotations

from typing import Any

import numpy as np

from wheelleg_env import hotpath
from wheelleg_env.envs import base
from wheelleg_env.envs.base import WheelLegBaseEnv
from wheelleg_env.envs.checks import Flag, Real, check_arguments

#: What each argument may be: the base env's and these (checked at construction).
ARGUMENTS = {**base.ARGUMENTS, "speed_kmh": Real(0.0, 10.0, lo_open=True, unit="km/h"), "random_start": Flag()}
from wheelleg_env.geometry import LEG_SIGN_X
from wheelleg_env.terrain.fields import TRAIN_SEEDS_BELOW  # re-exported: wheelleg.eval.scenarios reads it here
from wheelleg_env.terrain import FILE_SUFFIXES, TERRAIN_ALIASES, TERRAIN_NAMES, terrain_names_text


#: Terrains drawn afresh at every reset, and what each draws (uniformly).
DRAWN_TERRAINS: dict[str, str] = {
    "mix": "paper, paper-diagonal, or hills with a seed < 1000",
    "mix-fields": "paper, paper-diagonal, hills or a field-suite field, seeds < 1000",
    "field-suite": "a field-suite family with a seed < 1000",
}


class WheelLegCourseEnv(WheelLegBaseEnv):
    """
    ## Description
    The four-wheel-legged robot of ZHANG Qing et al. (2024) drives a course at 2 km/h (section 3.3). A built-in
    driver holds speed and heading with the four wheel drives and the steering; the agent commands the four
    electric cylinders and must keep the body level, its wheels on the ground and its centre of mass low.

    ## Action Space
    `Box(-1, 1, (4,), float32)`: cylinder speed commands, normalised to the speed limit.

    | Num | Action                               | Min | Max | Type (Unit)                          |
    |-----|--------------------------------------|-----|-----|--------------------------------------|
    | 0   | right-front cylinder speed           | -1  | 1   | fraction of the limit (30 mm/s)      |
    | 1   | left-front cylinder speed            | -1  | 1   | fraction of the limit                |
    | 2   | left-rear cylinder speed             | -1  | 1   | fraction of the limit                |
    | 3   | right-rear cylinder speed            | -1  | 1   | fraction of the limit                |

    The cylinder servo integrates the speed and clamps its set-point to the stroke (422-572 mm), so no command
    drives a cylinder past a stroke end.

    ## Observation Space
    `Box(-inf, inf, (30,), float32)` (30 + 4 n with `terrain_preview=True` and n preview distances, 42 by
    default); `env.unwrapped.observation_structure` gives the sizes by name and `env.unwrapped.robot.layout` the
    slices. The first 30 values are the robot's (what the CAN bus carries, unchanged by the preview).

    | Num   | Observation                     | Type (Unit) | Source                                      |
    |-------|---------------------------------|-------------|---------------------------------------------|
    | 0     | roll                            | angle (rad) | IMU, Z-Y-X Euler, positive = left side up   |
    | 1     | pitch                           | angle (rad) | IMU, positive = nose down                   |
    | 2     | roll rate                       | (rad/s)     | IMU gyro, Euler-angle rate                  |
    | 3     | pitch rate                      | (rad/s)     | IMU gyro, Euler-angle rate                  |
    | 4-7   | cylinder lengths rf, lf, lr, rr | length (m)  | cylinder feedback                           |
    | 8-11  | cylinder speeds                 | (m/s)       | cylinder feedback                           |
    | 12-15 | arm angles                      | angle (rad) | arm angle sensors                           |
    | 16-19 | wheel ground loads              | force (N)   | load cells along the fork: compression >= 0 |
    | 20-23 | virtual-leg flags               | 0 or 1      | airborne longer than the time limit         |
    | 24-27 | airborne times                  | time (s)    | since the load fell below the threshold     |
    | 28    | centre-of-mass height           | length (m)  | attitude model, above the contact plane     |
    | 29    | forward speed                   | (m/s)       | body velocity                               |
    | 30-(29+4n) | terrain preview (opt-in)   | length (m)  | ground height at each of the n distances of `terrain_preview_distances_m` ahead of each wheel along the heading, relative to the ground under it; wheel-major (rf's n first, then lf, lr, rr); read through `preview_error` |

    ## Rewards
    `reward = level + tilt + virtual_leg + com_height + action_rate`, each in `info["reward_<term>"]`
    (`wheelleg_env.envs.base.reward_terms` computes them readably; the compiled step, `hotpath.reward`, is
    held to it):
    - *level*: `level_weight * exp(-(roll^2 + pitch^2) / level_scale^2)`, in (0, 1] per step.
    - *tilt*: `-tilt_weight * sqrt(roll^2 + pitch^2)` in degrees (a gradient far from level).
    - *virtual_leg*: `-virtual_leg_weight * (number of virtual legs)`.
    - *com_height*: `-com_height_weight * max(0, com_height - com_height_danger_m) / com_height_scale_m`.
    - *action_rate*: `-action_rate_weight * |a_t - a_{t-1}|^2`.

    `termination_penalty` (0 by default) is a training-only shaping: it is subtracted on the step that
    terminates (tip-over, body strike), in `info["reward_termination"]` (0 on every other step). Without it a
    return whose steps are mostly negative (tilted for seconds on a course) rewards ending the episode early
    (`docs/rl-design.md`, section 10).

    ## Starting State
    On the run-in of the course, cylinders at the nominal 472 mm, settled for `settle_s` with wheels braked.

    ## Episode End
    - Truncation: the body passes the course end (`terrain.end_x_m`), or `max_episode_s` (default: the course
      length at 2 km/h, x1.5).
    - Termination: tip-over (|roll| or |pitch| > 45 deg) or the body box touching the ground.

    ## Arguments
    | Parameter                  | Type          | Default   | Description                                          |
    |----------------------------|---------------|-----------|------------------------------------------------------|
    | `terrain`                  | str/array/obj | `"paper"` | `paper`, `paper-diagonal`, `hills`, `flat`, `slope`, `field`, `mix`, `mix-fields`, `field-suite`, a height file, a numpy heightfield or a `Terrain` |
    | `terrain_kwargs`           | dict          | `None`    | passed to the terrain builder (e.g. `{"seed": 3}`, `{"cell_size_m": 0.1}`) |
    | `speed_kmh`                | float         | `2.0`     | driving speed (km/h)                                 |
    | `cylinder_speed_limit_mm_s`| float         | `30.0`    | cylinder speed limit (mm/s)                          |
    | `airborne_force_fraction`  | float         | `0.1`     | airborne below this fraction of the static wheel load (873 N) |
    | `airborne_time_limit_s`    | float         | `0.2`     | airborne longer than this (s) = virtual leg          |
    | `com_height_danger_m`      | float         | `0.75`    | CoM height danger limit (m)                          |
    | `level_weight`, `level_scale_deg`, `tilt_weight`, `virtual_leg_weight`, `com_height_weight`, `action_rate_weight` | float | 1, 1, 0.1, 0.5, 1, 0.05 | reward weights |
    | `com_height_scale_m`       | float         | `0.1`     | CoM height excess (m) that costs `com_height_weight` |
    | `termination_penalty`      | float         | `0.0`     | subtracted from the reward on the step that terminates (training-only shaping) |
    | `terrain_preview`          | bool          | `False`   | terrain preview (a map of the ground ahead) in the observation |
    | `terrain_preview_distances_m` | sequence of float | `(0.25, 0.5, 1.0)` | where the preview samples, m ahead of each wheel (negative = behind); 1-200 values within +-10 m; `mpc` and `policies/ppo-dagger-mpc-preview` use -0.2 to 2.0 m every 0.05 m |
    | `preview_error`            | PreviewError/dict | `None` | the map's error: `height_sd_m` (gaussian per sample and step), `offset_along_m`, `offset_across_m` (map shifted along / across the heading) |
    | `domain_randomization`     | bool/obj      | `False`   | mass, CoM, friction, sensor noise, delay, cylinder lag |
    | `realism`                  | str/obj       | `None`    | the robot as built: `"ideal"` (the same as `None`), `"prototype"`, a preset file (.yml) or a `Realism`; every non-ideality below |
    | `max_episode_s`            | float         | course    | time limit (s)                                       |
    | `random_start`             | bool          | `False`   | start at a random x along the course (training)      |

    Every argument is checked at construction by type and range (the table:
    `wheelleg_env.envs.course_v0.ARGUMENTS`); a bad one raises `EnvArgumentError` (a `ValueError`)
    naming the argument, its value and what is allowed. `reset()` takes no options here.

    The robot as built (`realism`, `wheelleg_env.realism`): each non-ideality with its unit in its name, its
    nominal value, the range it is drawn from at every reset when the preset randomises (each from a stream of
    its own, seeded by the reset) and its source. The `prototype` preset's:

    | parameter | prototype (range) | what |
    |---|---|---|
    | `cylinder_delay_s` | 0.02 (0-0.04) | dead time of a cylinder command (whole control periods) |
    | `cylinder_lag_s` | 0.03 (0-0.06) | first-order lag of the cylinder speed |
    | `cylinder_backlash_m` | 0.0003 (0-0.0006) | play between screw and rod: a reversal moves the rod once it is taken up |
    | `cylinder_deadband_m_s` | 0.0005 (0-0.001) | commands slower than this do not move the cylinder |
    | `cylinder_quantum_m` | 1.25e-5 | the rod's set-point and the length feedback move in these steps |
    | `cylinder_droop_ratio` | 0.3 (0.1-0.5) | speed lost at the force limit, linear in the load pushed against |
    | `cylinder_friction_n` | 100 (0-200) | force the motor spends before it moves the load |
    | `imu_bias_rad` | 1.7 deg (each axis uniform in +-1.7 deg) | attitude sensor bias per episode (unseen by the sensor; fitted to Table 3) |
    | `imu_noise_rad`, `gyro_noise_rad_s` | 0.1 deg, 0.5 deg/s | white noise of attitude and rates |
    | `imu_drift_rad`, `imu_drift_tau_s` | 0.05 deg, 10 s | slow drift (Gauss-Markov) |
    | `sensor_latency_s` | 0.02 (0-0.04) | the observation's age |
    | `length_noise_m`, `force_noise_n` | 0.5 mm, 20 N | cylinder length and load cell noise |
    | `soil_sinkage_m`, `soil_damping_ratio` | 5 mm (2-10), 1.0 | static sinkage of a loaded wheel (a sprung slide under each wheel) |
    | `tyre_friction_ratio`, `rolling_resistance_ratio` | 0.8 (0.6-1.1), 0.05 | tyre friction; rolling loss torque per load and radius |
    | `mass_scale_ratio`, `com_offset_m` | 1.0 (0.85-1.15), +-0.08 m | body mass; centre-of-mass offset in x and y |

    The `ideal` preset (the default) runs the env's own code path, bit for bit as without one.

    Wheel loads (16-19) are what a load cell along each fork would read: the tyre's contact force projected on
    the fork's axis, compression only (never negative; a contact force pulling along the fork, e.g. friction on
    a pothole's rim, reads 0).

    MuJoCo's warnings (e.g. a non-finite state) become Python `wheelleg_env.envs.mujoco_log.MujocoWarning`s and
    records of the `wheelleg_env.mujoco` logger, counted in `info["mujoco_warnings"]`; no `MUJOCO_LOG.TXT` is
    written.

    `terrain="mix"` draws, at every reset, one of `paper`, `paper-diagonal` or `hills` with a seed below 1000
    (for training; evaluation's `hills` scenario uses seeds from 1000 up); `"field-suite"` draws a field of the
    field suite (`wheelleg_env.terrain.fields`: terraces, furrows, ditch-curb, potholes, cross-slope) with a seed
    below 1000; `"mix-fields"` draws one of the four kinds. `terrain="hills"` without a seed in `terrain_kwargs`
    takes the reset's seed (`reset(seed=7)` drives `hills(seed=7)`; an unseeded reset draws one below 1000).
    A path to a height file (`.npy`, `.npz`, `.csv`, GeoTIFF; `terrain_kwargs` as `Terrain.from_file`) or a
    2-D array (`terrain_kwargs={"cell_size_m": M}`, centred across the driving line) is a user's field.

    ## Version History
    - v0: initial release; the preview's distances and error model were added later as arguments whose defaults
      keep the original 12-value preview; `termination_penalty` (default 0: the reward as before) later still.
    """

    def __init__(
        self,
        terrain: Any = "paper",
        speed_kmh: float = 2.0,
        max_episode_s: float | None = None,
        random_start: bool = False,
        **kwargs: Any,
    ):
        check_arguments(ARGUMENTS, {"speed_kmh": speed_kmh, "max_episode_s": max_episode_s, "random_start": random_start})
        self.speed_m_s = speed_kmh / 3.6
        self._random_start = bool(random_start)
        # terrains drawn at every reset: the training mixes, the field suite, and hills without a seed
        self._draw: str | None = None
        self._draw_kwargs: dict[str, Any] = {}
        self._reset_seed: int | None = None
        self._field_choice: tuple[str, int] | None = None
        key = terrain.strip().lower() if isinstance(terrain, str) else None
        if (key is not None and key not in DRAWN_TERRAINS and key.replace("_", "-") not in TERRAIN_ALIASES
                and key.replace("_", "-") not in TERRAIN_NAMES and not key.endswith(FILE_SUFFIXES)):
            raise ValueError(f"unknown terrain {terrain!r}; allowed: {terrain_names_text(DRAWN_TERRAINS)}")
        if key in DRAWN_TERRAINS:
            if kwargs.get("terrain_kwargs"):  # (checked before the initial terrain's own are set below)
                raise ValueError(f"terrain={terrain!r} takes no terrain_kwargs (it draws {DRAWN_TERRAINS[key]})")
            self._draw, terrain = key, "paper"
            if key == "field-suite":  # every field of the suite has the same course length
                terrain = "field"
                kwargs["terrain_kwargs"] = {"family": "terraces", "seed": 0}
        elif key == "hills" and "seed" not in (kwargs.get("terrain_kwargs") or {}):
            # bare hills: the seed comes from reset(seed=...) (or, unseeded, a draw below 1000: training's range)
            self._draw, self._draw_kwargs = "hills", dict(kwargs.get("terrain_kwargs") or {})
            kwargs["terrain_kwargs"] = {**self._draw_kwargs, "seed": 0}
        super().__init__(terrain=terrain, max_episode_s=max_episode_s, **kwargs)
        self._drawn_key: Any = {"hills": ("hills", 0), "field-suite": ("field", "terraces", 0)}.get(self._draw or "")
        self._fixed_max_episode_s = max_episode_s
        self._set_course_limits()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Gymnasium's reset. With ``terrain="field-suite"``, ``options={"family": F, "field_seed": N}`` drives that
        field of the suite (``eval``'s ``field-suite`` scenario does); otherwise no options are taken."""
        options = dict(options or {})
        self._field_choice = None
        if options:
            if self._draw != "field-suite" or set(options) != {"family", "field_seed"}:
                raise ValueError(
                    f"unknown reset option(s) {sorted(options)}; allowed: none, or family and field_seed with "
                    f"terrain='field-suite'"
                )
            self._field_choice = (str(options["family"]), int(options["field_seed"]))
        self._reset_seed = seed
        return super().reset(seed=seed)

    def _set_course_limits(self) -> None:
        t = self.terrain
        self.start_x_m = t.start_x_m if t is not None else 0.0
        self.end_x_m = t.end_x_m if t is not None else 50.0
        if self._fixed_max_episode_s is None:
            self._max_episode_s = 1.5 * (self.end_x_m - self.start_x_m) / self.speed_m_s

    def _draw_terrain(self) -> None:
        """A drawn terrain (see :data:`DRAWN_TERRAINS`): a training mix drawn per episode with seeds < 1000
        (evaluation uses seeds >= 1000, so a policy is scored on fields it never saw), or bare ``hills`` whose
        seed is the reset seed."""
        from wheelleg_env.terrain import FIELD_FAMILIES, make_terrain

        rng = self.np_random
        if self._draw == "hills":
            seed = self._reset_seed if self._reset_seed is not None else int(rng.integers(TRAIN_SEEDS_BELOW))
            key: Any = ("hills", int(seed))
            if key == self._drawn_key:
                return
            terrain = make_terrain("hills", seed=int(seed), **self._draw_kwargs)
        elif self._field_choice is not None:  # a chosen field of the suite (reset options)
            key = ("field", *self._field_choice)
            if key == self._drawn_key:
                return
            terrain = make_terrain("field", family=key[1], seed=key[2])
        else:
            kinds = {"mix": 3, "mix-fields": 4}.get(self._draw)
            choice = int(rng.integers(kinds)) if kinds else 3  # the same draws as ever for "mix"
            if choice < 2:
                key = (("paper",), ("paper-diagonal",))[choice]
                terrain = make_terrain(key[0])
            elif choice == 2:
                key = ("hills", int(rng.integers(TRAIN_SEEDS_BELOW)))
                terrain = make_terrain("hills", seed=key[1])
            else:
                family = FIELD_FAMILIES[int(rng.integers(len(FIELD_FAMILIES)))]
                key = ("field", family, int(rng.integers(TRAIN_SEEDS_BELOW)))
                terrain = make_terrain("field", family=family, seed=key[2])
        self._drawn_key = key
        self.set_terrain(terrain)
        self._set_course_limits()

    def _place_for_episode(self) -> None:
        if self._draw is not None:
            self._draw_terrain()
        x = self.start_x_m
        if self._random_start:
            x = float(self.np_random.uniform(self.start_x_m, max(self.start_x_m, self.end_x_m - 10.0)))
        self.place_robot(np.full(4, self.geometry.cylinder_nominal_m), x_m=x)

    def _drive(self) -> None:
        """Speed and heading hold: wheel speed servo with speed feedback, four-wheel steering on yaw and y."""
        out = self._out  # the sensed forward speed and the IMU's yaw at the last step
        hotpath.course_drive(
            self._ctrl_wheel, self._ctrl_steer, self._ctrl_swing, LEG_SIGN_X, out[hotpath.OUT_FORWARD_SPEED], out[2],
            self._qpos[1], self.speed_m_s, self.geometry.wheel_radius_m,
        )  # fmt: skip

    def _truncated(self) -> bool:
        return float(self.data.qpos[0]) >= self.end_x_m or super()._truncated()
