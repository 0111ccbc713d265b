"""Hardening of the CAN deployment: foreign frames, fuzzing, exceptions in the loop, bounded memory, timing.

The fuzz tests send >= 10,000 random frames (:func:`wheelleg.deploy.faults.random_frames`: standard and extended IDs,
DLC 0-8, random payloads, valid and invalid checksums and counters, remote and FD frames) at the runner and
at the simulated robot, each on its own and both at once in a lock-step run; nothing may raise, and every
received frame must be counted exactly once (ignored, rejected, accepted or an error frame).
"""

from __future__ import annotations

import itertools
import json
import os
from collections import Counter

import can
import numpy as np
import pytest

import wheelleg_env  # noqa: F401  (registers the envs)
from wheelleg.deploy.clock import LockstepClock
from wheelleg.deploy.dbc import IGNORE_REASONS, REJECT_REASONS, load_dbc
from wheelleg.deploy.faults import FUZZ_KINDS, random_frames
from wheelleg.deploy.realtime import Histogram, TickGc, TickTiming
from wheelleg.deploy.runner import SAFE_STOP_CAUSES, Runner, RunnerConfig
from wheelleg.deploy.sil import sil_session
from wheelleg.deploy.sim_robot import EnvPlant, SimRobot
from wheelleg_env.robot import RobotSpec

DBC = load_dbc()
PERIOD_S = RobotSpec().control_period_s
FUZZ_FRAMES = 10_200
_channels = itertools.count()


def channel() -> str:
    return f"test-deploy-hardening-{os.getpid()}-{next(_channels)}"


