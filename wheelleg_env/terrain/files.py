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
(``scipy.ndimage.distance_transform_edt``). An infinite sample is an invalid height, not a missing one: it is
refused with or without ``fill_nodata``, as is a height past +-:data:`MAX_ABS_HEIGHT_M` anywhere in the file.

Checks (each message is one line naming the file, what was wrong, and what is allowed; a file that cannot be
parsed says "not a readable .npy (why)" and the like, never numpy's advice to load it with pickle): the file's size
is read from its header and refused above :data:`MAX_FILE_SAMPLES` before the data is read (in an .npz, every
member that is read is checked from its header, and against the bytes its archive entry can hold, before any
member's data is read; a CSV's lines are counted, stopping past the limit, before any is parsed); the data is read
into one float64 array, a bounded piece at a time; the path (the robot's footprint from the start to the end) must
lie on the file; a slope under the path steeper than the robot's climbing limit
(:data:`~wheelleg_env.terrain.grid.CLIMB_LIMIT_DEG`) warns with its location; a field much wider than long warns
that it may be transposed. The returned :class:`Terrain` keeps a ``source`` record (file, sha256, cell, heading,
start) for reports, never the array.
"""

from __future__ import annotations

import hashlib
import io
import lzma
import math
import os
import re
import struct
import tokenize
import warnings
import zipfile
import zlib
from pathlib import Path
from typing import IO, Any, NamedTuple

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
#: Largest |height| (m) accepted anywhere in a file. Ground on Earth lies within 11 km of sea level; a course driven
#: at 1e6 m (MuJoCo's float64 positions) matches one at 0 m, at 1e9 m the contacts visibly differ, and 2**63 m
#: leaves no metre between two floats.
MAX_ABS_HEIGHT_M = 1e6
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
    must lie on the field. Warns (:class:`~wheelleg_env.terrain.files.TerrainWarning`) on a slope under the path past the climbing limit or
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


#: What reading an untrusted .npy / .npz / CSV can raise (numpy's header parser, zipfile and its decompressors).
_READ_ERRORS: tuple[type[BaseException], ...] = (
    OSError, EOFError, ValueError, TypeError, KeyError, OverflowError, SyntaxError, RecursionError,
    NotImplementedError, RuntimeError, tokenize.TokenError, struct.error, zlib.error, lzma.LZMAError,
    zipfile.BadZipFile,
)
#: .npy format versions and the struct of their header length; numpy's own limit on the header (bytes).
_NPY_MAGIC = b"\x93NUMPY"
_NPY_VERSIONS = {(1, 0): "<H", (2, 0): "<I", (3, 0): "<I"}
_NPY_MAX_HEADER = 10_000
#: Data is read this many bytes at a time, into the one float64 array of heights; a CSV is scanned in pieces of
#: _SCAN_BYTES (its line count's temporaries are a few times that).
_CHUNK_BYTES = 1 << 20
_SCAN_BYTES = 1 << 18
#: GDAL's block cache (MB) while a GeoTIFF is read (the band is read once, in order).
_GDAL_CACHE_MB = 64
_NPY_ALLOWED = "a NumPy .npy file of one 2-D numeric array"
_NPZ_ALLOWED = "a .npz holding 'heights_m' (or one array) and optionally a scalar 'cell_size_m'"


def _why(exc: BaseException) -> str:
    """An exception as a short line for a message's "(why)"; never numpy's advice to load a file with pickle."""
    text = " ".join(str(exc).split("\n")[0].split()) or type(exc).__name__
    if "pickle" in text.lower():
        text = "it holds Python objects (a pickle), which are never loaded: a pickle can run code"
    return text if len(text) <= 200 else text[:197] + "..."


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _count(n: int) -> str:
    return str(n) if n < 10**15 else f"about 10^{len(str(n)) - 1}"


def _check_header(path: Path, shape: tuple[int, ...], dtype: np.dtype) -> None:
    """Shape, dtype and size from the file's header, before its data is read."""
    if len(shape) != 2:
        raise _err(path, f"{len(shape)}-D array of shape {_short(tuple(shape))}", "a 2-D grid of heights (rows "
                   "across, columns along the driving direction)")
    if dtype.kind not in "iuf":
        raise _err(path, f"dtype {dtype}", "real numbers (an integer or floating dtype; no bool, complex or text)")
    n = int(shape[0]) * int(shape[1])
    if n > MAX_FILE_SAMPLES:
        raise _err(path, f"too large: {_count(shape[0])} x {_count(shape[1])} = {_count(n)} samples (not read)",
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


def _read_exact(f: IO[bytes], size: int, what: str) -> bytes:
    """``size`` bytes of ``f`` (a zip member may return fewer per read); ValueError if it ends first."""
    parts, got = [], 0
    while got < size:
        part = f.read(size - got)
        if not part:
            raise ValueError(f"it ends inside the {what} ({got} of {size} bytes)")
        parts.append(part)
        got += len(part)
    return b"".join(parts)


class _NpyHeader(NamedTuple):
    shape: tuple[int, ...]
    fortran: bool
    dtype: np.dtype
    offset: int  # bytes before the data


def _npy_header(f: IO[bytes]) -> _NpyHeader:
    """The header of the .npy stream ``f`` (at its start), read in bounded pieces: the magic string and version, the
    header's length (refused past numpy's limit before it is read), then numpy's own parser on those bytes.
    Raises one of :data:`_READ_ERRORS` saying why it is not a .npy."""
    magic = f.read(8)
    if not magic:
        raise ValueError("the file is empty")
    if not magic.startswith(_NPY_MAGIC[: len(magic)]):
        raise ValueError(f"it starts with {magic[:6]!r}, not with the .npy magic string {_NPY_MAGIC!r}")
    if len(magic) < 8:
        raise ValueError(f"it ends inside the header ({len(magic)} bytes)")
    version = (magic[6], magic[7])
    if version not in _NPY_VERSIONS:
        raise ValueError(f"format version {version[0]}.{version[1]} (numpy writes 1.0, 2.0 and 3.0)")
    fmt = _NPY_VERSIONS[version]
    length_field = _read_exact(f, struct.calcsize(fmt), "header")
    length = struct.unpack(fmt, length_field)[0]
    if length > _NPY_MAX_HEADER:
        raise ValueError(f"a header of {length} bytes, past numpy's limit of {_NPY_MAX_HEADER}")
    text = _read_exact(f, length, "header")
    if version == (3, 0):  # utf-8; numpy's public parsers read latin-1 (only a structured dtype's names differ)
        text = text.decode("utf-8").encode("latin-1")
    buf = io.BytesIO(_NPY_MAGIC + b"\x01\x00" + struct.pack("<H", len(text)) + text)  # length <= _NPY_MAX_HEADER
    np.lib.format.read_magic(buf)
    with warnings.catch_warnings():  # a Python 2 header (re-parsed by numpy), an odd escape in the text: readable
        warnings.simplefilter("ignore")
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(buf)
    if any(s < 0 for s in shape):
        raise ValueError(f"a negative size in its shape {_short(tuple(shape))}")
    return _NpyHeader(tuple(int(s) for s in shape), bool(fortran), np.dtype(dtype), 8 + len(length_field) + length)


def _check_data_size(head: _NpyHeader, available: int) -> None:
    """ValueError if fewer bytes follow the header than its shape and dtype need (the file is cut short)."""
    need = math.prod(head.shape) * head.dtype.itemsize
    if available < need:
        raise ValueError(f"truncated: {max(available, 0)} bytes of data, its shape {_short(head.shape)} of "
                         f"{head.dtype} needs {_count(need)}")


def _read_heights(f: IO[bytes], head: _NpyHeader) -> np.ndarray:
    """The data after ``head`` as one float64 array, read and converted :data:`_CHUNK_BYTES` at a time (no copy of
    the file's dtype beside it)."""
    n = math.prod(head.shape)
    out = np.empty(n, dtype=np.float64)
    step = max(_CHUNK_BYTES // head.dtype.itemsize, 1)
    with np.errstate(over="ignore", invalid="ignore"):  # a long double past float64: inf, refused as such
        for i in range(0, n, step):
            k = min(step, n - i)
            out[i : i + k] = np.frombuffer(_read_exact(f, k * head.dtype.itemsize, "data"), head.dtype, k)
    return out.reshape(head.shape, order="F" if head.fortran else "C")


def _read_npy(path: Path, cell_size_m: float | None) -> _FileGrid:
    with open(path, "rb") as f:
        try:
            head = _npy_header(f)
        except _READ_ERRORS as exc:
            raise _err(path, f"not a readable .npy ({_why(exc)})", _NPY_ALLOWED) from None
        _check_header(path, head.shape, head.dtype)
        cell = _need_cell(path, cell_size_m)
        try:
            _check_data_size(head, os.fstat(f.fileno()).st_size - head.offset)
            heights = _read_heights(f, head)
        except _READ_ERRORS as exc:
            raise _err(path, f"not a readable .npy ({_why(exc)})", _NPY_ALLOWED) from None
    return _FileGrid(heights, cell, (0.0, 0.0), {})


def _npz_member(path: Path, name: str, action: Any) -> Any:
    """``action()`` on the archive's member ``name``, its errors reported as the file's, one line."""
    try:
        return action()
    except _READ_ERRORS as exc:
        raise _err(path, f"member {_short(name)} is not a readable .npy ({_why(exc)})", _NPZ_ALLOWED) from None


#: The most bytes one compressed byte inflates to, by zip method (deflate's limit is 1032; others: unbounded).
_INFLATION = {zipfile.ZIP_STORED: 1, zipfile.ZIP_DEFLATED: 1100}


def _member_room(info: zipfile.ZipInfo, archive_bytes: int) -> int:
    """The most bytes the member can hold: its declared size, and no more than its compressed bytes (within the
    archive) can inflate to, so that a member that overstates its size is refused before its array is made."""
    ratio = _INFLATION.get(info.compress_type)
    if ratio is None:
        return info.file_size
    return min(info.file_size, min(info.compress_size, archive_bytes) * ratio + 1024)


def _member_header(zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> _NpyHeader:
    with zf.open(info) as f:
        return _npy_header(f)


def _member_data(zf: zipfile.ZipFile, info: zipfile.ZipInfo, head: _NpyHeader, read: Any) -> Any:
    """``read(f, head)`` on the member's data, then on to the member's end, where zipfile checks its CRC, when at
    most :data:`_CHUNK_BYTES` are left."""
    with zf.open(info) as f:
        _read_exact(f, head.offset, "header")
        out = read(f, head)
        if info.file_size - head.offset - math.prod(head.shape) * head.dtype.itemsize <= _CHUNK_BYTES:
            f.read()
    return out


def _read_scalar(f: IO[bytes], head: _NpyHeader) -> Any:
    return np.frombuffer(_read_exact(f, head.dtype.itemsize, "data"), head.dtype)[0]


def _read_npz(path: Path, cell_size_m: float | None) -> _FileGrid:
    """An .npz's heights and stored cell: every member that is read is checked from its header (shape, dtype, then
    its data's size against what the member can hold: :func:`_member_room`) before any member's data is read."""
    try:
        zf = zipfile.ZipFile(path)
    except _READ_ERRORS as exc:
        raise _err(path, f"not a readable .npz ({_why(exc)})", _NPZ_ALLOWED) from None
    with zf:
        infos = {i.filename[:-4]: i for i in zf.infolist() if i.filename.endswith(".npy")}
        names = list(infos)
        if "heights_m" in names:
            key = "heights_m"
        elif len([n for n in names if n != "cell_size_m"]) == 1:
            key = next(n for n in names if n != "cell_size_m")
        else:
            raise _err(path, f"arrays {_short(names, 200)}", _NPZ_ALLOWED)
        members = [key] + (["cell_size_m"] if "cell_size_m" in infos else [])
        heads = {m: _npz_member(path, m, lambda m=m: _member_header(zf, infos[m])) for m in members}
        _check_header(path, heads[key].shape, heads[key].dtype)
        cell_head = heads.get("cell_size_m")
        if cell_head is not None:
            if cell_head.shape != ():
                raise _err(path, f"cell_size_m of shape {_short(cell_head.shape)}", "a scalar cell size in metres")
            if cell_head.dtype.kind not in "biufSU" or cell_head.dtype.itemsize > 64:
                raise _err(path, f"cell_size_m of dtype {cell_head.dtype}", "a scalar cell size in metres (a number)")
        size = path.stat().st_size
        for m in members:  # every member can hold its data before any is read
            room = _member_room(infos[m], size) - heads[m].offset
            _npz_member(path, m, lambda m=m, room=room: _check_data_size(heads[m], room))
        if cell_head is not None:
            stored = _npz_member(path, "cell_size_m",
                                 lambda: _member_data(zf, infos["cell_size_m"], cell_head, _read_scalar))
            try:
                stored_m = float(stored)
            except (TypeError, ValueError, OverflowError):
                text = stored.decode("latin-1") if isinstance(stored, bytes) else str(stored)
                raise _err(path, f"cell_size_m {_short(text)} is not a number",
                           "a scalar cell size in metres") from None
            if cell_size_m is not None and not math.isclose(float(cell_size_m), stored_m, rel_tol=1e-9):
                raise _err(path, f"cell size {cell_size_m} given, {stored_m} stored", "one of them (leave "
                           "--cell-size out to use the stored one)")
            cell_size_m = stored_m
        cell = _need_cell(path, cell_size_m)
        heights = _npz_member(path, key, lambda: _member_data(zf, infos[key], heads[key], _read_heights))
    return _FileGrid(heights, cell, (0.0, 0.0), {})


#: A CSV's empty and comment lines from a line's start (loadtxt skips a line only when nothing precedes its '#'),
#: the rest of a comment line, and the end of a data line's values.
_CSV_SKIP = re.compile(rb"(?:[\r\n]|#[^\r\n]*)*")
_CSV_REST = re.compile(rb"[^\r\n]*")
_CSV_VALUES_END = re.compile(rb"[\r\n#]")


def _csv_columns(path: Path) -> int:
    """The number of values on the CSV's first data line (loadtxt's rules: lines end at \\r or \\n, a line with
    nothing before its '#' is skipped), read :data:`_SCAN_BYTES` at a time and only until that line ends or holds
    more than :data:`MAX_FILE_SAMPLES` values; 0 when the file holds no data line."""
    state, commas = "start", 0  # start: at a line's start; comment: inside a comment line; data: in the data line
    with open(path, "rb") as f:
        while chunk := f.read(_SCAN_BYTES):
            pos = 0
            if state == "comment":
                pos = _CSV_REST.match(chunk, pos).end()  # type: ignore[union-attr]  # matches always
                if pos == len(chunk):
                    continue
                state = "start"
            if state == "start":
                from_ = pos
                pos = _CSV_SKIP.match(chunk, pos).end()  # type: ignore[union-attr]  # matches always
                if pos == len(chunk):  # the chunk ends in empty lines or inside a comment line
                    last_break = max(chunk.rfind(b"\r", from_), chunk.rfind(b"\n", from_))
                    state = "comment" if chunk.rfind(b"#", from_) > last_break else "start"
                    continue
                state = "data"
            end = _CSV_VALUES_END.search(chunk, pos)
            commas += chunk.count(b",", pos, end.start() if end else len(chunk))
            if end or commas >= MAX_FILE_SAMPLES:
                return commas + 1
    return commas + 1 if state == "data" else 0


def _csv_rows(path: Path, limit: int) -> int:
    """The CSV's data lines (loadtxt's rules, as :func:`_csv_columns`: a line break followed by anything but '#' or
    another break starts one), counted :data:`_SCAN_BYTES` at a time and only until there are more than
    ``limit``."""
    rows, prev = 0, ord("\n")  # the file starts as if after a line break
    with open(path, "rb") as f:
        while chunk := f.read(_SCAN_BYTES):
            b = np.frombuffer(chunk, dtype=np.uint8)
            brk = (b == ord("\n")) | (b == ord("\r"))
            after_break = np.empty_like(brk)
            after_break[0] = prev in (ord("\n"), ord("\r"))
            after_break[1:] = brk[:-1]
            rows += int(np.count_nonzero(after_break & ~brk & (b != ord("#"))))
            if rows > limit:
                return rows
            prev = chunk[-1]
    return rows


def _read_csv(path: Path, cell_size_m: float | None) -> _FileGrid:
    """A CSV read up to the size limit and no further: the first data line gives the columns, the data lines are
    counted (stopping one past :data:`MAX_FILE_SAMPLES`), and only then does loadtxt parse them, into an array of
    that many rows (loadtxt allocates ``max_rows`` rows at once)."""
    allowed = "comma-separated numbers, one grid row (across the driving direction) per line"
    size = path.stat().st_size
    if size > MAX_CSV_BYTES:
        raise _err(path, f"too large: {size} bytes (not read)", f"at most {MAX_CSV_BYTES} bytes; crop or coarsen it")
    limit = f"at most {MAX_FILE_SAMPLES} samples; crop or coarsen it first"
    try:
        ncol = _csv_columns(path)
    except OSError as exc:
        raise _err(path, f"unreadable as CSV ({_why(exc)})", allowed) from None
    if ncol == 0:
        raise _err(path, "unreadable as CSV (no data: the file is empty or holds only blank and comment lines)",
                   allowed)
    if ncol > MAX_FILE_SAMPLES:
        raise _err(path, f"too large: its first row holds more than {MAX_FILE_SAMPLES} values (read no further)",
                   limit)
    max_rows = MAX_FILE_SAMPLES // ncol
    try:
        rows = _csv_rows(path, max_rows)
    except OSError as exc:
        raise _err(path, f"unreadable as CSV ({_why(exc)})", allowed) from None
    if rows > max_rows:
        raise _err(path, f"too large: more than {max_rows} rows of {ncol} values, more than {MAX_FILE_SAMPLES} "
                   f"samples (read up to row {rows}, no further)", limit)
    try:
        with warnings.catch_warnings():  # "line N contained no data and will not be counted towards max_rows": known
            warnings.simplefilter("ignore", UserWarning)
            arr = np.loadtxt(path, delimiter=",", ndmin=2, dtype=np.float64, max_rows=rows + 1)
    except _READ_ERRORS as exc:
        raise _err(path, f"unreadable as CSV ({_why(exc)})", allowed) from None
    if arr.shape[0] != rows:  # pragma: no cover - the count follows loadtxt's rules; kept as the bound's guard
        raise _err(path, f"unreadable as CSV ({rows} data lines counted, {arr.shape[0]} read)", allowed)
    _check_header(path, arr.shape, arr.dtype)
    return _FileGrid(arr, _need_cell(path, cell_size_m), (0.0, 0.0), {})


def _read_geotiff(path: Path, cell_size_m: float | None) -> _FileGrid:
    try:
        import rasterio
        from rasterio.errors import NotGeoreferencedWarning
    except ImportError:  # pragma: no cover - a declared dependency
        raise _err(path, "rasterio is not installed", "pip install rasterio to read GeoTIFF") from None
    # GDAL's block cache (5 % of the machine's memory by default) would keep a copy of the band beside the heights
    with warnings.catch_warnings(), rasterio.Env(GDAL_CACHEMAX=_GDAL_CACHE_MB):
        warnings.simplefilter("ignore", NotGeoreferencedWarning)  # read as the identity: the checks below say so
        return _read_geotiff_file(path, cell_size_m, rasterio)


def _read_geotiff_file(path: Path, cell_size_m: float | None, rasterio: Any) -> _FileGrid:
    try:
        ds = rasterio.open(path)
    except Exception as exc:  # rasterio raises its own RasterioIOError and friends
        raise _err(path, f"unreadable as GeoTIFF ({_why(exc)})", "a single-band GeoTIFF of heights") from None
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
        from rasterio.windows import Window

        heights = np.empty((ds.height, ds.width), dtype=np.float64)
        rows = max(_CHUNK_BYTES // ds.width, 1)  # a band of about 8 MB of float64
        try:  # bands of rows straight into float64, NaN where the mask says nodata (read(masked=True)'s rule)
            for r in range(0, ds.height, rows):
                win = Window(0, r, ds.width, min(rows, ds.height - r))
                band = heights[r : r + win.height]
                ds.read(1, out=band, window=win)
                band[ds.read_masks(1, window=win) == 0] = np.nan
        except Exception as exc:  # rasterio's RasterioIOError and GDAL's errors on a damaged file
            raise _err(path, f"unreadable as GeoTIFF ({_why(exc)})", "a single-band GeoTIFF of heights") from None
        nodata = ds.nodata
        crs_text = crs.to_string()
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


def _first(mask: np.ndarray) -> tuple[int, int]:
    """(row, column) of the first True sample of ``mask`` (C order), without listing them all."""
    r, c = np.unravel_index(int(np.argmax(mask)), mask.shape)
    return int(r), int(c)


def _check_values(path: Path, h: np.ndarray) -> None:
    """Refuse what no fill can mend: an infinite sample (an invalid height, not a missing one; NaN is no-data) and a
    height past +-:data:`MAX_ABS_HEIGHT_M` anywhere in the file."""
    inf = np.isinf(h)
    if inf.any():
        r, c = _first(inf)
        raise _err(path, f"{int(inf.sum())} infinite sample(s), first at row {r}, column {c} ({h[r, c]})",
                   "finite heights: inf is an invalid height, not a missing one (fill_nodata / --fill-nodata fills "
                   "only NaN and a GeoTIFF's nodata value)")
    del inf
    lo, hi = float(np.fmin.reduce(h, axis=None)), float(np.fmax.reduce(h, axis=None))  # NaN skipped
    far = hi if abs(hi) >= abs(lo) else lo
    if abs(far) > MAX_ABS_HEIGHT_M:
        r, c = _first(h == far)
        raise _err(path, f"a height of {far:.6g} m at row {r}, column {c}",
                   f"heights within +-{MAX_ABS_HEIGHT_M:g} m (metres from a datum; a nodata value the file does not "
                   f"declare? write NaN there and pass --fill-nodata)")


def _fill_nodata(path: Path, h: np.ndarray, fill: bool) -> tuple[np.ndarray, int]:
    bad = np.isnan(h)
    n = int(bad.sum())
    if not n:
        return h, 0
    if n == bad.size:
        raise _err(path, "no valid sample (all nodata or NaN)", "a grid with heights")
    if not fill:
        r, c = _first(bad)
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
    Raises :class:`~wheelleg_env.terrain.files.TerrainFileError` (a ValueError) with one line naming the file, what was wrong and what is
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
    _check_values(p, grid.heights)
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
