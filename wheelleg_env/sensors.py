"""Sensing: what the robot measures, the virtual-leg detector, and the one code path to the observation.

The robot senses (paper Fig. 16): the IMU's attitude and rates, each cylinder's length and speed, each arm's
angle sensor, and the four wheel loads. :class:`SensorFrame` holds those raw readings in SI units, whether
they come from MuJoCo (:func:`read_mujoco`) or from decoded CAN frames (``wheelleg_env.deploy``).
:class:`ObservationBuilder` turns a stream of frames into the observation vector, adding the derived signals
(virtual-leg flags and airborne times, centre-of-mass height), so a policy sees in deployment exactly what it
saw in training.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from wheelleg_env import kinematics
from wheelleg_env.geometry import GEOMETRY, GRAVITY_M_S2, RobotGeometry

#: The observation, in order: (name, size, unit, description). ``observation_structure`` is built from it.
OBSERVATION_FIELDS: tuple[tuple[str, int, str, str], ...] = (
    ("roll", 1, "rad", "IMU roll (Z-Y-X Euler), positive = left side up"),
    ("pitch", 1, "rad", "IMU pitch (Z-Y-X Euler), positive = nose down"),
    ("roll_rate", 1, "rad/s", "roll rate (Euler-angle rate from the IMU gyro)"),
    ("pitch_rate", 1, "rad/s", "pitch rate (Euler-angle rate from the IMU gyro)"),
    ("cylinder_length", 4, "m", "cylinder lengths L_i (422-572 mm stroke), legs rf, lf, lr, rr"),
    ("cylinder_speed", 4, "m/s", "cylinder extension speeds"),
    ("arm_angle", 4, "rad", "swing-arm angles theta_i (arm angle sensors)"),
    ("wheel_force", 4, "N", "wheel ground loads along the fork (contact sensors)"),
    ("virtual_leg", 4, "-", "1 where the wheel has been airborne longer than the time limit"),
    ("airborne_time", 4, "s", "time since the wheel's load fell below the threshold (0 on the ground)"),
    ("com_height", 1, "m", "centre-of-mass height above the wheels' contact plane (attitude model)"),
    ("forward_speed", 1, "m/s", "body forward speed"),
)


@dataclass(frozen=True)
class ObservationLayout:
    """Named slices into the observation vector (read-outs by name, never by index)."""

    slices: dict[str, slice]
    size: int

    @classmethod
    def default(cls) -> "ObservationLayout":
        slices, start = {}, 0
        for name, n, _, _ in OBSERVATION_FIELDS:
            slices[name] = slice(start, start + n)
            start += n
        return cls(slices=slices, size=start)

    def get(self, obs: np.ndarray, name: str) -> np.ndarray:
        """The named field of an observation (or of a batch, on the last axis)."""
        try:
            return np.asarray(obs)[..., self.slices[name]]
        except KeyError:
            raise KeyError(f"unknown observation field {name!r}; fields: {list(self.slices)}") from None

    def structure(self) -> dict[str, int]:
        """Gymnasium's ``observation_structure``: field name -> size."""
        return {name: s.stop - s.start for name, s in self.slices.items()}


OBS_LAYOUT = ObservationLayout.default()


@dataclass
class SensorFrame:
    """One sample of everything the robot senses, SI units, legs in rf, lf, lr, rr order."""

    roll_rad: float
    pitch_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    cylinder_length_m: np.ndarray
    cylinder_speed_m_s: np.ndarray
    arm_angle_rad: np.ndarray
    wheel_force_n: np.ndarray
    forward_speed_m_s: float
    time_s: float = 0.0


