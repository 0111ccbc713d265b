"""User heightfields: a height array (:func:`from_array`) or a height file (:func:`from_file`), checked.

**Arrays** follow the env's grid convention (:mod:`wheelleg_env.terrain.grid`): ``heights_m[row, col]``, rows
across the driving direction (world y), columns along it (world x). Without ``origin_xy_m`` the field is centred
across the driving line y = 0, and the course runs from 2 m inside its -x edge to 2 m inside its +x edge.

**Files** (:func:`from_file`, ``wheelleg eval --terrain FILE``):

==============  ================================================================================================
``.npy``        one 2-D array, rows across, columns along (as an array above); ``cell_size_m`` required
``.npz``        the array ``heights_m`` (or the archive's only array) and optionally a scalar ``cell_size_m``
``.csv``        comma-separated numbers, one row of the grid per line (rows across); ``cell_size_m`` required
``.tif/.tiff``  GeoTIFF, band 1, read with rasterio: the CRS must be projected in metres (a geographic CRS,
                in degrees, is refused: project it first, e.g. ``gdalwarp -t_srs EPSG:32633 in.tif out.tif``),
                the affine transform north-up without rotation and with square cells (the cell size comes from
                it); the file's x axis is east
==============  ================================================================================================

Placement (all in metres, in the file's own frame: sample [0, 0] at (0, 0) for arrays in files, the CRS's
easting / northing for GeoTIFF):

* ``heading_deg`` (default 0): the driving direction, counter-clockwise from the file's x axis (the columns;
  east for a GeoTIFF);
* ``origin_xy`` (default: none): the point where the robot starts. Without it the driving line passes through
  the field's centre along the heading, and the robot starts :data:`RUN_IN_M` before the line enters the file;
* the course is driven to the far edge: it ends :data:`~wheelleg_env.terrain.grid.END_MARGIN_M` before the line
  leaves the file. The world field reaches :data:`~wheelleg_env.terrain.grid.BACK_MARGIN_M` behind the start
  and is centred across the driving line, at most :data:`MAX_HALF_WIDTH_M` to each side.
* Outside the file (the run-in, and corners a heading leaves uncovered) every world sample takes the height of
  the nearest sample on the file's edge: the run-in is flat along a line that meets the edge squarely.

Resampling (``resample=True``, the default): onto the env's grid of
:data:`~wheelleg_env.terrain.grid.DEFAULT_CELL_SIZE_M` (track / 7, so the left and right wheels cross identical cells), by bilinear interpolation of the file's samples
(``scipy.ndimage.map_coordinates``, order 1); where the file is finer than the target cell by a factor k >= 2,
it is first averaged over k x k samples (``scipy.ndimage.uniform_filter``) so that no detail finer than a cell
aliases. ``resample=False`` keeps the file's cell (the world grid is then the file's grid rotated by the heading).

No-data: NaN samples and, in a GeoTIFF, the band's nodata value are refused, naming how many and where; with
``fill_nodata=True`` each is filled with the height of the nearest valid sample
(``scipy.ndimage.distance_transform_edt``).

Checks (each message names the file, what was wrong, and what is allowed): the file's size is read from its
header and refused above :data:`MAX_FILE_SAMPLES` before the data is read; the path (the robot's footprint from
the start to the end) must lie on the file; a slope under the path steeper than the robot's climbing limit
(:data:`~wheelleg_env.terrain.grid.CLIMB_LIMIT_DEG`) warns with its location; a field much wider than long warns
that it may be transposed. The returned :class:`Terrain` keeps a ``source`` record (file, sha256, cell, heading,
start) for reports, never the array.
"""

from __future__ import annotations

import hashlib
import math
import warnings
import zipfile
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from wheelleg_env.terrain.grid import (
    BACK_MARGIN_M,
    CLIMB_LIMIT_DEG,
    DEFAULT_CELL_SIZE_M,
    END_MARGIN_M,
    MAX_CELL_SIZE_M,
    MIN_CELL_SIZE_M,
    ROBOT_HALF_LENGTH_M,
    ROBOT_HALF_WIDTH_M,
    Terrain,
    check_height_grid,
    path_slope,
    robot_fit_problem,
)

