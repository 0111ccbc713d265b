"""``wheelleg report``: the tables and lists of the README and the manual, rendered from committed files.

Every figure the README and ``docs/`` show comes from a JSON file that a command of the project wrote and that
is committed beside the reports (the list of sources is :data:`SOURCES`, each with the command that writes
it), or from the registries every command checks its names against (:func:`wheelleg.eval.catalog.catalog`).
A page holds a generated block between two markers::

    <!-- wheelleg:begin NAME -->
    ... the rendered text ...
    <!-- wheelleg:end NAME -->

``wheelleg report`` renders every block of ``README.md`` and ``docs/**/*.md`` again and writes the files whose
text changed; ``wheelleg report --check`` writes nothing and exits 1 with one line per stale block, naming the
file and the line of its begin marker (the test suite runs it, so a result file committed without its pages, or
a page edited by hand between markers, fails). A marker without its pair, or a block name that is not in
:data:`BLOCKS`, is an error of the same form.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from wheelleg.eval.report import fmt, fmt_deg, markdown_table

#: The committed result files the blocks read, each with the command that wrote it (paths from the root).
SOURCES: dict[str, str] = {
    "docs/benchmark/benchmark.json": "wheelleg benchmark --track ideal --workers 2 --course-budget-s 1000",
    "docs/benchmark/realistic.json": "wheelleg tracks docs/benchmark/benchmark.json and the --json of wheelleg "
                                     "benchmark --track realistic runs (docs/realistic.md lists them) --out "
                                     "docs/benchmark/realistic.json",
    "docs/benchmark/bench.json": "wheelleg bench --json docs/benchmark/bench.json",
    "docs/verify-model.json": "wheelleg verify-model --json docs/verify-model.json",
    "docs/field-suite/benchmark.json": "wheelleg benchmark --scenarios field-suite --out docs/field-suite",
    "docs/field-suite/speed_bound.json": "wheelleg speed-bound --scenario field-suite --episodes 10 "
                                         "--max-iterations 20",
    "docs/benchmark/speed_bound_sweep.json": "wheelleg speed-bound --sweep",
    "docs/benchmark/hills_speed_bound.json": "wheelleg speed-bound --scenario hills --episodes 20",
    "docs/rl-benchmark/results.json": "wheelleg rl-benchmark",
    "docs/benchmark/hills_*.json": "wheelleg eval --controller C --scenario hills --episodes 20 --json F",
}

#: The committed policies as the benchmark names them, and the hills result of each controller.
POLICY_SPECS: dict[str, str] = {
    "ppo-dagger-exact": "policy:policies/ppo-dagger-exact/model.onnx",
    "ppo-dagger-mpc-preview": "policy:policies/ppo-dagger-mpc-preview/model.onnx",
    "ppo-residual-mpc-preview": "policy:policies/ppo-residual-mpc-preview/model.onnx",
}
HILLS_FILES: dict[str, str] = {
    "pid": "hills_pid.json", "nsga2": "hills_nsga2.json", "paper": "hills_paper.json", "exact": "hills_exact.json",
    "mpc": "hills_mpc.json", "ppo-dagger-exact": "hills_policy.json",
    "ppo-dagger-mpc-preview": "hills_policy-preview.json", "ppo-residual-mpc-preview": "hills_policy-residual.json",
}
#: The scripted controllers, in the order the tables list them.
SCRIPTED: tuple[str, ...] = ("pid", "nsga2", "paper", "exact", "mpc")

BEGIN = re.compile(r"^<!-- wheelleg:begin ([\w:.-]+) -->\s*$")
END = re.compile(r"^<!-- wheelleg:end ([\w:.-]+) -->\s*$")


def default_root() -> Path:
    """The repository this module belongs to (``eval/`` is one of its folders)."""
    return Path(__file__).resolve().parents[1]


class Sources:
    """The committed files, read once each, relative to the repository root."""

    def __init__(self, root: Path):
        self.root = root
        self._cache: dict[str, Any] = {}

    def json(self, rel: str) -> Any:
        if rel not in self._cache:
            path = self.root / rel
            if not path.is_file():
                raise FileNotFoundError(f"{rel}: missing (written by `{SOURCES.get(rel, 'a wheelleg command')}`)")
            self._cache[rel] = json.loads(path.read_text())
        return self._cache[rel]

    def catalog(self) -> dict[str, list[dict[str, Any]]]:
        if "catalog" not in self._cache:
            from wheelleg.eval.catalog import catalog

            self._cache["catalog"] = catalog()
        return self._cache["catalog"]

    def benchmark(self, rel: str = "docs/benchmark/benchmark.json") -> dict[tuple[str, str], dict[str, Any]]:
        """(controller short name, scenario) -> result, of a benchmark file."""
        return {(short(r["controller"]), r["scenario"]): r for r in self.json(rel)["results"]}

    def hills(self) -> dict[str, dict[str, Any]]:
        return {name: self.json(f"docs/benchmark/{f}") for name, f in HILLS_FILES.items()}


def short(spec: str) -> str:
    """A controller as the tables name it: a committed policy by its name (``policy:NAME``, or the path older
    result files recorded), anything else as given."""
    for name, full in POLICY_SPECS.items():
        if spec in (full, f"policy:{name}"):
            return name
    return spec


def source_note(*rels: str) -> str:
    """The italic line under a table that names its files and the commands that wrote them."""
    parts = []
    for rel in rels:
        parts.append(f"`{rel}` (`{SOURCES[rel]}`)" if rel in SOURCES else f"`{rel}`")
    return f"*From {', '.join(parts)}.*"


def pair(m: dict[str, Any], a: str, b: str, angle: bool = True) -> str:
    f = fmt_deg if angle else fmt
    return f"{f(m.get(a))} / {f(m.get(b))}"


# ---- the catalog ---------------------------------------------------------------------------------------------

def _env_about(env_id: str) -> str:
    """The first line of the env module's docstring, less its ``ENV-ID``: prefix."""
    import importlib

    import gymnasium as gym

    module = str(gym.spec(env_id).entry_point).partition(":")[0]
    first = (importlib.import_module(module).__doc__ or "").strip().splitlines()[0]
    return re.sub(r"^``[^`]+``:\s*", "", first).rstrip(".")


