"""The ``wheelleg eval`` and ``wheelleg benchmark`` subcommands.

``wheelleg eval --controller pid --scenario insitu-table3 [--episodes N] [--seed S] [--json FILE]
[--plot FILE.png] [--rerun FILE.rrd] [--video FILE.mp4]`` scores one controller on one scenario and prints a
table; ``--terrain FILE [--cell-size M] [--heading-deg A] [--origin X Y]`` drives a user's field instead;
``--speed-kmh V`` and ``--cylinder-speed-limit-mm-s V`` run the scenario at another driving speed or cylinder limit;
``wheelleg benchmark [--controllers ...] [--scenarios ...] [--quick | --full] [--out DIR]`` scores every
controller on every scenario and writes ``DIR/REPORT.md``. An unknown controller or a missing policy file
is reported before anything runs (exit code 2, the message names the allowed values).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path
from typing import Any, Callable

from wheelleg.learned.predictor import ALLOWED_TEXT, BASELINE_NAMES, ControllerSpec
from wheelleg.eval.track import DEFAULT_REALISM, DEFAULT_REALISTIC_SEEDS, TRACKS
from wheelleg.eval.video import VIDEO_SUFFIXES
from wheelleg_env.literal import once_each, parse_pair
from wheelleg_env.outputs import output_dir, output_file


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--realism", default=None, metavar="PRESET",
                   help="the robot as built: a preset (ideal, prototype) or a preset file (.yml); default ideal "
                        "(wheelleg_env.realism)")
    p.add_argument("--episodes", type=int, default=None, metavar="N",
                   help="episodes per scenario: seeds of hills / insitu-random (default 20), or the first N of a "
                        "fixed list (course-*, insitu-table3)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="shifts the evaluation seeds (default 0)")
    p.add_argument("--max-episode-s", type=float, default=None, metavar="S",
                   help="cut every episode at S seconds of sim time (smoke tests)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--no-speed-bound", action="store_true",
                   help="leave out the speed-and-stroke bound of the course-paper and course-diagonal episodes "
                        "(committed; computed on a cache miss, minutes per episode; `wheelleg speed-bound` for others)")


#: A negative float literal in any form Python reads ("-1e6", "-2.5", "-.5", "-inf"): a value, never a flag.
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)


def _origin_value(text: str) -> float:
    """The argparse type of ``--origin``'s X and Y: a finite number of metres (argparse names the flag)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number (metres)") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number (metres)")
    return value


def _terrain_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("a terrain file (wheelleg_env.terrain.files: formats, placement, checks)")
    g.add_argument("--terrain", type=Path, default=None, metavar="FILE",
                   help="drive a user's field: .npy / .npz / .csv (rows across, columns along the driving direction) "
                        "or a GeoTIFF in a projected CRS in metres")
    g.add_argument("--cell-size", type=float, default=None, metavar="M",
                   help="spacing of the file's samples in metres (.npy, .csv; a GeoTIFF's transform has it)")
    g.add_argument("--heading-deg", type=float, default=0.0, metavar="A",
                   help="driving direction, deg counter-clockwise from the file's x axis (east; default 0)")
    g.add_argument("--origin", type=_origin_value, nargs=2, default=None, metavar=("X", "Y"),
                   help="where the robot starts, in the file's frame (m; a GeoTIFF's CRS coordinates); default: "
                        "a 5 m flat run-in before the line through the field's centre enters the file")
    # argparse takes "-1e6" for a flag (its negative numbers are "-12" and "-1.5" only), so "--origin -1e6 1" found
    # no values: every negative float literal is a value here (no option of the command looks like a number)
    p._negative_number_matcher = _NEGATIVE_NUMBER
    g.add_argument("--keep-cell", action="store_true",
                   help="keep the file's cell (default: resample bilinearly onto the env's track / 7 grid)")
    g.add_argument("--fill-nodata", action="store_true",
                   help="fill nodata / NaN samples from their nearest valid sample (default: refuse them)")


def _file_scenario(args: argparse.Namespace) -> Any:
    """The ``file:<name>`` scenario of ``--terrain FILE``, or None; a bad file exits 2 with one line."""
    if args.terrain is None:
        for flag, value in (("--cell-size", args.cell_size), ("--origin", args.origin)):
            if value is not None:
                raise ValueError(f"{flag} goes with --terrain FILE")
        return None
    import warnings

    from wheelleg.eval.scenarios import file_scenario
    from wheelleg_env.terrain import Terrain, TerrainWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", TerrainWarning)
        terrain = Terrain.from_file(  # a bad file: ValueError, one line naming it (main prints it, exit 2)
            args.terrain, cell_size_m=args.cell_size, heading_deg=args.heading_deg,
            origin_xy=None if args.origin is None else tuple(args.origin), resample=not args.keep_cell,
            fill_nodata=args.fill_nodata,
        )  # fmt: skip
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    return file_scenario(terrain, args.episodes, args.seed, args.max_episode_s)


