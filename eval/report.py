"""Text and markdown tables of evaluation results, beside the paper's own numbers (Fig. 15 and Table 3).

Every error is shown with the bound beside it: ``1.23 (0.85)`` is the controller's value and, in brackets, what
the hardware allows (the tilt bound on the course; the speed-limit minimum time in situ). On a course with its
speed-and-stroke bound computed, ``1.23 (0.85 / 1.10)`` has both: the stroke bound, then the bound of the whole
run with the cylinder speed limit in it (``wheelleg.bounds.speed_stroke``). Missing values print
as ``n/a``. The paper's numbers are quoted from its section 3.3 (Fig. 15) and section 4.3.2 (Table 3).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np

from wheelleg.eval.runner import EvalResult

#: Section 3.3 / Fig. 15: NSGA-II on the simulated course, largest pitch and roll errors (deg).
PAPER_COURSE_NSGA2_DEG: dict[str, float] = {"max_abs_pitch_deg": 1.08, "max_abs_roll_deg": 1.19}
#: Table 3 (prototype, in situ): trial -> (pitch after, roll after) in deg and the leveling time (s).
PAPER_TABLE3: dict[str, tuple[float, float, float]] = {
    "table3-1": (-0.7, 1.2, 1.3),
    "table3-2": (0.8, 1.5, 0.8),
    "table3-3": (-1.3, 0.9, 1.0),
    "table3-4": (1.1, -0.7, 1.4),
    "table3-5": (-0.2, 0.5, 1.6),
}
#: The paper's stated means of Table 3: leveling time 1.2 s, error after leveling 0.8 deg (pitch), ~1.0 (roll).
PAPER_TABLE3_MEAN: dict[str, float] = {"time_s": 1.2, "final_abs_pitch_deg": 0.8, "final_abs_roll_deg": 1.0}


def fmt(value: Any, digits: int = 2) -> str:
    """A table cell: ``n/a`` for None, yes/no for booleans, fixed digits for numbers (no ``-0.00``)."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = f"{value:.{digits}f}"
        return text[1:] if text.startswith("-") and float(text) == 0 else text
    return str(value)


def fmt_deg(value: Any, digits: int = 2) -> str:
    """An attitude error: like :func:`fmt`, with ``digits`` decimals from 0.1 deg up and three significant digits
    below (at most six decimals), so the hundredths of a degree a level course rolls stay comparable (0.0136
    against 0.0137, not 0.01 against 0.01)."""
    if isinstance(value, float) and 0.0 < abs(value) < 0.1:
        return fmt(value, min(6, 2 - math.floor(math.log10(abs(value)))))
    return fmt(value, digits)


def with_bound(value: Any, bound: Any, digits: int = 2, angle: bool = False) -> str:
    """``value (bound)``; the bracket is left out when the bound is unknown. ``angle``: both as :func:`fmt_deg`."""
    f = fmt_deg if angle else fmt
    return f(value, digits) if bound is None else f"{f(value, digits)} ({f(bound, digits)})"


def _deg(key: str) -> Callable[[dict[str, Any]], str]:
    """The column cell of attitude error ``key`` with its stroke bound ``bound_<key>`` beside it, and, where there
    is one, the speed-and-stroke bound ``bound_speed_<key>``: ``value (stroke / speed)``."""

    def cell(m: dict[str, Any]) -> str:
        stroke, speed = m.get(f"bound_{key}"), m.get(f"bound_speed_{key}")
        if speed is None:
            return with_bound(m.get(key), stroke, angle=True)
        return f"{fmt_deg(m.get(key))} ({fmt_deg(stroke)} / {fmt_deg(speed)})"

    return cell


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub-markdown table, columns padded so it also reads as plain text."""
    cells = [list(headers)] + [list(r) for r in rows]
    widths = [max(len(str(row[i])) for row in cells) for i in range(len(headers))]
    line = lambda row: "| " + " | ".join(str(c).ljust(w) for c, w in zip(row, widths)) + " |"  # noqa: E731
    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(cells[0]), sep] + [line(r) for r in cells[1:]])


Column = tuple[str, Callable[[dict[str, Any]], str]]


def _settle(m: dict[str, Any], suffix: str) -> str:
    text = with_bound(m.get(f"settle_time_{suffix}_s"), m.get("min_time_s"))
    n = m.get(f"unsettled_{suffix}_count")
    return f"{text}, {n} unsettled" if n else text


def _virtual_legs(m: dict[str, Any]) -> str:
    return f"{fmt(m.get('virtual_leg_time_s'))} ({fmt(m.get('virtual_leg_count'), 1)})"


def _step_times(m: dict[str, Any]) -> str:
    return f"{fmt(m.get('step_time_p50_ms'), 3)} / {fmt(m.get('step_time_p95_ms'), 3)}"


def _ended(m: dict[str, Any]) -> str:
    return f"{fmt(m.get('tip_over'))} / {fmt(m.get('body_strike'))}"


#: Course tables: one row per controller, the bounds beside every attitude error (stroke / speed-and-stroke).
COURSE_COLUMNS: tuple[Column, ...] = (
    ("max abs pitch deg (stroke / speed bound)", _deg("max_abs_pitch_deg")),
    ("max abs roll deg (stroke / speed bound)", _deg("max_abs_roll_deg")),
    ("RMS pitch deg (stroke / speed bound)", _deg("rms_pitch_deg")),
    ("RMS roll deg (stroke / speed bound)", _deg("rms_roll_deg")),
    ("virtual leg s (count)", _virtual_legs),
    ("min wheel force N", lambda m: fmt(m.get("min_wheel_force_n"), 0)),
    ("max CoM height m", lambda m: fmt(m.get("max_com_height_m"), 3)),
    ("cylinder travel mm", lambda m: fmt(m.get("cylinder_travel_mm"), 0)),
    ("step p50 / p95 ms", _step_times),
    ("distance m", lambda m: fmt(m.get("distance_m"), 1)),
    ("tip-over / body strike", _ended),
)
#: In-situ tables: settle times with the speed-limit minimum time beside them.
INSITU_COLUMNS: tuple[Column, ...] = (
    ("settle 1 deg s (min)", lambda m: _settle(m, "1deg")),
    ("settle 0.2 deg s (min)", lambda m: _settle(m, "0p2deg")),
    ("final abs pitch deg", lambda m: fmt_deg(m.get("final_abs_pitch_deg"))),
    ("final abs roll deg", lambda m: fmt_deg(m.get("final_abs_roll_deg"))),
    ("virtual leg s (count)", _virtual_legs),
    ("min wheel force N", lambda m: fmt(m.get("min_wheel_force_n"), 0)),
    ("cylinder travel mm", lambda m: fmt(m.get("cylinder_travel_mm"), 0)),
    ("step p50 / p95 ms", _step_times),
    ("tip-over / body strike", _ended),
)


def columns_for(kind: str) -> tuple[Column, ...]:
    return COURSE_COLUMNS if kind == "course" else INSITU_COLUMNS


def scenario_table(results: Sequence[EvalResult]) -> str:
    """One scenario, one row per controller (summaries), plus the paper's row where it has one."""
    kind = results[0].scenario.kind
    cols = columns_for(kind)
    rows = [[r.controller] + [f(r.summary) for _, f in cols] for r in results]
    name = results[0].scenario.name
    if name == "course-paper":
        rows.append(
            ["published: NSGA-II (Fig. 15)", fmt(PAPER_COURSE_NSGA2_DEG["max_abs_pitch_deg"]),
             fmt(PAPER_COURSE_NSGA2_DEG["max_abs_roll_deg"])] + ["-"] * (len(cols) - 2)
        )
    elif name == "insitu-table3":
        p = PAPER_TABLE3_MEAN
        rows.append(
            ["published: prototype (Table 3 mean)", f"{fmt(p['time_s'], 1)} (leveling time)", "-",
             fmt(p["final_abs_pitch_deg"], 1), fmt(p["final_abs_roll_deg"], 1)] + ["-"] * (len(cols) - 4)
        )
    return markdown_table(["controller"] + [h for h, _ in cols], rows)


