"""The robot's messages as ROS 2 messages: topics, types, QoS, frames, and the mapping to and from the DBC's messages.

Pure Python (no rclpy): the ROS 2 transport (:mod:`wheelleg.deploy.ros2`) publishes and reads these, and the MCAP
logs (:mod:`wheelleg.deploy.mcap_log`) write them with the same schemas on either transport. ``docs/ros2.md`` has
the tables.

The runner and the simulated robot speak the DBC's messages (signal dictionaries in the DBC's units, e.g.
``{"IMU_Roll": 1.5, "IMU_Pitch": -0.2, "IMU_AttitudeValid": 1}``). On ROS 2 they are grouped into standard messages:

| DBC messages | ROS 2 topic | type |
|---|---|---|
| IMU_Attitude + IMU_Rates | ``/wheelleg/imu`` | ``sensor_msgs/msg/Imu`` |
| CYL_{RF,LF,LR,RR}_Status + ANG_Front + ANG_Rear | ``/wheelleg/joint_states`` | ``sensor_msgs/msg/JointState`` |
| LOAD_Front, LOAD_Rear | ``/wheelleg/wheel_load/{rf,lf,lr,rr}`` | ``geometry_msgs/msg/WrenchStamped`` |
| VCU_Odometry | ``/wheelleg/odom`` (and ``/tf``) | ``nav_msgs/msg/Odometry`` |
| VCU_Status + the cylinders' flags | ``/wheelleg/vcu_status`` | ``std_msgs/msg/UInt8MultiArray`` |
| PC_CylinderCmd | ``/wheelleg/cylinder_speed_controller/commands`` | ``std_msgs/msg/Float64MultiArray`` |
| PC_Control | ``/wheelleg/mode_request`` | ``std_msgs/msg/UInt8`` |
| PC_Heartbeat | ``/wheelleg/runner_state`` | ``std_msgs/msg/UInt8`` |

ROS 2 carries SI units (m, m/s, rad, rad/s, N) as float64: no DBC quantisation. What arrives is checked as a CAN
frame is (finite, the number of entries, the DBC's range of each signal) and rejected, counted, never used
otherwise (:class:`RosRejected`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from wheelleg.deploy.dbc import (
    CMD_MESSAGE,
    CONTROL_MESSAGE,
    HEARTBEAT_MESSAGE,
    LEG_TAGS,
    SPEED_COMMAND_SIGNALS,
    VCU_FAULT_SIGNALS,
    VCU_STATUS_MESSAGE,
    WheelLegDbc,
    cylinder_message,
)
from wheelleg_env.geometry import LEG_NAMES


# --------------------------------------------------------------------------------------------------
# QoS and topics
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as data (rclpy's ``QoSProfile`` is built from it in :mod:`wheelleg.deploy.ros2`)."""

    reliability: str  # "reliable" | "best_effort"
    depth: int
    durability: str = "volatile"  # "volatile" | "transient_local"
    deadline_s: float | None = None  # offered by the publisher, requested by the subscriber; None: none

    def describe(self) -> str:
        d = f", deadline {self.deadline_s * 1e3:g} ms" if self.deadline_s else ""
        return f"{self.reliability.replace('_', ' ')}, keep last {self.depth}, {self.durability.replace('_', ' ')}{d}"


#: The QoS of each kind of topic. Sensor data best effort (a late sample is worth less than the next one; the
#: runner's staleness check, not a retransmission, deals with a lost one); commands, mode requests, the heartbeats
#: and the VCU's status reliable. The deadline is three cycle times, the runner's and the VCU's staleness limit:
#: a publisher that misses it is reported by DDS (``qos_events`` in the reports) besides the runner's own check.
QOS: dict[str, QosSpec] = {
    "sensor": QosSpec("best_effort", 5, deadline_s=0.060),
    "status": QosSpec("reliable", 10, deadline_s=0.300),
    "command": QosSpec("reliable", 10, deadline_s=0.060),
    "control": QosSpec("reliable", 10, deadline_s=0.300),
    "drive": QosSpec("reliable", 10),
    "tf": QosSpec("reliable", 100),  # tf2's own
    "clock": QosSpec("reliable", 1),  # a best-effort /clock subscriber (rclpy's time source) matches it too
}