def add_parser(subparsers: Any) -> None:
    """Add ``eval`` and ``benchmark`` to the ``wheelleg`` command."""
    from wheelleg.eval.scenarios import SCENARIO_NAMES

    p = subparsers.add_parser(
        "eval",
        help="score one controller on one scenario",
        description=f"Score one controller on one scenario. Controllers: {ALLOWED_TEXT}.",
    )
    p.add_argument("--controller", required=True, metavar="NAME", help=f"one of: {ALLOWED_TEXT}")
    p.add_argument("--scenario", default=None, choices=SCENARIO_NAMES, help="a built-in scenario (or --terrain FILE)")
    _common(p)
    _terrain_args(p)
    p.add_argument("--video", type=output_file("--video", VIDEO_SUFFIXES), default=None,
                   metavar="FILE.mp4", help="write an episode as a video (tracking camera, headless; eval/video.py)")
    p.add_argument("--video-episode", type=int, default=0, metavar="I", help="which episode --video films (default 0)")
    p.add_argument("--json", type=output_file("--json"), default=None, metavar="FILE", help="write the result as JSON")
    p.add_argument("--plot", type=output_file("--plot"), default=None, metavar="FILE.png", help="write the pitch / roll plot")
    p.add_argument("--rerun", type=output_file("--rerun", (".rrd",)), default=None, metavar="FILE.rrd",
                   help="write an episode as a rerun recording")
    p.add_argument("--rerun-episode", type=int, default=0, metavar="I", help="which episode --rerun writes (default 0)")
    p.add_argument("--allow-pickle", action="store_true",
                   help="allow policy:PATH to load an SB3 .zip (a pickle: it runs code from the file)")
    p.add_argument("--preview-error", type=kv_argument("preview-error"), action="append", default=[], metavar="K=V",
                   help="the terrain preview's error model for a preview controller (mpc, a preview policy): "
                        "height_sd_m, offset_along_m, offset_across_m (m; repeatable)")
    p.add_argument("--param", type=kv_argument("param"), action="append", default=[], metavar="K=V",
                   help="a scripted controller's keyword parameter (repeatable; V a Python literal, never "
                        "evaluated), e.g. --controller mpc --param accel_weight=0.03")
    g = p.add_argument_group("the scenario's env, changed (the speed-and-stroke bound follows: computed on a cache miss)")
    g.add_argument("--speed-kmh", type=float, default=None, metavar="V",
                   help="driving speed of a course scenario (km/h; the env's speed_kmh, default 2): e.g. how much of a "
                        "course's max is the timing of its contacts")
    g.add_argument("--cylinder-speed-limit-mm-s", type=float, default=None, metavar="V",
                   help="the cylinders' speed limit (mm/s; the env's cylinder_speed_limit_mm_s, default 30)")
    p.set_defaults(func=run_eval)

    b = subparsers.add_parser(
        "benchmark",
        help="score every controller on every scenario, write a markdown report",
        description="Every controller on every scenario; writes DIR/REPORT.md, a plot per scenario and "
        "DIR/benchmark.json, and prints the comparison table. --quick (default): insitu-table3 for all, the two "
        "paper courses and the field suite for controllers fast enough; --full: all six scenarios, 20 seeds for "
        "hills and insitu-random. --terrain FILE adds a user's field (alone unless --scenarios is given).",
    )
    b.add_argument("--controllers", nargs="+", default=None, metavar="NAME",
                   help=f"default: {' '.join(BASELINE_NAMES)} and the committed policies; each one of: {ALLOWED_TEXT}")
    b.add_argument("--scenarios", nargs="+", default=None, choices=SCENARIO_NAMES, metavar="SCENARIO",
                   help=f"default: the preset's; allowed: {', '.join(SCENARIO_NAMES)}")
    mode = b.add_mutually_exclusive_group()
    mode.add_argument("--quick", dest="mode", action="store_const", const="quick", help="the quick preset (default)")
    mode.add_argument("--full", dest="mode", action="store_const", const="full", help="the full preset")
    b.set_defaults(mode="quick")
    _common(b)
    b.add_argument("--out", type=output_dir("--out"), default=Path("runs/benchmark"), metavar="DIR",
                   help="output directory (default runs/benchmark)")
    b.add_argument("--json", type=output_file("--json"), default=None, metavar="FILE", help="also write the results JSON here")
    b.add_argument("--no-policies", action="store_true", help="leave out the committed policies/*/model.onnx")
    b.add_argument("--workers", type=int, default=1, metavar="N",
                   help="processes for the course runs (default 1; the results are the same, the report's step "
                        "times then measured with N runs sharing the machine)")
    b.add_argument("--course-budget-s", type=float, default=None, metavar="S",
                   help="skip a course for a controller whose estimated predict time exceeds S (quick default 240)")
    b.add_argument("--track", choices=TRACKS, default="both",
                   help="both (default): every scenario as it is, then again on the robot as built (under "
                        "--realism, default prototype; a robot drawn per episode), side by side; ideal or realistic: "
                        "one track")
    b.add_argument("--realistic-seeds", type=int, default=DEFAULT_REALISTIC_SEEDS, metavar="N",
                   help=f"episodes per realistic scenario (insitu-table3: seeds per start; default "
                        f"{DEFAULT_REALISTIC_SEEDS})")
    _terrain_args(b)
    from wheelleg.eval.executor import add_ray_arguments

    add_ray_arguments(b, "OUT/ray-jobs")
    b.set_defaults(func=run_benchmark_cli)

    from wheelleg.eval.dataset import add_parser as add_dataset_parser

    add_dataset_parser(subparsers)


