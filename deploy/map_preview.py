"""The terrain preview in deployment: a height map the runner loads, localised by the odometry it already receives.

A preview controller (``mpc``) reads the ground ahead of each wheel from the observation's ``terrain_preview``
block. In simulation the env fills it from the course; on the robot nothing on the bus carries it, so
``wheelleg deploy --map FILE`` wraps the controller in :class:`MapPreview`, which appends that block to the 30 robot
observations the bus gives, from a map:

* **The map**: a ``.npz`` file with ``heights_m`` (2-D, rows along y, columns along x, MuJoCo's hfield convention,
  as :class:`wheelleg_env.terrain.Terrain`), ``cell_size_m``, ``origin_xy_m`` and ``start_x_m`` (where the robot
  starts, at y = 0, heading +x); :func:`save_map` writes one from any ``Terrain`` (e.g. a surveyed DEM loaded with
  :func:`wheelleg_env.terrain.from_array`), :func:`load_map` reads it with the same checks.
* **Localisation**: the bus carries the forward speed (``VCU_Odometry``) and no position or heading, so the body
  is at ``start_x_m + integral of the forward speed x cos(pitch)`` along the map's +x at y = 0, heading +x (dead
  reckoning on a straight path, the built-in driver's). The wheels sit at their body-frame positions from the
  cylinder lengths and arm angles (the attitude model's ``w_i``), turned by the measured roll and pitch.
* **The block**: for each wheel the map height at each preview distance ahead of it less the height under it,
  wheel-major, exactly the env's layout (``WheelLegBaseEnv._preview``).

An error of this localisation is the ``offset_along_m`` of the env's :class:`~wheelleg_env.envs.base.PreviewError`;
a map's height error its ``height_sd_m``: the evaluation measures what each costs (docs/benchmark/).
"""

from __future__ import annotations

import lzma
import reprlib
import struct
import tokenize
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from wheelleg_env import kinematics
from wheelleg_env.robot import RobotSpec
from wheelleg_env.terrain import Terrain, from_array
from wheelleg_env.terrain.files import TerrainFileError
from wheelleg_env.terrain.grid import MAX_CELLS, check_height_grid

#: Keys of a map file (``end_x_m``, the course's end, is optional).
MAP_KEYS: tuple[str, ...] = ("heights_m", "cell_size_m", "origin_xy_m", "start_x_m")
OPTIONAL_MAP_KEYS: tuple[str, ...] = ("end_x_m",)
#: What each member must be, read from its header before its data: its shape (``heights_m``: the grid's limits,
#: :func:`wheelleg_env.terrain.grid.check_height_grid`, the same as :func:`from_array` applies) and real numbers
#: (an integer or floating dtype: no text, bool, complex, date or object).
MEMBER_SHAPES: dict[str, tuple[int, ...] | None] = {
    "heights_m": None, "cell_size_m": (), "origin_xy_m": (2,), "start_x_m": (), "end_x_m": (),
}
#: Largest map file (bytes), checked before it is opened: the largest grid a map holds (MAX_CELLS float64
#: heights, 32 MB) and room for the rest.
MAX_MAP_BYTES = 8 * MAX_CELLS + 2**20
#: A map's zip directory: at most this many members and bytes (a map has five), checked before it is parsed.
_MAX_MEMBERS = 16
_MAX_DIRECTORY_BYTES = 2**16
#: What reading a broken archive or member can raise (zipfile, zlib, numpy's format reader: a version 1.0 header
#: that does not tokenize raises tokenize's TokenError, not a ValueError).
_READ_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError,
                struct.error, OverflowError, SyntaxError, tokenize.TokenError, lzma.LZMAError)

_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = 120
_REPR.maxtuple = _REPR.maxlist = 8


class MapFileError(TerrainFileError):
    """A map file that cannot be used: one line naming the file, what was wrong and what is allowed."""


def _q(value: Any) -> str:
    """``value`` quoted for a message: one line, a few hundred characters at most."""
    text = " ".join(_REPR.repr(value).split())
    return text if len(text) <= 200 else text[:197] + "..."


def _err(p: Path, what: str) -> MapFileError:
    what = " ".join(str(what).split())
    return MapFileError(f"map file {str(p)!r}: {what if len(what) <= 500 else what[:497] + '...'}")


def save_map(terrain: Terrain, path: Path | str) -> Path:
    """Write ``terrain`` as a map file (``.npz``, :data:`MAP_KEYS`) for ``wheelleg deploy --map``."""
    out = Path(path)
    np.savez_compressed(
        out, heights_m=terrain.heights_m, cell_size_m=terrain.cell_size_m,
        origin_xy_m=np.asarray(terrain.origin_xy_m), start_x_m=terrain.start_x_m, end_x_m=terrain.end_x_m,
    )
    return out if out.suffix == ".npz" else out.with_name(out.name + ".npz")


