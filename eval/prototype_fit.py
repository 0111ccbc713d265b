"""``wheelleg prototype-fit``: the paper's prototype reproduced, its Table 3 side by side with the simulation.

The paper levels its prototype in situ from five tilts (Table 3) and reports, per trial, the pitch and roll left
after levelling and the levelling time: a mean of 0.8 deg pitch, about 1.0 deg roll and 1.2 s. This module runs
a controller on those five tilts under a realism preset, each over many seeds (each seed a draw of the preset's
ranges: another sensor bias, another cylinder play, ...), and reads the same three figures:

* **final pitch and roll**: the body's true attitude over the episode's last second (its mean), as an external
  inclinometer would measure it; the paper measured the body, so a bias of the robot's own attitude sensor,
  which the controller cannot see, shows in it;
* **levelling time**: from the start until the body has reached the attitude it ends at, and stays there (each
  axis within :data:`TIME_BAND_DEG` of its final value from then to the end): the time the levelling takes,
  whatever error it leaves (a sensor's bias, the cylinders' play). The speed limit bounds it from below (:func:`wheelleg.bounds.insitu_min_time_s`: the least time in which the cylinders can
  make the level body's lengths from the start's).

:func:`fit` fits the preset's attitude-sensor bias (the one parameter that sets the error left after
levelling: the controller levels what it reads) to the paper's mean errors by least squares over simulated runs
on common seeds, and reports the fit trial by trial. The paper's times are not fitted: they lie below what
30 mm/s cylinders allow (see :func:`time_verdict`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from wheelleg.eval.report import PAPER_TABLE3, PAPER_TABLE3_MEAN
from wheelleg.eval.scenarios import TABLE3_CASES, EpisodeSpec, Scenario

#: Band (deg) about the final attitude within which the levelling counts as done.
TIME_BAND_DEG = 0.5
#: The window (s) at an episode's end whose mean true attitude is its final error.
FINAL_WINDOW_S = 1.0
#: The in-situ episode's length for the fit (s): levelling ends within 2.5 s at the speed limit.
EPISODE_S = 5.0
#: Seeds of the fit's runs: disjoint from training's (below 1000) and from the evaluation's (1000 up).
FIT_SEED_BASE = 5000


def table3_scenario(realism: Any, seeds: Sequence[int], episode_s: float = EPISODE_S) -> Scenario:
    """The five Table 3 starts, each once per seed, under ``realism`` (a preset name, file or Realism). Each (trial,
    seed) resets with a seed of its own (``8 * seed + trial``), so no two trials share a draw."""
    eps = tuple(EpisodeSpec(f"{case}/s{seed}", reset_seed=8 * int(seed) + i, reset_options={"case": case})
                for i, case in enumerate(TABLE3_CASES) for seed in seeds)
    return Scenario("insitu-table3-prototype", "insitu", "WheelLeg-InSitu-v0",
                    {"case": TABLE3_CASES[0], "duration_s": float(episode_s), "realism": realism}, eps,
                    f"the five Table 3 starts x {len(seeds)} seeds, the robot as built")


def episode_figures(trace: Any, dt_s: float) -> dict[str, float]:
    """An episode's final pitch and roll (deg, mean over the last :data:`FINAL_WINDOW_S`) and levelling time (s)."""
    n = max(1, int(round(FINAL_WINDOW_S / dt_s)))
    pitch = float(np.degrees(np.mean(trace.pitch_rad[-n:])))
    roll = float(np.degrees(np.mean(trace.roll_rad[-n:])))
    off = np.maximum(np.abs(np.degrees(trace.pitch_rad) - pitch), np.abs(np.degrees(trace.roll_rad) - roll))
    outside = np.nonzero(off > TIME_BAND_DEG)[0]
    t = float(trace.time_s[outside[-1] + 1]) if outside.size and outside[-1] + 1 < len(off) else (
        0.0 if not outside.size else math.nan)
    return {"pitch_deg": pitch, "roll_deg": roll, "time_s": t}


def run_table3(controller: Any, realism: Any, seeds: Sequence[int], episode_s: float = EPISODE_S,
               progress: bool = False) -> dict[str, dict[str, np.ndarray]]:
    """Per Table 3 case, the figures of every seed (arrays over seeds), with the speed-limit minimum time."""
    from wheelleg.eval.runner import evaluate

    res = evaluate(controller, table3_scenario(realism, seeds, episode_s), progress=progress)
    dt = float(res.robot.control_period_s)
    out: dict[str, dict[str, list[float]]] = {c: {"pitch_deg": [], "roll_deg": [], "time_s": [], "min_time_s": []}
                                              for c in TABLE3_CASES}
    for ep in res.episodes:
        case = ep.spec.name.split("/")[0]
        for k, v in episode_figures(ep.trace, dt).items():
            out[case][k].append(v)
        out[case]["min_time_s"].append(float(ep.metrics.get("min_time_s") or math.nan))
    return {c: {k: np.asarray(v) for k, v in d.items()} for c, d in out.items()}