def _without_brackets(text: str) -> str:
    """A sentence with its parenthesised asides removed (a model card's first line, shortened for a table)."""
    while True:
        shorter = re.sub(r"\s*\([^()]*\)", "", text)
        if shorter == text:
            return " ".join(text.split())
        text = shorter


def block_envs(src: Sources) -> str:
    rows = [[f"`{e['name']}`", _env_about(e["name"])] for e in src.catalog()["envs"]]
    return markdown_table(["env", "what"], rows) + "\n\n*From `wheelleg list envs` and the envs' modules.*"


def block_scenarios(src: Sources) -> str:
    rows = [[f"`{s['name']}`", s["kind"], f"`{s['env']}`", str(s["episodes"]), s["about"]]
            for s in src.catalog()["scenarios"]]
    return markdown_table(["scenario", "kind", "env", "episodes", "what"], rows) + \
        "\n\n*From `wheelleg list scenarios`.*"


def block_terrains(src: Sources) -> str:
    rows = []
    for t in src.catalog()["terrains"]:
        notes = []
        if t.get("aliases"):
            notes.append("also " + ", ".join(f"`{a}`" for a in t["aliases"]))
        if t.get("needs"):
            notes.append(f"needs {t['needs']}")
        if t.get("about"):
            notes.append(t["about"])
        rows.append([f"`{t['name']}`", ", ".join(f"`{e}`" for e in t["envs"]), "; ".join(notes) or "-"])
    return markdown_table(["terrain", "envs", "notes"], rows) + "\n\n*From `wheelleg list terrains`; a height " \
        "file (.npy, .npz, .csv, GeoTIFF) or an array works too.*"


def block_controllers(src: Sources) -> str:
    rows = [[f"`{c['name']}`", c["about"]] for c in src.catalog()["controllers"]]
    rows += [[f"`{p['name']}`", _without_brackets(p["about"])] for p in src.catalog()["policies"]]
    return markdown_table(["controller", "what"], rows) + \
        "\n\n*From `wheelleg list controllers policies`.*"


# ---- results -------------------------------------------------------------------------------------------------

def _columns() -> list[str]:
    return [*SCRIPTED, *POLICY_SPECS]