def table3_comparison(results: Sequence[EvalResult]) -> str:
    """Per trial of Table 3: the paper's prototype beside each controller (final pitch / roll, settle time)."""
    headers = ["trial", "published after pitch / roll deg", "published time s"]
    for r in results:
        headers.append(f"{r.controller}: final pitch / roll deg, settle 1 deg s (min)")
    rows = []
    for i, trial in enumerate(PAPER_TABLE3):
        pp, pr, pt = PAPER_TABLE3[trial]
        row = [trial, f"{fmt(pp, 1)} / {fmt(pr, 1)}", fmt(pt, 1)]
        for r in results:
            ep = next((e for e in r.episodes if e.spec.name == trial), None)
            if ep is None:
                row.append("-")
                continue
            tr = ep.trace
            final = f"{fmt(float(np.degrees(tr.pitch_rad[-1])), 1)} / {fmt(float(np.degrees(tr.roll_rad[-1])), 1)}"
            row.append(f"{final}, {with_bound(ep.metrics.get('settle_time_1deg_s'), ep.metrics.get('min_time_s'))}")
        rows.append(row)
    return markdown_table(headers, rows)


def episode_table(result: EvalResult) -> str:
    """One result: a row per episode and the summary row (the ``wheelleg eval`` printout)."""
    cols = columns_for(result.scenario.kind)
    rows = [[e.spec.name] + [f(e.metrics) for _, f in cols] for e in result.episodes]
    if len(result.episodes) > 1:
        rows.append(["summary"] + [f(result.summary) for _, f in cols])
    return markdown_table(["episode"] + [h for h, _ in cols], rows)


#: The final comparison of ``wheelleg benchmark``: a few headline numbers per controller and scenario.
COMPARISON_COLUMNS: tuple[Column, ...] = (
    ("max abs pitch deg (stroke / speed bound)", COURSE_COLUMNS[0][1]),
    ("max abs roll deg (stroke / speed bound)", COURSE_COLUMNS[1][1]),
    ("RMS pitch / roll deg", lambda m: f"{fmt_deg(m.get('rms_pitch_deg'))} / {fmt_deg(m.get('rms_roll_deg'))}"),
    ("settle 1 deg s (min)", lambda m: _settle(m, "1deg") if "settle_time_1deg_s" in m else "-"),
    ("final abs pitch / roll deg", lambda m: f"{fmt_deg(m['final_abs_pitch_deg'])} / {fmt_deg(m['final_abs_roll_deg'])}"
     if "final_abs_pitch_deg" in m else "-"),
    ("virtual leg s", lambda m: fmt(m.get("virtual_leg_time_s"))),
    ("step p95 ms", lambda m: fmt(m.get("step_time_p95_ms"), 3)),
    ("distance m", lambda m: fmt(m.get("distance_m"), 1)),
    ("tip-over / body strike", _ended),
)


def comparison_table(results: Sequence[EvalResult]) -> str:
    """Every (scenario, controller) result in one table."""
    rows = [[r.scenario.name, r.controller] + [f(r.summary) for _, f in COMPARISON_COLUMNS] for r in results]
    return markdown_table(["scenario", "controller"] + [h for h, _ in COMPARISON_COLUMNS], rows)
