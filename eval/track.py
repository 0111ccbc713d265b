"""The realistic track: the benchmark's scenarios again on the robot as built, at fixed evaluation seeds, scored
with intervals, and set beside the ideal track.

The ideal track runs each scenario as it is (perfect cylinders and sensors, rigid ground). The realistic track
runs the same scenario under a realism preset (default ``prototype``, :mod:`wheelleg_env.realism`): each episode
resets with a seed of its own, and that seed draws the episode's robot (the preset's ranges: sensor bias, noise
and drift, the cylinders' dead time, lag, backlash, deadband and droop, the soil, mass and centre of mass). So a
realistic scenario is a seeded one: its episodes are a sample of robots, and its figures are means over seeds
with 95 % bootstrap intervals (:mod:`wheelleg.eval.intervals`) and per-seed wins.

Episodes of a realistic scenario (:func:`realistic_scenario`), at least :data:`DEFAULT_REALISTIC_SEEDS` each:

* ``insitu-table3``: the five Table 3 starts, each at every seed (``table3-k/sN``);
* ``insitu-random``: that many random starts;
* ``course-paper``, ``course-diagonal``: the course once per seed;
* ``hills``, ``field-suite``: the scenario's fields (terrain seeds) with the robot's seeds cycled over them, each
  field as often as the others and at least that many episodes in all (the field suite: its twelve fields twice).

The seeds start at :data:`REALISTIC_SEED_BASE`: disjoint from training's (below ``TRAIN_SEEDS_BELOW``), from the
ideal evaluation's start seeds, and from the prototype fit's (``wheelleg.eval.prototype_fit.FIT_SEED_BASE``).

Metrics (:data:`TRACK_METRICS`): in situ, the final error (mean attitude over the last second, pitch and roll),
the time to within 1 deg (for good) and the success rate (within 1 deg by 3 s); on courses, max and RMS pitch
and roll, and the episodes that tipped over or struck the body. :func:`track_comparison` sets every controller's
ideal and realistic figures side by side with the degradation, and says where the ranking changes.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Sequence

from wheelleg.eval.intervals import HIGHER_IS_BETTER, bootstrap_interval, fmt_interval
from wheelleg.eval.scenarios import TABLE3_CASES, EpisodeSpec, Scenario

#: First reset seed of the realistic track's episodes.
REALISTIC_SEED_BASE = 3000
#: Episodes per realistic scenario (the in-situ Table 3 scenario: seeds per start).
DEFAULT_REALISTIC_SEEDS = 20
#: The preset the benchmark's realistic track runs under by default.
DEFAULT_REALISM = "prototype"
#: The tracks ``wheelleg benchmark --track`` takes.
TRACKS: tuple[str, ...] = ("both", "ideal", "realistic")
#: The figures of each kind of scenario that the track compares (all: lower is better, but the success rate).
TRACK_METRICS: dict[str, tuple[str, ...]] = {
    "insitu": ("final_window_abs_pitch_deg", "final_window_abs_roll_deg", "settle_time_1deg_s", "leveled_by_3s"),
    "course": ("max_abs_pitch_deg", "max_abs_roll_deg", "rms_pitch_deg", "rms_roll_deg"),
}
#: Their labels in the report.
LABELS: dict[str, str] = {
    "final_window_abs_pitch_deg": "final |pitch|, deg (last 1 s)",
    "final_window_abs_roll_deg": "final |roll|, deg (last 1 s)",
    "settle_time_1deg_s": "time to within 1 deg, s",
    "leveled_by_3s": "success (within 1 deg by 3 s)",
    "max_abs_pitch_deg": "max pitch, deg",
    "max_abs_roll_deg": "max roll, deg",
    "rms_pitch_deg": "RMS pitch, deg",
    "rms_roll_deg": "RMS roll, deg",
}
#: The separator between a scenario's name and its preset in a realistic scenario's name.
SEP = "@"


def track_of(scenario: Scenario) -> str:
    """``"realistic"`` for a scenario that runs under a realism preset other than the ideal one, else ``"ideal"``."""
    realism = scenario.env_kwargs.get("realism")
    return "ideal" if realism in (None, "ideal") else "realistic"


def base_name(name: str) -> str:
    """The ideal scenario a realistic scenario's name stands on (``course-paper@prototype`` -> ``course-paper``)."""
    return name.split(SEP, 1)[0]


