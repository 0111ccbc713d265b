"""The terrain floor's grid: :class:`Terrain` (a regular grid of heights in the world), its limits, and the
MuJoCo hfield placement it fills (:class:`HeightfieldSpec`).

A :class:`Terrain` is a regular grid of heights (metres) with its placement in the world, where a run starts
and where it ends, and a written interpretation (``description``). :func:`wheelleg_env.model.build_model`
turns it into the model's ``hfield`` through :meth:`Terrain.hfield_spec` and
:meth:`Terrain.normalised_heights`.

Grid convention (exactly MuJoCo's hfield storage): ``heights_m[row, col]``; the row index runs along world y
and the column index along world x; row 0 is the field's -y edge and column 0 its -x edge. ``origin_xy_m``
is the world (x, y) of sample [0, 0]; sample [r, c] sits at ``origin + (c, r) * cell_size_m``. The samples
are the hfield's *vertices*, so a field of ``ncol`` columns spans ``(ncol - 1) * cell_size_m`` in x.

Resolution: the tyre radius is 0.2 m, so a cell much finer than that is not felt. The default cell,
:data:`DEFAULT_CELL_SIZE_M` = track / 7 = 0.1043 m (about half a tyre radius), is the same for every built-in
terrain: 9-11 samples on each 15 / 30 deg ramp of the paper course (0.87-1.12 m long), corners rounded within one
cell, less than the tyre itself rounds them. It is a whole fraction of the track (the 0.73 m between the left and
right wheel mid-planes) so that the left and right wheels cross identical cells: MuJoCo splits each cell into two
triangle prisms and a tyre touching near a cell edge gets a contact from each, so the contact count - and with it
the tyre's sink - pulses as a wheel rolls across the grid. With a 0.1 m cell the two sides pulsed
out of phase and put 0.009 deg RMS of roll (0.016 deg peak) into the body on the paper course, which is
level across; at track / 7 the same run with the cylinders held shows 0.0003 deg RMS (``tests/test_terrain.py``).
MuJoCo's hfield collision visits every cell under each colliding geom's bounding box, so the field's *size*
costs only memory and compile time, but its *resolution* costs step time: measured on the paper course (2 ms
step, ``wheelleg bench``-style loop), narrow-phase collision takes 49 us per physics step at 5 cm against 18 us
at 10 cm (a plane: 1 us), i.e. 5 cm cells would make the terrain, not the robot, the bulk of the physics. Pass
``cell_size_m=0.73 / 14`` for a finer course that keeps the property.

Interpolation: :meth:`Terrain.height_at` is bilinear over the grid cell. MuJoCo splits each cell into two
triangles; the two agree exactly on the grid lines and on any terrain that varies along one axis only
(flat, slope, paper), and differ inside a cell by at most ``|h00 + h11 - h01 - h10| / 4`` (the cell's twist,
sub-millimetre for the smooth built-ins).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any, Mapping, NamedTuple

import numpy as np

from wheelleg_env.geometry import GEOMETRY

#: Every built-in field reaches this far behind the start (x = 0), so the rear wheels start on the field.
BACK_MARGIN_M = 4.0
#: A course ends this far before the field's +x edge (the robot is 1.9 m long: its nose stays on the field).
END_MARGIN_M = 3.0
#: Limits checked on every Terrain (and so on :func:`~wheelleg_env.terrain.files.from_array`).
MIN_CELL_SIZE_M = 0.005  # exclusive
MAX_CELL_SIZE_M = 10.0  # inclusive
#: Default cell of every built-in terrain: the track (left to right wheel mid-plane) / 7, see the module docstring.
DEFAULT_CELL_SIZE_M = 2.0 * GEOMETRY.leg_origin_y_m / 7.0
MIN_SAMPLES_PER_SIDE = 2
MAX_SAMPLES_PER_SIDE = 10_000
MAX_CELLS = 4_000_000  # 16 MB of float32 hfield data; build_model() compiles 2000 x 2000 in ~0.1 s
MAX_HEIGHT_RANGE_M = 100.0
#: Default base thickness of the hfield below its lowest point (MuJoCo's ``size[3]``).
HFIELD_DEPTH_M = 0.5
#: The robot's climbing limit (Table 1: max climbable slope): :func:`~wheelleg_env.terrain.fields.hills` never exceeds it.
CLIMB_LIMIT_DEG = 30.0



@dataclass(frozen=True)
class HeightfieldSpec:
    """Where and how large the MuJoCo hfield is (filled from a :class:`Terrain` by :meth:`Terrain.hfield_spec`)."""

    nrow: int
    ncol: int
    half_x_m: float
    half_y_m: float
    elevation_m: float
    depth_m: float
    centre_x_m: float
    centre_y_m: float
    base_z_m: float


class Feature(NamedTuple):
    """A marked stretch of a course: name and where it starts and ends along world x (at y = 0), metres."""

    name: str
    x_start_m: float
    x_end_m: float


@dataclass(frozen=True, eq=False)
class Terrain:
    """A heightfield in the world; see the module docstring for the grid convention.

    ``heights_m`` is stored as a read-only float64 copy, made after its shape, dtype and size are checked
    (:func:`check_height_grid`), so a huge array is refused without being copied. ``start_x_m`` is where an env
    places the robot's centre (at y = 0) and ``end_x_m`` where the run ends; ``features`` marks course features
    for plots.
    """

    name: str
    heights_m: np.ndarray
    cell_size_m: float
    origin_xy_m: tuple[float, float]
    start_x_m: float
    end_x_m: float
    description: str = ""
    features: tuple[Feature, ...] = field(default=())
    #: Where a user's field came from (file, sha256, cell, heading, ...), JSON-ready; empty for built-ins.
    source: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # shape, dtype and size are checked on the array as given (a view, a memmap), before the one copy
        h = np.array(check_height_grid(self.heights_m), dtype=np.float64)
        nrow, ncol = h.shape
        bad = ~np.isfinite(h)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise ValueError(
                f"heights_m must be finite (no NaN or inf): {int(bad.sum())} bad value(s), first at "
                f"[{r}, {c}] = {h[r, c]}"
            )
        span = float(h.max() - h.min())
        if span > MAX_HEIGHT_RANGE_M:
            raise ValueError(f"height range (max - min) is {span:.6g} m; allowed at most {MAX_HEIGHT_RANGE_M:g} m")
        cell = float(self.cell_size_m)
        if not (np.isfinite(cell) and MIN_CELL_SIZE_M < cell <= MAX_CELL_SIZE_M):
            raise ValueError(
                f"cell_size_m must be finite and in ({MIN_CELL_SIZE_M:g}, {MAX_CELL_SIZE_M:g}] m; "
                f"got {self.cell_size_m}"
            )
        try:
            origin = tuple(float(v) for v in np.asarray(self.origin_xy_m, dtype=np.float64).ravel())
        except (TypeError, ValueError):
            origin = ()
        if len(origin) != 2 or not np.all(np.isfinite(origin)):
            raise ValueError(f"origin_xy_m must be two finite numbers (x, y) in metres; got {self.origin_xy_m}")
        x_lo, x_hi = origin[0], origin[0] + (ncol - 1) * cell
        start, end = float(self.start_x_m), float(self.end_x_m)
        if not (x_lo <= start <= end <= x_hi):
            raise ValueError(
                f"need {x_lo:.6g} <= start_x_m <= end_x_m <= {x_hi:.6g} (the field's x extent); "
                f"got start_x_m={start:.6g}, end_x_m={end:.6g}"
            )
        h.setflags(write=False)
        object.__setattr__(self, "heights_m", h)
        object.__setattr__(self, "cell_size_m", cell)
        object.__setattr__(self, "origin_xy_m", origin)
        object.__setattr__(self, "start_x_m", start)
        object.__setattr__(self, "end_x_m", end)
        object.__setattr__(self, "features", tuple(Feature(str(n), float(a), float(b)) for n, a, b in self.features))
        object.__setattr__(self, "source", dict(self.source))

    # --- grid -----------------------------------------------------------------------------------------
    @property
    def nrow(self) -> int:
        return int(self.heights_m.shape[0])

    @property
    def ncol(self) -> int:
        return int(self.heights_m.shape[1])

    @property
    def xs_m(self) -> np.ndarray:
        """World x of each column."""
        return self.origin_xy_m[0] + self.cell_size_m * np.arange(self.ncol)

    @property
    def ys_m(self) -> np.ndarray:
        """World y of each row."""
        return self.origin_xy_m[1] + self.cell_size_m * np.arange(self.nrow)

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the field."""
        (x0, y0), c = self.origin_xy_m, self.cell_size_m
        return (x0, x0 + (self.ncol - 1) * c, y0, y0 + (self.nrow - 1) * c)

    def sha256(self) -> str:
        """SHA-256 of the height grid (float64, C order): identifies the field in records without the array."""
        return hashlib.sha256(np.ascontiguousarray(self.heights_m).tobytes()).hexdigest()

    def describe(self) -> dict[str, Any]:
        """JSON-ready record of the field (name, shape, cell, extent, course, sha256, source); never the array."""
        x0, x1, y0, y1 = self.bounds_m
        return {
            "name": self.name,
            "shape": [self.nrow, self.ncol],
            "cell_size_m": self.cell_size_m,
            "extent_m": {"x": [x0, x1], "y": [y0, y1]},
            "start_x_m": self.start_x_m,
            "end_x_m": self.end_x_m,
            "height_range_m": [float(self.heights_m.min()), float(self.heights_m.max())],
            "sha256": self.sha256(),
            **({"source": dict(self.source)} if self.source else {}),
        }

    # --- queries --------------------------------------------------------------------------------------
    def height_at(self, x_m: Any, y_m: Any) -> Any:
        """Ground height (m) at world (x, y), bilinear in the grid cell; broadcasts; outside clamps to the edge.

        Returns a float for scalar input, else an array of the broadcast shape.
        """
        x, y = np.broadcast_arrays(np.asarray(x_m, dtype=np.float64), np.asarray(y_m, dtype=np.float64))
        u = np.clip((x - self.origin_xy_m[0]) / self.cell_size_m, 0.0, self.ncol - 1)
        v = np.clip((y - self.origin_xy_m[1]) / self.cell_size_m, 0.0, self.nrow - 1)
        c0 = np.minimum(np.floor(u).astype(np.intp), self.ncol - 2)
        r0 = np.minimum(np.floor(v).astype(np.intp), self.nrow - 2)
        fu, fv = u - c0, v - r0
        h = self.heights_m
        z = (
            (1 - fv) * ((1 - fu) * h[r0, c0] + fu * h[r0, c0 + 1])
            + fv * ((1 - fu) * h[r0 + 1, c0] + fu * h[r0 + 1, c0 + 1])
        )
        return float(z) if z.ndim == 0 else z

    def slope_at(self, x_m: Any, y_m: Any, step_m: float | None = None) -> tuple[Any, Any]:
        """(dz/dx, dz/dy) at world (x, y) by central differences of :meth:`height_at`; broadcasts.

        The default step is 1e-3 cells: the local gradient of the bilinear surface (at a cell edge, the mean
        of the two sides). Pass a larger ``step_m`` (e.g. a tyre radius) for a smoothed slope. At the field's
        edge the clamped height makes the outward difference one-sided (half the true slope).
        """
        d = 1e-3 * self.cell_size_m if step_m is None else float(step_m)
        if not d > 0:
            raise ValueError(f"step_m must be > 0; got {step_m}")
        x, y = np.asarray(x_m, dtype=np.float64), np.asarray(y_m, dtype=np.float64)
        dzdx = (np.asarray(self.height_at(x + d, y)) - self.height_at(x - d, y)) / (2 * d)
        dzdy = (np.asarray(self.height_at(x, y + d)) - self.height_at(x, y - d)) / (2 * d)
        if dzdx.ndim == 0:
            return float(dzdx), float(dzdy)
        return dzdx, dzdy

    def max_slope_deg(self) -> float:
        """Upper bound on the steepest slope anywhere on the surface (bilinear or MuJoCo's triangles), deg.

        Per cell, |grad|^2 <= max(edge dz/dx)^2 + max(edge dz/dy)^2 over the cell's four edges.
        """
        return float(np.degrees(np.arctan(max_gradient(self.heights_m, self.cell_size_m))))

    # --- MuJoCo ---------------------------------------------------------------------------------------
    def hfield_spec(self, depth_m: float = HFIELD_DEPTH_M):
        """The MuJoCo hfield's size and placement: vertices on the grid samples, normalised 0 at the min height.

        MuJoCo's hfield spans [-half_x, half_x] x [-half_y, half_y] around its geom with vertices on both
        edges, so half_x = (ncol - 1) * cell / 2; the geom sits at the field's centre, at z = min height.
        """
        x_min, x_max, y_min, y_max = self.bounds_m
        return HeightfieldSpec(
            nrow=self.nrow,
            ncol=self.ncol,
            half_x_m=(x_max - x_min) / 2,
            half_y_m=(y_max - y_min) / 2,
            elevation_m=self._elevation_m(),
            depth_m=float(depth_m),
            centre_x_m=(x_min + x_max) / 2,
            centre_y_m=(y_min + y_max) / 2,
            base_z_m=float(self.heights_m.min()),
        )

    def normalised_heights(self) -> np.ndarray:
        """Heights as MuJoCo's hfield data: float32 in [0, 1], (h - min) / elevation, same shape as the grid."""
        h = self.heights_m
        return np.clip((h - h.min()) / self._elevation_m(), 0.0, 1.0).astype(np.float32)

    def _elevation_m(self) -> float:
        return max(float(self.heights_m.max() - self.heights_m.min()), 1e-3)  # a flat field stays valid


