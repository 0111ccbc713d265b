"""Benchmark metrics: per-episode numbers from a :class:`~wheelleg.eval.trace.Trace`, and their summary over episodes.

Every metric name carries its unit (``_deg``, ``_s``, ``_ms``, ``_mm``, ``_m``, ``_n``); radians and metres are
converted to degrees and millimetres here, once. A metric that cannot be computed (no bound available, a trial
that never settles) is ``None``.

Per episode (:func:`episode_metrics`), for every scenario:

=================================  =============================================================================
``max_abs_pitch_deg``, ``..roll``  largest true |pitch|, |roll| over the episode (the reset row included)
``rms_pitch_deg``, ``rms_roll_deg`` root mean square of the true pitch, roll over all rows
``bound_max_abs_pitch_deg`` ...    the same two statistics of the tilt bound (the smallest |pitch|, |roll| the
                                   stroke allows on the ground under the wheels, ``wheelleg.bounds.stroke``)
``max_pitch_above_bound_deg`` ...  largest (|pitch| - bound) over the episode: the error the controller adds
``bound_speed_max_abs_pitch_deg``  course episodes: the speed-and-stroke bound of the whole run, the smallest max
 ``..roll``, ``bound_speed_rms_*`` |pitch| / |roll| (and RMS with the maxima held) over all cylinder trajectories
                                   within the speed limit and the stroke (``wheelleg.bounds.speed_stroke``, computed by
                                   ``wheelleg.eval.course_bounds`` and added by the runner; None where infeasible)
``virtual_leg_time_s``             time during which at least one leg is a virtual leg
``virtual_leg_count``              number of virtual-leg events (0 -> 1 edges of the flags, summed over legs)
``min_wheel_force_n``              smallest wheel load of any wheel
``max_com_height_m``               largest centre-of-mass height
``cylinder_travel_mm``             total cylinder travel, sum over legs of sum |dL|
``step_time_p50_ms``, ``..p95_ms`` median and 95th percentile of the controller's predict time per step
``distance_m``                     distance driven along x
``duration_s``, ``steps``          sim time and control steps of the episode
``tip_over``                       the episode ended with a tip-over (|roll| or |pitch| > 45 deg)
``body_strike``                    the episode ended with the body box touching the ground
``mpc_fallback_count``             ``mpc`` only: steps whose QP was not solved (the last feasible plan's move
                                   applied instead); ``mpc_solve_count`` the steps solved, ``mpc_backup_count``
                                   those of them that OSQP left to Clarabel (the runner adds a controller's
                                   ``run_stats()``); ``mpc_anticipate_count`` (with ``anticipate_demand`` set)
                                   the steps whose preview's demand crossed it
=================================  =============================================================================

In situ only (``kind="insitu"``): ``start_pitch_deg``, ``start_roll_deg``; ``settle_time_1deg_s`` and
``settle_time_0p2deg_s`` (first time after which both |pitch| and |roll| stay within +-1.0 / +-0.2 deg to the
episode's end; ``None`` if the last row is outside); ``final_abs_pitch_deg``, ``final_abs_roll_deg`` (the last
row); ``min_time_s`` (the shortest time the cylinder speed limit allows from the start lengths to exactly level;
a settle time within a tolerance may come in slightly under it).

The summary over episodes (:func:`summarize`) follows :data:`AGGREGATION`: the worst case of extremes (max of
maxes, min of minima), the mean of per-episode averages and amounts (RMS, times, counts, travel, distance), the
step-time percentiles over all steps of all episodes pooled, ``tip_over`` (``body_strike``) if any episode
ended so, with ``tip_over_count`` (``body_strike_count``) episodes; ``episodes_count``. In situ also
``settle_time_*_max_s`` (the slowest settled trial), ``unsettled_*_count`` (trials that never settled; the
mean settle time is over the settled ones) and ``final_abs_*_max_deg``.
"""

from __future__ import annotations

import math
from typing import Any, Literal, Sequence

import numpy as np

from wheelleg.eval.trace import Trace

ScenarioKind = Literal["course", "insitu"]