def check_track(track: str, seeds: int) -> None:
    """Raise ValueError unless ``track`` is one of :data:`TRACKS` and ``seeds`` an integer >= 1."""
    if track not in TRACKS:
        raise ValueError(f"track must be one of {', '.join(TRACKS)}; got {track!r}")
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"realistic seeds must be an integer >= 1 (episodes per realistic scenario); got {seeds!r}")


def realism_label(realism: Any) -> str:
    """A preset's name for the scenario's name (a file's stem, a Realism's name), checked by resolving it."""
    from wheelleg_env.realism import resolve

    return resolve(realism).name


def realistic_scenario(scenario: Scenario, realism: Any = DEFAULT_REALISM,
                       seeds: int = DEFAULT_REALISTIC_SEEDS, first: int = 0) -> Scenario:
    """``scenario`` on the robot as built: under ``realism`` (a preset name, a preset file or a Realism), each
    episode with a seed of its own from :data:`REALISTIC_SEED_BASE` + ``first`` (see the module's docstring for
    the episodes of each scenario; ``first`` shifts them, so that runs made apart add seeds, not repeat them).
    Named ``<scenario>@<preset>``."""
    check_track("realistic", seeds)
    if isinstance(first, bool) or not isinstance(first, int) or first < 0:
        raise ValueError(f"the first realistic seed must be an integer >= 0; got {first!r}")
    label = realism_label(realism)
    base = REALISTIC_SEED_BASE + first
    seed_list = [base + k for k in range(seeds)]
    if scenario.name == "insitu-table3":
        cases = [e.reset_options["case"] for e in scenario.episodes] or list(TABLE3_CASES)
        eps = tuple(EpisodeSpec(f"{case}/s{s}", reset_seed=s * 8 + i, reset_options={"case": case})
                    for i, case in enumerate(cases) for s in seed_list)
        what = f"the {len(cases)} Table 3 starts x {seeds} seeds"
    elif len(scenario.episodes) == 1 or scenario.kind == "insitu":
        template = scenario.episodes[0]
        # a random in-situ start is drawn from the reset seed: each seed its own start and its own robot
        eps = tuple(EpisodeSpec(f"{template.name}/s{s}" if len(scenario.episodes) == 1 else f"seed-{s}",
                                reset_seed=s, env_kwargs=dict(template.env_kwargs),
                                reset_options=None if template.reset_options is None else dict(template.reset_options))
                    for s in seed_list)
        what = f"{seeds} seeds"
    else:
        n = -(-seeds // len(scenario.episodes)) * len(scenario.episodes)  # each field as often as the others
        fields = list(scenario.episodes)
        eps = tuple(EpisodeSpec(f"{fields[k % len(fields)].name}/s{base + k}",
                                reset_seed=base + k, env_kwargs=dict(fields[k % len(fields)].env_kwargs),
                                reset_options=None if fields[k % len(fields)].reset_options is None
                                else dict(fields[k % len(fields)].reset_options))
                    for k in range(n))
        what = f"its {len(fields)} fields, {n} episodes, a robot drawn per episode"
    return replace(scenario, name=f"{scenario.name}{SEP}{label}", episodes=eps,
                   env_kwargs={**scenario.env_kwargs, "realism": realism},
                   description=f"{scenario.description}; the robot as built ({label}), {what}")


# --------------------------------------------------------------------------------------------------
# the comparison of the two tracks
# --------------------------------------------------------------------------------------------------
def _values(result: Any, metric: str) -> list[float]:
    out = []
    for e in result.episodes:
        v = e.metrics.get(metric)
        if v is not None:
            out.append(float(v))
    return out


def _figure(result: Any, metric: str) -> dict[str, Any]:
    """A result's figure for ``metric``: its mean over episodes with a 95 % bootstrap interval."""
    return bootstrap_interval(_values(result, metric))


def _counts(result: Any) -> dict[str, int]:
    eps = result.episodes
    return {"episodes": len(eps),
            "tip_over": sum(bool(e.metrics.get("tip_over")) for e in eps),
            "body_strike": sum(bool(e.metrics.get("body_strike")) for e in eps),
            "never_leveled": sum(e.metrics.get("settle_time_1deg_s") is None for e in eps)
            if result.scenario.kind == "insitu" else 0}


def _ranking(rows: dict[str, dict[str, dict[str, Any]]], metric: str, track: str) -> list[str]:
    """Controllers in order of their mean on ``metric`` (best first; those without a value last)."""
    sign = -1.0 if metric in HIGHER_IS_BETTER else 1.0
    have = [(sign * r[track][metric]["mean"], c) for c, r in rows.items()
            if track in r and r[track][metric]["mean"] is not None]
    return [c for _, c in sorted(have)]


def _flips(rows: dict[str, dict[str, Any]], metric: str, ideal: list[str], real: list[str]) -> list[dict[str, Any]]:
    """The pairs of controllers whose order on ``metric`` differs between the tracks: ``{"better_ideal",
    "better_realistic", "separated"}``, ``separated`` when their realistic intervals do not overlap (the flip is
    then more than the seeds' scatter)."""
    out = []
    for i, a in enumerate(ideal):
        for b in ideal[i + 1:]:
            if a in real and b in real and real.index(b) < real.index(a):
                ra, rb = rows[a]["realistic"][metric], rows[b]["realistic"][metric]
                sep = (rb["high"] < ra["low"]) if metric not in HIGHER_IS_BETTER else (rb["low"] > ra["high"])
                out.append({"better_ideal": a, "better_realistic": b, "separated": bool(sep)})
    return out


def track_comparison(results: Sequence[Any]) -> dict[str, Any]:
    """Per ideal scenario with a realistic counterpart: each controller's figures on both tracks (mean and 95 %
    interval), the degradation (realistic mean minus ideal mean), the counts of failures, and per metric both
    rankings with the controllers whose rank changed. JSON-ready."""
    by: dict[str, dict[str, dict[str, Any]]] = {}
    for r in results:
        by.setdefault(base_name(r.scenario.name), {}).setdefault(r.controller, {})[track_of(r.scenario)] = r
    out: dict[str, Any] = {}
    for scen, ctrls in by.items():
        if not any("realistic" in t for t in ctrls.values()):
            continue
        kind = next(iter(next(iter(ctrls.values())).values())).scenario.kind
        metrics = TRACK_METRICS[kind]
        rows: dict[str, dict[str, Any]] = {}
        realistic_name = None
        for c, tracks in ctrls.items():
            row: dict[str, Any] = {}
            for t, r in tracks.items():
                row[t] = {m: _figure(r, m) for m in metrics}
                row[f"{t}_counts"] = _counts(r)
                if t == "realistic":
                    realistic_name = r.scenario.name
            if "ideal" in row and "realistic" in row:
                row["degradation"] = {m: (None if row["ideal"][m]["mean"] is None or row["realistic"][m]["mean"] is None
                                          else row["realistic"][m]["mean"] - row["ideal"][m]["mean"]) for m in metrics}
            rows[c] = row
        rankings = {}
        for m in metrics:
            ideal, real = _ranking(rows, m, "ideal"), _ranking(rows, m, "realistic")
            rankings[m] = {"ideal": ideal, "realistic": real, "flips": _flips(rows, m, ideal, real)}
        out[scen] = {"kind": kind, "realistic_scenario": realistic_name, "metrics": list(metrics),
                     "controllers": rows, "rankings": rankings}
    return out


def _cell(iv: dict[str, Any] | None, metric: str) -> str:
    if iv is None:
        return "-"
    if metric in HIGHER_IS_BETTER and iv.get("mean") is not None:
        return fmt_interval({k: (v * 100 if isinstance(v, float) else v) for k, v in iv.items()}, 3) + " %"
    return fmt_interval(iv)


def track_lines(comparison: dict[str, Any]) -> list[str]:
    """The report's section: per scenario, a table of ideal | realistic (95 % interval) | change per controller
    and metric, the failures, and the ranking changes in words."""
    if not comparison:
        return []
    lines = ["## The robot as built: ideal and realistic tracks side by side", "",
             "Each scenario again under the realism preset, a robot drawn per episode (fixed evaluation seeds); "
             "mean over episodes with 95 % bootstrap intervals; change = realistic mean - ideal mean "
             "(`eval/track.py`). The ideal courses are one episode each, so their figure is a single value; the "
             "ideal in-situ figures are over the five starts. The time to within 1 deg is the mean over the "
             "episodes that got there (the failures column counts the others).", ""]
    for scen, comp in comparison.items():
        metrics = comp["metrics"]
        lines += [f"### {scen} -> {comp['realistic_scenario']}", ""]
        head = ["controller"] + [f"{LABELS[m]}: ideal / realistic (change)" for m in metrics] + ["failures (realistic)"]
        lines += ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
        for c, row in comp["controllers"].items():
            cells = [c]
            for m in metrics:
                ideal = row.get("ideal", {}).get(m)
                real = row.get("realistic", {}).get(m)
                d = row.get("degradation", {}).get(m)
                scale = 100.0 if m in HIGHER_IS_BETTER else 1.0
                change = "" if d is None else f" ({d * scale:+.3g}{' pp' if m in HIGHER_IS_BETTER else ''})"
                cells.append(f"{_cell(ideal, m)} / {_cell(real, m)}{change}")
            k = row.get("realistic_counts")
            cells.append("-" if k is None else f"{k['tip_over']} tip-over, {k['body_strike']} body strike"
                         + (f", {k['never_leveled']} never within 1 deg" if comp["kind"] == "insitu" else "")
                         + f" of {k['episodes']}")
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        flips = {m: r["flips"] for m, r in comp["rankings"].items() if r["flips"]}
        if not flips:
            lines += ["The order of the controllers is the same on both tracks for every metric.", ""]
        for m, pairs in flips.items():
            sep = [p for p in pairs if p["separated"]]
            text = "; ".join(f"{p['better_realistic']} ahead of {p['better_ideal']}" for p in sep) or "none"
            lines.append(f"- {LABELS[m]}: {len(pairs)} pair(s) change order, {len(sep)} with the realistic intervals "
                         f"apart ({text}); realistic order {', '.join(comp['rankings'][m]['realistic'])}")
        lines.append("")
    return lines


# --------------------------------------------------------------------------------------------------
# the comparison from result files: `wheelleg tracks`
# --------------------------------------------------------------------------------------------------
class _Named:
    """A JSON record read as the objects the comparison takes (``.name``, ``.kind``, ``.env_kwargs``, ...)."""

    def __init__(self, **kw: Any) -> None:
        self.__dict__.update(kw)


def results_from_json(data: dict[str, Any], where: str = "results") -> list[Any]:
    """The results of a benchmark or eval JSON (``wheelleg benchmark --json``, ``wheelleg eval --json``) as the
    objects :func:`track_comparison` reads: controller, scenario (name, kind, env arguments), episodes with their
    metrics. ValueError names the file and what it lacks."""
    rows = data.get("results") if isinstance(data, dict) and "results" in data else [data]
    out = []
    for i, r in enumerate(rows):
        try:
            info = r["scenario_info"]
            sc = _Named(name=r["scenario"], kind=info["kind"], env_kwargs=info.get("env_kwargs") or {})
            eps = [_Named(spec=_Named(name=e["name"]), metrics=e) for e in r["episodes"]]
            out.append(_Named(controller=r["controller"], scenario=sc, episodes=eps))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"{where}: result {i} is not a wheelleg result (no {exc}); give the JSON of "
                             "`wheelleg benchmark --json` or `wheelleg eval --json`") from None
    return out


