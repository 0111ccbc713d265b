"""Run a list of picklable jobs in local processes (as the commands always have) or as tasks of a Ray cluster.

One small engine for ``wheelleg rl-benchmark``, ``benchmark``, ``speed-bound --sweep`` and ``tune``:

- **Locally** (no ``--ray``): one job after another in this process, or ``workers`` at a time in spawned processes
  (:class:`concurrent.futures.ProcessPoolExecutor`), which is what the commands did before; nothing else changes.
- **On Ray** (:class:`RayOptions`, ``--ray [ADDRESS]``): every job is one Ray task with its declared resources
  (:attr:`Job.num_cpus`, :attr:`Job.num_gpus`), so a cluster of mixed machines fills by what each node has; a task
  whose node is lost is re-run elsewhere (``max_retries``, Ray's own retry of system failures; a job's error is
  not retried: it is deterministic). Each finished job's result is written to the **storage path** (a directory
  every node mounts, or an object store URL such as ``s3://bucket/prefix``, through ``pyarrow.fs`` as Ray's own
  storage is) under the job's key with a fingerprint of what it computes, so the same command started again skips
  what finished (a restarted driver), and a re-run after a lost node overwrites the same key (nothing is counted
  twice). Each task also writes one attempt record (node, pid, start) before it starts: the progress lines say on
  which node and in which attempt a job finished.

Before any task starts, :func:`connect` checks the address (a clear error naming it within
:data:`CONNECT_TIMEOUT_S`; Ray's own version-mismatch message gets one line on what to do) and
:func:`check_storage` proves the storage path on every node: each one writes its own probe there and reads the
driver's (a node-local folder of the same name is refused as not shared). Ray is imported only here, and only
when asked for: the package imports without the ``ray`` extra.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import socket
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator, Sequence

#: What ``--ray`` without the extra says.
INSTALL_HINT = "pip install 'wheelleg[ray]'"
#: An address that gives no answer is refused within this many seconds.
CONNECT_TIMEOUT_S = 30.0
#: The address this process is connected to (a 1-tuple; None before any connection).
_CONNECTED: tuple[str | None] | None = None
#: The environment variables of the driver that the tasks see too (the caches, the plot back-end).
FORWARDED_ENV_PREFIXES = ("WHEELLEG_", "MPLBACKEND", "XDG_CACHE_HOME")


@dataclass(frozen=True)
class Job:
    """One unit of work: ``fn(*args)``, a module-level function (it is pickled by reference)."""

    key: str
    """Unique among the jobs of one run and stable across runs: the name of its result in the storage path."""
    fn: Callable[..., Any]
    args: tuple = ()
    label: str = ""
    """What the progress lines call it (default: the key)."""
    num_cpus: float = 1.0
    num_gpus: float = 0.0

    @property
    def name(self) -> str:
        return self.label or self.key

    def fingerprint(self) -> str:
        """SHA-256 of what the job computes (the function's name and its pickled arguments): a stored result is
        reused only for the same job."""
        blob = pickle.dumps((self.fn.__module__, self.fn.__qualname__, self.args), protocol=4)
        return hashlib.sha256(blob).hexdigest()


@dataclass(frozen=True)
class RayOptions:
    """How to run the jobs on Ray (``--ray [ADDRESS]`` and its ``--ray-*`` options)."""

    address: str | None = None
    """None: start Ray on this machine; ``auto``: the cluster this machine is part of; ``HOST:PORT`` a head's GCS
    address; ``ray://HOST:10001`` through Ray Client."""
    storage: str = ""
    """A directory every node mounts, or an object store URL (``s3://``, ``gs://``, ...): the jobs' results."""
    max_retries: int = 3
    """Times a task is re-run after its node or worker process is lost."""
    num_cpus: float | None = None
    """CPUs per task over the job's own declaration (None: the job's, 1 for the commands' jobs)."""
    num_gpus: float | None = None
    """GPUs per task (None: the job's, 0); fractional shares a GPU."""
    max_in_flight: int | None = None
    """At most this many tasks submitted at once (None: all; ``tune`` asks its trials as slots free)."""

    def check(self) -> None:
        if not self.storage:
            raise ValueError("--ray-storage: empty; give a directory every node mounts or an object store URL")
        if isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise ValueError(f"--ray-retries must be an integer >= 0; got {self.max_retries!r}")
        for flag, value in (("--ray-cpus", self.num_cpus), ("--ray-gpus", self.num_gpus)):
            if value is not None and not (value >= 0):
                raise ValueError(f"{flag} must be a number >= 0 (per task); got {value!r}")
        if self.max_in_flight is not None and self.max_in_flight < 1:
            raise ValueError(f"--ray-concurrency must be >= 1; got {self.max_in_flight}")


def add_ray_arguments(p: Any, storage_default: str) -> None:
    """The ``--ray`` options of a command (argparse); ``storage_default`` says where ``--ray-storage`` goes."""
    g = p.add_argument_group("Ray (docs/cluster.md; needs the ray extra: pip install 'wheelleg[ray]')")
    g.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run the jobs as Ray tasks: without ADDRESS on a Ray started on this machine, 'auto' on the "
                        "cluster this machine is in, HOST:PORT on that head's cluster (ray://HOST:10001 through Ray "
                        "Client)")
    g.add_argument("--ray-storage", default=None, metavar="DIR_OR_URL",
                   help=f"where the tasks write their results, a directory every node mounts or an object store "
                        f"URL (s3://...); default {storage_default}")
    g.add_argument("--ray-retries", type=int, default=3, metavar="N",
                   help="re-runs of a task whose node is lost (default 3)")
    g.add_argument("--ray-cpus", type=float, default=None, metavar="N", help="CPUs per task (default 1)")
    g.add_argument("--ray-gpus", type=float, default=None, metavar="N",
                   help="GPUs per task (default 0; a fraction shares one)")