#: Flat run-in (m) between the start and the file's edge when no origin is given.
RUN_IN_M = 5.0
#: The world field reaches at most this far (m) to each side of the driving line.
MAX_HALF_WIDTH_M = 8.0
#: Largest file accepted (samples), checked from the header before the data is read (200 MB of float64).
MAX_FILE_SAMPLES = 25_000_000
#: Largest CSV accepted (bytes), checked before it is read.
MAX_CSV_BYTES = 400_000_000
#: A field this many times wider than long warns "transposed?".
TRANSPOSED_RATIO = 3.0
#: Shortest course (m) from the start to the end.
MIN_COURSE_M = 2.0
FILE_SUFFIXES: tuple[str, ...] = (".npy", ".npz", ".csv", ".tif", ".tiff")
_METRE_UNITS = ("metre", "meter", "metres", "meters", "m")


class TerrainFileError(ValueError):
    """A height file that cannot be used: the message names the file, what was wrong and what is allowed."""


class TerrainWarning(UserWarning):
    """A field that can be driven but likely not as meant (a slope past the robot's limit, a transposed grid)."""


# ------------------------------------------------------------------------------------------------------
# arrays


def from_array(
    heights_m: Any,
    cell_size_m: float,
    origin_xy_m: tuple[float, float] | None = None,
    name: str = "user",
    start_x_m: float | None = None,
    end_x_m: float | None = None,
) -> Terrain:
    """A user's heightfield (e.g. a DEM), copied and checked (ValueError says what is wrong and what is allowed).

    ``heights_m[row, col]``: rows along y (row 0 at the -y edge), columns along x (column 0 at the -x edge);
    ``origin_xy_m`` is the world (x, y) of sample [0, 0]; left out, the field is centred across the driving line
    y = 0 with column 0 at x = 0. Allowed: a 2-D array of real numbers, 2 to 10,000 samples per side and at most
    4,000,000 in all (checked before the array is copied), finite, a height range <= 100 m, ``cell_size_m`` in
    (0.005, 10] m. Defaults: the start 2 m inside the -x edge and the end 2 m inside the +x edge (the field's
    middle x if it is shorter than 4 m). The robot's path (its footprint from the start to the end along y = 0)
    must lie on the field. Warns (:class:`TerrainWarning`) on a slope under the path past the climbing limit or
    a field much wider than long.
    """
    h = check_height_grid(heights_m)
    cell = _check_cell(cell_size_m)
    nrow, ncol = h.shape
    if origin_xy_m is None:
        origin_xy_m = (0.0, -(nrow - 1) * cell / 2)
    start, end = start_x_m, end_x_m
    try:
        x0 = float(np.ravel(origin_xy_m)[0])
    except (IndexError, TypeError, ValueError):
        x0 = float("nan")  # Terrain reports the bad origin
    if np.isfinite(x0):
        x1 = x0 + (ncol - 1) * cell
        mid = (x0 + x1) / 2
        start = min(x0 + 2.0, mid) if start is None else start
        end = max(x1 - 2.0, mid) if end is None else end
    t = Terrain(  # Terrain validates everything else and reports the first problem
        name=str(name),
        heights_m=h,
        cell_size_m=cell,
        origin_xy_m=origin_xy_m,
        start_x_m=0.0 if start is None else start,
        end_x_m=0.0 if end is None else end,
        description=f"user heightfield, {nrow} rows (y) x {ncol} columns (x) at {cell:g} m cells, "
        f"sample [0, 0] at {tuple(float(v) for v in np.ravel(origin_xy_m))}",
    )
    problem = robot_fit_problem(t)
    if problem:
        raise ValueError(problem + " (leave origin_xy_m out to centre the field across the driving line)")
    warn_field(t)
    return t


