"""Terrain heightfields for the wheel-leg robot, built at run time and written into a MuJoCo hfield.

The package is the terrain floor (it imports only :mod:`wheelleg_env.geometry`):

* :mod:`~wheelleg_env.terrain.grid`: :class:`Terrain` (the grid, its placement, limits, queries) and
  :class:`HeightfieldSpec` (the MuJoCo hfield it fills); the grid convention and the choice of cell are
  documented there;
* :mod:`~wheelleg_env.terrain.files`: user heightfields, arrays (:func:`from_array`) and files
  (:func:`from_file`: .npy, .npz, .csv, GeoTIFF), placed, resampled and checked;
* :mod:`~wheelleg_env.terrain.courses`: :func:`flat`, :func:`slope`, the paper's course :func:`paper` and
  :func:`paper_diagonal`;
* :mod:`~wheelleg_env.terrain.fields`: procedural families (:func:`hills`, the field suite :func:`field`);
* here: :func:`make_terrain`, a terrain by name (:data:`TERRAIN_NAMES`), Terrain or array.
"""

from __future__ import annotations

import inspect
import os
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
from wheelleg_env.terrain.fields import (
    FIELD_COURSE_M,
    FIELD_FAMILIES,
    TRAIN_SEEDS_BELOW,
    HILLS_FLAT_PAD_M,
    HILLS_WAVES,
    field,
    hills,
)
from wheelleg_env.terrain.files import (
    FILE_SUFFIXES,
    TerrainFileError,
    TerrainWarning,
    field_warnings,
    from_array,
    from_file,
)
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
    check_height_grid,
    path_slope,
    robot_fit_problem,
)

# the file and array helpers as constructors of Terrain (defined on the files module, which builds on the grid)
Terrain.from_file = staticmethod(from_file)  # type: ignore[attr-defined]
Terrain.from_array = staticmethod(from_array)  # type: ignore[attr-defined]

TERRAIN_NAMES: tuple[str, ...] = ("flat", "slope", "paper", "paper-diagonal", "hills", "field")
#: The evaluation's scenario names for the same courses, accepted as terrain names, so one name serves
#: ``gym.make(..., terrain=...)`` and ``wheelleg eval --scenario``.
TERRAIN_ALIASES: dict[str, str] = {"course-paper": "paper", "course-diagonal": "paper-diagonal"}
#: What a terrain name needs beyond itself (``terrain_kwargs`` in gym.make).
TERRAIN_NEEDS: dict[str, str] = {"field": "terrain_kwargs family and seed"}


def terrain_names_text(extra: dict[str, str] | None = None) -> str:
    """The terrain names as a refusal lists them: each name, its alias and what it needs, then ``extra``
    (name -> what it is: the course env's drawn terrains), then the height files."""
    alias_of = {v: k for k, v in TERRAIN_ALIASES.items()}
    parts = []
    for name in TERRAIN_NAMES:
        notes = [f"or {alias_of[name]}"] if name in alias_of else []
        notes += [f"needs {TERRAIN_NEEDS[name]}"] if name in TERRAIN_NEEDS else []
        parts.append(f"{name} ({'; '.join(notes)})" if notes else name)
    parts += [f"{k} (draws {v})" for k, v in (extra or {}).items()]
    return f"{', '.join(parts)}, or a height file ({', '.join(FILE_SUFFIXES)})"

_CONSTRUCTORS: dict[str, Callable[..., Terrain]] = {
    "flat": flat,
    "slope": slope,
    "paper": paper,
    "paper-diagonal": paper_diagonal,
    "hills": hills,
    "field": field,
}


def make_terrain(spec: "str | os.PathLike | Terrain | np.ndarray", **kwargs: Any) -> Terrain:
    """A terrain from a name in :data:`TERRAIN_NAMES` (kwargs go to its constructor), a height file's path
    (.npy, .npz, .csv, .tif: -> :func:`from_file`), a Terrain (returned as is; no kwargs allowed) or a height
    array (-> :func:`from_array`, with ``cell_size_m=``)."""
    if isinstance(spec, Terrain):
        if kwargs:
            raise ValueError(f"a Terrain is returned as is; unexpected keyword arguments {sorted(kwargs)}")
        return spec
    if isinstance(spec, os.PathLike) or (isinstance(spec, str) and spec.lower().endswith(FILE_SUFFIXES)):
        builder = from_file
        kwargs = {"path": spec, **kwargs}
    elif isinstance(spec, str):
        key = spec.strip().lower().replace("_", "-")
        key = TERRAIN_ALIASES.get(key, key)
        if key not in _CONSTRUCTORS:
            raise ValueError(f"unknown terrain {spec!r}; allowed: {terrain_names_text()}")
        builder = _CONSTRUCTORS[key]
    elif isinstance(spec, (np.ndarray, list, tuple)):
        builder = from_array
        kwargs = {"heights_m": spec, **kwargs}
    else:
        raise ValueError(
            f"terrain spec must be a name ({', '.join(TERRAIN_NAMES)}), a height file's path, a Terrain or a 2-D "
            f"height array; got {type(spec).__name__}"
        )
    params = inspect.signature(builder).parameters
    hidden = {"heights_m", "path"}
    unknown = sorted(set(kwargs) - set(params))
    if unknown:
        allowed = [p for p in params if p not in hidden]
        raise ValueError(f"{builder.__name__}() got unknown arguments {unknown}; allowed: {allowed}")
    missing = [p for p, v in params.items() if v.default is inspect.Parameter.empty and p not in kwargs]
    if missing and builder is from_array:
        raise ValueError(
            "a height array needs its cell size: terrain_kwargs={'cell_size_m': M} in gym.make (M: the spacing of "
            "its samples in metres), or make_terrain(array, cell_size_m=M)"
        )
    if missing:
        raise ValueError(f"{builder.__name__}() needs {missing} (in gym.make: terrain_kwargs={{...}})")
    return builder(**kwargs)