# ------------------------------------------------------------------------------------------------------
# checks


def check_height_grid(heights: Any, what: str = "heights_m") -> np.ndarray:
    """``heights`` as an array (no copy where it already is one), with its shape, dtype and size checked.

    Nothing is copied or read here beyond the array's header, so a 12,000 x 12,000 array (or a memmap of one) is
    refused at once. Allowed: 2-D, an integer or floating dtype (bool and complex are refused), at least
    :data:`MIN_SAMPLES_PER_SIDE` and at most :data:`MAX_SAMPLES_PER_SIDE` samples per side and
    :data:`MAX_CELLS` in all. Raises ValueError naming what was wrong and what is allowed.
    """
    if isinstance(heights, np.ndarray):
        h = heights
    else:
        try:
            h = np.asarray(heights)  # a list is already in memory; asarray is its one conversion
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"{what} must be a 2-D array of numbers (metres); got {type(heights).__name__} ({exc})"
            ) from exc
    if h.ndim != 2:
        raise ValueError(f"{what} must be 2-D (nrow along y, ncol along x); got {h.ndim}-D shape {h.shape}")
    if h.dtype.kind not in "iuf":
        raise ValueError(
            f"{what} must hold real numbers: a 2-D array of numbers (metres) with an integer or floating dtype; "
            f"got dtype {h.dtype}"
        )
    nrow, ncol = h.shape
    if min(nrow, ncol) < MIN_SAMPLES_PER_SIDE:
        raise ValueError(
            f"{what} must be at least {MIN_SAMPLES_PER_SIDE} x {MIN_SAMPLES_PER_SIDE} samples; got {h.shape}"
        )
    if max(nrow, ncol) > MAX_SAMPLES_PER_SIDE or nrow * ncol > MAX_CELLS:
        raise ValueError(
            f"{what} is too large: {h.shape} = {nrow * ncol} samples; allowed at most "
            f"{MAX_SAMPLES_PER_SIDE} per side and {MAX_CELLS} in all (coarsen the grid)"
        )
    return h


