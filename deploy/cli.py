"""``wheelleg sim-robot`` and ``wheelleg deploy``: the simulated robot on a CAN bus, and the controller runner.

Examples::

    # the whole loop in one process, lock-step (deterministic, faster than real time), Table 3 case 1
    wheelleg deploy --controller policy:policies/insitu.onnx --sim --duration 3 --json run.json --log run.asc

    # real time: two processes over UDP multicast (any Linux / macOS machine; socketcan vcan0 where the kernel
    # has it), each loop under SCHED_FIFO where permitted
    wheelleg sim-robot --interface udp_multicast --case table3-2 --rt-priority 50 &
    wheelleg deploy --controller exact --interface udp_multicast --duration 5 --arm-timeout 10 --rt-priority 50

    # a scripted controller with the parameters it was evaluated with (`wheelleg eval --param`), mpc on a map
    wheelleg deploy --controller mpc --map field.npz --param anticipate_demand=1.0 --sim --duration 3

    # ROS 2 instead of CAN (the ros2 extra): the robot and the controller as nodes, logs in MCAP
    wheelleg sim-robot --ros2 --case table3-2 --mcap robot.mcap &
    wheelleg deploy --controller exact --ros2 --duration 5 --arm-timeout 10 --mcap run.mcap --json run.json

Exit status of ``deploy``: 0 when the run ended at ``--duration`` or by SIGINT (both end with zero speeds and
DISABLE), 3 when a fault caused a safe stop, 2 on a usage error (e.g. a policy that does not fit the bus).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from wheelleg.eval.cli import controller_spec, kv_argument
from wheelleg_env.geometry import GEOMETRY
from wheelleg_env.outputs import output_file

#: Bus log formats (python-can's can.Logger picks the writer by suffix).
LOG_SUFFIXES = (".asc", ".blf", ".log")
#: Exit status when a fault ended the run in a safe stop.
EXIT_SAFE_STOP = 3


#: What ``--realism`` takes (``wheelleg_env.realism``).
REALISM_HELP = "the simulated robot as built: a preset (ideal, prototype) or a preset file (.yml); default ideal"


def add_parser(subparsers: Any) -> None:
    """Add ``sim-robot`` and ``deploy`` to the ``wheelleg`` command."""
    s = subparsers.add_parser(
        "sim-robot",
        help="run the MuJoCo simulation as the robot on a CAN bus (sensors + vehicle controller)",
        description="The simulated robot on a CAN bus, in real time: publishes the DBC's sensor frames at their "
        "cycle times and obeys the command frames as the vehicle controller would (no motion until armed, "
        "its own heartbeat, cylinders stopped on command timeout). The virtual interface reaches only buses "
        "in the same process; across processes use socketcan (vcan0) or udp_multicast.",
    )
    _bus_args(s)
    s.add_argument("--env", default="insitu", choices=("insitu", "course"),
                   help="the robot's world: insitu (WheelLeg-InSitu-v0, --case) or course (WheelLeg-Course-v0, "
                   "--terrain, driving at 2 km/h; a ROS 2 drive command sets the speed)")
    s.add_argument("--terrain", default=None, help="--env course: the course (paper, paper-diagonal, hills, "
                   "field-suite or a height-map file); default paper")
    s.add_argument("--case", default="table3-1", help="--env insitu start: table3-1..table3-5 or random")
    s.add_argument("--seed", type=int, default=0, help="reset seed of the simulation")
    s.add_argument("--realism", default=None, metavar="PRESET", help=REALISM_HELP)
    s.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: SIGINT)")
    s.add_argument("--log", type=output_file("--log", LOG_SUFFIXES), default=None, metavar="FILE",
                   help="bus log (.asc, .blf, .log = candump)")
    s.add_argument("--json", type=output_file("--json"), default=None, metavar="FILE",
                   help="write the simulated robot's report")
    _mcap_arg(s)
    s.set_defaults(func=_run_sim_robot)

    d = subparsers.add_parser(
        "deploy",
        help="run a controller on the robot over CAN (with --sim: against the simulated robot)",
        description="Reads the sensor frames into the controller's observation (sensors.ObservationBuilder), "
        "runs the controller at a fixed rate on a monotonic clock and sends limited cylinder speed "
        "commands, with arming, staleness checks and safe stops. --sim runs the simulated robot in the same "
        "process on the virtual bus, in lock-step with the runner (deterministic; --sim-realtime for a thread "
        "on the wall clock).",
    )
    d.add_argument(
        "--controller", required=True,
        help="pid | nsga2 | paper | exact | mpc (the baselines; mpc needs --map) or policy:PATH (.onnx; .zip = SB3, "
        "needs --allow-pickle)",
    )
    d.add_argument(
        "--map", type=Path, default=None, metavar="FILE.npz",
        help="height map for a preview controller (mpc), localised by the bus's odometry (deploy/map_preview.py)",
    )
    _bus_args(d)
    rate = 1.0 / GEOMETRY.control_period_s
    d.add_argument("--rate", type=float, default=rate, metavar="HZ", help=f"control rate (Hz); {rate:g} = the robot's")
    d.add_argument("--sim", action="store_true", help="start the simulated robot on the same bus, in this process")
    d.add_argument("--sim-case", default="table3-1", help="--sim start: table3-1..table3-5 or random")
    d.add_argument("--sim-realtime", action="store_true", help="--sim on its own thread in real time, not lock-step")
    d.add_argument("--seed", type=int, default=0, help="--sim reset seed")
    d.add_argument("--realism", default=None, metavar="PRESET", help=f"--sim: {REALISM_HELP}")
    d.add_argument("--duration", type=float, default=None, metavar="S", help="seconds of control after arming (default: until SIGINT)")
    d.add_argument("--arm-timeout", type=float, default=2.0, metavar="S", help="give up (safe stop) when not armed after S s")
    d.add_argument("--json", type=output_file("--json"), default=None, metavar="FILE",
                   help="write the run report (final attitude, frames, safe stops, timing)")
    d.add_argument("--log", type=output_file("--log", LOG_SUFFIXES), default=None, metavar="FILE",
                   help="bus log: .asc or .blf (Vector), .log (candump -L)")
    d.add_argument("--rerun", type=output_file("--rerun", (".rrd",)), default=None, metavar="FILE.rrd",
                   help="rerun recording of attitude and commands")
    _mcap_arg(d)
    d.add_argument(
        "--allow-pickle", action="store_true",
        help="allow loading an SB3 .zip policy: unpickling RUNS CODE from the file; only for files you trust",
    )
    d.add_argument("--param", type=kv_argument("param"), action="append", default=[], metavar="K=V",
                   help="a scripted controller's keyword parameter, as `wheelleg eval --param` takes it (repeatable; "
                        "V a Python literal, never evaluated), e.g. --controller mpc --param anticipate_demand=1.0")
    d.add_argument("--excite", nargs="?", const="full", default=None, choices=("full", "quick"), metavar="PROFILE",
                   help="run the identification manoeuvre for `wheelleg sysid` instead: --controller levels the robot "
                   "first, then per-cylinder steps, reversals, slow ramps, a twist and a chirp within the stroke "
                   "and the speed limit, in situ (deploy/excite.py); PROFILE full (default, each cylinder in turn) "
                   "or quick (all four at once); --duration defaults to the manoeuvre's; log it with --log")
    d.set_defaults(func=_run_deploy)

    t = subparsers.add_parser(
        "ros2-topics",
        help="list the ROS 2 topics on this ROS_DOMAIN_ID with their types, publishers and subscribers",
        description="Joins the ROS 2 graph (ROS_DOMAIN_ID) for --wait seconds and lists every topic with its type and "
        "the nodes that publish and subscribe it, as `ros2 topic list -t -v` does, without a ROS 2 installation "
        "(the ros2 extra). The topics of sim-robot --ros2 and deploy --ros2 are in docs/ros2.md.",
    )
    t.add_argument("--wait", type=float, default=3.0, metavar="S", help="seconds of discovery before listing (default 3)")
    t.add_argument("--json", type=output_file("--json"), default=None, metavar="FILE", help="write the list as JSON")
    t.set_defaults(func=_run_ros2_topics)


def _mcap_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mcap", type=output_file("--mcap", (".mcap",)), default=None, metavar="FILE.mcap",
                   help="log the run's messages as ROS 2 messages in MCAP (ros2 bag and Foxglove open it), on either "
                   "transport (needs the mcap extra: pip install 'wheelleg[mcap]')")


def _bus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ros2", action="store_true",
                   help="ROS 2 topics instead of the CAN bus (rclpy, Fast DDS; the domain from ROS_DOMAIN_ID; needs "
                   "pip install 'wheelleg[ros2]'); docs/ros2.md")
    p.add_argument("--rt-priority", type=int, default=None, metavar="P",
                   help="run the loop under SCHED_FIFO at priority P (1-99; Linux, needs root or CAP_SYS_NICE): "
                   "other processes on the cores cannot preempt it")
    p.add_argument("--interface", default=None,
                   help="python-can interface (default virtual): virtual (one process), udp_multicast (processes on one machine or LAN), "
                   "socketcan (vcan0, can0), pcan, ...")
    p.add_argument("--channel", default=None,
                   help="bus channel (default: 'wheelleg' for virtual, 239.74.163.2 (GROUP[:PORT]) for udp_multicast, vcan0 for "
                   "socketcan)")
    p.add_argument("--bitrate", type=int, default=None, help="bit rate (b/s) for hardware interfaces")


def _write_json(path: Path | None, report: dict[str, Any]) -> None:
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)


# --------------------------------------------------------------------------------------------------
def _transport_args(args: argparse.Namespace) -> None:
    """--ros2 takes no CAN options; without it the interface defaults to virtual and the channel to its default."""
    from wheelleg.deploy.bus import default_channel

    if args.ros2:
        given = [f for f, v in (("--interface", args.interface), ("--channel", args.channel),
                                ("--bitrate", args.bitrate), ("--log", getattr(args, "log", None))) if v is not None]
        if given:
            raise ValueError(f"{', '.join(given)}: CAN options; --ros2 runs on ROS 2 topics (the domain from "
                             "ROS_DOMAIN_ID; log with --mcap)")
        from wheelleg.deploy.ros2 import import_rclpy

        import_rclpy()  # without the extra: one line naming the package and the install command
        return
    args.interface = args.interface or "virtual"
    args.channel = args.channel or default_channel(args.interface)


def _open_mcap(path: Path | None, **metadata: Any) -> Any:
    if path is None:
        return None
    from wheelleg.deploy.mcap_log import McapLog

    return McapLog(path, metadata=metadata)


def _run_sim_robot(args: argparse.Namespace) -> int:
    from wheelleg.deploy.clock import MonotonicClock
    from wheelleg.deploy.dbc import load_dbc
    from wheelleg.deploy.realtime import TickGc, set_realtime_priority
    from wheelleg.deploy.recording import BusRecorder
    from wheelleg.deploy.sim_robot import EnvPlant, SimRobot

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ValueError(f"--duration must be a finite number > 0 s; got {args.duration}")
    _transport_args(args)
    if args.env == "insitu" and args.terrain is not None:
        raise ValueError("--terrain is for --env course (in situ the ground is flat; pick the start with --case)")
    if args.realism is not None:
        from wheelleg_env.realism import resolve

        resolve(args.realism)  # an unknown preset or a bad file is refused before the bus opens
    if args.rt_priority is not None:
        set_realtime_priority(args.rt_priority)
    clock = MonotonicClock()
    stop = threading.Event()
    dbc = load_dbc()
    where = "ROS 2" if args.ros2 else f"{args.interface}:{args.channel}"
    bus = None if args.ros2 else make_bus_for(args)  # first: a bus that will not open fails fast
    mcap = transport = plant = recorder = None
    try:
        env_kwargs: dict[str, Any] = {} if args.realism is None else {"realism": args.realism}
        if args.env == "course":
            plant = EnvPlant("WheelLeg-Course-v0", case=None, seed=args.seed, terrain=args.terrain or "paper",
                             **env_kwargs)
            what = f"course {args.terrain or 'paper'}"
        else:
            plant = EnvPlant(case=args.case, seed=args.seed, **env_kwargs)
            what = args.case
        mcap = _open_mcap(args.mcap, command="sim-robot", world=what, transport="ros2" if args.ros2 else "can")
        if args.ros2:
            from wheelleg.deploy.ros2 import Ros2RobotTransport

            transport = Ros2RobotTransport(dbc, mcap=mcap, extras=plant.extras, on_drive=plant.set_drive_speed)
        else:
            from wheelleg.deploy.transport import CanTransport

            tap = None
            if mcap is not None:
                from wheelleg.deploy.mcap_log import McapTap

                tap = McapTap(mcap, dbc, extras=plant.extras, clock=True)
            transport = CanTransport(bus, dbc, pc=False, count_failed_sends=True, tap=tap)
            recorder = BusRecorder(args.log, args.interface, args.channel) if args.log else None
    except BaseException:
        for closing in (transport, mcap, plant):
            if closing is not None:
                closing.close()
        if bus is not None:
            bus.shutdown()
        raise
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set()) if _main_thread() else None
    try:
        with TickGc():  # start-up is over: freeze what is alive before the robot's clock starts
            sim = SimRobot(transport, plant, dbc, start_time_s=clock.now_s())
            if args.ros2:
                transport.sim_time = lambda: sim.stats.steps * plant.dt_s  # /clock: the simulation's time

            def on_step() -> None:
                if recorder is not None:
                    recorder.drain()
                if sim.transport_fault:
                    stop.set()

            sim.start()
            print(f"sim-robot: {what} on {where}; Ctrl-C to stop", file=sys.stderr)
            sim.run_realtime(clock, stop, args.duration, on_step=on_step)
        report = sim.report()
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        if recorder is not None:
            recorder.close()
        transport.close()
        if bus is not None:
            bus.shutdown()
        plant.close()
        if mcap is not None:
            report_mcap = mcap.close()
    if mcap is not None:
        report["mcap"] = report_mcap
    _write_json(args.json, report)
    print(f"sim-robot: {report['steps']} steps, {report['frames_sent']} frames sent, VCU {report['vcu_state']}")
    if sim.transport_fault:
        print(f"wheelleg sim-robot: stopped: {sim.transport_fault}", file=sys.stderr)
        return EXIT_SAFE_STOP
    return 0


def make_bus_for(args: argparse.Namespace) -> Any:
    from wheelleg.deploy.bus import make_bus

    return make_bus(args.interface, args.channel, bitrate=args.bitrate)


def ros2_parameters(args: argparse.Namespace, spec: Any, config: Any) -> dict[str, tuple[Any, str]]:
    """The node's read-only parameters: the controller and every parameter it runs with (a scripted controller's
    defaults with ``--param`` over them), and the runner's settings."""
    out: dict[str, tuple[Any, str]] = {"controller": (args.controller, "the --controller spec")}
    values: dict[str, Any] = {}
    if getattr(spec, "kind", "") == "scripted":
        from wheelleg.baselines.base import param_fields

        values = {k: default for k, (default, _) in param_fields(spec.name).items()}
    values.update(dict(spec.params))
    for k, v in values.items():
        out[f"controller_params.{k}"] = (v, "a controller parameter (--param sets it; fixed for the run)" +
                                         (" (given by --param)" if k in spec.params else " (the default)"))
    for k in ("rate_hz", "duration_s", "arm_timeout_s", "stale_cycles", "nonfinite_limit_ticks"):
        v = getattr(config, k)
        if v is not None:
            out[f"runner.{k}"] = (v, f"RunnerConfig.{k}")
    return out


