"""Software in the loop over python-can's virtual bus: parity with in-process evaluation, arming, faults.

Every run is lock-step (deterministic, simulated time) on WheelLeg-InSitu-v0, Table 3 case 1, with a
proportional leveler written here (the baselines are used too where they import). Fault times are on the
simulated clock; each fault test reports how long the safe stop took.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
import os
import signal

import can
import gymnasium as gym
import numpy as np
import pytest

import wheelleg_env  # noqa: F401  (registers the envs)
from wheelleg.deploy import faults
from wheelleg.deploy.clock import LockstepClock
from wheelleg.deploy.dbc import (
    CMD_MESSAGE,
    CONTROL_MESSAGE,
    HEARTBEAT_MESSAGE,
    SPEED_COMMAND_SIGNALS,
    ModeRequest,
    VcuState,
    load_dbc,
)
from wheelleg.deploy.runner import RunnerConfig
from wheelleg.deploy.sil import sil_session
from wheelleg.deploy.sim_robot import EnvPlant, SimRobot
from wheelleg_env.geometry import LEG_SIGN_X, LEG_SIGN_Y
from wheelleg_env.robot import RobotSpec
from wheelleg_env.sensors import OBS_LAYOUT, OBSERVATION_FIELDS

DBC = load_dbc()
PERIOD_S = RobotSpec().control_period_s
ID = {m.name: m.frame_id for m in DBC.messages}
_channels = itertools.count()


class PLeveler:
    """Proportional leveler: extend the low corners (front when nose-down, right when left-up)."""

    def __init__(self, gain_per_rad: float = 20.0):
        self.gain_per_rad = gain_per_rad

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        roll = float(OBS_LAYOUT.get(obs, "roll")[0])
        pitch = float(OBS_LAYOUT.get(obs, "pitch")[0])
        return np.clip(self.gain_per_rad * (LEG_SIGN_X * pitch - LEG_SIGN_Y * roll), -1.0, 1.0), state

    def reset(self):
        pass


def channel() -> str:
    return f"test-deploy-sil-{os.getpid()}-{next(_channels)}"


def run_sil(controller=None, duration_s=1.5, wrap_sim=None, wrap_runner=None, after_s=0.0, **config):
    """A lock-step run; ``after_s`` more seconds of simulation after the runner has ended."""
    config.setdefault("handle_sigint", False)
    cfg = RunnerConfig(duration_s=duration_s, record_observations=True, **config)
    with sil_session(
        controller or PLeveler(), channel=channel(), config=cfg, record_env_observations=True,
        wrap_sim_bus=wrap_sim, wrap_runner_bus=wrap_runner,
    ) as session:
        report = session.run()
        if after_s > 0:
            session.clock.advance(after_s)
        return report, session


def wrap(on_send=(), on_recv=()):
    return lambda bus, clock: faults.FaultyBus(bus, clock, on_send=on_send, on_recv=on_recv)


def in_process_final(controller, hold_before: int, controlled: int, hold_after: int, case="table3-1"):
    """The same controller run directly on the env, with the same zero-command holds around it."""
    env = gym.make("WheelLeg-InSitu-v0", case=case, duration_s=120.0)
    obs, _ = env.reset(seed=0)
    for _ in range(hold_before):
        obs, *_ = env.step(np.zeros(4))
    reset = getattr(controller, "reset", None)
    if callable(reset):
        reset()
    state = None
    for k in range(controlled):
        action, state = controller.predict(obs, state=state, episode_start=np.array([k == 0]), deterministic=True)
        obs, *_ = env.step(action)
    for _ in range(hold_after):
        obs, *_ = env.step(np.zeros(4))
    env.close()
    return math.degrees(float(obs[1])), math.degrees(float(obs[0]))


COMMITTED_POLICY = Path(__file__).resolve().parents[1] / "policies" / "ppo-dagger-exact" / "model.onnx"


def _controllers():
    from wheelleg.learned.predictor import make_predictor
    from wheelleg_env.robot import RobotSpec

    def make_deploy_controller(spec):
        return make_predictor(spec, RobotSpec())

    return [
        pytest.param(PLeveler, id="p-leveler"),
        pytest.param(lambda: make_deploy_controller("exact"), id="baselines-exact"),
        pytest.param(lambda: make_deploy_controller("nsga2"), id="baselines-nsga2"),
        pytest.param(lambda: make_deploy_controller(f"policy:{COMMITTED_POLICY}"), id="committed-policy"),
    ]


# --------------------------------------------------------------------------------------------------
# parity
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("make", _controllers())
def test_sil_levels_like_in_process_evaluation(make):
    report, session = run_sil(make(), duration_s=3.0)
    assert report["end_reason"] == "duration" and report["safe_stops"] == []
    hold_after = report["ticks"] - report["armed_tick"] - report["controlled_ticks"] - 1
    pitch, roll = in_process_final(make(), report["armed_tick"], report["controlled_ticks"], hold_after)
    assert report["sim"]["steps"] == report["armed_tick"] + report["controlled_ticks"] + hold_after
    print(f"\nSIL parity: CAN pitch {report['final_pitch_deg']:+.4f} roll {report['final_roll_deg']:+.4f} deg; "
          f"in-process pitch {pitch:+.4f} roll {roll:+.4f} deg")
    # it did level from (15.7, -2.2) deg (measured: every controller ends within 0.031 deg)
    assert abs(pitch) < 0.05 and abs(roll) < 0.05
    # over CAN as in process, to a few resolution steps of the attitude signals (IMU_Pitch / IMU_Roll: 0.0001 deg;
    # measured: 0.0009 deg at most, nsga2's pitch)
    assert report["final_pitch_deg"] == pytest.approx(pitch, abs=0.005)
    assert report["final_roll_deg"] == pytest.approx(roll, abs=0.005)
    assert report["frames_rejected"] == 0 and report["frames_lost"] == 0 and report["loop_overruns"] == 0


def test_observation_over_can_matches_the_env_observation():
    report, session = run_sil(duration_s=1.0)
    env_obs = session.plant.observations  # after reset, then after each step
    assert len(session.runner.observations) >= 50
    # the bus quantises: half a DBC step of each field, or what it implies for the derived ones
    tol = {
        "roll": 1e-6, "pitch": 1e-6, "roll_rate": 1e-4, "pitch_rate": 1e-4, "cylinder_length": 5.1e-6,
        "cylinder_speed": 5.1e-6, "arm_angle": 1e-6, "wheel_force": 0.26, "virtual_leg": 0.0,
        "airborne_time": 1e-9, "com_height": 5e-5, "forward_speed": 5.1e-4,
    }
    assert set(tol) == {name for name, *_ in OBSERVATION_FIELDS}
    for k, (_, obs) in enumerate(session.runner.observations):
        for name, t in tol.items():
            np.testing.assert_allclose(
                OBS_LAYOUT.get(obs, name), OBS_LAYOUT.get(env_obs[k], name), rtol=0, atol=t, err_msg=f"tick {k} {name}"
            )


def test_lockstep_runs_are_reproducible():
    a, _ = run_sil(duration_s=0.5)
    b, _ = run_sil(duration_s=0.5)
    keys = ("final_pitch_deg", "final_roll_deg", "frames_sent", "frames_received", "ticks")
    assert {k: a[k] for k in keys} == {k: b[k] for k in keys}


# --------------------------------------------------------------------------------------------------
# arming and the simulated VCU
# --------------------------------------------------------------------------------------------------
class Pc:
    """A hand-driven robot computer for the simulated VCU tests."""

    def __init__(self, bus):
        self.bus = bus
        self.counters = {CMD_MESSAGE: 0, CONTROL_MESSAGE: 0, HEARTBEAT_MESSAGE: 0}

    def send(self, message, values):
        self.bus.send(DBC.encode(message, values, self.counters[message]))
        self.counters[message] = (self.counters[message] + 1) % 16

    def speeds(self, mm_s):
        self.send(CMD_MESSAGE, dict(zip(SPEED_COMMAND_SIGNALS, map(float, mm_s))))

    def heartbeat(self):
        self.send(HEARTBEAT_MESSAGE, {"PC_RunnerState": 2})

    def mode(self, request):
        self.send(CONTROL_MESSAGE, {"PC_ModeRequest": int(request)})


@pytest.fixture
def vcu():
    ch = channel()
    sim_bus = can.Bus(interface="virtual", channel=ch)
    pc_bus = can.Bus(interface="virtual", channel=ch)
    plant = EnvPlant(case="table3-1", seed=0)
    sim = SimRobot(sim_bus, plant)
    sim.start()
    clock = LockstepClock()
    clock.add_hook(sim.advance_to)
    yield sim, Pc(pc_bus), clock
    plant.close()
    sim_bus.shutdown()
    pc_bus.shutdown()


def _lengths(sim):
    return sim.frame.cylinder_length_m.copy()


def _tick(pc, clock, speeds=None, heartbeat=True):
    if heartbeat:
        pc.heartbeat()
    if speeds is not None:
        pc.speeds(speeds)
    clock.advance(PERIOD_S)


def test_vcu_no_motion_until_armed(vcu):
    sim, pc, clock = vcu
    L0 = _lengths(sim)
    for _ in range(10):  # speed commands without any mode request
        _tick(pc, clock, [20, 20, 20, 20])
    assert sim.state == VcuState.DISABLED and np.allclose(_lengths(sim), L0, atol=2e-5)
    pc.mode(ModeRequest.ENABLE)
    for _ in range(10):  # enabled, not armed
        _tick(pc, clock, [20, 20, 20, 20])
    assert sim.state == VcuState.ENABLED and np.allclose(_lengths(sim), L0, atol=2e-5)
    pc.mode(ModeRequest.ARM)  # refused: the pending speed command is not zero
    _tick(pc, clock, [20, 20, 20, 20])
    assert sim.state == VcuState.ENABLED
    pc.mode(ModeRequest.ENABLE)
    _tick(pc, clock, [0, 0, 0, 0])
    pc.mode(ModeRequest.ARM)  # rising edge, zero commands: armed
    _tick(pc, clock, [0, 0, 0, 0])
    assert sim.state == VcuState.ARMED
    for _ in range(10):
        _tick(pc, clock, [20, 20, 20, 20])
    assert np.all(_lengths(sim) - L0 > 0.003)  # 10 x 20 ms at 20 mm/s = 4 mm


def test_vcu_stops_cylinders_on_command_timeout_and_disables_on_heartbeat_loss(vcu):
    sim, pc, clock = vcu
    pc.heartbeat()
    pc.mode(ModeRequest.ENABLE)
    _tick(pc, clock, [0, 0, 0, 0])
    pc.mode(ModeRequest.ARM)
    _tick(pc, clock, [0, 0, 0, 0])
    for _ in range(5):
        _tick(pc, clock, [10, -10, 10, -10])
    t_last_cmd = sim.time_s - PERIOD_S
    for _ in range(6):  # heartbeat only
        _tick(pc, clock)
    assert sim.state == VcuState.ENABLED and sim.faults["cmd_timeout"] == 1
    t_stop, _ = sim.stats.cylinders_stopped_at_s[-1]
    assert t_stop - t_last_cmd <= 3 * PERIOD_S + PERIOD_S + 1e-9  # stale after 3 cycles, stopped at the next step
    L = _lengths(sim)
    clock.advance(0.5)  # no heartbeat either
    assert sim.state == VcuState.DISABLED and sim.faults["heartbeat_lost"] == 1
    # stopped: only the servo settling onto its set-point (<= 0.3 mm deflection under load) remains
    assert np.allclose(_lengths(sim), L, atol=3e-4)
    assert np.all(np.abs(sim.frame.cylinder_speed_m_s) < 1e-4)
    assert sim.report()["vcu_state"] == "DISABLED"


def test_runner_sends_only_zero_commands_before_armed():
    report, session = run_sil(duration_s=0.2)
    armed_at = report["armed_at_s"]
    assert armed_at is not None and report["armed_tick"] == 2  # ENABLE at tick 0, ARM at tick 1
    before = [v for t, v in session.runner.commands if t < armed_at - 1e-9]
    assert len(before) == 2 and all(np.all(v == 0) for v in before)
    after = [v for t, v in session.runner.commands if t >= armed_at - 1e-9]
    assert any(np.any(v != 0) for v in after)
    assert session.sim.report()["state_changes"][:2] == [
        {"time_s": 0.0, "state": "ENABLED"}, {"time_s": pytest.approx(PERIOD_S), "state": "ARMED"}
    ]


# --------------------------------------------------------------------------------------------------
# fault injection
# --------------------------------------------------------------------------------------------------
def _assert_safe_stopped(report, session, cause):
    assert report["end_reason"] == f"safe_stop:{cause}", report["safe_stops"]
    stop = report["safe_stops"][0]
    t_stop = stop["time_s"]
    sent = [(t, v) for t, v in session.runner.commands if t >= t_stop - 1e-9]
    assert sent and all(np.all(v == 0) for _, v in sent)  # zero from the stop on
    return t_stop


def _print_stop(what, t_fault, t_stop, report):
    dt = t_stop - t_fault
    print(f"\n{what}: safe stop '{report['safe_stops'][0]['cause']}' {dt * 1e3:.0f} ms = {dt / PERIOD_S:.1f} "
          f"control periods after the fault; rejected {report['frames_rejected']} {report['rejected_by_reason']}")


def test_imu_stopped_safe_stops_within_one_period_of_the_stale_limit():
    t_fault = 1.0
    rules = [faults.silence(ID["IMU_Attitude"], t_fault), faults.silence(ID["IMU_Rates"], t_fault)]
    report, session = run_sil(duration_s=3.0, wrap_sim=wrap(on_send=rules))
    t_stop = _assert_safe_stopped(report, session, "stale")
    assert "IMU_" in report["safe_stops"][0]["detail"]
    last_frame = t_fault - PERIOD_S  # the last IMU frame got through
    limit = 3 * DBC.cycle_time_s("IMU_Attitude")
    assert last_frame + limit < t_stop <= last_frame + limit + PERIOD_S + 1e-9
    _print_stop("IMU stopped", t_fault, t_stop, report)
    # the robot: cylinders stopped, then disabled
    sim = session.sim
    assert sim.state == VcuState.DISABLED
    assert sim.stats.cylinders_stopped_at_s[-1][0] <= t_stop + 1e-9


def test_ten_percent_dropped_frames_are_counted_and_tolerated():
    drop = faults.drop_random(0.10, seed=3)
    report, session = run_sil(duration_s=3.0, wrap_sim=wrap(on_send=[drop]))
    sent_by_sim = session.sim.stats.frames_sent
    dropped = session.sim.bus.dropped
    assert 0.07 < dropped / sent_by_sim < 0.13
    assert report["frames_received"] == sent_by_sim - dropped
    assert report["frames_rejected"] == 0
    # lost frames show up as alive-counter gaps (the last frames of each message are not followed by any)
    assert dropped - 15 <= report["frames_lost"] <= dropped
    causes = {s["cause"] for s in report["safe_stops"]}
    assert causes <= {"stale", "vcu_heartbeat_lost"}  # if 4 frames in a row of one message are lost
    if not causes:
        assert report["final_abs_pitch_deg"] < 0.5 and report["final_abs_roll_deg"] < 0.5
    print(f"\n10% dropped: {dropped} of {sent_by_sim} robot frames dropped, {report['frames_lost']} counted lost, "
          f"safe stops {report['safe_stops']}, final pitch {report['final_pitch_deg']:+.3f} deg")


def test_ten_percent_dropped_both_ways_until_four_in_a_row_stale_a_message():
    # a harsher seed: drops on both sides until some message goes stale; must end in a stale safe stop
    rules_sim = [faults.drop_random(0.10, seed=11)]
    rules_pc = [faults.drop_random(0.10, seed=12)]
    report, session = run_sil(duration_s=20.0, wrap_sim=wrap(on_send=rules_sim), wrap_runner=wrap(on_send=rules_pc))
    stops = report["safe_stops"]
    assert stops and stops[0]["cause"] in {"stale", "vcu_heartbeat_lost", "vcu_disarmed"}
    print(f"\n10% dropped both ways, 20 s: {stops[0]['cause']} at {stops[0]['time_s']:.2f} s ({stops[0]['detail']})")


def test_a_corrupted_frame_is_rejected_and_not_used():
    rule = faults.flip_bit(ID["CYL_RF_Status"], at_s=1.0, byte=1, bit=6)  # +163.84 mm if it were used
    report, session = run_sil(duration_s=2.0, wrap_sim=wrap(on_send=[rule]))
    assert report["rejected_by_reason"] == {"checksum": 1}
    assert report["safe_stops"] == [] and report["end_reason"] == "duration"
    assert report["frames_lost"] == 1  # the gap it left in the alive counter
    lengths = [float(OBS_LAYOUT.get(o, "cylinder_length")[0]) for _, o in session.runner.observations]
    assert max(lengths) < 0.572  # the corrupted length never reached the controller
    print(f"\ncorrupted frame: rejected {report['rejected_by_reason']}, no safe stop")


def test_an_out_of_range_value_is_rejected_and_a_persistent_one_safe_stops():
    once = faults.patch_bytes(ID["CYL_RF_Status"], 1.0, {0: 0xFF, 1: 0xFF}, until_s=1.0 + PERIOD_S / 2)
    report, _ = run_sil(duration_s=2.0, wrap_sim=wrap(on_send=[once]))
    assert report["rejected_by_reason"] == {"out_of_range": 1} and report["safe_stops"] == []
    forever = faults.patch_bytes(ID["CYL_RF_Status"], 1.0, {0: 0xFF, 1: 0xFF})  # 655.35 mm > 600 mm
    report, session = run_sil(duration_s=3.0, wrap_sim=wrap(on_send=[forever]))
    t_stop = _assert_safe_stopped(report, session, "stale")
    assert "CYL_RF_Status" in report["safe_stops"][0]["detail"]
    assert report["rejected_by_reason"]["out_of_range"] >= 3
    assert t_stop - 1.0 <= 3 * PERIOD_S + PERIOD_S + 1e-9
    _print_stop("out-of-range length", 1.0, t_stop, report)


def test_an_implausible_jump_is_rejected():
    jump = faults.patch_bytes(ID["CYL_RF_Status"], 1.0, {0: 0xC0, 1: 0xDA}, until_s=1.0 + PERIOD_S / 2)  # 560 mm
    report, _ = run_sil(duration_s=2.0, wrap_sim=wrap(on_send=[jump]))
    assert report["rejected_by_reason"] == {"implausible": 1} and report["safe_stops"] == []


def test_a_frame_its_sender_flags_invalid_is_rejected():
    from wheelleg.deploy.dbc import frame_checksum

    def invalid_attitude(msg, t):
        if msg.arbitration_id != ID["IMU_Attitude"] or not (1.0 <= t + 1e-9 < 1.0 + PERIOD_S / 2):
            return msg
        data = bytearray(msg.data)
        data[6] &= 0xFE  # IMU_AttitudeValid (bit 48) = 0, alive counter kept
        data[7] = frame_checksum(msg.arbitration_id, data)
        return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=bytes(data))

    report, _ = run_sil(duration_s=2.0, wrap_sim=wrap(on_send=[invalid_attitude]))
    assert report["rejected_by_reason"] == {"flagged_invalid": 1} and report["safe_stops"] == []


def test_failed_send_safe_stops_and_the_robot_times_out_the_commands():
    t_fault = 1.0
    report, session = run_sil(duration_s=3.0, wrap_runner=wrap(on_send=[faults.fail(t_fault)]), after_s=0.5)
    stop = report["safe_stops"][0]
    assert stop["cause"] == "send_failed" and stop["time_s"] == pytest.approx(t_fault)
    assert report["send_failures"] >= 1
    _print_stop("failed send", t_fault, stop["time_s"], report)
    # nothing reaches the robot any more: its VCU stops the cylinders on its own command timeout ...
    sim = session.sim
    t_cyl_stop = sim.stats.cylinders_stopped_at_s[-1][0]
    assert t_cyl_stop - (t_fault - PERIOD_S) <= 3 * PERIOD_S + PERIOD_S + 1e-9
    # ... and disables the drives when the PC heartbeat is lost
    assert sim.state == VcuState.DISABLED and sim.faults["heartbeat_lost"] == 1
    print(f"failed send: robot stopped its cylinders {(t_cyl_stop - t_fault) * 1e3:.0f} ms after the fault")


def test_receive_error_and_error_frame_safe_stop():
    report, session = run_sil(duration_s=3.0, wrap_runner=wrap(on_recv=[faults.fail(1.0)]))
    t_stop = _assert_safe_stopped(report, session, "bus_error")
    assert t_stop == pytest.approx(1.0)

    def error_frame(msg, t):
        if abs(t - 1.0) < 1e-9 and msg.arbitration_id == ID["IMU_Attitude"]:
            return can.Message(is_error_frame=True, arbitration_id=0x20000004, is_extended_id=True, data=bytes(8))
        return msg

    report, session = run_sil(duration_s=3.0, wrap_sim=wrap(on_send=[error_frame]))
    t_stop = _assert_safe_stopped(report, session, "bus_error")
    assert t_stop == pytest.approx(1.0) and report["error_frames"] == 1
    _print_stop("error frame", 1.0, t_stop, report)


def test_vcu_heartbeat_loss_safe_stops():
    t_fault = 1.0
    report, session = run_sil(duration_s=3.0, wrap_sim=wrap(on_send=[faults.silence(ID["VCU_Status"], t_fault)]))
    t_stop = _assert_safe_stopped(report, session, "vcu_heartbeat_lost")
    limit = 3 * DBC.cycle_time_s("VCU_Status")
    last = t_fault - DBC.cycle_time_s("VCU_Status")
    assert last + limit < t_stop <= last + limit + PERIOD_S + 1e-9
    _print_stop("VCU heartbeat lost", t_fault, t_stop, report)


def test_commands_lost_on_the_way_disarm_the_robot_and_the_runner_safe_stops():
    t_fault = 1.0
    drop_cmds = faults.silence(ID[CMD_MESSAGE], t_fault)
    report, session = run_sil(duration_s=3.0, wrap_runner=wrap(on_send=[drop_cmds]))
    t_stop = _assert_safe_stopped(report, session, "vcu_disarmed")
    assert "VCU_FaultCmdTimeout" in report["safe_stops"][0]["detail"]
    assert t_stop - t_fault <= 5 * PERIOD_S + 1e-9
    _print_stop("commands lost", t_fault, t_stop, report)


def test_sigint_safe_stops():
    class Interrupting(PLeveler):
        n = 0

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            self.n += 1
            if self.n == 25:
                os.kill(os.getpid(), signal.SIGINT)
            return super().predict(obs, state)

    previous = signal.getsignal(signal.SIGINT)
    report, session = run_sil(Interrupting(), duration_s=3.0, handle_sigint=True)
    assert signal.getsignal(signal.SIGINT) is previous  # restored
    t_stop = _assert_safe_stopped(report, session, "sigint")
    assert t_stop == pytest.approx(report["armed_at_s"] + 24 * PERIOD_S)  # in the tick of the signal
    assert session.sim.state == VcuState.DISABLED


@pytest.mark.parametrize(
    "output, cause",
    [
        (np.array([math.nan, math.inf, -math.inf, 1e300]), "controller_fault"),
        (np.zeros(3), "controller_error"),
        (RuntimeError, "controller_error"),
    ],
    ids=["nan-inf-huge", "wrong-shape", "raises"],
)
def test_controller_misbehaving(output, cause):
    class Bad:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            if output is RuntimeError:
                raise RuntimeError("boom")
            return output, state

    report, session = run_sil(Bad(), duration_s=0.3)
    t_stop = _assert_safe_stopped(report, session, cause)
    if cause == "controller_fault":  # non-finite in N consecutive ticks: the stop comes in the N-th
        n = report["nonfinite_limit_ticks"]
        assert n == RunnerConfig().nonfinite_limit_ticks == 3
        assert t_stop == pytest.approx(report["armed_at_s"] + (n - 1) * PERIOD_S)
        assert report["nonfinite_ticks"] == n and report["nonfinite_components"] == 3 * n
        assert "3 consecutive ticks" in report["safe_stops"][0]["detail"]
        assert all(np.all(np.abs(v) <= 0.03 + 1e-12) for _, v in session.runner.commands)


def test_an_occasional_nonfinite_action_is_zeroed_and_counted_without_a_stop():
    class Flaky(PLeveler):
        n = 0

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            self.n += 1
            action, state = super().predict(obs, state)
            if self.n % 3 == 0:  # two good ticks between bad ones: the streak never reaches 3
                action = np.array([math.nan, 0.1, 0.1, 0.1])
            return action, state

    report, _ = run_sil(Flaky(), duration_s=0.6)
    assert report["end_reason"] == "duration" and report["safe_stops"] == []
    assert report["nonfinite_ticks"] == report["controlled_ticks"] // 3 == report["nonfinite_components"]


def test_loop_overruns_are_counted():
    class Slow(PLeveler):
        clock = None
        n = 0

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            self.n += 1
            if self.n == 10:
                self.clock.advance(1.5 * PERIOD_S)  # 30 ms of a 20 ms period: the next tick runs late
            if self.n == 20:
                self.clock.advance(3.5 * PERIOD_S)  # 70 ms: two deadlines missed, the third runs late
            return super().predict(obs, state)

    slow = Slow()
    cfg = RunnerConfig(duration_s=1.0, handle_sigint=False)
    with sil_session(slow, channel=channel(), config=cfg) as session:
        slow.clock = session.clock
        report = session.run()
    assert report["loop_overruns"] == 2 and report["missed_ticks"] == 2
    assert report["safe_stops"] == []  # 70 ms without frames read is within the 60 ms + one period limit