def _check_cell(cell_size_m: Any, what: str = "cell_size_m") -> float:
    try:
        cell = float(cell_size_m)
    except (TypeError, ValueError):
        cell = float("nan")
    if isinstance(cell_size_m, bool) or not (np.isfinite(cell) and MIN_CELL_SIZE_M < cell <= MAX_CELL_SIZE_M):
        raise ValueError(
            f"{what} must be finite and in ({MIN_CELL_SIZE_M:g}, {MAX_CELL_SIZE_M:g}] m; got {cell_size_m!r}"
        )
    return cell


def field_warnings(terrain: Terrain) -> list[str]:
    """What looks wrong but can be driven: the steepest slope under the path past the robot's climbing limit
    (with its location), a field much wider than long (transposed?)."""
    out = []
    slope, x, y = path_slope(terrain)
    if slope > CLIMB_LIMIT_DEG:
        out.append(
            f"field {terrain.name!r}: the steepest slope under the path is {slope:.1f} deg at x = {x:.2f} m, "
            f"y = {y:.2f} m, past the robot's {CLIMB_LIMIT_DEG:g} deg climbing limit (Table 1)"
        )
    x0, x1, y0, y1 = terrain.bounds_m
    if (y1 - y0) > TRANSPOSED_RATIO * (x1 - x0):
        out.append(
            f"field {terrain.name!r} is {y1 - y0:.1f} m wide (rows, across) and {x1 - x0:.1f} m long (columns, "
            f"along the driving direction): transposed? Rows run across the driving direction, columns along it "
            f"(pass heights.T, or a heading)"
        )
    return out


def warn_field(terrain: Terrain) -> None:
    """Issue :func:`field_warnings` as :class:`TerrainWarning` s."""
    for msg in field_warnings(terrain):
        warnings.warn(msg, TerrainWarning, stacklevel=3)


# ------------------------------------------------------------------------------------------------------
# files: read a grid in the file's own frame


class _FileGrid:
    """A file's heights in the file's order, its cell, and the (x, y) of the sample that becomes [0, 0] once the
    rows and columns named in ``flip`` are reversed (so that rows run along increasing y, columns along x)."""

    def __init__(
        self,
        heights: np.ndarray,
        cell_m: float,
        origin_xy: tuple[float, float],
        info: dict[str, Any],
        flip: tuple[bool, bool] = (False, False),
    ):
        self.heights, self.cell_m, self.origin_xy, self.info, self.flip = heights, cell_m, origin_xy, info, flip

    def oriented(self, heights: np.ndarray) -> np.ndarray:
        out = heights[::-1, :] if self.flip[0] else heights
        return np.ascontiguousarray(out[:, ::-1] if self.flip[1] else out)


def _err(path: Path, what: str, allowed: str) -> TerrainFileError:
    return TerrainFileError(f"{path}: {what}; allowed: {allowed}")


def _check_header(path: Path, shape: tuple[int, ...], dtype: np.dtype) -> None:
    """Shape, dtype and size from the file's header, before its data is read."""
    if len(shape) != 2:
        raise _err(path, f"{len(shape)}-D array of shape {tuple(shape)}", "a 2-D grid of heights (rows across, "
                   "columns along the driving direction)")
    if dtype.kind not in "iuf":
        raise _err(path, f"dtype {dtype}", "real numbers (an integer or floating dtype; no bool, complex or text)")
    n = int(shape[0]) * int(shape[1])
    if n > MAX_FILE_SAMPLES:
        raise _err(path, f"too large: {shape[0]} x {shape[1]} = {n} samples (not read)",
                   f"at most {MAX_FILE_SAMPLES} samples; crop or coarsen it first")
    if min(shape) < 2:
        raise _err(path, f"shape {tuple(shape)}", "at least 2 x 2 samples")


def _need_cell(path: Path, cell_size_m: float | None) -> float:
    if cell_size_m is None:
        raise _err(path, "no cell size (this format carries none)", "pass cell_size_m= (--cell-size M), the "
                   "spacing of the file's samples in metres")
    try:
        return _check_cell(cell_size_m)
    except ValueError as exc:
        raise TerrainFileError(f"{path}: {exc}") from None


