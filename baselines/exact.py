"""The exact leveling controller: the closed-form inverse of the paper's attitude model, tracked at the limit.

Beyond the paper. Where the paper searches the four cylinder adjustments with NSGA-II (section 3.2), the
leveling problem has a closed form once the wheel-centre heights are held fixed (the paper's own assumption:
"the wheel-centre positions are the same before and after leveling"):

1. wheel-centre heights above the body origin in the gravity-aligned frame, from the IMU attitude, the
   cylinder lengths and the arm angles: :func:`wheelleg_env.kinematics.wheel_heights_level_frame`
   (eqs. 5-7);
2. a level body over those heights needs ``P_z_i = O1_z - h_i + rise`` (:func:`~wheelleg_env.kinematics.level_pz`),
   with one free body height ``rise`` (4 legs, 3 constraints: height, pitch, roll fixed by the wheels);
3. the cylinder lengths follow from the linkage inverse :func:`~wheelleg_env.kinematics.length_from_pz`
   (eqs. 1-4).

The fourth freedom of the four-leg stance, the *twist* (legs rf, lr against lf, rr,
:data:`baselines.base.DIAGONAL_SIGN`), moves no rigid-body degree of freedom; it is used to balance the
ground loads: a measured diagonal load difference ``D = (F_rf + F_lr) - (F_lf + F_rr)`` asks for a small
twist ``-twist_gain * D / twist_stiffness`` of the target, re-evaluated every step (an integral action on D).

The rise is chosen (``rise_mode``) within the interval that keeps every leg inside the stroke with
``stroke_margin_m``:

* ``"fastest"`` (default): the middle of the required P_z changes, so the largest cylinder travel - hence the
  leveling time at the speed limit - is smallest; on flat ground this is the "middle" target of
  :func:`baselines.bound.insitu_min_time_s`;
* ``"lowest"``: the lowest body (centre of mass lowest), the shortest leg at its margin;
* ``"centred"``: the legs centred in the stroke (equal margin to both ends).

If no rise fits (the terrain twists more than the stroke allows), the rise is centred in the empty interval and
the targets are clipped to the stroke: the best the legs can do.

Tracking: the four legs move together along the straight line to the target (coordinated, so the tilt falls
monotonically in both axes and no axis over-levels), at the speed limit when far and with time constant
``tau_s`` when near: ``speed = dL / max(tau_s, max|dL| / v_max)``. The default ``tau_s = 0.04 s`` (two
control periods) reaches the target without overshoot despite the one-period lag of the observation.

Solve time: the per-step math is three calls into :mod:`wheelleg_env.kinematics` on 4-vectors plus a few
scalar operations; about 0.07 ms on one core here (measured by :attr:`Controller.solve_times_s`).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from baselines.base import DIAGONAL_SIGN, Controller
from wheelleg_env import kinematics
from wheelleg_env.geometry import GEOMETRY, RobotGeometry
from wheelleg_env.robot import RobotSpec

RiseMode = Literal["fastest", "lowest", "centred"]
RISE_MODES: tuple[str, ...] = ("fastest", "lowest", "centred")

#: Diagonal load stiffness of the simulated stance (N of diagonal load difference per m of commanded twist
#: ``sum_i DIAGONAL_SIGN_i * dL_i``): measured on WheelLeg-InSitu-v0 standing level, 0.24 mm of twist moved
#: about 970 N between the diagonals (rigid ground, stiff cylinder servo). A real tyre is softer; an
#: overestimate only slows the load balancing down.
TWIST_STIFFNESS_N_M: float = 4.0e6


def level_lengths(
    length_m: np.ndarray,
    theta_rad: np.ndarray,
    roll_rad: float,
    pitch_rad: float,
    *,
    rise_mode: RiseMode = "fastest",
    stroke_margin_m: float = 0.002,
    twist_pz_m: float = 0.0,
    geometry: RobotGeometry = GEOMETRY,
    pz_range_m: tuple[float, float] | None = None,
) -> tuple[np.ndarray, float, bool]:
    """Cylinder lengths that level the body over the current wheel-centre heights (closed form).

    ``twist_pz_m`` adds ``DIAGONAL_SIGN * twist_pz_m`` to the target P_z (the free twist of the stance);
    ``stroke_margin_m`` is the margin (in P_z, m) kept from both stroke ends when choosing the rise.
    Returns ``(target_lengths_m, rise_m, feasible)``; ``feasible`` is False when no rise keeps every leg
    inside the stroke (the targets are then clipped to the stroke). ``pz_range_m`` may pass the precomputed
    :func:`~wheelleg_env.kinematics.pz_range_m` to save its evaluation.
    """
    L = np.asarray(length_m, dtype=float)
    h = kinematics.wheel_heights_level_frame(L, theta_rad, roll_rad, pitch_rad, geometry, check=False)
    pz0 = kinematics.level_pz(h, 0.0, geometry) + DIAGONAL_SIGN * twist_pz_m
    pz_lo, pz_hi = pz_range_m if pz_range_m is not None else kinematics.pz_range_m(geometry)
    # the rises that keep every leg inside [pz_lo + margin, pz_hi - margin]
    rise_lo = pz_lo + stroke_margin_m - float(pz0.min())
    rise_hi = pz_hi - stroke_margin_m - float(pz0.max())
    feasible = rise_lo <= rise_hi
    if not feasible:
        rise = 0.5 * (rise_lo + rise_hi)
    else:
        if rise_mode == "fastest":
            _, pz_now = kinematics.leg_position(L, geometry, check=False)
            d = pz0 - pz_now  # P_z change each leg needs at zero rise
            rise = -0.5 * (float(d.max()) + float(d.min()))
        elif rise_mode == "lowest":
            rise = rise_lo
        elif rise_mode == "centred":
            rise = 0.5 * (rise_lo + rise_hi)
        else:
            raise ValueError(f"unknown rise_mode {rise_mode!r}; allowed: {list(RISE_MODES)}")
        rise = min(max(rise, rise_lo), rise_hi)
    target = kinematics.length_from_pz(pz0 + rise, geometry, check=False)
    return target, float(rise), bool(feasible)


class ExactController(Controller):
    """Closed-form leveling (module docstring): exact targets, coordinated tracking at the speed limit.

    Parameters (keyword-only):

    ``tau_s`` (0.04): tracking time constant near the target (s), at least one control period.
    ``rise_mode`` ("fastest"): how the free body height is chosen (module docstring).
    ``stroke_margin_m`` (0.002): P_z margin from the stroke ends (m).
    ``twist_gain`` (0.5): fraction of the measured diagonal load difference removed per step (0 = off).
    ``twist_stiffness_n_m`` (:data:`TWIST_STIFFNESS_N_M`): diagonal load per m of twist (N/m).
    ``twist_deadband_n`` (150): diagonal load differences below this (N) are left alone.
    ``max_twist_m`` (0.005): largest twist of the target (m of cylinder length per leg).
    ``level_deadband_rad`` (0.0): tilt below which the legs hold (0 = always track).
    """

    name = "exact"

    def __init__(
        self,
        robot: RobotSpec | None = None,
        *,
        tau_s: float = 0.04,
        rise_mode: RiseMode = "fastest",
        stroke_margin_m: float = 0.002,
        twist_gain: float = 0.5,
        twist_stiffness_n_m: float = TWIST_STIFFNESS_N_M,
        twist_deadband_n: float = 150.0,
        max_twist_m: float = 0.005,
        level_deadband_rad: float = 0.0,
    ) -> None:
        super().__init__(robot)
        if rise_mode not in RISE_MODES:
            raise ValueError(f"unknown rise_mode {rise_mode!r}; allowed: {list(RISE_MODES)}")
        if tau_s <= 0:
            raise ValueError(f"tau_s must be > 0; got {tau_s}")
        self.tau_s = max(float(tau_s), self.dt_s)
        self.rise_mode: RiseMode = rise_mode
        self.stroke_margin_m = float(stroke_margin_m)
        self.twist_gain = float(twist_gain)
        self.twist_stiffness_n_m = float(twist_stiffness_n_m)
        self.twist_deadband_n = float(twist_deadband_n)
        self.max_twist_m = float(max_twist_m)
        self.level_deadband_rad = float(level_deadband_rad)
        g = self.robot.geometry
        self._pz_range = kinematics.pz_range_m(g)
        self._layout = self.robot.layout
        s = self._layout.slices
        self._s_roll, self._s_pitch = s["roll"].start, s["pitch"].start
        self._s_len, self._s_arm, self._s_force = s["cylinder_length"], s["arm_angle"], s["wheel_force"]
        #: Last target lengths (m), rise (m) and feasibility, for inspection.
        self.last_target_m = np.full(4, g.cylinder_nominal_m)
        self.last_rise_m = 0.0
        self.last_feasible = True

    def twist_pz_m(self, wheel_force_n: np.ndarray, length_m: np.ndarray) -> float:
        """The P_z twist (m per leg) that removes ``twist_gain`` of the diagonal load difference."""
        diag_n = float(DIAGONAL_SIGN @ wheel_force_n)
        if self.twist_gain <= 0 or abs(diag_n) <= self.twist_deadband_n:
            return 0.0
        # commanded twist sum_i s_i dL_i = -gain * D / k, spread over the four legs, converted to P_z
        twist_len_m = -self.twist_gain * diag_n / self.twist_stiffness_n_m / 4.0
        twist_len_m = math.copysign(min(abs(twist_len_m), self.max_twist_m), twist_len_m)
        return twist_len_m * float(np.mean(kinematics.dpz_dlength(length_m, self.robot.geometry)))

    def compute_speeds(self, obs: np.ndarray) -> np.ndarray:
        roll, pitch = float(obs[self._s_roll]), float(obs[self._s_pitch])
        L = np.clip(obs[self._s_len], self.length_min_m, self.length_max_m)
        if self.level_deadband_rad > 0 and max(abs(roll), abs(pitch)) < self.level_deadband_rad:
            return np.zeros(4)
        twist = self.twist_pz_m(obs[self._s_force], L) if self.twist_gain > 0 else 0.0
        target, rise, feasible = level_lengths(
            L,
            obs[self._s_arm],
            roll,
            pitch,
            rise_mode=self.rise_mode,
            stroke_margin_m=self.stroke_margin_m,
            twist_pz_m=twist,
            geometry=self.robot.geometry,
            pz_range_m=self._pz_range,
        )
        self.last_target_m, self.last_rise_m, self.last_feasible = target, rise, feasible
        dL = target - L
        scale = max(self.tau_s, float(np.abs(dL).max()) / self.speed_limit_m_s)
        return dL / scale
