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
import time
from pathlib import Path

import pytest

from deploy.bus import BusOpenError, make_bus

ROOT = Path(__file__).resolve().parents[1]


def _group() -> str:
    # a port of this test run's own (Linux hands a port's datagrams of every joined group to every listener)
    return f"239.74.163.2:{47000 + os.getpid() % 10000}"


def test_two_processes_over_udp_multicast(tmp_path):
    group = _group()
    try:
        make_bus("udp_multicast", group).shutdown()
    except BusOpenError as exc:  # no multicast on this host: the set-up cannot run here
        pytest.skip(str(exc))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    sim_json = tmp_path / "sim.json"
    sim = subprocess.Popen(
        [sys.executable, "-m", "wheelleg", "sim-robot", "--interface", "udp_multicast", "--channel", group,
         "--case", "table3-2", "--duration", "60", "--json", str(sim_json)],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        from wheelleg.cli import main

        time.sleep(1.0)
        run_json = tmp_path / "run.json"
        rc = main(["deploy", "--controller", "exact", "--interface", "udp_multicast", "--channel", group,
                   "--duration", "2", "--arm-timeout", "30", "--json", str(run_json)])
    finally:
        sim.send_signal(2)  # SIGINT: the simulated robot stops and writes its report
        out, err = sim.communicate(timeout=60)
    assert sim.returncode == 0, err
    r = json.loads(run_json.read_text())
    s = json.loads(sim_json.read_text())
    assert r["armed_at_s"] is not None and r["controlled_ticks"] > 0, r["safe_stops"]
    if rc == 0:
        assert r["end_reason"] == "duration" and r["controlled_ticks"] == 100
    else:
        assert rc == 3 and r["safe_stops"][0]["cause"] in ("stale", "vcu_heartbeat_lost", "vcu_disarmed")
    assert r["frames_accepted"] > 100 and s["frames_accepted"] > 50 and s["commands_applied"] > 0
    assert r["frames_received"] == r["frames_ignored"] + r["frames_rejected"] + r["frames_accepted"] + r["error_frames"]
    assert r["ignored_by_reason"].get("not_addressed", 0) > 0  # multicast loops our own frames back: ignored
    assert r["timing"]["tick_period_ms"]["p50"] == pytest.approx(20.0, abs=1.0)
    assert s["timing"]["tick_period_ms"]["n"] > 50
