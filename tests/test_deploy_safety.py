"""The safety layer: command limiter, staleness, counters, plausibility, and a property over the bus.

The property test runs the real runner against the simulated VCU on python-can's virtual bus, with a light
kinematic plant (lengths integrate the applied speeds, unclipped, so a command past a stroke end would show)
instead of MuJoCo, and checks every speed command a tap on the bus sees, whatever the controller returns.
"""

from __future__ import annotations

import itertools
import math

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from wheelleg.deploy.clock import LockstepClock
from wheelleg.deploy.dbc import CMD_MESSAGE, SPEED_COMMAND_SIGNALS, FrameRejected, load_dbc
from wheelleg.deploy.runner import Runner, RunnerConfig
from wheelleg.deploy.safety import (
    CommandLimiter,
    CounterTracker,
    Plausibility,
    StalenessMonitor,
    quantize_toward_zero,
)
from wheelleg.deploy.sim_robot import SimRobot
from wheelleg_env.robot import RobotSpec
from wheelleg_env.sensors import SensorFrame, static_wheel_load_n

ROBOT = RobotSpec()
G = ROBOT.geometry
DBC = load_dbc()
LIMIT_MM_S = ROBOT.cylinder_speed_limit_m_s * 1e3
_channels = itertools.count()


# --------------------------------------------------------------------------------------------------
# units
# --------------------------------------------------------------------------------------------------
def test_limiter_clamps_and_zeroes_nonfinite():
    lim = CommandLimiter(ROBOT)
    L = np.full(4, G.cylinder_nominal_m)
    r = lim.limit([2.0, -1e300, math.nan, math.inf], L)
    assert np.allclose(r.speeds_m_s, [0.03, -0.03, 0.0, 0.0])
    assert r.saturated == 2 and r.nonfinite == 2 and not r.invalid
    for bad in (None, "x", [1.0, 2.0], np.zeros((2, 4)), object()):
        r = lim.limit(bad, L)
        assert r.invalid and np.all(r.speeds_m_s == 0.0)
    assert np.allclose(lim.limit(np.full((1, 4), 0.5), L).speeds_m_s, 0.015)  # an SB3-style batch of one


def test_limiter_never_pushes_past_a_stroke_end():
    lim = CommandLimiter(ROBOT)
    dt = ROBOT.control_period_s
    L = np.array([G.cylinder_max_m, G.cylinder_max_m + 0.002, G.cylinder_min_m, G.cylinder_max_m - 0.0002])
    v = lim.limit(np.ones(4), L).speeds_m_s
    assert v[0] == 0.0 and v[1] == 0.0  # at / past the top: no further extension
    assert v[2] == pytest.approx(0.03)  # at the bottom, extending is fine
    assert L[3] + v[3] * dt <= G.cylinder_max_m + 1e-12 and v[3] > 0  # slowed to stop at the end
    v = lim.limit(-np.ones(4), L).speeds_m_s
    assert v[1] == pytest.approx(-0.03)  # past the top: retracting back into the stroke is kept
    assert v[2] == 0.0


def test_quantize_toward_zero_never_increases_magnitude():
    x = np.array([29.999999, 30.0, -30.0, 0.004, -0.006, 12.345678])
    q = quantize_toward_zero(x, 0.01)
    assert np.all(np.abs(q) <= np.abs(x) + 1e-12)
    assert q[1] == pytest.approx(30.0) and q[4] == pytest.approx(0.0)


def test_staleness_limits_come_from_cycle_times():
    mon = StalenessMonitor.from_dbc(DBC, ["IMU_Attitude", "VCU_Status"], stale_cycles=3)
    assert mon.limits_s == pytest.approx({"IMU_Attitude": 0.06, "VCU_Status": 0.3})
    assert {m for m, _ in mon.stale(0.0)} == {"IMU_Attitude", "VCU_Status"}  # never seen = stale
    mon.mark("IMU_Attitude", 1.0)
    mon.mark("VCU_Status", 1.0)
    assert mon.stale(1.06) == []
    assert [m for m, _ in mon.stale(1.0601)] == ["IMU_Attitude"]
    with pytest.raises(ValueError, match="stale_cycles"):
        StalenessMonitor.from_dbc(DBC, ["IMU_Attitude"], stale_cycles=1)


def test_counter_repeat_rejected_and_gaps_counted():
    c = CounterTracker()
    assert c.accept("IMU_Attitude", 14) == 0
    assert c.accept("IMU_Attitude", 15) == 0
    assert c.accept("IMU_Attitude", 2) == 2  # 0 and 1 lost (wraps mod 16)
    with pytest.raises(FrameRejected) as exc:
        c.check("IMU_Attitude", 2)
    assert exc.value.reason == "counter_repeat"
    assert c.lost_frames == 2


def test_plausibility_rejects_bands_and_jumps():
    p = Plausibility(DBC, ROBOT)
    ok = {"CYL_RF_Length": 500.0, "CYL_RF_Speed": 0.0, "CYL_RF_Enabled": 1, "CYL_RF_Fault": 0,
          "CYL_RF_AtMin": 0, "CYL_RF_AtMax": 0}
    p.check("CYL_RF_Status", ok, 0.0)
    p.accept("CYL_RF_Status", ok, 0.0)
    p.check("CYL_RF_Status", ok | {"CYL_RF_Length": 501.0}, 0.02)  # 1 mm in 20 ms: within 3x the limit + 1 mm
    with pytest.raises(FrameRejected, match="jumped"):
        p.check("CYL_RF_Status", ok | {"CYL_RF_Length": 520.0}, 0.02)
    with pytest.raises(FrameRejected, match="plausible band"):
        p.check("CYL_RF_Status", ok | {"CYL_RF_Length": 590.0}, 10.0)  # in the DBC range, past the stroke
    with pytest.raises(FrameRejected, match="plausible band"):
        p.check("IMU_Attitude", {"IMU_Roll": 0.0, "IMU_Pitch": 75.0, "IMU_AttitudeValid": 1}, 0.0)