def ray_options(args: Any, storage: str, max_in_flight: int | None = None) -> RayOptions | None:
    """The :class:`RayOptions` of a command's parsed ``--ray*`` flags (None without ``--ray``), checked."""
    if getattr(args, "ray", None) is None:
        return None
    opts = RayOptions(address=args.ray or None, storage=args.ray_storage or storage, max_retries=args.ray_retries,
                      num_cpus=args.ray_cpus, num_gpus=args.ray_gpus, max_in_flight=max_in_flight)
    opts.check()
    return opts


def import_ray() -> Any:
    """``ray``, or ValueError with the install command when the extra is missing."""
    try:
        import ray
    except ImportError as exc:
        raise ValueError(f"--ray needs Ray, which is not installed ({exc.name}): {INSTALL_HINT}") from None
    return ray


# --------------------------------------------------------------------------------------------------
# the storage path: a shared directory or an object store URL
# --------------------------------------------------------------------------------------------------
class Store:
    """Files under a storage path, local or an object store (``pyarrow.fs``); written atomically where the file
    system renames (a reader never sees half a result)."""

    def __init__(self, root: str) -> None:
        self.url = root
        self.remote = "://" in root and not root.startswith("file://")
        if self.remote:
            from pyarrow import fs

            try:
                self.fs, self.root = fs.FileSystem.from_uri(root)
            except Exception as exc:  # noqa: BLE001 - pyarrow's errors vary by scheme; one line naming it
                raise ValueError(f"--ray-storage {root!r}: not a storage path pyarrow can open "
                                 f"({type(exc).__name__}: {' '.join(str(exc).split())[:200]}); give a directory "
                                 "every node mounts or an object store URL (s3://bucket/prefix, gs://...)") from None
        else:
            self.fs = None
            self.root = os.path.abspath(root[len("file://"):] if root.startswith("file://") else root)
            self.url = self.root  # what the tasks get: the driver's folder, not one relative to their own

    def path(self, name: str) -> str:
        return f"{self.root.rstrip('/')}/{name}"

    def write(self, name: str, data: bytes) -> None:
        target = self.path(name)
        if self.fs is None:
            os.makedirs(os.path.dirname(target), exist_ok=True)
            tmp = f"{target}.{uuid.uuid4().hex[:8]}.tmp"
            with open(tmp, "wb") as fh:
                fh.write(data)
            os.replace(tmp, target)
            return
        self.fs.create_dir(os.path.dirname(target), recursive=True)
        with self.fs.open_output_stream(target) as fh:  # an object store writes an object whole
            fh.write(data)

    def read(self, name: str) -> bytes | None:
        target = self.path(name)
        try:
            if self.fs is None:
                with open(target, "rb") as fh:
                    return fh.read()
            with self.fs.open_input_stream(target) as fh:
                return fh.read()
        except (FileNotFoundError, OSError):
            return None

    def list(self, prefix: str) -> list[str]:
        """The names of the files directly under ``prefix`` (none if it does not exist)."""
        where = self.path(prefix)
        if self.fs is None:
            return sorted(os.listdir(where)) if os.path.isdir(where) else []
        from pyarrow import fs

        try:
            infos = self.fs.get_file_info(fs.FileSelector(where, allow_not_found=True))
        except OSError:
            return []
        return sorted(os.path.basename(i.path) for i in infos if i.type == fs.FileType.File)

    def delete(self, name: str) -> None:
        try:
            os.remove(self.path(name)) if self.fs is None else self.fs.delete_file(self.path(name))
        except (FileNotFoundError, OSError):
            pass