class Hold:
    """A controller that commands nothing (the fuzz tests are about the bus, not the levelling)."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros(4), state


class ScriptedBus:
    """A bus whose receive side hands out a list of frames, ``per_tick`` at a time; sends are kept."""

    def __init__(self, frames, per_tick):
        self.frames = list(frames)
        self.per_tick = per_tick
        self._budget = 0
        self.sent = []

    def next_tick(self):
        self._budget = self.per_tick

    def recv(self, timeout=None):
        if self._budget <= 0 or not self.frames:
            return None
        self._budget -= 1
        return self.frames.pop(0)

    def send(self, msg, timeout=None):
        self.sent.append(msg)

    def shutdown(self):
        pass


def _assert_counts_add_up(r, *, error_frames=0):
    assert r["frames_received"] == r["frames_ignored"] + r["frames_rejected"] + r["frames_accepted"] + error_frames
    assert sum(r["rejected_by_reason"].values()) == r["frames_rejected"]
    assert sum(r["ignored_by_reason"].values()) == r["frames_ignored"]
    assert set(r["rejected_by_reason"]) <= set(REJECT_REASONS)
    assert set(r["ignored_by_reason"]) <= set(IGNORE_REASONS) | {"error_frame"}


def _expected_ignored(frames, pc):
    return Counter(r for r in (DBC.ignore_reason(m, pc=pc) for _, m in frames) if r is not None)


def test_fuzz_the_runner_with_random_frames():
    frames = random_frames(FUZZ_FRAMES, seed=1)
    assert Counter(k for k, _ in frames).keys() == set(FUZZ_KINDS)
    bus = ScriptedBus([m for _, m in frames], per_tick=50)
    clock = LockstepClock(0.0)
    # a long arming timeout: the runner keeps reading the fuzz until it is through
    runner = Runner(bus, Hold(), clock, config=RunnerConfig(arm_timeout_s=1e6, handle_sigint=False))
    t = 0.0
    while bus.frames:
        bus.next_tick()
        runner.tick(t)
        t += PERIOD_S
    r = runner.report()
    assert r["frames_received"] == FUZZ_FRAMES and r["internal_errors"] == 0
    _assert_counts_add_up(r)
    assert r["ignored_by_reason"] == dict(_expected_ignored(frames, pc=True))
    assert r["ignored_by_reason"]["extended_id"] >= FUZZ_FRAMES // 3  # the PC's own IDs among them
    print(f"\nfuzz at the runner: {r['frames_received']} frames: accepted {r['frames_accepted']}, rejected "
          f"{r['frames_rejected']} {r['rejected_by_reason']}, ignored {r['frames_ignored']} {r['ignored_by_reason']}; "
          f"safe stops {[s['cause'] for s in r['safe_stops']]}")
    assert all(s["cause"] in SAFE_STOP_CAUSES and s["cause"] != "internal_error" for s in r["safe_stops"])


def test_fuzz_the_simulated_robot_with_random_frames():
    frames = random_frames(FUZZ_FRAMES, seed=2)
    bus = ScriptedBus([m for _, m in frames], per_tick=50)
    plant = EnvPlant(case="table3-1", seed=0)
    try:
        sim = SimRobot(bus, plant)
        sim.start()
        t = 0.0
        while bus.frames:
            bus.next_tick()
            t += PERIOD_S
            sim.advance_to(t)
        r = sim.report()
    finally:
        plant.close()
    assert r["frames_received"] == FUZZ_FRAMES
    _assert_counts_add_up(r)
    assert r["ignored_by_reason"] == dict(_expected_ignored(frames, pc=False))
    print(f"\nfuzz at the simulated robot: {r['frames_received']} frames: accepted {r['frames_accepted']}, rejected "
          f"{r['frames_rejected']} {r['rejected_by_reason']}, ignored {r['frames_ignored']} {r['ignored_by_reason']}; "
          f"VCU {r['vcu_state']}")


def test_fuzz_both_ends_at_once_in_a_lockstep_run():
    """A third node sprays random frames during a run: both ends stay up, the run goes on, both count.

    Well-formed frames (a valid checksum) are left out here: a random but valid VCU_Status or command is a
    legitimate reason to stop, which would end the run before the fuzz is through (the tests above send them).
    """
    frames = [(k, m) for k, m in random_frames(2 * FUZZ_FRAMES, seed=3)
              if k not in ("valid_frame", "dbc_id_valid_checksum")][:FUZZ_FRAMES]
    per_tick = 60
    cfg = RunnerConfig(duration_s=4.0, handle_sigint=False)
    ch = channel()
    with sil_session(Hold(), channel=ch, config=cfg) as session:
        sprayer = can.Bus(interface="virtual", channel=ch)
        pending = [m for _, m in frames]

        def spray(_t):
            for _ in range(min(per_tick, len(pending))):
                sprayer.send(pending.pop(0))

        session.clock.hooks.insert(0, spray)
        try:
            report = session.run()
        finally:
            sprayer.shutdown()
    sent = FUZZ_FRAMES - len(pending)
    assert sent >= 10_000
    _assert_counts_add_up(report, error_frames=report["error_frames"])
    _assert_counts_add_up(report["sim"])
    assert report["internal_errors"] == 0
    assert report["end_reason"] == "duration", report["safe_stops"]
    assert report["ignored_by_reason"].get("extended_id", 0) > 0 and report["sim"]["ignored_by_reason"]["extended_id"] > 0
    print(f"\nfuzz at both ends ({sent} frames): runner received {report['frames_received']} "
          f"(ignored {report['frames_ignored']}, rejected {report['frames_rejected']}, accepted "
          f"{report['frames_accepted']}), robot received {report['sim']['frames_received']} (ignored "
          f"{report['sim']['frames_ignored']}, rejected {report['sim']['frames_rejected']}, accepted "
          f"{report['sim']['frames_accepted']}); end {report['end_reason']}")


def test_extended_id_frames_of_the_pcs_ids_are_ignored_in_a_run():
    """The issue's crash: python-can's default Message() is extended; 0x050-0x052 as 29-bit IDs at the robot."""
    cfg = RunnerConfig(duration_s=1.0, handle_sigint=False)
    ch = channel()
    with sil_session(Hold(), channel=ch, config=cfg) as session:
        careless = can.Bus(interface="virtual", channel=ch)

        def send(_t):
            for frame_id in (0x050, 0x051, 0x052, 0x0A0):
                careless.send(can.Message(arbitration_id=frame_id, data=bytes(8)))  # is_extended_id=True

        session.clock.hooks.insert(0, send)
        try:
            report = session.run()
        finally:
            careless.shutdown()
    assert report["end_reason"] == "duration" and report["internal_errors"] == 0
    n = report["sim"]["ignored_by_reason"]["extended_id"]
    assert n >= 4 * 50 and report["ignored_by_reason"]["extended_id"] == n


# --------------------------------------------------------------------------------------------------
# exceptions inside the loop end in a safe stop with the cause in the report
# --------------------------------------------------------------------------------------------------
class BrokenPlant(EnvPlant):
    """The simulated robot's physics raising at its 30th step (a bug in code the lock-step clock runs)."""

    def step(self, speeds_m_s):
        if self.time_s > 29.5 * self.dt_s:
            raise KeyError(81)
        return super().step(speeds_m_s)


