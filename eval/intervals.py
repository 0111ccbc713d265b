"""Intervals for seeded scenarios: per metric, the mean over seeds with a 95% bootstrap confidence interval, and
between each pair of controllers, the per-seed win counts.

A seeded scenario (``hills``, ``insitu-random``, ``field-suite``; :data:`wheelleg.eval.scenarios.SEEDED_SCENARIOS`) draws
its episodes from seeds, so its summary is an estimate over a population of fields or starts. For each metric
of :data:`INTERVAL_METRICS` we report the mean of the per-episode values and a 95% interval for it from
``scipy.stats.bootstrap`` (percentile method, :data:`N_RESAMPLES` resamples, a fixed random state so a report
is reproducible; the percentile method rather than BCa because BCa is undefined when the values tie, which
happens, e.g. for virtual-leg times of zero). With one episode, or all values equal, the interval is the value.

Win counts compare two controllers episode by episode (the same seed, so the same field): for a metric where
lower is better (all of :data:`INTERVAL_METRICS`), controller A wins a seed when its value is lower by more
than :data:`TIE_TOLERANCE` (relative), B wins when B's is, else it is a tie.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from scipy import stats

#: Metrics that get intervals and win counts (all: lower is better).
INTERVAL_METRICS: tuple[str, ...] = (
    "max_abs_pitch_deg",
    "max_abs_roll_deg",
    "rms_pitch_deg",
    "rms_roll_deg",
    "virtual_leg_time_s",
)
#: Metrics where higher is better (a win is the higher value): the in-situ success rate.
HIGHER_IS_BETTER: frozenset[str] = frozenset({"leveled_by_3s"})
CONFIDENCE = 0.95
N_RESAMPLES = 2000
RANDOM_STATE = 0
#: Two values within this fraction of the larger one (or both below 1e-12) tie.
TIE_TOLERANCE = 1e-6


def bootstrap_interval(values: Sequence[float]) -> dict[str, Any]:
    """Mean of ``values`` (None skipped) and its 95% bootstrap interval: ``{"mean", "low", "high", "n"}``."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"mean": None, "low": None, "high": None, "n": 0}
    mean = float(v.mean())
    if v.size == 1 or np.all(v == v[0]):
        return {"mean": mean, "low": mean, "high": mean, "n": int(v.size)}
    res = stats.bootstrap(
        (v,), np.mean, confidence_level=CONFIDENCE, n_resamples=N_RESAMPLES, method="percentile",
        random_state=np.random.default_rng(RANDOM_STATE),
    )  # fmt: skip
    ci = res.confidence_interval
    return {"mean": mean, "low": float(ci.low), "high": float(ci.high), "n": int(v.size)}


def intervals(result: Any, metrics: Sequence[str] = INTERVAL_METRICS) -> dict[str, dict[str, Any]]:
    """Per metric, :func:`bootstrap_interval` over the episodes of an :class:`~wheelleg.eval.runner.EvalResult`."""
    return {m: bootstrap_interval([e.metrics.get(m) for e in result.episodes]) for m in metrics}


def _wins(a: float | None, b: float | None) -> int:
    """+1 if a is lower (better), -1 if b is, 0 for a tie or a missing value."""
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
        return 0
    scale = max(abs(a), abs(b))
    if scale < 1e-12 or abs(a - b) <= TIE_TOLERANCE * scale:
        return 0
    return 1 if a < b else -1


def _num(v: Any) -> float | None:
    """A metric's value as a number (a success flag as 0 or 1)."""
    return None if v is None else float(v)


def win_counts(results: Sequence[Any], metrics: Sequence[str] = INTERVAL_METRICS) -> list[dict[str, Any]]:
    """Between each pair of results (controllers) on the same scenario, per metric: seeds each one wins, ties.

    Episodes are matched by name (the seed); returns ``[{"a", "b", "metric", "a_wins", "b_wins", "ties",
    "seeds"}, ...]`` for every pair in the order given.
    """
    out = []
    for i, ra in enumerate(results):
        for rb in results[i + 1 :]:
            eb = {e.spec.name: e for e in rb.episodes}
            common = [(e, eb[e.spec.name]) for e in ra.episodes if e.spec.name in eb]
            for m in metrics:
                sign = -1 if m in HIGHER_IS_BETTER else 1
                w = [sign * _wins(_num(x.metrics.get(m)), _num(y.metrics.get(m))) for x, y in common]
                out.append({
                    "a": ra.controller, "b": rb.controller, "metric": m, "a_wins": w.count(1),
                    "b_wins": w.count(-1), "ties": w.count(0), "seeds": len(common),
                })  # fmt: skip
    return out


def fmt_interval(iv: dict[str, Any], digits: int = 3) -> str:
    """``mean [low, high]`` with ``digits`` significant digits (``-`` when there is no value)."""
    if iv.get("mean") is None:
        return "-"

    def f(x: float) -> str:
        return f"{x:.{digits}g}"

    if iv["low"] == iv["high"]:
        return f(iv["mean"])
    return f"{f(iv['mean'])} [{f(iv['low'])}, {f(iv['high'])}]"


_LABELS = {
    "max_abs_pitch_deg": "max pitch, deg",
    "max_abs_roll_deg": "max roll, deg",
    "rms_pitch_deg": "RMS pitch, deg",
    "rms_roll_deg": "RMS roll, deg",
    "virtual_leg_time_s": "virtual-leg time, s",
    "final_window_abs_pitch_deg": "final |pitch| (last 1 s), deg",
    "final_window_abs_roll_deg": "final |roll| (last 1 s), deg",
    "settle_time_1deg_s": "time to within 1 deg, s",
    "leveled_by_3s": "success rate (within 1 deg by 3 s)",
}


def interval_table(results: Sequence[Any], metrics: Sequence[str] = INTERVAL_METRICS) -> str:
    """Markdown: one row per metric, one column per controller, ``mean [95% CI]`` over the seeds."""
    head = "| metric (mean over seeds [95% bootstrap CI]) | " + " | ".join(r.controller for r in results) + " |"
    lines = [head, "|---" * (len(results) + 1) + "|"]
    ivs = [intervals(r, metrics) for r in results]
    for m in metrics:
        lines.append(f"| {_LABELS.get(m, m)} | " + " | ".join(fmt_interval(iv[m]) for iv in ivs) + " |")
    return "\n".join(lines)


def win_table(results: Sequence[Any], metrics: Sequence[str] = INTERVAL_METRICS) -> str:
    """Markdown: per pair of controllers, ``A wins - B wins (ties)`` over the seeds, per metric."""
    rows = win_counts(results, metrics)
    pairs: dict[tuple[str, str], dict[str, dict[str, Any]]] = {}
    for r in rows:
        pairs.setdefault((r["a"], r["b"]), {})[r["metric"]] = r
    lines = ["| A vs B (seeds A wins - B wins, ties) | " + " | ".join(_LABELS.get(m, m) for m in metrics) + " |",
             "|---" * (len(metrics) + 1) + "|"]
    for (a, b), by_m in pairs.items():
        cells = [f"{by_m[m]['a_wins']} - {by_m[m]['b_wins']}" + (f" ({by_m[m]['ties']})" if by_m[m]["ties"] else "")
                 for m in metrics]
        lines.append(f"| {a} vs {b} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