@dataclass(frozen=True)
class Topic:
    key: str
    name: str
    type: str  # pkg/msg/Name
    qos: str  # a key of QOS
    publisher: str  # "robot" (sim-robot, the robot), "runner" (deploy) or "user"
    what: str


TOPICS: dict[str, Topic] = {t.key: t for t in (
    Topic("imu", "/wheelleg/imu", "sensor_msgs/msg/Imu", "sensor", "robot",
          "attitude (roll, pitch; yaw not measured) with the attitude sensor's covariance, angular velocity"),
    Topic("joint_states", "/wheelleg/joint_states", "sensor_msgs/msg/JointState", "sensor", "robot",
          "cylinder lengths (m) and speeds (m/s), arm angles (rad), wheel angles and speeds"),
    *(Topic(f"wheel_load_{leg}", f"/wheelleg/wheel_load/{leg}", "geometry_msgs/msg/WrenchStamped", "sensor", "robot",
            f"the {leg} wheel's load cell: force.z = the normal load (N), in frame {leg}_wheel") for leg in LEG_NAMES),
    Topic("odom", "/wheelleg/odom", "nav_msgs/msg/Odometry", "sensor", "robot",
          "forward speed (twist.linear.x, the VCU's); pose: the simulation's body pose"),
    Topic("tf", "/tf", "tf2_msgs/msg/TFMessage", "tf", "robot", "odom -> base_link"),
    Topic("vcu_status", "/wheelleg/vcu_status", "std_msgs/msg/UInt8MultiArray", "status", "robot",
          "the vehicle controller's state and faults, the cylinders' flags (layout in VCU_STATUS_LAYOUT)"),
    Topic("clock", "/clock", "rosgraph_msgs/msg/Clock", "clock", "robot", "simulation time"),
    Topic("commands", "/wheelleg/cylinder_speed_controller/commands", "std_msgs/msg/Float64MultiArray", "command",
          "runner", "cylinder speed commands (m/s), rf, lf, lr, rr: a forward-command controller's input"),
    Topic("mode_request", "/wheelleg/mode_request", "std_msgs/msg/UInt8", "control", "runner",
          "PC_ModeRequest: 0 DISABLE, 1 ENABLE, 2 ARM"),
    Topic("runner_state", "/wheelleg/runner_state", "std_msgs/msg/UInt8", "control", "runner",
          "the runner's heartbeat, PC_RunnerState: 0 WAIT_DATA, 1 ARMING, 2 RUNNING, 3 SAFE_STOP, 4 DONE"),
    Topic("cmd_vel", "/wheelleg/cmd_vel", "geometry_msgs/msg/Twist", "drive", "user",
          "drive command: linear.x sets the course driver's speed (m/s, 0 to 2.78); others must be 0"),
)}

#: Frames (REP 105): the body, the odometry frame, each wheel's load cell, the IMU.
FRAME_BASE, FRAME_ODOM, FRAME_IMU = "base_link", "odom", "imu_link"
#: Joint names of ``/wheelleg/joint_states``, legs in rf, lf, lr, rr order.
CYLINDER_JOINTS = tuple(f"{leg}_cylinder" for leg in LEG_NAMES)
ARM_JOINTS = tuple(f"{leg}_arm" for leg in LEG_NAMES)
WHEEL_JOINTS = tuple(f"{leg}_wheel" for leg in LEG_NAMES)
#: ``/wheelleg/vcu_status`` data: the VCU's state, its five fault flags, then per cylinder Enabled, Fault, AtMin, AtMax.
VCU_STATUS_LAYOUT: tuple[str, ...] = (
    "VCU_State", *VCU_FAULT_SIGNALS,
    *(f"CYL_{t}_{flag}" for t in LEG_TAGS for flag in ("Enabled", "Fault", "AtMin", "AtMax")),
)
#: Drive command: the course driver's speed set-point range (m/s; the env's speed_kmh range, 0-10 km/h).
DRIVE_SPEED_RANGE_M_S = (0.0, 10.0 / 3.6)

