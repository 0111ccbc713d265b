"""The simulated robot on the bus: MuJoCo plays the sensors, the cylinders and the vehicle controller (VCU).

:class:`SimRobot` publishes every sensor frame of the DBC at its cycle time and obeys the command frames as
the robot's vehicle controller would:

- **states** DISABLED -> ENABLED (on ``PC_ModeRequest = ENABLE`` with a fresh PC heartbeat) -> ARMED (on a
  *rising edge* to ``ARM``, from ENABLED, with every speed command zero). Speed commands move the cylinders
  only while ARMED: no motion until armed.
- **command timeout**: armed and no valid ``PC_CylinderCmd`` for 3 cycles -> cylinders stopped, disarmed
  (ENABLED), ``VCU_FaultCmdTimeout``.
- **heartbeat timeout**: no ``PC_Heartbeat`` for 3 cycles -> DISABLED, ``VCU_FaultHeartbeatLost``.
- **tip-over / body strike** in the simulation -> FAULT (latched), ``VCU_FaultTipOver``.
- its own heartbeat: ``VCU_Status`` cyclically and on every change.

Command frames are validated exactly as the runner validates sensor frames (checksum, counter, range); a
bad one is ignored, counted and flagged (``VCU_FaultBadFrame``). Frames that are not the robot's to read
(29-bit IDs, including the PC's IDs 0x050-0x052 sent as extended IDs, CAN FD, IDs not in the DBC, the robot's
own messages, error frames) are ignored and counted by reason; every received frame is counted once as
ignored, rejected or accepted.

The physics is a :class:`Plant`: :class:`EnvPlant` wraps a Gymnasium env (``WheelLeg-InSitu-v0`` by default)
and steps it one control period at a time with the commanded speeds, exactly as ``env.step`` would in
in-process evaluation; tests may plug in lighter plants. :meth:`SimRobot.advance_to` is the one stepping code
path: lock-step runs call it from the runner's clock, :meth:`SimRobot.run_realtime` calls it on the wall clock.
"""

from __future__ import annotations

from collections import deque

import math
import threading
import time
from contextlib import nullcontext as _NoGc
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from wheelleg.deploy.bus import BusLike
from wheelleg.deploy.clock import Clock
from wheelleg.deploy.dbc import (
    CMD_MESSAGE,
    CONTROL_MESSAGE,
    HEARTBEAT_MESSAGE,
    LEG_TAGS,
    PC_NODE,
    SPEED_COMMAND_SIGNALS,
    VCU_STATUS_MESSAGE,
    FrameRejected,
    IgnoredFrames,
    ModeRequest,
    VcuState,
    WheelLegDbc,
    cylinder_message,
    load_dbc,
)
from wheelleg.deploy.realtime import TickGc, TickTiming
from wheelleg.deploy.safety import STALE_CYCLES, CounterTracker
from wheelleg.deploy.transport import Transport, as_transport
from wheelleg_env.geometry import LEG_NAMES
from wheelleg_env.sensors import SensorFrame

#: A cylinder this close to a stroke end reports AtMin / AtMax (m).
END_SWITCH_M = 0.0005


class Plant(Protocol):
    """The robot's physics as the simulated VCU drives it."""

    dt_s: float
    cylinder_stroke_m: tuple[float, float]
    fault: str  # "" while healthy, else why the VCU must latch FAULT (e.g. "tip_over")

    def reset(self) -> SensorFrame: ...

    def step(self, speeds_m_s: np.ndarray) -> SensorFrame: ...


