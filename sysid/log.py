"""A CAN log of the robot (``.asc``, ``.blf``, ``.log``: python-can's readers) as the time series the fit needs.

The frames are decoded with the bus's own database (``deploy/wheelleg.dbc``, read as a data file: this room does
not import the deployment's code) and put on the grid of the cylinder status frames (one sample per control
period): the speed command that applies over each period (the last ``PC_CylinderCmd`` at or before its start
while the VCU reports ARMED, else zero: the VCU moves nothing unless armed), and the lengths, attitude and loads
that the robot published at each grid time.
"""

from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: The log formats (by suffix) python-can reads.
LOG_SUFFIXES = (".asc", ".blf", ".log")
#: Leg tags as the DBC spells them (rf, lf, lr, rr).
TAGS = ("RF", "LF", "LR", "RR")
#: VCU_State's value while armed.
VCU_ARMED = 2
#: The signal groups of the log, by what each is called in an error message.
GROUPS: dict[str, tuple[str, tuple[str, ...]]] = {
    "commands": ("PC_CylinderCmd", tuple(f"PC_CylSpeedCmd_{t}" for t in TAGS)),
    "lengths": ("CYL_xx_Status", tuple(f"CYL_{t}_Length" for t in TAGS)),
    "attitude": ("IMU_Attitude", ("IMU_Roll", "IMU_Pitch")),
    "loads": ("LOAD_Front/LOAD_Rear", tuple(f"LOAD_{t}_WheelForce" for t in TAGS)),
    "vcu": ("VCU_Status", ("VCU_State",)),
}


class LogError(ValueError):
    """A log that cannot be read, or lacks what a parameter needs (one line, naming the field and what is
    accepted)."""


def dbc_path() -> Path:
    """The bus database shipped with ``wheelleg.deploy`` (located, not imported)."""
    spec = importlib.util.find_spec("wheelleg.deploy")
    if spec is None or not spec.submodule_search_locations:  # pragma: no cover - a broken install
        raise LogError("the bus database wheelleg.dbc is not installed (package wheelleg.deploy)")
    return Path(list(spec.submodule_search_locations)[0]) / "wheelleg.dbc"


@dataclass
class ExcitationLog:
    """The log on its control-period grid: ``t_s`` (n,), from the first sample; ``cmd_m_s`` (n, 4) the speed
    command applied over [t_k, t_k+1); ``length_m``, ``load_n`` (n, 4) and ``roll_rad``, ``pitch_rad`` (n,) as
    published at t_k (NaN where a frame is missing); ``armed`` (n,) whether the VCU was armed."""

    path: str
    t_s: np.ndarray
    dt_s: float
    cmd_m_s: np.ndarray
    length_m: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    load_n: np.ndarray
    armed: np.ndarray
    present: dict[str, bool]

    @property
    def n(self) -> int:
        return int(self.t_s.size)

    def first_motion(self) -> int:
        """The first sample whose command is not zero (the manoeuvre's start), or n."""
        moving = np.flatnonzero(np.any(self.cmd_m_s != 0.0, axis=1))
        return int(moving[0]) if moving.size else self.n

    def reversals(self) -> np.ndarray:
        """Per cylinder, how many times the commanded direction reverses."""
        out = np.zeros(4, dtype=int)
        for i in range(4):
            s = np.sign(self.cmd_m_s[:, i])
            s = s[s != 0]
            out[i] = int(np.sum(s[1:] != s[:-1])) if s.size > 1 else 0
        return out


