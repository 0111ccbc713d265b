"""Procedural field families: :func:`hills` (smooth random hills, slope-capped, one field per seed)."""

from __future__ import annotations

import numpy as np

from wheelleg_env.terrain.grid import (
    DEFAULT_CELL_SIZE_M,
    CLIMB_LIMIT_DEG,
    Terrain,
    course_end_x,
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
    return Terrain(
        name="hills",
        heights_m=h,
        cell_size_m=cell_size_m,
        origin_xy_m=origin,
        start_x_m=0.0,
        end_x_m=course_end_x(x),
        description=(
            f"random hills, seed {seed}: {HILLS_WAVES} plane waves, wavelength ~{wavelength_m:g} m, peak "
            f"{float(np.abs(h).max()):.3g} m (asked {amplitude_m:g} m), steepest slope <= {max_slope_deg:g} deg; "
            f"flat for x <= {HILLS_FLAT_PAD_M:g} m; {length_m:g} m x {width_m:g} m, {cell_size_m:g} m cells"
        ),
    )
