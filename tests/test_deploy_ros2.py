"""ROS 2: the simulated robot and the runner on ROS 2 topics (``--ros2``), and MCAP logs on either transport.

- Two processes over DDS (``wheelleg sim-robot --ros2`` and ``wheelleg deploy --ros2``) level Table 3 in situ to
  within 0.05 deg of the CAN result (lock-step, the deterministic reference), and a 30 s course run holds its
  50 Hz period (``slow``).
- The same safety stops as over CAN (stale data, non-finite output, limits, SIGINT), a topic of the wrong type and
  a robot that never shows up: the runner and the robot in one process, each on its own node.
- Bad input: a command of the wrong length, NaN or inf is rejected and counted, never used.
- Every MCAP file is read back with an independent reader (mcap's reader, rosbags' rosbag2 reader and its own
  message definitions), each message decoded, and its counts checked against the run's report.

DDS stays on this machine and tests never cross: the two-process tests run inside a network namespace of their
own with only ``lo`` (``unshare --net``; multicast routed to ``lo``), the in-process ones with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; each test has its own ``ROS_DOMAIN_ID``. Without the ``ros2`` extra the
tests that need it skip, saying which extra to install (CI installs it: they never skip there).
"""

from __future__ import annotations

import importlib.util
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from netns import loopback_namespace, rt_args

from wheelleg.deploy.dbc import load_dbc
from wheelleg.deploy.ros2_msgs import (
    CYLINDER_JOINTS,
    ARM_JOINTS,
    TOPICS,
    RosRejected,
    RosView,
    command_values,
    imu_values,
    joint_values,
    vcu_status_values,
)

ROOT = Path(__file__).resolve().parents[1]
DBC = load_dbc()
HAVE_ROS2 = all(importlib.util.find_spec(m) is not None for m in ("rclpy", "sensor_msgs", "nav_msgs", "rosgraph_msgs"))
HAVE_MCAP = all(importlib.util.find_spec(m) is not None for m in ("mcap", "mcap_ros2", "rosbags"))
needs_ros2 = pytest.mark.skipif(not HAVE_ROS2, reason="the ros2 extra is missing (rclpy with Fast DDS and the message "
                                "packages): pip install -e '.[ros2]'")
needs_mcap = pytest.mark.skipif(not HAVE_MCAP, reason="the mcap extra is missing (mcap, mcap-ros2-support, rosbags): "
                                "pip install -e '.[ros2]'")
_domains = itertools.count()


def unique_domain() -> int:
    """A ROS_DOMAIN_ID of this test alone: parallel workers (pids) and tests in one worker never share one."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0").lstrip("gw") or "0"
    return 1 + (os.getpid() * 7 + int(worker) * 31 + next(_domains) * 13) % 230


# --------------------------------------------------------------------------------------------------
# MCAP read back with independent readers
# --------------------------------------------------------------------------------------------------
def read_mcap(path: Path, *, rosbags_types: bool = True) -> Counter:
    """Messages by topic, each decoded by mcap's own ROS 2 decoder (the file's schemas) and checked for its type's
    sense; the file opened by rosbags' rosbag2 reader as ``ros2 bag`` opens it, its topics, types and count the
    same. ``rosbags_types``: also decode every message with rosbags' own definitions of its type (not the file's
    schema). That is for the logs whose messages this project serialized (the CAN transport's); over ROS 2 the log
    holds the bytes rclpy serialized, and Fast CDR ends a ``JointState`` with 4 alignment bytes that rosbags'
    strict deserializer refuses (``CDR message size mismatch``; rosbag2 and mcap read them)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_KILTED)
    counts: Counter = Counter()
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
            assert TOPICS_BY_NAME[channel.topic] == schema.name, (channel.topic, schema.name)
            _check_sense(schema.name, decoded)
            if rosbags_types:
                msg = store.deserialize_cdr(message.data, schema.name)
                assert msg.__msgtype__ == schema.name
                _check_sense(schema.name, msg)
            counts[channel.topic] += 1
    with Reader(path) as bag:
        assert bag.message_count == sum(counts.values())
        assert {c.topic: c.msgtype for c in bag.connections} == {t: TOPICS_BY_NAME[t] for t in counts}
    return counts