def block_results(src: Sources) -> str:
    """The headline table: every controller on Table 3, both courses, the field suite and the 20 hills."""
    bench, hills = src.benchmark(), src.hills()
    cols = _columns()

    def row(label: str, scenario: str, cell: Callable[[dict[str, Any]], str], bound: str = "") -> list[str]:
        if scenario == "hills":
            summaries = {c: hills[c]["summary"] for c in cols}
        else:
            summaries = {c: bench[(c, scenario)]["summary"] for c in cols}
        return [label, bound] + [cell(summaries[c]) for c in cols]

    speed = {s: bench[("exact", s)]["summary"] for s in ("course-paper", "course-diagonal")}
    hb = src.json("docs/benchmark/hills_speed_bound.json")["summary"]
    min_time = bench[("exact", "insitu-table3")]["summary"]["min_time_s"]
    n_fields = len(bench[("exact", "field-suite")]["episodes"])
    fb = src.json("docs/field-suite/speed_bound.json")["rows"]
    field_bound = f"none on {sum(not r['feasible'] for r in fb)} of {len(fb)} fields bounded"
    rows = [
        row("Table 3 in situ: final pitch / roll", "insitu-table3",
            lambda m: pair(m, "final_abs_pitch_deg", "final_abs_roll_deg")),
        row("Table 3: time to within 1 deg, s", "insitu-table3", lambda m: fmt(m.get("settle_time_1deg_s")),
            f"exactly level: >= {fmt(min_time)}"),
        row("course-paper: max pitch / roll", "course-paper",
            lambda m: pair(m, "max_abs_pitch_deg", "max_abs_roll_deg"),
            pair(speed["course-paper"], "bound_speed_max_abs_pitch_deg", "bound_speed_max_abs_roll_deg")),
        row("course-paper: RMS pitch / roll", "course-paper", lambda m: pair(m, "rms_pitch_deg", "rms_roll_deg"),
            pair(speed["course-paper"], "bound_speed_rms_pitch_deg", "bound_speed_rms_roll_deg")),
        row("course-diagonal: max pitch / roll", "course-diagonal",
            lambda m: pair(m, "max_abs_pitch_deg", "max_abs_roll_deg"),
            pair(speed["course-diagonal"], "bound_speed_max_abs_pitch_deg", "bound_speed_max_abs_roll_deg")
            + " (each axis)"),
        row("course-diagonal: RMS pitch / roll", "course-diagonal", lambda m: pair(m, "rms_pitch_deg", "rms_roll_deg"),
            pair(speed["course-diagonal"], "bound_speed_rms_pitch_deg", "bound_speed_rms_roll_deg")),
        row("course-diagonal: virtual-leg time, s", "course-diagonal", lambda m: fmt(m.get("virtual_leg_time_s"), 1)),
        row(f"field suite, {n_fields} fields: max pitch / roll", "field-suite",
            lambda m: pair(m, "max_abs_pitch_deg", "max_abs_roll_deg"), field_bound),
        row("field suite: RMS pitch / roll", "field-suite", lambda m: pair(m, "rms_pitch_deg", "rms_roll_deg")),
        row("hills, 20 seeds: max pitch / roll", "hills", lambda m: pair(m, "max_abs_pitch_deg", "max_abs_roll_deg"),
            pair(hb, "max_abs_pitch_deg", "max_abs_roll_deg") + " (worst seed)"),
        row("hills: RMS pitch / roll", "hills", lambda m: pair(m, "rms_pitch_deg", "rms_roll_deg", angle=True),
            pair(hb, "rms_pitch_deg_mean", "rms_roll_deg_mean")),
        row("hills: virtual-leg time, s", "hills", lambda m: fmt(m.get("virtual_leg_time_s"), 1)),
    ]
    table = markdown_table(["scenario: metric (deg unless noted)", "bound"] + [f"`{c}`" for c in cols], rows)
    return "\n\n".join([
        table,
        "*Bound*: the least any cylinder trajectory within the speed limit and the stroke reaches, knowing the "
        "whole course (`wheelleg speed-bound`); in situ, the least time the speed limit allows to level exactly, "
        "which a controller may beat to within 1 deg.",
        source_note("docs/benchmark/benchmark.json", "docs/benchmark/hills_*.json",
                    "docs/benchmark/hills_speed_bound.json"),
    ])