def _mean_finite(x: np.ndarray) -> float:
    """The mean of the finite values (an episode that never stays within the band has no time)."""
    x = np.asarray(x, dtype=float)
    return float(np.mean(x[np.isfinite(x)])) if np.any(np.isfinite(x)) else math.nan


def summary(runs: dict[str, dict[str, np.ndarray]]) -> dict[str, Any]:
    """Mean |final pitch|, |final roll| and time, over every case and seed, with each case's means."""
    per_case = {c: {"abs_pitch_deg": float(np.mean(np.abs(d["pitch_deg"]))),
                    "abs_roll_deg": float(np.mean(np.abs(d["roll_deg"]))),
                    "time_s": _mean_finite(d["time_s"]), "unsettled": int(np.sum(~np.isfinite(d["time_s"]))),
                    "min_time_s": float(np.nanmean(d["min_time_s"])),
                    "seeds": int(d["pitch_deg"].size)} for c, d in runs.items()}
    allv = {k: np.concatenate([d[k] for d in runs.values()]) for k in ("pitch_deg", "roll_deg", "time_s")}
    return {"abs_pitch_deg": float(np.mean(np.abs(allv["pitch_deg"]))),
            "abs_roll_deg": float(np.mean(np.abs(allv["roll_deg"]))),
            "time_s": _mean_finite(allv["time_s"]),
            "unsettled": int(np.sum(~np.isfinite(allv["time_s"]))),
            "min_time_s": float(np.mean([v["min_time_s"] for v in per_case.values()])),
            "per_case": per_case}


def time_verdict(s: dict[str, Any]) -> str:
    """What the paper's levelling times imply against the speed limit, in words."""
    paper = PAPER_TABLE3_MEAN["time_s"]
    lo = s["min_time_s"]
    return (f"the paper's mean levelling time {paper:g} s is {lo - paper:.2f} s below the speed-limit minimum "
            f"({lo:.2f} s at 30 mm/s, the least time in which the cylinders can make the level body's lengths): "
            f"no plausible cylinder reproduces it; it would need cylinders about {lo / paper:.1f}x faster "
            f"({30 * lo / paper:.0f} mm/s), or a time read to a looser end (e.g. within 2-3 deg of level)")


def fit(controller: Any = "exact", base: Any = "prototype", seeds: Sequence[int] | None = None,
        episode_s: float = EPISODE_S, progress: bool = False) -> dict[str, Any]:
    """Fit ``base``'s attitude-sensor bias (``imu_bias_rad``, the largest bias a draw may have) to Table 3's mean
    final errors, by least squares over ``controller``'s runs on the same seeds at each trial value.

    The objective, ``(mean |pitch| - 0.8)^2 + (mean |roll| - 1.0)^2``, is a smooth function of the bias on common
    seeds (each seed draws the same bias direction, scaled); scipy's bounded scalar minimiser finds it. Returns the
    fitted preset (:class:`~wheelleg_env.realism.Realism`), the fitted value, the summaries and every trial."""
    from scipy.optimize import minimize_scalar

    from wheelleg_env.realism import PLAUSIBLE, resolve

    base_r = resolve(base)
    seeds = list(seeds) if seeds is not None else list(range(FIT_SEED_BASE, FIT_SEED_BASE + 20))
    targets = np.array([PAPER_TABLE3_MEAN["final_abs_pitch_deg"], PAPER_TABLE3_MEAN["final_abs_roll_deg"]])
    trials: list[dict[str, Any]] = []
    lo, hi = PLAUSIBLE["imu_bias_rad"]

    def with_bias(b_rad: float):  # each draw's roll and pitch bias uniform in [-b, b] (nominal b)
        p = base_r.params["imu_bias_rad"]
        return dataclasses.replace(base_r, params={**base_r.params, "imu_bias_rad": dataclasses.replace(
            p, value=float(b_rad), low=0.0, high=float(b_rad))})

    def objective(b_deg: float) -> float:
        s = summary(run_table3(controller, with_bias(math.radians(b_deg)), seeds, episode_s, progress))
        got = np.array([s["abs_pitch_deg"], s["abs_roll_deg"]])
        cost = float(np.sum((got - targets) ** 2))
        trials.append({"imu_bias_deg": float(b_deg), "abs_pitch_deg": got[0], "abs_roll_deg": got[1], "cost": cost})
        return cost

    best = minimize_scalar(objective, bounds=(0.0, math.degrees(hi)), method="bounded",
                           options={"xatol": 0.02, "maxiter": 12})
    if not best.success:
        raise RuntimeError(f"the prototype fit did not converge ({best.message}); no preset written")
    fitted = with_bias(math.radians(float(best.x)))
    fitted = dataclasses.replace(fitted, name=f"{base_r.name}-fit", params={
        **fitted.params, "imu_bias_rad": dataclasses.replace(
            fitted.params["imu_bias_rad"], source=f"fitted to Table 3's mean final errors ({controller}, "
                                                 f"{len(seeds)} seeds x 5 trials, eval/prototype_fit.py)")})
    return {"controller": str(controller), "seeds": seeds, "imu_bias_deg": float(best.x), "trials": trials,
            "realism": fitted}