class EnvPlant:
    """A wheel-leg Gymnasium env as the plant: one ``env.step`` per control period."""

    def __init__(
        self,
        env_id: str = "WheelLeg-InSitu-v0",
        case: str | None = "table3-1",
        seed: int | None = 0,
        record: bool = False,
        **env_kwargs: Any,
    ):
        import gymnasium as gym

        import wheelleg_env  # noqa: F401  (registers the envs)

        if case is not None:
            env_kwargs.setdefault("case", case)
        if env_id == "WheelLeg-InSitu-v0":
            env_kwargs.setdefault("duration_s", 120.0)  # the VCU, not the episode, decides when motion ends
        self.env = gym.make(env_id, **env_kwargs)
        self.unwrapped = self.env.unwrapped
        self.robot = self.unwrapped.robot
        self.dt_s = float(self.unwrapped.dt)
        self.cylinder_stroke_m = self.robot.stroke_m
        self.seed = seed
        self.fault = ""
        self.record = record
        self.observations: list[np.ndarray] = []  # the env's own observation after reset and each step
        self.true_attitude_rad = np.zeros(3)  # roll, pitch, yaw of the body (not the bus)
        self.time_s = 0.0

    def _frame(self) -> SensorFrame:
        """What the robot's sensors read: MuJoCo's read-out for the ideal robot; for the robot as built (a realism
        model), the env's own sensed frame, with its sensor errors, as old as its sensor latency."""
        from wheelleg_env.sensors import raw_to_frame, read_mujoco

        u = self.unwrapped
        real = getattr(u, "_real", None)
        if real is None:
            return read_mujoco(u.data, u.index)
        self._sensed.append(raw_to_frame(np.array(u._raw), float(u.data.time)))
        while len(self._sensed) > real.latency_steps + 1:
            self._sensed.popleft()
        return self._sensed[0]

    def reset(self) -> SensorFrame:
        self._sensed: deque[SensorFrame] = deque()
        obs, info = self.env.reset(seed=self.seed)
        self.fault = ""
        self.true_attitude_rad = np.asarray(info["true_attitude"], dtype=float)
        self.observations = [obs.copy()] if self.record else []
        self.time_s = 0.0
        return self._frame()

    def step(self, speeds_m_s: np.ndarray) -> SensorFrame:
        action = np.asarray(speeds_m_s, dtype=float) / self.robot.cylinder_speed_limit_m_s
        obs, _, terminated, _, info = self.env.step(action)
        if self.record:
            self.observations.append(obs.copy())
        self.true_attitude_rad = np.asarray(info["true_attitude"], dtype=float)
        self.time_s += self.dt_s
        if terminated and not self.fault:
            self.fault = str(info.get("termination") or "terminated")
        return self._frame()

    def extras(self) -> Any:
        """What a ROS 2 robot publishes beyond the bus (:class:`wheelleg.deploy.ros2_msgs.RobotExtras`): the body's
        pose (the free joint's), the wheels' joint angles and speeds, the attitude sensor's nominal noise."""
        from wheelleg.deploy.ros2_msgs import RobotExtras

        u = self.unwrapped
        if getattr(self, "_wheel_adr", None) is None:
            import mujoco

            from wheelleg_env.names import wheel_joint

            ids = [mujoco.mj_name2id(u.model, mujoco.mjtObj.mjOBJ_JOINT, wheel_joint(leg)) for leg in LEG_NAMES]
            self._wheel_adr = ([int(u.model.jnt_qposadr[i]) for i in ids], [int(u.model.jnt_dofadr[i]) for i in ids]) \
                if all(i >= 0 for i in ids) else ([], [])
            self._free = int(u.model.njnt) > 0 and int(u.model.jnt_type[0]) == int(mujoco.mjtJoint.mjJNT_FREE)
        qadr, dadr = self._wheel_adr
        d = u.data
        pose = None
        if self._free:
            w, x, y, z = (float(v) for v in d.qpos[3:7])
            pose = ((float(d.qpos[0]), float(d.qpos[1]), float(d.qpos[2])), (x, y, z, w))
        real = getattr(u, "realism", None)
        noise = float(real["imu_noise_rad"].value) if real is not None and "imu_noise_rad" in real.params else 0.0
        return RobotExtras(
            pose=pose,
            wheel_position_rad=tuple(float(d.qpos[a]) for a in qadr) if qadr else None,
            wheel_velocity_rad_s=tuple(float(d.qvel[a]) for a in dadr) if dadr else None,
            attitude_noise_rad=noise,
        )

    def set_drive_speed(self, speed_m_s: float) -> None:
        """The course driver's speed set-point (m/s); ValueError where the env has no driver (in situ)."""
        u = self.unwrapped
        if not hasattr(u, "speed_m_s"):
            raise ValueError(f"{self.env.spec.id if self.env.spec else type(u).__name__} has no driver (in situ: the "
                             "wheels are held); run sim-robot --env course to drive")
        u.speed_m_s = float(speed_m_s)

    def close(self) -> None:
        self.env.close()