def _check_directory(p: Path, size: int) -> None:
    """The zip's end record, before the directory is parsed: at most :data:`_MAX_MEMBERS` members in at most
    :data:`_MAX_DIRECTORY_BYTES` (an archive that has none is left to zipfile to refuse)."""
    with open(p, "rb") as f:
        n = min(size, 22 + 65535)
        f.seek(size - n)
        tail = f.read(n)
    i = tail.rfind(b"PK\x05\x06")
    if i < 0 or len(tail) - i < 22:
        return
    entries, directory = struct.unpack("<HI", tail[i + 10:i + 16])
    if entries > _MAX_MEMBERS or directory > _MAX_DIRECTORY_BYTES:
        raise _err(p, f"a zip of {entries} members in a {directory}-byte directory (not read); a map has at most "
                      f"{len(MEMBER_SHAPES)} ({', '.join(MEMBER_SHAPES)})")


def _header(p: Path, zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> tuple[tuple[int, ...], np.dtype, int]:
    """A member's shape, dtype and data size (bytes) from its .npy header, before its data is read."""
    key = info.filename[:-4]
    try:
        with zf.open(info) as f:
            major, minor = np.lib.format.read_magic(f)
            if (major, minor) not in ((1, 0), (2, 0)):
                raise ValueError(f"npy format version {major}.{minor}; allowed 1.0 and 2.0")
            read = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
            shape, _, dtype = read(f)
            header_bytes = f.tell()
    except _READ_ERRORS as exc:
        raise _err(p, f"member {_q(key)} has no readable .npy header ({type(exc).__name__}: {exc})") from None
    if any(int(d) < 0 for d in shape):
        raise _err(p, f"member {_q(key)} has a negative dimension in its shape {_q(shape)}")
    want = MEMBER_SHAPES[key]
    allowed = "real numbers (an integer or floating dtype; no text, bool, complex, date or object)"
    if dtype.kind not in "iuf" or dtype.fields is not None or dtype.subdtype is not None:
        raise _err(p, f"member {_q(key)} has dtype {_q(str(dtype))}; allowed: {allowed}")
    if want is None:  # the grid's own check, on a view of the header's shape that holds no data
        try:
            check_height_grid(np.broadcast_to(np.zeros((), dtype), shape), key)
        except ValueError as exc:
            raise _err(p, f"{exc} (not read)") from None
    elif tuple(shape) != want:
        what = "a scalar (shape ())" if want == () else f"shape {want}"
        raise _err(p, f"member {_q(key)} has shape {_q(tuple(shape))}; allowed: {what} of real numbers")
    n = 1
    for d in shape:
        n *= int(d)
    data = n * dtype.itemsize
    if info.file_size != header_bytes + data:
        raise _err(p, f"member {_q(key)} holds {info.file_size} bytes; its header says {header_bytes + data} "
                      f"({_q(tuple(shape))} of {dtype})")
    return tuple(shape), dtype, data


def load_map(path: Path | str) -> Terrain:
    """A map file as a :class:`Terrain` (FileNotFoundError, or :class:`MapFileError`, a ValueError, naming the
    file and the missing or bad key).

    Checked before any data is read (as ``wheelleg_env.terrain.files`` checks a field file): the file's size
    (:data:`MAX_MAP_BYTES`), its zip directory, that it holds :data:`MAP_KEYS` and at most
    :data:`OPTIONAL_MAP_KEYS` besides, each once, and each member's shape and dtype from its header
    (:data:`MEMBER_SHAPES`; the heights by the grid's limits); then the values as :func:`from_array` checks them.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"map file {str(p)!r} not found (a .npz with {', '.join(MAP_KEYS)})")
    size = p.stat().st_size
    if size > MAX_MAP_BYTES:
        raise _err(p, f"too large: {size} bytes (not read); allowed at most {MAX_MAP_BYTES} bytes (a grid of at "
                      f"most {MAX_CELLS} cells)")
    _check_directory(p, size)
    try:
        zf = zipfile.ZipFile(p)
    except _READ_ERRORS as exc:
        raise _err(p, f"is not a .npz archive ({type(exc).__name__}: {exc})") from None
    with zf:
        infos = zf.infolist()
        names = [i.filename for i in infos]
        allowed = [k + ".npy" for k in MEMBER_SHAPES]
        unknown = [n for n in names if n not in allowed]
        if unknown:
            raise _err(p, f"unknown member(s) {_q([n[:-4] if n.endswith('.npy') else n for n in unknown])}; a map "
                          f"has {', '.join(MAP_KEYS)} and optionally {', '.join(OPTIONAL_MAP_KEYS)}")
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise _err(p, f"member(s) {_q([n[:-4] for n in twice])} given twice; each once")
        present = [n[:-4] for n in names]
        missing = [k for k in MAP_KEYS if k not in present]
        if missing:
            raise MapFileError(f"map file {str(p)!r} lacks {missing}; a map has {', '.join(MAP_KEYS)}")
        for info in infos:  # every header before any data
            _header(p, zf, info)
        data: dict[str, np.ndarray] = {}
        for info in infos:
            try:
                with zf.open(info) as f:
                    data[info.filename[:-4]] = np.lib.format.read_array(f, allow_pickle=False)
            except _READ_ERRORS as exc:
                raise _err(p, f"member {_q(info.filename[:-4])} is unreadable ({type(exc).__name__}: {exc})") from None
    end = float(data["end_x_m"]) if "end_x_m" in data else None  # absent: from_array's, 2 m inside the edge
    try:
        return from_array(data["heights_m"], float(data["cell_size_m"]), tuple(float(v) for v in data["origin_xy_m"]),
                          name=p.stem, start_x_m=float(data["start_x_m"]), end_x_m=end)
    except ValueError as exc:
        raise _err(p, str(exc)) from None


class MapPreview:
    """A predictor that appends the map's terrain preview to the bus's observation and asks ``controller``.

    ``preview_distances_m``: where to sample ahead of each wheel (the controller's, e.g.
    ``MPCController.env_requirements()["terrain_preview_distances_m"]``).
    """

    def __init__(self, controller: Any, terrain: Terrain, preview_distances_m: Any, robot: RobotSpec | None = None):
        self.controller = controller
        self.terrain = terrain
        from wheelleg.learned.history import check_preview_distances

        # the env's limits on its terrain_preview_distances_m, as a policy's spec has them
        self.distances_m = np.array(check_preview_distances(np.ravel(preview_distances_m).tolist(),
                                                            "MapPreview's preview_distances_m", increasing=False))
        self.robot = robot or RobotSpec()
        s = self.robot.layout.slices
        self._s_len, self._s_arm, self._s_speed = s["cylinder_length"], s["arm_angle"], s["forward_speed"].start
        self._s_roll, self._s_pitch = s["roll"].start, s["pitch"].start
        self._n = self.robot.layout.size
        self.name = f"{getattr(controller, 'name', type(controller).__name__)}+map"
        self.reset()

    def reset(self) -> None:
        """Back to the map's start (distance 0) and the inner controller's reset."""
        self.distance_m = 0.0
        reset = getattr(self.controller, "reset", None)
        if callable(reset):
            reset()

    def preview(self, obs: np.ndarray) -> np.ndarray:
        """The preview block for one observation at the current dead-reckoned distance."""
        L = np.asarray(obs[self._s_len], dtype=float)
        th = np.asarray(obs[self._s_arm], dtype=float)
        w = kinematics.wheel_centres_body(L, th, self.robot.geometry, check=False)
        R = kinematics.rotation_zyx(float(obs[self._s_roll]), float(obs[self._s_pitch]), 0.0)
        W = w @ R.T  # the wheels in the level frame at the measured attitude, heading +x
        x = self.terrain.start_x_m + self.distance_m + W[:, 0]
        y = W[:, 1]
        here = np.asarray(self.terrain.height_at(x, y))[:, None]
        ahead = np.asarray(self.terrain.height_at(x[:, None] + self.distances_m, y[:, None] + 0.0 * self.distances_m))
        return (ahead - here).ravel()

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        obs = np.asarray(observation, dtype=np.float64)
        if obs.shape[-1] != self._n or obs.ndim != 1:
            raise ValueError(f"MapPreview takes one bus observation of {self._n} values; got shape {obs.shape}")
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        full = np.concatenate([obs, self.preview(obs)])
        out = self.controller.predict(full, state=state, episode_start=episode_start, deterministic=deterministic)
        # dead reckoning: the forward speed over one control period, after this step's preview
        # (the speed is measured along the body's x axis: its horizontal part is cos(pitch) of it)
        speed = max(float(obs[self._s_speed]), 0.0) * np.cos(float(obs[self._s_pitch]))
        self.distance_m += speed * self.robot.control_period_s
        return out

    def run_stats(self) -> dict[str, Any]:
        fn = getattr(self.controller, "run_stats", None)
        return dict(fn()) if callable(fn) else {}


__all__ = ["MAP_KEYS", "MAX_MAP_BYTES", "MEMBER_SHAPES", "OPTIONAL_MAP_KEYS", "MapFileError", "MapPreview", "load_map",
           "save_map"]
