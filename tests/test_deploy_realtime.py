"""The real-time set-up: ``wheelleg sim-robot`` in its own process, ``wheelleg deploy`` in this one, over
python-can's ``udp_multicast`` (the documented way to run real time; vcan where the kernel has it).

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

from wheelleg.deploy.bus import BusOpenError, make_bus

ROOT = Path(__file__).resolve().parents[1]


def _group() -> str:
    # a port of this test run's own (Linux hands a port's datagrams of every joined group to every listener)
    return f"239.74.163.2:{47000 + os.getpid() % 10000}"


def _rt_args() -> list[str]:
    """``--rt-priority 10`` where this host lets a process take SCHED_FIFO (root, CAP_SYS_NICE, ulimit -r)."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))"
    ok = hasattr(os, "sched_setscheduler") and subprocess.run([sys.executable, "-c", probe]).returncode == 0
    return ["--rt-priority", "10"] if ok else []


def test_two_processes_over_udp_multicast(tmp_path):
    group = _group()
    try:
        make_bus("udp_multicast", group).shutdown()
    except BusOpenError as exc:  # no multicast on this host: the set-up cannot run here
        pytest.skip(str(exc))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    rt = _rt_args()
    sim_json, run_json = tmp_path / "sim.json", tmp_path / "run.json"
    cli = [sys.executable, "-m", "wheelleg"]
    sim = subprocess.Popen(
        [*cli, "sim-robot", "--interface", "udp_multicast", "--channel", group, "--case", "table3-2",
         "--duration", "120", "--json", str(sim_json), *rt],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        run = subprocess.run(
            [*cli, "deploy", "--controller", "exact", "--interface", "udp_multicast", "--channel", group,
             "--duration", "2", "--arm-timeout", "60", "--json", str(run_json), *rt],
            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180,
        )
    finally:
        sim.send_signal(2)  # SIGINT: the simulated robot stops and writes its report
        _, err = sim.communicate(timeout=60)
    assert sim.returncode == 0, err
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
    if run.returncode == 0:  # its real clock ran through the 2 s of control
        assert s["steps"] >= 100
