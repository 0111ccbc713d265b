"""The robot's numbers: one frozen, typed source of truth for every dimension, mass and limit.

Every field carries its unit in its name and its source in ``metadata["source"]``: a section or table of
ZHANG Qing et al. (2024), "our choice" for what the paper does not give, or "fitted to X, residual Y" for the
linkage lengths that are fitted to the paper's Table 2 (see :func:`fit_linkage`). The MJCF
(:mod:`wheelleg_env.model`) and the analytic attitude model (:mod:`wheelleg_env.kinematics`) both read from
:data:`GEOMETRY`; nothing is typed twice.

Conventions: body frame x forward, y left, z up; SI units inside the code; the paper's
P_z is positive *down*. Legs are ordered as the paper lists them in section 2.4 and Table 2:
right front, left front, left rear, right rear.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

#: Leg names in the paper's order (section 2.4, Table 2): right front, left front, left rear, right rear.
LEG_NAMES: tuple[str, ...] = ("rf", "lf", "lr", "rr")
#: Leg order of the left-right mirror image (rf <-> lf, lr <-> rr): the robot is symmetric about its x-z plane.
MIRROR_LEGS: tuple[int, ...] = (1, 0, 3, 2)
#: +1 for a front leg (arm points forward, +x), -1 for a rear leg (arm points backward).
LEG_SIGN_X: np.ndarray = np.array([1.0, 1.0, -1.0, -1.0])
#: +1 for a left leg (+y), -1 for a right leg.
LEG_SIGN_Y: np.ndarray = np.array([-1.0, 1.0, 1.0, -1.0])

GRAVITY_M_S2 = 9.81

#: Table 2 of the paper: mean ground clearance of the four body corners (mm) against cylinder extension (mm).
TABLE2_EXTENSION_MM: tuple[float, ...] = (0.0, 30.0, 60.0, 90.0, 120.0, 150.0)
TABLE2_CLEARANCE_MM: tuple[float, ...] = (24.6, 134.7, 244.3, 354.1, 464.3, 574.3)
#: Section 1.2: P_z (positive down) over the stroke, mm.
PZ_RANGE_MM: tuple[float, float] = (-78.5, 471.1)


def _f(value: float, source: str) -> Any:
    return field(default=value, metadata={"source": source})


@dataclass(frozen=True)
class RobotGeometry:
    """Every dimension of the robot (SI units; the unit is in each name)."""

    # --- body (section 1.3, Table 1) -------------------------------------------------------------
    total_mass_kg: float = _f(356.0, "Table 1: full-load mass")
    overall_length_m: float = _f(1.900, "Table 1: overall size 1900 x 850 x 585 mm")
    overall_width_m: float = _f(0.850, "Table 1: overall size 1900 x 850 x 585 mm")
    overall_height_m: float = _f(0.585, "Table 1: overall size (read as the height at the lowest posture)")
    body_length_m: float = _f(
        1.500, "our choice: the box frame ends over the wheel centres, so it clears the ground at 20 deg pitch"
    )
    body_width_m: float = _f(0.560, "our choice: overall width less the wheels and a 25 mm gap on each side")
    body_height_m: float = _f(0.5604, "our choice: overall height 585 mm less the 24.6 mm minimum clearance (Table 2)")
    # --- leg pivot (frame O1) in the body frame, for the right-front leg; the others mirror it --------
    leg_origin_x_m: float = _f(
        0.140, "our choice: arm pivots A 140 mm either side of mid-body; overall length with wheels 1.89 m"
    )
    leg_origin_y_m: float = _f(0.365, "our choice: wheel mid-plane at overall width / 2 - wheel width / 2")
    # --- the linkage (section 1.2, Fig. 3); fitted: see fit_linkage() ------------------------------
    arm_length_ah_m: float = _f(0.100, "our choice: O1 to H along the arm (P_x offset only; Table 2 is blind to it)")
    link_ch_m: float = _f(0.1405999884, "fitted to Table 2 and the P_z range, residual <= 0.1 mm")
    link_he_m: float = _f(0.5149290813, "fitted to Table 2 and the P_z range, residual <= 0.1 mm")
    anchor_c_angle_rad: float = _f(1.3208967914, "fitted to Table 2 and the P_z range (angle of HC above horizontal)")
    fork_eg_m: float = _f(0.2036714344, "fitted to Table 2 and the P_z range (vertical drop E -> wheel centre G)")
    clearance_offset_m: float = _f(0.1031229925, "fitted to Table 2: clearance = P_z + this offset")
    # --- cylinder (section 1.2, 3.3) -------------------------------------------------------------
    cylinder_min_m: float = _f(0.422, "section 1.2: L range 422-572 mm")
    cylinder_max_m: float = _f(0.572, "section 1.2: L range 422-572 mm")
    cylinder_nominal_m: float = _f(0.472, "section 1.2: original length 472 mm")
    cylinder_speed_limit_m_s: float = _f(0.030, "section 3.3: saturation +-30 mm/s")
    cylinder_force_limit_n: float = _f(
        15000.0, "our choice: 2x the peak static load on a 30 deg slope at full load (about 7.5 kN)"
    )
    cylinder_servo_stiffness_n_m: float = _f(2.0e7, "our choice: <= 0.3 mm deflection at the static load")
    cylinder_servo_damping_n_s_m: float = _f(2.0e5, "our choice: near-critical damping of the leg on the servo")
    # --- wheel, steering and arm drives (section 1.2) --------------------------------------------
    wheel_radius_m: float = _f(0.200, "our choice (not in the paper)")
    wheel_width_m: float = _f(0.120, "our choice (not in the paper)")
    wheel_torque_limit_nm: float = _f(
        250.0, "our choice: 30 deg slope, full load, on three wheels: 356*9.81*sin30*0.2/3 = 116 N m, x2 margin"
    )
    wheel_speed_gain_nm_s: float = _f(400.0, "our choice: velocity servo gain of the wheel drive")
    arm_range_rad: float = _f(0.7854, "our choice: +-45 deg swing (the attitude model is tested over it)")
    arm_servo_stiffness_nm_rad: float = _f(2.0e4, "our choice: stepper-held swing arm")
    arm_torque_limit_nm: float = _f(2000.0, "our choice")
    steer_range_rad: float = _f(1.0472, "our choice: +-60 deg")
    steer_servo_stiffness_nm_rad: float = _f(2.0e3, "our choice")
    steer_torque_limit_nm: float = _f(400.0, "our choice")
    # --- masses (total = Table 1) ----------------------------------------------------------------
    arm_mass_kg: float = _f(6.0, "our choice")
    link_mass_kg: float = _f(8.0, "our choice")
    fork_mass_kg: float = _f(4.0, "our choice")
    steer_mass_kg: float = _f(2.0, "our choice")
    wheel_mass_kg: float = _f(10.0, "our choice (hub motor and tyre)")
    imu_height_m: float = _f(0.2802, "section 4.1: IMU at the top centre of the body (body half height)")
    # --- control -----------------------------------------------------------------------------------
    control_period_s: float = _f(0.02, "our choice: 50 Hz vehicle controller (CAN cycle)")
    working_speed_m_s: float = _f(2.0 / 3.6, "section 3.3: 2 km/h")
    max_slope_rad: float = _f(0.5236, "Table 1: 30 deg climbable slope")
    pitch_range_rad: float = _f(0.3491, "Table 1: body leveling range pitch 0-20 deg")
    roll_range_rad: float = _f(0.1745, "Table 1: body leveling range roll 0-10 deg")

    # ---------------------------------------------------------------------------------------------
    @property
    def leg_mass_kg(self) -> float:
        return self.arm_mass_kg + self.link_mass_kg + self.fork_mass_kg + self.steer_mass_kg + self.wheel_mass_kg

    @property
    def body_mass_kg(self) -> float:
        """The body takes what the four legs leave of the full-load mass."""
        return self.total_mass_kg - 4 * self.leg_mass_kg

    @property
    def leg_origin_z_m(self) -> float:
        """Height of O1 in the body frame, derived so that clearance = P_z + clearance offset (Table 2)."""
        return self.wheel_radius_m - self.clearance_offset_m - self.body_height_m / 2

    @property
    def stroke_m(self) -> float:
        return self.cylinder_max_m - self.cylinder_min_m

    @cached_property
    def leg_origins_m(self) -> np.ndarray:
        """(4, 3) leg-frame origins O1 in the body frame, legs in :data:`LEG_NAMES` order."""
        return np.stack(
            [
                LEG_SIGN_X * self.leg_origin_x_m,
                LEG_SIGN_Y * self.leg_origin_y_m,
                np.full(4, self.leg_origin_z_m),
            ],
            axis=1,
        )

    @cached_property
    def arm_axis_sign(self) -> np.ndarray:
        """Sign of the swing axis (body z) per leg, so that theta > 0 swings every arm outward (eq. 5)."""
        return LEG_SIGN_X * LEG_SIGN_Y

    @cached_property
    def body_corners_underside_m(self) -> np.ndarray:
        """(4, 3) the body's underside corners in the body frame, legs' order."""
        return np.stack(
            [
                LEG_SIGN_X * self.body_length_m / 2,
                LEG_SIGN_Y * self.body_width_m / 2,
                np.full(4, -self.body_height_m / 2),
            ],
            axis=1,
        )

    def replace(self, **changes: float) -> "RobotGeometry":
        """A copy with some fields changed (e.g. ``cylinder_speed_limit_m_s``), checked for unknown names."""
        known = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ValueError(f"unknown geometry field(s) {unknown}; allowed: {sorted(known)}")
        return dataclasses.replace(self, **changes)

    def sources(self) -> dict[str, tuple[float, str]]:
        """Every field with its value and source, for the asset README and reports."""
        return {f.name: (getattr(self, f.name), f.metadata["source"]) for f in dataclasses.fields(self)}


GEOMETRY = RobotGeometry()


def fit_linkage() -> dict[str, float]:
    """Fit the law-of-cosines linkage to Table 2 and the P_z range (the derivation behind the fitted fields).

    Unknowns: l_CH, l_HE, the angle of HC, the fork drop E->G and the clearance offset. Residuals: the six
    Table 2 means (clearance = P_z + offset) and the two ends of the P_z range (weighted x10, since the paper
    states them as the model's own numbers). Returns the fitted values (SI) and the largest residual in mm.
    """
    from scipy.optimize import least_squares

    ext = np.asarray(TABLE2_EXTENSION_MM)
    clearance = np.asarray(TABLE2_CLEARANCE_MM)
    lengths_mm = 422.0 + ext

    def pz_mm(p: np.ndarray, length_mm: np.ndarray) -> np.ndarray:
        lch, lhe, ang, drop = p[:4]
        phi = ang - np.arccos((lch**2 + lhe**2 - length_mm**2) / (2 * lch * lhe))
        return drop - lhe * np.sin(phi)

    def residual(p: np.ndarray) -> np.ndarray:
        r_table = pz_mm(p, lengths_mm) + p[4] - clearance
        r_range = (pz_mm(p, np.array([422.0, 572.0])) - np.asarray(PZ_RANGE_MM)) * 10.0
        return np.r_[r_table, r_range]

    sol = least_squares(residual, x0=[141.0, 515.0, np.deg2rad(75.0), 200.0, 103.0], xtol=1e-14, ftol=1e-14)
    lch, lhe, ang, drop, offset = sol.x
    res = residual(sol.x)
    res[6:] /= 10.0
    return {
        "link_ch_m": lch / 1e3,
        "link_he_m": lhe / 1e3,
        "anchor_c_angle_rad": float(ang),
        "fork_eg_m": drop / 1e3,
        "clearance_offset_m": offset / 1e3,
        "max_residual_mm": float(np.max(np.abs(res))),
    }
