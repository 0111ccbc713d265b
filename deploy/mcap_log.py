"""MCAP logs with ROS 2 message schemas, which ``ros2 bag`` (rosbag2's mcap storage) and Foxglove open.

:class:`McapLog` writes an MCAP file of profile ``ros2``: one schema per message type (``ros2msg``, the definition
with its dependencies, as rosbag2 writes it), one channel per topic, messages CDR-encoded. Pure Python (``mcap``,
``mcap-ros2-support``; no rclpy, no DDS): a CAN-only installation writes the same logs as a ROS 2 one, so they
live in their own small extra, ``wheelleg[mcap]`` (``wheelleg[ros2]`` has it too).

- Over ROS 2 the transport logs the messages as they went on the wire (sent and received, rejected ones too,
  serialized by rclpy): what ``ros2 bag record`` of those topics would hold.
- Over CAN, :class:`McapTap` gives the same topics from the frames: each decoded frame received and each one sent
  goes through :class:`wheelleg.deploy.ros2_msgs.RosView`, which groups the DBC's messages into the ROS 2 ones (the
  CAN log, ``--log``, stays the frames' record).

Every count is kept by topic (``messages_by_topic``), for the run report.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from wheelleg.deploy.dbc import WheelLegDbc
from wheelleg.deploy.ros2_msgs import TOPICS, RobotExtras, RosView, clock_message

#: What to install for ``--mcap`` (one line, named in the error).
MCAP_INSTALL = "pip install 'wheelleg[mcap]' (or 'wheelleg[ros2]', which has it)"

#: Each message type's own fields (from the ROS 2 packages' ``.msg`` files, the comments left out).
_FIELDS: dict[str, str] = {
    "sensor_msgs/Imu": """std_msgs/Header header
geometry_msgs/Quaternion orientation
float64[9] orientation_covariance
geometry_msgs/Vector3 angular_velocity
float64[9] angular_velocity_covariance
geometry_msgs/Vector3 linear_acceleration
float64[9] linear_acceleration_covariance""",
    "std_msgs/Header": """builtin_interfaces/Time stamp
string frame_id""",
    "builtin_interfaces/Time": """int32 sec
uint32 nanosec""",
    "geometry_msgs/Quaternion": """float64 x 0
float64 y 0
float64 z 0
float64 w 1""",
    "geometry_msgs/Vector3": """float64 x
float64 y
float64 z""",
    "sensor_msgs/JointState": """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort""",
    "geometry_msgs/WrenchStamped": """std_msgs/Header header
Wrench wrench""",
    "geometry_msgs/Wrench": """Vector3 force
Vector3 torque""",
    "nav_msgs/Odometry": """std_msgs/Header header
string child_frame_id
geometry_msgs/PoseWithCovariance pose
geometry_msgs/TwistWithCovariance twist""",
    "geometry_msgs/PoseWithCovariance": """Pose pose
float64[36] covariance""",
    "geometry_msgs/Pose": """Point position
Quaternion orientation""",
    "geometry_msgs/Point": """float64 x
float64 y
float64 z""",
    "geometry_msgs/TwistWithCovariance": """Twist twist
float64[36] covariance""",
    "geometry_msgs/Twist": """Vector3 linear
Vector3 angular""",
    "tf2_msgs/TFMessage": """geometry_msgs/TransformStamped[] transforms""",
    "geometry_msgs/TransformStamped": """std_msgs/Header header
string child_frame_id
Transform transform""",
    "geometry_msgs/Transform": """Vector3 translation
Quaternion rotation""",
    "rosgraph_msgs/Clock": """builtin_interfaces/Time clock""",
    "std_msgs/Float64MultiArray": """MultiArrayLayout layout
float64[] data""",
    "std_msgs/MultiArrayLayout": """MultiArrayDimension[] dim
uint32 data_offset""",
    "std_msgs/MultiArrayDimension": """string label