_IMU = ("IMU_Attitude", "IMU_Rates")
_JOINTS = tuple(cylinder_message(t) for t in LEG_TAGS) + ("ANG_Front", "ANG_Rear")
_LOADS = {"LOAD_Front": (0, 1), "LOAD_Rear": (2, 3)}  # message -> legs it carries


class RosRejected(Exception):
    """A ROS 2 message that must not be used; ``reason`` as a CAN frame's (``length``, ``nonfinite``,
    ``out_of_range``, ``decode``, ``flagged_invalid``, ``unsupported``)."""

    def __init__(self, reason: str, topic: str, detail: str):
        super().__init__(f"{topic}: {reason}: {detail}")
        self.reason, self.topic, self.detail = reason, topic, detail


# --------------------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------------------
def stamp(t_s: float) -> dict[str, int]:
    """``builtin_interfaces/Time`` of ``t_s`` >= 0 (s)."""
    ns = max(0, int(round(t_s * 1e9)))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def quat_from_rpy(roll: float, pitch: float, yaw: float = 0.0) -> dict[str, float]:
    """The quaternion of ZYX Euler angles (yaw about z, then pitch about y, then roll about x)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return {"x": sr * cp * cy - cr * sp * sy, "y": cr * sp * cy + sr * cp * sy,
            "z": cr * cp * sy - sr * sp * cy, "w": cr * cp * cy + sr * sp * sy}


def rpy_from_quat(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) of a quaternion (normalised here)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0:
        raise ValueError("zero quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def body_rates(roll: float, pitch: float, roll_rate: float, pitch_rate: float) -> tuple[float, float, float]:
    """Body angular velocity (x, y, z) of ZYX Euler-angle rates with no yaw rate (the IMU measures none)."""
    return roll_rate, pitch_rate * math.cos(roll), -pitch_rate * math.sin(roll)


def euler_rates(roll: float, pitch: float, wx: float, wy: float, wz: float) -> tuple[float, float]:
    """Roll and pitch Euler-angle rates of a body angular velocity (the inverse of :func:`body_rates`)."""
    return (wx + (wy * math.sin(roll) + wz * math.cos(roll)) * math.tan(pitch),
            wy * math.cos(roll) - wz * math.sin(roll))


def _finite(topic: str, what: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise RosRejected("nonfinite", topic, f"{what} = {v}: NaN and inf are not allowed")


def _field(msg: Any, topic: str, path: str) -> Any:
    obj = msg
    for part in path.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise RosRejected("decode", topic, f"no field {path}") from None
    return obj


# --------------------------------------------------------------------------------------------------
# DBC messages -> ROS 2 messages (the robot's side publishing; the MCAP view of CAN traffic)
# --------------------------------------------------------------------------------------------------
@dataclass
class RobotExtras:
    """What a ROS 2 robot publishes beyond the bus's signals (the simulation's): body pose, wheel joints, the
    attitude sensor's noise. None where unknown."""

    pose: tuple[tuple[float, float, float], tuple[float, float, float, float]] | None = None  # xyz, quat xyzw
    wheel_position_rad: tuple[float, ...] | None = None
    wheel_velocity_rad_s: tuple[float, ...] | None = None
    attitude_noise_rad: float = 0.0  # white noise (standard deviation) of roll and pitch


