"""Sensing: what the robot measures, the virtual-leg detector, and the one code path to the observation.

The robot senses (paper Fig. 16): the IMU's attitude and rates, each cylinder's length and speed, each arm's
angle sensor, and the four wheel loads. :class:`SensorFrame` holds those raw readings in SI units, whether
they come from MuJoCo (:func:`read_mujoco`) or from decoded CAN frames (``deploy``).
:class:`ObservationBuilder` turns a stream of frames into the observation vector, adding the derived signals
(virtual-leg flags and airborne times, centre-of-mass height), so a policy sees in deployment exactly what it
saw in training.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from wheelleg_env import hotpath, kinematics
from wheelleg_env.geometry import GEOMETRY, GRAVITY_M_S2, MIRROR_LEGS, RobotGeometry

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

#: The virtual-leg detector (section 3.1 gives the rule, not its values; these are ours): a wheel whose load is
#: below this fraction of the static wheel load is airborne; airborne longer than this time, a virtual leg.
AIRBORNE_FORCE_FRACTION = 0.1
AIRBORNE_TIME_LIMIT_S = 0.2
#: The centre-of-mass height danger limit (m) of the paper's CoM controller (section 3; the value is ours), which
#: the env's ``com_height`` reward term reads too.
COM_HEIGHT_DANGER_M = 0.75
#: The course env's privileged terrain preview: ground height this far ahead of each wheel (m), leg-major.
PREVIEW_AHEAD_M = (0.25, 0.5, 1.0)
PREVIEW_SIZE = 4 * len(PREVIEW_AHEAD_M)

#: Fields that change sign in the left-right mirror image; every 4-value field is per leg and is permuted.
_MIRROR_NEGATED = ("roll", "roll_rate")


def observation_block(size: int, layout: ObservationLayout = OBS_LAYOUT) -> int:
    """The size of one observation inside a policy input of ``size`` values: ``layout.size``, or
    ``layout.size + PREVIEW_SIZE`` with the terrain preview; the input is a whole multiple of it (the observation followed
    by its filtered copies, ``wheelleg.learned.history``)."""
    base = next((b for b in (layout.size, layout.size + PREVIEW_SIZE) if size >= b and size % b == 0), None)
    if base is None:
        raise ValueError(f"observation has {size} values; known are {layout.size} or "
                         f"{layout.size + PREVIEW_SIZE} (with the terrain preview), or whole multiples of them "
                         "(an observation followed by its filtered copies, wheelleg.learned.history)")
    return base


def mirror_map(size: int = OBS_LAYOUT.size, layout: ObservationLayout = OBS_LAYOUT,
               preview_size: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The left-right mirror of an observation as a signed permutation: ``mirrored = sign * obs[index]``.

    Roll and roll rate change sign; per-leg fields swap rf <-> lf and lr <-> rr; a terrain preview after the
    layout (``size = layout.size + PREVIEW_SIZE``: 4 legs x ``PREVIEW_AHEAD_M``, leg-major) is permuted by leg too. Returns
    ``(index (size,) int64, sign (size,) float64 of +-1)``, an involution (``index[index] == arange``). A whole
    multiple of either size is mirrored block by block (the observation followed by its filtered copies,
    ``wheelleg.learned.history``). Shared by :func:`mirror_observation` and the symmetric policy (``wheelleg.train.symmetric``).

    ``preview_size`` > 0 (4 x the preview's points): the input ends in one terrain preview of that many values,
    leg-major (a preview policy's input, ``wheelleg.learned.history``: the observation, its filtered copies, then the
    preview unfiltered), and what comes before it is a whole multiple of ``layout.size``."""
    if preview_size:
        if preview_size < 0 or preview_size % 4 or size - preview_size < layout.size \
                or (size - preview_size) % layout.size:
            raise ValueError(f"an input of {size} values cannot end in a terrain preview of {preview_size} values: "
                             f"the preview is 4 x its points, after a whole multiple of {layout.size} observations")
        index, sign = mirror_map(size - preview_size, layout)
        tail = np.arange(size - preview_size, size).reshape(4, preview_size // 4)
        return np.concatenate([index, tail[np.asarray(MIRROR_LEGS)].ravel()]), np.concatenate(
            [sign, np.ones(preview_size)])
    base = observation_block(size, layout)
    index, sign = np.arange(base), np.ones(base)
    legs = np.asarray(MIRROR_LEGS)
    for name, sl in layout.slices.items():
        if name in _MIRROR_NEGATED:
            sign[sl] = -1.0
        elif sl.stop - sl.start == 4:
            index[sl] = sl.start + legs
    if base > layout.size:
        tail = np.arange(layout.size, base).reshape(4, len(PREVIEW_AHEAD_M))
        index[layout.size :] = tail[legs].reshape(PREVIEW_SIZE)
    blocks = size // base  # each block (the observation, then each filtered copy) mirrors alike
    index = np.concatenate([index + k * base for k in range(blocks)])
    sign = np.tile(sign, blocks)
    return index, sign


def mirror_observation(obs: np.ndarray, layout: ObservationLayout = OBS_LAYOUT, preview_size: int = 0) -> np.ndarray:
    """The observation of the left-right mirrored state (batched on leading axes), by :func:`mirror_map`
    (``preview_size``: a trailing terrain preview, see there). With :func:`mirror_action`, this doubles an
    imitation dataset for free when the expert is mirror-equivariant (``exact`` is, to the last bit; see
    ``tests/test_train.py``)."""
    obs = np.asarray(obs)
    index, sign = mirror_map(obs.shape[-1], layout, preview_size)
    out = obs[..., index]
    return np.where(sign < 0, -out, out)


def mirror_action(action: np.ndarray) -> np.ndarray:
    """The cylinder commands of the left-right mirrored robot (legs rf <-> lf, lr <-> rr)."""
    return np.asarray(action)[..., list(MIRROR_LEGS)]


def antisymmetric_action(action: np.ndarray) -> np.ndarray:
    """The left-right antisymmetric part ``(u - M u) / 2`` of cylinder commands (..., 4): their roll and twist modes
    (``M`` = :func:`mirror_action`; the symmetric rest holds heave and pitch)."""
    u = np.asarray(action, dtype=np.float64)
    return 0.5 * (u - mirror_action(u))


#: The terrain preview's limits: at most this many distances per wheel, each within this many metres of it (the
#: env's ``terrain_preview_distances_m``, a policy's preview and a map's alike).
MAX_PREVIEW_POINTS = 200
MAX_PREVIEW_DISTANCE_M = 10.0


def same_preview(got: Any, want: Any) -> bool:
    """Whether the preview distances ``got`` (m; None for no preview) are ``want``'s, point for point: a preview is
    read by position, so one of the same length at other distances is another preview."""
    if got is None or want is None:
        return got is None and want is None
    a, b = np.ravel(np.asarray(got, dtype=float)), np.ravel(np.asarray(want, dtype=float))
    return a.size == b.size and bool(np.allclose(a, b))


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


def static_wheel_load_n(geometry: RobotGeometry = GEOMETRY) -> float:
    """A quarter of the full-load weight: the wheel load standing level on flat ground (N)."""
    return geometry.total_mass_kg * GRAVITY_M_S2 / 4.0


def body_wheel_centres_m(frame: SensorFrame, geometry: RobotGeometry = GEOMETRY) -> np.ndarray:
    """Body-frame wheel centres (4, 3) from the sensed lengths and arm angles (eqs. 5-6).

    Readings are clipped into the stroke and arm range first: a sensor at an end stop reads the end stop.
    This is the readable numpy form of what :func:`wheelleg_env.hotpath.observe` computes every step (the
    tests hold the two equal).
    """
    L = np.clip(frame.cylinder_length_m, geometry.cylinder_min_m, geometry.cylinder_max_m)
    th = np.clip(frame.arm_angle_rad, -geometry.arm_range_rad, geometry.arm_range_rad)
    return kinematics.wheel_centres_body(L, th, geometry, check=False)


def com_height_m(
    frame: SensorFrame, geometry: RobotGeometry = GEOMETRY, wheel_centres_m: np.ndarray | None = None
) -> float:
    """Centre-of-mass height above the wheels' contact plane, from the attitude model and the IMU.

    The body origin is taken as the centre of mass (the legs are light and symmetric); the contact plane sits
    one wheel radius below the mean wheel-centre height in the gravity-aligned frame. The numpy form of the
    value :func:`wheelleg_env.hotpath.observe` returns.
    """
    w = body_wheel_centres_m(frame, geometry) if wheel_centres_m is None else wheel_centres_m
    h = kinematics.heights_level_frame(w, frame.roll_rad, frame.pitch_rad)
    return float(geometry.wheel_radius_m - h.sum() / 4.0)


class ObservationBuilder:
    """The one code path from :class:`SensorFrame` to the observation vector (env and CAN runner alike).

    It adds the derived signals: the paper's virtual-leg rule (section 3.1: a wheel whose load is below the
    threshold is airborne; airborne longer than the time limit is a virtual leg), the airborne times and the
    centre-of-mass height. The arithmetic is :func:`wheelleg_env.hotpath.observe`, which the environments call
    too.
    """

    def __init__(
        self,
        geometry: RobotGeometry = GEOMETRY,
        force_threshold_n: float | None = None,
        airborne_time_limit_s: float = AIRBORNE_TIME_LIMIT_S,
        layout: ObservationLayout = OBS_LAYOUT,
    ):
        self.geometry = geometry
        self.layout = layout
        self.force_threshold_n = (
            AIRBORNE_FORCE_FRACTION * static_wheel_load_n(geometry) if force_threshold_n is None else force_threshold_n
        )
        self.airborne_time_limit_s = airborne_time_limit_s
        self.params = hotpath.geometry_params(geometry, self.force_threshold_n, airborne_time_limit_s)
        #: per-wheel airborne time (s), the detector's state; updated in place
        self.airborne_state_s = np.zeros(4)
        self._raw = np.zeros(hotpath.RAW_SIZE)
        self._obs = np.zeros(layout.size, dtype=np.float64)
        self.last_wheel_centres_m = np.zeros((4, 3))
        self.last_com_height_m = 0.0

    def reset(self) -> None:
        self.airborne_state_s[:] = 0.0

    @property
    def last_virtual_leg(self) -> np.ndarray:
        """The last observation's virtual-leg flags (0/1 floats)."""
        return self._obs[self.layout.slices["virtual_leg"]].copy()

    @property
    def last_airborne_time_s(self) -> np.ndarray:
        """The last observation's airborne times (s)."""
        return self._obs[self.layout.slices["airborne_time"]].copy()

    def __call__(self, frame: SensorFrame, dt_s: float) -> np.ndarray:
        """Observation for this frame (advances the virtual-leg detector by ``dt_s``)."""
        frame_to_raw(frame, self._raw)
        self.last_com_height_m = hotpath.observe(
            self._raw, self.airborne_state_s, self.params, dt_s, self._obs, self.last_wheel_centres_m
        )
        return self._obs.astype(np.float32)

    def step_mujoco(
        self,
        sensordata: np.ndarray,
        xmat_base: np.ndarray,
        sensor_index: np.ndarray,
        noise: np.ndarray,
        dt_s: float,
        action: np.ndarray,
        prev_action: np.ndarray,
        reward_params: np.ndarray,
        raw: np.ndarray,
        obs: np.ndarray,
        out: np.ndarray,
    ) -> None:
        """An env step's sensing, observation and score in one compiled call (:func:`hotpath.env_outputs`).

        The same detector and arithmetic as :meth:`__call__`, read straight from MuJoCo's ``sensordata``
        (``sensor_index``: :attr:`wheelleg_env.model.RobotIndex.hot_sensor_index`) with ``noise`` added to the
        raw frame, which lands in ``raw``. Writes the float32 observation into ``obs`` and the step's results
        (``hotpath.OUT_*``: attitudes, reward terms with ``reward_params``, termination) into ``out``; the
        builder's ``last_*`` read-outs follow it as they follow :meth:`__call__`.
        """
        hotpath.env_outputs(
            sensordata, xmat_base, sensor_index, noise, self.airborne_state_s, self.params, dt_s, action,
            prev_action, reward_params, raw, self.last_wheel_centres_m, self._obs, obs, out,
        )  # fmt: skip
        self.last_com_height_m = float(out[hotpath.OUT_COM_HEIGHT])


def frame_to_raw(frame: SensorFrame, raw: np.ndarray | None = None) -> np.ndarray:
    """A :class:`SensorFrame` as the kernels' flat ``raw`` vector (:mod:`wheelleg_env.hotpath` layout)."""
    raw = np.empty(hotpath.RAW_SIZE) if raw is None else raw
    raw[0] = frame.roll_rad
    raw[1] = frame.pitch_rad
    raw[2] = frame.roll_rate_rad_s
    raw[3] = frame.pitch_rate_rad_s
    raw[4:8] = frame.cylinder_length_m
    raw[8:12] = frame.cylinder_speed_m_s
    raw[12:16] = frame.arm_angle_rad
    raw[16:20] = frame.wheel_force_n
    raw[20] = frame.forward_speed_m_s
    return raw


def raw_to_frame(raw: np.ndarray, time_s: float = 0.0) -> SensorFrame:
    """The inverse of :func:`frame_to_raw` (arrays are copies)."""
    return SensorFrame(
        roll_rad=float(raw[0]),
        pitch_rad=float(raw[1]),
        roll_rate_rad_s=float(raw[2]),
        pitch_rate_rad_s=float(raw[3]),
        cylinder_length_m=raw[4:8].copy(),
        cylinder_speed_m_s=raw[8:12].copy(),
        arm_angle_rad=raw[12:16].copy(),
        wheel_force_n=raw[16:20].copy(),
        forward_speed_m_s=float(raw[20]),
        time_s=time_s,
    )


# --------------------------------------------------------------------------------------------------
# MuJoCo read-out
# --------------------------------------------------------------------------------------------------
#: (roll, pitch, yaw) of a unit quaternion (w, x, y, z), Z-Y-X convention (as :func:`kinematics.euler_zyx`).
quat_to_euler_zyx = hotpath.quat_to_euler


def read_mujoco(data, index) -> SensorFrame:
    """A :class:`SensorFrame` from MuJoCo's sensors (``index`` is a :class:`wheelleg_env.model.RobotIndex`).

    The load cells measure along the fork (the body's z axis); the arithmetic is
    :func:`wheelleg_env.hotpath.sense_mujoco`, which the environments call too.
    """
    raw = np.empty(hotpath.RAW_SIZE)
    hotpath.sense_mujoco(data.sensordata, data.xmat[index.base_body], index.hot_sensor_index, raw)
    return raw_to_frame(raw, float(data.time))
