"""Terrain heightfields for the wheel-leg robot, built at run time and written into a MuJoCo hfield.

The package is the terrain floor (it imports only :mod:`wheelleg_env.geometry`):

* :mod:`~wheelleg_env.terrain.grid`: :class:`Terrain` (the grid, its placement, limits, queries) and
  :class:`HeightfieldSpec` (the MuJoCo hfield it fills); the grid convention and the choice of cell are
  documented there;
* :mod:`~wheelleg_env.terrain.files`: user heightfields (:func:`from_array`);
* :mod:`~wheelleg_env.terrain.courses`: :func:`flat`, :func:`slope`, the paper's course :func:`paper` and
  :func:`paper_diagonal`;
* :mod:`~wheelleg_env.terrain.fields`: procedural families (:func:`hills`);
* here: :func:`make_terrain`, a terrain by name (:data:`TERRAIN_NAMES`), Terrain or array.
"""

from __future__ import annotations

import inspect
from typing import Any, Callable

import numpy as np

from wheelleg_env.terrain.courses import (
    PAPER_FEATURE_SPECS,
    PAPER_GAP_M,
    PAPER_RUN_IN_M,
    PAPER_RUN_OUT_M,
    FeatureSpec,
    flat,
    paper,
    paper_diagonal,
    paper_features,
    paper_profile,
    slope,
)
from wheelleg_env.terrain.fields import HILLS_FLAT_PAD_M, HILLS_WAVES, hills
from wheelleg_env.terrain.files import from_array
from wheelleg_env.terrain.grid import (
    BACK_MARGIN_M,
    CLIMB_LIMIT_DEG,
    DEFAULT_CELL_SIZE_M,
    END_MARGIN_M,
    HFIELD_DEPTH_M,
    MAX_CELL_SIZE_M,
    MAX_CELLS,
    MAX_HEIGHT_RANGE_M,
    MAX_SAMPLES_PER_SIDE,
    MIN_CELL_SIZE_M,
    MIN_SAMPLES_PER_SIDE,
    Feature,
    HeightfieldSpec,
    Terrain,
)

TERRAIN_NAMES: tuple[str, ...] = ("flat", "slope", "paper", "paper-diagonal", "hills")

_CONSTRUCTORS: dict[str, Callable[..., Terrain]] = {
    "flat": flat,
    "slope": slope,
    "paper": paper,
    "paper-diagonal": paper_diagonal,
    "hills": hills,
}


def make_terrain(spec: "str | Terrain | np.ndarray", **kwargs: Any) -> Terrain:
    """A terrain from a name in :data:`TERRAIN_NAMES` (kwargs go to its constructor), a Terrain (returned as
    is; no kwargs allowed) or a height array (-> :func:`from_array`, e.g. with ``cell_size_m=``)."""
    if isinstance(spec, Terrain):
        if kwargs:
            raise ValueError(f"a Terrain is returned as is; unexpected keyword arguments {sorted(kwargs)}")
        return spec
    if isinstance(spec, str):
        key = spec.strip().lower().replace("_", "-")
        if key not in _CONSTRUCTORS:
            raise ValueError(f"unknown terrain {spec!r}; allowed names: {', '.join(TERRAIN_NAMES)}")
        builder = _CONSTRUCTORS[key]
    elif isinstance(spec, (np.ndarray, list, tuple)):
        builder = from_array
        kwargs = {"heights_m": spec, **kwargs}
    else:
        raise ValueError(
            f"terrain spec must be a name ({', '.join(TERRAIN_NAMES)}), a Terrain or a 2-D height array; "
            f"got {type(spec).__name__}"
        )
    params = inspect.signature(builder).parameters
    unknown = sorted(set(kwargs) - set(params))
    if unknown:
        allowed = [p for p in params if not (builder is from_array and p == "heights_m")]
        raise ValueError(f"{builder.__name__}() got unknown arguments {unknown}; allowed: {allowed}")
    missing = [p for p, v in params.items() if v.default is inspect.Parameter.empty and p not in kwargs]
    if missing:
        raise ValueError(f"{builder.__name__}() needs {missing}")
    return builder(**kwargs)