class RosView:
    """Gathers DBC messages into ROS 2 messages: :meth:`add` each DBC message, :meth:`flush` the ROS 2 messages of
    every group that changed since the last flush, stamped ``t_s``. The PC's messages map one to one, at once
    (:meth:`add` returns them)."""

    def __init__(self, dbc: WheelLegDbc, extras: Callable[[], RobotExtras] | None = None):
        self.dbc = dbc
        self.extras = extras
        self.latest: dict[str, Mapping[str, float]] = {}
        self._dirty: set[str] = set()
        # the attitude's resolution on the bus, the floor of its variance (the ideal sensor's only error on CAN)
        self._att_step = dbc.resolution("IMU_Attitude", "IMU_Roll") * dbc.si_per_unit("IMU_Attitude", "IMU_Roll")
        self._rate_step = dbc.resolution("IMU_Rates", "IMU_RollRate") * dbc.si_per_unit("IMU_Rates", "IMU_RollRate")

    def si(self, message: str, signal: str) -> float:
        return float(self.latest[message][signal]) * self.dbc.si_per_unit(message, signal)

    def add(self, message: str, values: Mapping[str, float]) -> list[tuple[str, dict[str, Any]]]:
        if message == CMD_MESSAGE:
            si = self.dbc.si_per_unit(CMD_MESSAGE, SPEED_COMMAND_SIGNALS[0])
            return [("commands", command_message([float(values[s]) * si for s in SPEED_COMMAND_SIGNALS]))]
        if message == CONTROL_MESSAGE:
            return [("mode_request", {"data": int(values["PC_ModeRequest"])})]
        if message == HEARTBEAT_MESSAGE:
            return [("runner_state", {"data": int(values["PC_RunnerState"])})]
        self.latest[message] = dict(values)
        if message in _IMU:
            self._dirty.add("imu")
        elif message in _JOINTS:
            self._dirty.add("joint_states")
        elif message in _LOADS:
            self._dirty.update(f"wheel_load_{LEG_NAMES[i]}" for i in _LOADS[message])
        elif message == "VCU_Odometry":
            self._dirty.update(("odom", "tf"))
        elif message == VCU_STATUS_MESSAGE:
            self._dirty.add("vcu_status")
        return []

    def flush(self, t_s: float) -> list[tuple[str, dict[str, Any]]]:
        out: list[tuple[str, dict[str, Any]]] = []
        if not self._dirty:
            return out
        ex = self.extras() if self.extras is not None else RobotExtras()
        st = stamp(t_s)
        for key in TOPICS:  # a fixed order
            if key not in self._dirty or not self._complete(key):
                continue
            if key.startswith("wheel_load_"):
                out.append((key, self._msg_wheel_load(key[len("wheel_load_"):], st)))
            else:
                out.append((key, getattr(self, f"_msg_{key}")(st, ex)))
        self._dirty.clear()
        return out

    def _complete(self, key: str) -> bool:
        need = {"imu": _IMU, "joint_states": _JOINTS, "odom": ("VCU_Odometry",), "tf": ("VCU_Odometry",),
                "vcu_status": (VCU_STATUS_MESSAGE,)}.get(key)
        if need is None:  # a wheel load
            leg = LEG_NAMES.index(key[len("wheel_load_"):])
            need = ("LOAD_Front" if leg < 2 else "LOAD_Rear",)
        return all(m in self.latest for m in need)

    def _msg_imu(self, st: dict[str, int], ex: RobotExtras) -> dict[str, Any]:
        roll, pitch = self.si("IMU_Attitude", "IMU_Roll"), self.si("IMU_Attitude", "IMU_Pitch")
        rr, pr = self.si("IMU_Rates", "IMU_RollRate"), self.si("IMU_Rates", "IMU_PitchRate")
        wx, wy, wz = body_rates(roll, pitch, rr, pr)
        var = ex.attitude_noise_rad ** 2 + self._att_step ** 2 / 12.0
        ori_cov = [var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, 1e9]  # yaw is not measured: a huge variance
        if not int(self.latest["IMU_Attitude"].get("IMU_AttitudeValid", 1)):
            ori_cov = [-1.0] + [0.0] * 8  # REP 145: no orientation estimate
        rvar = self._rate_step ** 2 / 12.0
        return {
            "header": {"stamp": st, "frame_id": FRAME_IMU},
            "orientation": quat_from_rpy(roll, pitch, 0.0),
            "orientation_covariance": ori_cov,
            "angular_velocity": {"x": wx, "y": wy, "z": wz},
            "angular_velocity_covariance": [rvar, 0.0, 0.0, 0.0, rvar, 0.0, 0.0, 0.0, rvar],
            "linear_acceleration": {"x": 0.0, "y": 0.0, "z": 0.0},
            "linear_acceleration_covariance": [-1.0] + [0.0] * 8,  # not measured
        }

    def _msg_joint_states(self, st: dict[str, int], ex: RobotExtras) -> dict[str, Any]:
        names = list(CYLINDER_JOINTS) + list(ARM_JOINTS)
        pos = [self.si(cylinder_message(t), f"CYL_{t}_Length") for t in LEG_TAGS]
        vel = [self.si(cylinder_message(t), f"CYL_{t}_Speed") for t in LEG_TAGS]
        for i, t in enumerate(LEG_TAGS):
            pos.append(self.si("ANG_Front" if i < 2 else "ANG_Rear", f"ANG_{t}_ArmAngle"))
            vel.append(math.nan)  # not measured (REP: NaN where a joint's value is unknown)
        if ex.wheel_position_rad is not None and ex.wheel_velocity_rad_s is not None:
            names += list(WHEEL_JOINTS)
            pos += [float(v) for v in ex.wheel_position_rad]
            vel += [float(v) for v in ex.wheel_velocity_rad_s]
        return {"header": {"stamp": st, "frame_id": ""}, "name": names, "position": pos, "velocity": vel,
                "effort": []}

    def _msg_wheel_load(self, leg: str, st: dict[str, int]) -> dict[str, Any]:
        i = LEG_NAMES.index(leg)
        msg = "LOAD_Front" if i < 2 else "LOAD_Rear"
        f = self.si(msg, f"LOAD_{LEG_TAGS[i]}_WheelForce")
        return {"header": {"stamp": st, "frame_id": f"{leg}_wheel"},
                "wrench": {"force": {"x": 0.0, "y": 0.0, "z": f}, "torque": {"x": 0.0, "y": 0.0, "z": 0.0}}}

    def _pose(self, ex: RobotExtras) -> tuple[dict[str, float], dict[str, float]]:
        if ex.pose is None:
            return {"x": 0.0, "y": 0.0, "z": 0.0}, {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
        (px, py, pz), (qx, qy, qz, qw) = ex.pose
        return {"x": px, "y": py, "z": pz}, {"x": qx, "y": qy, "z": qz, "w": qw}

    def _msg_odom(self, st: dict[str, int], ex: RobotExtras) -> dict[str, Any]:
        p, q = self._pose(ex)
        pose_cov = [0.0] * 36 if ex.pose is not None else [-1.0] + [0.0] * 35
        z3 = {"x": 0.0, "y": 0.0, "z": 0.0}
        return {
            "header": {"stamp": st, "frame_id": FRAME_ODOM}, "child_frame_id": FRAME_BASE,
            "pose": {"pose": {"position": p, "orientation": q}, "covariance": pose_cov},
            "twist": {"twist": {"linear": {"x": self.si("VCU_Odometry", "VCU_ForwardSpeed"), "y": 0.0, "z": 0.0},
                                "angular": dict(z3)}, "covariance": [0.0] * 36},
        }

    def _msg_tf(self, st: dict[str, int], ex: RobotExtras) -> dict[str, Any]:
        p, q = self._pose(ex)
        return {"transforms": [{"header": {"stamp": st, "frame_id": FRAME_ODOM}, "child_frame_id": FRAME_BASE,
                                "transform": {"translation": p, "rotation": q}}]}

    def _msg_vcu_status(self, st: dict[str, int], ex: RobotExtras) -> dict[str, Any]:
        data = []
        for name in VCU_STATUS_LAYOUT:
            msg = VCU_STATUS_MESSAGE if name.startswith("VCU_") else cylinder_message(name.split("_")[1])
            data.append(int(self.latest.get(msg, {}).get(name, 0)))
        return {"layout": {"dim": [{"label": ",".join(VCU_STATUS_LAYOUT), "size": len(data), "stride": len(data)}],
                           "data_offset": 0}, "data": data}


def command_message(speeds_m_s: list[float]) -> dict[str, Any]:
    """``std_msgs/Float64MultiArray`` of the four cylinder speeds (m/s, rf, lf, lr, rr)."""
    return {"layout": {"dim": [{"label": ",".join(CYLINDER_JOINTS), "size": 4, "stride": 4}], "data_offset": 0},
            "data": [float(v) for v in speeds_m_s]}


def clock_message(t_s: float) -> dict[str, Any]:
    return {"clock": stamp(t_s)}


# --------------------------------------------------------------------------------------------------
# ROS 2 messages -> DBC messages (what a ROS 2 transport receives), checked as a CAN frame is
# --------------------------------------------------------------------------------------------------
def _in_range(dbc: WheelLegDbc, topic: str, message: str, signal: str, value: float) -> float:
    lo, hi = dbc.limits(message, signal)
    if not (lo <= value <= hi):
        raise RosRejected("out_of_range", topic, f"{signal} = {value:g} {dbc.signal(message, signal).unit or ''} "
                          f"outside [{lo:g}, {hi:g}]".replace("  ", " "))
    return value


def _to_unit(dbc: WheelLegDbc, topic: str, message: str, signal: str, si_value: float) -> float:
    return _in_range(dbc, topic, message, signal, si_value / dbc.si_per_unit(message, signal))


def imu_values(dbc: WheelLegDbc, msg: Any, topic: str = "/wheelleg/imu") -> list[tuple[str, dict[str, float]]]:
    """IMU_Attitude and IMU_Rates of an ``Imu`` (roll and pitch from the orientation, their rates from the angular
    velocity); ``orientation_covariance[0] == -1`` (no orientation) -> ``IMU_AttitudeValid = 0``."""
    q = _field(msg, topic, "orientation")
    w = _field(msg, topic, "angular_velocity")
    qv = (float(q.x), float(q.y), float(q.z), float(q.w))
    wv = (float(w.x), float(w.y), float(w.z))
    _finite(topic, "orientation", *qv)
    _finite(topic, "angular_velocity", *wv)
    cov = list(_field(msg, topic, "orientation_covariance"))
    if len(cov) != 9:
        raise RosRejected("length", topic, f"orientation_covariance has {len(cov)} entries; 9 expected")
    try:
        roll, pitch, _ = rpy_from_quat(*qv)
    except ValueError:
        raise RosRejected("decode", topic, "orientation is a zero quaternion") from None
    rr, pr = euler_rates(roll, pitch, *wv)
    valid = 0 if float(cov[0]) == -1.0 else 1
    return [
        ("IMU_Attitude", {"IMU_Roll": _to_unit(dbc, topic, "IMU_Attitude", "IMU_Roll", roll),
                          "IMU_Pitch": _to_unit(dbc, topic, "IMU_Attitude", "IMU_Pitch", pitch),
                          "IMU_AttitudeValid": valid}),
        ("IMU_Rates", {"IMU_RollRate": _to_unit(dbc, topic, "IMU_Rates", "IMU_RollRate", rr),
                       "IMU_PitchRate": _to_unit(dbc, topic, "IMU_Rates", "IMU_PitchRate", pr)}),
    ]


def joint_values(dbc: WheelLegDbc, msg: Any, flags: Mapping[str, int],
                 topic: str = "/wheelleg/joint_states") -> list[tuple[str, dict[str, float]]]:
    """CYL_xx_Status (length, speed; the flags from the last ``vcu_status``) and ANG_Front / ANG_Rear of a
    ``JointState`` that names every cylinder joint (position and velocity) and every arm joint (position)."""
    names = list(_field(msg, topic, "name"))
    pos, vel = list(_field(msg, topic, "position")), list(_field(msg, topic, "velocity"))
    if len(pos) != len(names) or len(vel) != len(names):
        raise RosRejected("length", topic, f"{len(names)} names, {len(pos)} positions, {len(vel)} velocities; "
                          "each joint needs a position and a velocity")
    index = {n: i for i, n in enumerate(names)}
    missing = [n for n in CYLINDER_JOINTS + ARM_JOINTS if n not in index]
    if missing:
        raise RosRejected("decode", topic, f"joints {missing} missing; expected {list(CYLINDER_JOINTS + ARM_JOINTS)}")
    out: list[tuple[str, dict[str, float]]] = []
    for t, joint in zip(LEG_TAGS, CYLINDER_JOINTS):
        m = cylinder_message(t)
        length, speed = float(pos[index[joint]]), float(vel[index[joint]])
        _finite(topic, f"{joint} position/velocity", length, speed)
        values = {f"CYL_{t}_Length": _to_unit(dbc, topic, m, f"CYL_{t}_Length", length),
                  f"CYL_{t}_Speed": _to_unit(dbc, topic, m, f"CYL_{t}_Speed", speed)}
        for flag in ("Enabled", "Fault", "AtMin", "AtMax"):
            values[f"CYL_{t}_{flag}"] = int(flags.get(f"CYL_{t}_{flag}", 0))
        out.append((m, values))
    for pair, m in (((0, 1), "ANG_Front"), ((2, 3), "ANG_Rear")):
        values = {}
        for i in pair:
            a = float(pos[index[ARM_JOINTS[i]]])
            _finite(topic, f"{ARM_JOINTS[i]} position", a)
            values[f"ANG_{LEG_TAGS[i]}_ArmAngle"] = _to_unit(dbc, topic, m, f"ANG_{LEG_TAGS[i]}_ArmAngle", a)
        out.append((m, values))
    return out


def wheel_load_value(dbc: WheelLegDbc, msg: Any, leg: str, topic: str) -> tuple[str, str, float]:
    """(LOAD message, signal, value in N) of one wheel's ``WrenchStamped`` (force.z)."""
    i = LEG_NAMES.index(leg)
    m = "LOAD_Front" if i < 2 else "LOAD_Rear"
    f = float(_field(msg, topic, "wrench.force.z"))
    _finite(topic, "wrench.force.z", f)
    s = f"LOAD_{LEG_TAGS[i]}_WheelForce"
    return m, s, _to_unit(dbc, topic, m, s, f)


def odom_values(dbc: WheelLegDbc, msg: Any, topic: str = "/wheelleg/odom") -> list[tuple[str, dict[str, float]]]:
    v = float(_field(msg, topic, "twist.twist.linear.x"))
    _finite(topic, "twist.twist.linear.x", v)
    return [("VCU_Odometry", {"VCU_ForwardSpeed": _to_unit(dbc, topic, "VCU_Odometry", "VCU_ForwardSpeed", v)})]


def vcu_status_values(dbc: WheelLegDbc, msg: Any,
                      topic: str = "/wheelleg/vcu_status") -> tuple[list[tuple[str, dict[str, float]]], dict[str, int]]:
    """VCU_Status and the cylinders' flags of a ``vcu_status`` array (:data:`VCU_STATUS_LAYOUT`)."""
    data = [int(v) for v in _field(msg, topic, "data")]
    if len(data) != len(VCU_STATUS_LAYOUT):
        raise RosRejected("length", topic, f"{len(data)} entries; {len(VCU_STATUS_LAYOUT)} expected "
                          f"({', '.join(VCU_STATUS_LAYOUT)})")
    named = dict(zip(VCU_STATUS_LAYOUT, data))
    status = {}
    for name in ("VCU_State", *VCU_FAULT_SIGNALS):
        status[name] = _in_range(dbc, topic, VCU_STATUS_MESSAGE, name, named[name])
    flags = {k: v for k, v in named.items() if k.startswith("CYL_")}
    for k, v in flags.items():
        if v not in (0, 1):
            raise RosRejected("out_of_range", topic, f"{k} = {v}; 0 or 1 expected")
    return [(VCU_STATUS_MESSAGE, status)], flags


def command_values(dbc: WheelLegDbc, msg: Any,
                   topic: str = "/wheelleg/cylinder_speed_controller/commands") -> list[tuple[str, dict[str, float]]]:
    """PC_CylinderCmd of a ``Float64MultiArray`` of exactly four finite speeds (m/s) within the DBC's range."""
    data = [float(v) for v in _field(msg, topic, "data")]
    if len(data) != 4:
        raise RosRejected("length", topic, f"{len(data)} speeds; 4 expected (m/s: {', '.join(CYLINDER_JOINTS)})")
    _finite(topic, "data", *data)
    values = {s: _to_unit(dbc, topic, CMD_MESSAGE, s, v) for s, v in zip(SPEED_COMMAND_SIGNALS, data)}
    return [(CMD_MESSAGE, values)]


def uint_values(dbc: WheelLegDbc, msg: Any, message: str, signal: str, topic: str) -> list[tuple[str, dict[str, float]]]:
    """PC_Control or PC_Heartbeat of a ``UInt8``, within the DBC's range of its signal."""
    v = int(_field(msg, topic, "data"))
    return [(message, {signal: _in_range(dbc, topic, message, signal, v)})]


def drive_speed(msg: Any, topic: str = "/wheelleg/cmd_vel") -> float:
    """The course driver's speed set-point (m/s) of a ``Twist``: linear.x in :data:`DRIVE_SPEED_RANGE_M_S`, every
    other component 0 (the built-in driver holds the heading)."""
    lin, ang = _field(msg, topic, "linear"), _field(msg, topic, "angular")
    comps = {"linear.x": lin.x, "linear.y": lin.y, "linear.z": lin.z, "angular.x": ang.x, "angular.y": ang.y,
             "angular.z": ang.z}
    _finite(topic, "twist", *(float(v) for v in comps.values()))
    others = {k: v for k, v in comps.items() if k != "linear.x" and float(v) != 0.0}
    if others:
        raise RosRejected("unsupported", topic, f"{others}: only linear.x is taken (the driver holds the heading)")
    lo, hi = DRIVE_SPEED_RANGE_M_S
    v = float(lin.x)
    if not lo <= v <= hi:
        raise RosRejected("out_of_range", topic, f"linear.x = {v:g} m/s outside [{lo:g}, {hi:.3f}] m/s")
    return v


__all__ = [
    "ARM_JOINTS", "CYLINDER_JOINTS", "DRIVE_SPEED_RANGE_M_S", "FRAME_BASE", "FRAME_IMU", "FRAME_ODOM", "QOS",
    "QosSpec", "RobotExtras", "RosRejected", "RosView", "TOPICS", "Topic", "VCU_STATUS_LAYOUT", "WHEEL_JOINTS",
    "body_rates", "clock_message", "command_message", "command_values", "drive_speed", "euler_rates", "imu_values",
    "joint_values", "odom_values", "quat_from_rpy", "rpy_from_quat", "stamp", "uint_values", "vcu_status_values",
    "wheel_load_value",
]
