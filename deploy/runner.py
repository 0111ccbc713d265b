"""The deploy runner: bus frames -> the controller's observation -> limited speed commands, at a fixed rate.

One :meth:`Runner.tick` per control period, on an injected clock (:mod:`wheelleg.deploy.clock`):

1. drain the bus: decode and validate each frame (checksum, range, alive counter, the sender's validity flag,
   plausibility); a bad frame is rejected and counted, never used; a bus error or an error frame is a fault;
2. health: any required message older than its limit (3 cycle times by default), the VCU's heartbeat lost,
   the VCU disarmed or in FAULT, a cylinder fault, SIGINT -> **safe stop** in this same tick: zero speed
   commands, then ``PC_ModeRequest = DISABLE``; the stop is latched for the rest of the run;
3. the observation, built by :class:`wheelleg_env.sensors.ObservationBuilder` from the decoded
   :class:`~wheelleg_env.sensors.SensorFrame` (the env's own code path, so a policy sees what it was trained on);
4. arming: zero commands while waiting for every sensor message, then ENABLE, then ARM once the VCU reports
   ENABLED; the controller runs only after the VCU reports ARMED;
5. the controller's action, through :class:`~wheelleg.deploy.safety.CommandLimiter` (speed limit, stroke
   ends, NaN/inf), rounded towards zero onto the DBC's step and strictly encoded.

A tick that ends after the next deadline counts as a loop overrun; missed deadlines are skipped (the next tick
runs at once, back on the grid).

Frames that are not the PC's to read (29-bit IDs, CAN FD, IDs not in the DBC, the PC's own messages) are
ignored and counted by reason (:data:`wheelleg.deploy.dbc.IGNORE_REASONS`); every received frame is counted exactly
once as ignored, rejected, accepted or an error frame. **Any exception** raised inside the loop (a tick, or
the clock, which in lock-step runs the simulated robot) ends in a safe stop ``internal_error`` with the
exception and where it was raised in the report: the loop never dies with the robot armed.

A controller whose action has a non-finite component is sent zero for that component; when that happens in
:attr:`RunnerConfig.nonfinite_limit_ticks` consecutive ticks (3 by default: 60 ms at 50 Hz, the VCU's own
command timeout) the run safe-stops with ``controller_fault``.

Real time: the collector is frozen after start-up and run between ticks (:class:`wheelleg.deploy.realtime.TickGc`), and
the report gives the tick period, its jitter, the lateness against the deadline and the compute time
(p50 / p99 / max, ``timing``; the controller's own share, ``timing.controller_ms``). Memory is bounded in runs of
any length: the commands (and, for tests, the observations) of the last :attr:`RunnerConfig.history_ticks` ticks are
kept, the timing is a fixed histogram.

The compute budget: a tick's compute is its wall time, measured on every clock. ``compute_overruns`` counts the ticks
whose compute exceeded the period and ``compute_p99_ms`` is its 99th percentile; when that is above the period the
report's ``compute_warning`` says so (``wheelleg deploy`` prints it on stderr). On the lock-step clock
(``deploy --sim``) a slow tick cannot make the loop late (simulated time waits for it), so ``loop_overruns`` stays 0
there: the compute budget is what says the controller would overrun on the robot.
"""

from __future__ import annotations

import math
import signal
import threading
import time
import traceback
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from wheelleg.deploy.bus import BusLike
from wheelleg.deploy.clock import Clock
from wheelleg.deploy.dbc import (
    CMD_MESSAGE,
    CONTROL_MESSAGE,
    HEARTBEAT_MESSAGE,
    LEG_TAGS,
    SENSOR_MESSAGES,
    SPEED_COMMAND_SIGNALS,
    VCU_FAULT_SIGNALS,
    VALIDITY_SIGNALS,
    VCU_STATUS_MESSAGE,
    EncodeRefused,
    FrameRejected,
    IgnoredFrames,
    ModeRequest,
    RunnerState,
    VcuState,
    WheelLegDbc,
    cylinder_message,
    load_dbc,
)
from wheelleg.deploy.realtime import Histogram, TickGc, TickTiming
from wheelleg.deploy.transport import Transport, as_transport
from wheelleg.deploy.safety import (
    STALE_CYCLES,
    CommandLimiter,
    CounterTracker,
    Plausibility,
    StalenessMonitor,
    quantize_toward_zero,
)
from wheelleg_env.geometry import GEOMETRY
from wheelleg_env.robot import RobotSpec
from wheelleg_env.sensors import ObservationBuilder, SensorFrame