# --------------------------------------------------------------------------------------------------
# property over the bus
# --------------------------------------------------------------------------------------------------
class KinematicPlant:
    """Level body, lengths integrating the applied speeds without any clipping."""

    dt_s = ROBOT.control_period_s
    cylinder_stroke_m = ROBOT.stroke_m
    fault = ""

    def __init__(self, lengths_m: np.ndarray):
        self.lengths_m = np.asarray(lengths_m, dtype=float).copy()
        self.history = [self.lengths_m.copy()]

    def _frame(self, speeds: np.ndarray) -> SensorFrame:
        return SensorFrame(
            roll_rad=0.0, pitch_rad=0.0, roll_rate_rad_s=0.0, pitch_rate_rad_s=0.0,
            cylinder_length_m=self.lengths_m.copy(), cylinder_speed_m_s=np.asarray(speeds, float).copy(),
            arm_angle_rad=np.zeros(4), wheel_force_n=np.full(4, static_wheel_load_n(G)), forward_speed_m_s=0.0,
        )

    def reset(self) -> SensorFrame:
        return self._frame(np.zeros(4))

    def step(self, speeds_m_s: np.ndarray) -> SensorFrame:
        self.lengths_m = self.lengths_m + np.asarray(speeds_m_s) * self.dt_s
        self.history.append(self.lengths_m.copy())
        return self._frame(speeds_m_s)


class Scripted:
    """Returns the given outputs in turn, whatever they are."""

    def __init__(self, outputs):
        self.outputs = list(outputs)
        self.i = 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        out = self.outputs[min(self.i, len(self.outputs) - 1)]
        self.i += 1
        return out, state


floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
actions = st.one_of(
    hnp.arrays(np.float64, 4, elements=floats),
    hnp.arrays(np.float64, 4, elements=st.floats(-3, 3)),
    hnp.arrays(np.float64, (1, 4), elements=floats),
    hnp.arrays(np.float64, st.integers(0, 6), elements=floats),
    floats,
    st.none(),
    st.text(max_size=3),
    st.lists(floats, max_size=5),
)
lengths = hnp.arrays(np.float64, 4, elements=st.floats(G.cylinder_min_m - 0.005, G.cylinder_max_m + 0.005))


def _run_scripted(outputs, start_lengths):
    channel = f"test-deploy-safety-{next(_channels)}"
    clock = LockstepClock()
    plant = KinematicPlant(start_lengths)
    buses = [can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) for _ in range(3)]
    runner_bus, sim_bus, tap = buses
    try:
        sim = SimRobot(sim_bus, plant)
        clock.add_hook(sim.advance_to)
        sim.start()
        cfg = RunnerConfig(duration_s=len(outputs) * ROBOT.control_period_s, handle_sigint=False, post_stop_s=0.04)
        report = Runner(runner_bus, Scripted(outputs), clock, ROBOT, config=cfg).run()
        clock.advance(0.04)  # let the robot apply the last commands
        cmds = []
        while (msg := tap.recv(timeout=0.0)) is not None:
            if msg.arbitration_id == DBC.message(CMD_MESSAGE).frame_id:
                # cantools directly, without our range check: what is really on the wire
                raw = DBC.message(CMD_MESSAGE).decode(msg.data, decode_choices=False)
                cmds.append([raw[s] for s in SPEED_COMMAND_SIGNALS])
        return report, np.array(cmds), plant
    finally:
        for b in buses:
            b.shutdown()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(outputs=st.lists(actions, min_size=1, max_size=4), start=lengths)
def test_no_command_on_the_bus_exceeds_the_limits(outputs, start):
    report, cmds, plant = _run_scripted(outputs, start)
    assert report["armed_tick"] is not None, report["safe_stops"]
    assert len(cmds) > 0
    assert np.all(np.isfinite(cmds))
    assert np.all(np.abs(cmds) <= LIMIT_MM_S + 1e-9)
    # the robot obeyed them: no cylinder went (further) past a stroke end
    hist = np.array(plant.history)
    lo, hi = G.cylinder_min_m, G.cylinder_max_m
    top = np.maximum(hi, start) + 1e-9
    bottom = np.minimum(lo, start) - 1e-9
    assert np.all(hist <= top) and np.all(hist >= bottom)
    invalid = any(np.asarray(o, dtype=object).shape not in ((4,), (1, 4)) for o in outputs)
    if invalid:
        assert report["safe_stops"][0]["cause"] == "controller_error"


def test_full_speed_into_the_end_stops_at_the_end():
    start = np.array([G.cylinder_max_m - 0.003, G.cylinder_min_m + 0.003, 0.5, 0.5])
    report, cmds, plant = _run_scripted([np.array([1.0, -1.0, 1.0, -1.0])] * 20, start)
    final = plant.history[-1]
    assert final[0] == pytest.approx(G.cylinder_max_m, abs=2e-5) and final[0] <= G.cylinder_max_m + 1e-9
    assert final[1] == pytest.approx(G.cylinder_min_m, abs=2e-5) and final[1] >= G.cylinder_min_m - 1e-9
    assert report["stroke_limited_components"] > 0
    assert report["safe_stops"] == []
