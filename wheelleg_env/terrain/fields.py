"""Procedural field families: :func:`hills` (smooth random hills, slope-capped, one field per seed) and the
field suite (:func:`field`, :data:`FIELD_FAMILIES`): shapes of agricultural fields beyond the paper's course.

The field suite's families (each drawn from ``np.random.default_rng(seed)``; every field starts with a flat
run-in of :data:`FIELD_RUN_IN_M` and ends with a flat run-out, is :data:`FIELD_WIDTH_M` wide, and its course is
:data:`FIELD_COURSE_M` long):

========================  ======================================================================================
``terraces``              3-4 terrace steps up then down (rise 0.10-0.22 m, risers at 25-35 deg), crossed at 15-40
                          deg
``furrows``               furrows and ridges (period 0.7-1.4 m, depth 0.05-0.12 m), at 0-30 deg to the driving line
``ditch-curb``            a ditch (0.12-0.22 m deep, 0.8-1.3 m wide, 30-40 deg walls) and a curb (0.08-0.16 m high,
                          0.4-0.8 m top), each crossed at 20-40 deg
``potholes``              4-6 bowl potholes (radius 0.25-0.4 m, depth 0.08-0.18 m) under one wheel track
``cross-slope``           a cross slope of 5-10 deg (roll) with small steps across the path or scattered rocks
``cross-slope-potholes``  a cross slope of 5-10 deg (roll, either way) with 8-12 bowl potholes (radius 0.25-0.4 m,
                          depth 0.10-0.20 m) under its uphill wheel track, where the legs are short to level the
                          roll and the body is nearest the ground: a plan that lets the legs settle pothole by
                          pothole ends in a body strike
========================  ======================================================================================

The families are appended, never reordered: a family's index in :data:`FIELD_FAMILIES` seeds its fields, so the
fields of the first five are what they were when ``cross-slope-potholes`` came (and so are ``field-suite``'s
episodes of them, :func:`wheelleg.eval.scenarios.get_scenario`).

Seeds: evaluation draws fields with seeds >= 1000 (``wheelleg.eval.scenarios``' ``field-suite``), training below 1000
(``WheelLeg-Course-v0`` with ``terrain="field-suite"`` draws a family and a seed < 1000 at every reset).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from wheelleg_env.terrain.grid import (
    DEFAULT_CELL_SIZE_M,
    CLIMB_LIMIT_DEG,
    Terrain,
    course_terrain,
    course_grid,
    max_gradient,
)


# ------------------------------------------------------------------------------------------------------
# procedural hills

HILLS_WAVES = 16  # plane waves summed
HILLS_FLAT_PAD_M = 3.0  # flat ahead of the start (and behind it, to the field's edge)


def hills(
    seed: int,
    amplitude_m: float = 0.4,
    wavelength_m: float = 6.0,
    length_m: float = 60.0,
    width_m: float = 10.0,
    cell_size_m: float = DEFAULT_CELL_SIZE_M,
    max_slope_deg: float = 25.0,
) -> Terrain:
    """Smooth random hills, deterministic per ``seed`` (``np.random.default_rng(seed)``).

    A sum of HILLS_WAVES plane waves with random directions, random phases, wavelengths uniform in
    [0.6, 1.5] x ``wavelength_m`` and weights uniform in [0.5, 1], scaled so the peak |height| is
    ``amplitude_m``; flat (z = 0) for x <= 3 m and blended in by a smoothstep over the next ``wavelength_m``;
    then scaled down, if needed, so that the steepest slope anywhere (:meth:`Terrain.max_slope_deg`) is at
    most ``max_slope_deg`` (<= 30 deg, the robot's climbing limit), so the peak height may end up lower.
    """
    if not (np.isfinite(max_slope_deg) and 0 < max_slope_deg <= CLIMB_LIMIT_DEG):
        raise ValueError(f"max_slope_deg must be in (0, {CLIMB_LIMIT_DEG:g}] deg (climbing limit); got {max_slope_deg}")
    if not (np.isfinite(amplitude_m) and amplitude_m >= 0):
        raise ValueError(f"amplitude_m must be a finite height >= 0 m; got {amplitude_m}")
    if not (np.isfinite(wavelength_m) and wavelength_m >= 5 * cell_size_m):
        raise ValueError(f"wavelength_m must be >= 5 cells ({5 * cell_size_m:g} m) to be resolved; got {wavelength_m}")
    x, y, origin = course_grid(length_m, width_m, cell_size_m)
    rng = np.random.default_rng(seed)
    theta = rng.uniform(0.0, 2 * np.pi, HILLS_WAVES)
    k = 2 * np.pi / (wavelength_m * rng.uniform(0.6, 1.5, HILLS_WAVES))
    phase = rng.uniform(0.0, 2 * np.pi, HILLS_WAVES)
    weight = rng.uniform(0.5, 1.0, HILLS_WAVES)
    h = np.zeros_like(x)
    for th, kk, ph, w in zip(theta, k, phase, weight):
        h += w * np.sin(kk * (x * np.cos(th) + y * np.sin(th)) + ph)
    h *= amplitude_m / max(float(np.abs(h).max()), 1e-12)
    t = np.clip((x - HILLS_FLAT_PAD_M) / wavelength_m, 0.0, 1.0)
    h *= t * t * (3 - 2 * t)
    steepest = max_gradient(h, cell_size_m)
    cap = np.tan(np.radians(max_slope_deg))
    if steepest > cap:
        h *= cap / steepest * (1 - 1e-9)
    return course_terrain(
        "hills", h, x, origin, cell_size_m,
        description=(
            f"random hills, seed {seed}: {HILLS_WAVES} plane waves, wavelength ~{wavelength_m:g} m, peak "
            f"{float(np.abs(h).max()):.3g} m (asked {amplitude_m:g} m), steepest slope <= {max_slope_deg:g} deg; "
            f"flat for x <= {HILLS_FLAT_PAD_M:g} m; {length_m:g} m x {width_m:g} m, {cell_size_m:g} m cells"
        ),
    )


# ------------------------------------------------------------------------------------------------------
# the field suite

#: The field suite's families, in the order the ``field-suite`` scenario cycles through them.
FIELD_FAMILIES: tuple[str, ...] = (
    "terraces", "furrows", "ditch-curb", "potholes", "cross-slope", "cross-slope-potholes"
)
FIELD_RUN_IN_M = 3.0  # flat from the start to the first feature
FIELD_FEATURES_M = 14.0  # the stretch that holds the features
FIELD_RUN_OUT_M = 3.0  # flat after the features, before the course's end
FIELD_COURSE_M = FIELD_RUN_IN_M + FIELD_FEATURES_M + FIELD_RUN_OUT_M
FIELD_WIDTH_M = 8.0
#: Training draws terrain and start seeds below this; evaluation (``wheelleg.eval.scenarios.EVAL_SEED_BASE``) scores
#: from it up, so a policy is scored on hills, fields and starts it never saw. The one definition.
TRAIN_SEEDS_BELOW = 1000


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _ramp(s: np.ndarray, at: float, rise: float, slope_deg: float) -> np.ndarray:
    """A step of ``rise`` (m) centred at ``at`` along ``s``, its riser a smoothstep of peak slope ``slope_deg``."""
    run = 1.5 * abs(rise) / np.tan(np.radians(slope_deg))  # smoothstep's peak slope is 1.5 x its mean
    return rise * _smoothstep((s - at) / run + 0.5)


def _angle(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.choice([-1.0, 1.0]) * rng.uniform(lo, hi))


def _terraces(x, y, rng):
    a = np.radians(_angle(rng, 15.0, 40.0))
    s = x * np.cos(a) + y * np.sin(a)
    n = int(rng.integers(3, 5))
    rises = rng.uniform(0.10, 0.22, n)
    slope = rng.uniform(25.0, 35.0)
    first = FIELD_RUN_IN_M + 1.0
    up = np.linspace(first, first + 5.0, n)
    down = np.linspace(first + 7.5, first + 12.0, n)
    h = np.zeros_like(x)
    for at, r in zip(up, rises):
        h += _ramp(s, at, r, slope)
    for at, r in zip(down, rises[::-1]):
        h -= _ramp(s, at, r, slope)
    steps = ", ".join(f"{r:.2f}" for r in rises)
    return h, f"{n} terraces of {steps} m at {np.degrees(a):.0f} deg, risers {slope:.0f} deg"


def _window(x, y, a_rad: float = 0.0, edge_m: float = 1.0):
    """1 over the feature stretch (measured along the rotated coordinate), blending to 0 over ``edge_m``."""
    s = x * np.cos(a_rad) + y * np.sin(a_rad)
    lo, hi = FIELD_RUN_IN_M, FIELD_RUN_IN_M + FIELD_FEATURES_M
    return _smoothstep((s - lo) / edge_m) * _smoothstep((hi - s) / edge_m)


def _furrows(x, y, rng):
    a = np.radians(_angle(rng, 0.0, 30.0))
    period = rng.uniform(0.7, 1.4)
    depth = rng.uniform(0.05, 0.12)
    s = x * np.cos(a) + y * np.sin(a)
    h = 0.5 * depth * (1 - np.cos(2 * np.pi * (s - FIELD_RUN_IN_M) / period)) * _window(x, y, a)
    return h, f"furrows {depth:.2f} m deep every {period:.2f} m at {np.degrees(a):.0f} deg"


def _trench(s, at, width_top, depth, wall_deg):
    """A trapezoidal ditch (depth > 0 down) or curb (depth < 0 up) across ``s``: top width, wall slope."""
    run = abs(depth) / np.tan(np.radians(wall_deg))
    bottom = max(width_top - 2 * run, 0.05)
    d = np.abs(s - at)
    prof = np.clip((bottom / 2 + run - d) / run, 0.0, 1.0)
    return -depth * _smoothstep(prof)


def _ditch_curb(x, y, rng):
    a1, a2 = np.radians(_angle(rng, 20.0, 40.0)), np.radians(_angle(rng, 20.0, 40.0))
    depth, width, wall = rng.uniform(0.12, 0.22), rng.uniform(0.8, 1.3), rng.uniform(30.0, 40.0)
    curb_h, curb_w = rng.uniform(0.08, 0.16), rng.uniform(0.4, 0.8)
    s1 = x * np.cos(a1) + y * np.sin(a1)
    s2 = x * np.cos(a2) + y * np.sin(a2)
    order = rng.permutation(2)
    at = FIELD_RUN_IN_M + np.array([3.5, 10.0])[order]
    h = _trench(s1, at[0], width, depth, wall) + _trench(s2, at[1], curb_w + 2 * curb_h, -curb_h, 60.0)
    return h, (f"ditch {depth:.2f} m deep, {width:.2f} m wide at {np.degrees(a1):.0f} deg; curb {curb_h:.2f} m high "
               f"at {np.degrees(a2):.0f} deg")


def _potholes(x, y, rng):
    from wheelleg_env.geometry import GEOMETRY

    side = float(rng.choice([-1.0, 1.0]))
    n = int(rng.integers(4, 7))
    xs = FIELD_RUN_IN_M + 1.0 + np.sort(rng.uniform(0.0, FIELD_FEATURES_M - 2.0, n))
    h = _bowls(x, y, rng, xs, side * GEOMETRY.leg_origin_y_m, (0.08, 0.18))
    track = "left" if side > 0 else "right"
    return h, f"{n} potholes under the {track} track"


def _bowls(x, y, rng, xs, track_y, depth_m):
    """Bowl potholes (radius 0.25-0.4 m, depth in ``depth_m``) at ``xs`` along the wheel track at ``track_y`` (a few
    cm off it), each drawn radius, depth, offset in turn; the deepest wins where two overlap."""
    h = np.zeros_like(x)
    for xc in xs:
        r, d = rng.uniform(0.25, 0.4), rng.uniform(*depth_m)
        yc = track_y + rng.uniform(-0.05, 0.05)
        rho = np.hypot(x - xc, y - yc) / r
        h = np.minimum(h, -d * 0.5 * (1 + np.cos(np.pi * np.clip(rho, 0.0, 1.0))))
    return h


def _cross_slope(x, y, rng):
    roll = _angle(rng, 5.0, 10.0)
    h = y * np.tan(np.radians(roll)) * _smoothstep((x - 1.0) / 2.0)
    if rng.uniform() < 0.5:
        n = int(rng.integers(3, 6))
        ats = FIELD_RUN_IN_M + 1.0 + np.sort(rng.uniform(0.0, FIELD_FEATURES_M - 2.0, n))
        rises = rng.uniform(0.08, 0.15, n) * rng.choice([-1.0, 1.0], n)
        for at, r in zip(ats, rises):
            h += _ramp(x, at, r, 30.0)
        what = f"{n} steps"
    else:
        n = int(rng.integers(8, 15))
        for _ in range(n):
            xc = FIELD_RUN_IN_M + rng.uniform(0.5, FIELD_FEATURES_M - 0.5)
            yc = rng.uniform(-0.8, 0.8)
            r, hr = rng.uniform(0.25, 0.4), rng.uniform(0.08, 0.18)
            h += hr * np.exp(-0.5 * ((x - xc) ** 2 + (y - yc) ** 2) / (r / 2) ** 2)
        what = f"{n} rocks"
    return h, f"cross slope {roll:.1f} deg with {what}"


def _cross_slope_potholes(x, y, rng):
    """A cross slope (roll 5-10 deg, either way) and 8-12 bowl potholes (0.10-0.20 m deep) under the uphill wheel
    track: the two families above together, drawn from one stream (slope, then count, places, sizes)."""
    from wheelleg_env.geometry import GEOMETRY

    roll = _angle(rng, 5.0, 10.0)
    h = y * np.tan(np.radians(roll)) * _smoothstep((x - 1.0) / 2.0)
    side = float(np.sign(roll))  # the uphill track
    n = int(rng.integers(8, 13))
    xs = FIELD_RUN_IN_M + 1.0 + np.sort(rng.uniform(0.0, FIELD_FEATURES_M - 2.0, n))
    holes = _bowls(x, y, rng, xs, side * GEOMETRY.leg_origin_y_m, (0.10, 0.20))
    track = "left" if side > 0 else "right"
    return h + holes, f"cross slope {roll:.1f} deg with {n} potholes under the {track} (uphill) track"


_FAMILY_BUILDERS: dict[str, Callable] = {
    "terraces": _terraces,
    "furrows": _furrows,
    "ditch-curb": _ditch_curb,
    "potholes": _potholes,
    "cross-slope": _cross_slope,
    "cross-slope-potholes": _cross_slope_potholes,
}


def field(family: str, seed: int, cell_size_m: float = DEFAULT_CELL_SIZE_M) -> Terrain:
    """One field of the suite: ``family`` (one of :data:`FIELD_FAMILIES`) drawn from ``seed``.

    Deterministic per (family, seed). Evaluation uses seeds >= :data:`TRAIN_SEEDS_BELOW`, training below.
    """
    key = str(family).strip().lower().replace("_", "-")
    if key not in _FAMILY_BUILDERS:
        raise ValueError(f"unknown field family {family!r}; allowed: {', '.join(FIELD_FAMILIES)}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a whole number >= 0; got {seed!r}")
    from wheelleg_env.terrain.grid import BACK_MARGIN_M, END_MARGIN_M

    length = BACK_MARGIN_M + FIELD_COURSE_M + END_MARGIN_M
    x, y, origin = course_grid(length, FIELD_WIDTH_M, cell_size_m)
    rng = np.random.default_rng([int(seed), FIELD_FAMILIES.index(key)])
    h, what = _FAMILY_BUILDERS[key](x, y, rng)
    return course_terrain(
        f"{key}-{int(seed)}", h, x, origin, cell_size_m,
        description=(
            f"field suite, {key} seed {int(seed)}: {what}; {FIELD_COURSE_M:g} m course, {cell_size_m:g} m cells"
        ),
    )
