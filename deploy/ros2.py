"""The ROS 2 transport: the runner and the simulated robot on ROS 2 topics (rclpy, Fast DDS), one flag away from CAN.

:class:`Ros2RunnerTransport` is what ``wheelleg deploy --ros2`` gives the runner, :class:`Ros2RobotTransport` what
``wheelleg sim-robot --ros2`` gives the simulated robot: the same runner, the same vehicle controller, the same
safety stops as over CAN, with the DBC's messages carried as standard ROS 2 messages
(:mod:`wheelleg.deploy.ros2_msgs`; topics, types, QoS and frames in ``docs/ros2.md``).

- Each side runs one node on its own rclpy context, spun by an executor on a thread of its own; the subscriptions'
  callbacks only queue what arrived (with the time), and the control loop drains the queue once per tick, as it
  drains a CAN bus: a message is checked (finite, its number of entries, the DBC's range of each value) and
  rejected and counted like a bad CAN frame, or passed to the core, which checks plausibility and staleness.
- A topic with a publisher or subscriber of another type (DDS's ``incompatible_type`` event, and the graph, read
  every 0.5 s), or incompatible QoS, is a fault: the runner safe-stops ``topic_mismatch``. No publisher on one of
  the robot's topics ``startup_s`` after the start is the fault ``no_publishers`` (the runner's start-up time is
  its arming timeout): a clear line in the report, a safe stop, never a hang.
- The robot publishes ``/clock`` (simulation time: its steps times the control period) and stamps its messages
  with it; the runner's node runs with ``use_sim_time``.
- rclpy is imported here only, and only when a ROS 2 transport is built: without the ``ros2`` extra,
  :func:`import_rclpy` raises one line naming the package and ``pip install 'wheelleg[ros2]'``.
"""

from __future__ import annotations

import importlib
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from typing import Any

from wheelleg.deploy.dbc import (
    CMD_MESSAGE,
    CONTROL_MESSAGE,
    HEARTBEAT_MESSAGE,
    SPEED_COMMAND_SIGNALS,
    WheelLegDbc,
)
from wheelleg.deploy.ros2_msgs import (
    QOS,
    TOPICS,
    RobotExtras,
    RosRejected,
    RosView,
    clock_message,
    command_message,
    command_values,
    drive_speed,
    imu_values,
    joint_values,
    odom_values,
    uint_values,
    vcu_status_values,
    wheel_load_value,
)
from wheelleg.deploy.transport import Inbound, Transport
from wheelleg_env.geometry import LEG_NAMES

#: The one install line for the ROS 2 transport.
ROS2_INSTALL = "pip install 'wheelleg[ros2]'"
#: The Python packages the transport imports, and the package-index distribution each comes from.
ROS2_MODULES: dict[str, str] = {
    "rclpy": "ros-rclpy", "sensor_msgs.msg": "ros-sensor-msgs", "geometry_msgs.msg": "ros-geometry-msgs",
    "std_msgs.msg": "ros-std-msgs", "nav_msgs.msg": "ros-nav-msgs", "rosgraph_msgs.msg": "ros-rosgraph-msgs",
}
#: How often the graph is read for endpoints of another type (s).
GRAPH_CHECK_S = 0.5


def import_rclpy() -> Any:
    """rclpy, with the message packages the transport needs; ValueError (one line) when one is missing."""
    for module, dist in ROS2_MODULES.items():
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise ValueError(f"--ros2 needs {dist} ({module} does not import: {exc}): {ROS2_INSTALL}") from None
    import rclpy

    return rclpy


def tf_available() -> bool:
    """Whether ``tf2_msgs`` imports: it is not on the package index the ``ros2`` extra installs from, so ``/tf``
    is published where a ROS 2 installation provides it (and always written to the MCAP logs)."""
    try:
        importlib.import_module("tf2_msgs.msg")
    except ImportError:
        return False
    return True