@dataclass
class VirtualLegDetector:
    """The paper's virtual-leg rule (section 3.1): load below a threshold = airborne; airborne longer than a
    time limit = virtual leg. Stateful; call :meth:`update` once per control period."""

    force_threshold_n: float
    time_limit_s: float
    airborne_time_s: np.ndarray = field(default_factory=lambda: np.zeros(4))

    def reset(self) -> None:
        self.airborne_time_s = np.zeros(4)

    def update(self, wheel_force_n: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance by ``dt_s``; returns (virtual-leg flags as 0/1 floats, airborne times in s)."""
        airborne = np.asarray(wheel_force_n) < self.force_threshold_n
        self.airborne_time_s = np.where(airborne, self.airborne_time_s + dt_s, 0.0)
        flags = (self.airborne_time_s > self.time_limit_s).astype(float)
        return flags, self.airborne_time_s.copy()


def static_wheel_load_n(geometry: RobotGeometry = GEOMETRY) -> float:
    """A quarter of the full-load weight: the wheel load standing level on flat ground (N)."""
    return geometry.total_mass_kg * GRAVITY_M_S2 / 4.0


def body_wheel_centres_m(frame: SensorFrame, geometry: RobotGeometry = GEOMETRY) -> np.ndarray:
    """Body-frame wheel centres (4, 3) from the sensed lengths and arm angles (eqs. 5-6).

    Readings are clipped into the stroke and arm range first: a sensor at an end stop reads the end stop.
    """
    # np.minimum/np.maximum: the same clip at a fraction of np.clip's call overhead (this runs every step)
    L = np.minimum(np.maximum(frame.cylinder_length_m, geometry.cylinder_min_m), geometry.cylinder_max_m)
    th = np.minimum(np.maximum(frame.arm_angle_rad, -geometry.arm_range_rad), geometry.arm_range_rad)
    return kinematics.wheel_centres_body(L, th, geometry, check=False)


def com_height_m(
    frame: SensorFrame, geometry: RobotGeometry = GEOMETRY, wheel_centres_m: np.ndarray | None = None
) -> float:
    """Centre-of-mass height above the wheels' contact plane, from the attitude model and the IMU.

    The body origin is taken as the centre of mass (the legs are light and symmetric); the contact plane sits
    one wheel radius below the mean wheel-centre height in the gravity-aligned frame.
    """
    w = body_wheel_centres_m(frame, geometry) if wheel_centres_m is None else wheel_centres_m
    h = kinematics.heights_level_frame(w, frame.roll_rad, frame.pitch_rad)
    return float(geometry.wheel_radius_m - h.sum() / 4.0)


class ObservationBuilder:
    """The one code path from :class:`SensorFrame` to the observation vector (env and CAN runner alike)."""

    def __init__(
        self,
        geometry: RobotGeometry = GEOMETRY,
        force_threshold_n: float | None = None,
        airborne_time_limit_s: float = 0.2,
        layout: ObservationLayout = OBS_LAYOUT,
    ):
        self.geometry = geometry
        self.layout = layout
        threshold = 0.1 * static_wheel_load_n(geometry) if force_threshold_n is None else force_threshold_n
        self.detector = VirtualLegDetector(threshold, airborne_time_limit_s)
        self._obs = np.zeros(layout.size, dtype=np.float64)
        s = layout.slices
        self._s = [s[name] for name, _, _, _ in OBSERVATION_FIELDS]
        self.last_virtual_leg = np.zeros(4)
        self.last_airborne_time_s = np.zeros(4)
        self.last_com_height_m = 0.0
        self.last_wheel_centres_m = np.zeros((4, 3))

    def reset(self) -> None:
        self.detector.reset()

    def __call__(self, frame: SensorFrame, dt_s: float) -> np.ndarray:
        """Observation for this frame (advances the virtual-leg detector by ``dt_s``)."""
        flags, airborne = self.detector.update(frame.wheel_force_n, dt_s)
        self.last_wheel_centres_m = body_wheel_centres_m(frame, self.geometry)
        com = com_height_m(frame, self.geometry, self.last_wheel_centres_m)
        self.last_virtual_leg, self.last_airborne_time_s, self.last_com_height_m = flags, airborne, com
        o, s = self._obs, self._s
        o[s[0]] = frame.roll_rad
        o[s[1]] = frame.pitch_rad
        o[s[2]] = frame.roll_rate_rad_s
        o[s[3]] = frame.pitch_rate_rad_s
        o[s[4]] = frame.cylinder_length_m
        o[s[5]] = frame.cylinder_speed_m_s
        o[s[6]] = frame.arm_angle_rad
        o[s[7]] = frame.wheel_force_n
        o[s[8]] = flags
        o[s[9]] = airborne
        o[s[10]] = com
        o[s[11]] = frame.forward_speed_m_s
        return o.astype(np.float32)


# --------------------------------------------------------------------------------------------------
# MuJoCo read-out
# --------------------------------------------------------------------------------------------------
def quat_to_euler_zyx(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a unit quaternion, Z-Y-X convention (as :func:`kinematics.euler_zyx`)."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def euler_rates(roll: float, pitch: float, p: float, q: float, r: float) -> tuple[float, float]:
    """Roll and pitch Euler-angle rates from body angular rates (p, q, r)."""
    sr, cr = math.sin(roll), math.cos(roll)
    tp = math.tan(max(-1.5, min(1.5, pitch)))
    return p + (q * sr + r * cr) * tp, q * cr - r * sr


def read_mujoco(data, index, body_z_axis: np.ndarray | None = None) -> SensorFrame:
    """A :class:`SensorFrame` from MuJoCo's sensors (``index`` is a :class:`wheelleg_env.model.RobotIndex`)."""
    sd = data.sensordata
    qw, qx, qy, qz = sd[index.imu_quat]
    roll, pitch, _ = quat_to_euler_zyx(qw, qx, qy, qz)
    p, q, r = sd[index.imu_gyro]
    roll_rate, pitch_rate = euler_rates(roll, pitch, p, q, r)
    if body_z_axis is None:
        body_z_axis = data.xmat[index.base_body].reshape(3, 3)[:, 2]
    # load cell along the fork (body z): the contact sensor reports the force on the tyre in the world frame
    forces = sd[index.wheel_force_idx] @ body_z_axis
    return SensorFrame(
        roll_rad=roll,
        pitch_rad=pitch,
        roll_rate_rad_s=roll_rate,
        pitch_rate_rad_s=pitch_rate,
        cylinder_length_m=sd[index.cyl_len_idx].copy(),
        cylinder_speed_m_s=sd[index.cyl_vel_idx].copy(),
        arm_angle_rad=sd[index.swing_idx].copy(),
        wheel_force_n=-forces,
        forward_speed_m_s=float(sd[index.base_vel.start]),
        time_s=float(data.time),
    )