def test_an_exception_in_the_loop_safe_stops_with_the_cause():
    cfg = RunnerConfig(duration_s=2.0, handle_sigint=False)
    plant = BrokenPlant(case="table3-1", seed=0)
    try:
        with sil_session(Hold(), channel=channel(), config=cfg, plant=plant) as session:
            report = session.run()
    finally:
        plant.close()
    assert report["end_reason"] == "safe_stop:internal_error"
    stop = report["safe_stops"][0]
    assert stop["cause"] == "internal_error" and "KeyError: 81" in stop["detail"] and "step" in stop["detail"]
    # the stop went out: zero speeds and DISABLE after it
    sent = [v for t, v in session.runner.commands if t >= stop["time_s"] - 1e-9]
    assert sent and all(np.all(v == 0) for v in sent)
    json.dumps(report, default=str)  # the report is still written


def test_an_exception_in_a_recorder_safe_stops():
    class BadRerun:
        def log_tick(self, *args):
            raise RuntimeError("disk full")

        def close(self):
            pass

    cfg = RunnerConfig(duration_s=1.0, handle_sigint=False)
    with sil_session(Hold(), channel=channel(), config=cfg) as session:
        session.runner.rerun = BadRerun()
        report = session.run()
    assert report["end_reason"] == "safe_stop:internal_error"
    assert "RuntimeError: disk full" in report["safe_stops"][0]["detail"]


# --------------------------------------------------------------------------------------------------
# bounded memory, timing, the collector
# --------------------------------------------------------------------------------------------------
def test_commands_are_a_ring_buffer_and_the_report_has_the_timing():
    cfg = RunnerConfig(duration_s=2.0, handle_sigint=False, history_ticks=40, record_observations=True)
    with sil_session(Hold(), channel=channel(), config=cfg) as session:
        report = session.run()
    runner = session.runner
    assert len(runner.commands) == 40 and len(runner.observations) == 40
    assert report["commands_sent"] > 100
    assert runner.commands[-1][0] > runner.commands[0][0]  # the newest are kept
    timing = report["timing"]
    for key in ("tick_period_ms", "tick_jitter_ms", "tick_lateness_ms", "compute_ms"):
        assert set(timing[key]) == {"n", "p50", "p99", "max", "mean"}
        assert timing[key]["p50"] <= timing[key]["p99"] <= timing[key]["max"]
    assert timing["tick_period_ms"]["p50"] == pytest.approx(20.0, abs=0.011)  # lock-step: on the grid
    assert timing["gc"]["collect_ms"]["n"] > 100


def test_histogram_quantiles_and_bounded_size():
    h = Histogram(bin_s=1e-3, max_s=0.1)
    for v in np.linspace(0.0, 0.099, 100):
        h.add(v)
    h.add(5.0)  # past the last bin: kept as the maximum
    assert h.counts.size == 101 and h.n == 101
    assert h.quantile(0.5) == pytest.approx(0.050, abs=1e-3 + 1e-9)  # to one bin
    assert h.max_s == 5.0 and h.summary_ms()["max"] == 5000.0
    assert Histogram().quantile(0.5) is None