def msg_class(type_name: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name``."""
    pkg, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def fill(msg: Any, values: Mapping[str, Any]) -> Any:
    """Set ``msg``'s fields from a dictionary of the same shape (nested messages as dictionaries; sequences of
    messages as lists of dictionaries)."""
    types = msg.get_fields_and_field_types()
    for key, value in values.items():
        if isinstance(value, Mapping):
            fill(getattr(msg, key), value)
        elif isinstance(value, list) and value and isinstance(value[0], Mapping):
            elem = types[key].split("<", 1)[1].rstrip(">").split(",")[0]
            cls = msg_class(elem.replace("/", "/msg/", 1) if elem.count("/") == 1 else elem)
            setattr(msg, key, [fill(cls(), v) for v in value])
        else:
            setattr(msg, key, value)
    return msg


def qos_profile(key: str) -> Any:
    """rclpy's ``QoSProfile`` of :data:`wheelleg.deploy.ros2_msgs.QOS` ``[key]``."""
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    spec = QOS[key]
    kwargs: dict[str, Any] = {
        "history": HistoryPolicy.KEEP_LAST, "depth": spec.depth,
        "reliability": ReliabilityPolicy.RELIABLE if spec.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT,
        "durability": DurabilityPolicy.VOLATILE if spec.durability == "volatile" else DurabilityPolicy.TRANSIENT_LOCAL,
    }
    if spec.deadline_s:
        kwargs["deadline"] = Duration(nanoseconds=int(round(spec.deadline_s * 1e9)))
    return QoSProfile(**kwargs)


def domain_id() -> int:
    """``ROS_DOMAIN_ID`` (0 where unset); ValueError when it is not a DDS domain (0-232)."""
    raw = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not raw:
        return 0
    if not raw.isdigit() or not 0 <= int(raw) <= 232:
        raise ValueError(f"ROS_DOMAIN_ID={raw!r} is not a DDS domain; give an integer in [0, 232]")
    return int(raw)


def parameter_value(value: Any) -> Any:
    """A controller parameter as a ROS 2 parameter value (bool, int, float, str, or a list of one of them);
    anything else as its text."""
    if isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple)) and value and all(type(v) is type(value[0]) for v in value) and \
            isinstance(value[0], (bool, int, float, str)):
        return list(value)
    return repr(value)


class _Ros2Node:
    """A node on an rclpy context of its own, spun on a thread; signal handling is left to the caller."""

    def __init__(self, name: str, *, use_sim_time: bool, parameters: Mapping[str, tuple[Any, str]] | None = None):
        rclpy = import_rclpy()
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.signals import SignalHandlerOptions

        self.domain_id = domain_id()
        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain_id, signal_handler_options=SignalHandlerOptions.NO)
        try:
            self.node = rclpy.create_node(name, context=self.context,
                                          parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)])
            self._declare(parameters or {})
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
        except BaseException:
            rclpy.shutdown(context=self.context)
            raise
        self._thread: threading.Thread | None = None

    def _declare(self, parameters: Mapping[str, tuple[Any, str]]) -> None:
        from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult

        for key, (value, description) in parameters.items():
            self.node.declare_parameter(key, parameter_value(value),
                                        ParameterDescriptor(description=description, read_only=True))

        def refuse(params: list) -> Any:  # read-only already; a clear reason for any other parameter set at run time
            names = [p.name for p in params if p.name in parameters]
            if names:
                return SetParametersResult(successful=False, reason=f"{names} are fixed for the run (the controller is "
                                           "built at start-up): restart with --param K=V")
            return SetParametersResult(successful=True)

        self.node.add_on_set_parameters_callback(refuse)

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._spin, name=f"ros2-{self.node.get_name()}", daemon=True)
            self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - context shut down under it (close): the thread just ends
            pass

    def close(self) -> None:
        import rclpy

        try:
            self.executor.shutdown(timeout_sec=1.0)
        finally:
            try:
                self.node.destroy_node()
            finally:
                if self.context.ok():
                    rclpy.shutdown(context=self.context)
        if self._thread is not None:
            self._thread.join(timeout=2.0)


