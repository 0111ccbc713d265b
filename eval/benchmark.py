"""The benchmark: every controller on every scenario, a markdown report with plots, and one JSON of it all.

Two presets (``--quick`` is the default):

* **quick** - ``insitu-table3`` for every controller, then ``course-paper``, ``course-diagonal`` and
  ``field-suite`` (ten fields) for every controller whose predict time makes a course affordable: the mean
  predict time measured in situ times the scenario's steps must stay under ``course_budget_s`` (default
  :data:`QUICK_COURSE_BUDGET_S`). A course is ~6,200 (paper) or ~7,200 (diagonal) control steps, the field
  suite ~18,500 in all. A controller over budget is listed as skipped, with the estimate, and ``--full`` runs it.
* **full** - all six scenarios with their default episode counts (hills: 20 terrain seeds, insitu-random: 20
  starts, field-suite: 10 fields), no budget.

How long the quick preset took is in the header of docs/benchmark/REPORT.md, with the machine it ran on.

Committed policies (``policies/*/model.onnx``) join the controllers automatically unless ``include_policies``
is off. Output in ``out_dir``: ``REPORT.md``, one PNG per scenario (controllers overlaid), ``benchmark.json``.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal, Sequence

import numpy as np

from wheelleg.learned.predictor import BASELINE_NAMES, ControllerSpec, discover_policies
from wheelleg.eval.intervals import interval_table, win_counts, win_table
from wheelleg.eval.plots import plot_attitude
from wheelleg.eval.report import PAPER_TABLE3_MEAN, comparison_table, scenario_table, table3_comparison
from wheelleg.eval.runner import Bounds, EvalResult, evaluate, expected_steps, versions
from wheelleg.eval.scenarios import SCENARIO_NAMES, Scenario, get_scenario
from wheelleg.eval.track import (DEFAULT_REALISM, DEFAULT_REALISTIC_SEEDS, check_track, realistic_scenario,
                                 track_comparison, track_lines)

Mode = Literal["quick", "full"]

#: Scenarios of each preset, in the order they run (in situ first: it measures the predict time).
PRESET_SCENARIOS: dict[str, tuple[str, ...]] = {
    "quick": ("insitu-table3", "course-paper", "course-diagonal", "field-suite"),
    "full": ("insitu-table3", "insitu-random", "course-paper", "course-diagonal", "hills", "field-suite"),
}
#: Quick preset: most predict time (s) a controller may spend on one course scenario (the field suite's ten
#: fields are ~18,500 control steps: NSGA-II's ~5 ms a step fits, a controller ten times slower does not).
QUICK_COURSE_BUDGET_S = 240.0


@dataclass
class Skipped:
    """A (controller, scenario) pair the preset left out, and why."""

    controller: str
    scenario: str
    reason: str


@dataclass
class BenchmarkResult:
    """All results of a benchmark run, the pairs it skipped, and how it was asked for."""

    results: list[EvalResult]
    skipped: list[Skipped]
    config: dict[str, Any]
    wall_time_s: float
    created_utc: str = field(default_factory=lambda: datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"))

    def by_scenario(self) -> dict[str, list[EvalResult]]:
        out: dict[str, list[EvalResult]] = {}
        for r in self.results:
            out.setdefault(r.scenario.name, []).append(r)
        return out

    def to_json(self) -> dict[str, Any]:
        return {
            "schema": "wheelleg-benchmark/1",
            "created_utc": self.created_utc,
            "config": self.config,
            "versions": versions(),
            "wall_time_s": self.wall_time_s,
            "skipped": [vars(s) for s in self.skipped],
            "results": [r.to_json() for r in self.results],
            "win_counts": {name: win_counts(group, group[0].interval_metrics) for name, group in self.by_scenario().items()
                           if group[0].seeded},
            "tracks": track_comparison(self.results),
        }


def default_controllers(include_policies: bool = True) -> list[str]:
    """The baselines (:data:`~wheelleg.learned.predictor.BASELINE_NAMES`) and, unless told not to, the committed
    policies by name (``policy:NAME``, shipped with the package)."""
    return list(BASELINE_NAMES) + (discover_policies() if include_policies else [])


def _mean_step_time_s(result: EvalResult) -> float:
    times = np.concatenate([e.trace.step_time_s for e in result.episodes])
    times = times[np.isfinite(times)]
    return float(times.mean()) if times.size else 0.0


def run_benchmark(
    controllers: Sequence[ControllerSpec] | None = None,
    scenarios: Sequence[str | Scenario] | None = None,
    mode: Mode = "quick",
    episodes: int | None = None,
    seed: int = 0,
    out_dir: Path | str = "runs/benchmark",
    *,
    include_policies: bool = True,
    course_budget_s: float | None = None,
    max_episode_s: float | None = None,
    bounds: Bounds | None = None,
    progress: bool = True,
    workers: int = 1,
    track: str = "both",
    realism: Any = DEFAULT_REALISM,
    realistic_seeds: int = DEFAULT_REALISTIC_SEEDS,
    ray: Any = None,
) -> BenchmarkResult:
    """Run the benchmark and write ``REPORT.md``, the plots and ``benchmark.json`` into ``out_dir``.

    ``controllers`` default to :func:`default_controllers`; ``scenarios`` (names, or :class:`Scenario` objects
    such as :func:`wheelleg.eval.scenarios.file_scenario`'s) to the preset's (:data:`PRESET_SCENARIOS`).
    ``course_budget_s`` applies to course scenarios (default: :data:`QUICK_COURSE_BUDGET_S` in quick mode, none
    in full mode).
    ``max_episode_s`` shortens every episode (smoke tests).
    ``workers`` > 1 runs the course scenarios' (scenario, controller) pairs in that many processes (spawned, each
    with the same bounds; in situ runs first, in this process, as it measures the predict time the quick preset's
    budget reads). The results are the same as with one (each pair is its own deterministic run); the step times
    in the report are then measured with that many runs sharing the machine.
    ``track``: ``"ideal"`` (the scenarios as they are), ``"realistic"`` (each on the robot as built: under
    ``realism``, ``realistic_seeds`` episodes each, a robot drawn per episode; :mod:`wheelleg.eval.track`) or
    ``"both"`` (the default: the ideal ones, then the realistic ones, and the report sets them side by side). A
    controller the course budget leaves out of an ideal scenario is left out of its realistic counterpart too.
    ``ray``: a :class:`wheelleg.eval.executor.RayOptions`: the course pairs run as Ray tasks instead (one per pair,
    one per episode of a scenario with several), the same results.
    """
    _check_workers_and_mode(workers, mode)
    check_track(track, realistic_seeds)
    specs = _controller_specs(controllers, include_policies)  # checked once, here
    ideal = _build_scenarios(scenarios, mode, episodes, seed, max_episode_s)
    realistic = [realistic_scenario(sc, realism, realistic_seeds, first=seed) for sc in ideal] \
        if track != "ideal" else []
    # the budget of a realistic scenario is its ideal counterpart's: a controller runs both or neither
    budget_steps = {r.name: expected_steps(sc) for sc, r in zip(ideal, realistic)}
    built = (ideal if track != "realistic" else []) + realistic
    built.sort(key=lambda sc: sc.kind != "insitu")  # in situ first (stable): it measures predict time
    names = [sc.name for sc in built]
    budget_s = course_budget_s if course_budget_s is not None else (QUICK_COURSE_BUDGET_S if mode == "quick" else None)
    if bounds is None:
        from wheelleg.eval.course_bounds import default_bounds

        bounds = default_bounds()
    if workers > 1 or ray is not None:
        _check_picklable(bounds, built)
    if ray is not None:  # the address and the storage path, before anything runs
        from wheelleg.eval.executor import prepare_ray

        prepare_ray(ray)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    pool = workers if ray is None else max(workers, 2)  # with Ray, the course pairs are set aside as for workers
    results, skipped, pooled = _run_here(specs, built, seed, budget_s, bounds, progress, pool, budget_steps)
    results += _run_pooled(pooled, workers, progress, ray)
    bench = BenchmarkResult(
        results=results,
        skipped=skipped,
        config={
            "controllers": [s.label for s in specs],
            "scenarios": names,
            "mode": mode,
            "episodes": episodes,
            "seed": seed,
            "course_budget_s": budget_s,
            "max_episode_s": max_episode_s,
            "workers": workers,
            "track": track,
            "realism": None if track == "ideal" else str(realism),
            "realistic_seeds": None if track == "ideal" else realistic_seeds,
        },
        wall_time_s=time.perf_counter() - t0,
    )
    write_report(bench, out)
    (out / "benchmark.json").write_text(json.dumps(bench.to_json(), indent=1))
    return bench


def _check_workers_and_mode(workers: int, mode: Mode) -> None:
    """Raise ValueError unless ``workers`` is an integer >= 1 and ``mode`` a preset."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1 (processes for the course runs); got {workers!r}")
    if mode not in PRESET_SCENARIOS:
        raise ValueError(f"mode must be one of {list(PRESET_SCENARIOS)}; got {mode!r}")


