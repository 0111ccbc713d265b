"""Terrain heightfields for the wheel-leg robot, built at run time and written into a MuJoCo hfield.

A :class:`Terrain` is a regular grid of heights (metres) with its placement in the world, where a run starts
and where it ends, and a written interpretation (``description``). :func:`wheelleg_env.model.build_model`
turns it into the model's ``hfield`` through :meth:`Terrain.hfield_spec` and
:meth:`Terrain.normalised_heights`.

Grid convention (exactly MuJoCo's hfield storage): ``heights_m[row, col]``; the row index runs along world y
and the column index along world x; row 0 is the field's -y edge and column 0 its -x edge. ``origin_xy_m``
is the world (x, y) of sample [0, 0]; sample [r, c] sits at ``origin + (c, r) * cell_size_m``. The samples
are the hfield's *vertices*, so a field of ``ncol`` columns spans ``(ncol - 1) * cell_size_m`` in x.

Built-in terrains (all start the robot at x = 0, y = 0, the model's home pose, and drive it along +x; the
field reaches :data:`BACK_MARGIN_M` behind the start and is centred on y = 0):

* :func:`flat`, :func:`slope` (a tilted plane), :func:`hills` (smooth random, slope-capped, per seed);
* :func:`paper`: the course of ZHANG Qing et al. (2024), section 3.3 / Fig. 13 (DIGEST.md section 5), with
  the interpretations listed in :data:`PAPER_FEATURE_SPECS`; :func:`paper_diagonal`: the same profile laid
  at an angle so that pitch and roll are excited together;
* :func:`from_array`: a user's heightfield (e.g. a DEM), validated; :func:`make_terrain`: by name.

Resolution: the tyre radius is 0.2 m, so a cell much finer than that is not felt. The default cell,
:data:`DEFAULT_CELL_SIZE_M` = track / 7 = 0.1043 m (about half a tyre radius), is the same for every built-in
terrain: 9-11 samples on each 15 / 30 deg ramp of the paper course (0.87-1.12 m long), corners rounded within one
cell, less than the tyre itself rounds them. It is a whole fraction of the track (the 0.73 m between the left and
right wheel mid-planes) so that the left and right wheels cross identical cells: MuJoCo splits each cell into two
triangle prisms and a tyre touching near a cell edge gets a contact from each, so the contact count - and with it
the tyre's sink - pulses as a wheel rolls across the grid. With the 0.1 m cell of earlier versions the two sides
pulsed out of phase and put 0.009 deg RMS of roll (0.016 deg peak) into the body on the paper course, which is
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

import inspect
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

import numpy as np

from wheelleg_env.geometry import GEOMETRY


@dataclass(frozen=True)
class HeightfieldSpec:
    """Where and how large the MuJoCo hfield is (filled from a :class:`Terrain` by
    :meth:`Terrain.hfield_spec`; read by ``wheelleg_env.model.scene_xml``, the floor above)."""

    nrow: int
    ncol: int
    half_x_m: float
    half_y_m: float
    elevation_m: float
    depth_m: float
    centre_x_m: float
    centre_y_m: float
    base_z_m: float


#: Every built-in field reaches this far behind the start (x = 0), so the rear wheels start on the field.
BACK_MARGIN_M = 4.0
#: A course ends this far before the field's +x edge (the robot is 1.9 m long: its nose stays on the field).
END_MARGIN_M = 3.0
#: Limits checked on every Terrain (and so on :func:`from_array`).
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
#: The robot's climbing limit (Table 1: max climbable slope): :func:`hills` never exceeds it.
CLIMB_LIMIT_DEG = 30.0

TERRAIN_NAMES: tuple[str, ...] = ("flat", "slope", "paper", "paper-diagonal", "hills")


class Feature(NamedTuple):
    """A marked stretch of a course: name and where it starts and ends along world x (at y = 0), metres."""

    name: str
    x_start_m: float
    x_end_m: float


@dataclass(frozen=True, eq=False)
class Terrain:
    """A heightfield in the world; see the module docstring for the grid convention.

    ``heights_m`` is stored as a read-only float64 copy. ``start_x_m`` is where an env places the robot's
    centre (at y = 0) and ``end_x_m`` where the run ends; ``features`` marks course features for plots.
    """

    name: str
    heights_m: np.ndarray
    cell_size_m: float
    origin_xy_m: tuple[float, float]
    start_x_m: float
    end_x_m: float
    description: str = ""
    features: tuple[Feature, ...] = field(default=())

    def __post_init__(self) -> None:
        try:
            h = np.array(self.heights_m, dtype=np.float64)  # a copy, whatever came in
        except (TypeError, ValueError) as exc:
            raise ValueError(f"heights_m must be a 2-D array of numbers (metres); got {type(self.heights_m)}") from exc
        if h.ndim != 2:
            raise ValueError(f"heights_m must be 2-D (nrow along y, ncol along x); got {h.ndim}-D shape {h.shape}")
        nrow, ncol = h.shape
        if min(nrow, ncol) < MIN_SAMPLES_PER_SIDE:
            raise ValueError(
                f"heights_m must be at least {MIN_SAMPLES_PER_SIDE} x {MIN_SAMPLES_PER_SIDE} samples; got {h.shape}"
            )
        if max(nrow, ncol) > MAX_SAMPLES_PER_SIDE or nrow * ncol > MAX_CELLS:
            raise ValueError(
                f"heights_m is too large: {h.shape} = {nrow * ncol} samples; allowed at most "
                f"{MAX_SAMPLES_PER_SIDE} per side and {MAX_CELLS} in all (coarsen the grid)"
            )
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
        return float(np.degrees(np.arctan(_max_gradient(self.heights_m, self.cell_size_m))))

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
# helpers


def _max_gradient(h: np.ndarray, cell_m: float) -> float:
    gx = np.abs(np.diff(h, axis=1)) / cell_m  # (nrow, ncol-1): dz/dx along each x edge
    gy = np.abs(np.diff(h, axis=0)) / cell_m  # (nrow-1, ncol): dz/dy along each y edge
    cx = np.maximum(gx[:-1, :], gx[1:, :])  # per cell (nrow-1, ncol-1)
    cy = np.maximum(gy[:, :-1], gy[:, 1:])
    return float(np.sqrt(cx * cx + cy * cy).max())


def _grid(length_m: float, width_m: float, cell_size_m: float) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """World x (from -BACK_MARGIN_M) and y (centred) sample coordinates, as 2-D arrays, and the origin."""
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


def _end_x(x_grid: np.ndarray) -> float:
    return max(float(x_grid[0, -1]) - END_MARGIN_M, 0.0)


# ------------------------------------------------------------------------------------------------------
# simple terrains


def flat(length_m: float = 60.0, width_m: float = 8.0, cell_size_m: float = DEFAULT_CELL_SIZE_M) -> Terrain:
    """Level ground at z = 0; the field spans x in [-4, length_m - 4] m and y in +-width_m / 2."""
    x, _, origin = _grid(length_m, width_m, cell_size_m)
    return Terrain(
        name="flat",
        heights_m=np.zeros_like(x),
        cell_size_m=cell_size_m,
        origin_xy_m=origin,
        start_x_m=0.0,
        end_x_m=_end_x(x),
        description=f"flat ground at z = 0, {length_m:g} m x {width_m:g} m, {cell_size_m:g} m cells",
    )


def slope(
    pitch_deg: float,
    roll_deg: float,
    length_m: float = 30.0,
    width_m: float = 8.0,
    cell_size_m: float = DEFAULT_CELL_SIZE_M,
) -> Terrain:
    """A tilted plane through z = 0 at the start (0, 0): z = x tan(pitch) + y tan(roll).

    Signs: ``pitch_deg > 0`` -> the ground rises toward +x (the robot, facing +x, stands nose-up);
    ``roll_deg > 0`` -> the ground rises toward +y (the robot's left side is higher). The angles are the
    plane's inclination seen along the x and the y axis (dz/dx = tan pitch, dz/dy = tan roll); |angle| <= 45.
    """
    for label, a in (("pitch_deg", pitch_deg), ("roll_deg", roll_deg)):
        if not (np.isfinite(a) and abs(a) <= 45.0):
            raise ValueError(f"{label} must be within [-45, 45] deg; got {a}")
    x, y, origin = _grid(length_m, width_m, cell_size_m)
    h = x * np.tan(np.radians(pitch_deg)) + y * np.tan(np.radians(roll_deg))
    return Terrain(
        name="slope",
        heights_m=h,
        cell_size_m=cell_size_m,
        origin_xy_m=origin,
        start_x_m=0.0,
        end_x_m=_end_x(x),
        description=(
            f"plane z = x tan({pitch_deg:g} deg) + y tan({roll_deg:g} deg): pitch > 0 rises toward +x, "
            f"roll > 0 rises toward +y; {length_m:g} m x {width_m:g} m, {cell_size_m:g} m cells"
        ),
    )


# ------------------------------------------------------------------------------------------------------
# the paper's course (section 3.3, Fig. 13; DIGEST.md section 5)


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
    x, _, origin = _grid(length, width_m, cell_size_m)
    return Terrain(
        name="paper",
        heights_m=paper_profile(x, run_in_m, gap_m),
        cell_size_m=cell_size_m,
        origin_xy_m=origin,
        start_x_m=0.0,
        end_x_m=_end_x(x),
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
    x, y, origin = _grid(length, width_m, cell_size_m)
    along_y0 = paper_features(run_in_m, gap_m)
    feats = tuple(Feature(f.name, f.x_start_m / np.cos(a), f.x_end_m / np.cos(a)) for f in along_y0)
    return Terrain(
        name="paper-diagonal",
        heights_m=paper_profile(x * np.cos(a) + y * np.sin(a), run_in_m, gap_m),
        cell_size_m=cell_size_m,
        origin_xy_m=origin,
        start_x_m=0.0,
        end_x_m=_end_x(x),
        description=(
            f"the paper course's profile at {angle_deg:g} deg to x: height = profile(x cos a + y sin a). "
            + _paper_description(cell_size_m)
        ),
        features=feats,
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
    x, y, origin = _grid(length_m, width_m, cell_size_m)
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
    steepest = _max_gradient(h, cell_size_m)
    cap = np.tan(np.radians(max_slope_deg))
    if steepest > cap:
        h *= cap / steepest * (1 - 1e-9)
    return Terrain(
        name="hills",
        heights_m=h,
        cell_size_m=cell_size_m,
        origin_xy_m=origin,
        start_x_m=0.0,
        end_x_m=_end_x(x),
        description=(
            f"random hills, seed {seed}: {HILLS_WAVES} plane waves, wavelength ~{wavelength_m:g} m, peak "
            f"{float(np.abs(h).max()):.3g} m (asked {amplitude_m:g} m), steepest slope <= {max_slope_deg:g} deg; "
            f"flat for x <= {HILLS_FLAT_PAD_M:g} m; {length_m:g} m x {width_m:g} m, {cell_size_m:g} m cells"
        ),
    )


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