def block_benchmark_table(src: Sources, scenario: str) -> str:
    """One scenario of the benchmark: every controller's max, RMS, virtual legs and step time."""
    bench = src.benchmark()
    rows = []
    for c in _columns():
        r = bench.get((c, scenario))
        if r is None:
            continue
        m = r["summary"]
        if r["scenario_info"]["kind"] == "insitu":
            rows.append([f"`{c}`", pair(m, "final_abs_pitch_deg", "final_abs_roll_deg"),
                         fmt(m.get("settle_time_1deg_s")), fmt(m.get("settle_time_0p2deg_s")),
                         fmt(m.get("min_time_s")), fmt(m.get("step_time_p95_ms"), 3)])
        else:
            rows.append([f"`{c}`", pair(m, "max_abs_pitch_deg", "max_abs_roll_deg"),
                         pair(m, "rms_pitch_deg", "rms_roll_deg"), fmt(m.get("virtual_leg_time_s"), 2),
                         "yes" if m.get("tip_over") or m.get("body_strike") else "no",
                         fmt(m.get("step_time_p95_ms"), 3)])
    if bench[("exact", scenario)]["scenario_info"]["kind"] == "insitu":
        headers = ["controller", "final pitch / roll, deg", "within 1 deg, s", "within 0.2 deg, s",
                   "exactly level at the speed limit, s (least)", "step p95, ms"]
    else:
        headers = ["controller", "max pitch / roll, deg", "RMS pitch / roll, deg", "virtual-leg time, s",
                   "tip-over or body strike", "step p95, ms"]
    return markdown_table(headers, rows) + "\n\n" + source_note("docs/benchmark/benchmark.json")


def block_field_suite(src: Sources) -> str:
    """The field suite: the summary over the ten fields and the mean over fields with its 95 % interval."""
    bench = src.benchmark()
    cols = [c for c in _columns() if (c, "field-suite") in bench]
    rows = []
    for key, label in (("max_abs_pitch_deg", "max pitch, mean over fields [95% CI]"),
                       ("max_abs_roll_deg", "max roll, mean over fields [95% CI]"),
                       ("rms_pitch_deg", "RMS pitch, mean over fields [95% CI]"),
                       ("rms_roll_deg", "RMS roll, mean over fields [95% CI]")):
        cells = []
        for c in cols:
            iv = bench[(c, "field-suite")]["intervals"][key]
            cells.append(f"{fmt_deg(iv['mean'])} [{fmt_deg(iv['low'])}, {fmt_deg(iv['high'])}]")
        rows.append([label] + cells)
    rows.append(["virtual-leg time, s (mean)"] +
                [fmt(bench[(c, "field-suite")]["summary"].get("virtual_leg_time_s")) for c in cols])
    rows.append(["body strikes"] +
                [str(bench[(c, "field-suite")]["summary"].get("body_strike_count", 0)) for c in cols])
    return markdown_table(["metric", *(f"`{c}`" for c in cols)], rows) + "\n\n" + \
        source_note("docs/benchmark/benchmark.json")


def block_bench(src: Sources) -> str:
    """``wheelleg bench``: the env's throughput against raw MuJoCo and the controllers' solve times."""
    b = src.json("docs/benchmark/bench.json")
    rows = [
        ["control steps/s through the env (paper course)", fmt(b["env_steps_per_s"], 0)],
        ["physics steps/s through the env / raw `mj_step`",
         f"{fmt(b['env_physics_steps_per_s'], 0)} / {fmt(b['raw_physics_steps_per_s'], 0)}"],
        ["env overhead over raw physics, course / in situ",
         f"{fmt(b['env_overhead_ratio'], 3)} / {fmt(b['insitu']['env_overhead_ratio'], 3)}"],
        ["the env's own Python per step, us", fmt(b["python_only_us_per_step"], 1)],
        ["reset, course / in situ (p50), ms", f"{fmt(b['reset_ms_p50'], 1)} / {fmt(b['insitu']['reset_ms_p50'], 1)}"],
    ]
    for c in ("pid", "exact", "nsga2", "mpc"):
        rows.append([f"`{c}` solve time per step, p50 / p95, ms",
                     f"{fmt(b[f'{c}_step_time_p50_ms'], 2)} / {fmt(b[f'{c}_step_time_p95_ms'], 2)}"])
    return markdown_table(["measure", "value"], rows) + "\n\n" + source_note("docs/benchmark/bench.json")


def block_cost(src: Sources, controller: str) -> str:
    """One controller's cost: its solve time per step in ``wheelleg bench`` (where it times it) and its step
    time in each scenario of the benchmark (with the benchmark's workers sharing the machine)."""
    b = src.json("docs/benchmark/bench.json")
    rows = []
    if f"{controller}_step_time_p50_ms" in b:
        rows.append(["`wheelleg bench`, paper course (one process)",
                     f"{fmt(b[f'{controller}_step_time_p50_ms'], 3)} / {fmt(b[f'{controller}_step_time_p95_ms'], 3)}"])
    for (c, scenario), r in src.benchmark().items():
        if c == controller:
            m = r["summary"]
            rows.append([f"benchmark, `{scenario}`",
                         f"{fmt(m.get('step_time_p50_ms'), 3)} / {fmt(m.get('step_time_p95_ms'), 3)}"])
    notes = ["docs/benchmark/benchmark.json"]
    if f"{controller}_step_time_p50_ms" in b:
        notes.insert(0, "docs/benchmark/bench.json")
    return markdown_table(["where", "time per control step, p50 / p95, ms"], rows) + "\n\n" + source_note(*notes)