def _safe(key: str) -> str:
    return "".join(c if c.isalnum() or c in "-_.=" else "+" for c in key)


def stored_result(store: Store, job: Job) -> tuple[bool, Any]:
    """``(True, result)`` where the store holds the job's result with its fingerprint, else ``(False, None)``."""
    blob = store.read(f"results/{_safe(job.key)}.pkl")
    if blob is None:
        return False, None
    try:
        data = pickle.loads(blob)
    except Exception:  # noqa: BLE001 - a file that does not unpickle is no result: the job runs again
        return False, None
    if data.get("fingerprint") != job.fingerprint():
        return False, None
    return True, data["result"]


def attempts(store: Store, job: Job) -> list[dict[str, Any]]:
    """The attempt records of a job (one per task start: node, pid, time), oldest first."""
    out = []
    for name in store.list(f"attempts/{_safe(job.key)}"):
        blob = store.read(f"attempts/{_safe(job.key)}/{name}")
        if blob:
            out.append(json.loads(blob))
    return sorted(out, key=lambda a: a["started"])


def _run_task(job: Job, fingerprint: str, storage: str, cwd: str) -> tuple[Any, dict[str, Any]]:
    """A Ray task's body: the attempt record, the job, its result written to the store under the fingerprint the
    driver computed (the arguments pickled here again need not give the same bytes); returns both."""
    import ray

    store = Store(storage)
    node = ray.get_runtime_context().get_node_id()
    started = time.time()
    record = {"node_id": node, "host": socket.gethostname(), "pid": os.getpid(), "started": started}
    store.write(f"attempts/{_safe(job.key)}/{started:.6f}-{uuid.uuid4().hex[:6]}.json", json.dumps(record).encode())
    if os.path.isdir(cwd):  # relative paths of the command mean what they meant on the driver (a shared mount)
        os.chdir(cwd)
    result = job.fn(*job.args)
    meta = {**record, "wall_s": time.time() - started}
    if result is not None:  # nothing to keep (e.g. a run that has not finished) is asked again next time
        store.write(f"results/{_safe(job.key)}.pkl",
                    pickle.dumps({"fingerprint": fingerprint, "result": result, "meta": meta}))
    return result, meta


def _probe(paths: list[tuple[str, str]], node: str, cwd: str) -> dict[str, Any]:
    """On one node: for each (storage path, driver's probe name), write this node's probe there and read the
    driver's (proves the path is shared); whether the driver's working directory exists here."""
    out: dict[str, Any] = {"node": node, "host": socket.gethostname(), "cwd": os.path.isdir(cwd), "paths": []}
    for storage, token_name in paths:
        res: dict[str, Any] = {"storage": storage}
        try:
            store = Store(storage)
            store.write(f".probes/{node}.txt", node.encode())
            res["sees_driver"] = store.read(f".probes/{token_name}") is not None
            store.delete(f".probes/{node}.txt")
        except Exception as exc:  # noqa: BLE001 - reported by the driver, naming the node
            res["error"] = f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
        out["paths"].append(res)
    return out