#: Leveling tolerances of the in-situ settle times (deg) and the metric name suffix of each.
SETTLE_TOLERANCES_DEG: dict[str, float] = {"1deg": 1.0, "0p2deg": 0.2}
#: In situ: the window (s) at a trial's end whose mean attitude is its final error (``final_window_abs_*_deg``).
FINAL_WINDOW_S = 1.0
#: In situ: a trial succeeds when it is within 1 deg, for good, by this time (s) (``leveled_by_3s``).
SUCCESS_BY_S = 3.0

#: How each per-episode metric becomes a summary value: max, min, mean, sum, any, pooled (over all steps).
AGGREGATION: dict[str, str] = {
    "max_abs_pitch_deg": "max",
    "max_abs_roll_deg": "max",
    "rms_pitch_deg": "mean",
    "rms_roll_deg": "mean",
    "bound_max_abs_pitch_deg": "max",
    "bound_max_abs_roll_deg": "max",
    "bound_rms_pitch_deg": "mean",
    "bound_rms_roll_deg": "mean",
    "max_pitch_above_bound_deg": "max",
    "max_roll_above_bound_deg": "max",
    "bound_speed_max_abs_pitch_deg": "max",
    "bound_speed_max_abs_roll_deg": "max",
    "bound_speed_rms_pitch_deg": "mean",
    "bound_speed_rms_roll_deg": "mean",
    "virtual_leg_time_s": "mean",
    "virtual_leg_count": "mean",
    "min_wheel_force_n": "min",
    "max_com_height_m": "max",
    "cylinder_travel_mm": "mean",
    "step_time_p50_ms": "pooled",
    "step_time_p95_ms": "pooled",
    "distance_m": "mean",
    "duration_s": "mean",
    "steps": "sum",
    "tip_over": "any",
    "body_strike": "any",
    # controller counts (Controller.run_stats): mpc's solver fall-backs, solves, backup solves and anticipation steps
    "mpc_fallback_count": "sum",
    "mpc_solve_count": "sum",
    "mpc_backup_count": "sum",
    "mpc_anticipate_count": "sum",
    # in situ (the trials' start_pitch_deg / start_roll_deg stay per episode: their mean means nothing)
    "settle_time_1deg_s": "mean",
    "settle_time_0p2deg_s": "mean",
    "final_abs_pitch_deg": "mean",
    "final_abs_roll_deg": "mean",
    "final_window_abs_pitch_deg": "mean",
    "final_window_abs_roll_deg": "mean",
    "leveled_by_3s": "mean",
    "min_time_s": "mean",
}


# --------------------------------------------------------------------------------------------------
# elementary metrics on arrays
# --------------------------------------------------------------------------------------------------
def _deg(x_rad: np.ndarray | float) -> np.ndarray:
    return np.degrees(np.asarray(x_rad, dtype=float))


def _finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def max_abs_deg(angle_rad: np.ndarray) -> float | None:
    """Largest |angle| (deg); None when nothing is finite (e.g. a bound that is not available)."""
    a = np.abs(_deg(angle_rad))
    return _finite_or_none(float(np.nanmax(a))) if np.any(np.isfinite(a)) else None


def rms_deg(angle_rad: np.ndarray) -> float | None:
    """Root mean square of an angle (deg) over its finite samples; None when none is finite."""
    a = _deg(angle_rad)
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a * a))) if a.size else None


def max_above_bound_deg(angle_rad: np.ndarray, bound_rad: np.ndarray) -> float | None:
    """Largest (|angle| - bound) over the samples where the bound is known (deg)."""
    d = np.abs(_deg(angle_rad)) - _deg(bound_rad)
    d = d[np.isfinite(d)]
    return float(d.max()) if d.size else None


def settle_time_s(time_s: np.ndarray, pitch_rad: np.ndarray, roll_rad: np.ndarray, tol_deg: float) -> float | None:
    """First time after which both |pitch| and |roll| stay within ``tol_deg`` to the end of the trace (s).

    The time of the first row of the final run of rows inside the tolerance; ``None`` when the last row is
    outside (the trial never settled). Row 0 is time 0, so a trace that starts inside and stays settles at 0.
    """
    inside = (np.abs(_deg(pitch_rad)) <= tol_deg) & (np.abs(_deg(roll_rad)) <= tol_deg)
    if inside.size == 0 or not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    first = int(outside[-1]) + 1 if outside.size else 0
    return float(time_s[first])