def cell_slopes_deg(h: np.ndarray, cell_m: float) -> np.ndarray:
    """Per grid cell, an upper bound on the surface's slope (deg), shape (nrow - 1, ncol - 1).

    |grad|^2 <= max(edge dz/dx)^2 + max(edge dz/dy)^2 over the cell's four edges (bilinear or MuJoCo's triangles).
    """
    return np.degrees(np.arctan(cell_gradients(h, cell_m)))


#: The robot's footprint about its centre (overall size, Table 1): half length along x, half width along y.
ROBOT_HALF_LENGTH_M = GEOMETRY.overall_length_m / 2
ROBOT_HALF_WIDTH_M = GEOMETRY.overall_width_m / 2


def robot_fit_problem(terrain: "Terrain", y_m: float = 0.0) -> str | None:
    """Why the robot's path does not lie on ``terrain`` (None if it does), with the numbers.

    The path: the robot's footprint (:data:`ROBOT_HALF_LENGTH_M` x :data:`ROBOT_HALF_WIDTH_M` about its centre)
    at every point from (start_x_m, y_m) to (end_x_m, y_m), the line the course envs drive.
    """
    x_lo, x_hi, y_lo, y_hi = terrain.bounds_m
    a, w = ROBOT_HALF_LENGTH_M, ROBOT_HALF_WIDTH_M
    out = []
    if terrain.start_x_m - a < x_lo - 1e-9:
        out.append(
            f"the robot's rear at the start (x = {terrain.start_x_m:.3g} - {a:.3g} m) is behind the field's -x edge "
            f"x = {x_lo:.4g} m"
        )
    if terrain.end_x_m + a > x_hi + 1e-9:
        out.append(
            f"the robot's nose at the end (x = {terrain.end_x_m:.4g} + {a:.3g} m) is past the field's +x edge "
            f"x = {x_hi:.4g} m"
        )
    if y_m - w < y_lo - 1e-9 or y_m + w > y_hi + 1e-9:
        out.append(
            f"the driving line y = {y_m:g} m with the robot's half width {w:.3g} m needs y in "
            f"[{y_m - w:.3g}, {y_m + w:.3g}] m on the field, which spans y in [{y_lo:.4g}, {y_hi:.4g}] m"
        )
    if not out:
        return None
    return f"field {terrain.name!r} does not hold the robot's path: " + "; ".join(out)


