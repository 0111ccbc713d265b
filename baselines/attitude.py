"""Where a scripted controller's attitude comes from: the attitude sensor as it reads, the attitude model from the
legs, or the sensor calibrated against the legs and filtered with the gyro, as a practitioner would field it.

Every scripted controller takes ``attitude_source`` (:func:`wheelleg.baselines.make_controller`, ``--param
attitude_source='calibrated'``); the estimate replaces the roll and pitch of the observation the controller
reads (the rest of the observation is untouched):

``imu`` (the default: the controller as it always was)
    the attitude sensor's roll and pitch as they arrive: with the robot as built, its bias (a degree or two on
    the prototype), noise, drift and latency go straight into the levelling.
``legs``
    the attitude model from the four cylinder lengths and arm angles with the wheels on one level plane
    (:func:`wheelleg_env.kinematics.attitude_on_level_ground`): a second estimate, independent of the sensor,
    that its bias never reaches; exact on level ground (in-situ levelling), but on a slope it reads the body
    against the ground, not against gravity.
``calibrated``
    the sensor with its bias measured and removed, and its noise filtered: at an episode's start (the robot on
    level ground) the estimate is the legs' model until :data:`CALIBRATION_S` of steady samples have been seen: samples where the legs' model,
    smoothed over :data:`STEADY_TAU_S`, moves slower than :data:`STEADY_RATE_RAD_S` (so that the sensor's
    latency, tens of milliseconds, does not read as bias, and the cylinders' noise does not stop the
    calibration). The bias is the mean of sensor minus model over those samples. From then on a
    complementary filter
    blends the gyro's rates (high frequencies, integrated) with the bias-corrected sensor angle (low
    frequencies, time constant :data:`FILTER_TAU_S`). What remains is the drift that builds up after the
    calibration and the sensor's latency.

The lengths are read clipped to the stroke, as the controllers read them.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from wheelleg_env import kinematics
from wheelleg_env.robot import RobotSpec

AttitudeSource = Literal["imu", "legs", "calibrated"]
#: The values ``attitude_source`` takes.
ATTITUDE_SOURCES: tuple[str, ...] = ("imu", "legs", "calibrated")
#: The calibration's length (s of steady samples) at an episode's start, on level ground.
CALIBRATION_S = 1.0
#: The smoothing (s) of the legs' model whose rate tells a steady sample (the length sensors' noise averaged).
STEADY_TAU_S = 0.25
#: A sample is steady when the smoothed legs' model moves slower than this (rad/s): x 40 ms of latency, 0.04 deg.
STEADY_RATE_RAD_S = float(np.radians(1.0))
#: The complementary filter's time constant (s): below 1 / (2 pi tau) the corrected sensor angle, above it the
#: integrated gyro.
FILTER_TAU_S = 0.5


def check_source(source: object) -> str:
    """``source`` if it is one of :data:`ATTITUDE_SOURCES`, else ValueError naming them."""
    if not isinstance(source, str) or source not in ATTITUDE_SOURCES:
        raise ValueError(f"unknown attitude_source {source!r}; allowed: {list(ATTITUDE_SOURCES)}")
    return source


class AttitudeEstimate:
    """The estimate of one controller (its own state: one per controller copy, reset with it)."""

    def __init__(self, source: str, robot: RobotSpec) -> None:
        self.source = check_source(source)
        self.robot = robot
        layout = robot.layout
        s = layout.slices
        self._roll, self._pitch = s["roll"].start, s["pitch"].start
        self._roll_rate, self._pitch_rate = s["roll_rate"].start, s["pitch_rate"].start
        self._len, self._arm = s["cylinder_length"], s["arm_angle"]
        g = robot.geometry
        self._lo, self._hi = float(g.cylinder_min_m), float(g.cylinder_max_m)
        self.dt_s = float(robot.control_period_s)
        self._cal_steps = max(1, int(round(CALIBRATION_S / self.dt_s)))
        self._alpha = FILTER_TAU_S / (FILTER_TAU_S + self.dt_s)
        self.reset()

    def reset(self) -> None:
        """Start a new episode: calibrate again."""
        self._step = 0
        self._offsets: list[np.ndarray] = []
        self._smooth: np.ndarray | None = None  # the legs' model, smoothed
        self._smooth_then: list[np.ndarray] = []  # its last STEADY_TAU_S of values
        #: the sensor's bias (roll, pitch; rad) measured by the calibration, None before it ends
        self.bias_rad: np.ndarray | None = None
        self._est = np.zeros(2)

    def _legs(self, obs: np.ndarray) -> np.ndarray:
        length = np.clip(obs[self._len], self._lo, self._hi)
        return np.array(kinematics.attitude_on_level_ground(length, obs[self._arm], self.robot.geometry))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The observation with roll and pitch replaced by the estimate (``obs`` itself for ``imu``)."""
        if self.source == "imu":
            return obs
        sensed = np.array([obs[self._roll], obs[self._pitch]], dtype=float)
        if self.source == "legs":
            est = self._legs(obs)
        elif self.bias_rad is None:
            est = self._legs(obs)
            a = STEADY_TAU_S / (STEADY_TAU_S + self.dt_s)
            self._smooth = est if self._smooth is None else a * self._smooth + (1.0 - a) * est
            window = max(1, int(round(STEADY_TAU_S / self.dt_s)))
            self._smooth_then = (self._smooth_then + [self._smooth])[-(window + 1):]
            rate = np.abs(self._smooth_then[-1] - self._smooth_then[0]) / (window * self.dt_s)
            if len(self._smooth_then) > window and rate.max() < STEADY_RATE_RAD_S:
                self._offsets.append(sensed - est)
                if len(self._offsets) == self._cal_steps:
                    self.bias_rad = np.mean(self._offsets, axis=0)
        else:
            rate = np.array([obs[self._roll_rate], obs[self._pitch_rate]], dtype=float)
            est = self._alpha * (self._est + rate * self.dt_s) + (1.0 - self._alpha) * (sensed - self.bias_rad)
        self._step += 1
        self._est = est
        out = np.array(obs, dtype=np.float64, copy=True)
        out[self._roll], out[self._pitch] = est
        return out