def final_window_abs_deg(time_s: np.ndarray, angle_rad: np.ndarray, window_s: float = FINAL_WINDOW_S) -> float | None:
    """|mean| of an angle over the last ``window_s`` of a trace (deg): the error an in-situ trial ends with, read
    as the mean attitude once the levelling is over (a single last row would also read the sensor's noise and
    the limit cycle's phase at the end). ``None`` for an empty trace."""
    if len(time_s) == 0:
        return None
    tail = np.asarray(time_s) >= float(time_s[-1]) - window_s
    return float(abs(np.mean(_deg(np.asarray(angle_rad)[tail]))))


def cylinder_travel_mm(cylinder_length_m: np.ndarray) -> float:
    """Total distance travelled by the four cylinders, sum over legs of sum |dL| (mm)."""
    L = np.asarray(cylinder_length_m, dtype=float)
    return float(np.abs(np.diff(L, axis=0)).sum() * 1e3) if len(L) > 1 else 0.0


def virtual_leg_time_s(time_s: np.ndarray, virtual_leg: np.ndarray) -> float:
    """Time during which at least one leg is flagged a virtual leg (s): each row counts for the step before it."""
    t = np.asarray(time_s, dtype=float)
    if len(t) < 2:
        return 0.0
    any_flag = np.asarray(virtual_leg)[1:].max(axis=-1) > 0.5
    return float(np.diff(t)[any_flag].sum())


def virtual_leg_count(virtual_leg: np.ndarray) -> int:
    """Number of virtual-leg events: 0 -> 1 edges of each leg's flag, summed over legs (a flag set in row 0
    counts as one event)."""
    f = np.asarray(virtual_leg) > 0.5
    if f.size == 0:
        return 0
    padded = np.concatenate([np.zeros((1,) + f.shape[1:], dtype=bool), f], axis=0)
    return int((padded[1:] & ~padded[:-1]).sum())


def step_time_percentiles_ms(step_time_s: np.ndarray) -> tuple[float | None, float | None]:
    """(p50, p95) of the controller's predict time per step (ms), ignoring NaN (the reset row)."""
    s = np.asarray(step_time_s, dtype=float)
    s = s[np.isfinite(s)]
    if s.size == 0:
        return None, None
    p50, p95 = np.percentile(s, [50.0, 95.0]) * 1e3
    return float(p50), float(p95)