def _controller_specs(controllers: Sequence[ControllerSpec] | None, include_policies: bool) -> list[ControllerSpec]:
    """``controllers`` (default: :func:`default_controllers`) as checked specs; ValueError if there are none."""
    specs = [ControllerSpec.of(c) for c in (controllers if controllers is not None
                                            else default_controllers(include_policies))]
    if not specs:
        raise ValueError("no controllers to benchmark")
    return specs


def _build_scenarios(scenarios: Sequence[str | Scenario] | None, mode: Mode, episodes: int | None, seed: int,
                     max_episode_s: float | None) -> list[Scenario]:
    """``scenarios`` (default: the preset's) checked and built, the in situ ones first (it measures the predict time
    the budget reads), the others in their order."""
    chosen: list[str | Scenario] = list(scenarios) if scenarios is not None else list(PRESET_SCENARIOS[mode])
    for n in chosen:
        if not isinstance(n, Scenario) and n not in SCENARIO_NAMES:
            raise ValueError(f"unknown scenario {n!r}; allowed: {', '.join(SCENARIO_NAMES)}, or a Scenario")
    built = [n if isinstance(n, Scenario) else get_scenario(n, episodes, seed, max_episode_s) for n in chosen]
    built.sort(key=lambda sc: sc.kind != "insitu")  # in situ first (stable): it measures predict time
    return built