def _with_preview_error(args: argparse.Namespace, scenario: Any, spec: ControllerSpec) -> Any:
    """The scenario with the env's ``preview_error`` (``--preview-error``), for a controller that reads a preview."""
    from wheelleg.eval.scenarios import get_scenario
    from wheelleg.eval.course_bounds import scenario_with
    from wheelleg_env.envs.base import PreviewError

    if not spec.needs_preview:
        raise ValueError(f"--preview-error is for a controller that reads the terrain preview (mpc, a preview "
                         f"policy); --controller {args.controller} reads none")
    allowed = sorted(PreviewError.__dataclass_fields__)
    errors = once_each(args.preview_error, "preview-error")
    for key, value in errors.items():
        if key not in allowed or isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"--preview-error {key}={value!r}: allowed {', '.join(allowed)}, each a number (m)")
    PreviewError(**errors)  # its own range checks
    if scenario is None:
        scenario = get_scenario(args.scenario, args.episodes, args.seed, args.max_episode_s)
    return scenario_with(scenario, preview_error=errors)


def _with_env_args(args: argparse.Namespace, scenario: Any) -> Any:
    """The scenario with ``--speed-kmh`` / ``--cylinder-speed-limit-mm-s`` as its env's arguments (checked here
    against the env's own rules, so a bad value is refused before anything runs), or unchanged without them."""
    from dataclasses import replace

    from wheelleg.eval.scenarios import get_scenario
    from wheelleg.eval.course_bounds import scenario_with
    from wheelleg_env.envs.checks import check_arguments
    from wheelleg_env.envs.course_v0 import ARGUMENTS

    changes = {key: value for key, value in (("speed_kmh", args.speed_kmh),
                                             ("cylinder_speed_limit_mm_s", args.cylinder_speed_limit_mm_s))
               if value is not None}
    if not changes:
        return scenario
    if scenario is None:
        scenario = get_scenario(args.scenario, args.episodes, args.seed, args.max_episode_s)
    if "speed_kmh" in changes and scenario.kind != "course":
        raise ValueError(f"--speed-kmh is for a course scenario (course-paper, course-diagonal, hills, field-suite or "
                         f"--terrain FILE); {scenario.name} is an in-situ case, which does not drive")
    for key, value in changes.items():
        try:
            check_arguments({key: ARGUMENTS[key]}, {key: value})
        except ValueError as e:
            raise ValueError(f"--{key.replace('_', '-')} {value:g}: {e}") from None
    here = ", ".join(f"{v:g} {'km/h' if k == 'speed_kmh' else 'mm/s cylinders'}" for k, v in changes.items())
    return replace(scenario_with(scenario, **changes), description=f"{scenario.description}; here at {here}")


def _with_realism(args: argparse.Namespace, scenario: Any) -> Any:
    """The scenario on the robot as built (``--realism``, checked before anything runs), or unchanged without it."""
    if getattr(args, "realism", None) is None:
        return scenario
    from dataclasses import replace

    from wheelleg.eval.course_bounds import scenario_with
    from wheelleg.eval.scenarios import get_scenario
    from wheelleg_env.realism import resolve

    realism = resolve(args.realism)
    if scenario is None:
        scenario = get_scenario(args.scenario, args.episodes, args.seed, args.max_episode_s)
    return replace(scenario_with(scenario, realism=args.realism),
                   description=f"{scenario.description}; the robot as built: {realism.name}")


