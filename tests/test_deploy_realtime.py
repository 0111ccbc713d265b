"""The real-time set-up: ``wheelleg sim-robot`` and ``wheelleg deploy`` in two processes, over python-can's
``udp_multicast`` (the documented way to run real time; vcan where the kernel has it).

Both processes run inside a network namespace of this test's own, with only the loopback device (``unshare
--net``; ``ip link set lo up``; ``ip route add 239.0.0.0/8 dev lo``): the test's multicast never leaves this
machine nor meets another set-up's, whatever the host's interfaces are. Where ``unshare --net`` is refused (no
root or CAP_SYS_ADMIN) the test is skipped, saying so.

The run is short (2 s of control); on a loaded machine a late frame may legitimately end it in a clean safe
stop, but the two processes must find each other, arm, control and count each other's frames.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from netns import loopback_namespace, rt_args

ROOT = Path(__file__).resolve().parents[1]
GROUP = "239.74.163.2:47000"  # the namespace is the test's own: no other set-up can share the port




@pytest.fixture
def netns():
    """The command prefix of a network namespace of the test's own, only loopback (:mod:`netns`)."""
    yield from loopback_namespace()


def test_the_namespace_has_only_loopback(netns):
    out = subprocess.run([*netns, "ip", "-o", "link"], capture_output=True, text=True, check=True).stdout
    assert [line.split(":")[1].strip() for line in out.splitlines()] == ["lo"], out
    route = subprocess.run([*netns, "ip", "route"], capture_output=True, text=True, check=True).stdout
    assert "224.0.0.0/4 dev lo" in route, route


def test_two_processes_over_udp_multicast(tmp_path, netns):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    rt = rt_args()
    sim_json, run_json = tmp_path / "sim.json", tmp_path / "run.json"
    cli = [*netns, sys.executable, "-m", "wheelleg"]
    sim = subprocess.Popen(
        [*cli, "sim-robot", "--interface", "udp_multicast", "--channel", GROUP, "--case", "table3-2",
         "--duration", "120", "--json", str(sim_json), *rt],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        run = subprocess.run(
            [*cli, "deploy", "--controller", "exact", "--interface", "udp_multicast", "--channel", GROUP,
             "--duration", "2", "--arm-timeout", "60", "--json", str(run_json), *rt],
            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180,
        )
    finally:
        sim.send_signal(2)  # SIGINT (nsenter passes it on): the simulated robot stops and writes its report
        _, err = sim.communicate(timeout=60)
    assert sim.returncode == 0, err
    assert run_json.exists(), run.stderr
    r = json.loads(run_json.read_text())
    s = json.loads(sim_json.read_text())
    # the processes found each other: each accepted the other's frames (the robot: the PC's heartbeat and mode
    # requests even before arming)
    assert r["frames_accepted"] > 100 and s["frames_accepted"] > 5, (r["safe_stops"], run.stderr)
    if run.returncode == 0:
        assert r["end_reason"] == "duration" and r["controlled_ticks"] == 100 and s["commands_applied"] > 50
    else:  # a loaded machine may end it in a clean safe stop (a frame later than its 60 ms), never otherwise
        assert run.returncode == 3, run.stderr
        assert r["safe_stops"][0]["cause"] in ("stale", "vcu_heartbeat_lost", "vcu_disarmed"), r["safe_stops"]
    assert r["frames_received"] == r["frames_ignored"] + r["frames_rejected"] + r["frames_accepted"] + r["error_frames"]
    assert s["frames_received"] == s["frames_ignored"] + s["frames_rejected"] + s["frames_accepted"]
    assert r["ignored_by_reason"].get("not_addressed", 0) > 0  # multicast loops our own frames back: ignored
    assert r["timing"]["tick_period_ms"]["p50"] == pytest.approx(20.0, abs=1.0)
    # the robot kept its loop's timing: one period per tick that stepped (a loaded machine lumps several steps into
    # one tick and a stall past 0.5 s is counted apart, so the count is bounded by the steps, not fixed)
    assert 0 < s["timing"]["tick_period_ms"]["n"] <= s["steps"]
    # every stall of the robot's loop is counted, and the first ones say what the time went to
    stalls = s["timing"]["stalls"]
    assert stalls["over_ms"] == 30.0 and len(stalls["first"]) == min(stalls["count"], 20)
    assert all(set(x) == {"at_s", "period_ms", "work_ms", "gc_ms", "wake_late_ms"} for x in stalls["first"])
    if run.returncode == 0:  # its real clock ran through the 2 s of control
        assert s["steps"] >= 100