uint32 size
uint32 stride""",
    "std_msgs/UInt8MultiArray": """MultiArrayLayout layout
uint8[] data""",
    "std_msgs/UInt8": """uint8 data""",
}
#: The types each logged message depends on, in the order rosbag2 writes them (depth first, each once).
_DEPENDENCIES: dict[str, tuple[str, ...]] = {
    "sensor_msgs/msg/Imu": ('std_msgs/Header', 'builtin_interfaces/Time', 'geometry_msgs/Quaternion', 'geometry_msgs/Vector3'),
    "sensor_msgs/msg/JointState": ('std_msgs/Header', 'builtin_interfaces/Time'),
    "geometry_msgs/msg/WrenchStamped": ('std_msgs/Header', 'builtin_interfaces/Time', 'geometry_msgs/Wrench', 'geometry_msgs/Vector3'),
    "nav_msgs/msg/Odometry": ('std_msgs/Header', 'builtin_interfaces/Time', 'geometry_msgs/PoseWithCovariance', 'geometry_msgs/Pose', 'geometry_msgs/Point', 'geometry_msgs/Quaternion', 'geometry_msgs/TwistWithCovariance', 'geometry_msgs/Twist', 'geometry_msgs/Vector3'),
    "tf2_msgs/msg/TFMessage": ('geometry_msgs/TransformStamped', 'std_msgs/Header', 'builtin_interfaces/Time', 'geometry_msgs/Transform', 'geometry_msgs/Vector3', 'geometry_msgs/Quaternion'),
    "rosgraph_msgs/msg/Clock": ('builtin_interfaces/Time',),
    "std_msgs/msg/Float64MultiArray": ('std_msgs/MultiArrayLayout', 'std_msgs/MultiArrayDimension'),
    "std_msgs/msg/UInt8MultiArray": ('std_msgs/MultiArrayLayout', 'std_msgs/MultiArrayDimension'),
    "std_msgs/msg/UInt8": (),
    "geometry_msgs/msg/Twist": ('geometry_msgs/Vector3',),
}


#: The line rosbag2 puts between a definition and each of its dependencies.
_SEPARATOR = "\n" + "=" * 80 + "\n"


def _definition(msg_type: str) -> str:
    """rosbag2's concatenated definition of ``msg_type`` (``pkg/msg/Name``): its fields, then each dependency
    after a line of ``=`` as ``MSG: pkg/Name`` and its fields."""
    own = _FIELDS[msg_type.replace("/msg/", "/")]
    return own + "".join(f"{_SEPARATOR}MSG: {dep}\n{_FIELDS[dep]}" for dep in _DEPENDENCIES[msg_type])


#: The message definitions of every logged type (rosbag2's concatenated form, :func:`_definition`).
MSGDEFS: dict[str, str] = {t: _definition(t) for t in _DEPENDENCIES}


class McapLog:
    """An MCAP file of ROS 2 messages (module docstring). ``write`` takes a message as a dictionary of its fields,
    ``write_cdr`` one already serialized (rclpy's ``serialize_message``)."""

    def __init__(self, path: str | Path, metadata: Mapping[str, str] | None = None):
        try:
            from mcap.writer import CompressionType, Writer
            from mcap_ros2._dynamic import serialize_dynamic  # the encoder mcap_ros2.writer.Writer builds on
        except ImportError as exc:
            raise ValueError(f"--mcap needs the mcap and mcap-ros2-support packages ({exc.name} is missing): "
                             f"{MCAP_INSTALL}") from None
        self.path = Path(path)
        if self.path.suffix != ".mcap":
            raise ValueError(f"MCAP log {self.path}: the file name must end in .mcap")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._serialize_dynamic = serialize_dynamic
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="wheelleg")
        if metadata:
            self._writer.add_metadata("wheelleg", {str(k): str(v) for k, v in metadata.items()})
        self._schemas: dict[str, int] = {}
        self._encoders: dict[str, Callable[[Any], bytes]] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.messages_by_topic: dict[str, int] = {}
        self.closed = False

    def _channel(self, topic: str, type_name: str) -> int:
        ch = self._channels.get(topic)
        if ch is not None:
            return ch
        if type_name not in MSGDEFS:
            raise ValueError(f"no message definition for {type_name}; known: {sorted(MSGDEFS)}")
        sid = self._schemas.get(type_name)
        if sid is None:
            sid = self._writer.register_schema(type_name, "ros2msg", MSGDEFS[type_name].encode())
            self._schemas[type_name] = sid
        ch = self._writer.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
        self._channels[topic] = ch
        return ch

    def write_cdr(self, topic: str, type_name: str, data: bytes, log_time_ns: int | None = None,
                  publish_time_ns: int | None = None) -> None:
        ch = self._channel(topic, type_name)
        t = time.time_ns() if log_time_ns is None else int(log_time_ns)
        seq = self._seq.get(topic, 0)
        self._writer.add_message(channel_id=ch, log_time=t, publish_time=t if publish_time_ns is None else
                                 int(publish_time_ns), sequence=seq, data=bytes(data))
        self._seq[topic] = seq + 1
        self.messages_by_topic[topic] = self.messages_by_topic.get(topic, 0) + 1

    def write(self, topic: str, type_name: str, message: Mapping[str, Any], log_time_ns: int | None = None,
              publish_time_ns: int | None = None) -> None:
        enc = self._encoders.get(type_name)
        if enc is None:
            enc = self._serialize_dynamic(type_name, MSGDEFS[type_name])[type_name]
            self._encoders[type_name] = enc
        self.write_cdr(topic, type_name, enc(message), log_time_ns, publish_time_ns)

    def summary(self) -> dict[str, Any]:
        return {"path": str(self.path), "messages": sum(self.messages_by_topic.values()),
                "messages_by_topic": dict(sorted(self.messages_by_topic.items()))}

    def close(self) -> dict[str, Any]:
        if not self.closed:
            self.closed = True
            try:
                self._writer.finish()
            finally:
                self._file.close()
        return self.summary()


