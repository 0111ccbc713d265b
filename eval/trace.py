"""The per-step record of one evaluated episode: what the runner writes and what metrics, plots and rerun read.

One row per control step, plus row 0 for the state right after ``reset`` (time 0, where leveling is switched
on), so a trace of ``n`` steps has ``n + 1`` rows. ``action[k]`` and ``step_time_s[k]`` belong to the step
that *led to* row ``k``; they are NaN in row 0. Angles are radians and lengths metres inside; metrics convert
to degrees and millimetres once, at the edge. Legs are in ``rf, lf, lr, rr`` order on the last axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Trace:
    """Time series of one episode (see the module docstring for row conventions)."""

    time_s: np.ndarray  # (T,) sim time since reset
    x_m: np.ndarray  # (T,) body x position in the world
    distance_m: np.ndarray  # (T,) distance driven along x since reset (info["distance"])
    roll_rad: np.ndarray  # (T,) true roll (info["true_attitude"][0]), Z-Y-X Euler
    pitch_rad: np.ndarray  # (T,) true pitch (info["true_attitude"][1])
    yaw_rad: np.ndarray  # (T,) true yaw
    attitude_model_rad: np.ndarray  # (T, 3) roll, pitch, yaw from the paper's attitude function G
    wheel_force_n: np.ndarray  # (T, 4) wheel ground loads along the fork
    virtual_leg: np.ndarray  # (T, 4) 0/1 virtual-leg flags
    com_height_m: np.ndarray  # (T,) centre-of-mass height above the contact plane
    cylinder_length_m: np.ndarray  # (T, 4) true cylinder lengths
    arm_angle_rad: np.ndarray  # (T, 4) true swing-arm angles
    action: np.ndarray  # (T, 4) normalised cylinder speed commands; NaN in row 0
    step_time_s: np.ndarray  # (T,) wall time of controller.predict for the step; NaN in row 0
    body_position_m: np.ndarray  # (T, 3) body origin in the world
    body_quat_wxyz: np.ndarray  # (T, 4) body orientation in the world
    wheel_centre_m: np.ndarray  # (T, 4, 3) wheel centres in the world
    ground_height_m: np.ndarray  # (T, 4) terrain height under each wheel centre
    bound_pitch_rad: np.ndarray  # (T,) smallest |pitch| the stroke allows over this ground (NaN if unknown)
    bound_roll_rad: np.ndarray  # (T,) smallest |roll| the stroke allows over this ground (NaN if unknown)
    termination: str = ""  # info["termination"] of the last step: "", "tip_over" or "body_strike"
    truncated: bool = False  # the episode ended by its time or distance limit

    @property
    def steps(self) -> int:
        """Number of control steps (rows less the reset row)."""
        return int(len(self.time_s) - 1)

    @property
    def dt_s(self) -> float:
        """Control period (s), from the time column (0 for a trace without steps)."""
        return float(self.time_s[1] - self.time_s[0]) if len(self.time_s) > 1 else 0.0


@dataclass
class TraceRecorder:
    """Accumulates rows during an episode and stacks them into a :class:`Trace` at the end."""

    rows: dict[str, list[np.ndarray | float]] = field(default_factory=dict)

    def append(self, **values: np.ndarray | float) -> None:
        for k, v in values.items():
            self.rows.setdefault(k, []).append(np.array(v, dtype=float, copy=True))

    def __len__(self) -> int:
        return len(next(iter(self.rows.values()))) if self.rows else 0

    def to_trace(self, **extra: object) -> Trace:
        arrays = {k: np.stack(v) for k, v in self.rows.items()}
        return Trace(**arrays, **extra)  # type: ignore[arg-type]