def block_verify(src: Sources) -> str:
    """``wheelleg verify-model``: Table 2's clearances and the section 2.4 manoeuvre, against the paper."""
    v = src.json("docs/verify-model.json")
    worst_sim = max(abs(r["sim_mm"] - r["paper_mm"]) for r in v["table2"])
    worst_model = max(abs(r["model_mm"] - r["paper_mm"]) for r in v["table2"])
    ours, paper, t = v["validation"], v["paper_validation"], v["targets"]
    rows = [
        ["Table 2 ground clearance, worst of 6, simulation / model - paper, mm",
         f"{fmt(worst_sim, 2)} / {fmt(worst_model, 2)}", "-", f"<= {fmt(t['table2_tol_mm'], 1)}"],
    ]
    for axis in ("roll", "pitch"):
        for stat, target in (("mean", f"abs <= {t['mean_deg']}"), ("std", f"<= {t['std_deg']}")):
            key = f"{axis}_err_{stat}_deg"
            rows.append([f"section 2.4 attitude-model error, {axis} {stat}, deg", f"{ours[key]:+.5f}",
                         f"{paper[key]:+.5f}", target])
    rows.append(["section 2.4, max abs error, deg", f"{ours['max_abs_err_deg']:.5f}",
                 f"{paper['max_abs_err_deg']:.5f}", f"<= {t['max_deg']}"])
    verdict = "PASS" if v["pass"] else "FAIL"
    return markdown_table(["check", "ours", "paper", "target"], rows) + \
        f"\n\nResult: **{verdict}**. " + source_note("docs/verify-model.json")


def block_bound_courses(src: Sources) -> str:
    """The bounds on each course: the stroke bound along each controller's path and the speed-and-stroke bound."""
    bench = src.benchmark()
    rows = []
    for scenario in ("course-paper", "course-diagonal"):
        strokes = [bench[(c, scenario)]["summary"] for c in _columns()]
        lo = min(s["bound_max_abs_pitch_deg"] for s in strokes), min(s["bound_max_abs_roll_deg"] for s in strokes)
        hi = max(s["bound_max_abs_pitch_deg"] for s in strokes), max(s["bound_max_abs_roll_deg"] for s in strokes)
        sp = bench[("exact", scenario)]["summary"]
        rows.append([f"`{scenario}`", f"{fmt_deg(lo[0])}-{fmt_deg(hi[0])} / {fmt_deg(lo[1])}-{fmt_deg(hi[1])}",
                     pair(sp, "bound_speed_max_abs_pitch_deg", "bound_speed_max_abs_roll_deg"),
                     pair(sp, "bound_speed_rms_pitch_deg", "bound_speed_rms_roll_deg"),
                     pair(bench[("mpc", scenario)]["summary"], "max_abs_pitch_deg", "max_abs_roll_deg")])
    hb = src.json("docs/benchmark/hills_speed_bound.json")["summary"]
    rows.append(["`hills` (20 seeds)", "-", pair(hb, "max_abs_pitch_deg", "max_abs_roll_deg") + " (worst seed)",
                 pair(hb, "rms_pitch_deg_mean", "rms_roll_deg_mean") + " (mean)",
                 pair(src.hills()["mpc"]["summary"], "max_abs_pitch_deg", "max_abs_roll_deg")])
    return markdown_table(["course", "stroke bound, max pitch / roll (along each controller's path)",
                           "speed-and-stroke bound, max pitch / roll (each axis)", "its RMS pitch / roll",
                           "`mpc`, max pitch / roll"], rows) + "\n\n" + \
        source_note("docs/benchmark/benchmark.json", "docs/benchmark/hills_speed_bound.json",
                    "docs/benchmark/hills_*.json")


