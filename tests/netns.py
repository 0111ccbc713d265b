"""Helpers of the tests that run two processes over a network (CAN over UDP multicast, ROS 2 over DDS): a network
namespace of the test's own with only the loopback device, and real-time scheduling where the host allows it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Iterator

import pytest

#: The multicast routes of the namespace's loopback: every multicast group (DDS discovery, the CAN groups).
MULTICAST_ROUTE = "224.0.0.0/4"


def rt_args() -> list[str]:
    """``--rt-priority 10`` where this host lets a process take SCHED_FIFO (root, CAP_SYS_NICE, ulimit -r)."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))"
    ok = hasattr(os, "sched_setscheduler") and subprocess.run([sys.executable, "-c", probe]).returncode == 0
    return ["--rt-priority", "10"] if ok else []


def loopback_namespace() -> Iterator[list[str]]:
    """A network namespace with only ``lo`` (up, multicast routed to it), held by a sleeping process: yields the
    command prefix that runs a program inside it (``nsenter --net``). Skips where the tools or the right are
    missing; fails, saying why, where the set-up does."""
    for tool in ("unshare", "nsenter", "ip"):
        if shutil.which(tool) is None:
            pytest.skip(f"no `{tool}` on this machine: the test runs its processes in a network namespace of its own")
    setup = f"ip link set lo up && ip route add {MULTICAST_ROUTE} dev lo && echo ready && exec sleep 3600"
    holder = subprocess.Popen(["unshare", "--net", "sh", "-c", setup], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    line = holder.stdout.readline().strip()
    if line != "ready":
        err = holder.communicate(timeout=10)[1].strip()
        if "Operation not permitted" in err or "Permission denied" in err:
            pytest.skip(f"`unshare --net` refused on this machine (needs root or CAP_SYS_ADMIN): {err}")
        pytest.fail(f"could not set up the test's network namespace: {err or 'no output'}")
    try:
        yield ["nsenter", f"--net=/proc/{holder.pid}/ns/net", "--"]
    finally:
        holder.kill()
        holder.wait(timeout=10)
