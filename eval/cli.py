"""The ``wheelleg eval`` and ``wheelleg benchmark`` subcommands.

``wheelleg eval --controller pid --scenario insitu-table3 [--episodes N] [--seed S] [--json FILE]
[--plot FILE.png] [--rerun FILE.rrd]`` scores one controller on one scenario and prints a table;
``wheelleg benchmark [--controllers ...] [--scenarios ...] [--quick | --full] [--out DIR]`` scores every
controller on every scenario and writes ``DIR/REPORT.md``. An unknown controller or a missing policy file
is reported before anything runs (exit code 2, the message names the allowed values).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from baselines.predictor import ALLOWED_TEXT, check_spec
from wheelleg_env.outputs import output_dir, output_file


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--episodes", type=int, default=None, metavar="N",
                   help="episodes per scenario: seeds of hills / insitu-random (default 20), or the first N of a "
                        "fixed list (course-*, insitu-table3)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="shifts the evaluation seeds (default 0)")
    p.add_argument("--max-episode-s", type=float, default=None, metavar="S",
                   help="cut every episode at S seconds of sim time (smoke tests)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--no-speed-bound", action="store_true",
                   help="leave out the speed-and-stroke bound of course episodes (computed on a cache miss: minutes "
                        "per episode; the built-in courses' are committed)")


def add_parser(subparsers: Any) -> None:
    """Add ``eval`` and ``benchmark`` to the ``wheelleg`` command."""
    from eval.scenarios import SCENARIO_NAMES

    p = subparsers.add_parser(
        "eval",
        help="score one controller on one scenario",
        description=f"Score one controller on one scenario. Controllers: {ALLOWED_TEXT}.",
    )
    p.add_argument("--controller", required=True, metavar="NAME", help=f"one of: {ALLOWED_TEXT}")
    p.add_argument("--scenario", required=True, choices=SCENARIO_NAMES)
    _common(p)
    p.add_argument("--json", type=output_file("--json"), default=None, metavar="FILE", help="write the result as JSON")
    p.add_argument("--plot", type=output_file("--plot"), default=None, metavar="FILE.png", help="write the pitch / roll plot")
    p.add_argument("--rerun", type=output_file("--rerun", (".rrd",)), default=None, metavar="FILE.rrd",
                   help="write an episode as a rerun recording")
    p.add_argument("--rerun-episode", type=int, default=0, metavar="I", help="which episode --rerun writes (default 0)")
    p.add_argument("--allow-pickle", action="store_true",
                   help="allow policy:PATH to load an SB3 .zip (a pickle: it runs code from the file)")
    p.set_defaults(func=run_eval)

    b = subparsers.add_parser(
        "benchmark",
        help="score every controller on every scenario, write a markdown report",
        description="Every controller on every scenario; writes DIR/REPORT.md, a plot per scenario and "
        "DIR/benchmark.json, and prints the comparison table. --quick (default): insitu-table3 for all, the two "
        "paper courses for controllers fast enough; --full: all five scenarios, 20 seeds where seeded.",
    )
    b.add_argument("--controllers", nargs="+", default=None, metavar="NAME",
                   help=f"default: pid nsga2 paper exact and policies/*/model.onnx; each one of: {ALLOWED_TEXT}")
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
    b.add_argument("--course-budget-s", type=float, default=None, metavar="S",
                   help="skip a course for a controller whose estimated predict time exceeds S (quick default 60)")
    b.set_defaults(func=run_benchmark_cli)


def run_eval(args: argparse.Namespace) -> int:
    """``wheelleg eval``: evaluate, print the table, write the requested files."""
    from eval.plots import plot_attitude
    from eval.report import episode_table
    from eval.rerun_log import log_result
    from eval.runner import evaluate
    from eval.speed_bound import default_bounds

    check_spec(args.controller)
    result = evaluate(
        args.controller,
        args.scenario,
        episodes=args.episodes,
        seed=args.seed,
        progress=not args.no_progress,
        max_episode_s=args.max_episode_s,
        controller_params={"allow_pickle": True} if args.allow_pickle else None,
        bounds=default_bounds(speed=not args.no_speed_bound),
    )
    print(f"{result.controller} on {result.scenario.name} ({result.scenario.description}), "
          f"{len(result.episodes)} episode(s), {result.wall_time_s:.1f} s")
    print(episode_table(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result.to_json(), indent=1))
        print(f"wrote {args.json}")
    if args.plot:
        print(f"wrote {plot_attitude([result], args.plot)}")
    if args.rerun:
        print(f"wrote {log_result(result, args.rerun, episode=args.rerun_episode)}")
    return 0


def run_benchmark_cli(args: argparse.Namespace) -> int:
    """``wheelleg benchmark``: run, write the report, print the comparison table."""
    from eval.benchmark import run_benchmark
    from eval.report import comparison_table
    from eval.speed_bound import default_bounds

    for spec in args.controllers or ():
        check_spec(spec)
    bench = run_benchmark(
        controllers=args.controllers,
        scenarios=args.scenarios,
        mode=args.mode,
        episodes=args.episodes,
        seed=args.seed,
        out_dir=args.out,
        include_policies=not args.no_policies,
        course_budget_s=args.course_budget_s,
        max_episode_s=args.max_episode_s,
        bounds=default_bounds(speed=not args.no_speed_bound),
        progress=not args.no_progress,
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(bench.to_json(), indent=1))
    print(comparison_table(bench.results))
    for s in bench.skipped:
        print(f"skipped {s.controller} on {s.scenario}: {s.reason}", file=sys.stderr)
    print(f"wrote {Path(args.out) / 'REPORT.md'} ({bench.wall_time_s / 60:.1f} min)")
    return 0
