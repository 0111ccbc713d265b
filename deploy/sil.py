"""Software in the loop: the runner and the simulated robot on one bus, in one process.

Two ways to run them (``wheelleg deploy --sim`` uses the first unless ``--sim-realtime``):

- **lock-step** (default, deterministic): both sit on python-can's ``virtual`` bus and a
  :class:`~wheelleg.deploy.clock.LockstepClock`. Each time the runner sleeps to its next tick, the clock
  steps the simulated robot to that time (one control period of physics), so the robot sees the commands of
  tick *k* before it steps from *k* to *k+1*, and the runner sees the frames published at *k+1* at tick *k+1*:
  the same order as ``obs, ... = env.step(controller(obs))`` in-process. Runs are reproducible and faster
  than real time; frame timestamps are simulated time.
- **real time**: the simulated robot steps on its own thread on ``time.monotonic``; the runner on the main
  thread, also on the monotonic clock, as it would on the robot.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wheelleg.deploy.bus import BusLike, make_bus
from wheelleg.deploy.clock import Clock, LockstepClock, MonotonicClock
from wheelleg.deploy.realtime import TickGc
from wheelleg.deploy.recording import BusRecorder, RerunRecorder
from wheelleg.deploy.dbc import load_dbc
from wheelleg.deploy.runner import Runner, RunnerConfig
from wheelleg.deploy.transport import CanTransport
from wheelleg.deploy.sim_robot import EnvPlant, Plant, SimRobot
from wheelleg_env.robot import RobotSpec

BusWrapper = Callable[[BusLike, Clock], BusLike]


@dataclass
class SilSession:
    runner: Runner
    sim: SimRobot
    clock: Clock
    plant: Plant
    realtime: bool

    def run(self) -> dict[str, Any]:
        """Run the runner to its end; the runner's report with the simulated robot's under ``"sim"``."""
        if not self.realtime:
            report = self.runner.run()
        else:
            stop = threading.Event()
            thread = threading.Thread(
                target=self.sim.run_realtime, args=(self.clock, stop), name="wheelleg-sim-robot", daemon=True
            )
            # one process, two loops: the collector is frozen once, here, before either starts
            with TickGc() if self.runner.config.gc_between_ticks else nullcontext():
                thread.start()
                try:
                    report = self.runner.run()
                finally:
                    stop.set()
                    thread.join(timeout=5.0)
        report["sim"] = self.sim.report()
        report["sim_mode"] = "realtime" if self.realtime else "lockstep"
        return report


@contextmanager
def sil_session(
    controller: Any,
    *,
    channel: str,
    interface: str = "virtual",
    robot: RobotSpec | None = None,
    case: str = "table3-1",
    seed: int | None = 0,
    config: RunnerConfig | None = None,
    realtime: bool = False,
    log_path: str | Path | None = None,
    rerun_path: str | Path | None = None,
    plant: Plant | None = None,
    realism: Any = None,
    record_env_observations: bool = False,
    wrap_sim_bus: BusWrapper | None = None,
    wrap_runner_bus: BusWrapper | None = None,
    mcap_path: str | Path | None = None,
) -> Iterator[SilSession]:
    """The runner, the simulated robot (``WheelLeg-InSitu-v0``, Table 3 ``case``) and the recorders, wired."""
    if not realtime and interface != "virtual":
        raise ValueError(
            f"lock-step software in the loop needs --interface virtual (in-process delivery); got {interface!r}. "
            "Use --sim-realtime, or run `wheelleg sim-robot` in another process."
        )
    robot = robot or RobotSpec()
    clock: Clock = MonotonicClock() if realtime else LockstepClock(0.0)
    preserve = {"preserve_timestamps": True} if interface == "virtual" and not realtime else {}
    with ExitStack() as stack:
        runner_bus: BusLike = make_bus(interface, channel, **preserve)
        stack.callback(runner_bus.shutdown)
        recorder = None
        if log_path is not None:
            recorder = BusRecorder(log_path, interface, channel, **preserve)
            stack.callback(recorder.close)
        rerun = None
        if rerun_path is not None:
            rerun = RerunRecorder(rerun_path)
            stack.callback(rerun.close)
        sim_bus: BusLike = make_bus(interface, channel, **preserve)
        stack.callback(sim_bus.shutdown)
        if wrap_sim_bus is not None:
            sim_bus = wrap_sim_bus(sim_bus, clock)
        if wrap_runner_bus is not None:
            runner_bus = wrap_runner_bus(runner_bus, clock)
        if plant is None:
            env_plant = EnvPlant(case=case, seed=seed, record=record_env_observations,
                                 **({} if realism is None else {"realism": realism}))
            stack.callback(env_plant.close)
            plant = env_plant
        sim = SimRobot(sim_bus, plant, start_time_s=clock.now_s())
        if isinstance(clock, LockstepClock):
            clock.add_hook(sim.advance_to)
        sim.start()
        runner_side: BusLike | CanTransport = runner_bus
        if mcap_path is not None:  # the runner's traffic as ROS 2 messages (simulated times in lock-step)
            from wheelleg.deploy.mcap_log import McapLog, McapTap

            log = McapLog(mcap_path, metadata={"command": "deploy --sim", "transport": "can"})
            stack.callback(log.close)
            dbc = load_dbc()
            runner_side = CanTransport(runner_bus, dbc, pc=True, tap=McapTap(log, dbc, lockstep=not realtime))
        runner = Runner(runner_side, controller, clock, robot, config=config, recorder=recorder, rerun=rerun)
        yield SilSession(runner, sim, clock, plant, realtime)