def _run_ros2_topics(args: argparse.Namespace) -> int:
    import time

    if not (math.isfinite(args.wait) and 0 <= args.wait <= 600):
        raise ValueError(f"--wait must be a number of seconds in [0, 600]; got {args.wait}")
    from wheelleg.deploy.ros2 import list_topics

    topics = list_topics(args.wait, sleep=time.sleep)
    for name, info in topics.items():
        pubs, subs = info["publishers"], info["subscribers"]
        print(f"{name} [{', '.join(info['types'])}] {len(pubs)} publisher(s) {sorted(pubs)}, "
              f"{len(subs)} subscriber(s) {sorted(subs)}")
    if not topics:
        from wheelleg.deploy.ros2 import domain_id

        print(f"no topics on ROS_DOMAIN_ID {domain_id()} after {args.wait:g} s", file=sys.stderr)
    _write_json(args.json, {"topics": topics})
    return 0


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _run_deploy(args: argparse.Namespace) -> int:
    from wheelleg.deploy.clock import MonotonicClock
    from wheelleg.deploy.controller import check_controller
    from wheelleg.deploy.recording import BusRecorder, RerunRecorder
    from wheelleg.deploy.runner import Runner, RunnerConfig
    from wheelleg_env.robot import RobotSpec

    _transport_args(args)
    if args.ros2 and args.sim:
        raise ValueError("--sim runs the simulated robot on the in-process CAN bus; with --ros2 start "
                         "`wheelleg sim-robot --ros2` in another process")
    spec = controller_spec(args)  # --param (checked: bad ones name what is allowed) and --allow-pickle
    if args.realism is not None:
        if not args.sim:
            raise ValueError("--realism is for --sim (the simulated robot); the robot on the bus is as built")
        from wheelleg_env.realism import resolve

        resolve(args.realism)  # an unknown preset or a bad file is refused before the bus opens
    robot = RobotSpec()
    native_hz = 1.0 / robot.control_period_s
    for flag, value in (("--duration", args.duration), ("--arm-timeout", args.arm_timeout)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ValueError(f"{flag} must be a finite number > 0 s; got {value}")
    if not (1.0 <= args.rate <= 1000.0):
        raise ValueError(f"--rate must be in [1, 1000] Hz; got {args.rate}")
    if abs(args.rate - native_hz) > 1e-9:
        if spec.is_policy:
            raise ValueError(
                f"--rate {args.rate:g} Hz: a learned policy was trained at the env's {native_hz:g} Hz and sees its "
                f"period in the observation; use --rate {native_hz:g}"
            )
        robot = dataclasses.replace(robot, geometry=robot.geometry.replace(control_period_s=1.0 / args.rate))
    controller = spec.build(robot)
    controller = _with_map(controller, args, robot)
    if getattr(args, "excite", None) is not None:
        from wheelleg.deploy.excite import ExcitationController, ExcitationScript

        script = ExcitationScript(period_s=1.0 / args.rate, sequential=args.excite == "full")
        need = script.duration_s()
        if args.duration is not None and args.duration < need - 1e-9:
            raise ValueError(f"--duration {args.duration:g} s is shorter than the --excite {args.excite} manoeuvre "
                             f"({need:g} s with its level phase); leave --duration out or give >= {need:g}")
        args.duration = args.duration or need
        controller = ExcitationController(script, level=controller, robot=robot)
    if args.rt_priority is not None:  # after start-up; the simulated robot's thread inherits it
        from wheelleg.deploy.realtime import set_realtime_priority

        set_realtime_priority(args.rt_priority)
    check_controller(controller, robot)
    config = RunnerConfig(rate_hz=args.rate, duration_s=args.duration, arm_timeout_s=args.arm_timeout)

    if args.sim:
        from wheelleg.deploy.sil import sil_session

        with sil_session(
            controller, channel=args.channel, interface=args.interface, robot=robot, case=args.sim_case,
            seed=args.seed, config=config, realtime=args.sim_realtime, log_path=args.log, rerun_path=args.rerun,
            realism=args.realism, mcap_path=args.mcap,
        ) as session:
            report = session.run()
    else:
        from wheelleg.deploy.dbc import load_dbc

        dbc = load_dbc()
        bus = recorder = rerun = transport = mcap = None
        try:
            mcap = _open_mcap(args.mcap, command="deploy", controller=args.controller,
                              transport="ros2" if args.ros2 else "can")
            if args.ros2:
                from wheelleg.deploy.ros2 import Ros2RunnerTransport

                transport = Ros2RunnerTransport(dbc, mcap=mcap, parameters=ros2_parameters(args, spec, config),
                                                startup_s=args.arm_timeout)
                print(f"deploy: {args.controller} on ROS 2 as {transport.node_fqn} (ROS_DOMAIN_ID "
                      f"{transport.report()['ros2']['domain_id']}); Ctrl-C to stop", file=sys.stderr)
            else:
                from wheelleg.deploy.transport import CanTransport

                bus = make_bus_for(args)
                tap = None
                if mcap is not None:
                    from wheelleg.deploy.mcap_log import McapTap

                    tap = McapTap(mcap, dbc)
                transport = CanTransport(bus, dbc, pc=True, tap=tap)
                recorder = BusRecorder(args.log, args.interface, args.channel) if args.log else None
            rerun = RerunRecorder(args.rerun) if args.rerun else None
            report = Runner(transport, controller, MonotonicClock(), robot, dbc, config=config, recorder=recorder,
                            rerun=rerun).run()
        finally:
            for closing in (rerun, recorder, transport, mcap):
                if closing is not None:
                    closing.close()
            if bus is not None:
                bus.shutdown()
    report = {"controller": args.controller + (f" (--excite {args.excite})" if getattr(args, "excite", None) else ""),
              "controller_params": dict(spec.params),
              **({"transport": "ros2"} if args.ros2 else {"interface": args.interface, "channel": args.channel}),
              **report}
    _write_json(args.json, report)
    _print_summary(report)
    if report.get("compute_warning"):
        print(f"wheelleg deploy: warning: {report['compute_warning']}", file=sys.stderr)
    causes = [s["cause"] for s in report["safe_stops"]]
    return EXIT_SAFE_STOP if any(c != "sigint" for c in causes) else 0


def _with_map(controller: Any, args: argparse.Namespace, robot: Any) -> Any:
    """The controller, wrapped in the map's preview when it needs one (``--map``); refuses a mismatch."""
    req_fn = getattr(controller, "env_requirements", None)
    needs = bool(callable(req_fn) and req_fn().get("terrain_preview"))
    if needs and args.map is None:
        raise ValueError(
            f"--controller {args.controller} needs a terrain preview: pass --map FILE.npz (a height map, "
            "deploy/map_preview.py)"
        )
    if args.map is None:
        return controller
    if not needs:
        raise ValueError(f"--map is for a preview controller (mpc, a preview policy); --controller {args.controller} takes no preview")
    from wheelleg.deploy.map_preview import MapPreview, load_map

    distances = getattr(controller, "preview_distances_m", None)
    if distances is None:
        distances = req_fn()["terrain_preview_distances_m"]
    return MapPreview(controller, load_map(args.map), distances, robot)


def _ms(v: Any) -> str:
    return "n/a" if v is None else f"{v:.1f} ms"


def _print_summary(r: dict[str, Any]) -> None:
    def deg(v: Any) -> str:
        return "n/a" if v is None else f"{v:+.2f} deg"

    print(
        f"deploy: {r['end_reason']}; pitch {deg(r['final_pitch_deg'])}, roll {deg(r['final_roll_deg'])} after "
        f"{r['controlled_s']:.2f} s of control; frames sent {r['frames_sent']}, received {r['frames_received']}, "
        f"rejected {r['frames_rejected']}; overruns {r['loop_overruns']}; compute overruns "
        f"{r['compute_overruns']} (p99 {_ms(r['compute_p99_ms'])} of {_ms(r['compute_budget_ms'])})"
    )
    for s in r["safe_stops"]:
        print(f"deploy: SAFE STOP at {s['time_s']:.3f} s: {s['cause']}: {s['detail']}")