def read_log(path: str | Path, max_frames: int = 5_000_000) -> ExcitationLog:
    """Decode ``path`` (LogError: not a log, unreadable, or without the cylinder status frames that make the grid)."""
    import can
    import cantools

    path = Path(path)
    if path.suffix.lower() not in LOG_SUFFIXES:
        raise LogError(f"{path}: not a CAN log by its suffix; accepted: {', '.join(LOG_SUFFIXES)} (python-can's "
                       "writers, as `wheelleg deploy --log` writes them)")
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    db = cantools.database.load_file(str(dbc_path()))
    by_id = {m.frame_id: m for m in db.messages}
    series: dict[str, list[tuple[float, dict[str, float]]]] = {}
    n = 0
    try:
        for msg in can.LogReader(str(path)):
            n += 1
            if n > max_frames:
                raise LogError(f"{path}: more than {max_frames} frames; split the log (python -m can.logconvert)")
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
                continue
            m = by_id.get(msg.arbitration_id)
            if m is None or len(msg.data) != m.length:
                continue
            try:
                values = m.decode(bytes(msg.data), decode_choices=False, scaling=True)
            except Exception:  # noqa: BLE001 - a frame cantools cannot decode is no sample
                continue
            series.setdefault(m.name, []).append((float(msg.timestamp), values))
    except LogError:
        raise
    except Exception as exc:  # noqa: BLE001 - python-can's readers raise whatever their parser meets
        raise LogError(f"{path}: not readable as a {path.suffix} CAN log ({type(exc).__name__}: "
                       f"{' '.join(str(exc).split())[:160]})") from None
    grid_msg = "CYL_RF_Status"
    if not series.get(grid_msg):
        raise LogError(f"{path}: no {grid_msg} frames (CYL_RF_Length): the fit's time grid is the cylinder status "
                       "frames; accepted: a log of the robot's bus with the DBC's CYL_xx_Status, IMU_Attitude, "
                       "LOAD_Front/Rear and PC_CylinderCmd frames (`wheelleg deploy --excite --log FILE`)")
    t_grid = np.array([t for t, _ in series[grid_msg]])
    t_grid = np.unique(np.round(t_grid, 6))
    dt = float(np.median(np.diff(t_grid))) if t_grid.size > 1 else 0.02
    if not (math.isfinite(dt) and dt > 0):
        raise LogError(f"{path}: the CYL_RF_Status frames have no period (timestamps {t_grid[:3].tolist()} ...)")
    t0 = float(t_grid[0])
    nk = t_grid.size

    def sample(message: str, signals: tuple[str, ...], scale: float = 1.0) -> np.ndarray:
        out = np.full((nk, len(signals)), np.nan)
        rows = series.get(message, [])
        if not rows:
            return out
        ts = np.array([t for t, _ in rows])
        k = np.round((ts - t0) / dt).astype(int)
        ok = (k >= 0) & (k < nk) & (np.abs(ts - t_grid[np.clip(k, 0, nk - 1)]) < 0.25 * dt)
        for j, s in enumerate(signals):
            vals = np.array([v.get(s, np.nan) for _, v in rows], dtype=float) * scale
            out[k[ok], j] = vals[ok]
        return out

    length = np.column_stack([sample(f"CYL_{t}_Status", (f"CYL_{t}_Length",), 1e-3)[:, 0] for t in TAGS])
    att = sample("IMU_Attitude", ("IMU_Roll", "IMU_Pitch"), math.pi / 180.0)
    load = np.column_stack([sample("LOAD_Front", ("LOAD_RF_WheelForce", "LOAD_LF_WheelForce"))[:, 0],
                            sample("LOAD_Front", ("LOAD_RF_WheelForce", "LOAD_LF_WheelForce"))[:, 1],
                            sample("LOAD_Rear", ("LOAD_LR_WheelForce", "LOAD_RR_WheelForce"))[:, 0],
                            sample("LOAD_Rear", ("LOAD_LR_WheelForce", "LOAD_RR_WheelForce"))[:, 1]])
    # the command over [t_k, t_k+1): the last one sent at or before t_k, while the VCU is armed
    cmd = np.zeros((nk, 4))
    armed = np.zeros(nk, dtype=bool)
    vcu = series.get("VCU_Status", [])
    if vcu:
        vt = np.array([t for t, _ in vcu])
        vs = np.array([v["VCU_State"] for _, v in vcu])
        idx = np.searchsorted(vt, t_grid + 1e-6, side="right") - 1
        armed = (idx >= 0) & (vs[np.clip(idx, 0, None)] == VCU_ARMED)
    rows = series.get("PC_CylinderCmd", [])
    if rows:
        ct = np.array([t for t, _ in rows])
        cv = np.array([[v[f"PC_CylSpeedCmd_{t}"] for t in TAGS] for _, v in rows], dtype=float) * 1e-3
        idx = np.searchsorted(ct, t_grid + 1e-6, side="right") - 1
        fresh = (idx >= 0) & (t_grid - ct[np.clip(idx, 0, None)] <= 3 * dt + 1e-6)
        cmd[fresh] = cv[idx[fresh]]
        cmd[~armed] = 0.0
    present = {"commands": bool(rows), "lengths": bool(np.isfinite(length).any(axis=0).all()),
               "attitude": bool(series.get("IMU_Attitude")), "loads": bool(series.get("LOAD_Front"))
               and bool(series.get("LOAD_Rear")), "vcu": bool(vcu)}
    return ExcitationLog(str(path), t_grid - t0, dt, cmd, length, att[:, 0], att[:, 1], load, armed, present)


__all__ = ["ExcitationLog", "GROUPS", "LogError", "LOG_SUFFIXES", "dbc_path", "read_log"]