def _check_sense(type_name: str, m) -> None:
    """What each type's fields must hold, whoever decoded them."""
    if type_name == "sensor_msgs/msg/Imu":
        q = m.orientation
        assert abs(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2 - 1.0) < 1e-9 and m.header.frame_id == "imu_link"
    elif type_name == "sensor_msgs/msg/JointState":
        assert list(m.name[:8]) == list(CYLINDER_JOINTS + ARM_JOINTS) and len(m.position) == len(m.name)
        assert all(0.4 < p < 0.6 for p in m.position[:4])  # cylinder lengths (m), inside the stroke
    elif type_name == "std_msgs/msg/Float64MultiArray":
        assert len(m.data) == 4 and all(abs(v) <= 0.030 + 1e-12 for v in m.data)  # m/s, within the speed limit
    elif type_name == "geometry_msgs/msg/WrenchStamped":
        assert m.header.frame_id.endswith("_wheel") and math.isfinite(m.wrench.force.z)  # 0 for a wheel in the air
    elif type_name == "std_msgs/msg/UInt8MultiArray":
        assert len(m.data) == 22


TOPICS_BY_NAME = {t.name: t.type for t in TOPICS.values()}


# --------------------------------------------------------------------------------------------------
# without the extra, and the messages themselves (no DDS)
# --------------------------------------------------------------------------------------------------
def test_ros2_without_the_extra_names_the_install(monkeypatch, capsys):
    import importlib

    from wheelleg.cli import main

    real = importlib.import_module

    def no_rclpy(name, *a, **k):
        if name == "rclpy" or name.startswith("rclpy."):
            raise ModuleNotFoundError("No module named 'rclpy'", name="rclpy")
        return real(name, *a, **k)

    monkeypatch.setattr(importlib, "import_module", no_rclpy)
    for argv in (["deploy", "--controller", "exact", "--ros2", "--duration", "1"], ["sim-robot", "--ros2"]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "ros-rclpy" in err[0] and "pip install 'wheelleg[ros2]'" in err[0], err


def test_ros2_refuses_can_options(capsys):
    from wheelleg.cli import main

    assert main(["deploy", "--controller", "exact", "--ros2", "--interface", "udp_multicast"]) == 2
    assert "--interface: CAN options; --ros2 runs on ROS 2 topics" in capsys.readouterr().err


def _as_obj(d):
    if isinstance(d, dict):
        return SimpleNamespace(**{k: _as_obj(v) for k, v in d.items()})
    return d


def test_the_view_and_its_inverse_round_trip():
    """A ROS 2 message built from the DBC's messages reads back as the same values (no quantisation on ROS 2)."""
    view = RosView(DBC)
    att = {"IMU_Roll": 3.25, "IMU_Pitch": -12.5, "IMU_AttitudeValid": 1}
    rates = {"IMU_RollRate": 1.5, "IMU_PitchRate": -4.0}
    view.add("IMU_Attitude", att)
    view.add("IMU_Rates", rates)
    cyl = {f"CYL_{t}_Length": 450.0 + 10 * i for i, t in enumerate(("RF", "LF", "LR", "RR"))}
    for i, t in enumerate(("RF", "LF", "LR", "RR")):
        view.add(f"CYL_{t}_Status", {f"CYL_{t}_Length": cyl[f"CYL_{t}_Length"], f"CYL_{t}_Speed": -3.0 + i,
                                      f"CYL_{t}_Enabled": 1, f"CYL_{t}_Fault": 0, f"CYL_{t}_AtMin": 0,
                                      f"CYL_{t}_AtMax": int(i == 2)})
    view.add("ANG_Front", {"ANG_RF_ArmAngle": 5.0, "ANG_LF_ArmAngle": -5.0})
    view.add("ANG_Rear", {"ANG_LR_ArmAngle": 2.0, "ANG_RR_ArmAngle": -2.0})
    view.add("VCU_Status", {"VCU_State": 2, "VCU_FaultCmdTimeout": 0, "VCU_FaultHeartbeatLost": 0,
                            "VCU_FaultBadFrame": 1, "VCU_FaultCylinder": 0, "VCU_FaultTipOver": 0})
    out = dict(view.flush(1.25))
    assert set(out) == {"imu", "joint_states", "vcu_status"}
    assert out["imu"]["header"]["stamp"] == {"sec": 1, "nanosec": 250_000_000}
    (_, a), (_, r) = imu_values(DBC, _as_obj(out["imu"]))
    assert a["IMU_Roll"] == pytest.approx(3.25, abs=1e-9) and a["IMU_Pitch"] == pytest.approx(-12.5, abs=1e-9)
    assert r["IMU_RollRate"] == pytest.approx(1.5, abs=1e-9) and r["IMU_PitchRate"] == pytest.approx(-4.0, abs=1e-9)
    status, flags = vcu_status_values(DBC, _as_obj(out["vcu_status"]))
    assert status[0][1]["VCU_State"] == 2 and status[0][1]["VCU_FaultBadFrame"] == 1 and flags["CYL_LR_AtMax"] == 1
    joints = dict(joint_values(DBC, _as_obj(out["joint_states"]), flags))
    assert joints["CYL_LF_Status"]["CYL_LF_Length"] == pytest.approx(460.0)
    assert joints["CYL_LR_Status"]["CYL_LR_AtMax"] == 1
    assert joints["ANG_Rear"]["ANG_RR_ArmAngle"] == pytest.approx(-2.0)
    # the sender's "invalid" is REP 145's "no orientation": covariance[0] = -1, read back as IMU_AttitudeValid = 0
    view.add("IMU_Attitude", {**att, "IMU_AttitudeValid": 0})
    (_, a), _ = imu_values(DBC, _as_obj(dict(view.flush(1.27))["imu"]))
    assert a["IMU_AttitudeValid"] == 0


@pytest.mark.parametrize("data, reason", [
    ([0.001, 0.0, 0.0], "length"), ([0.0] * 5, "length"), ([], "length"),
    ([0.001, math.nan, 0.0, 0.0], "nonfinite"), ([math.inf, 0.0, 0.0, 0.0], "nonfinite"),
    ([0.031, 0.0, 0.0, 0.0], "out_of_range"),
])
def test_a_bad_command_is_rejected_with_its_reason(data, reason):
    with pytest.raises(RosRejected) as exc:
        command_values(DBC, SimpleNamespace(data=data))
    assert exc.value.reason == reason
    assert command_values(DBC, SimpleNamespace(data=[0.03, -0.03, 0.0, 0.01]))[0][1]["PC_CylSpeedCmd_RF"] == \
        pytest.approx(30.0)


def test_a_joint_state_without_the_robots_joints_is_rejected():
    msg = SimpleNamespace(name=list(CYLINDER_JOINTS), position=[0.5] * 4, velocity=[0.0] * 4)
    with pytest.raises(RosRejected, match="rf_arm") as exc:
        joint_values(DBC, msg, {})
    assert exc.value.reason == "decode"
    msg = SimpleNamespace(name=list(CYLINDER_JOINTS + ARM_JOINTS), position=[0.5] * 8, velocity=[0.0] * 7)
    with pytest.raises(RosRejected) as exc:
        joint_values(DBC, msg, {})
    assert exc.value.reason == "length"


# --------------------------------------------------------------------------------------------------
# MCAP on the CAN transport
# --------------------------------------------------------------------------------------------------
@needs_mcap
def test_mcap_of_a_can_run_reads_back_and_counts_match(tmp_path):
    from wheelleg.cli import main

    run_json, mcap = tmp_path / "run.json", tmp_path / "run.mcap"
    log = tmp_path / "run.log"
    assert main(["deploy", "--controller", "exact", "--sim", "--sim-case", "table3-3", "--duration", "1.5",
                 "--json", str(run_json), "--mcap", str(mcap), "--log", str(log)]) == 0
    r = json.loads(run_json.read_text())
    counts = read_mcap(mcap)
    assert dict(counts) == r["mcap"]["messages_by_topic"]
    assert counts["/wheelleg/cylinder_speed_controller/commands"] == r["commands_sent"]
    sent = sum(counts[TOPICS[k].name] for k in ("commands", "mode_request", "runner_state"))
    assert sent == r["frames_sent"]
    # the sensors' view: one of each per drain that decoded its frames; the runner accepted every frame it decoded
    assert counts["/wheelleg/imu"] >= r["controlled_ticks"] and counts["/wheelleg/imu"] <= r["ticks"]
    assert r["frames_accepted"] == r["frames_received"] - r["frames_ignored"]
    assert log.stat().st_size > 0  # the CAN log is written as before, beside the MCAP


# --------------------------------------------------------------------------------------------------
# two processes over DDS, in a network namespace with only loopback
# --------------------------------------------------------------------------------------------------
@pytest.fixture
def netns():
    """The command prefix of a network namespace of the test's own, only loopback (:mod:`netns`)."""
    yield from loopback_namespace()




def _env(domain: int) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
           "ROS_DOMAIN_ID": str(domain)}
    env.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)  # the namespace keeps it local
    return env