def side_by_side(s: dict[str, Any]) -> str:
    """Table 3 and the simulation's means, trial by trial (markdown)."""
    rows = ["| trial | paper pitch / roll after, deg | sim mean abs pitch / roll, deg | paper time s | sim time s "
            "(speed-limit min) | seeds |", "|---|---|---|---|---|---|"]
    for case, (p, r, t) in PAPER_TABLE3.items():
        c = s["per_case"][case]
        unsettled = f", {c['unsettled']} never within {TIME_BAND_DEG:g} deg of its end" if c["unsettled"] else ""
        rows.append(f"| {case} | {p:+.1f} / {r:+.1f} | {c['abs_pitch_deg']:.2f} / {c['abs_roll_deg']:.2f} | {t:.1f} | "
                    f"{c['time_s']:.2f} ({c['min_time_s']:.2f}) | {c['seeds']}{unsettled} |")
    m = PAPER_TABLE3_MEAN
    rows.append(f"| mean | {m['final_abs_pitch_deg']:.1f} / {m['final_abs_roll_deg']:.1f} (abs) | "
                f"{s['abs_pitch_deg']:.2f} / {s['abs_roll_deg']:.2f} | {m['time_s']:.1f} | {s['time_s']:.2f} "
                f"({s['min_time_s']:.2f}) | |")
    return "\n".join(rows)


def _run(args: argparse.Namespace) -> int:
    from wheelleg.learned.predictor import ControllerSpec

    spec = ControllerSpec.parse(args.controller)
    if args.seeds < 1 or args.seeds > 1000:
        raise ValueError(f"--seeds must be in [1, 1000]; got {args.seeds}")
    if args.out is not None and args.out.suffix not in (".yml", ".yaml"):
        raise ValueError(f"--out {args.out}: a preset file is .yml or .yaml")
    if args.out is not None and not args.out.parent.is_dir():
        raise ValueError(f"--out {args.out}: folder {args.out.parent} does not exist")
    seeds = range(FIT_SEED_BASE, FIT_SEED_BASE + args.seeds)
    report: dict[str, Any] = {"controller": spec.label, "realism": str(args.realism), "seeds": list(seeds)}
    realism = args.realism
    if args.fit:
        f = fit(spec.label, args.realism, seeds, progress=not args.no_progress)
        realism = f["realism"]
        report.update(imu_bias_deg=f["imu_bias_deg"], trials=f["trials"])
        print(f"fitted imu_bias_rad: {f['imu_bias_deg']:.3f} deg ({len(f['trials'])} trial values)")
    for name in [spec.label] + [c for c in args.check if c != spec.label]:
        s = summary(run_table3(name, realism, seeds, progress=not args.no_progress))
        report.setdefault("summaries", {})[name] = s
        print(f"\n{name} under {getattr(realism, 'name', realism)}, {len(seeds)} seeds per trial:\n")
        print(side_by_side(s))
    first = report["summaries"][spec.label]
    print(f"\nlevelling time: {time_verdict(first)}")
    report["time_verdict"] = time_verdict(first)
    if args.out is not None:
        from wheelleg_env.realism import resolve

        print(f"wrote {resolve(realism).to_yaml(args.out)}")
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=1, default=float))
        print(f"wrote {args.json}")
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "prototype-fit", help="the paper's prototype reproduced: Table 3 under a realism preset, side by side",
        description="Run a controller on Table 3's five tilts under a realism preset over many seeds and print the "
        "paper's figures beside the simulation's; --fit fits the attitude-sensor bias to Table 3's mean errors.",
    )
    p.add_argument("--controller", default="paper", help="the controller (default paper, the paper's own)")
    p.add_argument("--check", nargs="*", default=["nsga2"], metavar="C", help="other controllers to report (nsga2)")
    p.add_argument("--realism", default="prototype", metavar="PRESET", help="the preset (default prototype)")
    p.add_argument("--seeds", type=int, default=20, help="seeds per trial (default 20)")
    p.add_argument("--fit", action="store_true", help="fit imu_bias_rad to Table 3's mean errors first")
    p.add_argument("--out", type=Path, default=None, metavar="FILE.yml", help="write the (fitted) preset")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="the figures as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_run)