def _run_here(
    specs: Sequence[ControllerSpec],
    built: Sequence[Scenario],
    seed: int,
    budget_s: float | None,
    bounds: Bounds,
    progress: bool,
    workers: int,
    budget_steps: dict[str, int] | None = None,
) -> tuple[list[EvalResult], list[Skipped], list[tuple[ControllerSpec, Scenario, int, str, Bounds]]]:
    """Every (scenario, controller) pair in order: skipped where a course's estimated predict time (the mean step
    time measured in situ times the course's steps) is over ``budget_s``, set aside for the workers where it is a
    course and ``workers`` > 1, else evaluated in this process. Returns the results, the skipped pairs and the
    course runs set aside. ``budget_steps``: the steps a scenario's budget reads where not its own (a realistic
    scenario's: its ideal counterpart's)."""
    results: list[EvalResult] = []
    skipped: list[Skipped] = []
    step_time_s: dict[str, float] = {}
    pooled: list[tuple[ControllerSpec, Scenario, int, str, Bounds]] = []  # course runs for the workers
    for sc in built:
        scen_name = sc.name
        steps = (budget_steps or {}).get(scen_name) or expected_steps(sc) \
            if (budget_s is not None and sc.kind == "course") else 0
        for spec in specs:
            label = spec.label
            if steps and label in step_time_s and step_time_s[label] * steps > budget_s:
                skipped.append(_over_budget(label, scen_name, step_time_s[label] * steps, steps, budget_s))
                continue
            if workers > 1 and sc.kind == "course":
                pooled.append((spec, sc, seed, label, bounds))
                continue
            res = evaluate(spec, sc, seed=seed, progress=progress, name=label, bounds=bounds)
            results.append(res)
            if sc.kind == "insitu":
                step_time_s.setdefault(label, _mean_step_time_s(res))
            if progress:
                print(f"{label} on {scen_name}: {res.wall_time_s:.1f} s", file=sys.stderr)
    return results, skipped, pooled


def _over_budget(label: str, scen_name: str, est: float, steps: int, budget_s: float) -> Skipped:
    """The skip of a pair whose estimated predict time ``est`` (s) over ``steps`` steps is over ``budget_s``."""
    return Skipped(label, scen_name, f"estimated {est:.0f} s of predict time over {steps} steps "
                   f"> budget {budget_s:.0f} s (run with --full)")


def _evaluate_job(job: tuple[ControllerSpec, Scenario, int, str, Bounds]) -> EvalResult:
    """One (controller, scenario) run in a worker process of :func:`run_benchmark`."""
    spec, sc, seed, label, bounds = job
    return evaluate(spec, sc, seed=seed, progress=False, name=label, bounds=bounds)