def path_slope(terrain: "Terrain", y_m: float = 0.0) -> tuple[float, float, float]:
    """The steepest cell slope (deg) under the robot's path, and the world (x, y) of that cell's centre (m).

    Cells whose centre lies within the footprint swept from the start to the end (see :func:`robot_fit_problem`).
    """
    slopes = cell_slopes_deg(terrain.heights_m, terrain.cell_size_m)
    c = terrain.cell_size_m
    xc = terrain.origin_xy_m[0] + c * (np.arange(terrain.ncol - 1) + 0.5)
    yc = terrain.origin_xy_m[1] + c * (np.arange(terrain.nrow - 1) + 0.5)
    cols = (xc >= terrain.start_x_m - ROBOT_HALF_LENGTH_M) & (xc <= terrain.end_x_m + ROBOT_HALF_LENGTH_M)
    rows = np.abs(yc - y_m) <= ROBOT_HALF_WIDTH_M + c / 2
    if not cols.any() or not rows.any():
        return 0.0, float(terrain.start_x_m), float(y_m)
    sub = slopes[np.ix_(rows, cols)]
    r, k = np.unravel_index(int(np.argmax(sub)), sub.shape)
    return float(sub[r, k]), float(xc[cols][k]), float(yc[rows][r])


# ------------------------------------------------------------------------------------------------------
# helpers shared by the built-in terrains


