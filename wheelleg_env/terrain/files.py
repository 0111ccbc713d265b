"""User heightfields: :func:`from_array` (a height array, e.g. a DEM already in memory), validated."""

from __future__ import annotations

from typing import Any

import numpy as np

from wheelleg_env.terrain.grid import Terrain


# ------------------------------------------------------------------------------------------------------
# user heightfields and the by-name factory


def from_array(
    heights_m: Any,
    cell_size_m: float,
    origin_xy_m: tuple[float, float] = (0.0, 0.0),
    name: str = "user",
    start_x_m: float | None = None,
    end_x_m: float | None = None,
) -> Terrain:
    """A user's heightfield (e.g. a DEM), copied and validated (ValueError says what is wrong and what is allowed).

    ``heights_m[row, col]``: rows along y (row 0 at the -y edge), columns along x (column 0 at the -x edge);
    ``origin_xy_m`` is the world (x, y) of sample [0, 0]. Allowed: a 2-D array of finite numbers, 2 to 10,000
    samples per side and at most 4,000,000 in all, a height range <= 100 m, ``cell_size_m`` in (0.005, 10] m.
    Defaults: the start 2 m inside the -x edge and the end 2 m inside the +x edge (the field's middle x if the
    field is shorter than 4 m); the robot drives at y = 0, which should lie on the field.
    """
    try:
        h = np.array(heights_m, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"heights_m must be a 2-D array of numbers (metres); got {type(heights_m).__name__}") from exc
    start, end = start_x_m, end_x_m
    try:
        x0 = float(np.ravel(origin_xy_m)[0])
    except (IndexError, TypeError, ValueError):
        x0 = float("nan")  # Terrain reports the bad origin
    if h.ndim == 2 and h.shape[1] >= 2 and np.isfinite(cell_size_m) and cell_size_m > 0 and np.isfinite(x0):
        x1 = x0 + (h.shape[1] - 1) * float(cell_size_m)
        mid = (x0 + x1) / 2
        start = min(x0 + 2.0, mid) if start is None else start
        end = max(x1 - 2.0, mid) if end is None else end
    return Terrain(  # Terrain validates everything and reports the first problem
        name=str(name),
        heights_m=h,
        cell_size_m=cell_size_m,
        origin_xy_m=origin_xy_m,
        start_x_m=0.0 if start is None else start,
        end_x_m=0.0 if end is None else end,
        description=f"user heightfield, {h.shape[0]} rows (y) x {h.shape[-1]} columns (x) at {cell_size_m:g} m cells, "
        f"sample [0, 0] at {tuple(origin_xy_m)}",
    )