def _run_pooled(jobs: list[tuple[ControllerSpec, Scenario, int, str, Bounds]], workers: int,
                progress: bool, ray: Any = None) -> list[EvalResult]:
    """``jobs`` in ``workers`` spawned processes, or as Ray tasks (``ray``, :mod:`wheelleg.eval.executor`: one per
    episode where a scenario has several, joined again here); the results in the jobs' order (the report's
    order)."""
    if not jobs:
        return []
    from dataclasses import replace

    from wheelleg.eval.executor import Job, run_jobs

    if ray is None:
        def line(i: int, res: EvalResult) -> None:
            if progress:
                print(f"{jobs[i][3]} on {jobs[i][1].name}: {res.wall_time_s:.1f} s", file=sys.stderr)

        tasks = [Job(f"{i}", _evaluate_job, (job,)) for i, job in enumerate(jobs)]
        return run_jobs(tasks, workers=workers, on_done=line)
    parts: list[tuple[int, Job]] = []  # (index of the pair, one task)
    for i, job in enumerate(jobs):
        sc, split = job[1], len(job[1].episodes) > 1
        for k, ep in enumerate(sc.episodes if split else sc.episodes[:1]):
            part = (job[0], replace(sc, episodes=(ep,)), *job[2:]) if split else job
            parts.append((i, Job(f"benchmark/{i:03d}-{job[3]}@{sc.name}-{k:03d}", _evaluate_job, (part,),
                                 label=f"{job[3]} on {sc.name}" + (f", {ep.name}" if split else ""))))
    done = run_jobs([task for _, task in parts], ray=ray, progress=progress)
    return [_joined(job, [r for (j, _), r in zip(parts, done) if j == i]) for i, job in enumerate(jobs)]


def _joined(job: tuple[ControllerSpec, Scenario, int, str, Bounds], parts: list[EvalResult]) -> EvalResult:
    """One pair's result from its episodes' results (``--ray``: one task each), as one run of them all gives."""
    from dataclasses import replace

    from wheelleg.eval.metrics import summarize

    if len(job[1].episodes) <= 1:
        return parts[0]
    episodes = [e for p in parts for e in p.episodes]
    return replace(parts[0], scenario=job[1], episodes=episodes,
                   summary=summarize([e.metrics for e in episodes], [e.trace.step_time_s for e in episodes]),
                   wall_time_s=sum(p.wall_time_s for p in parts))


def _check_picklable(bounds: Bounds, scenarios: Sequence[Scenario]) -> None:
    """``workers`` > 1 sends the bounds and scenarios to other processes: say which one cannot go."""
    import pickle

    for what, obj in [("bounds", bounds), *((f"scenario {sc.name!r}", sc) for sc in scenarios)]:
        try:
            pickle.dumps(obj)
        except Exception as e:  # noqa: BLE001 - any pickling failure means the same to the user
            raise ValueError(f"workers > 1 needs {what} that can be sent to another process (pickled); it cannot "
                             f"({type(e).__name__}: {e}). Use workers=1, or module-level functions in it") from e


def speed_bound_lines(group: Sequence[EvalResult]) -> list[str]:
    """The speed-and-stroke bound of a course scenario's episodes (the same for every controller), in words."""
    out: list[str] = []
    for ep in group[0].episodes:
        b = getattr(ep, "speed_bound", None)
        if b is None:
            continue
        s = b.summary
        if not s.get("feasible"):
            out.append(f"- {ep.spec.name}: speed-and-stroke bound: {s.get('message')}")
            continue
        out.append(
            f"- {ep.spec.name}: speed-and-stroke bound (`wheelleg.bounds.speed_stroke`, every cylinder trajectory within "
            f"the speed limit and the stroke, four wheels down, the terrain known): max |pitch| >= "
            f"{s['max_abs_pitch_deg']:.2f} deg, max |roll| >= {s['max_abs_roll_deg']:.3f} deg (each axis alone); one "
            f"trajectory reaches {s['plan_max_abs_pitch_deg']:.2f} / {s['plan_max_abs_roll_deg']:.3f} deg (RMS "
            f"{s['rms_pitch_deg']:.3f} / {s['rms_roll_deg']:.3f}), and replayed open-loop in MuJoCo "
            f"{s.get('replay_max_abs_pitch_deg', float('nan')):.2f} / {s.get('replay_max_abs_roll_deg', float('nan')):.3f} deg "
            f"({'within' if s.get('achieved') else 'not within'} 0.3 deg of the plan); model error "
            f"{s['model_error_deg']:.3f} deg; {s['message']}."
        )
        out += frontier_lines(group, ep.spec.name, b.key)
    return out + [""] if out else []