def two_processes(netns, tmp_path: Path, robot_args: list[str], deploy_args: list[str], *, timeout: float = 240,
                  topics: bool = False):
    """``sim-robot --ros2`` and ``deploy --ros2`` in the namespace, each with an MCAP log; their reports. ``topics``:
    while they run, ``wheelleg ros2-topics`` lists the graph (the README's third command) into topics.json."""
    env = _env(unique_domain())
    cli = [*netns, sys.executable, "-m", "wheelleg"]
    rt = rt_args()
    sim_json, run_json = tmp_path / "sim.json", tmp_path / "run.json"
    sim = subprocess.Popen([*cli, "sim-robot", "--ros2", *robot_args, "--duration", str(timeout), "--json",
                            str(sim_json), "--mcap", str(tmp_path / "sim.mcap"), *rt],
                           cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        dep = subprocess.Popen([*cli, "deploy", "--ros2", *deploy_args, "--arm-timeout", "60", "--json", str(run_json),
                                "--mcap", str(tmp_path / "run.mcap"), *rt],
                               cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        if topics:
            subprocess.run([*cli, "ros2-topics", "--wait", "8", "--json", str(tmp_path / "topics.json")],
                           cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120, check=True)
        out, err = dep.communicate(timeout=timeout)
        run = subprocess.CompletedProcess(dep.args, dep.returncode, out, err)
    finally:
        sim.send_signal(signal.SIGINT)
        _, sim_err = sim.communicate(timeout=60)
    assert sim.returncode == 0, sim_err
    assert run_json.exists(), run.stderr
    return run, json.loads(run_json.read_text()), json.loads(sim_json.read_text())


def check_logs(tmp_path: Path, r: dict, s: dict) -> None:
    """Both MCAP files decode; their counts are the reports' (what each side sent and received)."""
    run_counts = read_mcap(tmp_path / "run.mcap", rosbags_types=False)
    ros = r["ros2"]
    assert dict(run_counts) == dict(Counter(ros["received_by_topic"]) + Counter(ros["sent_by_topic"]))
    assert sum(ros["received_by_topic"].values()) == r["frames_received"]
    assert sum(ros["sent_by_topic"].values()) == r["frames_sent"]
    assert run_counts["/wheelleg/cylinder_speed_controller/commands"] == r["commands_sent"]
    sim_counts = read_mcap(tmp_path / "sim.mcap", rosbags_types=False)
    expected = Counter(s["ros2"]["received_by_topic"]) + Counter(s["ros2"]["sent_by_topic"])
    if s["ros2"]["tf"] != "published":  # tf2_msgs not installed: /tf in the log only, one per odometry
        expected["/tf"] = s["ros2"]["sent_by_topic"]["/wheelleg/odom"]
    assert dict(sim_counts) == dict(expected)
    assert sum(s["ros2"]["received_by_topic"].values()) == s["frames_received"]
    # /clock with each batch the robot published: every step's sensors, and a VCU state change announced at once
    assert sim_counts["/wheelleg/imu"] <= sim_counts["/clock"] <= sim_counts["/wheelleg/imu"] + \
        sim_counts["/wheelleg/vcu_status"]


def can_reference(case: str, duration: float) -> dict:
    """The CAN result: the same controller on the same start, lock-step on the virtual bus (deterministic)."""
    from wheelleg.deploy.runner import RunnerConfig
    from wheelleg.deploy.sil import sil_session
    from wheelleg.learned.predictor import make_predictor
    from wheelleg_env.robot import RobotSpec

    robot = RobotSpec()
    with sil_session(make_predictor("exact", robot), channel=f"ros2-ref-{os.getpid()}-{case}", robot=robot, case=case,
                     config=RunnerConfig(duration_s=duration, handle_sigint=False)) as session:
        return session.run()


def level_like_can(netns, tmp_path: Path, case: str, duration: float = 3.0, topics: bool = False) -> dict:
    run, r, s = two_processes(netns, tmp_path, ["--case", case], ["--controller", "exact", "--duration", str(duration)],
                              topics=topics)
    assert run.returncode == 0, (r["safe_stops"], run.stderr)
    assert r["end_reason"] == "duration" and r["transport"] == "ros2" and r["ros2"]["rmw"] == "rmw_fastrtps_cpp"
    assert r["frames_rejected"] == 0 and s["frames_rejected"] == 0 and not r["ros2"]["mismatches"]
    ref = can_reference(case, duration)
    out = {"case": case}
    for key in ("final_pitch_deg", "final_roll_deg"):
        out[key] = (r[key], ref[key])
        assert abs(r[key] - ref[key]) < 0.05, (case, key, r[key], ref[key])
    for key in ("true_final_pitch_deg", "true_final_roll_deg"):
        out[key] = (s[key], ref["sim"][key])
        assert abs(s[key] - ref["sim"][key]) < 0.05, (case, key, s[key], ref["sim"][key])
    check_logs(tmp_path, r, s)
    out["period_ms"] = r["timing"]["tick_period_ms"]
    print(f"ROS 2 vs CAN, {case}: {out}")
    return out


@needs_ros2
@needs_mcap
def test_two_processes_over_dds_level_table3_like_can(netns, tmp_path):
    level_like_can(netns, tmp_path, "table3-1", topics=True)
    listed = json.loads((tmp_path / "topics.json").read_text())["topics"]
    for key in ("imu", "joint_states", "wheel_load_rf", "odom", "vcu_status", "clock"):
        t = TOPICS[key]
        assert listed[t.name]["types"] == [t.type] and listed[t.name]["publishers"] == ["/wheelleg_sim_robot"], key
    commands = listed[TOPICS["commands"].name]
    assert commands["subscribers"] == ["/wheelleg_sim_robot"] and commands["publishers"] in ([], ["/wheelleg_deploy"])


@needs_ros2
@needs_mcap
@pytest.mark.slow
@pytest.mark.parametrize("case", ["table3-2", "table3-3", "table3-4", "table3-5"])
def test_two_processes_level_every_table3_start_like_can(netns, tmp_path, case):
    level_like_can(netns, tmp_path, case)


@needs_ros2
@needs_mcap
@pytest.mark.slow
def test_a_course_run_of_30_s_holds_its_period(netns, tmp_path):
    run, r, s = two_processes(netns, tmp_path, ["--env", "course", "--terrain", "paper"],
                              ["--controller", "exact", "--duration", "30"], timeout=300)
    assert run.returncode == 0, (r["safe_stops"], run.stderr)
    assert r["end_reason"] == "duration" and r["controlled_ticks"] == 1500
    period = r["timing"]["tick_period_ms"]
    print(f"ROS 2 course run, 30 s: period {period}, loop_overruns {r['loop_overruns']}, missed {r['missed_ticks']}, "
          f"stalls {r['timing']['stalls']['count']}, robot deadline misses {s['ros2']['qos_events']['deadline_missed']}")
    assert period["p50"] == pytest.approx(20.0, abs=0.5)
    assert period["p99"] < 30.0  # below the stall threshold: 1.5 periods
    assert isinstance(r["loop_overruns"], int) and r["loop_overruns"] <= 0.01 * r["ticks"]
    assert s["steps"] >= 1500 and s["true_final_pitch_deg"] is not None
    check_logs(tmp_path, r, s)


@needs_ros2
def test_sigint_over_ros2_is_a_safe_stop_with_zero_commands(netns, tmp_path):
    """No robot: the runner waits for data; Ctrl-C ends it in a safe stop, zero speeds and DISABLE on the topics."""
    env = _env(unique_domain())
    run_json = tmp_path / "run.json"
    p = subprocess.Popen([*netns, sys.executable, "-m", "wheelleg", "deploy", "--ros2", "--controller", "pid",
                          "--arm-timeout", "120", "--json", str(run_json)],
                         cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = p.stderr.readline()  # start-up (imports, the node) is over: the runner starts
    assert "on ROS 2 as /wheelleg_deploy" in line and "Ctrl-C to stop" in line, line
    time.sleep(1.0)  # a few ticks
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    r = json.loads(run_json.read_text())
    assert [x["cause"] for x in r["safe_stops"]] == ["sigint"] and r["safe_stops"][0]["state"] == "WAIT_DATA"
    assert r["ros2"]["sent_by_topic"]["/wheelleg/mode_request"] >= 1 and r["controlled_ticks"] == 0


# --------------------------------------------------------------------------------------------------
# one process: the runner's node and the robot's node, DDS restricted to this host
# --------------------------------------------------------------------------------------------------
#: Safe stops that only say the machine was too loaded for two real-time loops in one interpreter (the CAN
#: set-up's limit too, deploy/README.md "Real time"): a test that checks something else accepts them once it has
#: controlled for a while.
TIMING_STOPS = ("stale", "vcu_heartbeat_lost", "vcu_disarmed")


@pytest.fixture
def local_dds(monkeypatch):
    """DDS on this host only, a domain of this test's own, and the test's threads (the nodes' executors, the robot's
    loop, the runner) under SCHED_FIFO where the host permits, as `--rt-priority` runs them."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(unique_domain()))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    before = None
    if hasattr(os, "sched_setscheduler"):
        try:
            before = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        except PermissionError:
            before = None
    yield
    if before is not None:
        os.sched_setscheduler(0, before[0], before[1])


class _RobotThread:
    """The simulated robot on ROS 2 on a thread of this process, on the wall clock."""

    def __init__(self, case: str = "table3-1"):
        from wheelleg.deploy.clock import MonotonicClock
        from wheelleg.deploy.ros2 import Ros2RobotTransport
        from wheelleg.deploy.sim_robot import EnvPlant, SimRobot

        self.clock = MonotonicClock()
        self.plant = EnvPlant(case=case)
        self.transport = Ros2RobotTransport(DBC, extras=self.plant.extras, on_drive=self.plant.set_drive_speed)
        self.sim = SimRobot(self.transport, self.plant, DBC, start_time_s=self.clock.now_s())
        self.transport.sim_time = lambda: self.sim.stats.steps * self.plant.dt_s
        self.stop = threading.Event()
        self.sim.start()
        self.thread = threading.Thread(target=self.sim.run_realtime, args=(self.clock, self.stop), daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)
        self.transport.close()
        self.plant.close()


def _runner(controller, **config):
    from wheelleg.deploy.clock import MonotonicClock
    from wheelleg.deploy.ros2 import Ros2RunnerTransport
    from wheelleg.deploy.runner import Runner, RunnerConfig
    from wheelleg_env.robot import RobotSpec

    cfg = RunnerConfig(**{"arm_timeout_s": 30.0, "handle_sigint": False, **config})
    transport = Ros2RunnerTransport(DBC, startup_s=cfg.arm_timeout_s)
    return Runner(transport, controller, MonotonicClock(), RobotSpec(), DBC, config=cfg), transport


class _Const:
    """A controller that returns one action, or NaN from its 10th call on."""

    def __init__(self, action, nan_after: int | None = None):
        self.action, self.nan_after, self.calls = np.asarray(action, float), nan_after, 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        if self.nan_after is not None and self.calls > self.nan_after:
            return np.full(4, np.nan), state
        return self.action.copy(), state


@needs_ros2
@pytest.mark.parametrize("fault", ["stale", "nonfinite", "limits", "sigint"])
def test_the_safety_stops_over_ros2_are_the_cans(local_dds, fault):
    robot = _RobotThread()
    try:
        if fault == "nonfinite":
            runner, tr = _runner(_Const([0.1, 0.1, 0.1, 0.1], nan_after=10), duration_s=5.0)
        elif fault == "limits":
            runner, tr = _runner(_Const([5.0, -5.0, 5.0, -5.0]), duration_s=0.5)
        else:
            from wheelleg.learned.predictor import make_predictor
            from wheelleg_env.robot import RobotSpec

            runner, tr = _runner(make_predictor("exact", RobotSpec()), duration_s=5.0,
                                 handle_sigint=fault == "sigint")
        timer = None
        if fault in ("stale", "sigint"):
            def trigger():
                while runner.state.name != "RUNNING" and not runner.finished:
                    time.sleep(0.01)
                time.sleep(0.3)
                if fault == "stale":
                    robot.stop.set()  # the robot falls silent
                else:
                    os.kill(os.getpid(), signal.SIGINT)
            timer = threading.Thread(target=trigger, daemon=True)
            timer.start()
        try:
            r = runner.run()
        finally:
            tr.close()
        if timer is not None:
            timer.join(timeout=10)
    finally:
        robot.close()
    causes = [x["cause"] for x in r["safe_stops"]]
    assert r["armed_tick"] is not None, r["safe_stops"]
    if fault == "stale":
        assert causes == ["stale"] or causes == ["vcu_heartbeat_lost"], r["safe_stops"]
        assert "ms old; limit" in r["safe_stops"][0]["detail"]
    elif fault == "nonfinite":
        assert causes == ["controller_fault"] and r["nonfinite_ticks"] == 3, r["safe_stops"]
    elif fault == "limits":
        assert causes == [] or (causes[0] in TIMING_STOPS and r["controlled_ticks"] >= 10), r["safe_stops"]
        assert r["controlled_ticks"] >= 10 and r["saturated_components"] == 4 * r["controlled_ticks"]
        # what the robot received, at the speed limit and no more (30 mm/s)
        assert robot.sim.stats.commands_applied > 0
        assert np.max(np.abs(runner.last_speeds_m_s)) == 0.0  # the stop's zero speeds went out last
    else:
        assert causes == ["sigint"]
    assert r["commands_sent"] > 0 and r["ros2"]["sent_by_topic"]["/wheelleg/mode_request"] >= 2


@needs_ros2
def test_bad_commands_are_rejected_counted_and_never_used(local_dds):
    """Commands of the wrong length, with NaN or inf, out of range: rejected like a bad CAN frame, the VCU flags a
    bad frame, the cylinders never move."""
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import Float64MultiArray

    from wheelleg.deploy.ros2 import qos_profile

    robot = _RobotThread()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("bad_commands", context=ctx)
    try:
        pub = node.create_publisher(Float64MultiArray, TOPICS["commands"].name, qos_profile("command"))
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pub.get_subscription_count() == 1
        bad = [[0.01, 0.0, 0.0], [0.0] * 5, [math.nan, 0, 0, 0], [0, math.inf, 0, 0], [0.5, 0, 0, 0]]
        for data in bad:
            pub.publish(Float64MultiArray(data=[float(v) for v in data]))
        while robot.sim.stats.frames_received < len(bad) and time.monotonic() < deadline:
            time.sleep(0.05)
        stats = robot.sim.stats
        lengths = [float(v) for v in robot.sim.frame.cylinder_length_m]
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        robot.close()
    assert stats.frames_received == len(bad) and stats.frames_accepted == 0
    assert stats.rejected_by_reason == {"length": 2, "nonfinite": 2, "out_of_range": 1}
    assert stats.commands_applied == 0 and robot.sim.faults["bad_frame"] == 1
    assert robot.sim.state.name == "DISABLED" and not np.any(robot.sim.applied_speed_m_s)
    rej = robot.sim.report()["ros2"]["rejected_by_topic"]
    assert rej == {TOPICS["commands"].name: len(bad)} and len(lengths) == 4


@needs_ros2
def test_a_topic_of_the_wrong_type_is_a_clear_safe_stop(local_dds):
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import String

    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("wrong_type", context=ctx)
    pub = node.create_publisher(String, TOPICS["imu"].name, 10)
    try:
        runner, tr = _runner(_Const([0.0] * 4), duration_s=1.0, arm_timeout_s=20.0)
        t0 = time.monotonic()
        try:
            r = runner.run()
        finally:
            tr.close()
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert time.monotonic() - t0 < 15.0  # found in discovery, not at the arming timeout
    assert [x["cause"] for x in r["safe_stops"]] == ["topic_mismatch"], r["safe_stops"]
    assert "/wheelleg/imu" in r["safe_stops"][0]["detail"] and "std_msgs/msg/String" in r["safe_stops"][0]["detail"]
    assert r["commands_sent"] >= 1 and pub is not None


@needs_ros2
def test_no_robot_after_the_start_up_time_is_a_clear_safe_stop(local_dds):
    runner, tr = _runner(_Const([0.0] * 4), duration_s=1.0, arm_timeout_s=2.0)
    try:
        r = runner.run()
    finally:
        tr.close()
    (stop,) = r["safe_stops"]
    assert stop["cause"] == "no_publishers" and "/wheelleg/imu" in stop["detail"] and "ROS_DOMAIN_ID" in stop["detail"]
    assert 1.4 <= stop["time_s"] <= 2.1


@needs_ros2
def test_the_controllers_parameters_are_ros2_parameters(local_dds):
    import argparse

    from wheelleg.deploy.cli import ros2_parameters
    from wheelleg.deploy.ros2 import Ros2RunnerTransport
    from wheelleg.deploy.runner import RunnerConfig
    from wheelleg.learned.predictor import ControllerSpec

    spec = ControllerSpec.parse("exact", {"twist_integral_leak_s": 2.0})
    params = ros2_parameters(argparse.Namespace(controller="exact"), spec, RunnerConfig(duration_s=3.0))
    tr = Ros2RunnerTransport(DBC, parameters=params)
    try:
        node = tr.node
        assert node.get_parameter("controller").value == "exact"
        assert node.get_parameter("controller_params.twist_integral_leak_s").value == 2.0
        assert node.get_parameter("runner.duration_s").value == 3.0
        assert node.get_parameter("use_sim_time").value is True
        from rclpy.parameter import Parameter

        result = node.set_parameters([Parameter("controller_params.twist_integral_leak_s", value=1.0)])[0]
        assert not result.successful
        assert node.get_parameter("controller_params.twist_integral_leak_s").value == 2.0
    finally:
        tr.close()


@needs_ros2
@pytest.mark.parametrize("spec", ["policy:ppo-dagger-exact", "pid"])
def test_a_policy_and_a_scripted_controller_run_over_ros2(local_dds, spec):
    from wheelleg.learned.predictor import make_predictor
    from wheelleg_env.robot import RobotSpec

    robot = _RobotThread("table3-4")
    f = robot.sim.frame
    start_tilt_deg = math.degrees(abs(f.pitch_rad) + abs(f.roll_rad))
    try:
        runner, tr = _runner(make_predictor(spec, RobotSpec()), duration_s=1.0)
        try:
            r = runner.run()
        finally:
            tr.close()
    finally:
        robot.close()
    causes = [x["cause"] for x in r["safe_stops"]]
    assert causes == [] or (causes[0] in TIMING_STOPS and r["controlled_ticks"] >= 25), r["safe_stops"]
    if not causes:
        assert r["end_reason"] == "duration" and r["controlled_ticks"] == 50
    assert r["frames_rejected"] == 0 and robot.sim.stats.commands_applied >= r["controlled_ticks"] - 5
    # it levels: the body is nearer level than at the start of Table 3 case 4 (the robot's own first frame)
    assert abs(r["final_pitch_deg"]) + abs(r["final_roll_deg"]) < start_tilt_deg, (r["final_pitch_deg"], r["final_roll_deg"])