def block_bound_sweep(src: Sources) -> str:
    """The paper course's speed-and-stroke bound against the driving speed and the cylinders' speed limit."""
    rows_in = src.json("docs/benchmark/speed_bound_sweep.json")
    speeds = sorted({r["speed_kmh"] for r in rows_in})
    limits = sorted({r["cylinder_speed_limit_mm_s"] for r in rows_in})
    cell = {(r["speed_kmh"], r["cylinder_speed_limit_mm_s"]): r for r in rows_in}
    rows = []
    for v in speeds:
        row = [f"{fmt(v, 0)} km/h"]
        for lim in limits:
            r = cell.get((v, lim))
            row.append("-" if r is None else f"{fmt(r['max_abs_pitch_deg'])} ({fmt(r['replay_max_abs_pitch_deg'])})")
        rows.append(row)
    return markdown_table(["driving speed", *(f"{fmt(lim, 0)} mm/s" for lim in limits)], rows) + \
        "\n\nMax pitch in degrees, the plan replayed open-loop in MuJoCo in brackets. " + \
        source_note("docs/benchmark/speed_bound_sweep.json")


def block_bound_field_suite(src: Sources) -> str:
    """The field suite's bound, field by field, beside the controllers' maxima on the same field."""
    sb = src.json("docs/field-suite/speed_bound.json")
    bench = src.benchmark()
    cols = ["exact", "mpc", "ppo-dagger-mpc-preview", "nsga2", "pid"]
    episodes = {c: {e["name"]: e for e in bench[(c, "field-suite")]["episodes"]} for c in cols}
    rows = []
    for r in sb["rows"]:
        name = r["episode"]
        if not r["feasible"]:
            rows.append([f"`{name}`", "no bound: a wheel must hang", "-"] +
                        [pair(episodes[c][name], "max_abs_pitch_deg", "max_abs_roll_deg") for c in cols])
            continue
        rows.append([f"`{name}`", pair(r, "max_abs_pitch_deg", "max_abs_roll_deg"),
                     f"{pair(r, 'plan_max_abs_pitch_deg', 'plan_max_abs_roll_deg')} "
                     f"({pair(r, 'replay_max_abs_pitch_deg', 'replay_max_abs_roll_deg')})"] +
                    [pair(episodes[c][name], "max_abs_pitch_deg", "max_abs_roll_deg") for c in cols])
    return markdown_table(["field", "bound, each axis", "one trajectory (its open-loop replay)",
                           *(f"`{c}`" for c in cols)], rows) + \
        "\n\nMax pitch / roll in degrees. " + \
        source_note("docs/field-suite/speed_bound.json", "docs/benchmark/benchmark.json")


# ---- the RL benchmark ----------------------------------------------------------------------------------------

def _iqm(a: dict[str, Any] | None, digits: int = 3, angle: bool = True) -> str:
    if not a:
        return "-"
    f = fmt_deg if angle else (lambda x, d=digits: fmt(x, d))
    return f"{f(a['iqm'])} [{f(a['ci_low'])}, {f(a['ci_high'])}]"