class _Ros2Transport(Transport):
    """What both sides share: the node, the queue of received messages, counts by topic, QoS events, the MCAP."""

    name = "ros2"

    def __init__(self, dbc: WheelLegDbc, node_name: str, *, use_sim_time: bool, subscribe: tuple[str, ...],
                 publish: tuple[str, ...], mcap: Any = None, lockstep_log: bool = False,
                 parameters: Mapping[str, tuple[Any, str]] | None = None, startup_s: float | None = None,
                 expect_publishers: tuple[str, ...] = ()):
        try:
            from rclpy._rclpy_pybind11 import RCLError

            self.send_errors = (RCLError, OSError)
        except ImportError:  # pragma: no cover - import_rclpy below says what is missing
            pass
        self._node = _Ros2Node(node_name, use_sim_time=use_sim_time, parameters=parameters)
        self.node = self._node.node
        self.node_fqn = self.node.get_fully_qualified_name()
        self.dbc = dbc
        self.mcap = mcap
        self._serialize = None
        if mcap is not None:
            from rclpy.serialization import serialize_message

            self._serialize = serialize_message
        self.inbox: deque[tuple[str, Any, float]] = deque()
        self.received_by_topic: dict[str, int] = {}
        self.sent_by_topic: dict[str, int] = {}
        self.rejected_by_topic: dict[str, int] = {}
        self.qos_events: dict[str, dict[str, int]] = {"deadline_missed": {}, "incompatible_qos": {},
                                                      "incompatible_type": {}}
        self._mismatch: list[str] = []
        self.startup_s = startup_s
        self.expect_publishers = expect_publishers
        self._t_start: float | None = None
        self._next_graph_check = -math.inf
        self._reported_no_publishers = False
        self.subscribed = tuple(k for k in subscribe)
        self.publishers: dict[str, Any] = {}
        self.classes = {k: msg_class(TOPICS[k].type) for k in (*subscribe, *publish)}
        try:
            for key in publish:
                self.publishers[key] = self.node.create_publisher(
                    self.classes[key], TOPICS[key].name, qos_profile(TOPICS[key].qos),
                    event_callbacks=self._pub_events(key))
            for key in subscribe:
                self.node.create_subscription(
                    self.classes[key], TOPICS[key].name, self._on_message(key), qos_profile(TOPICS[key].qos),
                    event_callbacks=self._sub_events(key))
        except BaseException:
            self._node.close()
            raise
        self._node.start()

    # -- events -------------------------------------------------------------------------------------
    def _count_event(self, kind: str, key: str, n: int = 1) -> None:
        d = self.qos_events[kind]
        d[TOPICS[key].name] = d.get(TOPICS[key].name, 0) + n

    def _sub_events(self, key: str) -> Any:
        from rclpy.event_handler import SubscriptionEventCallbacks

        return SubscriptionEventCallbacks(
            deadline=lambda info: self._count_event("deadline_missed", key, int(info.total_count_change)),
            incompatible_qos=lambda info: self._incompatible("incompatible_qos", key, f"QoS policy {info.last_policy_kind}"),
            incompatible_type=lambda info: self._incompatible("incompatible_type", key, "a publisher of another type"),
        )

    def _pub_events(self, key: str) -> Any:
        from rclpy.event_handler import PublisherEventCallbacks

        return PublisherEventCallbacks(
            deadline=lambda info: self._count_event("deadline_missed", key, int(info.total_count_change)),
            incompatible_qos=lambda info: self._incompatible("incompatible_qos", key, f"QoS policy {info.last_policy_kind}"),
            incompatible_type=lambda info: self._incompatible("incompatible_type", key, "a subscriber of another type"),
        )

    def _incompatible(self, kind: str, key: str, what: str) -> None:
        self._count_event(kind, key)
        t = TOPICS[key]
        self._mismatch.append(f"{t.name}: {what} (this node's is {t.type}, {QOS[t.qos].describe()})")

    def _on_message(self, key: str) -> Callable[[Any], None]:
        inbox = self.inbox

        def callback(msg: Any) -> None:
            inbox.append((key, msg, time.time_ns()))

        return callback

    def _check_graph(self, now_s: float) -> Inbound | None:
        """A fault when a topic has an endpoint of another type, or (after the start-up time) no publisher."""
        if now_s < self._next_graph_check:
            return None
        self._next_graph_check = now_s + GRAPH_CHECK_S
        own = self.node.get_name()
        for key in (*self.subscribed, *self.publishers):
            t = TOPICS[key]
            for info in (*self.node.get_publishers_info_by_topic(t.name),
                         *self.node.get_subscriptions_info_by_topic(t.name)):
                if info.node_name == own:
                    continue
                if info.topic_type != t.type:
                    self._mismatch.append(f"{t.name}: node {info.node_namespace.rstrip('/')}/{info.node_name} uses "
                                          f"{info.topic_type}; expected {t.type}")
                    break
        if self._mismatch:
            return Inbound("fault", reason="topic_mismatch", detail="; ".join(dict.fromkeys(self._mismatch)))
        if self.startup_s is not None and self._t_start is not None and not self._reported_no_publishers \
                and now_s - self._t_start > self.startup_s - GRAPH_CHECK_S:
            missing = [TOPICS[k].name for k in self.expect_publishers
                       if not self.node.get_publishers_info_by_topic(TOPICS[k].name)]
            if missing:
                self._reported_no_publishers = True
                return Inbound("fault", reason="no_publishers",
                               detail=f"no publisher on {missing} {now_s - self._t_start:.1f} s after start, at the "
                               f"end of the {self.startup_s:g} s start-up time (ROS_DOMAIN_ID {self._node.domain_id}): "
                               "is `wheelleg sim-robot --ros2` running on this domain?")
            self._next_graph_check = now_s  # keep checking until the deadline is reached
        return None

    # -- the log ------------------------------------------------------------------------------------
    def _log(self, key: str, msg: Any, t_ns: int) -> None:
        if self.mcap is not None:
            t = TOPICS[key]
            self.mcap.write_cdr(t.name, t.type, self._serialize(msg), t_ns)

    def _publish(self, key: str, values: Mapping[str, Any]) -> None:
        msg = fill(self.classes[key](), values)
        self.publishers[key].publish(msg)
        self.sent_by_topic[TOPICS[key].name] = self.sent_by_topic.get(TOPICS[key].name, 0) + 1
        self._log(key, msg, time.time_ns())

    # -- the Transport ------------------------------------------------------------------------------
    def start(self, now_s: float) -> None:
        self._t_start = now_s

    def _convert(self, key: str, msg: Any) -> Inbound:
        raise NotImplementedError

    def receive(self, now_s: float) -> Iterator[Inbound]:
        if self._t_start is None:
            self._t_start = now_s
        fault = self._check_graph(now_s)
        if fault is not None:
            yield fault
            return
        while True:
            try:
                key, msg, t_ns = self.inbox.popleft()
            except IndexError:
                return
            topic = TOPICS[key].name
            self.received_by_topic[topic] = self.received_by_topic.get(topic, 0) + 1
            self._log(key, msg, t_ns)
            try:
                inbound = self._convert(key, msg)
            except RosRejected as rej:
                self.rejected_by_topic[topic] = self.rejected_by_topic.get(topic, 0) + 1
                yield Inbound("rejected", reason=rej.reason, detail=str(rej), source=topic)
                continue
            except (TypeError, ValueError, AttributeError) as exc:
                self.rejected_by_topic[topic] = self.rejected_by_topic.get(topic, 0) + 1
                yield Inbound("rejected", reason="decode", detail=f"{topic}: {type(exc).__name__}: {exc}", source=topic)
                continue
            yield inbound

    def report(self) -> dict[str, Any]:
        keys = (*self.subscribed, *self.publishers)
        out: dict[str, Any] = {
            "transport": "ros2",
            "ros2": {
                "node": self.node_fqn,
                "domain_id": self._node.domain_id,
                "rmw": _rmw(),
                "topics": {TOPICS[k].name: {"type": TOPICS[k].type, "qos": QOS[TOPICS[k].qos].describe(),
                                            "direction": "subscribed" if k in self.subscribed else "published"}
                           for k in keys},
                "received_by_topic": dict(sorted(self.received_by_topic.items())),
                "rejected_by_topic": dict(sorted(self.rejected_by_topic.items())),
                "sent_by_topic": dict(sorted(self.sent_by_topic.items())),
                "qos_events": {k: dict(sorted(v.items())) for k, v in self.qos_events.items()},
                "mismatches": list(dict.fromkeys(self._mismatch)),
            },
        }
        if self.mcap is not None:
            out["mcap"] = self.mcap.summary()
        return out

    def close(self) -> None:
        self._node.close()


