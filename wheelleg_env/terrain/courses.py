"""The built-in courses: :func:`flat`, :func:`slope` (a tilted plane), the paper's course :func:`paper` and its
diagonal variant :func:`paper_diagonal`.

All start the robot at x = 0, y = 0 (the model's home pose) and drive it along +x; the field reaches
:data:`~wheelleg_env.terrain.grid.BACK_MARGIN_M` behind the start and is centred on y = 0.

:func:`paper` is the course of ZHANG Qing et al. (2024), section 3.3 / Fig. 13, with the
interpretations listed in :data:`PAPER_FEATURE_SPECS`; :func:`paper_diagonal` lays the same profile at an angle so
that pitch and roll are excited together.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from wheelleg_env.terrain.grid import (
    BACK_MARGIN_M,
    DEFAULT_CELL_SIZE_M,
    END_MARGIN_M,
    Feature,
    Terrain,
    course_terrain,
    course_grid,
)


# ------------------------------------------------------------------------------------------------------
# simple terrains


def flat(length_m: float = 60.0, width_m: float = 8.0, cell_size_m: float = DEFAULT_CELL_SIZE_M) -> Terrain:
    """Level ground at z = 0; the field spans x in [-4, length_m - 4] m and y in +-width_m / 2."""
    x, _, origin = course_grid(length_m, width_m, cell_size_m)
    return course_terrain(
        "flat", np.zeros_like(x), x, origin, cell_size_m,
        description=f"flat ground at z = 0, {length_m:g} m x {width_m:g} m, {cell_size_m:g} m cells",
    )


#: :func:`slope`'s default angles (deg): both axes tilted, within the 20 deg leveling range.
SLOPE_DEFAULT_PITCH_DEG = 10.0
SLOPE_DEFAULT_ROLL_DEG = 5.0


def slope(
    pitch_deg: float = SLOPE_DEFAULT_PITCH_DEG,
    roll_deg: float = SLOPE_DEFAULT_ROLL_DEG,
    length_m: float = 30.0,
    width_m: float = 8.0,
    cell_size_m: float = DEFAULT_CELL_SIZE_M,
) -> Terrain:
    """A tilted plane through z = 0 at the start (0, 0): z = x tan(pitch) + y tan(roll).

    Signs: ``pitch_deg > 0`` -> the ground rises toward +x (the robot, facing +x, stands nose-up);
    ``roll_deg > 0`` -> the ground rises toward +y (the robot's left side is higher). The angles are the
    plane's inclination seen along the x and the y axis (dz/dx = tan pitch, dz/dy = tan roll); |angle| <= 45.
    Defaults: :data:`SLOPE_DEFAULT_PITCH_DEG` (10) and :data:`SLOPE_DEFAULT_ROLL_DEG` (5).
    """
    for label, a in (("pitch_deg", pitch_deg), ("roll_deg", roll_deg)):
        if not (np.isfinite(a) and abs(a) <= 45.0):
            raise ValueError(f"{label} must be within [-45, 45] deg; got {a}")
    x, y, origin = course_grid(length_m, width_m, cell_size_m)
    h = x * np.tan(np.radians(pitch_deg)) + y * np.tan(np.radians(roll_deg))
    return course_terrain(
        "slope", h, x, origin, cell_size_m,
        description=(
            f"plane z = x tan({pitch_deg:g} deg) + y tan({roll_deg:g} deg): pitch > 0 rises toward +x, "
            f"roll > 0 rises toward +y; {length_m:g} m x {width_m:g} m, {cell_size_m:g} m cells"
        ),
    )


# ------------------------------------------------------------------------------------------------------
# the paper's course (section 3.3, Fig. 13)


class FeatureSpec(NamedTuple):
    """One course feature: its shape ('arc' or 'trapezoid'), base length, height (negative = pit), ramp angle."""

    name: str
    kind: str
    length_m: float
    height_m: float
    ramp_deg: float | None
    interpretation: str


#: The four features of the paper's course, in driving order. The paper's Fig. 13 is not in our copy and the
#: table gives only length, height and (for the trapezoids) slope, so the shapes are our reading:
PAPER_FEATURE_SPECS: tuple[FeatureSpec, ...] = (
    FeatureSpec(
        "arc_bump", "arc", 10.0, 1.3, None,
        "circular arc on a 10 m chord, 1.3 m high (radius 10.27 m): its ends enter at 29.1 deg",
    ),
    FeatureSpec(
        "trapezoid_15deg", "trapezoid", 10.0, 0.3, 15.0,
        "10 m is the overall length at the base; 15 deg ramps (1.12 m each), a 7.76 m flat top at 0.3 m",
    ),
    FeatureSpec(
        "trapezoid_30deg", "trapezoid", 9.5, 0.5, 30.0,
        "9.5 m is the overall length at the base; 30 deg ramps (0.87 m each), a 7.77 m flat top at 0.5 m",
    ),
    FeatureSpec(
        "arc_pit", "arc", 7.2, -0.4, None,
        "circular arc on a 7.2 m chord, 0.4 m deep (radius 16.4 m): its ends enter at 12.7 deg",
    ),
)
PAPER_RUN_IN_M = 8.0  # flat from the start (x = 0) to the first feature
PAPER_GAP_M = 6.0  # flat between features: over three robot lengths, so each feature is levelled on its own
PAPER_RUN_OUT_M = 8.0  # flat after the last feature; the course ends END_MARGIN_M before the field's edge


def paper_features(run_in_m: float = PAPER_RUN_IN_M, gap_m: float = PAPER_GAP_M) -> tuple[Feature, ...]:
    """The paper course's features along the course coordinate s (= world x on :func:`paper`), in order."""
    out, s = [], float(run_in_m)
    for spec in PAPER_FEATURE_SPECS:
        out.append(Feature(spec.name, s, s + spec.length_m))
        s += spec.length_m + gap_m
    return tuple(out)


def paper_profile(s_m: Any, run_in_m: float = PAPER_RUN_IN_M, gap_m: float = PAPER_GAP_M) -> np.ndarray:
    """Exact height (m) of the paper course at course coordinate ``s_m`` (0 on the flats); vectorised."""
    s = np.asarray(s_m, dtype=np.float64)
    z = np.zeros_like(s)
    for spec, feat in zip(PAPER_FEATURE_SPECS, paper_features(run_in_m, gap_m)):
        a, b = feat.x_start_m, feat.x_end_m
        inside = (s >= a) & (s <= b)
        if spec.kind == "arc":
            half, depth = spec.length_m / 2, abs(spec.height_m)
            radius = (half * half + depth * depth) / (2 * depth)
            u = np.clip(s - (a + half), -half, half)
            # sqrt(R^2 - u^2) - (R - depth), written so that it is exactly 0 at the chord's ends
            bump = (half * half - u * u) / (np.sqrt(radius * radius - u * u) + radius - depth)
            z = np.where(inside, np.sign(spec.height_m) * bump, z)
        else:
            run = spec.height_m / np.tan(np.radians(spec.ramp_deg))
            if 2 * run >= spec.length_m:
                raise ValueError(f"{spec.name}: two {run:.3g} m ramps do not fit in {spec.length_m} m")
            z = np.where(inside, spec.height_m * np.clip(np.minimum(s - a, b - s) / run, 0.0, 1.0), z)
    return z


def _course_end_s(run_in_m: float, gap_m: float, run_out_m: float) -> float:
    return paper_features(run_in_m, gap_m)[-1].x_end_m + run_out_m


def _check_course(run_in_m: float, gap_m: float, run_out_m: float) -> None:
    for label, v in (("run_in_m", run_in_m), ("gap_m", gap_m), ("run_out_m", run_out_m)):
        if not (np.isfinite(v) and v >= END_MARGIN_M):
            raise ValueError(f"{label} must be >= {END_MARGIN_M} m (the robot must fit on each flat); got {v}")


def _paper_description(cell_size_m: float) -> str:
    feats = "; ".join(f"{sp.name}: {sp.interpretation}" for sp in PAPER_FEATURE_SPECS)
    return (
        f"ZHANG Qing et al. (2024) sec. 3.3 course, our reading of the table (Fig. 13 not available): {feats}. "
        f"Profile constant across the width; flats between features; {cell_size_m:g} m cells."
    )


def paper(
    cell_size_m: float = DEFAULT_CELL_SIZE_M,
    width_m: float = 6.0,
    run_in_m: float = PAPER_RUN_IN_M,
    gap_m: float = PAPER_GAP_M,
    run_out_m: float = PAPER_RUN_OUT_M,
) -> Terrain:
    """The paper's course (section 3.3): flat run-in, arc bump, 15 deg and 30 deg trapezoids, arc pit, run-out.

    Defaults put the features at x = [8, 18], [24, 34], [40, 49.5], [55.5, 62.7] m; the start is x = 0, the
    end x = 67.7 m (END_MARGIN_M before the field's +x edge at 70.7 m); the field reaches x = -4 m behind.
    The profile (:func:`paper_profile`) does not vary with y. Shapes: see :data:`PAPER_FEATURE_SPECS`.
    """
    _check_course(run_in_m, gap_m, run_out_m)
    length = BACK_MARGIN_M + _course_end_s(run_in_m, gap_m, run_out_m)
    x, _, origin = course_grid(length, width_m, cell_size_m)
    return course_terrain(
        "paper", paper_profile(x, run_in_m, gap_m), x, origin, cell_size_m,
        description=_paper_description(cell_size_m),
        features=paper_features(run_in_m, gap_m),
    )


def paper_diagonal(
    angle_deg: float = 30.0,
    cell_size_m: float = DEFAULT_CELL_SIZE_M,
    width_m: float = 8.0,
    run_in_m: float = PAPER_RUN_IN_M,
    gap_m: float = PAPER_GAP_M,
    run_out_m: float = PAPER_RUN_OUT_M,
) -> Terrain:
    """The paper's profile laid at ``angle_deg`` to the driving direction x, so pitch and roll are both excited.

    height(x, y) = paper_profile(x cos(a) + y sin(a)): the feature crests run at ``a`` to the y axis; with
    a > 0 a point on the left (+y) meets each feature first. Along y = 0 each feature is stretched by
    1 / cos(a) in x (``features`` gives their x at y = 0). |a| <= 60 deg. The field is long enough that the
    course coordinate reaches the run-out end at y = 0, and 8 m wide (the robot is 0.85 m wide).
    """
    if not (np.isfinite(angle_deg) and abs(angle_deg) <= 60.0):
        raise ValueError(f"angle_deg must be within [-60, 60] deg; got {angle_deg}")
    _check_course(run_in_m, gap_m, run_out_m)
    a = np.radians(angle_deg)
    length = BACK_MARGIN_M + _course_end_s(run_in_m, gap_m, run_out_m) / np.cos(a)
    x, y, origin = course_grid(length, width_m, cell_size_m)
    along_y0 = paper_features(run_in_m, gap_m)
    feats = tuple(Feature(f.name, f.x_start_m / np.cos(a), f.x_end_m / np.cos(a)) for f in along_y0)
    return course_terrain(
        "paper-diagonal", paper_profile(x * np.cos(a) + y * np.sin(a), run_in_m, gap_m), x, origin, cell_size_m,
        description=(
            f"the paper course's profile at {angle_deg:g} deg to x: height = profile(x cos a + y sin a). "
            + _paper_description(cell_size_m)
        ),
        features=feats,
    )