# --------------------------------------------------------------------------------------------------
# connecting
# --------------------------------------------------------------------------------------------------
def _host_port(address: str) -> tuple[str, int] | None:
    text = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def version_hint() -> str:
    import platform

    ray = import_ray()
    return (f"Ray {ray.__version__} and Python {platform.python_version()} here: every node and the driver need the "
            "same Ray and Python versions; install the cluster's on this machine (pip install 'ray[default,tune]=="
            "VERSION') or start the cluster from this environment (pip install 'wheelleg[ray]' on each node)")


def connect(opts: RayOptions) -> Any:
    """``ray.init`` for ``opts`` (reusing a connection already made); ValueError naming the address when no Ray
    cluster answers there within :data:`CONNECT_TIMEOUT_S`, and Ray's own message plus what to do on a version
    mismatch."""
    global _CONNECTED
    ray = import_ray()
    if ray.is_initialized():
        if _CONNECTED == (opts.address,):
            return ray
        ray.shutdown()  # connected elsewhere before (a library caller's earlier run): this run's address
    env_vars = {k: v for k, v in os.environ.items() if k.startswith(FORWARDED_ENV_PREFIXES)}
    kwargs: dict[str, Any] = {"logging_level": "ERROR", "log_to_driver": True,
                              "runtime_env": {"env_vars": env_vars} if env_vars else None}
    address = opts.address
    if address is None:  # a Ray of its own on this machine (as many CPUs as it has)
        ray.init(include_dashboard=False, **kwargs)
        _CONNECTED = (address,)
        return ray
    t0 = time.monotonic()
    hp = _host_port(address)
    if address != "auto" and hp is None:
        raise ValueError(f"--ray {address!r} is not a Ray address; allowed: HOST:PORT (the head's, `ray start "
                         "--head` prints it), auto, ray://HOST:PORT, or nothing (Ray on this machine)")
    if hp is not None:
        try:
            socket.create_connection(hp, timeout=min(10.0, CONNECT_TIMEOUT_S)).close()
        except OSError as exc:
            raise ValueError(f"--ray {address}: no Ray cluster answers there ({exc.strerror or exc}); give the "
                             "head's address (`ray start --head` prints it) or leave ADDRESS out to start Ray on "
                             "this machine") from None
    done: dict[str, Any] = {}

    def init() -> None:
        try:
            ray.init(address=address, **kwargs)
            done["ok"] = True
        except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
            done["error"] = exc

    th = threading.Thread(target=init, daemon=True, name="ray-connect")
    th.start()
    th.join(max(1.0, CONNECT_TIMEOUT_S - (time.monotonic() - t0)))
    if th.is_alive():
        raise ValueError(f"--ray {address}: no Ray cluster answered there within {CONNECT_TIMEOUT_S:.0f} s (the port "
                         "is open, but not to Ray's GCS?); give the head's address (`ray start --head` prints it)")
    exc = done.get("error")
    if exc is not None:
        text = " ".join(str(exc).split())
        if "version mismatch" in text.lower() or "versions mismatch" in text.lower():
            raise ValueError(f"--ray {address}: {text[:600]} -- what to do: {version_hint()}") from None
        if isinstance(exc, ConnectionError) or "connect" in text.lower():
            raise ValueError(f"--ray {address}: no Ray cluster answers there ({text[:300]})") from None
        raise exc
    _CONNECTED = (address,)
    return ray


def _alive_nodes(ray: Any) -> list[dict[str, Any]]:
    return [n for n in ray.nodes() if n.get("Alive")]


