"""``wheelleg rl-benchmark``: N seeds per algorithm and env, from scratch, scored by the project's scenarios.

For every (algorithm, env, seed) it trains a run with ``train/hyperparams/<algo>.yml`` (:func:`wheelleg.train.train.train`)
in ``<root>/<algo>/<env>/seed-<s>/``, or **resumes** it from its latest checkpoint to the same step count when it
was interrupted (a finished run is kept); then it scores

- the final policy on every scenario of its env (:data:`FINAL_SCENARIOS`: in situ, ``insitu-table3`` and
  ``insitu-random``; the course, ``course-paper``, ``course-diagonal`` and ``hills``), through ``wheelleg.eval.runner``;
- every checkpoint on the env's curve scenario (:data:`CURVE_SCENARIO`), for the learning curves of the domain
  metrics, beside the deterministic eval return the training's EvalCallback logged;

and writes ``<out>/results.json`` (schema: ``train/rl_benchmark_schema.json``, described in
``docs/rl-benchmark/SCHEMA.md``), ``<out>/README.md`` (the final table: IQM [95% CI] over seeds per metric, wall
time and env steps/s per run) and ``<out>/curves-<env>.png``. Evaluations are cached in each run folder
(``final_eval.json``, ``curve.json``), keyed by the model's step count, so a rerun of the same command only does
what is missing. ``--at-steps N`` scores every run at its checkpoint of N steps instead (a common budget for
runs of different lengths, or still going).

``--ray [ADDRESS]`` makes every run one Ray task (:func:`ray_run`, :mod:`wheelleg.eval.executor`): it trains or
resumes the run in its folder under ``root`` (which every node must share), then scores it. The results are
those of a local run; docs/cluster.md.

Aggregates are the interquartile mean across seeds with a 95% stratified bootstrap interval (rliable's, computed
vectorised, :func:`iqm_ci`; each metric is one task, so the bootstrap resamples seeds).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

SCHEMA_PATH = Path(__file__).parent / "rl_benchmark_schema.json"
FINAL_SCENARIOS: dict[str, tuple[str, ...]] = {
    "WheelLeg-InSitu-v0": ("insitu-table3", "insitu-random"),
    "WheelLeg-Course-v0": ("course-paper", "course-diagonal", "hills"),
}
#: The scenarios whose episode count is a number of seeds (the fixed lists are always run whole).
SEEDED = ("hills", "insitu-random")
CURVE_SCENARIO: dict[str, str] = {"WheelLeg-InSitu-v0": "insitu-table3", "WheelLeg-Course-v0": "course-paper"}
#: The metrics of each scenario kind that are aggregated across seeds and tabled (keys of the eval summary, and
#: ``settle_ratio_0p2deg``, see :func:`settle_ratio`).
INSITU_METRICS = ("final_abs_pitch_max_deg", "final_abs_roll_max_deg", "settle_ratio_0p2deg", "settle_time_0p2deg_s",
                  "unsettled_0p2deg_count")
COURSE_METRICS = ("max_abs_pitch_deg", "rms_pitch_deg", "max_abs_roll_deg", "rms_roll_deg", "virtual_leg_time_s")
RUN_METRICS = ("eval_return", "steps_per_s", "wall_time_s")
BOOTSTRAP_REPS = 5000


def scenario_metrics(scenario: str) -> tuple[str, ...]:
    return INSITU_METRICS if scenario.startswith("insitu") else COURSE_METRICS


@dataclass
class BenchmarkConfig:
    """One ``wheelleg rl-benchmark`` invocation."""

    algos: tuple[str, ...] = ("ppo",)
    env_ids: tuple[str, ...] = ("WheelLeg-InSitu-v0",)
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    timesteps: int | None = None
    """Env steps per run (default: the YAML's n_timesteps)."""
    root: str = "runs/rl-benchmark"
    out: str = "docs/rl-benchmark"
    eval_freq: int = 10_240
    eval_episodes: int = 4
    checkpoint_freq: int = 20_480
    """Env steps between checkpoints: the resume points and the learning curves' points. Keep it a multiple of
    PPO's rollout (n_steps x workers) so a resumed run ends at the same step count."""
    final_episodes: int | None = None
    """Episodes of the seeded final scenarios (hills, insitu-random); default theirs (20)."""
    train: bool = True
    """False: only evaluate and report the runs that exist."""
    at_steps: int | None = None
    """Score each run at its checkpoint of this many env steps instead of its final model (runs that have not
    reached it are left out): a common budget for runs of different lengths or still going."""
    curves: bool = True
    vec_env: str = "dummy"
    torch_threads: int | None = 1
    hyperparams: dict[str, Any] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    merge: tuple[str, ...] = ()
    """Other ``results.json`` files whose runs join this report: a run of the configured grid (algorithm, env,
    seed) that has not finished under ``root`` is taken from the file that holds it, marked with ``merged_from``
    (two files that hold it with different values are refused). Runs made on other machines, or in an earlier
    session whose run folders are gone, are reported with the ones here; their scores are those their file holds
    (nothing is re-evaluated)."""


def run_dir(cfg: BenchmarkConfig, algo: str, env_id: str, seed: int) -> Path:
    return Path(cfg.root) / algo / env_id / f"seed-{seed}"


def train_run(cfg: BenchmarkConfig, algo: str, env_id: str, seed: int) -> Path:
    """Train (or resume, or keep) one run."""
    from wheelleg.train.train import TrainConfig, train

    d = run_dir(cfg, algo, env_id, seed)
    tc = TrainConfig(algo=algo, env_id=env_id, seed=seed, timesteps=cfg.timesteps, run_dir=str(d.parent),
                     run_name=d.name, resume=True, eval_freq=cfg.eval_freq, eval_episodes=cfg.eval_episodes,
                     checkpoint_freq=cfg.checkpoint_freq, progress_bar=False, vec_env=cfg.vec_env,
                     torch_threads=cfg.torch_threads, hyperparams=dict(cfg.hyperparams),
                     env_kwargs=dict(cfg.env_kwargs))
    return train(tc, command=["wheelleg", "rl-benchmark", f"({algo}, {env_id}, seed {seed})"])


# --------------------------------------------------------------------------------------------------
# evaluation
# --------------------------------------------------------------------------------------------------
def settle_ratio(result: Any) -> float | None:
    """The episodes' summed time to settle within 0.2 deg over their summed speed-limit minimum times (1.0: as
    fast as the cylinders allow); an episode that never settles counts with its whole duration (a lower bound of
    its settle time). A ratio of sums, so a start that is nearly level (minimum near 0) cannot dominate it. None
    without in-situ data."""
    settle, least = 0.0, 0.0
    for ep in result.episodes:
        m = ep.metrics
        if m.get("min_time_s") is None:
            return None
        t = m.get("settle_time_0p2deg_s")
        settle += m["duration_s"] if t is None else t
        least += m["min_time_s"]
    return float(settle / least) if least > 0 else None


def _policy(model: Path, vecnormalize: Path | None):
    from wheelleg.learned.policy import SB3Policy

    return SB3Policy(model, vecnormalize)


def evaluate_model(model: Path, vecnormalize: Path | None, scenario: str, episodes: int | None = None) -> dict:
    """The eval summary of an SB3 model (its statistics applied) on a scenario, with ``settle_ratio_0p2deg``."""
    from wheelleg.eval.runner import evaluate

    result = evaluate(_policy(model, vecnormalize), scenario, episodes=episodes, progress=False,
                      name=str(model))
    summary = dict(result.summary)
    if scenario.startswith("insitu"):
        summary["settle_ratio_0p2deg"] = settle_ratio(result)
    summary["wall_time_s"] = result.wall_time_s
    return _json_safe(summary)


def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _write_atomic(path: Path, text: str) -> None:
    """Write a cache file whole or not at all (a run's task killed mid-write, ``--ray``, leaves no half file)."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _cached(path: Path, key: dict, compute) -> Any:
    if path.exists():
        data = json.loads(path.read_text())
        if data.get("key") == key:
            return data["value"]
    value = compute()
    _write_atomic(path, json.dumps({"key": key, "value": value}, indent=1))
    return value


def final_evaluation(d: Path, env_id: str, steps: int, episodes: int | None, model: Path | None = None,
                     vecnormalize: Path | None = None) -> dict[str, dict]:
    """Every scenario of the env for the final model (or ``model`` with its ``vecnormalize``, a checkpoint),
    cached in the run folder by step count."""
    key = {"steps": steps, "episodes": episodes, "scenarios": list(FINAL_SCENARIOS[env_id])}
    if model is None:
        model, vn = d / "model.zip", d / "vecnormalize.pkl"
        vecnormalize = vn if vn.exists() else None
    name = "final_eval.json" if model == d / "model.zip" else f"eval_at_{steps}.json"
    return _cached(d / name, key, lambda: {  # episodes: of the seeded scenarios only
        sc: evaluate_model(model, vecnormalize, sc, episodes if sc in SEEDED else None)
        for sc in FINAL_SCENARIOS[env_id]})


def curve(d: Path, env_id: str, steps: int, with_checkpoints: bool = True, final: bool = True) -> list[dict]:
    """Learning-curve points: the EvalCallback's mean return at each evaluation, and the curve scenario's metrics
    at each checkpoint and the final model (``env_steps`` ascending)."""
    from wheelleg.train.train import checkpoints

    sc = CURVE_SCENARIO[env_id]
    points: dict[int, dict] = {}
    ev = d / "eval" / "evaluations.npz"
    if ev.exists():
        data = np.load(ev)
        for t, r in zip(data["timesteps"], data["results"]):
            points.setdefault(int(t), {"env_steps": int(t)})["eval_return"] = float(np.mean(r))
    if with_checkpoints:
        cache_path = d / "curve.json"
        cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}
        models = [(c.steps, c.model, c.vecnormalize) for c in checkpoints(d / "checkpoints") if c.steps <= steps]
        vn = d / "vecnormalize.pkl"
        if final and not any(s == steps for s, _, _ in models):
            models.append((steps, d / "model.zip", vn if vn.exists() else None))
        for s, model, stats in models:
            k = f"{sc}@{s}"
            if k not in cache:
                cache[k] = evaluate_model(model, stats, sc)
                _write_atomic(cache_path, json.dumps(cache, indent=1))
            summary = cache[k]
            points.setdefault(s, {"env_steps": s}).update(
                {f"{sc}/{m}": summary.get(m) for m in scenario_metrics(sc)})
    return [points[s] for s in sorted(points) if s <= steps]


# --------------------------------------------------------------------------------------------------
# aggregation
# --------------------------------------------------------------------------------------------------
def iqm_ci(values: Sequence[float], reps: int = BOOTSTRAP_REPS, seed: int = 0) -> dict[str, Any]:
    """IQM and 95% stratified bootstrap interval of per-seed values, as rliable computes them; None entries are
    dropped. The values are sorted first: a seeded bootstrap draws indices, so its interval would otherwise depend on
    the order the runs were found in.

    This is ``rliable.library.get_interval_estimates`` with ``rliable.metrics.aggregate_iqm`` (percentile method) on
    one task, vectorised: the same draws (rliable's ``StratifiedBootstrap`` resamples the runs with numpy's global
    generator, ``np.random.choice(n, (n, 1))`` per resample; one ``(reps, n)`` draw reads the same stream), the same
    trimmed mean (``scipy.stats.trim_mean(x, 0.25)``'s partition and slice, row by row) and ``np.percentile`` of the
    resampled IQMs. It agrees with rliable to 1e-12 (``test_iqm_interval_is_rliables``); rliable's loop makes a
    Python call per resample, 4 s per interval at 5,000, which made a report of many metrics take minutes."""
    vals = np.sort(np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float))
    n = int(vals.size)
    if n == 0:
        return {"iqm": None, "ci_low": None, "ci_high": None, "n_seeds": 0}
    # numpy's global generator is seeded for the draw (its state given back after): the interval moved with what
    # the process had drawn before (test_iqm_and_its_interval)
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        draws = np.random.choice(n, (reps, n), replace=True)
    finally:
        np.random.set_state(state)
    cut = int(0.25 * n)

    def trimmed_mean(x: np.ndarray) -> np.ndarray:  # scipy.stats.trim_mean(x, 0.25) along the last axis
        part = np.partition(x, (cut, n - cut - 1), axis=-1)
        return np.mean(part[..., cut:n - cut], axis=-1)

    low, high = np.percentile(trimmed_mean(vals[draws]), [2.5, 97.5])
    return {"iqm": float(trimmed_mean(vals)), "ci_low": float(low), "ci_high": float(high), "n_seeds": n}


def run_values(run: dict) -> dict[str, float | None]:
    """The aggregated metrics of one run record: ``<scenario>/<metric>`` and :data:`RUN_METRICS`."""
    out: dict[str, float | None] = {k: run.get(k) for k in ("steps_per_s", "wall_time_s")}
    out["eval_return"] = run.get("final_eval_return")
    for sc, summary in run["final"].items():
        for m in scenario_metrics(sc):
            out[f"{sc}/{m}"] = summary.get(m)
    return out


def aggregate(runs: list[dict]) -> dict[str, dict[str, dict[str, dict]]]:
    out: dict[str, dict[str, dict[str, dict]]] = {}
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in runs:
        groups.setdefault((r["algo"], r["env_id"]), []).append(r)
    for (algo, env_id), group in sorted(groups.items()):
        values = [run_values(r) for r in group]
        keys = sorted({k for v in values for k in v})
        out.setdefault(algo, {})[env_id] = {k: iqm_ci([v.get(k) for v in values]) for k in keys}
    return out


def run_record(cfg: BenchmarkConfig, algo: str, env_id: str, seed: int) -> dict | None:
    """The results.json record of a finished run (evaluating what is not cached), or None if it has not finished."""
    from wheelleg.train.train import checkpoints

    d = run_dir(cfg, algo, env_id, seed)
    stats_path = d / "train_stats.json"
    if cfg.at_steps is not None:  # the checkpoint at the common budget, finished run or not
        found = [c for c in checkpoints(d / "checkpoints") if c.steps == cfg.at_steps and math.isfinite(c.wall_time_s)]
        if not found:
            return None
        ckpt = found[0]
        steps, wall, resumed = ckpt.steps, ckpt.wall_time_s, None
        final = final_evaluation(d, env_id, steps, cfg.final_episodes, ckpt.model, ckpt.vecnormalize)
        points = curve(d, env_id, steps, cfg.curves, final=False)
    else:
        if not stats_path.exists():
            return None
        stats = json.loads(stats_path.read_text())
        steps, wall, resumed = int(stats["timesteps"]), float(stats["wall_time_s"]), stats.get("resumed_from_steps")
        final = final_evaluation(d, env_id, steps, cfg.final_episodes)
        points = curve(d, env_id, steps, cfg.curves)
    sc = CURVE_SCENARIO[env_id]  # the scored policy is a point of its own curve, checkpoints evaluated or not
    last = next((p for p in points if p["env_steps"] == steps), None)
    if last is None:
        last = {"env_steps": steps}
        points.append(last)
    last.update({f"{sc}/{m}": final[sc].get(m) for m in scenario_metrics(sc) if sc in final})
    returns = [p["eval_return"] for p in points if "eval_return" in p]
    return {
        "algo": algo, "env_id": env_id, "seed": seed, "imitation": None,  # rl-benchmark trains from scratch
        "env_steps": steps, "wall_time_s": wall, "steps_per_s": steps / wall, "resumed_from_steps": resumed,
        "run_dir": d.as_posix(),
        "final_eval_return": returns[-1] if returns else None,
        "final": final,
        "curve": points,
    }


def merged_runs(paths: Sequence[str]) -> dict[tuple[str, str, int], dict]:
    """The runs of the ``results.json`` files ``paths`` by (algo, env_id, seed); each file is checked against the
    schema, and each run gains ``merged_from`` (its file). Several files may hold one run only with the same
    values (a copy: the first file's is kept); with different values the merge is refused (``ValueError``), since
    which one the report showed would depend on the order of the files."""
    found: dict[tuple[str, str, int], dict] = {}
    for path in paths:
        p = Path(path)
        if not p.is_file():
            raise ValueError(f"--merge: no results file {path!r} (a results.json written by wheelleg rl-benchmark)")
        try:
            results = json.loads(p.read_text())
            validate(results)
        except Exception as exc:  # JSON or schema: name the file and what is wrong with it
            raise ValueError(f"--merge: {path} is not an rl-benchmark results.json: {exc}".splitlines()[0]) from exc
        for run in results["runs"]:
            key = (run["algo"], run["env_id"], int(run["seed"]))
            rec = {**run, "merged_from": run.get("merged_from", p.as_posix())}
            if key in found and _run_values(found[key]) != _run_values(rec):
                other = found[key]
                raise ValueError(
                    f"--merge: {key[0]} {key[1]} seed {key[2]} is in {other['merged_from']} and in {p.as_posix()} "
                    f"with different values ({', '.join(_differences(other, rec))}); the report would depend on the "
                    "order of the files: merge one of them, or remove the run from the other")
            found.setdefault(key, rec)
    return found


#: What belongs to a file's copy of a run rather than to the run's values: where the copy came from, and the folder
#: the run was in (a copy whose paths were rewritten, relative or moved, is the same run).
_COPY_KEYS = ("merged_from", "run_dir")


def _run_values(run: dict) -> str:
    """A run's record less where it was copied from, canonical JSON (two files hold the same run when equal)."""
    return json.dumps({k: v for k, v in run.items() if k not in _COPY_KEYS}, sort_keys=True)


def _differences(a: dict, b: dict, limit: int = 3) -> list[str]:
    keys = sorted(k for k in set(a) | set(b) if k not in _COPY_KEYS and a.get(k) != b.get(k))
    out = []
    for k in keys[:limit]:
        va, vb = a.get(k), b.get(k)
        out.append(f"{k}: {va!r} / {vb!r}" if not isinstance(va, (dict, list)) else f"{k} differs")
    return out + ([f"and {len(keys) - limit} more"] if len(keys) > limit else [])


def validate(results: dict) -> None:
    """Raise jsonschema's ValidationError if ``results`` does not match ``train/rl_benchmark_schema.json``."""
    import jsonschema

    jsonschema.validate(results, json.loads(SCHEMA_PATH.read_text()))


def ray_run(cfg: BenchmarkConfig, algo: str, env_id: str, seed: int) -> dict | None:
    """One (algorithm, env, seed) run as one job (``--ray``: one Ray task, on any node): train it, or resume it
    from its latest checkpoint in its run folder (a task re-run after its node was lost goes on from there), then
    its record, as :func:`run_benchmark` does for each run here."""
    if cfg.train:
        train_run(cfg, algo, env_id, seed)
    return run_record(cfg, algo, env_id, seed)


def _ray_records(cfg: BenchmarkConfig, ray: Any, log) -> dict[tuple[str, str, int], dict | None]:
    """Every run of the grid as a Ray task (:mod:`wheelleg.eval.executor`), its record by (algo, env, seed); the
    run folders (``root``) must be shared by the nodes, and are checked to be before any task starts."""
    from wheelleg.eval.executor import Job, run_jobs

    grid = [(a, e, s) for a in cfg.algos for e in cfg.env_ids for s in cfg.seeds]
    jobs = [Job(f"rl-benchmark/{a}/{e}/seed-{s}", ray_run, (cfg, a, e, s), label=f"{a} {e} seed {s}")
            for a, e, s in grid]
    log(f"{len(jobs)} runs as Ray tasks (each trains or resumes, then scores itself)")
    Path(cfg.root).mkdir(parents=True, exist_ok=True)
    records = run_jobs(jobs, ray=ray, cwd_matters=not Path(cfg.root).is_absolute(), shared=[("--root", cfg.root)])
    return dict(zip(grid, records))


def run_benchmark(cfg: BenchmarkConfig, log=print, ray: Any = None) -> dict:
    """Train (or resume) and score every run of the grid, then write the report. ``ray``: a
    :class:`wheelleg.eval.executor.RayOptions`, every run then one Ray task (the results are the same)."""
    from wheelleg.train.train import ALGOS

    for algo in cfg.algos:
        if algo not in ALGOS:
            raise ValueError(f"unknown algorithm {algo!r}; allowed: {list(ALGOS)}")
    for env_id in cfg.env_ids:
        if env_id not in FINAL_SCENARIOS:
            raise ValueError(f"unknown env {env_id!r}; allowed: {sorted(FINAL_SCENARIOS)}")
    if not cfg.seeds:
        raise ValueError("give at least one seed")
    merged = merged_runs(cfg.merge)
    t0 = time.perf_counter()
    remote = _ray_records(cfg, ray, log) if ray is not None else None
    runs = []
    for algo in cfg.algos:
        for env_id in cfg.env_ids:
            for seed in cfg.seeds:
                if remote is not None:
                    rec = remote[(algo, env_id, seed)]
                else:
                    if cfg.train:
                        log(f"train {algo} {env_id} seed {seed} (resumes a checkpoint if there is one)")
                        train_run(cfg, algo, env_id, seed)
                    rec = run_record(cfg, algo, env_id, seed)
                if rec is None and (algo, env_id, seed) in merged:
                    rec = merged[(algo, env_id, seed)]
                    if cfg.at_steps is not None and rec["env_steps"] != cfg.at_steps:
                        log(f"  {algo} {env_id} seed {seed}: {rec['merged_from']} holds it at {rec['env_steps']} "
                            f"steps, not --at-steps {cfg.at_steps}; left out")
                        continue
                    log(f"  {algo} {env_id} seed {seed}: from {rec['merged_from']}")
                if rec is None:
                    log(f"  {algo} {env_id} seed {seed}: not finished, left out")
                    continue
                log(f"  {algo} {env_id} seed {seed}: {rec['env_steps']} steps, {rec['wall_time_s']:.0f} s, "
                    f"{rec['steps_per_s']:.0f} steps/s")
                runs.append(rec)
    results = {
        "schema_version": 1,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "config": _json_safe({k: v for k, v in vars(cfg).items()}),
        "runs": runs,
        "aggregates": aggregate(runs),
        "wall_time_s": time.perf_counter() - t0,
    }
    validate(results)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    write_report(results, out)
    return results


# --------------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------------
def _fmt(a: dict) -> str:
    if a["iqm"] is None:
        return "n/a"
    digits = 3 if abs(a["iqm"]) < 10 else 1
    return f"{a['iqm']:.{digits}f} [{a['ci_low']:.{digits}f}, {a['ci_high']:.{digits}f}]"


def final_table(results: dict) -> str:
    """Markdown: one row per (env, scenario, metric), one column per algorithm: IQM [95% CI] (seeds)."""
    algos = sorted(results["aggregates"])
    rows = ["| env | metric | " + " | ".join(algos) + " |", "|---|---|" + "---|" * len(algos)]
    envs = sorted({e for a in algos for e in results["aggregates"][a]})
    for env_id in envs:
        keys = sorted({k for a in algos for k in results["aggregates"][a].get(env_id, {})},
                      key=lambda k: (k in RUN_METRICS, k))
        for k in keys:
            cells = []
            for a in algos:
                agg = results["aggregates"][a].get(env_id, {}).get(k)
                cells.append("-" if agg is None else f"{_fmt(agg)} ({agg['n_seeds']})")
            rows.append(f"| {env_id} | {k} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def runs_table(results: dict) -> str:
    rows = ["| algo | env | seed | env steps | wall time s | steps/s | resumed from | final eval return |",
            "|---|---|---|---|---|---|---|---|"]
    for r in results["runs"]:
        ret = r["final_eval_return"]
        rows.append(f"| {r['algo']} | {r['env_id']} | {r['seed']} | {r['env_steps']} | {r['wall_time_s']:.0f} | "
                    f"{r['steps_per_s']:.0f} | {r['resumed_from_steps'] or '-'} | "
                    f"{'n/a' if ret is None else f'{ret:.1f}'} |")
    return "\n".join(rows)


def _band(series: list[list[float | None]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per x: IQM and its 95% interval over seeds (seeds missing a value are left out)."""
    mid, lo, hi = [], [], []
    for vals in series:
        a = iqm_ci(vals, reps=500)
        mid.append(np.nan if a["iqm"] is None else a["iqm"])
        lo.append(np.nan if a["ci_low"] is None else a["ci_low"])
        hi.append(np.nan if a["ci_high"] is None else a["ci_high"])
    return np.array(mid), np.array(lo), np.array(hi)


def plot_curves(results: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    envs = sorted({r["env_id"] for r in results["runs"]})
    for env_id in envs:
        sc = CURVE_SCENARIO[env_id]
        keys = ["eval_return"] + [f"{sc}/{m}" for m in scenario_metrics(sc)[:4]]
        fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3.2))
        for algo in sorted({r["algo"] for r in results["runs"] if r["env_id"] == env_id}):
            group = [r for r in results["runs"] if r["env_id"] == env_id and r["algo"] == algo]
            for ax, key in zip(axes, keys):
                xs = sorted({p["env_steps"] for r in group for p in r["curve"] if p.get(key) is not None})
                if not xs:
                    continue
                per_x = [[next((p.get(key) for p in r["curve"] if p["env_steps"] == x), None) for r in group]
                         for x in xs]
                mid, lo, hi = _band(per_x)
                ax.plot(xs, mid, marker="o", markersize=3, label=f"{algo} ({len(group)} seeds)")
                ax.fill_between(xs, lo, hi, alpha=0.25)
        for ax, key in zip(axes, keys):
            ax.set_title(key, fontsize=9)
            ax.set_xlabel("env steps")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.suptitle(f"{env_id}: IQM over seeds, 95% bootstrap interval", fontsize=10)
        fig.tight_layout()
        path = out / f"curves-{env_id}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def write_report(results: dict, out: Path) -> Path:
    plots = plot_curves(results, out)
    cfg = results["config"]
    import os

    schema_doc = Path(__file__).resolve().parents[1] / "docs" / "rl-benchmark" / "SCHEMA.md"
    schema_link = Path(os.path.relpath(schema_doc, out.resolve())).as_posix() if schema_doc.exists() else None
    text = [
        "# RL benchmark: SB3 algorithms from scratch",
        "",
        f"Written by `wheelleg rl-benchmark` ({results['created']}); the data is in [`results.json`](results.json) "
        + (f"(schema: [`SCHEMA.md`]({schema_link})). " if schema_link else "(schema: train/rl_benchmark_schema.json). ")
        + "Each cell: the interquartile mean over seeds [95% stratified "
        "bootstrap interval] (number of seeds). Final policies are scored on every scenario of their env "
        f"({', '.join(f'{e}: ' + ', '.join(s) for e, s in FINAL_SCENARIOS.items())}); "
        "`settle_ratio_0p2deg` is the episodes' summed time to settle within 0.2 deg over their summed speed-limit "
        "minimum times (1.0 is the fastest possible; an episode that never settles counts its whole duration).",
        "",
        f"Configuration: algorithms {cfg['algos']}, envs {cfg['env_ids']}, seeds {cfg['seeds']}, "
        f"{cfg['timesteps'] or 'the YAML n_timesteps'} env steps per run"
        + (f", each scored at its checkpoint of {cfg['at_steps']} env steps" if cfg.get("at_steps") else "")
        + ", hyper-parameter overrides "
        f"{cfg['hyperparams'] or 'none'}, env overrides {cfg['env_kwargs'] or 'none'}.",
        "",
        "## Final table",
        "",
        final_table(results),
        "",
        "## Runs",
        "",
        runs_table(results),
        "",
        "## Learning curves",
        "",
        *[f"![{p.stem}]({p.name})" for p in plots],
        "",
    ]
    path = out / "README.md"
    path.write_text("\n".join(text))
    return path


# --------------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------------
def _cli(args: argparse.Namespace) -> int:
    from wheelleg_env.literal import parse_kv

    cfg = BenchmarkConfig(
        algos=tuple(args.algos), env_ids=tuple(args.envs), seeds=tuple(args.seeds), timesteps=args.timesteps,
        root=args.root, out=args.out, eval_freq=args.eval_freq, eval_episodes=args.eval_episodes,
        checkpoint_freq=args.checkpoint_freq, final_episodes=args.final_episodes, train=not args.no_train,
        curves=not args.no_curves, vec_env=args.vec_env, torch_threads=args.torch_threads, at_steps=args.at_steps,
        hyperparams=parse_kv(args.hyperparams, "hyperparams"), env_kwargs=parse_kv(args.env_kwargs, "env-kwargs"),
        merge=tuple(args.merge or ()),
    )
    from wheelleg.eval.executor import ray_options

    results = run_benchmark(cfg, ray=ray_options(args, str(Path(cfg.root) / ".ray-jobs")))
    print(final_table(results))
    print(f"wrote {Path(cfg.out) / 'results.json'} and {Path(cfg.out) / 'README.md'}")
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("rl-benchmark", help="seeds x algorithms x envs from scratch, IQM with intervals")
    p.add_argument("--algos", nargs="+", default=["ppo"], metavar="ALGO", help="ppo, sac, td3, tqc (default ppo)")
    p.add_argument("--envs", nargs="+", default=["WheelLeg-InSitu-v0"], metavar="ENV",
                   help=f"env ids (default WheelLeg-InSitu-v0); allowed: {', '.join(FINAL_SCENARIOS)}")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4], help="training seeds (default 0-4)")
    p.add_argument("--timesteps", type=int, help="env steps per run (default: the YAML's n_timesteps)")
    p.add_argument("--root", default="runs/rl-benchmark", help="where the runs live (default runs/rl-benchmark)")
    p.add_argument("--out", default="docs/rl-benchmark", help="report folder (default docs/rl-benchmark)")
    p.add_argument("--eval-freq", type=int, default=10_240, help="env steps between eval-return points")
    p.add_argument("--eval-episodes", type=int, default=4, help="episodes per eval-return point")
    p.add_argument("--checkpoint-freq", type=int, default=20_480,
                   help="env steps between checkpoints (resume points, curve points); a multiple of PPO's rollout")
    p.add_argument("--final-episodes", type=int, help="episodes of hills / insitu-random at the end (default 20)")
    p.add_argument("--no-train", action="store_true", help="only evaluate and report the runs there are")
    p.add_argument("--at-steps", type=int, metavar="N",
                   help="score every run at its checkpoint of N env steps (a common budget; runs short of it are "
                        "left out), not its final model")
    p.add_argument("--no-curves", action="store_true", help="no checkpoint evaluations (eval return only)")
    p.add_argument("--vec-env", choices=["dummy", "subproc"], default="dummy")
    p.add_argument("--torch-threads", type=int, default=1, help="torch threads per run (default 1)")
    p.add_argument("--hyperparams", nargs="*", metavar="K=V", help="model hyper-parameters over the YAML's")
    p.add_argument("--env-kwargs", nargs="*", metavar="K=V", help="env kwargs over the YAML's (training env)")
    p.add_argument("--merge", nargs="+", metavar="RESULTS_JSON",
                   help="results.json files whose runs join the report where the root has no finished run of the "
                        "same algorithm, env and seed (runs of other machines or of folders that are gone)")
    from wheelleg.eval.executor import add_ray_arguments

    add_ray_arguments(p, "ROOT/.ray-jobs (ROOT, the runs' folders and checkpoints, must be shared by the nodes too)")
    p.set_defaults(func=_cli)