def _read_npy(path: Path, cell_size_m: float | None) -> _FileGrid:
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)  # a memmap: only the header is read here
    except (OSError, ValueError) as exc:
        raise _err(path, f"unreadable as .npy ({exc})", "a NumPy .npy file of one 2-D numeric array") from None
    _check_header(path, arr.shape, arr.dtype)
    return _FileGrid(np.asarray(arr, dtype=np.float64), _need_cell(path, cell_size_m), (0.0, 0.0), {})


def _read_npz(path: Path, cell_size_m: float | None) -> _FileGrid:
    allowed = "a .npz holding 'heights_m' (or one array) and optionally a scalar 'cell_size_m'"
    try:
        zf = zipfile.ZipFile(path)
    except (OSError, zipfile.BadZipFile) as exc:
        raise _err(path, f"unreadable as .npz ({exc})", allowed) from None
    with zf:
        members = [n for n in zf.namelist() if n.endswith(".npy")]
        names = [n[:-4] for n in members]
        if "heights_m" in names:
            key = "heights_m"
        elif len([n for n in names if n != "cell_size_m"]) == 1:
            key = next(n for n in names if n != "cell_size_m")
        else:
            raise _err(path, f"arrays {names}", allowed)
        try:
            with zf.open(key + ".npy") as f:  # the member's header only: shape and dtype before its data
                major, _ = np.lib.format.read_magic(f)
                read = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
                shape, _, dtype = read(f)
        except (OSError, ValueError) as exc:
            raise _err(path, f"member {key!r} unreadable ({exc})", allowed) from None
        _check_header(path, shape, np.dtype(dtype))
    with np.load(path, allow_pickle=False) as data:
        heights = np.asarray(data[key], dtype=np.float64)
        if "cell_size_m" in data.files:
            stored = data["cell_size_m"]
            if stored.shape != ():
                raise _err(path, f"cell_size_m of shape {stored.shape}", "a scalar cell size in metres")
            if cell_size_m is not None and not math.isclose(float(cell_size_m), float(stored), rel_tol=1e-9):
                raise _err(path, f"cell size {cell_size_m} given, {float(stored)} stored", "one of them (leave "
                           "--cell-size out to use the stored one)")
            cell_size_m = float(stored)
    return _FileGrid(heights, _need_cell(path, cell_size_m), (0.0, 0.0), {})