def check_storage(ray: Any, storage: str, cwd_matters: bool = False, also: Sequence[tuple[str, str]] = ()) -> Store:
    """Refuse, before any task starts, a storage path that this driver or a node cannot write, or that the nodes
    do not share with the driver (each node must read the driver's probe). ``also``: more (flag, directory) pairs
    the tasks write and a retry on another node reads (``rl-benchmark --root``: the runs' checkpoints), checked the
    same way. ``cwd_matters``: the command's paths are relative, so the driver's working directory must exist on
    every node too."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    checked = [("--ray-storage", storage), *also]
    stores = [(flag, path, Store(path), f"driver-{uuid.uuid4().hex}.txt") for flag, path in checked]
    for flag, path, store, token in stores:
        try:
            store.write(f".probes/{token}", b"driver")
        except OSError as exc:
            raise ValueError(f"{flag} {path}: this machine cannot write there ({exc.strerror or exc}); give a "
                             "directory every node mounts and can write, or an object store URL") from None
    probe = ray.remote(num_cpus=0, max_retries=0)(_probe)
    cwd = os.getcwd()
    try:
        refs = [probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote(
            [(store.url, token) for _, _, store, token in stores], n["NodeID"], cwd) for n in _alive_nodes(ray)]
        found = ray.get(refs, timeout=120)
    finally:
        for _, _, store, token in stores:
            store.delete(f".probes/{token}")
            if store.fs is None:  # no empty folder left behind in the user's directory
                try:
                    os.rmdir(store.path(".probes"))
                except OSError:
                    pass
    for r in found:
        where = f"node {r['node'][:8]} ({r['host']})"
        for (flag, path, _, _), res in zip(stores, r["paths"]):
            if "error" in res:
                raise ValueError(f"{flag} {path}: {where} cannot write there ({res['error']}); give a directory "
                                 "every node mounts and can write, or an object store URL")
            if not res["sees_driver"]:
                raise ValueError(f"{flag} {path}: {where} does not see what this machine wrote there (a folder of "
                                 "the same name on each machine, not one shared folder); give a directory every "
                                 "node mounts (NFS, ...) or an object store URL")
        if cwd_matters and not r["cwd"]:
            raise ValueError(f"this command's paths are relative and {where} has no directory {cwd}: give absolute "
                             "paths on the shared storage, or run the driver from a directory every node mounts")
    return stores[0][2]


def prepare_ray(opts: RayOptions, shared: Sequence[tuple[str, str]] = (), cwd_matters: bool = False) -> Store:
    """Connect and check the storage path (and ``shared``) on every node: what a command does first, so that a
    bad address or storage path is refused before anything runs."""
    opts.check()
    return check_storage(connect(opts), opts.storage, cwd_matters, shared)


# --------------------------------------------------------------------------------------------------
# running
# --------------------------------------------------------------------------------------------------
def _line(done: int, total: int, job: Job, meta: dict[str, Any] | None, attempt: int | None) -> str:
    where = "" if meta is None else f" on node {meta['node_id'][:8]}"
    tries = f", attempt {attempt}" if attempt and attempt > 1 else ""
    took = "" if meta is None else f" in {meta['wall_s']:.1f} s"
    return f"[{done}/{total}] {job.name}: done{where}{took}{tries}"


def run_jobs(
    jobs: Sequence[Job],
    *,
    workers: int = 1,
    ray: RayOptions | None = None,
    progress: bool = True,
    on_done: Callable[[int, Any], None] | None = None,
    cwd_matters: bool = False,
    shared: Sequence[tuple[str, str]] = (),
) -> list[Any]:
    """Every job's result, in the jobs' order. ``ray`` None: in this process (``workers`` 1) or in ``workers``
    spawned processes; else as Ray tasks (module docstring). ``on_done(i, result)`` is called as job ``i`` finishes
    (in the order they finish; a result the store already held, first). ``shared``: (flag, directory) pairs the
    tasks also write and a retry elsewhere reads, checked as the storage path is (:func:`check_storage`)."""
    keys = [j.key for j in jobs]
    if len(set(keys)) != len(keys):
        raise ValueError(f"job keys must be unique; repeated: {sorted({k for k in keys if keys.count(k) > 1})}")
    if ray is None:
        return _run_local(jobs, workers, on_done)
    out: list[Any] = [None] * len(jobs)
    for i, result in RayRun(ray, progress=progress, total=len(jobs), cwd_matters=cwd_matters, shared=shared).run(jobs):
        out[i] = result
        if on_done is not None:
            on_done(i, result)
    return out


def _run_local(jobs: Sequence[Job], workers: int, on_done: Callable[[int, Any], None] | None) -> list[Any]:
    out: list[Any] = [None] * len(jobs)
    if workers <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            out[i] = job.fn(*job.args)
            if on_done is not None:
                on_done(i, out[i])
        return out
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)),
                             mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(job.fn, *job.args): i for i, job in enumerate(jobs)}
        for fut in as_completed(futures):
            i = futures[fut]
            out[i] = fut.result()
            if on_done is not None:
                on_done(i, out[i])
    return out


class RayRun:
    """Jobs on a Ray cluster, connected and with the storage checked at construction (before any task).

    :meth:`run` yields ``(index, result)`` as jobs finish; :meth:`submit` and :meth:`next_done` do the same one job
    at a time, for a caller that makes the next job from the last result (``tune``'s ask-and-tell)."""

    def __init__(self, opts: RayOptions, *, progress: bool = True, total: int | None = None,
                 cwd_matters: bool = False, shared: Sequence[tuple[str, str]] = ()) -> None:
        opts.check()
        self.opts = opts
        self.ray = connect(opts)
        self.store = check_storage(self.ray, opts.storage, cwd_matters, shared)
        self._remote = self.ray.remote(_run_task)
        self._pending: dict[Any, tuple[int, Job]] = {}
        self._ready: list[tuple[int, Job, Any]] = []
        self.failed_index: int | None = None
        self.done = 0
        self.total = total
        self.progress = progress
        self._bar = None
        if progress and total:
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc="jobs", unit="job", file=sys.stderr, leave=True)

    def cluster_slots(self, cpus_per_task: float = 1.0) -> int:
        """How many tasks of ``cpus_per_task`` CPUs the cluster's live nodes hold at once (at least 1)."""
        per = self.opts.num_cpus if self.opts.num_cpus is not None else cpus_per_task
        if per <= 0:
            return max(1, len(_alive_nodes(self.ray)))
        return max(1, sum(int(n["Resources"].get("CPU", 0) // per) for n in _alive_nodes(self.ray)))

    def submit(self, index: int, job: Job) -> None:
        """Start ``job`` (or take its stored result, then :meth:`next_done` returns it first)."""
        hit, result = stored_result(self.store, job)
        if hit:
            self._ready.append((index, job, result))
            return
        cpus = self.opts.num_cpus if self.opts.num_cpus is not None else job.num_cpus
        gpus = self.opts.num_gpus if self.opts.num_gpus is not None else job.num_gpus
        ref = self._remote.options(num_cpus=cpus, num_gpus=gpus, max_retries=self.opts.max_retries,
                                   retry_exceptions=False, name=job.name[:120]).remote(
            job, job.fingerprint(), self.store.url, os.getcwd())
        self._pending[ref] = (index, job)

    def in_flight(self) -> int:
        return len(self._pending) + len(self._ready)

    def next_done(self) -> tuple[int, Any]:
        """The next finished job ``(index, result)``; a job's own error is raised here (Ray's task error is an
        instance of the job's exception class)."""
        if self._ready:
            i, job, result = self._ready.pop(0)
            self._report(job, None, None, stored=True)
            return i, result
        if not self._pending:
            raise RuntimeError("no job in flight")
        ready, _ = self.ray.wait(list(self._pending), num_returns=1)
        i, job = self._pending.pop(ready[0])
        self.failed_index = i  # which job an error raised here belongs to
        result, meta = self.ray.get(ready[0])
        self.failed_index = None
        self._report(job, meta, len(attempts(self.store, job)))
        return i, result

    def _report(self, job: Job, meta: dict[str, Any] | None, attempt: int | None, stored: bool = False) -> None:
        self.done += 1
        if not self.progress:
            return
        line = (f"[{self.done}/{self.total or '?'}] {job.name}: finished earlier (stored result)" if stored
                else _line(self.done, self.total or 0, job, meta, attempt))
        if self._bar is not None:
            self._bar.write(line, file=sys.stderr)
            self._bar.update(1)
        else:
            print(line, file=sys.stderr, flush=True)

    def run(self, jobs: Sequence[Job]) -> Iterator[tuple[int, Any]]:
        todo: Iterable[tuple[int, Job]] = iter(enumerate(jobs))
        limit = self.opts.max_in_flight
        try:
            for i, job in todo:
                self.submit(i, job)
                while limit is not None and self.in_flight() >= limit:
                    yield self.next_done()
            while self.in_flight():
                yield self.next_done()
        finally:
            self.close()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