def controller_spec(args: argparse.Namespace) -> ControllerSpec:
    """``--controller`` with its ``--param``s (a scripted controller's) and ``--allow-pickle`` (a policy's), parsed
    and checked once (``wheelleg eval`` and ``wheelleg deploy`` alike): an unknown name, parameter or value, or a
    parameter given to a policy, is refused before anything runs, naming what is allowed."""
    params = once_each(getattr(args, "param", None), "param")
    return ControllerSpec.parse(args.controller, params, allow_pickle=bool(getattr(args, "allow_pickle", False)))


def kv_argument(flag: str) -> Callable[[str], tuple[str, Any]]:
    """The argparse type of a repeatable ``--flag K=V``: a name and a literal (never evaluated as code,
    :func:`wheelleg_env.literal.parse_pair`); a bad pair is refused by argparse with the flag named."""

    def parse(text: str) -> tuple[str, Any]:
        try:
            return parse_pair(text, flag, bare_words=False)
        except ValueError as exc:  # LiteralError included
            raise argparse.ArgumentTypeError(str(exc)) from None

    return parse


def run_eval(args: argparse.Namespace) -> int:
    """``wheelleg eval``: evaluate, print the table, write the requested files."""
    from wheelleg.eval.plots import plot_attitude
    from wheelleg.eval.report import episode_table
    from wheelleg.eval.rerun_log import log_result
    from wheelleg.eval.runner import evaluate
    from wheelleg.eval.course_bounds import default_bounds

    spec = controller_spec(args)
    scenario = _file_scenario(args)
    if (scenario is None) == (args.scenario is None):
        raise ValueError("give one of --scenario NAME or --terrain FILE")
    scenario = _with_env_args(args, scenario)
    scenario = _with_realism(args, scenario)
    if args.preview_error:
        scenario = _with_preview_error(args, scenario, spec)
    video = None
    if args.video is not None:
        from wheelleg.eval.video import VideoRequest

        video = VideoRequest(args.video, episode=args.video_episode)
        video.check()
    result = evaluate(
        spec,
        scenario if scenario is not None else args.scenario,
        episodes=args.episodes,
        seed=args.seed,
        progress=not args.no_progress,
        max_episode_s=args.max_episode_s,
        bounds=default_bounds(speed=not args.no_speed_bound),
        video=video,
    )
    print(f"{result.controller} on {result.scenario.name} ({result.scenario.description}), "
          f"{len(result.episodes)} episode(s), {result.wall_time_s:.1f} s")
    print(episode_table(result))
    if result.seeded:
        from wheelleg.eval.intervals import interval_table

        print(interval_table([result]))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result.to_json(), indent=1))
        print(f"wrote {args.json}")
    if args.plot:
        print(f"wrote {plot_attitude([result], args.plot)}")
    if args.rerun:
        print(f"wrote {log_result(result, args.rerun, episode=args.rerun_episode)}")
    if video is not None:
        print(f"wrote {video.path} ({video.frames} frames)")
    return 0


def run_benchmark_cli(args: argparse.Namespace) -> int:
    """``wheelleg benchmark``: run, write the report, print the comparison table."""
    from wheelleg.eval.benchmark import run_benchmark
    from wheelleg.eval.executor import ray_options
    from wheelleg.eval.report import comparison_table
    from wheelleg.eval.course_bounds import default_bounds

    controllers = [ControllerSpec.parse(c) for c in args.controllers] if args.controllers else None
    scenarios: list[Any] | None = args.scenarios
    file_sc = _file_scenario(args)
    if file_sc is not None:  # the file alone, or beside the scenarios asked for
        scenarios = [*(args.scenarios or ()), file_sc]
    bench = run_benchmark(
        controllers=controllers,
        scenarios=scenarios,
        mode=args.mode,
        episodes=args.episodes,
        seed=args.seed,
        out_dir=args.out,
        include_policies=not args.no_policies,
        course_budget_s=args.course_budget_s,
        max_episode_s=args.max_episode_s,
        bounds=default_bounds(speed=not args.no_speed_bound),
        progress=not args.no_progress,
        workers=args.workers,
        track=args.track,
        realism=args.realism if args.realism is not None else DEFAULT_REALISM,
        realistic_seeds=args.realistic_seeds,
        ray=ray_options(args, str(Path(args.out) / "ray-jobs")),
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(bench.to_json(), indent=1))
    print(comparison_table(bench.results))
    for s in bench.skipped:
        print(f"skipped {s.controller} on {s.scenario}: {s.reason}", file=sys.stderr)
    print(f"wrote {Path(args.out) / 'REPORT.md'} ({bench.wall_time_s / 60:.1f} min)")
    return 0