def load_results(paths: Sequence[Any]) -> tuple[list[Any], list[dict[str, Any]]]:
    """Every result of the files, in order, and the raw JSON records. A (scenario, controller) pair in two files
    joins into one when their episodes differ (runs of other seeds, ``benchmark --seed``); an episode given twice is
    an error, never silently dropped."""
    import json
    from pathlib import Path

    seen: dict[tuple[str, str], str] = {}
    views, raw = [], []
    for p in paths:
        path = Path(p)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: not found") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
        rows = data.get("results") if isinstance(data, dict) and "results" in data else [data]
        for view, rec in zip(results_from_json(data, str(path)), rows):
            key = (view.scenario.name, view.controller)
            if key in seen:
                i = next(j for j, v in enumerate(views) if (v.scenario.name, v.controller) == key)
                twice = sorted({e.spec.name for e in views[i].episodes} & {e.spec.name for e in view.episodes})
                if twice:
                    raise ValueError(f"{path}: {view.controller} on {view.scenario.name}: episode(s) "
                                     f"{', '.join(twice[:3])} also in {seen[key]}; give each episode once")
                views[i].episodes = views[i].episodes + view.episodes
                from wheelleg.eval.metrics import summarize

                episodes = raw[i]["episodes"] + rec["episodes"]
                # the summary again over every episode (the step times' percentiles pooled per run are left out)
                raw[i] = {**{k: v for k, v in raw[i].items() if k != "intervals"}, "episodes": episodes,
                          "summary": summarize(episodes), "joined_from": [seen[key], str(path)]}
                continue
            seen[key] = str(path)
            views.append(view)
            raw.append(rec)
    return views, raw