def test_tick_gc_freezes_disables_and_restores():
    import gc

    assert gc.isenabled()
    with TickGc() as outer:
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        with TickGc():  # a second holder (the simulated robot's thread)
            pass
        assert not gc.isenabled()  # still held by the outer one
        junk = []
        junk.append(junk)  # a cycle
        del junk
        outer.between_ticks()
        assert outer.collect_s.n == 1
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_tick_gc_freeze_if_held_freezes_only_inside_a_holder():
    """The simulated robot freezes its reset's objects before its first frame only where a loop holds the
    collector (``wheelleg sim-robot``); elsewhere (lock-step tests) it leaves the collector alone."""
    import gc

    TickGc.freeze_if_held()
    assert gc.get_freeze_count() == 0 and gc.isenabled()
    with TickGc():
        before = gc.get_freeze_count()
        made = [[i] for i in range(1000)]  # start-up objects made after the holder froze the heap
        TickGc.freeze_if_held()
        assert gc.get_freeze_count() >= before + len(made)
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_tick_timing_counts_stalls_and_keeps_what_the_time_went_to():
    t = TickTiming(0.02, max_stalls=2)
    starts = [0.0, 0.02, 0.04, 0.10, 0.12, 0.16, 0.30]  # periods 20, 20, 60, 20, 40, 140 ms
    for k, start in enumerate(starts):
        t.tick(start, start, 0.001, {"work": 0.002, "gc": 0.0005, "wake_late": 0.001 * k})
    stalls = t.report()["stalls"]
    assert stalls["over_ms"] == 30.0 and stalls["count"] == 3  # 60, 40 and 140 ms
    assert stalls["first"] == [  # only the first two kept, in ms, with when each began
        {"at_s": 0.04, "period_ms": 60.0, "work_ms": 2.0, "gc_ms": 0.5, "wake_late_ms": 3.0},
        {"at_s": 0.12, "period_ms": 40.0, "work_ms": 2.0, "gc_ms": 0.5, "wake_late_ms": 5.0},
    ]
    assert TickTiming(0.02).report()["stalls"] == {"over_ms": 30.0, "count": 0, "first": []}



# --------------------------------------------------------------------------------------------------
# the committed zip deploys, with the observation filters of evaluation; pickle failures say the code ran
# --------------------------------------------------------------------------------------------------
COMMITTED = os.path.join(os.path.dirname(__file__), "..", "policies", "ppo-dagger-exact")


def test_the_committed_zip_deploys_like_its_onnx(tmp_path):
    from wheelleg.cli import main

    reports = {}
    for name, extra in (("zip", ["--allow-pickle"]), ("onnx", [])):
        out = tmp_path / f"{name}.json"
        rc = main(["deploy", "--controller", f"policy:{COMMITTED}/model.{name}", *extra, "--sim", "--duration", "1",
                   "--channel", channel(), "--json", str(out)])
        reports[name] = json.loads(out.read_text())
        assert rc == 0 and reports[name]["end_reason"] == "duration"
    # the same filters on the same bus observations: the same attitude to the bus's resolution
    for key in ("final_pitch_deg", "final_roll_deg"):
        assert reports["zip"][key] == pytest.approx(reports["onnx"][key], abs=2e-3)


def test_pickle_failures_say_the_files_code_has_run(tmp_path):
    import pickle
    import zipfile

    from wheelleg.learned.policy import PolicyLoadError, load_policy

    bogus = tmp_path / "bogus" / "model.zip"
    bogus.parent.mkdir()
    with zipfile.ZipFile(bogus, "w") as z:
        z.writestr("data", "{}")
    with pytest.raises(PolicyLoadError, match="HAS ALREADY RUN"):
        load_policy(bogus, allow_pickle=True)
    # a real model beside a vecnormalize.pkl that is no VecNormalize (the AttributeError on an int)
    run = tmp_path / "run"
    run.mkdir()
    import shutil

    for f in ("model.zip", "obs_filter.json"):
        shutil.copy(os.path.join(COMMITTED, f), run / f)
    (run / "vecnormalize.pkl").write_bytes(pickle.dumps(42))
    with pytest.raises(PolicyLoadError, match="not an SB3 VecNormalize.*HAS ALREADY RUN"):
        load_policy(run / "model.zip", allow_pickle=True)
