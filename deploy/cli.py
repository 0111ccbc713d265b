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
    s.add_argument("--case", default="table3-1", help="WheelLeg-InSitu-v0 start: table3-1..table3-5 or random")
    s.add_argument("--seed", type=int, default=0, help="reset seed of the simulation")
    s.add_argument("--realism", default=None, metavar="PRESET", help=REALISM_HELP)
    s.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: SIGINT)")
    s.add_argument("--log", type=output_file("--log", LOG_SUFFIXES), default=None, metavar="FILE",
                   help="bus log (.asc, .blf, .log = candump)")
    s.add_argument("--json", type=output_file("--json"), default=None, metavar="FILE",
                   help="write the simulated robot's report")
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


def _bus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rt-priority", type=int, default=None, metavar="P",
                   help="run the loop under SCHED_FIFO at priority P (1-99; Linux, needs root or CAP_SYS_NICE): "
                   "other processes on the cores cannot preempt it")
    p.add_argument("--interface", default="virtual",
                   help="python-can interface: virtual (one process), udp_multicast (processes on one machine or LAN), "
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
def _run_sim_robot(args: argparse.Namespace) -> int:
    from wheelleg.deploy.bus import default_channel, make_bus
    from wheelleg.deploy.clock import MonotonicClock
    from wheelleg.deploy.realtime import TickGc, set_realtime_priority
    from wheelleg.deploy.recording import BusRecorder
    from wheelleg.deploy.sim_robot import EnvPlant, SimRobot

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ValueError(f"--duration must be a finite number > 0 s; got {args.duration}")
    args.channel = args.channel or default_channel(args.interface)
    if args.realism is not None:
        from wheelleg_env.realism import resolve

        resolve(args.realism)  # an unknown preset or a bad file is refused before the bus opens
    if args.rt_priority is not None:
        set_realtime_priority(args.rt_priority)
    clock = MonotonicClock()
    stop = threading.Event()
    bus = make_bus(args.interface, args.channel, bitrate=args.bitrate)  # first: a bus that will not open fails fast
    try:
        plant = EnvPlant(case=args.case, seed=args.seed, **({} if args.realism is None else {"realism": args.realism}))
    except BaseException:
        bus.shutdown()
        raise
    recorder = BusRecorder(args.log, args.interface, args.channel) if args.log else None
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set()) if _main_thread() else None
    try:
        with TickGc():  # start-up is over: freeze what is alive before the robot's clock starts
            sim = SimRobot(bus, plant, start_time_s=clock.now_s())
            sim.start()
            print(f"sim-robot: {args.case} on {args.interface}:{args.channel}; Ctrl-C to stop", file=sys.stderr)
            sim.run_realtime(clock, stop, args.duration, on_step=recorder.drain if recorder else None)
        report = sim.report()
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        if recorder is not None:
            recorder.close()
        bus.shutdown()
        plant.close()
    _write_json(args.json, report)
    print(f"sim-robot: {report['steps']} steps, {report['frames_sent']} frames sent, VCU {report['vcu_state']}")
    return 0


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _run_deploy(args: argparse.Namespace) -> int:
    from wheelleg.deploy.clock import MonotonicClock
    from wheelleg.deploy.controller import check_controller
    from wheelleg.deploy.recording import BusRecorder, RerunRecorder
    from wheelleg.deploy.runner import Runner, RunnerConfig
    from wheelleg_env.robot import RobotSpec

    from wheelleg.deploy.bus import default_channel

    args.channel = args.channel or default_channel(args.interface)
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
            realism=args.realism,
        ) as session:
            report = session.run()
    else:
        from wheelleg.deploy.bus import make_bus

        bus = make_bus(args.interface, args.channel, bitrate=args.bitrate)
        recorder = rerun = None
        try:
            recorder = BusRecorder(args.log, args.interface, args.channel) if args.log else None
            rerun = RerunRecorder(args.rerun) if args.rerun else None
            report = Runner(bus, controller, MonotonicClock(), robot, config=config, recorder=recorder, rerun=rerun).run()
        finally:
            if rerun is not None:
                rerun.close()
            if recorder is not None:
                recorder.close()
            bus.shutdown()
    report = {"controller": args.controller + (f" (--excite {args.excite})" if getattr(args, "excite", None) else ""),
              "controller_params": dict(spec.params),
              "interface": args.interface, "channel": args.channel, **report}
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