@dataclass
class SimStats(IgnoredFrames):
    frames_sent: int = 0
    frames_received: int = 0
    frames_accepted: int = 0
    frames_rejected: int = 0
    send_failures: int = 0
    receive_failures: int = 0
    rejected_by_reason: dict[str, int] = field(default_factory=dict)
    commands_applied: int = 0
    cmd_timeouts: int = 0
    heartbeat_losses: int = 0
    steps: int = 0
    state_changes: list[tuple[float, str]] = field(default_factory=list)
    cylinders_stopped_at_s: list[tuple[float, str]] = field(default_factory=list)


class SimRobot:
    """The simulated robot and its vehicle controller on ``bus`` (see the module docstring).

    ``bus``: the transport (:class:`wheelleg.deploy.transport.Transport`: CAN, ROS 2) or a python-can bus, carried by
    a :class:`~wheelleg.deploy.transport.CanTransport`; the vehicle controller is the same on every transport.
    """

    def __init__(
        self,
        bus: BusLike | Transport,
        plant: Plant,
        dbc: WheelLegDbc | None = None,
        *,
        start_time_s: float = 0.0,
        stale_cycles: float = STALE_CYCLES,
    ):
        self.plant = plant
        self.dbc = dbc or load_dbc()
        self.transport = as_transport(bus, self.dbc, pc=False, count_failed_sends=True)
        self.bus = getattr(self.transport, "bus", None)  # the python-can bus under a CAN transport
        self.time_s = float(start_time_s)
        self._t0 = self.time_s
        self.cmd_timeout_s = stale_cycles * self.dbc.cycle_time_s(CMD_MESSAGE)
        self.heartbeat_timeout_s = stale_cycles * self.dbc.cycle_time_s(HEARTBEAT_MESSAGE)
        self.state = VcuState.DISABLED
        self.faults = {name: 0 for name in ("cmd_timeout", "heartbeat_lost", "bad_frame", "cylinder", "tip_over")}
        self.cmd_speed_m_s = np.zeros(4)
        self.applied_speed_m_s = np.zeros(4)
        self._t_cmd: float | None = None
        self._t_heartbeat: float | None = None
        self._last_request: ModeRequest | None = None
        self._published = self.dbc.messages_from(exclude=PC_NODE)  # every node's messages but the PC's
        self._rx_counters = CounterTracker()
        self._next_due: dict[str, float] = {}
        self._status_dirty = False
        self.frame: SensorFrame | None = None
        self.transport_fault = ""  # why the transport could not go on (the robot then stays DISABLED)
        self.stats = SimStats()
        self._si_speed = self.dbc.si_per_unit(CMD_MESSAGE, SPEED_COMMAND_SIGNALS[0])

    # ----------------------------------------------------------------------------------------------
    # life cycle
    # ----------------------------------------------------------------------------------------------
    def start(self) -> None:
        """Reset the plant and publish every frame once (time ``start_time_s``)."""
        self.frame = self.plant.reset()
        self.transport.start(self.time_s)
        # inside a real-time loop's collector (``wheelleg sim-robot``): the reset's objects are start-up too, frozen
        # before the first frame goes out, so that neither the first full pass between ticks scans them nor
        # freezing them later leaves a gap after the first frames (a runner already listening would judge it stale)
        TickGc.freeze_if_held()
        for name in self._published:
            self._next_due[name] = self.time_s
        self._publish_due(self.time_s)

    def advance_to(self, t_s: float) -> None:
        """Handle the received commands, then step the plant (one control period at a time) up to ``t_s``,
        publishing the frames that fall due."""
        if self.frame is None:
            raise RuntimeError("SimRobot.start() must be called before advance_to()")
        self._receive()
        if self._status_dirty:  # a state change is announced at once, not at the next cycle
            self._send(VCU_STATUS_MESSAGE, self._values()[VCU_STATUS_MESSAGE], self.time_s)
            self.transport.flush(self.time_s)
            self._status_dirty = False
        dt = self.plant.dt_s
        while self.time_s + dt <= t_s + 1e-9:
            self._update_vcu(self.time_s)
            armed = self.state == VcuState.ARMED
            speeds = self.cmd_speed_m_s.copy() if armed else np.zeros(4)
            if np.any(self.applied_speed_m_s != 0) and not np.any(speeds != 0):
                self.stats.cylinders_stopped_at_s.append((self.time_s, self.state.name))
            self.applied_speed_m_s = speeds
            self.frame = self.plant.step(speeds)
            self.stats.steps += 1
            self.time_s = self._t0 + self.stats.steps * dt  # on the grid, no accumulated rounding
            if self.plant.fault and self.state != VcuState.FAULT:
                self.faults["tip_over"] = 1
                self._set_state(VcuState.FAULT, self.time_s)
            self._publish_due(self.time_s)

    def run_realtime(
        self, clock: Clock, stop: threading.Event, duration_s: float | None = None, on_step: Any = None,
        gc_between_steps: bool = True,
    ) -> None:
        """Run on a real clock until ``stop`` is set or ``duration_s`` has passed.

        The collector is frozen after start-up and run between steps (:class:`wheelleg.deploy.realtime.TickGc`), and
        the loop's timing is kept for the report (``timing``).
        """
        self.timing = TickTiming(self.plant.dt_s)
        tick_gc = TickGc() if gc_between_steps else None
        with tick_gc if tick_gc is not None else _NoGc():
            if tick_gc is not None:
                tick_gc.freeze_now()  # start-up out of every later pass (cheap where start() froze it already)
            if self.stats.steps == 0:
                # nothing stepped yet: the robot's time starts now, after the collector's start-up pass (else
                # its first step would catch up on that pass, and judge the PC's first heartbeat stale)
                shift = max(0.0, clock.now_s() - self.time_s)
                self.time_s += shift
                self._t0 += shift
                self._next_due = {name: due + shift for name, due in self._next_due.items()}
            t0 = self.time_s
            # what the time between two stepping ticks went to, for the report's stalls: this loop's work (the
            # last stepping tick's and the passes since with nothing due), its collector, and how late its sleeps
            # woke (the scheduler's share: a loop that should have run and did not)
            work = gc_s = wake_late = 0.0
            while not stop.is_set():
                now = clock.now_s()
                if duration_s is not None and now - t0 >= duration_s:
                    break
                steps, first_due = self.stats.steps, self.time_s + self.plant.dt_s
                c0 = time.perf_counter()
                self.advance_to(now)
                if on_step is not None:
                    on_step()
                c1 = time.perf_counter()
                if self.stats.steps > steps:  # stepped: lateness against the first period that fell due
                    self.timing.tick(now, first_due, c1 - c0, {"work": work, "gc": gc_s, "wake_late": wake_late})
                    work, gc_s, wake_late = c1 - c0, 0.0, 0.0
                else:
                    work += c1 - c0
                if tick_gc is not None:
                    tick_gc.between_ticks()
                    gc_s += time.perf_counter() - c1
                target = min(self.time_s + self.plant.dt_s, now + 0.005)
                clock.sleep_until(target)
                wake_late += max(0.0, clock.now_s() - target)
        self.gc = tick_gc

    # ----------------------------------------------------------------------------------------------
    # the VCU
    # ----------------------------------------------------------------------------------------------
    def _set_state(self, state: VcuState, t_s: float) -> None:
        if state != self.state:
            self.state = state
            self.stats.state_changes.append((t_s, state.name))
            self._status_dirty = True

    def _heartbeat_fresh(self, t_s: float) -> bool:
        return self._t_heartbeat is not None and t_s - self._t_heartbeat <= self.heartbeat_timeout_s + 1e-9

    def _update_vcu(self, t_s: float) -> None:
        if self.state in (VcuState.ENABLED, VcuState.ARMED) and not self._heartbeat_fresh(t_s):
            self.faults["heartbeat_lost"] = 1
            self.stats.heartbeat_losses += 1
            self.cmd_speed_m_s[:] = 0.0
            self._set_state(VcuState.DISABLED, t_s)
        if self.state == VcuState.ARMED and (self._t_cmd is None or t_s - self._t_cmd > self.cmd_timeout_s + 1e-9):
            self.faults["cmd_timeout"] = 1
            self.stats.cmd_timeouts += 1
            self.cmd_speed_m_s[:] = 0.0
            self._set_state(VcuState.ENABLED, t_s)

    def _on_mode_request(self, request: ModeRequest, t_s: float) -> None:
        rising = request != self._last_request
        self._last_request = request
        if self.state == VcuState.FAULT:
            return  # latched
        if self.transport_fault and request != ModeRequest.DISABLE:
            return  # the transport failed: no enabling, no arming
        if request == ModeRequest.DISABLE:
            self.cmd_speed_m_s[:] = 0.0
            before = dict(self.faults)
            self.faults.update(cmd_timeout=0, heartbeat_lost=0, bad_frame=0)
            self._status_dirty |= self.faults != before
            self._set_state(VcuState.DISABLED, t_s)
        elif request == ModeRequest.ENABLE:
            if self.state == VcuState.ARMED:
                self.cmd_speed_m_s[:] = 0.0
                self._set_state(VcuState.ENABLED, t_s)
            elif self.state == VcuState.DISABLED and self._heartbeat_fresh(t_s):
                self._set_state(VcuState.ENABLED, t_s)
        elif request == ModeRequest.ARM:
            if (
                rising
                and self.state == VcuState.ENABLED
                and self._heartbeat_fresh(t_s)
                and not np.any(self.cmd_speed_m_s != 0)
            ):
                self._t_cmd = t_s  # the command timeout starts at arming
                self.faults["cmd_timeout"] = 0
                self._set_state(VcuState.ARMED, t_s)

    def _receive(self) -> None:
        t = self.time_s
        for inbound in self.transport.receive(t):
            if inbound.kind == "receive_failed":
                self.stats.receive_failures += 1
                return
            if inbound.kind == "fault":  # the transport cannot go on (a ROS 2 topic of the wrong type): stop
                if not self.transport_fault:
                    self.transport_fault = f"{inbound.reason}: {inbound.detail}"
                    self.cmd_speed_m_s[:] = 0.0
                    if self.state in (VcuState.ENABLED, VcuState.ARMED):
                        self._set_state(VcuState.DISABLED, t)
                return
            self.stats.frames_received += 1
            if inbound.kind in ("ignored", "error_frame"):
                self.stats.ignore(inbound.reason or "error_frame")
                continue
            try:
                if inbound.kind == "rejected":
                    raise FrameRejected(inbound.reason, "", inbound.detail)
                for message, _, counter in inbound.parts:
                    if counter is not None:
                        self._rx_counters.accept(message, counter)
            except FrameRejected as rej:
                self.stats.frames_rejected += 1
                self.stats.rejected_by_reason[rej.reason] = self.stats.rejected_by_reason.get(rej.reason, 0) + 1
                self._status_dirty |= not self.faults["bad_frame"]
                self.faults["bad_frame"] = 1
                continue
            self.stats.frames_accepted += 1
            for message, values, _ in inbound.parts:
                self._on_message(message, values, t)

    def _on_message(self, message: str, values: dict[str, float], t: float) -> None:
        if message == CMD_MESSAGE:
            self.cmd_speed_m_s = np.array([values[s] for s in SPEED_COMMAND_SIGNALS]) * self._si_speed
            self._t_cmd = t
            self.stats.commands_applied += 1
        elif message == CONTROL_MESSAGE:
            self._on_mode_request(ModeRequest(int(values["PC_ModeRequest"])), t)
        elif message == HEARTBEAT_MESSAGE:
            self._t_heartbeat = t

    # ----------------------------------------------------------------------------------------------
    # publishing
    # ----------------------------------------------------------------------------------------------
    def _values(self) -> dict[str, dict[str, float]]:
        f = self.frame
        assert f is not None
        values = self.dbc.sensor_frame_to_signals(f)
        values["IMU_Attitude"]["IMU_AttitudeValid"] = 1
        lo, hi = self.plant.cylinder_stroke_m
        enabled = int(self.state in (VcuState.ENABLED, VcuState.ARMED))
        for i, tag in enumerate(LEG_TAGS):
            v = values[cylinder_message(tag)]
            v[f"CYL_{tag}_Enabled"] = enabled
            v[f"CYL_{tag}_Fault"] = 0
            v[f"CYL_{tag}_AtMin"] = int(f.cylinder_length_m[i] <= lo + END_SWITCH_M)
            v[f"CYL_{tag}_AtMax"] = int(f.cylinder_length_m[i] >= hi - END_SWITCH_M)
        values[VCU_STATUS_MESSAGE] = {
            "VCU_State": int(self.state),
            "VCU_FaultCmdTimeout": self.faults["cmd_timeout"],
            "VCU_FaultHeartbeatLost": self.faults["heartbeat_lost"],
            "VCU_FaultBadFrame": self.faults["bad_frame"],
            "VCU_FaultCylinder": self.faults["cylinder"],
            "VCU_FaultTipOver": self.faults["tip_over"],
        }
        return values

    def _publish_due(self, t_s: float) -> None:
        values = None
        for name in self._published:
            due = self._next_due[name] <= t_s + 1e-9
            if name == VCU_STATUS_MESSAGE and self._status_dirty:
                due = True
            if not due:
                continue
            if values is None:
                values = self._values()
            self._send(name, values[name], t_s)
            if self._next_due[name] <= t_s + 1e-9:
                cycle = self.dbc.cycle_time_s(name)
                self._next_due[name] = max(self._next_due[name] + cycle, t_s + 0.5 * cycle)
            if name == VCU_STATUS_MESSAGE:
                self._status_dirty = False
        if values is not None:
            self.transport.flush(t_s)

    def _send(self, name: str, values: dict[str, float], t_s: float) -> None:
        # a sensor saturates at its measurement range rather than sending an unencodable value
        try:
            self.transport.send(name, self.dbc.saturate(name, values), t_s)
        except self.transport.send_errors:  # a node whose transceiver fails just stays silent
            self.stats.send_failures += 1
            return
        self.stats.frames_sent += 1

    # ----------------------------------------------------------------------------------------------
    def report(self) -> dict[str, Any]:
        s = self.stats
        out: dict[str, Any] = {
            "time_s": self.time_s,
            "vcu_state": self.state.name,
            "faults": dict(self.faults),
            "frames_sent": s.frames_sent,
            "frames_received": s.frames_received,
            "frames_accepted": s.frames_accepted,
            "frames_rejected": s.frames_rejected,
            "rejected_by_reason": dict(s.rejected_by_reason),
            "frames_ignored": s.frames_ignored,
            "ignored_by_reason": dict(s.ignored_by_reason),
            "send_failures": s.send_failures,
            "commands_applied": s.commands_applied,
            "cmd_timeouts": s.cmd_timeouts,
            "heartbeat_losses": s.heartbeat_losses,
            "steps": s.steps,
            "state_changes": [{"time_s": t, "state": st} for t, st in s.state_changes],
        }
        out.update(self.transport.report())  # nothing over CAN; the ROS 2 transport's topics and QoS events
        if self.transport_fault:
            out["transport_fault"] = self.transport_fault
        timing = getattr(self, "timing", None)
        if timing is not None:
            out["timing"] = timing.report()
            gc_ = getattr(self, "gc", None)
            out["timing"]["gc"] = None if gc_ is None else {"collect_ms": gc_.collect_s.summary_ms()}
        true = getattr(self.plant, "true_attitude_rad", None)
        if true is not None:
            out["true_final_roll_deg"] = math.degrees(float(true[0]))
            out["true_final_pitch_deg"] = math.degrees(float(true[1]))
        return out


__all__ = ["SimRobot", "EnvPlant", "Plant", "SimStats"]
