"""A real, small Ray cluster on this machine for the tests: a head and worker nodes as separate processes.

Every node is a ``ray start --block`` process of its own session (``start_new_session``), on the loopback
network (127.0.0.2: Ray rewrites 127.0.0.1 and ``localhost`` to the machine's outward address, which would take
the traffic off the loopback interface; the whole of 127.0.0.0/8 is loopback), with every port it listens on
picked free here and a temporary directory of its own, so that parallel test workers (xdist) and other Ray
clusters on the machine never cross. :meth:`LocalCluster.kill_node` kills one node's processes (the node lost
mid-run) and :meth:`LocalCluster.stop` every process the cluster started, by pid (never ``ray stop``, which stops
every Ray process of the user).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: The loopback address the nodes listen on.
LOOPBACK = "127.0.0.2"


def slow_square(x: int) -> int:
    """A job for the tests: a second's work (so that tasks overlap), then ``x * x``."""
    time.sleep(1.0)
    return x * x


def gpu_job(x: int) -> tuple[int, list, str | None]:
    """A job for the tests: the GPUs Ray gave its task, as Ray and CUDA see them."""
    import ray

    return x, [str(g) for g in ray.get_gpu_ids()], os.environ.get("CUDA_VISIBLE_DEVICES")


def _stop_with_parent() -> None:
    """In a node's ``ray start --block`` before it runs: SIGTERM when the process that started it dies, even
    killed (``ray start --block`` then stops the node's processes), so that no node outlives its test."""
    import ctypes
    import signal

    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def free_port() -> int:
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def _ray_bin() -> str:
    return str(Path(sys.executable).with_name("ray"))


def _ports() -> list[str]:
    """Every port a node listens on, free now (the worker range too: 40 ports starting at a free one)."""
    low = free_port()
    low = min(max(low, 20000), 60000)
    return ["--object-manager-port", str(free_port()), "--node-manager-port", str(free_port()),
            "--ray-client-server-port", str(free_port()), "--dashboard-agent-listen-port", str(free_port()),
            "--dashboard-agent-grpc-port", str(free_port()), "--runtime-env-agent-port", str(free_port()),
            "--metrics-export-port", str(free_port()), "--min-worker-port", str(low), "--max-worker-port",
            str(low + 40)]


def node_env() -> dict[str, str]:
    """The environment of the nodes and of a driver run against them (no usage stats, the repo importable)."""
    here = Path(__file__).resolve().parent  # this module too: the tests' job functions are in it
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_DISABLE_IMPORT_WARNING="1",
               PYTHONPATH=os.pathsep.join(p for p in (str(here.parent), str(here), os.environ.get("PYTHONPATH"))
                                          if p))
    return env