def max_gradient(h: np.ndarray, cell_m: float) -> float:
    """Upper bound on |grad h| over the grid's cells (see :meth:`Terrain.max_slope_deg`)."""
    return float(cell_gradients(h, cell_m).max())


def cell_gradients(h: np.ndarray, cell_m: float) -> np.ndarray:
    """Per cell (nrow - 1, ncol - 1), an upper bound on |grad h| from the edge differences of its four edges."""
    gx = np.abs(np.diff(h, axis=1)) / cell_m  # (nrow, ncol-1): dz/dx along each x edge
    gy = np.abs(np.diff(h, axis=0)) / cell_m  # (nrow-1, ncol): dz/dy along each y edge
    cx = np.maximum(gx[:-1, :], gx[1:, :])  # per cell (nrow-1, ncol-1)
    cy = np.maximum(gy[:, :-1], gy[:, 1:])
    return np.sqrt(cx * cx + cy * cy)


def course_grid(
    length_m: float, width_m: float, cell_size_m: float
) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """A built-in course's samples: world x (from -BACK_MARGIN_M) and y (centred) as 2-D arrays, and the origin."""
    for label, v in (("length_m", length_m), ("width_m", width_m)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{label} must be a finite length > 0 m; got {v}")
    if not (np.isfinite(cell_size_m) and MIN_CELL_SIZE_M < cell_size_m <= MAX_CELL_SIZE_M):
        raise ValueError(f"cell_size_m must be in ({MIN_CELL_SIZE_M:g}, {MAX_CELL_SIZE_M:g}] m; got {cell_size_m}")
    ncol = max(int(round(length_m / cell_size_m)) + 1, 2)
    nrow = max(int(round(width_m / cell_size_m)) + 1, 2)
    origin = (-BACK_MARGIN_M, -(nrow - 1) * cell_size_m / 2)
    xs = origin[0] + cell_size_m * np.arange(ncol)
    ys = origin[1] + cell_size_m * np.arange(nrow)
    x, y = np.meshgrid(xs, ys)  # shape (nrow, ncol): row = y, column = x
    return x, y, origin


def course_end_x(x_grid: np.ndarray) -> float:
    """Where a built-in course ends: END_MARGIN_M before the field's +x edge (never before the start)."""
    return max(float(x_grid[0, -1]) - END_MARGIN_M, 0.0)


def course_terrain(
    name: str, heights_m: np.ndarray, x_grid: np.ndarray, origin: tuple[float, float], cell_size_m: float,
    **fields: Any,
) -> "Terrain":
    """A built-in course on a :func:`course_grid`: driven from x = 0 to :func:`course_end_x`; ``fields`` are the
    rest of :class:`Terrain`'s (``description``, ``features``)."""
    return Terrain(name=name, heights_m=heights_m, cell_size_m=cell_size_m, origin_xy_m=origin, start_x_m=0.0,
                   end_x_m=course_end_x(x_grid), **fields)