class McapTap:
    """The ROS 2 view of a CAN transport's traffic, into a :class:`McapLog` (module docstring).

    ``lockstep``: the log's times are the run's simulated ones (reproducible), else the wall clock's. ``clock``:
    also write ``/clock`` at each flush (the robot's side, whose time is the simulation's)."""

    def __init__(self, log: McapLog, dbc: WheelLegDbc, *, lockstep: bool = False,
                 extras: Callable[[], RobotExtras] | None = None, clock: bool = False):
        self.log = log
        self.view = RosView(dbc, extras)
        self.lockstep = lockstep
        self.clock = clock
        self._origin: float | None = None

    def _t(self, now_s: float) -> tuple[float, int]:
        if self._origin is None:
            self._origin = now_s
        rel = now_s - self._origin
        return rel, int(round(rel * 1e9)) if self.lockstep else time.time_ns()

    def _write(self, items: list[tuple[str, dict[str, Any]]], log_ns: int) -> None:
        for key, msg in items:
            topic = TOPICS[key]
            self.log.write(topic.name, topic.type, msg, log_ns)

    def message(self, message: str, values: Mapping[str, float], now_s: float) -> None:
        """One DBC message received (decoded) or sent."""
        _, ns = self._t(now_s)
        self._write(self.view.add(message, values), ns)

    def flush(self, now_s: float) -> None:
        """The ROS 2 messages of the DBC messages gathered since the last flush."""
        rel, ns = self._t(now_s)
        items = self.view.flush(rel)
        if self.clock and items:
            items.insert(0, ("clock", clock_message(rel)))
        self._write(items, ns)


__all__ = ["MCAP_INSTALL", "MSGDEFS", "McapLog", "McapTap"]