#: Why a run can safe-stop.
SAFE_STOP_CAUSES: tuple[str, ...] = (
    "stale",  # a required sensor message older than its limit
    "vcu_heartbeat_lost",  # VCU_Status older than its limit
    "vcu_fault",  # the VCU reports FAULT
    "vcu_disarmed",  # the VCU left ARMED while the controller ran
    "cylinder_fault",  # a cylinder drive reports a fault
    "bus_error",  # receiving failed or an error frame arrived
    "send_failed",  # a frame could not be sent
    "encode_refused",  # a command could not be encoded (never expected: the limiter keeps it in range)
    "controller_error",  # predict raised or returned something that is not four numbers
    "controller_fault",  # the action was non-finite in nonfinite_limit_ticks consecutive ticks
    "internal_error",  # an exception inside the loop (the runner's own code, the clock, a recorder)
    "arm_timeout",  # no data or no arming within the arming timeout
    "sigint",  # Ctrl-C
    "stop_requested",  # Runner.request_stop()
    "topic_mismatch",  # ROS 2: a topic with an endpoint of another type, or incompatible QoS
    "no_publishers",  # ROS 2: no publisher on one of the robot's topics after the start-up time
)


@dataclass
class RunnerConfig:
    """How the runner runs (all times in s)."""

    rate_hz: float = 1.0 / GEOMETRY.control_period_s  # control rate; the period is the observation's dt
    duration_s: float | None = None  # seconds of control after arming; None: until stopped
    arm_timeout_s: float = 2.0  # from start to ARMED
    stale_cycles: float = STALE_CYCLES  # staleness limit of every required message, in its cycle times
    post_stop_s: float = 0.1  # after a stop, keep sending zero commands and DISABLE this long
    stroke_lookahead_s: float | None = None  # stroke-end look-ahead; default one control period
    record_observations: bool = False  # keep (time, observation) of the last history_ticks ticks (tests)
    handle_sigint: bool = True  # install a SIGINT handler (main thread only) that safe-stops
    nonfinite_limit_ticks: int = 3  # this many consecutive ticks with a non-finite action: controller_fault
    history_ticks: int = 3000  # commands (and recorded observations) kept: the last 60 s at 50 Hz
    gc_between_ticks: bool = True  # freeze the collector after start-up and collect between ticks

    def __post_init__(self) -> None:
        for name in ("nonfinite_limit_ticks", "history_ticks"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an int >= 1; got {v!r}")
        if not (1.0 <= self.rate_hz <= 1000.0):
            raise ValueError(f"rate_hz must be in [1, 1000] Hz; got {self.rate_hz}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"duration_s must be > 0 s (or None: until stopped); got {self.duration_s}")
        if not self.arm_timeout_s > 0:
            raise ValueError(f"arm_timeout_s must be > 0 s; got {self.arm_timeout_s}")


@dataclass
class SafeStop:
    cause: str
    detail: str
    time_s: float  # on the runner's clock
    tick: int
    state: str  # runner state when it happened


@dataclass
class RunStats(IgnoredFrames):
    ticks: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    frames_accepted: int = 0  # decoded, checked and used
    frames_rejected: int = 0
    rejected_by_reason: dict[str, int] = field(default_factory=dict)
    # frames_ignored / ignored_by_reason (IgnoredFrames): not the PC's to read: extended or FD frames, IDs not in
    # the DBC, the PC's own
    frames_lost: int = 0  # gaps in alive counters (dropped on the wire, or rejected)
    error_frames: int = 0
    send_failures: int = 0
    loop_overruns: int = 0
    missed_ticks: int = 0
    compute_overruns: int = 0  # ticks whose compute (wall time) exceeded the period, on any clock
    invalid_actions: int = 0  # ticks whose action was not four numbers
    nonfinite_components: int = 0  # NaN/inf action components (sent as zero)
    nonfinite_ticks: int = 0  # ticks with at least one such component
    internal_errors: int = 0  # exceptions caught inside the loop (each ends or has ended the run)
    saturated_components: int = 0  # components clamped to the speed limit
    stroke_limited_components: int = 0  # components cut at a stroke end
    tick_compute_s_max: float = 0.0  # wall time of the slowest tick (measurement only)
    safe_stops: list[SafeStop] = field(default_factory=list)


class Runner:
    """Runs ``controller`` on the robot behind ``bus`` (see the module docstring).

    ``bus`` is the transport (:class:`wheelleg.deploy.transport.Transport`: CAN, ROS 2) or a python-can bus, which
    is carried by a :class:`~wheelleg.deploy.transport.CanTransport`. The core is the same for every transport.
    """

    def __init__(
        self,
        bus: BusLike | Transport,
        controller: Any,
        clock: Clock,
        robot: RobotSpec | None = None,
        dbc: WheelLegDbc | None = None,
        config: RunnerConfig | None = None,
        recorder: Any = None,
        rerun: Any = None,
    ):
        self.controller = controller
        self.clock = clock
        self.robot = robot or RobotSpec()
        self.dbc = dbc or load_dbc()
        self.transport = as_transport(bus, self.dbc, pc=True)
        self.bus = getattr(self.transport, "bus", None)  # the python-can bus under a CAN transport
        self.config = config or RunnerConfig()
        self.recorder = recorder
        self.rerun = rerun
        self.period_s = 1.0 / self.config.rate_hz
        r = self.robot
        self.builder = ObservationBuilder(r.geometry, r.force_threshold_n, r.airborne_time_limit_s, r.layout)
        self.required = SENSOR_MESSAGES + (VCU_STATUS_MESSAGE,)
        self.staleness = StalenessMonitor.from_dbc(self.dbc, self.required, self.config.stale_cycles)
        self.counters = CounterTracker()
        self.plausibility = Plausibility(self.dbc, r)
        cmd_lo, cmd_hi = self.dbc.limits(CMD_MESSAGE, SPEED_COMMAND_SIGNALS[0])
        self._cmd_limits = (cmd_lo, cmd_hi)
        self._cmd_step = self.dbc.resolution(CMD_MESSAGE, SPEED_COMMAND_SIGNALS[0])
        self._si_speed = self.dbc.si_per_unit(CMD_MESSAGE, SPEED_COMMAND_SIGNALS[0])
        self.limiter = CommandLimiter(
            r, bus_limit_m_s=min(-cmd_lo, cmd_hi) * self._si_speed,
            lookahead_s=self.config.stroke_lookahead_s or self.period_s,
        )
        self.latest: dict[str, dict[str, float]] = {}
        self.state = RunnerState.WAIT_DATA
        self.mode_request = ModeRequest.DISABLE
        self._sent_request: ModeRequest | None = None
        self._next_due = {CONTROL_MESSAGE: -math.inf, HEARTBEAT_MESSAGE: -math.inf}
        self._fault: tuple[str, str] | None = None  # raised while draining, acted on in the same tick
        self._stop_request: tuple[str, str] | None = None
        self._errors_after_stop: list[str] = []
        self._ctrl_state: Any = None
        self._episode_start = True
        self._t_start: float | None = None
        self._t_last_obs: float | None = None
        self._t_stopped: float | None = None
        self.armed_at_s: float | None = None
        self.armed_tick: int | None = None
        self.controlled_ticks = 0
        self.end_reason = ""
        self.finished = False
        self.stats = RunStats()
        self.last_frame: SensorFrame | None = None
        self.last_obs: np.ndarray | None = None
        self.last_speeds_m_s = np.zeros(4)
        # (time, observation) and (time, speeds in m/s) of the last history_ticks ticks: bounded in long runs
        self.observations: deque[tuple[float, np.ndarray]] = deque(maxlen=self.config.history_ticks)
        self.commands: deque[tuple[float, np.ndarray]] = deque(maxlen=self.config.history_ticks)
        self.commands_sent = 0  # every speed command frame sent (the deque keeps the last ones)
        self._nonfinite_streak = 0
        self.timing = TickTiming(self.period_s)
        self.controller_time = Histogram(bin_s=1e-5, max_s=0.5)  # predict's wall time, per controlled tick
        self.gc: TickGc | None = None

    # ----------------------------------------------------------------------------------------------
    # the loop
    # ----------------------------------------------------------------------------------------------
    def request_stop(self, cause: str = "stop_requested", detail: str = "") -> None:
        """Ask for a safe stop at the next opportunity (signal handlers, other threads)."""
        if self._stop_request is None:
            self._stop_request = (cause, detail or cause)

    @contextmanager
    def _sigint(self) -> Iterator[None]:
        if not self.config.handle_sigint or threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = signal.getsignal(signal.SIGINT)
        signal.signal(signal.SIGINT, lambda signum, frame: self.request_stop("sigint", "SIGINT received"))
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)

    def run(self) -> dict[str, Any]:
        """Tick at the fixed rate until the duration has passed or a safe stop has been sent; the report.

        Never raises from inside the loop: an exception there safe-stops the run (``internal_error``).
        """
        self.gc = TickGc() if self.config.gc_between_ticks else None
        with self._sigint(), (self.gc if self.gc is not None else nullcontext()):
            t0 = self.clock.now_s()  # after the collector's start-up pass
            self._t_start = t0
            self.transport.start(t0)
            k = 0
            while True:
                start = self.clock.now_s()
                c0 = time.perf_counter()
                try:
                    self.tick(start)
                except Exception as exc:  # noqa: BLE001 - whatever it is, the robot must stop
                    self._internal_error(start, "tick", exc)
                compute = time.perf_counter() - c0
                self.stats.tick_compute_s_max = max(self.stats.tick_compute_s_max, compute)
                if compute > self.period_s:  # the budget, also where the clock waits for the tick (lock-step)
                    self.stats.compute_overruns += 1
                self.timing.tick(start, t0 + k * self.period_s, compute)
                if self.finished:
                    break
                if self.gc is not None:
                    self.gc.between_ticks()
                k += 1
                now = self.clock.now_s()
                if now > t0 + k * self.period_s + 1e-9:
                    self.stats.loop_overruns += 1
                    late = int(math.floor((now - t0) / self.period_s + 1e-9))
                    self.stats.missed_ticks += max(0, late - k)
                    k = max(k, late)
                try:
                    self.clock.sleep_until(t0 + k * self.period_s)
                except Exception as exc:  # noqa: BLE001 - e.g. the lock-step simulated robot raising
                    self._internal_error(self.clock.now_s(), "clock", exc)
                    if self.finished:
                        break
        if self.recorder is not None:
            try:
                self.recorder.drain()
            except Exception as exc:  # noqa: BLE001 - the run is over; the report must still come back
                self.stats.internal_errors += 1
                self._errors_after_stop.append(_describe("recorder", exc))
        return self.report()

    def _internal_error(self, now: float, where: str, exc: BaseException) -> None:
        """An exception inside the loop: a safe stop the first time; raised again while stopping: the run ends
        (the zero commands and DISABLE have gone out at the stop)."""
        self.stats.internal_errors += 1
        detail = _describe(where, exc)
        if self.state in (RunnerState.SAFE_STOP, RunnerState.DONE):
            self._errors_after_stop.append(detail)
            self.finished = True
            return
        self._safe_stop(now, "internal_error", detail)

    def tick(self, now: float) -> None:
        """One control period at time ``now`` (s, on the runner's clock)."""
        if self._t_start is None:
            self._t_start = now
        self.stats.ticks += 1
        self._drain(now)
        if self.state in (RunnerState.SAFE_STOP, RunnerState.DONE):
            self._send_stopped(now)
        else:
            self._tick_active(now)
        self.transport.flush(now)
        if self._t_stopped is not None and now - self._t_stopped >= self.config.post_stop_s - 1e-9:
            self.finished = True
        if self.recorder is not None:
            self.recorder.drain()
        if self.rerun is not None:
            f = self.last_frame
            self.rerun.log_tick(
                now - self._t_start,
                None if f is None else f.roll_rad,
                None if f is None else f.pitch_rad,
                None if f is None else f.cylinder_length_m,
                self.last_speeds_m_s,
                self.state.name,
            )

    def _tick_active(self, now: float) -> None:
        fault = self._fault or self._stop_request or self._health(now)
        if fault is not None:
            self._safe_stop(now, *fault)
            return
        obs = self._observe(now)
        speeds = np.zeros(4)
        if self.state == RunnerState.WAIT_DATA:
            if obs is not None:
                self.state, self.mode_request = RunnerState.ARMING, ModeRequest.ENABLE
        elif self.state == RunnerState.ARMING:
            vcu = self._vcu_state()
            if vcu == VcuState.ENABLED and self.mode_request == ModeRequest.ENABLE:
                self.mode_request = ModeRequest.ARM
            elif vcu == VcuState.ARMED and self.mode_request == ModeRequest.ARM:
                self.state = RunnerState.RUNNING
                self.armed_at_s, self.armed_tick = now, self.stats.ticks - 1
                reset = getattr(self.controller, "reset", None)
                if callable(reset):
                    reset()
        if self.state in (RunnerState.WAIT_DATA, RunnerState.ARMING):
            if now - self._t_start > self.config.arm_timeout_s + 1e-9:
                missing = [m for m, _ in self.staleness.stale(now)]
                detail = f"not armed {self.config.arm_timeout_s} s after start (VCU {self._vcu_state_name()}"
                detail += f"; stale or missing: {missing})" if missing else ")"
                self._safe_stop(now, "arm_timeout", detail)
                return
        if self.state == RunnerState.RUNNING:
            assert self.armed_at_s is not None and obs is not None
            if self.config.duration_s is not None and self.controlled_ticks >= round(self.config.duration_s / self.period_s):
                self._finish(now, "duration")
                return
            result = self._control(obs, now)
            if self._stop_request is not None:  # SIGINT during predict
                self._safe_stop(now, *self._stop_request)
                return
            if result is None:
                return  # _control has safe-stopped
            speeds = result
            self.controlled_ticks += 1
        self._send_active(now, speeds)

    def _control(self, obs: np.ndarray, now: float) -> np.ndarray | None:
        c0 = time.perf_counter()
        try:
            action, self._ctrl_state = self.controller.predict(
                obs, state=self._ctrl_state, episode_start=np.array([self._episode_start]), deterministic=True
            )
        except Exception as exc:  # a controller bug must stop the robot, not crash past the stop
            self._safe_stop(now, "controller_error", f"predict raised {type(exc).__name__}: {exc}")
            return None
        finally:
            self.controller_time.add(time.perf_counter() - c0)
        self._episode_start = False
        assert self.last_frame is not None
        res = self.limiter.limit(action, self.last_frame.cylinder_length_m)
        s = self.stats
        if res.invalid:
            s.invalid_actions += 1
            self._safe_stop(now, "controller_error", res.detail)
            return None
        s.nonfinite_components += res.nonfinite
        s.saturated_components += res.saturated
        s.stroke_limited_components += res.stroke_limited
        if res.nonfinite:
            s.nonfinite_ticks += 1
            self._nonfinite_streak += 1
            n = self.config.nonfinite_limit_ticks
            if self._nonfinite_streak >= n:
                self._safe_stop(now, "controller_fault", f"the controller's action was non-finite in {n} consecutive "
                                f"ticks (last: {np.asarray(action).ravel().tolist()})")
                return None
        else:
            self._nonfinite_streak = 0
        return res.speeds_m_s

    # ----------------------------------------------------------------------------------------------
    # receiving
    # ----------------------------------------------------------------------------------------------
    def _reject(self, reason: str) -> None:
        self.stats.frames_rejected += 1
        self.stats.rejected_by_reason[reason] = self.stats.rejected_by_reason.get(reason, 0) + 1

    def _drain(self, now: float) -> None:
        for inbound in self.transport.receive(now):
            if inbound.kind == "receive_failed":
                self._fault = self._fault or ("bus_error", inbound.detail)
                return
            if inbound.kind == "fault":
                self._fault = self._fault or (inbound.reason, inbound.detail)
                return
            self.stats.frames_received += 1
            if inbound.kind == "error_frame":
                self.stats.error_frames += 1
                self._fault = self._fault or ("bus_error", inbound.detail)
                continue
            if inbound.kind == "ignored":
                self.stats.ignore(inbound.reason)
                continue
            if inbound.kind == "rejected":
                self._reject(inbound.reason)
                continue
            try:
                for message, values, counter in inbound.parts:
                    if counter is not None:
                        self.counters.check(message, counter)
                    flag = VALIDITY_SIGNALS.get(message)
                    if flag is not None and not values[flag]:
                        raise FrameRejected("flagged_invalid", message, f"{flag} = 0: the sender marks its data invalid")
                    self.plausibility.check(message, values, now)
            except FrameRejected as rej:
                self._reject(rej.reason)
                continue
            self.stats.frames_accepted += 1
            for message, values, counter in inbound.parts:
                if counter is not None:
                    self.stats.frames_lost += self.counters.accept(message, counter)
                self.plausibility.accept(message, values, now)
                self.latest[message] = values
                self.staleness.mark(message, now)

    def _vcu_state(self) -> VcuState | None:
        v = self.latest.get(VCU_STATUS_MESSAGE)
        return None if v is None else VcuState(int(v["VCU_State"]))

    def _vcu_state_name(self) -> str:
        s = self._vcu_state()
        return "unheard" if s is None else s.name

    def _vcu_faults(self) -> list[str]:
        v = self.latest.get(VCU_STATUS_MESSAGE, {})
        return [name for name in VCU_FAULT_SIGNALS if v.get(name)]

    def _health(self, now: float) -> tuple[str, str] | None:
        if self.state == RunnerState.WAIT_DATA:
            return None  # waiting is bounded by the arming timeout
        for message, age in self.staleness.stale(now):
            limit = self.staleness.limits_s[message]
            detail = f"{message} is {age * 1e3:.0f} ms old; limit {limit * 1e3:.0f} ms"
            return ("vcu_heartbeat_lost" if message == VCU_STATUS_MESSAGE else "stale", detail)
        vcu = self._vcu_state()
        if vcu == VcuState.FAULT:
            return "vcu_fault", f"VCU in FAULT; faults {self._vcu_faults()}"
        if self.state == RunnerState.RUNNING and vcu != VcuState.ARMED:
            return "vcu_disarmed", f"VCU left ARMED (now {self._vcu_state_name()}); faults {self._vcu_faults()}"
        for tag in LEG_TAGS:
            if self.latest.get(cylinder_message(tag), {}).get(f"CYL_{tag}_Fault"):
                return "cylinder_fault", f"cylinder {tag.lower()} reports a fault"
        return None

    def _observe(self, now: float) -> np.ndarray | None:
        if self.staleness.stale(now):
            return None
        frame = self.dbc.signals_to_sensor_frame(self.latest, time_s=now - (self._t_start or 0.0))
        dt = self.period_s if self._t_last_obs is None else now - self._t_last_obs
        self._t_last_obs = now
        obs = self.builder(frame, dt)
        self.last_frame, self.last_obs = frame, obs
        if self.config.record_observations:
            self.observations.append((now, obs.copy()))
        return obs

    # ----------------------------------------------------------------------------------------------
    # sending
    # ----------------------------------------------------------------------------------------------
    def _send(self, message: str, values: dict[str, float], now: float) -> None:
        self.transport.send(message, values, now)
        self.stats.frames_sent += 1

    def _command_values(self, speeds_m_s: np.ndarray) -> dict[str, float]:
        lo, hi = self._cmd_limits
        mm_s = quantize_toward_zero(np.asarray(speeds_m_s, dtype=float) / self._si_speed, self._cmd_step)
        mm_s = np.clip(mm_s, lo, hi)
        return {sig: float(v) for sig, v in zip(SPEED_COMMAND_SIGNALS, mm_s)}

    def _send_command(self, speeds_m_s: np.ndarray, now: float) -> None:
        values = self._command_values(speeds_m_s)
        self._send(CMD_MESSAGE, values, now)
        sent = np.array([values[s] for s in SPEED_COMMAND_SIGNALS]) * self._si_speed
        self.last_speeds_m_s = sent
        self.commands.append((now, sent))
        self.commands_sent += 1

    def _send_control(self, now: float, force: bool = False) -> None:
        if force or self.mode_request != self._sent_request or now >= self._next_due[CONTROL_MESSAGE] - 1e-9:
            self._send(CONTROL_MESSAGE, {"PC_ModeRequest": int(self.mode_request)}, now)
            self._sent_request = self.mode_request
            self._next_due[CONTROL_MESSAGE] = now + self.dbc.cycle_time_s(CONTROL_MESSAGE)

    def _send_heartbeat(self, now: float) -> None:
        if now >= self._next_due[HEARTBEAT_MESSAGE] - 1e-9:
            self._send(HEARTBEAT_MESSAGE, {"PC_RunnerState": int(self.state)}, now)
            self._next_due[HEARTBEAT_MESSAGE] = now + self.dbc.cycle_time_s(HEARTBEAT_MESSAGE)

    def _send_active(self, now: float, speeds_m_s: np.ndarray) -> None:
        """Heartbeat, mode request, speed command: in that order, so the VCU sees a live PC before a request."""
        try:
            self._send_heartbeat(now)
            self._send_control(now)
            self._send_command(speeds_m_s, now)
        except EncodeRefused as exc:
            self._safe_stop(now, "encode_refused", str(exc))
        except self.transport.send_errors as exc:
            self.stats.send_failures += 1
            self._safe_stop(now, "send_failed", f"{type(exc).__name__}: {exc}")

    def _send_stopping(self, now: float, force_control: bool) -> None:
        """Zero speeds first, then DISABLE, then the heartbeat; each tried even when an earlier one failed."""
        self.mode_request = ModeRequest.DISABLE
        for send in (
            lambda: self._send_command(np.zeros(4), now),
            lambda: self._send_control(now, force=force_control),
            lambda: self._send_heartbeat(now),
        ):
            try:
                send()
            except Exception:  # noqa: BLE001 - a bus error, or anything else: the next frame is still tried
                self.stats.send_failures += 1

    def _safe_stop(self, now: float, cause: str, detail: str) -> None:
        self.stats.safe_stops.append(SafeStop(cause, detail, now, self.stats.ticks - 1, self.state.name))
        self.state = RunnerState.SAFE_STOP
        self.end_reason = f"safe_stop:{cause}"
        self._t_stopped = now
        self._send_stopping(now, force_control=True)

    def _finish(self, now: float, reason: str) -> None:
        self.state = RunnerState.DONE
        self.end_reason = reason
        self._t_stopped = now
        self._send_stopping(now, force_control=True)

    def _send_stopped(self, now: float) -> None:
        self._send_stopping(now, force_control=False)

    # ----------------------------------------------------------------------------------------------
    # report
    # ----------------------------------------------------------------------------------------------
    def compute_warning(self) -> str | None:
        """One line when the ticks' compute p99 is above the period (the controller would overrun on the robot,
        whatever the clock let this run do), else None."""
        p99 = self.timing.compute.quantile(0.99)
        if p99 is None or p99 <= self.period_s:
            return None
        n = self.timing.compute.n
        lockstep = getattr(self.clock, "name", "") == "lockstep"
        return (f"the ticks' compute p99 is {p99 * 1e3:.1f} ms, above the {self.period_s * 1e3:g} ms control period "
                f"({self.stats.compute_overruns} of {n} ticks over; the controller's own p99 "
                f"{_ms(self.controller_time.quantile(0.99))}): on the robot the loop would overrun"
                + (" (lock-step waits for each tick, so loop_overruns cannot show it)" if lockstep else ""))

    def report(self) -> dict[str, Any]:
        s = self.stats
        att = self.latest.get("IMU_Attitude")
        pitch = None if att is None else float(att["IMU_Pitch"])
        roll = None if att is None else float(att["IMU_Roll"])
        out: dict[str, Any] = {
            "final_abs_pitch_deg": None if pitch is None else abs(pitch),
            "final_abs_roll_deg": None if roll is None else abs(roll),
            "final_pitch_deg": pitch,
            "final_roll_deg": roll,
            "end_reason": self.end_reason,
            "rate_hz": self.config.rate_hz,
            "clock": getattr(self.clock, "name", type(self.clock).__name__),
            "armed_at_s": None if self.armed_at_s is None else self.armed_at_s - (self._t_start or 0.0),
            "armed_tick": self.armed_tick,
            "controlled_ticks": self.controlled_ticks,
            "controlled_s": self.controlled_ticks * self.period_s,
            "vcu_state": self._vcu_state_name(),
        }
        stats = asdict(s)
        stats["safe_stops"] = [
            {**asdict(st), "time_s": st.time_s - (self._t_start or 0.0)} for st in s.safe_stops
        ]
        out.update(stats)
        out["errors_after_stop"] = list(self._errors_after_stop)
        out.update(self.transport.report())  # nothing over CAN; the ROS 2 transport's topics and QoS events
        out["commands_sent"] = self.commands_sent
        # the controller's own counts (mpc: solves, backup solves, fall-backs to the last plan), as `wheelleg eval`'s
        stats_fn = getattr(self.controller, "run_stats", None)
        out["controller_stats"] = dict(stats_fn()) if callable(stats_fn) else {}
        out["nonfinite_limit_ticks"] = self.config.nonfinite_limit_ticks
        p99 = self.timing.compute.quantile(0.99)
        out["compute_p99_ms"] = None if p99 is None else round(p99 * 1e3, 4)
        out["compute_budget_ms"] = round(self.period_s * 1e3, 4)
        out["compute_warning"] = self.compute_warning()
        out["timing"] = {
            **self.timing.report(),
            "controller_ms": self.controller_time.summary_ms(),
            "gc": None if self.gc is None else {
                "mode": "frozen after start-up, collected between ticks",
                "collect_ms": self.gc.collect_s.summary_ms(),
                "objects_collected": self.gc.collected,
            },
        }
        return out


def _ms(v: float | None) -> str:
    return "n/a" if v is None else f"{v * 1e3:.1f} ms"


def _describe(where: str, exc: BaseException) -> str:
    """``where: Type: message (at file:line in function)`` of the innermost frame of the exception."""
    tb = traceback.extract_tb(exc.__traceback__)
    at = f" (at {tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno} in {tb[-1].name})" if tb else ""
    return f"{where}: {type(exc).__name__}: {exc}{at}"