# --------------------------------------------------------------------------------------------------
# one episode, and the summary
# --------------------------------------------------------------------------------------------------
def episode_metrics(trace: Trace, kind: ScenarioKind, min_time_s: float | None = None) -> dict[str, Any]:
    """All metrics of one episode (see the module docstring); ``min_time_s`` only for ``kind="insitu"``."""
    if kind not in ("course", "insitu"):
        raise ValueError(f"kind must be 'course' or 'insitu'; got {kind!r}")
    p50, p95 = step_time_percentiles_ms(trace.step_time_s)
    m: dict[str, Any] = {
        "max_abs_pitch_deg": max_abs_deg(trace.pitch_rad),
        "max_abs_roll_deg": max_abs_deg(trace.roll_rad),
        "rms_pitch_deg": rms_deg(trace.pitch_rad),
        "rms_roll_deg": rms_deg(trace.roll_rad),
        "bound_max_abs_pitch_deg": max_abs_deg(trace.bound_pitch_rad),
        "bound_max_abs_roll_deg": max_abs_deg(trace.bound_roll_rad),
        "bound_rms_pitch_deg": rms_deg(trace.bound_pitch_rad),
        "bound_rms_roll_deg": rms_deg(trace.bound_roll_rad),
        "max_pitch_above_bound_deg": max_above_bound_deg(trace.pitch_rad, trace.bound_pitch_rad),
        "max_roll_above_bound_deg": max_above_bound_deg(trace.roll_rad, trace.bound_roll_rad),
        "virtual_leg_time_s": virtual_leg_time_s(trace.time_s, trace.virtual_leg),
        "virtual_leg_count": virtual_leg_count(trace.virtual_leg),
        "min_wheel_force_n": float(np.min(trace.wheel_force_n)),
        "max_com_height_m": float(np.max(trace.com_height_m)),
        "cylinder_travel_mm": cylinder_travel_mm(trace.cylinder_length_m),
        "step_time_p50_ms": p50,
        "step_time_p95_ms": p95,
        "distance_m": float(trace.distance_m[-1]),
        "duration_s": float(trace.time_s[-1] - trace.time_s[0]),
        "steps": trace.steps,
        "tip_over": trace.termination == "tip_over",
        "body_strike": trace.termination == "body_strike",
    }
    if kind == "insitu":
        m["start_pitch_deg"] = float(_deg(trace.pitch_rad[0]))
        m["start_roll_deg"] = float(_deg(trace.roll_rad[0]))
        for suffix, tol in SETTLE_TOLERANCES_DEG.items():
            m[f"settle_time_{suffix}_s"] = settle_time_s(trace.time_s, trace.pitch_rad, trace.roll_rad, tol)
        m["final_abs_pitch_deg"] = float(abs(_deg(trace.pitch_rad[-1])))
        m["final_abs_roll_deg"] = float(abs(_deg(trace.roll_rad[-1])))
        m["final_window_abs_pitch_deg"] = final_window_abs_deg(trace.time_s, trace.pitch_rad)
        m["final_window_abs_roll_deg"] = final_window_abs_deg(trace.time_s, trace.roll_rad)
        settled = m["settle_time_1deg_s"]
        m["leveled_by_3s"] = settled is not None and settled <= SUCCESS_BY_S
        m["min_time_s"] = _finite_or_none(min_time_s) if min_time_s is not None else None
    return m


def _aggregate(values: list[Any], rule: str) -> Any:
    vals = [v for v in values if v is not None]
    if not vals:
        return None
    if rule == "max":
        return float(max(vals))
    if rule == "min":
        return float(min(vals))
    if rule == "mean":
        return float(np.mean(vals))
    if rule == "sum":
        return type(vals[0])(sum(vals))
    if rule == "any":
        return bool(any(vals))
    raise ValueError(f"unknown aggregation rule {rule!r}")  # pragma: no cover


def summarize(episodes: Sequence[dict[str, Any]], step_time_s: Sequence[np.ndarray] = ()) -> dict[str, Any]:
    """Summary over episodes of :func:`episode_metrics` records, by :data:`AGGREGATION`.

    ``step_time_s``: the per-step predict times of every episode, pooled for the percentiles. Settle times are
    the mean over the episodes that settled; ``unsettled_*_count`` says how many did not.
    """
    summary: dict[str, Any] = {"episodes_count": len(episodes)}
    keys = [k for k in AGGREGATION if any(k in e for e in episodes)]
    for key in keys:
        rule = AGGREGATION[key]
        if rule == "pooled":
            continue
        summary[key] = _aggregate([e.get(key) for e in episodes], rule)
    pooled = np.concatenate([np.asarray(s, float) for s in step_time_s]) if len(step_time_s) else np.array([])
    summary["step_time_p50_ms"], summary["step_time_p95_ms"] = step_time_percentiles_ms(pooled)
    for key in ("tip_over", "body_strike"):
        summary[key] = bool(any(e.get(key) for e in episodes))
        summary[f"{key}_count"] = int(sum(bool(e.get(key)) for e in episodes))
    if any("settle_time_1deg_s" in e for e in episodes):
        for suffix in SETTLE_TOLERANCES_DEG:
            times = [e.get(f"settle_time_{suffix}_s") for e in episodes]
            summary[f"settle_time_{suffix}_max_s"] = _aggregate(times, "max")
            summary[f"unsettled_{suffix}_count"] = int(sum(t is None for t in times))
        summary["final_abs_pitch_max_deg"] = _aggregate([e.get("final_abs_pitch_deg") for e in episodes], "max")
        summary["final_abs_roll_max_deg"] = _aggregate([e.get("final_abs_roll_deg") for e in episodes], "max")
    return summary