def _rmw() -> str:
    try:
        from rclpy.utilities import get_rmw_implementation_identifier

        return str(get_rmw_implementation_identifier())
    except Exception:  # noqa: BLE001 - only for the report
        return "unknown"


# --------------------------------------------------------------------------------------------------
# the runner's side
# --------------------------------------------------------------------------------------------------
#: The robot's topics the runner reads (every one needs a publisher by the end of the start-up time).
RUNNER_SUBSCRIBES: tuple[str, ...] = ("imu", "joint_states", *(f"wheel_load_{leg}" for leg in LEG_NAMES), "odom",
                                      "vcu_status")
RUNNER_PUBLISHES: tuple[str, ...] = ("commands", "mode_request", "runner_state")


class Ros2RunnerTransport(_Ros2Transport):
    """The runner on ROS 2 (module docstring): reads the robot's topics, publishes the commands, the mode request
    and the heartbeat. ``parameters``: ``{name: (value, description)}``, declared read-only on the node (the
    controller's and the runner's)."""

    def __init__(self, dbc: WheelLegDbc, *, node_name: str = "wheelleg_deploy", mcap: Any = None,
                 parameters: Mapping[str, tuple[Any, str]] | None = None, startup_s: float | None = 2.0):
        super().__init__(dbc, node_name, use_sim_time=True, subscribe=RUNNER_SUBSCRIBES, publish=RUNNER_PUBLISHES,
                         mcap=mcap, parameters=parameters, startup_s=startup_s, expect_publishers=RUNNER_SUBSCRIBES)
        self._flags: dict[str, int] = {}
        self._loads: dict[str, dict[str, float]] = {"LOAD_Front": {}, "LOAD_Rear": {}}
        self._si_speed = dbc.si_per_unit(CMD_MESSAGE, SPEED_COMMAND_SIGNALS[0])

    def _convert(self, key: str, msg: Any) -> Inbound:
        topic = TOPICS[key].name
        if key == "imu":
            parts = imu_values(self.dbc, msg, topic)
        elif key == "joint_states":
            parts = joint_values(self.dbc, msg, self._flags, topic)
        elif key.startswith("wheel_load_"):
            m, signal, value = wheel_load_value(self.dbc, msg, key[len("wheel_load_"):], topic)
            pending = self._loads[m]
            pending[signal] = value
            parts = []
            if len(pending) == 2:  # both wheels of the DBC message have reported since it was last complete
                parts = [(m, dict(pending))]
                pending.clear()
        elif key == "odom":
            parts = odom_values(self.dbc, msg, topic)
        elif key == "vcu_status":
            parts, flags = vcu_status_values(self.dbc, msg, topic)
            self._flags = flags
        else:  # pragma: no cover - only subscribed topics arrive
            raise RosRejected("decode", topic, "not a topic the runner reads")
        return Inbound("message", parts=tuple((m, v, None) for m, v in parts), source=topic)

    def send(self, message: str, values: Mapping[str, float], now_s: float) -> None:
        if message == CMD_MESSAGE:
            self._publish("commands", command_message([float(values[s]) * self._si_speed
                                                       for s in SPEED_COMMAND_SIGNALS]))
        elif message == CONTROL_MESSAGE:
            self._publish("mode_request", {"data": int(values["PC_ModeRequest"])})
        elif message == HEARTBEAT_MESSAGE:
            self._publish("runner_state", {"data": int(values["PC_RunnerState"])})
        else:
            raise ValueError(f"the runner sends no {message}")