class LocalCluster:
    """A Ray head (``--num-cpus`` each) and ``add_node`` workers; ``address`` is the head's GCS address."""

    def __init__(self, num_cpus: int = 1) -> None:
        # a short path: Ray's socket paths must stay under the 107 bytes of a Unix socket name
        self.temp_dir = Path(tempfile.mkdtemp(prefix="wlray-", dir="/tmp"))
        self.port = free_port()
        self.address = f"{LOOPBACK}:{self.port}"
        self.nodes: list[subprocess.Popen] = []
        self.manager_ports: list[int] = []  # each node's raylet port: how ray.nodes() tells them apart
        self._procs: dict[int, object] = {}  # pid -> psutil.Process (its kill checks the pid was not reused)
        self._start(["--head", "--port", str(self.port), "--include-dashboard", "false",
                     "--temp-dir", str(self.temp_dir), "--num-cpus", str(num_cpus)], "head")
        self.wait_nodes(1)

    def _start(self, extra: list[str], name: str) -> subprocess.Popen:
        log = open(self.temp_dir / f"{name}-{len(self.nodes)}.log", "w")
        ports = _ports()
        self.manager_ports.append(int(ports[ports.index("--node-manager-port") + 1]))
        proc = subprocess.Popen([_ray_bin(), "start", "--block", "--node-ip-address", LOOPBACK,
                                 "--disable-usage-stats", *ports, *extra],
                                stdout=log, stderr=subprocess.STDOUT, env=node_env(), start_new_session=True,
                                preexec_fn=_stop_with_parent)
        self.nodes.append(proc)
        self._remember()
        return proc

    def add_node(self, num_cpus: int = 1, num_gpus: int = 0) -> int:
        """Start one more node (a separate ``ray start`` process); returns its index in :attr:`nodes`. ``num_gpus``
        is what the node declares (Ray takes the number given; a machine without one can stand in for a GPU
        node, the placement being the point)."""
        before = self.alive_nodes()
        self._start(["--address", self.address, "--num-cpus", str(num_cpus), "--num-gpus", str(num_gpus)], "node")
        self.wait_nodes(before + 1)
        return len(self.nodes) - 1

    def node_id(self, index: int) -> str:
        """The Ray node id of node ``index`` (this process must be connected to the cluster)."""
        import ray

        return next(n["NodeID"] for n in ray.nodes()
                    if n["NodeManagerPort"] == self.manager_ports[index] and n["Alive"])

    def alive_nodes(self) -> int:
        res = subprocess.run([sys.executable, "-c", "import ray, sys; ray.init(address=sys.argv[1], "
                              "logging_level='ERROR'); print(sum(n['Alive'] for n in ray.nodes()))", self.address],
                             capture_output=True, text=True, timeout=60, env=node_env())
        return int(res.stdout.strip().splitlines()[-1]) if res.returncode == 0 and res.stdout.strip() else 0

    def wait_nodes(self, n: int, timeout_s: float = 120.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for p in self.nodes:
                if p.poll() is not None and p is self.nodes[0]:
                    raise RuntimeError(f"the Ray head exited ({p.returncode}); see {self.temp_dir}")
            self._remember()
            if self.alive_nodes() >= n:
                return
            time.sleep(0.5)
        raise TimeoutError(f"{n} Ray nodes not up in {timeout_s:.0f} s; logs in {self.temp_dir}")

    def _remember(self) -> None:
        """Record every process of every node (the tree under each ``ray start``)."""
        import psutil

        for p in self.nodes:
            try:
                root = psutil.Process(p.pid)
                for c in [root, *root.children(recursive=True)]:
                    self._procs.setdefault(c.pid, c)
            except psutil.NoSuchProcess:
                pass

    def node_pids(self, index: int) -> list[int]:
        import psutil

        proc = self.nodes[index]
        try:
            return [proc.pid, *(c.pid for c in psutil.Process(proc.pid).children(recursive=True))]
        except psutil.NoSuchProcess:
            return []

    def kill_node(self, index: int) -> list[str]:
        """SIGKILL every process of node ``index`` (its raylet, agents and workers): the node is lost, nothing
        shuts down cleanly. Returns the names of what was killed."""
        import psutil

        self._remember()
        killed = []
        for pid in self.node_pids(index)[::-1]:
            try:
                p = psutil.Process(pid)
                killed.append(p.name())
                p.kill()
            except psutil.NoSuchProcess:
                pass
        self.nodes[index].wait(timeout=30)
        return killed

    def stop(self) -> None:
        """Kill every process this cluster started (by pid), then remove its temporary directory. This process is
        disconnected from Ray first: a driver whose node goes away is ended by Ray on the spot (no output, no
        clean-up)."""
        import psutil

        if "ray" in sys.modules and sys.modules["ray"].is_initialized():
            sys.modules["ray"].shutdown()

        self._remember()
        for proc in self.nodes:
            if proc.poll() is None:
                proc.terminate()
        deadline = time.monotonic() + 10
        for proc in self.nodes:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for p in self._procs.values():
            try:
                p.kill()  # psutil: a no-op (NoSuchProcess) where the pid has gone or was reused
            except psutil.NoSuchProcess:
                pass
        for proc in self.nodes:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
        shutil.rmtree(self.temp_dir, ignore_errors=True)

    def __enter__(self) -> "LocalCluster":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