def _read_csv(path: Path, cell_size_m: float | None) -> _FileGrid:
    allowed = "comma-separated numbers, one grid row (across the driving direction) per line"
    size = path.stat().st_size
    if size > MAX_CSV_BYTES:
        raise _err(path, f"too large: {size} bytes (not read)", f"at most {MAX_CSV_BYTES} bytes; crop or coarsen it")
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        first = f.readline()
    ncol = len(first.split(","))
    nrow_est = max(size // max(len(first), 1), 1)
    if ncol * nrow_est > 2 * MAX_FILE_SAMPLES:
        raise _err(path, f"too large: about {nrow_est} x {ncol} samples (not read)",
                   f"at most {MAX_FILE_SAMPLES} samples; crop or coarsen it first")
    try:
        arr = np.loadtxt(path, delimiter=",", ndmin=2, dtype=np.float64)
    except (OSError, ValueError) as exc:
        raise _err(path, f"unreadable as CSV ({str(exc).splitlines()[0]})", allowed) from None
    _check_header(path, arr.shape, arr.dtype)
    return _FileGrid(arr, _need_cell(path, cell_size_m), (0.0, 0.0), {})


def _read_geotiff(path: Path, cell_size_m: float | None) -> _FileGrid:
    try:
        import rasterio
    except ImportError:  # pragma: no cover - a declared dependency
        raise _err(path, "rasterio is not installed", "pip install rasterio to read GeoTIFF") from None
    try:
        ds = rasterio.open(path)
    except Exception as exc:  # rasterio raises its own RasterioIOError and friends
        raise _err(path, f"unreadable as GeoTIFF ({exc})", "a single-band GeoTIFF of heights") from None
    with ds:
        if ds.count != 1:
            raise _err(path, f"{ds.count} bands", "a single-band elevation raster (extract the band first)")
        _check_header(path, (ds.height, ds.width), np.dtype(ds.dtypes[0]))
        crs = ds.crs
        if crs is None:
            raise _err(path, "no CRS", "a projected CRS in metres (e.g. UTM); assign one with gdal_edit.py -a_srs")
        if crs.is_geographic:
            raise _err(path, f"geographic CRS {crs.to_string()} (degrees, not metres)",
                       "a projected CRS in metres: project it first, e.g. gdalwarp -t_srs EPSG:<your UTM zone> "
                       f"{path.name} projected.tif")
        units = (crs.linear_units or "").lower()
        if units not in _METRE_UNITS:
            raise _err(path, f"CRS {crs.to_string()} in {units or 'unknown units'}",
                       "a projected CRS in metres (reproject with gdalwarp -t_srs)")
        tr = ds.transform
        if abs(tr.b) > 1e-12 or abs(tr.d) > 1e-12:
            raise _err(path, f"a rotated or sheared affine transform {tuple(tr)[:6]}",
                       "north-up rasters (warp it with gdalwarp first)")
        if not math.isclose(abs(tr.a), abs(tr.e), rel_tol=1e-6):
            raise _err(path, f"non-square cells {abs(tr.a):g} x {abs(tr.e):g} m",
                       "square cells (resample with gdalwarp -tr)")
        cell = abs(float(tr.a))
        if cell_size_m is not None and not math.isclose(float(cell_size_m), cell, rel_tol=1e-6):
            raise _err(path, f"cell size {cell_size_m} given, {cell:g} m in the transform",
                       "leave --cell-size out for a GeoTIFF (its transform has the cell)")
        try:
            cell = _check_cell(cell)
        except ValueError as exc:
            raise TerrainFileError(f"{path}: {exc}") from None
        band = ds.read(1, masked=True)
        nodata = ds.nodata
        crs_text = crs.to_string()
    heights = np.ma.filled(band.astype(np.float64), np.nan)
    # sample centres: x = c + (col + 0.5) a, y = f + (row + 0.5) e; [0, 0] becomes the lowest x and y
    nrow, ncol = heights.shape
    x0, y0 = float(tr.c + 0.5 * tr.a), float(tr.f + 0.5 * tr.e)
    if tr.a < 0:
        x0 += (ncol - 1) * float(tr.a)
    if tr.e < 0:
        y0 += (nrow - 1) * float(tr.e)
    info = {"crs": crs_text, "nodata": nodata}
    return _FileGrid(heights, cell, (x0, y0), info, flip=(bool(tr.e < 0), bool(tr.a < 0)))


_READERS = {".npy": _read_npy, ".npz": _read_npz, ".csv": _read_csv, ".tif": _read_geotiff, ".tiff": _read_geotiff}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _fill_nodata(path: Path, h: np.ndarray, fill: bool) -> tuple[np.ndarray, int]:
    bad = ~np.isfinite(h)
    n = int(bad.sum())
    if not n:
        return h, 0
    if n == bad.size:
        raise _err(path, "no valid sample (all nodata or NaN)", "a grid with heights")
    if not fill:
        r, c = np.argwhere(bad)[0]
        raise _err(path, f"{n} nodata / NaN sample(s), first at row {r}, column {c}",
                   "finite heights, or fill_nodata=True (--fill-nodata) to fill each with its nearest valid sample")
    from scipy import ndimage

    idx = ndimage.distance_transform_edt(bad, return_distances=False, return_indices=True)
    return h[tuple(idx)], n


# ------------------------------------------------------------------------------------------------------
# files: place the driving line on the grid and resample


def _ray_box(p: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[float, float] | None:
    """Parameters (t_in, t_out) where the line p + t d crosses the box [lo, hi]; None if it misses."""
    t0, t1 = -math.inf, math.inf
    for k in range(2):
        if abs(d[k]) < 1e-12:
            if not (lo[k] <= p[k] <= hi[k]):
                return None
            continue
        a, b = (lo[k] - p[k]) / d[k], (hi[k] - p[k]) / d[k]
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
    return (t0, t1) if t0 <= t1 else None


class _DrivingLine(NamedTuple):
    """The driving line in the file's frame (m): the file's box [lo, hi], the heading's unit vector ``d`` and its
    left normal ``n``, the start, where the line is on the file (``t_in`` >= 0 to ``t_out``, along it from the
    start) and the course's end ``end_x`` (along it from the start)."""

    lo: np.ndarray
    hi: np.ndarray
    d: np.ndarray
    n: np.ndarray
    start: np.ndarray
    t_in: float
    t_out: float
    end_x: float

    def file_xy(self, along: Any, across: Any) -> tuple[Any, Any]:
        """The file's (x, y) of points ``along`` the line from the start and ``across`` it (to its left)."""
        start, d, n = self.start, self.d, self.n
        return start[0] + along * d[0] + across * n[0], start[1] + along * d[1] + across * n[1]


def _check_placement(p: Path, heading_deg: Any, origin_xy: Any) -> tuple[float, np.ndarray | None]:
    """The heading (deg) and the start (the file's frame, m; None when not given), checked before the file is
    read."""
    try:
        heading = float(heading_deg)
    except (TypeError, ValueError):
        heading = float("nan")
    if not np.isfinite(heading):
        raise _err(p, f"heading_deg {heading_deg!r}", "a finite angle in degrees")
    if origin_xy is None:
        return heading, None
    try:
        start = np.asarray(origin_xy, dtype=np.float64).reshape(2)
    except (TypeError, ValueError):
        start = np.full(2, np.nan)
    if not np.all(np.isfinite(start)):
        raise _err(p, f"origin {origin_xy!r}", "two finite numbers X Y (m, in the file's frame)")
    return heading, start


def _driving_line(
    p: Path,
    origin_xy: tuple[float, float],
    c_in: float,
    shape: tuple[int, int],
    heading: float,
    start: np.ndarray | None,
) -> _DrivingLine:
    """Lay the driving line on the oriented grid of ``shape`` (sample [0, 0] at ``origin_xy``, cells ``c_in``):
    without a start, through the field's centre with :data:`RUN_IN_M` of run-in. Refuses a line that misses the
    field and a course shorter than :data:`MIN_COURSE_M`."""
    nrow, ncol = shape
    lo = np.array(origin_xy)
    hi = lo + c_in * np.array([ncol - 1, nrow - 1])
    a = math.radians(heading)
    d, n = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    if start is None:
        centre = (lo + hi) / 2
        t_in, _ = _ray_box(centre, d, lo, hi)  # type: ignore[misc]  # the centre is inside
        start = centre + (t_in - RUN_IN_M) * d
    hit = _ray_box(start, d, lo, hi)
    if hit is None or hit[1] <= 0:
        raise _err(p, f"the driving line from ({start[0]:.2f}, {start[1]:.2f}) at heading {heading:g} deg misses "
                   f"the field (x in [{lo[0]:.2f}, {hi[0]:.2f}], y in [{lo[1]:.2f}, {hi[1]:.2f}] m)",
                   "an origin on or before the field and a heading that crosses it")
    t_in, t_out = max(hit[0], 0.0), hit[1]
    end_x = t_out - END_MARGIN_M
    if end_x < MIN_COURSE_M:
        raise _err(p, f"the course from the start to {END_MARGIN_M:g} m before the far edge is {end_x:.3g} m long",
                   f"at least {MIN_COURSE_M:g} m of field along the heading ahead of the start")
    return _DrivingLine(lo, hi, d, n, start, t_in, t_out, end_x)


def _world_axes(p: Path, line: _DrivingLine, c_out: float) -> tuple[np.ndarray, np.ndarray]:
    """The world grid's sample coordinates (m, from the start): ``xs`` along the line from
    :data:`~wheelleg_env.terrain.grid.BACK_MARGIN_M` behind the start to where it leaves the file, ``ys`` across it,
    centred on it as wide as the file at the course's middle (within limits). Refuses a grid past the size limits."""
    # the field across the line at the course's middle, both sides (the world field is centred on the line)
    mid = line.start + 0.5 * (line.t_in + line.t_out) * line.d
    across = _ray_box(mid, line.n, line.lo, line.hi)
    half_w = max(abs(across[0]), abs(across[1])) if across else 0.0
    half_w = float(min(max(half_w, ROBOT_HALF_WIDTH_M + 0.5), MAX_HALF_WIDTH_M))
    ncol_out = int(math.ceil((BACK_MARGIN_M + line.t_out) / c_out)) + 1
    nrow_out = 2 * int(math.ceil(half_w / c_out)) + 1
    if ncol_out * nrow_out > 4_000_000 or max(ncol_out, nrow_out) > 10_000:
        raise _err(p, f"the course would need {nrow_out} x {ncol_out} cells of {c_out:.4g} m",
                   "at most 10000 per side and 4000000 in all: crop the file or give an origin nearer its far edge")
    xs = -BACK_MARGIN_M + c_out * np.arange(ncol_out)
    ys = c_out * (np.arange(nrow_out) - (nrow_out - 1) / 2)
    return xs, ys


def _resample_onto(
    heights: np.ndarray,
    c_in: float,
    c_out: float,
    resample: bool,
    line: _DrivingLine,
    xs: np.ndarray,
    ys: np.ndarray,
) -> np.ndarray:
    """The file's heights (oriented, cells ``c_in``) at the world grid's samples: bilinear, after a k x k average
    where resampling to cells k >= 2 times coarser; off the file, the nearest sample on its edge."""
    X, Y = np.meshgrid(xs, ys)
    U, V = line.file_xy(X, Y)
    from scipy import ndimage

    nrow, ncol = heights.shape
    lo = line.lo
    src = heights
    k = int(round(c_out / c_in))
    if resample and k >= 2:  # average over k x k samples first, so no detail finer than a cell aliases
        src = ndimage.uniform_filter(heights, size=k, mode="nearest")
    cols = np.clip((U - lo[0]) / c_in, 0.0, ncol - 1)
    rows = np.clip((V - lo[1]) / c_in, 0.0, nrow - 1)
    return ndimage.map_coordinates(src, [rows.ravel(), cols.ravel()], order=1, mode="nearest").reshape(X.shape)


def _check_path_on_file(p: Path, line: _DrivingLine, c_in: float) -> None:
    """Refuse a robot's path that leaves the file: the footprint's centre line and sides, from where it is on the
    file to the end."""
    lo, hi = line.lo, line.hi
    x_from = line.t_in + (1.0 if line.t_in > 0 else -ROBOT_HALF_LENGTH_M)
    px = np.arange(x_from, line.end_x + ROBOT_HALF_LENGTH_M + 1e-9, min(c_in, 0.25))
    for py in (-ROBOT_HALF_WIDTH_M, 0.0, ROBOT_HALF_WIDTH_M):
        pu, pv = line.file_xy(px, py)
        off = (pu < lo[0] - 1e-6) | (pu > hi[0] + 1e-6) | (pv < lo[1] - 1e-6) | (pv > hi[1] + 1e-6)
        if off.any():
            i = int(np.argmax(off))
            raise _err(p, f"the robot's path leaves the field at {px[i]:.2f} m along the line, {py:+.2f} m across "
                       f"(file coordinates ({pu[i]:.2f}, {pv[i]:.2f}); the field spans x in [{lo[0]:.2f}, "
                       f"{hi[0]:.2f}], y in [{lo[1]:.2f}, {hi[1]:.2f}] m)",
                       f"a path {2 * ROBOT_HALF_WIDTH_M:g} m wide on the field: choose --origin / --heading-deg")


def _warn_if_transposed(p: Path, line: _DrivingLine) -> None:
    """Warn (for :func:`from_file`'s caller) when the file is much wider across the heading than along it."""
    d, n = line.d, line.n
    ext = line.hi - line.lo
    along, across_ext = abs(ext[0] * d[0]) + abs(ext[1] * d[1]), abs(ext[0] * n[0]) + abs(ext[1] * n[1])
    if across_ext > TRANSPOSED_RATIO * along:
        warnings.warn(
            f"{p}: the field is {across_ext:.1f} m across the driving direction and {along:.1f} m along it: "
            f"transposed? Rows run across the driving direction, columns along it (or give --heading-deg 90)",
            TerrainWarning,
            stacklevel=3,
        )


def _file_terrain(
    p: Path,
    label: str,
    h_out: np.ndarray,
    c_out: float,
    xs: np.ndarray,
    ys: np.ndarray,
    line: _DrivingLine,
    source: dict[str, Any],
) -> Terrain:
    """The :class:`Terrain` of the resampled heights, described from its ``source`` record; its problems are
    reported as the file's."""
    nrow, ncol = source["file_shape"]
    c_in, heading, n_filled = source["file_cell_size_m"], source["heading_deg"], source["nodata_filled"]
    start = line.start
    try:
        t = Terrain(
            name=label,
            heights_m=h_out,
            cell_size_m=c_out,
            origin_xy_m=(float(xs[0]), float(ys[0])),
            start_x_m=0.0,
            end_x_m=float(line.end_x),
            description=(
                f"{p.name}: {nrow} x {ncol} samples at {c_in:g} m, driven at {heading:g} deg from "
                f"({start[0]:.2f}, {start[1]:.2f}) to {END_MARGIN_M:g} m before the far edge; "
                + (f"resampled bilinearly to {c_out:.4g} m cells" if source["resampled"] else f"{c_out:.4g} m cells")
                + (f"; {n_filled} nodata sample(s) filled from their nearest" if n_filled else "")
            ),
            source=source,
        )
    except ValueError as exc:
        raise _err(p, str(exc), "heights within the limits of wheelleg_env.terrain.grid") from None
    problem = robot_fit_problem(t)
    if problem:  # pragma: no cover - the placement above makes room; kept as the invariant's guard
        raise _err(p, problem, "a field that holds the robot's path")
    return t


def from_file(
    path: Any,
    cell_size_m: float | None = None,
    heading_deg: float = 0.0,
    origin_xy: tuple[float, float] | None = None,
    resample: bool = True,
    fill_nodata: bool = False,
    name: str | None = None,
) -> Terrain:
    """A field from a height file (.npy, .npz, .csv, GeoTIFF), placed along a driving line and resampled.

    See the module docstring for the formats, the placement (``heading_deg``, ``origin_xy``: the start in the
    file's frame, metres), the resampling (``resample``), the no-data rule (``fill_nodata``) and the checks.
    Raises :class:`TerrainFileError` (a ValueError) with one line naming the file, what was wrong and what is
    allowed.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in _READERS:
        raise _err(p, f"unknown file type {p.suffix!r}", ", ".join(FILE_SUFFIXES))
    if not p.is_file():
        raise _err(p, "no such file", "a readable file of type " + ", ".join(FILE_SUFFIXES))
    heading, start = _check_placement(p, heading_deg, origin_xy)
    grid = _READERS[suffix](p, cell_size_m)
    heights, n_filled = _fill_nodata(p, grid.heights, fill_nodata)  # rows and columns as in the file
    heights = grid.oriented(heights)
    c_in = grid.cell_m
    nrow, ncol = heights.shape
    line = _driving_line(p, grid.origin_xy, c_in, heights.shape, heading, start)
    c_out = DEFAULT_CELL_SIZE_M if resample else c_in
    xs, ys = _world_axes(p, line, c_out)
    h_out = _resample_onto(heights, c_in, c_out, resample, line, xs, ys)
    _check_path_on_file(p, line, c_in)
    _warn_if_transposed(p, line)
    source = {
        "file": str(p),
        "sha256": _sha256(p),
        "format": suffix.lstrip("."),
        "file_shape": [nrow, ncol],
        "file_cell_size_m": c_in,
        "heading_deg": heading,
        "start_xy_file_m": [float(line.start[0]), float(line.start[1])],
        "resampled": bool(resample and not math.isclose(c_out, c_in)),
        "nodata_filled": n_filled,
        **{k2: v for k2, v in grid.info.items() if v is not None},
    }
    t = _file_terrain(p, name or p.stem, h_out, c_out, xs, ys, line, source)
    for msg in field_warnings(t):
        warnings.warn(f"{p}: {msg}", TerrainWarning, stacklevel=2)
    return t