# --------------------------------------------------------------------------------------------------
# the robot's side
# --------------------------------------------------------------------------------------------------
ROBOT_SUBSCRIBES: tuple[str, ...] = ("commands", "mode_request", "runner_state", "cmd_vel")


class Ros2RobotTransport(_Ros2Transport):
    """The simulated robot on ROS 2 (module docstring): publishes the sensors, the VCU's status, ``/clock`` (and
    ``/tf`` where ``tf2_msgs`` imports); reads the commands, the mode requests, the runner's heartbeat and the
    drive command. ``sim_time``: the robot's simulation time (s); ``extras``: what the simulation adds (pose,
    wheel joints, the attitude sensor's noise); ``on_drive``: takes the drive speed (m/s) of a ``cmd_vel`` or raises
    ValueError (the in-situ robot has no driver)."""

    def __init__(self, dbc: WheelLegDbc, *, node_name: str = "wheelleg_sim_robot", mcap: Any = None,
                 sim_time: Callable[[], float] | None = None, extras: Callable[[], RobotExtras] | None = None,
                 on_drive: Callable[[float], None] | None = None):
        self.tf = tf_available()
        publish = ("clock", "imu", "joint_states", *(f"wheel_load_{leg}" for leg in LEG_NAMES), "odom",
                   *(("tf",) if self.tf else ()), "vcu_status")
        super().__init__(dbc, node_name, use_sim_time=False, subscribe=ROBOT_SUBSCRIBES, publish=publish, mcap=mcap)
        self.view = RosView(dbc, extras)
        self.sim_time = sim_time
        self.on_drive = on_drive
        self.drive_commands = 0
        self.send_failures = 0
        self._mcap_tf = mcap is not None and not self.tf  # /tf to the log only

    def _convert(self, key: str, msg: Any) -> Inbound:
        topic = TOPICS[key].name
        if key == "commands":
            parts = command_values(self.dbc, msg, topic)
        elif key == "mode_request":
            parts = uint_values(self.dbc, msg, CONTROL_MESSAGE, "PC_ModeRequest", topic)
        elif key == "runner_state":
            parts = uint_values(self.dbc, msg, HEARTBEAT_MESSAGE, "PC_RunnerState", topic)
        elif key == "cmd_vel":
            v = drive_speed(msg, topic)
            if self.on_drive is None:
                raise RosRejected("unsupported", topic, "this robot takes no drive command")
            try:
                self.on_drive(v)
            except ValueError as exc:
                raise RosRejected("unsupported", topic, str(exc)) from None
            self.drive_commands += 1
            parts = []
        else:  # pragma: no cover
            raise RosRejected("decode", topic, "not a topic the robot reads")
        return Inbound("message", parts=tuple((m, v, None) for m, v in parts), source=topic)

    def send(self, message: str, values: Mapping[str, float], now_s: float) -> None:
        self.view.add(message, values)  # gathered; published at flush

    def flush(self, now_s: float) -> None:
        t = self.sim_time() if self.sim_time is not None else now_s
        items = self.view.flush(t)
        if not items:
            return
        for key, values in [("clock", clock_message(t)), *items]:
            if key == "tf" and not self.tf:
                if self._mcap_tf:
                    tp = TOPICS["tf"]
                    self.mcap.write(tp.name, tp.type, values, time.time_ns())
                continue
            try:
                self._publish(key, values)
            except self.send_errors:  # a node whose middleware fails stays silent, as a CAN node's transceiver
                self.send_failures += 1

    def report(self) -> dict[str, Any]:
        out = super().report()
        out["ros2"]["drive_commands"] = self.drive_commands
        out["ros2"]["send_failures"] = self.send_failures
        out["ros2"]["tf"] = "published" if self.tf else "MCAP log only (tf2_msgs does not import)"
        return out


def list_topics(wait_s: float, sleep: Callable[[float], None] = time.sleep) -> dict[str, dict[str, Any]]:
    """The graph's topics after ``wait_s`` of discovery: ``{name: {"types", "publishers", "subscribers"}}`` (nodes
    by fully qualified name; this lister itself, ``/rosout`` and ``/parameter_events`` left out)."""
    node = _Ros2Node("wheelleg_topics", use_sim_time=False)
    try:
        node.start()
        sleep(wait_s)
        n = node.node
        own = n.get_name()
        out: dict[str, dict[str, Any]] = {}
        for name, types in sorted(n.get_topic_names_and_types()):
            if name in ("/rosout", "/parameter_events"):
                continue

            def fqn(infos: list) -> list[str]:
                return sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos if i.node_name != own)

            out[name] = {"types": list(types), "publishers": fqn(n.get_publishers_info_by_topic(name)),
                         "subscribers": fqn(n.get_subscriptions_info_by_topic(name))}
        return out
    finally:
        node.close()


__all__ = ["ROS2_INSTALL", "list_topics", "Ros2RobotTransport", "Ros2RunnerTransport", "fill", "import_rclpy", "msg_class",
           "qos_profile", "tf_available"]