def frontier_lines(group: Sequence[EvalResult], episode: str, key: str) -> list[str]:
    """Where the axes compete, each controller against the Pareto frontier of what one trajectory reaches (the
    frontier committed or cached for the run, ``wheelleg speed-bound --frontier``), in words; none without one."""
    from wheelleg.eval.course_bounds import frontier_gap_deg, frontier_points, load_frontier

    ok, _, _ = frontier_points(load_frontier(key) or [])
    if not ok:
        return []
    pts = ", ".join(f"{r['plan_max_abs_pitch_deg']:.2f} / {r['plan_max_abs_roll_deg']:.2f}" for r in ok)
    gaps = []
    for res in group:
        m = next((e.metrics for e in res.episodes if e.spec.name == episode), None)
        if m is None:
            continue
        g = frontier_gap_deg(ok, m["max_abs_pitch_deg"], m["max_abs_roll_deg"])
        gaps.append(f"{res.controller} {'outside the points computed' if g is None else f'{g:+.2f}'}")
    return [f"  - {episode}: the frontier of (max |pitch|, max |roll|) one trajectory reaches, {len(ok)} points "
            f"(`wheelleg speed-bound --frontier`): {pts} deg. How far each controller lies beyond it (deg, along "
            f"pitch = roll; <= 0: on it): {'; '.join(gaps)}."]


def write_report(bench: BenchmarkResult, out_dir: Path | str) -> Path:
    """``out_dir/REPORT.md`` (tables, plots, the paper's numbers) and one PNG per scenario; returns the path."""
    out = Path(out_dir)
    lines = [
        "# wheelleg benchmark",
        "",
        f"{bench.created_utc}; preset `{bench.config['mode']}`; seed {bench.config['seed']}; "
        f"{bench.wall_time_s / 60:.1f} min wall time"
        + (f" in {bench.config['workers']} processes (the step times measured with that many runs sharing the "
           "machine)" if bench.config.get("workers", 1) > 1 else "")
        + ". Versions: "
        + ", ".join(f"{k} {v}" for k, v in versions().items() if k != "platform")
        + ".",
        "",
        "Errors are shown with the bounds in brackets: on a course, the smallest |pitch| / |roll| the cylinder "
        "stroke allows on the ground under the wheels (`wheelleg.bounds.stroke.min_tilt_rad`), then the smallest max / RMS "
        "over the whole run that any cylinder trajectory within the 30 mm/s speed limit and the stroke allows "
        "(`wheelleg.bounds.speed_stroke`, shaded blue in the plots); in situ, the shortest "
        "leveling time the 30 mm/s speed limit allows (`wheelleg.bounds.stroke.insitu_min_time_s`). Summaries over "
        "episodes: max of maxima, mean of RMS values, times and counts, step-time percentiles over all steps "
        "(see `eval/metrics.py`).",
        "",
    ]
    for scen_name, group in bench.by_scenario().items():
        sc = group[0].scenario
        lines += [f"## {scen_name}", "", f"{sc.description}; {len(sc.episodes)} episode(s).", ""]
        lines += [scenario_table(group), ""]
        lines += speed_bound_lines(group)
        if scen_name == "course-paper":
            lines += [
                "The paper (Fig. 15, not in our copy) reports NSGA-II's largest errors on its course as 1.08 deg "
                "pitch and 1.19 deg roll; its arc bump enters at ~29 deg, beyond the 20 deg leveling range, so "
                "compare each controller with the bound beside it rather than with the paper's figure alone.",
                "",
            ]
        if scen_name == "insitu-table3":
            p = PAPER_TABLE3_MEAN
            lines += [
                f"The paper's prototype (Table 3): mean leveling time {p['time_s']} s, mean error after leveling "
                f"{p['final_abs_pitch_deg']} deg pitch, about {p['final_abs_roll_deg']} deg roll. Per trial:",
                "",
                table3_comparison(group),
                "",
            ]
        if group[0].seeded:
            lines += [
                "Over the seeds: mean and 95% bootstrap interval per metric, then per-seed wins between each pair "
                "of controllers (lower is better; `eval/intervals.py`).",
                "",
                interval_table(group, group[0].interval_metrics),
                "",
                win_table(group, group[0].interval_metrics),
                "",
            ]
        png = out / f"{scen_name}.png"
        plot_attitude(group, png)
        lines += [f"![{scen_name}: pitch and roll]({png.name})", ""]
    lines += track_lines(track_comparison(bench.results))
    if bench.skipped:
        lines += ["## Skipped", ""] + [f"- {s.controller} on {s.scenario}: {s.reason}" for s in bench.skipped] + [""]
    if bench.results:
        lines += ["## All results", "", comparison_table(bench.results), ""]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines))
    return path