def run_tracks(args: Any) -> int:
    """``wheelleg tracks FILE... [--out FILE] [--report FILE]``: the two tracks side by side from result files."""
    import json
    from pathlib import Path

    views, raw = load_results(args.files)
    comparison = track_comparison(views)
    if not comparison:
        raise ValueError("no scenario has both an ideal and a realistic result in these files (a realistic one is "
                         "named SCENARIO@PRESET: `wheelleg benchmark --track realistic`)")
    text = "\n".join(track_lines(comparison))
    if args.report is not None:
        body = "\n".join(line[1:] if line.startswith("### ") else line for line in text.split("\n")[1:])
        sources = ", ".join(f"`{Path(f).name}`" for f in args.files)
        Path(args.report).write_text(f"# The robot as built: the realistic track\n\nFrom {sources} "
                                     f"(`wheelleg tracks`).\n{body}\n")
    if args.out is not None:
        realistic = [r for r, v in zip(raw, views) if track_of(v.scenario) == "realistic"]
        # the files by name (a result file carries no path of the machine that made it); one result a line
        doc = {"schema": "wheelleg-tracks/1", "sources": [Path(f).name for f in args.files], "tracks": comparison}
        head = json.dumps(doc, indent=1)[:-2]
        rows = ",\n".join(json.dumps(r, separators=(",", ":")) for r in realistic)
        Path(args.out).write_text(f'{head},\n "results": [\n{rows}\n ]\n}}\n')
    print(text)
    return 0


def add_parser(subparsers: Any) -> None:
    from pathlib import Path

    p = subparsers.add_parser(
        "tracks", help="the ideal and the realistic track side by side, from result files",
        description="Read benchmark or eval result files (--json of `wheelleg benchmark` or `wheelleg eval`), pair "
        "each realistic scenario (SCENARIO@PRESET) with its ideal one, and print per controller both tracks' "
        "figures with 95 % intervals, the change, the failures and where the order of the controllers changes.")
    p.add_argument("files", nargs="+", type=Path, metavar="FILE", help="result JSON files (each pair once in all)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="write the comparison and the realistic results as one JSON")
    p.add_argument("--report", type=Path, default=None, metavar="FILE.md", help="write the comparison as markdown")
    p.set_defaults(func=run_tracks)
