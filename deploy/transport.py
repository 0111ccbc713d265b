"""The transport: how the runner and the simulated robot exchange the robot's messages (CAN, or ROS 2).

The runner (:class:`wheelleg.deploy.runner.Runner`) and the simulated robot (:class:`wheelleg.deploy.sim_robot.SimRobot`)
each have **one** core, written against the DBC's messages as signal dictionaries (``{"IMU_Pitch": 1.25, ...}``,
the DBC's units). A :class:`Transport` is the part they are given that carries those messages:

- :class:`CanTransport` (the primary path): frames on a python-can bus, encoded and decoded with the DBC (length,
  CRC-8, range, alive counters); byte for byte the traffic of the runner and the robot before the transport was a
  part of its own.
- :class:`wheelleg.deploy.ros2.Ros2RunnerTransport` and :class:`wheelleg.deploy.ros2.Ros2RobotTransport`: the same
  messages on ROS 2 topics (``sensor_msgs/Imu``, ``sensor_msgs/JointState``, ...; ``docs/ros2.md``), rclpy imported
  only there.

``receive`` yields one :class:`Inbound` per thing received (a CAN frame, a ROS 2 message): what to count it as
(``message``: decoded, for the core to check and use; ``ignored`` / ``rejected`` with the reason; ``error_frame``;
``receive_failed``, which ends the drain; ``fault``: the transport itself cannot go on, ``reason`` the safe stop's
cause, e.g. a ROS 2 topic of the wrong type). A ROS 2 message may carry several DBC messages at once (an ``Imu``:
``IMU_Attitude`` and ``IMU_Rates``): its ``parts``. ``send`` carries one DBC message; ``flush`` ends a batch of sends
(a ROS 2 transport publishes the messages it gathered, e.g. one ``JointState`` from six DBC messages).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import can

from wheelleg.deploy.bus import BusLike
from wheelleg.deploy.dbc import FrameRejected, WheelLegDbc

#: What an :class:`Inbound` is counted as.
INBOUND_KINDS: tuple[str, ...] = ("message", "ignored", "rejected", "error_frame", "receive_failed", "fault")


@dataclass(frozen=True)
class Inbound:
    """One thing received: a CAN frame or a ROS 2 message, and what it is.

    ``parts``: the DBC messages it carries, ``(message, values, alive counter or None)``; ``reason``: why it is
    ignored or rejected (``dbc.IGNORE_REASONS``, ``dbc.FrameRejected`` reasons and the ROS 2 ones); ``detail``: a
    line for the report (error frames, receive failures, rejections)."""

    kind: str
    parts: tuple[tuple[str, dict[str, float], int | None], ...] = ()
    reason: str = ""
    detail: str = ""
    source: str = ""  # the topic (ROS 2) or "" (CAN)


class Transport(ABC):
    """What the runner and the simulated robot are given to exchange the DBC's messages (module docstring)."""

    #: ``can`` or ``ros2`` (the report's ``transport``).
    name: str = ""
    #: Exceptions of ``send`` that mean the message did not go out (the runner: safe stop ``send_failed``).
    send_errors: tuple[type[BaseException], ...] = (OSError,)

    @abstractmethod
    def receive(self, now_s: float) -> Iterator[Inbound]:
        """Everything received since the last call, oldest first, without blocking."""

    @abstractmethod
    def send(self, message: str, values: Mapping[str, float], now_s: float) -> None:
        """Send one DBC message (raises one of :attr:`send_errors` when it cannot; ``EncodeRefused`` when it may
        not be encoded)."""

    def start(self, now_s: float) -> None:
        """The run starts at ``now_s`` (the start-up time of a ROS 2 transport's checks runs from here)."""

    def flush(self, now_s: float) -> None:
        """End a batch of :meth:`send` calls (nothing on CAN: every frame has gone out)."""

    def report(self) -> dict[str, Any]:
        """The transport's own figures for the run report (nothing on CAN: its report is the frames')."""
        return {}

    def close(self) -> None:
        """Release what the transport opened (not the bus it was given)."""


class CanTransport(Transport):
    """DBC frames on a python-can bus: the runner's side (``pc=True``) or the robot's (``pc=False``).

    ``count_failed_sends``: the alive counter moves on even when a send fails (the simulated robot's nodes: a frame
    lost at the transceiver is a gap the receiver counts); the runner's counter moves only with a frame sent."""

    name = "can"
    send_errors = (can.CanError, OSError)

    def __init__(self, bus: BusLike, dbc: WheelLegDbc, *, pc: bool, count_failed_sends: bool = False,
                 tap: Any = None):
        self.bus = bus
        self.dbc = dbc
        self.pc = pc
        self.count_failed_sends = count_failed_sends
        self.tap = tap  # a wheelleg.deploy.mcap_log.McapTap: the traffic's ROS 2 view into an MCAP log
        self._tx_counter: dict[str, int] = {}

    def receive(self, now_s: float) -> Iterator[Inbound]:
        while True:
            try:
                msg = self.bus.recv(timeout=0.0)
            except (can.CanError, OSError) as exc:
                yield Inbound("receive_failed", detail=f"receive failed: {type(exc).__name__}: {exc}")
                return
            if msg is None:
                if self.tap is not None:
                    self.tap.flush(now_s)
                return
            if msg.is_error_frame:
                yield Inbound("error_frame", detail=f"error frame 0x{msg.arbitration_id:X} received")
                continue
            ignored = self.dbc.ignore_reason(msg, pc=self.pc)
            if ignored is not None:
                yield Inbound("ignored", reason=ignored)
                continue
            try:
                d = self.dbc.decode(msg)
            except FrameRejected as rej:
                yield Inbound("rejected", reason=rej.reason, detail=str(rej))
                continue
            if self.tap is not None:
                self.tap.message(d.message, d.values, now_s)
            yield Inbound("message", parts=((d.message, d.values, d.counter),))

    def send(self, message: str, values: Mapping[str, float], now_s: float) -> None:
        counter = self._tx_counter.get(message, 0)
        msg = self.dbc.encode(message, values, counter, timestamp_s=now_s)
        if self.count_failed_sends:
            self._tx_counter[message] = (counter + 1) % 16
            self.bus.send(msg)
        else:
            self.bus.send(msg)
            self._tx_counter[message] = (counter + 1) % 16
        if self.tap is not None:
            self.tap.message(message, values, now_s)

    def flush(self, now_s: float) -> None:
        if self.tap is not None:
            self.tap.flush(now_s)

    def report(self) -> dict[str, Any]:
        return {} if self.tap is None else {"mcap": self.tap.log.summary()}


def as_transport(bus_or_transport: Any, dbc: WheelLegDbc, *, pc: bool, count_failed_sends: bool = False) -> Transport:
    """A :class:`Transport` as given, or a python-can bus wrapped in a :class:`CanTransport`."""
    if isinstance(bus_or_transport, Transport):
        return bus_or_transport
    return CanTransport(bus_or_transport, dbc, pc=pc, count_failed_sends=count_failed_sends)


__all__ = ["INBOUND_KINDS", "CanTransport", "Inbound", "Transport", "as_transport"]
