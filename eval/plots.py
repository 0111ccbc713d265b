"""Attitude plots in the manner of the paper's Fig. 15: pitch and roll of every controller, with the tilt bound.

Course scenarios plot against the distance driven, in-situ scenarios against time. Each controller is one line;
the band shaded grey is +-bound (the smallest |pitch| or |roll| the cylinder stroke allows on the ground under
the wheels, from the first controller's run), and on a course the band shaded blue the attitude of the
speed-and-stroke bound's best trajectory (``wheelleg.eval.course_bounds``); course features (``Terrain.features``) are marked as spans, and
in situ the +-1 deg leveling tolerance as dotted lines. Uses matplotlib's object API on the Agg canvas (no
pyplot, no global backend change), so it runs headless.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from wheelleg.eval.runner import EvalResult

#: Most episodes plotted side by side (in situ); course scenarios plot their first episode.
MAX_COLUMNS = 5
FEATURE_COLORS = ("#d8c8a8", "#c8d8b8")


def _episodes_to_plot(results: Sequence[EvalResult], episodes: Sequence[int] | None) -> list[int]:
    n = min(len(r.episodes) for r in results)
    if episodes is not None:
        bad = [i for i in episodes if not 0 <= i < n]
        if bad:
            raise ValueError(f"episode index {bad} out of range; the results have {n} episode(s)")
        return list(episodes)
    return list(range(min(n, MAX_COLUMNS))) if results[0].scenario.kind == "insitu" else [0]


def plot_attitude(
    results: Sequence[EvalResult], path: Path | str, episodes: Sequence[int] | None = None, dpi: int = 110
) -> Path:
    """Write a PNG of pitch and roll (deg) of each result, controllers overlaid; returns the path.

    All results must be of the same scenario. ``episodes``: indices to plot (one column each); default the
    first episode of a course scenario, or up to :data:`MAX_COLUMNS` episodes in situ.
    """
    if not results:
        raise ValueError("plot_attitude needs at least one result")
    names = {r.scenario.name for r in results}
    if len(names) != 1:
        raise ValueError(f"plot_attitude overlays one scenario at a time; got {sorted(names)}")
    cols = _episodes_to_plot(results, episodes)
    course = results[0].scenario.kind == "course"
    width = 11.0 if course else 3.2 * len(cols) + 1.0
    fig = Figure(figsize=(width, 5.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, len(cols), squeeze=False, sharex="col")
    for c, ei in enumerate(cols):
        ref = results[0].episodes[ei]
        for row, (label, attr, bound_attr) in enumerate(
            (("pitch", "pitch_rad", "bound_pitch_rad"), ("roll", "roll_rad", "bound_roll_rad"))
        ):
            ax = axes[row][c]
            tr = ref.trace
            x = tr.distance_m if course else tr.time_s
            bound = np.degrees(getattr(tr, bound_attr))
            if np.any(np.isfinite(bound)):
                ax.fill_between(x, -bound, bound, color="0.8", alpha=0.7, lw=0, label="+-bound (stroke)")
            sb = getattr(ref, "speed_bound", None)
            if course and sb is not None and len(sb.pitch_rad):
                # the speed-and-stroke bound's plan: the |pitch| / |roll| of the best trajectory, on its time grid
                t_plan = tr.time_s[0] + tr.dt_s * np.arange(len(sb.pitch_rad))
                band = np.abs(np.degrees(sb.pitch_rad if row == 0 else sb.roll_rad))
                xb = np.interp(t_plan, tr.time_s, x)
                ax.fill_between(xb, -band, band, color="tab:blue", alpha=0.18, lw=0, label="+-bound (speed and stroke)")
            if course:
                for k, feat in enumerate(ref.features):
                    ax.axvspan(feat.x_start_m, feat.x_end_m, color=FEATURE_COLORS[k % 2], alpha=0.35, lw=0)
                    if row == 0:
                        ax.text(
                            (feat.x_start_m + feat.x_end_m) / 2, 1.0, feat.name.replace("_", " "),
                            transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=7,
                        )
            else:
                for s in (-1.0, 1.0):
                    ax.axhline(s, color="0.4", lw=0.7, ls=":")
            for res in results:
                t = res.episodes[ei].trace
                xs = t.distance_m if course else t.time_s
                ax.plot(xs, np.degrees(getattr(t, attr)), lw=1.1, label=res.controller)
            ax.axhline(0.0, color="k", lw=0.5)
            ax.grid(True, alpha=0.3)
            if c == 0:
                ax.set_ylabel(f"{label} (deg)")
            if row == 1:
                ax.set_xlabel("distance (m)" if course else "time (s)")
            if row == 0 and not course:
                ax.set_title(ref.spec.name, fontsize=9)
    axes[0][0].legend(loc="best", fontsize=8)
    title = f"{results[0].scenario.name}: pitch and roll"
    fig.suptitle(f"{title} ({results[0].episodes[cols[0]].spec.name})" if course else title)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    return out