def _budget(results: dict[str, Any], algo: str, env_id: str) -> str:
    steps = sorted(r["env_steps"] for r in results["runs"] if r["algo"] == algo and r["env_id"] == env_id)
    if not steps:
        return "-"
    n = steps[len(steps) // 2]
    return f"{n / 1e6:.2f}M" if n >= 1e6 else f"{round(n / 1e3)}k"


def block_rl(src: Sources, env_id: str) -> str:
    """IQM [95 % stratified bootstrap CI] over seeds of each algorithm trained from scratch on one env."""
    res = src.json("docs/rl-benchmark/results.json")
    algos = [a for a in res["aggregates"] if env_id in res["aggregates"][a]]
    if env_id == "WheelLeg-InSitu-v0":
        metrics = [("insitu-table3/final_abs_pitch_max_deg", "Table 3 final pitch, worst case, deg"),
                   ("insitu-table3/final_abs_roll_max_deg", "Table 3 final roll, worst case, deg"),
                   ("insitu-table3/settle_ratio_0p2deg", "time to within 0.2 deg / least time to level exactly"),
                   ("insitu-random/final_abs_pitch_max_deg", "20 random starts: final pitch, worst case, deg"),
                   ("insitu-random/final_abs_roll_max_deg", "20 random starts: final roll, worst case, deg")]
    else:
        metrics = [(f"{s}/{k}", f"{s}: {label}") for s in ("course-paper", "course-diagonal", "hills")
                   for k, label in (("max_abs_pitch_deg", "max pitch, deg"), ("max_abs_roll_deg", "max roll, deg"),
                                    ("rms_pitch_deg", "RMS pitch, deg"), ("rms_roll_deg", "RMS roll, deg"))]
    rows = [[label] + [_iqm(res["aggregates"][a][env_id].get(key)) for a in algos] for key, label in metrics]
    rows.append(["env steps/s, end to end"] +
                [_iqm(res["aggregates"][a][env_id].get("steps_per_s"), 0, angle=False) for a in algos])
    seeds = {a: res["aggregates"][a][env_id]["eval_return"]["n_seeds"] for a in algos}
    headers = ["metric"] + [f"{a.upper()}, {seeds[a]} seeds x {_budget(res, a, env_id)} steps" for a in algos]
    return markdown_table(headers, rows) + "\n\nIQM [95% stratified bootstrap CI] over seeds (rliable). " + \
        source_note("docs/rl-benchmark/results.json")


REALISTIC_JSON = "docs/benchmark/realistic.json"


def block_realistic(src: Sources, scenario: str) -> str:
    """One scenario on both tracks (``wheelleg tracks``): per controller ideal / realistic with intervals, the
    change, the failures, and where the order changes."""
    from wheelleg.eval.track import track_lines

    comp = src.json(REALISTIC_JSON)["tracks"]
    if scenario not in comp:
        raise ValueError(f"{REALISTIC_JSON} has no realistic track of {scenario!r}; it has {', '.join(comp)}")
    lines = track_lines({scenario: comp[scenario]})
    body = lines[lines.index(next(x for x in lines if x.startswith("### "))) + 2:]
    return "\n".join(body).strip("\n") + "\n\n" + source_note(REALISTIC_JSON)


def block_realistic_headline(src: Sources) -> str:
    """Every controller on the realistic track in one table: Table 3's final error and success rate, each course's
    max pitch / roll, with 95 % intervals of the means (``wheelleg tracks``)."""
    from wheelleg.eval.intervals import fmt_interval

    comp = src.json(REALISTIC_JSON)["tracks"]
    cols = [("insitu-table3", "final_window_abs_pitch_deg", "Table 3: final pitch, deg"),
            ("insitu-table3", "final_window_abs_roll_deg", "final roll, deg"),
            ("insitu-table3", "leveled_by_3s", "within 1 deg by 3 s"),
            ("course-paper", "max_abs_pitch_deg", "course-paper: max pitch, deg"),
            ("course-paper", "rms_pitch_deg", "RMS pitch, deg"),
            ("course-diagonal", "max_abs_pitch_deg", "course-diagonal: max pitch, deg"),
            ("course-diagonal", "max_abs_roll_deg", "max roll, deg")]
    names: list[str] = []
    for scen in ("insitu-table3", "course-paper", "course-diagonal"):
        names += [c for c in comp.get(scen, {}).get("controllers", {}) if c not in names]

    def cell(scen: str, metric: str, c: str) -> str:
        row = comp.get(scen, {}).get("controllers", {}).get(c, {}).get("realistic")
        if row is None:
            return "-"
        iv = row[metric]
        if metric == "leveled_by_3s" and iv.get("mean") is not None:
            return f"{100 * iv['mean']:.0f} %"
        return fmt_interval(iv)

    def strikes(c: str) -> str:
        counts = [comp.get(scen, {}).get("controllers", {}).get(c, {}).get("realistic_counts")
                  for scen in ("course-paper", "course-diagonal")]
        if not any(counts):
            return "-"
        hit = sum(k["tip_over"] + k["body_strike"] for k in counts if k)
        return f"{hit} of {sum(k['episodes'] for k in counts if k)}"

    rows = [[f"`{c}`"] + [cell(scen, m, c) for scen, m, _ in cols] + [strikes(c)] for c in names]
    return markdown_table(["controller (realistic track)"] + [h for _, _, h in cols]
                          + ["courses: tip-over or body strike"], rows) + "\n\n" + \
        "Mean over the episodes [95 % bootstrap interval]; `-`: not run there. A course episode ends at a body " \
        "strike, so its maxima are of the way it came. " + source_note(REALISTIC_JSON)


#: Every block a page may hold: name -> renderer.
BLOCKS: dict[str, Callable[[Sources], str]] = {
    "envs": block_envs,
    "scenarios": block_scenarios,
    "terrains": block_terrains,
    "controllers": block_controllers,
    "results": block_results,
    "benchmark:insitu-table3": lambda s: block_benchmark_table(s, "insitu-table3"),
    "benchmark:course-paper": lambda s: block_benchmark_table(s, "course-paper"),
    "benchmark:course-diagonal": lambda s: block_benchmark_table(s, "course-diagonal"),
    "benchmark:field-suite": lambda s: block_benchmark_table(s, "field-suite"),
    "field-suite": block_field_suite,
    "bench": block_bench,
    "verify-model": block_verify,
    "bound:courses": block_bound_courses,
    "bound:sweep": block_bound_sweep,
    "bound:field-suite": block_bound_field_suite,
    "rl:insitu": lambda s: block_rl(s, "WheelLeg-InSitu-v0"),
    "rl:course": lambda s: block_rl(s, "WheelLeg-Course-v0"),
    **{f"cost:{c}": (lambda s, c=c: block_cost(s, c)) for c in SCRIPTED},
    "realistic:headline": block_realistic_headline,
    **{f"realistic:{sc}": (lambda s, sc=sc: block_realistic(s, sc))
       for sc in ("insitu-table3", "course-paper", "course-diagonal", "hills", "field-suite")},
}


@dataclass
class Block:
    """One generated block of a page: its name, the line of its begin marker, its text between the markers."""

    path: Path
    name: str
    line: int
    start: int  # index of the first line after the begin marker
    stop: int  # index of the end marker


def find_blocks(path: Path, lines: list[str]) -> list[Block]:
    """The blocks of a page's lines; ValueError ``path:line: ...`` for a marker without its pair, a nested
    block or an unknown name."""
    blocks, open_block = [], None
    for i, line in enumerate(lines):
        b, e = BEGIN.match(line), END.match(line)
        if b:
            if open_block is not None:
                raise ValueError(f"{path}:{i + 1}: block {b.group(1)!r} begins inside block {open_block.name!r} "
                                 f"(line {open_block.line})")
            if b.group(1) not in BLOCKS:
                raise ValueError(f"{path}:{i + 1}: unknown block {b.group(1)!r}; known: {', '.join(BLOCKS)}")
            open_block = Block(path, b.group(1), i + 1, i + 1, -1)
        elif e:
            if open_block is None or e.group(1) != open_block.name:
                raise ValueError(f"{path}:{i + 1}: end of block {e.group(1)!r} without its begin marker")
            open_block.stop = i
            blocks.append(open_block)
            open_block = None
    if open_block is not None:
        raise ValueError(f"{path}:{open_block.line}: block {open_block.name!r} has no end marker")
    return blocks


def pages(root: Path) -> list[Path]:
    """The files that may hold blocks: the README and the manual's pages."""
    return [p for p in [root / "README.md", *sorted((root / "docs").rglob("*.md"))] if p.is_file()]


def render_page(path: Path, src: Sources) -> tuple[str, list[Block]]:
    """The page's text with every block rendered anew, and the blocks whose text changed."""
    text = path.read_text()
    lines = text.split("\n")
    stale = []
    label = path.relative_to(src.root) if path.is_relative_to(src.root) else path
    for block in reversed(find_blocks(label, lines)):
        new = BLOCKS[block.name](src).strip("\n").split("\n")
        if lines[block.start:block.stop] != new:
            stale.append(block)
            lines[block.start:block.stop] = new
    return "\n".join(lines), list(reversed(stale))


def run_report(args: argparse.Namespace) -> int:
    root = Path(args.root).resolve() if args.root else default_root()
    if not (root / "docs").is_dir():
        raise FileNotFoundError(f"{root}: no docs/ here (give the repository with --root)")
    src = Sources(root)
    stale_total = []
    for path in pages(root):
        text, stale = render_page(path, src)
        rel = path.relative_to(root)
        for block in stale:
            stale_total.append(block)
            if args.check:
                print(f"{rel}:{block.line}: block {block.name!r} differs from what its sources render "
                      "(run `wheelleg report`)", file=sys.stderr)
        if stale and not args.check:
            path.write_text(text)
            print(f"{rel}: {len(stale)} block(s) rendered: {', '.join(b.name for b in stale)}")
    if args.check:
        return 1 if stale_total else 0
    if not stale_total:
        print("every block is up to date")
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "report", help="render the README's and the manual's tables from the committed result files",
        description="Render every generated block (between <!-- wheelleg:begin NAME --> and "
        "<!-- wheelleg:end NAME -->) of README.md and docs/ from the committed JSON files the project's commands "
        "wrote. --check writes nothing and exits 1 naming the file and line of each stale block.",
    )
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if any block is stale")
    p.add_argument("--root", metavar="DIR", help="the repository (default: the one this package runs from)")
    p.set_defaults(func=run_report)
